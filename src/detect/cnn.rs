//! The CNN ellipse detector (§III-D) run on the CPU with tract.
//!
//! Tensor contract (models/train/dataset.py and export.py): input `[1, 3, S, S]` float32, RGB,
//! u8/255, the square ROI resized to S×S with a triangle (anti-aliased bilinear) filter at pixel
//! centres; output `[1, 6]` = `[presence logit, u/S', v/S', a/S', b/S', φ/(π/2)]` where S' is the
//! ROI side, u right, v down, φ from +u towards +v. Red or blue LEDs are swapped into the green
//! channel before inference (§III-C), since the network was trained on green rings.

use super::beads::confirmed_bead_ring;
use super::refine::{refine_ellipse, RefineParams};
use super::traditional::{TraditionalDetector, TraditionalParams};
use super::{DetectError, Detector};
use crate::types::{Detection, Ellipse, NetworkEllipse, Provenance, RgbImage};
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
    /// Without a track to check it against (`detect`, a search), an answer no LED pixels
    /// confirm (neither refined nor assisted) counts only when sigmoid(logit) reaches this: the
    /// network alone is believed when it is sure. While tracking, such an answer must instead
    /// have the size the track expects (`[controller] track_size_jump`).
    pub unconfirmed_threshold: f64,
    pub led_colour: LedColour,
    /// Sub-pixel refinement of the CNN's ellipse on the LED pixels (ours, beyond the paper).
    pub refine: bool,
    pub refine_params: RefineParams,
    /// Where the refinement does not take (motion blur, a small blurred ring), fit the LED
    /// pixels of the same ROI with the traditional detector and keep that fit when it agrees with
    /// the CNN's ellipse (ours): the CNN says where, the fit says how large. Only with `refine`.
    /// The same fit over the whole frame proposes where the network looks again when the
    /// search's windows found nothing (it never detects on its own).
    pub assist: bool,
    /// Agreement gate of the assist: centre within this fraction of the CNN's a, and a and b
    /// within it too.
    pub assist_agree_fraction: f64,
    /// With `refine`: where the network calls a ring present but neither its ellipse nor the
    /// assist takes (and its a is at least [`BEADS_APART_MIN_A_PX`]), look for a ring of separate
    /// bead spots in the ROI and keep it when confirmed (ours, [`beads`](super::beads)): close
    /// rings and dim ones whose ellipse the network gets wrong.
    pub beads: bool,
    /// The traditional detector's settings for the assist: `[detect.traditional]`, set by whoever
    /// builds the detector from a configuration (not a key of its own).
    #[serde(skip)]
    pub assist_params: TraditionalParams,
    /// The 1-σ error of the CNN's own a, as a fraction of a, stated with an ellipse neither the
    /// refinement nor the assist replaced: the range filter weighs such a measurement less.
    pub cnn_size_sigma_rel: f64,
    /// The 1-σ error of the CNN's own centre (u and v each), pixels, stated with an ellipse neither
    /// the refinement nor the assist replaced: the position's covariance across the ray grows by
    /// it. S path seed 1, 250 frames: CNN-only centres 6.5 px off in the median (refined 0.85).
    pub cnn_centre_sigma_px: f64,
}

/// Below this semi-major axis (ROI pixels) the network's unconfirmed answer is kept without
/// looking for separate beads: 24–32 beads around a ring of a < 16 px are under 4 px apart, and
/// their glows merge into the line the assist fits.
pub const BEADS_APART_MIN_A_PX: f64 = 16.0;

/// The default [`CnnParams::unconfirmed_threshold`], chosen on data (models/MODEL_CARD.md).
pub const UNCONFIRMED_THRESHOLD: f64 = 0.75;

impl Default for CnnParams {
    fn default() -> Self {
        CnnParams {
            model: None,
            presence_threshold: 0.15,
            unconfirmed_threshold: UNCONFIRMED_THRESHOLD,
            led_colour: LedColour::Green,
            refine: true,
            refine_params: RefineParams::default(),
            assist: true,
            assist_agree_fraction: 0.3,
            beads: true,
            assist_params: TraditionalParams::default(),
            cnn_size_sigma_rel: 0.08,
            cnn_centre_sigma_px: 6.0,
        }
    }
}

impl CnnParams {
    /// The ranges of the settings (the detector and the configuration file check the same).
    pub fn validate(&self) -> Result<(), DetectError> {
        fn bad(name: &'static str, value: f64, allowed: &'static str) -> DetectError {
            DetectError::InvalidParameter {
                name,
                value: value.to_string(),
                allowed,
            }
        }
        if !(0.0..1.0).contains(&self.presence_threshold) {
            return Err(bad(
                "presence_threshold",
                self.presence_threshold,
                "at least 0 and below 1",
            ));
        }
        if !(0.0..=1.0).contains(&self.unconfirmed_threshold) {
            return Err(bad(
                "unconfirmed_threshold",
                self.unconfirmed_threshold,
                "0 to 1 (1: only confirmed answers)",
            ));
        }
        if !(self.assist_agree_fraction > 0.0 && self.assist_agree_fraction <= 1.0) {
            return Err(bad(
                "assist_agree_fraction",
                self.assist_agree_fraction,
                "above 0 and at most 1",
            ));
        }
        if !(self.cnn_size_sigma_rel.is_finite() && self.cnn_size_sigma_rel >= 0.0) {
            return Err(bad(
                "cnn_size_sigma_rel",
                self.cnn_size_sigma_rel,
                "a number at least 0",
            ));
        }
        if !(self.cnn_centre_sigma_px.is_finite()
            && (0.0..=1000.0).contains(&self.cnn_centre_sigma_px))
        {
            return Err(bad(
                "cnn_centre_sigma_px",
                self.cnn_centre_sigma_px,
                "0 to 1000 pixels",
            ));
        }
        Ok(())
    }
}

/// A model optimised and made runnable for one input shape.
pub type Plan = Arc<TypedRunnableModel>;

/// The CNN detector: load and optimise once for a fixed input shape, then one run per ROI.
pub struct CnnDetector {
    plan: Plan,
    /// What the channel-last rewrite did to the plan (see [`plan_for_cpu`]).
    rewrite: Rewrite,
    side: usize,
    params: CnnParams,
    /// The traditional detector of the assist (None when `assist` is off).
    assist: Option<TraditionalDetector>,
}

/// The name of tract's rewrite that runs every convolution channel-last (NHWC).
const CONV_NHWC: &str = "conv_nhwc";

/// How tract is asked to plan the network's convolutions.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layout {
    /// Every convolution rewritten channel-last (NHWC), the default: see [`plan_for_cpu`].
    ChannelsLast,
    /// tract's own plan, without the rewrite: NCHW as exported on x86; on hosts that have
    /// tract's channel-inner depthwise kernel (aarch64) tract itself already moves the depthwise
    /// convolutions of 16 channels or more channel-last. Kept for `ptzloc bench` to compare.
    TractDefault,
}

/// How many of one plan's convolutions run channel-last.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Rewrite {
    /// The network's convolutions that tract keeps as such (its declutter turns the 1×1 ones
    /// into matrix products, which follow the layout): MobileNetV2's 17 depthwise and its first.
    pub convolutions: usize,
    /// Those that run channel-last: all of them after the rewrite; in tract's own plan none on
    /// x86, and on aarch64 the depthwise ones of 16 channels or more.
    pub channel_last: usize,
}

/// Types, declutters and optimises the model for a fixed input of `shape`, with its
/// convolutions rewritten channel-last when `layout` asks and this tract has the rewrite (a
/// tract without it plans as [`Layout::TractDefault`], and the count returned says so).
///
/// Why channel-last: tract 0.23's profile of the shipped file (`tract … -O dump --profile`) put
/// half the network's time on x86 in its 17 depthwise 3×3 convolutions, at 1.1–2.4 GFLOP/s: on
/// NCHW each runs channel plane by plane, and on the late 8×8 and 4×4 planes most of a plane is
/// border. Channel-last, the channels are the inner loop. The 1×1 convolutions between them
/// follow the layout, so the plan keeps one transpose, at the input (the same profile). The
/// outputs are the same up to float rounding.
pub fn plan_for_cpu(
    model: InferenceModel,
    shape: &[usize],
    layout: Layout,
) -> TractResult<(Plan, Rewrite)> {
    use tract_onnx::tract_core::ops::cnn::Conv;
    let typed = model
        .with_input_fact(0, f32::fact(shape).into())?
        .into_typed()?
        .into_decluttered()?;
    let convolutions = typed.nodes().iter().filter(|n| n.op_is::<Conv>()).count();
    let typed = match layout {
        Layout::ChannelsLast => {
            match tract_onnx::tract_core::transform::get_transform(CONV_NHWC)? {
                Some(t) => t.transform_into(typed)?,
                None => typed,
            }
        }
        Layout::TractDefault => typed,
    };
    // Channel-last now: the convolutions whose data format says so, and the depthwise ones the
    // rewrite lowered to tract's DepthWiseConv (channel-last by construction; tract's own plan
    // makes that op only later, in the optimiser).
    let channel_last = typed
        .nodes()
        .iter()
        .filter(|n| match n.op_as::<Conv>() {
            Some(c) => c.pool_spec.data_format.c_is_last(),
            None => n.op.name() == "DepthWiseConv",
        })
        .count();
    let plan = typed.into_optimized()?.into_runnable()?;
    Ok((
        plan,
        Rewrite {
            convolutions,
            channel_last,
        },
    ))
}

fn load_err(name: &str, e: impl std::fmt::Display) -> DetectError {
    DetectError::Model {
        path: name.to_string(),
        problem: e.to_string(),
    }
}

impl CnnDetector {
    /// Loads the model named in `params` (or the first of [`default_model_paths`] that exists).
    pub fn new(params: CnnParams) -> Result<Self, DetectError> {
        Self::with_layout(params, Layout::ChannelsLast)
    }

    /// [`CnnDetector::new`] with the convolutions run in `layout`.
    pub fn with_layout(params: CnnParams, layout: Layout) -> Result<Self, DetectError> {
        params.validate()?;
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
        Self::from_bytes_with_layout(&bytes, &name, params, layout)
    }

    /// Loads a model from ONNX bytes; `name` says where they came from in errors.
    pub fn from_bytes(bytes: &[u8], name: &str, params: CnnParams) -> Result<Self, DetectError> {
        Self::from_bytes_with_layout(bytes, name, params, Layout::ChannelsLast)
    }

    /// [`CnnDetector::from_bytes`] with the convolutions run in `layout`.
    pub fn from_bytes_with_layout(
        bytes: &[u8],
        name: &str,
        params: CnnParams,
        layout: Layout,
    ) -> Result<Self, DetectError> {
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
        let assist = if params.assist {
            Some(TraditionalDetector::new(params.assist_params.clone())?)
        } else {
            None
        };
        let (plan, rewrite) =
            plan_for_cpu(model, &[1, 3, side, side], layout).map_err(|e| load_err(name, e))?;
        let det = CnnDetector {
            plan,
            rewrite,
            side,
            params,
            assist,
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

    /// What the channel-last rewrite did to the plan: how many of the network's convolutions
    /// run channel-last (all of them with [`Layout::ChannelsLast`] on this tract).
    pub fn rewrite(&self) -> Rewrite {
        self.rewrite
    }

    /// The input tensor for a square ROI (resized, channel-swapped, scaled to [0, 1]).
    pub fn input_tensor(&self, roi: &RgbImage) -> Tensor {
        let s = self.side as u32;
        let planes = super::resize::resize_planar(roi, s, s);
        let (r, g, b) = match self.params.led_colour {
            LedColour::Green => (0, 1, 2),
            LedColour::Red => (1, 0, 2),
            LedColour::Blue => (0, 2, 1),
        };
        let mut data = Vec::with_capacity(3 * planes[0].len());
        for c in [r, g, b] {
            data.extend(planes[c].iter().map(|&v| v as f32 / 255.0));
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

/// The assist: the traditional fit on `roi` (LED colour swapped into green), when it agrees with
/// the CNN's `e` within `p.assist_agree_fraction · e.a` on centre, a and b; refined on the LED
/// pixels from there when that takes.
pub fn assisted_fit(
    det: &mut TraditionalDetector,
    p: &CnnParams,
    roi: &RgbImage,
    e: &Ellipse,
) -> Option<Ellipse> {
    let fit = match p.led_colour {
        LedColour::Green => det.detect_expecting(roi, Some(e.a))?,
        c => det.detect_expecting(&swap_into_green(roi, c), Some(e.a))?,
    }
    .ellipse;
    let tol = p.assist_agree_fraction * e.a;
    let dc = ((fit.u - e.u).powi(2) + (fit.v - e.v).powi(2)).sqrt();
    if dc > tol || (fit.a - e.a).abs() > tol || (fit.b - e.b).abs() > tol {
        return None;
    }
    Some(refine_ellipse(roi, &fit, p.led_colour, &p.refine_params).unwrap_or(fit))
}

/// A copy of `img` with the LED colour's channel and green exchanged.
fn swap_into_green(img: &RgbImage, colour: LedColour) -> RgbImage {
    let ch = match colour {
        LedColour::Green => return img.clone(),
        LedColour::Red => 0,
        LedColour::Blue => 2,
    };
    let mut out = img.clone();
    for p in out.pixels_mut() {
        p.0.swap(1, ch);
    }
    out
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

impl CnnDetector {
    /// The network's answer `(p, e)` checked on the LED pixels: refined, assisted, or its own.
    fn checked_answer(&mut self, roi: &RgbImage, p: f64, e: Ellipse) -> Detection {
        let network = NetworkEllipse {
            ellipse: e,
            size_sigma_rel: self.params.cnn_size_sigma_rel,
            centre_sigma_px: self.params.cnn_centre_sigma_px,
        };
        let refined = self
            .params
            .refine
            .then(|| refine_ellipse(roi, &e, self.params.led_colour, &self.params.refine_params))
            .flatten();
        let confirmed = |e, p| (e, p, 0.0, 0.0);
        let (ellipse, provenance, size_sigma_rel, centre_sigma_px) = match refined {
            Some(r) => confirmed(r, Provenance::Refined(network)),
            None => match self
                .assist
                .as_mut()
                .filter(|_| self.params.refine)
                .and_then(|d| assisted_fit(d, &self.params, roi, &e))
            {
                Some(a) => confirmed(a, Provenance::Assisted(network)),
                None => (
                    e,
                    Provenance::Network,
                    network.size_sigma_rel,
                    network.centre_sigma_px,
                ),
            },
        };
        Detection {
            ellipse,
            score: p,
            size_sigma_rel,
            centre_sigma_px,
            provenance,
        }
    }

    /// The last try: a ring of separate bead spots, confirmed by the refinement.
    fn bead_ring(&self, roi: &RgbImage, p: f64) -> Option<Detection> {
        if !(self.params.beads && self.params.refine) {
            return None;
        }
        let ellipse = confirmed_bead_ring(roi, self.params.led_colour, &self.params.refine_params)?;
        Some(Detection {
            ellipse,
            score: p,
            size_sigma_rel: 0.0,
            centre_sigma_px: 0.0,
            provenance: Provenance::Beads,
        })
    }
}

impl Detector for CnnDetector {
    fn name(&self) -> &'static str {
        "cnn"
    }

    fn detect(&mut self, roi: &RgbImage) -> Option<Detection> {
        let sq = square(roi);
        let (p, e) = self.infer(&sq).ok()?;
        if p < self.params.presence_threshold {
            return None;
        }
        let answer = self.checked_answer(roi, p, e);
        // The network says a ring is there but the LED pixels do not confirm its ellipse: look
        // for the ring's separate beads, unless it is so small that they merge.
        if answer.confirmed() || answer.ellipse.a < BEADS_APART_MIN_A_PX {
            return Some(answer);
        }
        Some(self.bead_ring(roi, p).unwrap_or(answer))
    }

    fn confirms(&self) -> bool {
        self.params.refine
    }

    fn unconfirmed_threshold(&self) -> f64 {
        self.params.unconfirmed_threshold
    }

    fn costly(&self) -> bool {
        true
    }

    /// The assist's traditional detector over the whole frame (LED colour swapped into green):
    /// only a place to look; the network must still find the ring there.
    fn propose(&mut self, frame: &RgbImage) -> Option<Detection> {
        let det = self.assist.as_mut()?;
        match self.params.led_colour {
            LedColour::Green => det.detect(frame),
            c => det.detect(&swap_into_green(frame, c)),
        }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::detect::refine::tests::ring_in as ring;

    fn assist(colour: LedColour, img: &RgbImage, guess: &Ellipse) -> Option<Ellipse> {
        let p = CnnParams {
            led_colour: colour,
            ..CnnParams::default()
        };
        let mut det = TraditionalDetector::new(p.assist_params.clone()).expect("defaults valid");
        assisted_fit(&mut det, &p, img, guess)
    }

    /// The CNN's coarse guess (centre 9 px off, a 12 % long) is replaced by the fit of the LED
    /// pixels: centre, a and b within 0.3 px of the drawn ring.
    #[test]
    fn the_assist_replaces_a_coarse_guess_with_the_fit() {
        let truth = Ellipse::normalised(210.4, 236.8, 80.3, 35.6, 0.4);
        let guess = Ellipse::normalised(218.0, 232.0, 90.0, 32.0, 0.3);
        for (colour, ch) in [(LedColour::Green, 1), (LedColour::Red, 0)] {
            let r = assist(colour, &ring(&truth, 448, ch), &guess).expect("assisted");
            let dc = ((r.u - truth.u).powi(2) + (r.v - truth.v).powi(2)).sqrt();
            assert!(dc < 0.3, "{colour:?} {r:?}");
            assert!(
                (r.a - truth.a).abs() < 0.3 && (r.b - truth.b).abs() < 0.3,
                "{colour:?} {r:?}"
            );
        }
    }

    /// A fit that disagrees with the CNN (another ring, half the size) is not taken, nor is a
    /// ring in a colour other than the configured one.
    #[test]
    fn the_assist_refuses_a_fit_that_disagrees() {
        let truth = Ellipse::normalised(224.0, 224.0, 40.0, 30.0, 0.0);
        let img = ring(&truth, 448, 1);
        let far = Ellipse::normalised(224.0, 224.0, 80.0, 60.0, 0.0);
        assert!(assist(LedColour::Green, &img, &far).is_none());
        assert!(assist(LedColour::Blue, &img, &truth).is_none());
        assert!(assist(LedColour::Green, &img, &truth).is_some());
    }
}
