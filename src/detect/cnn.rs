//! The CNN ellipse detector (§III-D) run on the CPU with tract.
//!
//! Tensor contract (models/train/dataset.py and export.py): input `[1, 3, S, S]` float32, RGB,
//! u8/255, the square ROI resized to S×S with a triangle (anti-aliased bilinear) filter at pixel
//! centres; output `[1, 6]` = `[presence logit, u/S', v/S', a/S', b/S', φ/(π/2)]` where S' is the
//! ROI side, u right, v down, φ from +u towards +v. Red or blue LEDs are swapped into the green
//! channel before inference (§III-C), since the network was trained on green rings.

use super::refine::{refine_ellipse, RefineParams};
use super::{DetectError, Detector};
use crate::types::{Detection, Ellipse, RgbImage};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use tract_onnx::prelude::*;

/// The model's file name in the places [`default_model_paths`] lists.
pub const MODEL_FILE: &str = "ellipse_cnn.onnx";

/// Where the model is looked for when none is named: `$PTZLOC_MODEL`, beside the executable,
/// `../share/ptzloc/` from it and `/usr/share/ptzloc/` (the Debian package), `models/` in the
/// working folder, and the source tree's `models/` (for `cargo run`).
pub fn default_model_paths() -> Vec<PathBuf> {
    let mut v = Vec::new();
    if let Some(p) = std::env::var_os("PTZLOC_MODEL") {
        v.push(PathBuf::from(p));
    }
    if let Some(dir) = std::env::current_exe()
        .ok()
        .and_then(|e| e.parent().map(Path::to_path_buf))
    {
        v.push(dir.join(MODEL_FILE));
        v.push(dir.join("../share/ptzloc").join(MODEL_FILE));
    }
    v.push(PathBuf::from("/usr/share/ptzloc").join(MODEL_FILE));
    v.push(PathBuf::from("models").join(MODEL_FILE));
    v.push(
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("models")
            .join(MODEL_FILE),
    );
    v
}

/// The colour of the user's LEDs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum LedColour {
    #[default]
    Green,
    Red,
    Blue,
}

/// Settings of the CNN detector.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CnnParams {
    /// The ONNX file; `None` = the first of [`default_model_paths`] that exists.
    pub model: Option<PathBuf>,
    /// Presence when sigmoid(logit) exceeds this.
    pub presence_threshold: f64,
    pub led_colour: LedColour,
    /// Sub-pixel refinement of the CNN's ellipse on the LED pixels (ours, beyond the paper).
    pub refine: bool,
    pub refine_params: RefineParams,
}

impl Default for CnnParams {
    fn default() -> Self {
        CnnParams {
            model: None,
            presence_threshold: 0.15,
            led_colour: LedColour::Green,
            refine: true,
            refine_params: RefineParams::default(),
        }
    }
}

type Plan = Arc<TypedRunnableModel>;

/// The CNN detector: load and optimise once for a fixed input shape, then one run per ROI.
pub struct CnnDetector {
    plan: Plan,
    side: usize,
    params: CnnParams,
    /// The unrefined answer of the last call (for reports comparing CNN-only and refined).
    last_raw: Option<Detection>,
}

fn load_err(name: &str, e: impl std::fmt::Display) -> DetectError {
    DetectError::Model {
        path: name.to_string(),
        problem: e.to_string(),
    }
}

impl CnnDetector {
    /// Loads the model named in `params` (or the embedded one).
    pub fn new(params: CnnParams) -> Result<Self, DetectError> {
        if !(0.0..1.0).contains(&params.presence_threshold) {
            return Err(DetectError::InvalidParameter {
                name: "presence_threshold",
                value: params.presence_threshold.to_string(),
                allowed: "at least 0 and below 1",
            });
        }
        let path = match &params.model {
            Some(p) => p.clone(),
            None => {
                let tried = default_model_paths();
                match tried.iter().find(|p| p.is_file()) {
                    Some(p) => p.clone(),
                    None => {
                        let list: Vec<String> =
                            tried.iter().map(|p| p.display().to_string()).collect();
                        return Err(load_err(
                            MODEL_FILE,
                            format!(
                                "no model file found (looked in {}); train one with models/train (see its README) or pass --model FILE.onnx",
                                list.join(", ")
                            ),
                        ));
                    }
                }
            }
        };
        let name = path.display().to_string();
        let bytes = std::fs::read(&path).map_err(|e| load_err(&name, e))?;
        Self::from_bytes(&bytes, &name, params)
    }

    /// Loads a model from ONNX bytes; `name` says where they came from in errors.
    pub fn from_bytes(bytes: &[u8], name: &str, params: CnnParams) -> Result<Self, DetectError> {
        let model = tract_onnx::onnx()
            .model_for_read(&mut std::io::Cursor::new(bytes))
            .map_err(|e| load_err(name, format!("not a loadable ONNX model: {e}")))?;
        let shape = model
            .input_fact(0)
            .map_err(|e| load_err(name, e))?
            .shape
            .as_concrete_finite()
            .map_err(|e| load_err(name, e))?
            .ok_or_else(|| {
                load_err(
                    name,
                    "the input shape is not fixed; export with a fixed [1,3,S,S] input",
                )
            })?;
        if shape.len() != 4 || shape[0] != 1 || shape[1] != 3 || shape[2] != shape[3] {
            return Err(load_err(
                name,
                format!("input shape {shape:?} is not [1, 3, S, S]"),
            ));
        }
        let side = shape[2];
        let plan = model
            .with_input_fact(0, f32::fact([1, 3, side, side]).into())
            .and_then(|m| m.into_optimized())
            .and_then(|m| m.into_runnable())
            .map_err(|e| load_err(name, e))?;
        let det = CnnDetector {
            plan,
            side,
            params,
            last_raw: None,
        };
        // One run now, so a model with the wrong output fails at load, not mid-flight.
        let probe = RgbImage::new(side as u32, side as u32);
        det.infer(&probe).map_err(|e| load_err(name, e))?;
        Ok(det)
    }

    /// Network input side S.
    pub fn input_side(&self) -> usize {
        self.side
    }

    /// The CNN's own answer for the last ROI, before refinement.
    pub fn last_unrefined(&self) -> Option<Detection> {
        self.last_raw
    }

    /// The input tensor for a square ROI (resized, channel-swapped, scaled to [0, 1]).
    pub fn input_tensor(&self, roi: &RgbImage) -> Tensor {
        let s = self.side as u32;
        let small = if roi.dimensions() == (s, s) {
            roi.clone()
        } else {
            super::resize::resize_bilinear_aa(roi, s, s)
        };
        let (r, g, b) = match self.params.led_colour {
            LedColour::Green => (0, 1, 2),
            LedColour::Red => (1, 0, 2),
            LedColour::Blue => (0, 2, 1),
        };
        let n = (s * s) as usize;
        let mut data = vec![0f32; 3 * n];
        for (i, p) in small.pixels().enumerate() {
            data[i] = p.0[r] as f32 / 255.0;
            data[n + i] = p.0[g] as f32 / 255.0;
            data[2 * n + i] = p.0[b] as f32 / 255.0;
        }
        Tensor::from_shape(&[1, 3, self.side, self.side], &data).expect("shape matches data")
    }

    /// The network's raw output for a square ROI: `[logit, u, v, a, b, φ]` in normalised units.
    pub fn raw_output(&self, roi: &RgbImage) -> TractResult<Vec<f64>> {
        self.run_input(self.input_tensor(roi))
    }

    /// The network alone on a prepared input tensor (from [`CnnDetector::input_tensor`]).
    pub fn run_input(&self, input: Tensor) -> TractResult<Vec<f64>> {
        let out = self.plan.run(tvec!(input.into()))?;
        let v = out[0].to_plain_array_view::<f32>()?;
        let v: Vec<f64> = v.iter().map(|&x| x as f64).collect();
        if v.len() != 6 {
            return Err(TractError::msg(format!(
                "output has {} values, expected 6",
                v.len()
            )));
        }
        Ok(v)
    }

    /// Runs the network on a square ROI: (presence probability, ellipse in ROI pixels).
    pub fn infer(&self, roi: &RgbImage) -> TractResult<(f64, Ellipse)> {
        let side = roi.width().max(roi.height()) as f64;
        let v = self.raw_output(roi)?;
        let p = 1.0 / (1.0 + (-v[0]).exp());
        let e = Ellipse::normalised(
            v[1] * side,
            v[2] * side,
            v[3] * side,
            v[4].max(0.0) * side,
            v[5] * std::f64::consts::FRAC_PI_2,
        );
        Ok((p, e))
    }
}

/// Pads a non-square image to a square with black at the right or bottom, so the ellipse maps
/// back by scale alone.
fn square(img: &RgbImage) -> std::borrow::Cow<'_, RgbImage> {
    let (w, h) = img.dimensions();
    if w == h {
        return std::borrow::Cow::Borrowed(img);
    }
    let s = w.max(h);
    let mut out = RgbImage::new(s, s);
    image::imageops::replace(&mut out, img, 0, 0);
    std::borrow::Cow::Owned(out)
}

impl Detector for CnnDetector {
    fn name(&self) -> &'static str {
        "cnn"
    }

    fn detect(&mut self, roi: &RgbImage) -> Option<Detection> {
        let sq = square(roi);
        let (p, e) = self.infer(&sq).ok()?;
        if p < self.params.presence_threshold {
            self.last_raw = None;
            return None;
        }
        let raw = Detection {
            ellipse: e,
            score: p,
        };
        self.last_raw = Some(raw);
        if !self.params.refine {
            return Some(raw);
        }
        let refined = refine_ellipse(roi, &e, self.params.led_colour, &self.params.refine_params);
        Some(Detection {
            ellipse: refined.unwrap_or(e),
            score: p,
        })
    }

    fn unrefined(&self) -> Option<Detection> {
        self.last_raw
    }
}

/// Checks a model file loads (for `ptzloc` commands that take `--model`).
pub fn check_model(path: &Path) -> Result<(), DetectError> {
    CnnDetector::new(CnnParams {
        model: Some(path.to_path_buf()),
        ..CnnParams::default()
    })
    .map(|_| ())
}
