// Size: one benchmark of every stage, its report and its text; 90 lines are its tests.
//! `ptzloc bench`: what each stage costs on this machine, and the CNN beside onnxruntime.
//!
//! Speed is measured here and printed, never asserted in tests (the machines are shared). The
//! ROIs are real: a short closed-loop simulator run supplies frames, and the 448-px ROI around
//! the ring in each is what the tracking loop would feed the detectors. onnxruntime is timed by
//! a Python subprocess (the `onnxruntime` wheel that `models/train` pins) on the same input
//! tensor, one thread, so the two runtimes are compared on the same file and the same bytes.

pub mod insn;
pub mod ptz;

/// The models `ptzloc bench` times without `--model`: the installed fp32 network and, beside it,
/// its int8 twin when present; None when no model is installed.
pub fn default_models() -> Option<Vec<std::path::PathBuf>> {
    let fp32 = crate::detect::cnn::default_model_paths()
        .into_iter()
        .find(|p| p.is_file())?;
    let int8 = fp32.with_extension("int8.onnx");
    let mut v = vec![fp32];
    if int8.is_file() {
        v.push(int8);
    }
    Some(v)
}

use crate::control::{roi_around, sliding_windows, ControllerParams};
use crate::detect::cnn::{plan_for_cpu, CnnDetector, CnnParams, Layout, Rewrite};
use crate::detect::refine::refine_ellipse;
use crate::detect::traditional::{TraditionalDetector, TraditionalParams};
use crate::detect::{DetectError, Detector};
use crate::estimate::localiser::{Localiser, LocaliserParams, RangeFilter};
use crate::sim::runner::{self, DetectorChoice, SimError, SimOptions};
use crate::sim::scenario::Scenario;
use crate::types::RgbImage;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Errors of a benchmark run.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error(transparent)]
    Detect(#[from] DetectError),
    #[error("the simulator run gave no frame with a detected ring to take ROIs from")]
    NoRois,
    #[error("invalid bench option {name} = {value}: {allowed}")]
    Option {
        name: &'static str,
        value: String,
        allowed: &'static str,
    },
}

/// Options of a benchmark.
#[derive(Debug, Clone)]
pub struct BenchOptions {
    /// Model files to time (each in tract, and in onnxruntime when available).
    pub models: Vec<PathBuf>,
    /// Timed repetitions per measurement (after `warmup` untimed ones).
    pub iterations: usize,
    pub warmup: usize,
    /// Frames of the s-path simulator run that supplies the ROIs.
    pub frames: u64,
    pub seed: u64,
    /// The Python interpreter with onnxruntime; `None` skips onnxruntime.
    pub python: Option<PathBuf>,
}

/// Median and 90th percentile of a set of timings, in milliseconds.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct Timing {
    pub median_ms: f64,
    pub p90_ms: f64,
    pub samples: usize,
}

impl Timing {
    /// From per-call durations in seconds.
    pub fn from_seconds(mut s: Vec<f64>) -> Timing {
        assert!(!s.is_empty(), "no timings");
        s.sort_by(f64::total_cmp);
        let at = |q: f64| s[((s.len() - 1) as f64 * q).round() as usize] * 1e3;
        Timing {
            median_ms: at(0.5),
            p90_ms: at(0.9),
            samples: s.len(),
        }
    }
}

/// One model's inference cost.
#[derive(Debug, Clone, Serialize)]
pub struct ModelBench {
    pub model: String,
    pub input_side: usize,
    pub file_bytes: u64,
    /// tract, the network alone (input tensor ready), as the detector plans it.
    pub tract: Timing,
    /// How many of the network's convolutions that plan runs channel-last.
    pub rewrite: Rewrite,
    /// tract's own plan of the same file on the same input (no channel-last rewrite), timed call
    /// by call alternately with `tract` so that both see the same machine.
    pub tract_default: Timing,
    /// How many convolutions tract's own plan runs channel-last.
    pub tract_default_rewrite: Rewrite,
    /// onnxruntime, one thread, same input; `None` when unavailable.
    pub onnxruntime: Option<Timing>,
    /// Why onnxruntime was not timed.
    pub onnxruntime_note: Option<String>,
    /// tract ÷ onnxruntime medians (the figure to bring down).
    pub ratio: Option<f64>,
    /// Largest difference between the two runtimes' outputs on the same input.
    pub max_abs_diff: Option<f64>,
}

/// Per-stage cost of the tracking loop on real ROIs, the first model's detector.
#[derive(Debug, Clone, Serialize)]
pub struct StageBench {
    pub rois: usize,
    pub resize_normalise: Timing,
    pub cnn_network: Timing,
    pub refine: Timing,
    /// The whole CNN detector on one ROI (resize, network, refinement).
    pub cnn_detect: Timing,
    pub traditional_detect: Timing,
    /// The CNN over the sliding windows of one full frame (the search when the marker is lost).
    pub search_full_frame: Timing,
    pub search_windows: usize,
    /// The network alone on the search's windows: one run per window, summed.
    pub search_network_sequential: Timing,
    /// The same windows as one batch [N, 3, S, S] through a plan made for that batch size;
    /// `None` (with the reason) when the graph cannot be re-planned with a batch dimension.
    pub search_network_batched: Option<Timing>,
    pub search_batched_note: Option<String>,
    /// One localiser update (angles, range, adaptive particle filter with N = 2000).
    pub localiser_update: Timing,
    /// Wall time of the whole pipeline per processed frame in the simulator run (render excluded).
    pub pipeline_per_frame: Timing,
    /// The whole loop per frame as the service's pipeline thread runs it on 1080p YUYV (the
    /// ROIs converted, the search's colour pass, detector, controller, localiser, the record),
    /// the CNN with the default search budget: tracking frames and search frames.
    pub loop_tracking: Timing,
    pub loop_search: Timing,
    /// Search frames with `search_budget = 0` (every window every frame).
    pub loop_search_every_window: Timing,
    /// Frames the loop converted from YUYV as a whole before the pipeline looked at it, the
    /// conversion alone (what converting only the looked-at pixels saves on each frame).
    pub convert_whole_frame: Timing,
}

/// Everything `ptzloc bench` measured.
#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    pub threads: usize,
    pub models: Vec<ModelBench>,
    pub stages: StageBench,
}

/// Times `a` and `b` alternately, call by call, so that a noisy machine slows both alike; the
/// order flips every call (a b, b a, …), so that neither always runs in the other's wake.
fn time_pair(
    n: usize,
    warmup: usize,
    mut a: impl FnMut(),
    mut b: impl FnMut(),
) -> (Timing, Timing) {
    for _ in 0..warmup {
        a();
        b();
    }
    let (mut sa, mut sb) = (Vec::with_capacity(n), Vec::with_capacity(n));
    let time = |f: &mut dyn FnMut(), into: &mut Vec<f64>| {
        let t = Instant::now();
        f();
        into.push(t.elapsed().as_secs_f64());
    };
    for i in 0..n {
        if i % 2 == 0 {
            time(&mut a, &mut sa);
            time(&mut b, &mut sb);
        } else {
            time(&mut b, &mut sb);
            time(&mut a, &mut sa);
        }
    }
    (Timing::from_seconds(sa), Timing::from_seconds(sb))
}

fn time_it(n: usize, warmup: usize, mut f: impl FnMut()) -> Timing {
    for _ in 0..warmup {
        f();
    }
    let mut s = Vec::with_capacity(n);
    for _ in 0..n {
        let t = Instant::now();
        f();
        s.push(t.elapsed().as_secs_f64());
    }
    Timing::from_seconds(s)
}

/// Frames and ROIs from a short closed-loop run on the s-path with the CNN driving.
fn sample_rois(o: &BenchOptions) -> Result<(Vec<RgbImage>, Vec<RgbImage>, Timing), BenchError> {
    let scenario = Scenario::builtin("s-path", o.seed).map_err(SimError::from)?;
    let mut so = SimOptions {
        seed: o.seed,
        frames: Some(o.frames),
        detector: DetectorChoice::Cnn,
        output_filter: RangeFilter::ApfEccentric,
        keep_frames: true,
        ..SimOptions::default()
    };
    so.config.detect.cnn.model = o.models.first().cloned();
    let run = runner::run(&scenario, &so, |_, _| {})?;
    let per_frame: Vec<f64> = run
        .frames
        .iter()
        .filter(|f| f.processed)
        .map(|f| f.pipeline_wall_s)
        .collect();
    let side = ControllerParams::default().roi_px;
    let mut rois = Vec::new();
    let mut frames = Vec::new();
    for (index, img) in &run.saved_frames {
        let Some(rec) = run.frames.iter().find(|f| f.index == *index) else {
            continue;
        };
        if let Some(d) = rec.detection {
            let roi = roi_around(d.ellipse.u, d.ellipse.v, img.width(), img.height(), side);
            rois.push(roi.crop(img));
            if frames.len() < 4 {
                frames.push(img.clone());
            }
        }
    }
    if rois.is_empty() || per_frame.is_empty() {
        return Err(BenchError::NoRois);
    }
    Ok((rois, frames, Timing::from_seconds(per_frame)))
}

/// The Python program that times onnxruntime: argv = model, raw f32 input file, side, n, warmup.
const ORT_SCRIPT: &str = r#"
import json, sys, time
import numpy as np
import onnxruntime as ort
path, raw, side, n, warm = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5])
so = ort.SessionOptions()
so.intra_op_num_threads = 1
so.inter_op_num_threads = 1
so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
sess = ort.InferenceSession(path, so, providers=["CPUExecutionProvider"])
x = np.fromfile(raw, dtype="<f4").reshape(1, 3, side, side)
name = sess.get_inputs()[0].name
for _ in range(warm):
    sess.run(None, {name: x})
ts = []
for _ in range(n):
    t = time.perf_counter()
    y = sess.run(None, {name: x})[0]
    ts.append(time.perf_counter() - t)
print(json.dumps({"seconds": ts, "output": [float(v) for v in y.reshape(-1)],
                  "version": ort.__version__}))
"#;

/// Times `model` in onnxruntime on `input` (the tract input tensor's values).
fn time_onnxruntime(
    python: &Path,
    model: &Path,
    input: &[f32],
    side: usize,
    o: &BenchOptions,
) -> Result<(Timing, Vec<f64>), String> {
    let dir = std::env::temp_dir().join(format!("ptzloc-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let raw = dir.join("input.f32");
    let bytes: Vec<u8> = input.iter().flat_map(|v| v.to_le_bytes()).collect();
    std::fs::write(&raw, bytes).map_err(|e| format!("{}: {e}", raw.display()))?;
    let out = std::process::Command::new(python)
        .arg("-c")
        .arg(ORT_SCRIPT)
        .arg(model)
        .arg(&raw)
        .arg(side.to_string())
        .arg(o.iterations.to_string())
        .arg(o.warmup.to_string())
        .env("OMP_NUM_THREADS", "1")
        .output();
    let _ = std::fs::remove_dir_all(&dir);
    let out = out.map_err(|e| format!("cannot run {}: {e}", python.display()))?;
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        let last = err.lines().last().unwrap_or("").trim().to_string();
        return Err(format!("{} failed: {last}", python.display()));
    }
    let v: serde_json::Value = serde_json::from_slice(&out.stdout)
        .map_err(|e| format!("unreadable answer from onnxruntime: {e}"))?;
    let secs: Vec<f64> = v["seconds"]
        .as_array()
        .map(|a| a.iter().filter_map(|x| x.as_f64()).collect())
        .unwrap_or_default();
    let outv: Vec<f64> = v["output"]
        .as_array()
        .map(|a| a.iter().filter_map(|x| x.as_f64()).collect())
        .unwrap_or_default();
    if secs.is_empty() {
        return Err("onnxruntime returned no timings".into());
    }
    Ok((Timing::from_seconds(secs), outv))
}

fn bench_model(
    path: &Path,
    roi: &RgbImage,
    o: &BenchOptions,
) -> Result<(ModelBench, CnnDetector), BenchError> {
    let det = CnnDetector::new(CnnParams {
        model: Some(path.to_path_buf()),
        ..CnnParams::default()
    })?;
    let model_err = |e: tract_onnx::prelude::TractError| DetectError::Model {
        path: path.display().to_string(),
        problem: e.to_string(),
    };
    let input = det.input_tensor(roi);
    let values: Vec<f32> = input
        .to_plain_array_view::<f32>()
        .map_err(model_err)?
        .iter()
        .copied()
        .collect();
    let tract_out = det.run_input(input.clone()).map_err(model_err)?;
    let own_plan = CnnDetector::with_layout(
        CnnParams {
            model: Some(path.to_path_buf()),
            ..CnnParams::default()
        },
        Layout::TractDefault,
    )?;
    let (tract, tract_default) = time_pair(
        o.iterations,
        o.warmup,
        || {
            let _ = det.run_input(input.clone());
        },
        || {
            let _ = own_plan.run_input(input.clone());
        },
    );
    let side = det.input_side();
    let (onnxruntime, note, diff) = match &o.python {
        None => (
            None,
            Some("not asked for (--no-onnxruntime)".to_string()),
            None,
        ),
        Some(py) => match time_onnxruntime(py, path, &values, side, o) {
            Ok((t, out)) => {
                let d = out
                    .iter()
                    .zip(&tract_out)
                    .map(|(a, b)| (a - b).abs())
                    .fold(0.0, f64::max);
                (Some(t), None, Some(d))
            }
            Err(e) => (None, Some(e), None),
        },
    };
    let mb = ModelBench {
        model: path.display().to_string(),
        input_side: side,
        file_bytes: std::fs::metadata(path).map(|m| m.len()).unwrap_or(0),
        ratio: onnxruntime.map(|t| tract.median_ms / t.median_ms),
        tract,
        rewrite: det.rewrite(),
        tract_default,
        tract_default_rewrite: own_plan.rewrite(),
        onnxruntime,
        onnxruntime_note: note,
        max_abs_diff: diff,
    };
    Ok((mb, det))
}

/// Times one run of `inputs` stacked into a batch, through a plan optimised for that batch size.
fn batched_time(
    path: &Path,
    side: usize,
    inputs: &[tract_onnx::prelude::Tensor],
    reps: usize,
) -> Result<Timing, String> {
    use tract_onnx::prelude::*;
    let n = inputs.len();
    let (plan, _) = tract_onnx::onnx()
        .model_for_path(path)
        .and_then(|m| plan_for_cpu(m, &[n, 3, side, side], Layout::ChannelsLast))
        .map_err(|e| format!("cannot plan a batch of {n}: {e}"))?;
    let mut data: Vec<f32> = Vec::with_capacity(n * 3 * side * side);
    for t in inputs {
        data.extend(
            t.to_plain_array_view::<f32>()
                .map_err(|e| e.to_string())?
                .iter(),
        );
    }
    let batch = Tensor::from_shape(&[n, 3, side, side], &data).map_err(|e| e.to_string())?;
    plan.run(tvec!(batch.clone().into()))
        .map_err(|e| format!("batched run failed: {e}"))?;
    Ok(time_it(reps, 1, || {
        let _ = plan.run(tvec!(batch.clone().into()));
    }))
}

/// Runs the benchmark (minutes at most with the defaults); `progress` gets one line per step.
pub fn run(o: &BenchOptions, mut progress: impl FnMut(&str)) -> Result<BenchReport, BenchError> {
    if o.models.is_empty() {
        return Err(BenchError::Option {
            name: "model",
            value: "(none)".into(),
            allowed: "at least one ONNX file",
        });
    }
    if o.iterations == 0 || o.frames < 10 {
        return Err(BenchError::Option {
            name: if o.iterations == 0 {
                "iterations"
            } else {
                "frames"
            },
            value: if o.iterations == 0 {
                "0".into()
            } else {
                o.frames.to_string()
            },
            allowed: "iterations at least 1, frames at least 10",
        });
    }
    progress(&format!(
        "simulating {} frames of s-path for real ROIs",
        o.frames
    ));
    let (rois, frames, pipeline_per_frame) = sample_rois(o)?;
    let mut models = Vec::new();
    let mut first: Option<CnnDetector> = None;
    for m in &o.models {
        progress(&format!("timing {}", m.display()));
        let (mb, det) = bench_model(m, &rois[0], o)?;
        models.push(mb);
        if first.is_none() {
            first = Some(det);
        }
    }
    let mut det = first.expect("at least one model");
    progress("timing the stages on the sampled ROIs");
    let n = o.iterations;
    let cycle = |k: &mut usize| {
        let i = *k % rois.len();
        *k += 1;
        i
    };
    let mut k = 0;
    let resize_normalise = time_it(n, o.warmup, || {
        let _ = det.input_tensor(&rois[cycle(&mut k)]);
    });
    let tensors: Vec<_> = rois.iter().map(|r| det.input_tensor(r)).collect();
    let mut k = 0;
    let cnn_network = time_it(n, o.warmup, || {
        let _ = det.run_input(tensors[cycle(&mut k)].clone());
    });
    let raw: Vec<_> = rois
        .iter()
        .map(|r| det.infer(r).ok().map(|(_, e)| e))
        .collect();
    let colour = CnnParams::default().led_colour;
    let rp = CnnParams::default().refine_params;
    let mut k = 0;
    let refine = time_it(n, o.warmup, || {
        let i = cycle(&mut k);
        if let Some(e) = &raw[i] {
            let _ = refine_ellipse(&rois[i], e, colour, &rp);
        }
    });
    let mut k = 0;
    let cnn_detect = time_it(n, o.warmup, || {
        let _ = det.detect(&rois[cycle(&mut k)]);
    });
    let mut trad = TraditionalDetector::new(TraditionalParams::default())?;
    let mut k = 0;
    let traditional_detect = time_it(n, o.warmup, || {
        let _ = trad.detect(&rois[cycle(&mut k)]);
    });
    let cp = ControllerParams::default();
    let (w, h) = frames[0].dimensions();
    let windows = sliding_windows(w, h, cp.roi_px, cp.window_overlap_px);
    let reps = (n / 10).max(3);
    let mut k = 0;
    let pixels: Vec<crate::capture::convert::Pixels> =
        frames.iter().cloned().map(Into::into).collect();
    let search_full_frame = time_it(reps, 1, || {
        let f = &pixels[k % pixels.len()];
        k += 1;
        let _ = crate::pipeline::search::detect_in_rois(&mut det, f, &windows);
    });
    // Is one batched run of the windows faster than one run per window?
    let crops: Vec<_> = windows
        .iter()
        .map(|r| det.input_tensor(&r.crop(&frames[0])))
        .collect();
    let search_network_sequential = time_it(reps, 1, || {
        for t in &crops {
            let _ = det.run_input(t.clone());
        }
    });
    let (search_network_batched, search_batched_note) =
        match batched_time(&o.models[0], det.input_side(), &crops, reps) {
            Ok(t) => (Some(t), None),
            Err(e) => (None, Some(e)),
        };
    let lp = LocaliserParams::paper(w as f64, h as f64, 12.5);
    let mut loc =
        Localiser::new(lp, RangeFilter::ApfEccentric, o.seed).map_err(SimError::Estimate)?;
    let pose = crate::types::PtzPose {
        pan_rad: 0.1,
        tilt_rad: 0.05,
        zoom_state: 3,
        zoom_pos: 3.0,
    };
    let dets: Vec<_> = rois.iter().filter_map(|r| det.detect(r)).collect();
    let mut t = 0.0;
    let mut k = 0;
    let localiser_update = time_it(n, o.warmup, || {
        t += 0.08;
        let d = dets.get(cycle(&mut k) % dets.len().max(1));
        let _ = loc.update(t, &pose, d);
    });
    progress("the whole loop on 1080p YUYV frames (tracking, search)");
    let frames = insn::record_s_path_yuyv(o.frames.clamp(24, 96), o.seed)?;
    let mut cfg = insn::config_for("cnn", Some(&o.models[0]))?;
    let timed = |cfg: &crate::config::Config| -> Result<(Vec<f64>, Vec<f64>), BenchError> {
        let (mut tracking, mut search) = (Vec::new(), Vec::new());
        let mut t0 = Instant::now();
        let mut k = 0;
        insn::whole_loop(&frames, cfg, |m| {
            if m == insn::MARK_FRAME {
                t0 = Instant::now();
                return;
            }
            k += 1;
            // The first frames plan tract's memory.
            if k > 2 {
                let into = if m == insn::MARK_SEARCH {
                    &mut search
                } else {
                    &mut tracking
                };
                into.push(t0.elapsed().as_secs_f64());
            }
        })?;
        Ok((tracking, search))
    };
    let (tracking, search) = timed(&cfg)?;
    cfg.controller.search_budget = 0;
    let (_, search_all) = timed(&cfg)?;
    let some = |v: Vec<f64>| Timing::from_seconds(if v.is_empty() { vec![f64::NAN] } else { v });
    let (fw, fh) = frames[0].3;
    let mut k = 0;
    let convert_whole_frame = time_it(reps, 1, || {
        let f = &frames[k % frames.len()];
        k += 1;
        let _ = crate::capture::convert::to_rgb(
            crate::capture::convert::PixelFormat::Yuyv,
            fw,
            fh,
            0,
            crate::capture::convert::YuvMatrix::Bt709,
            &f.2,
        );
    });
    Ok(BenchReport {
        threads: 1,
        models,
        stages: StageBench {
            rois: rois.len(),
            resize_normalise,
            cnn_network,
            refine,
            cnn_detect,
            traditional_detect,
            search_full_frame,
            search_windows: windows.len(),
            search_network_sequential,
            search_network_batched,
            search_batched_note,
            localiser_update,
            pipeline_per_frame,
            loop_tracking: some(tracking),
            loop_search: some(search),
            loop_search_every_window: some(search_all),
            convert_whole_frame,
        },
    })
}

impl BenchReport {
    /// The human-readable tables.
    pub fn to_text(&self) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let _ = writeln!(
            s,
            "CNN per ROI, network only, {} thread (median / p90 ms)",
            self.threads
        );
        let _ = writeln!(
            s,
            "{:<40} {:>6} {:>9} {:>8} {:>17} {:>17} {:>17} {:>9} {:>10}",
            "model",
            "input",
            "size KiB",
            "NHWC",
            "tract",
            "tract default",
            "onnxruntime",
            "tract/ort",
            "max |diff|"
        );
        let ms = |t: Timing| format!("{:.2} / {:.2}", t.median_ms, t.p90_ms);
        for m in &self.models {
            let _ = writeln!(
                s,
                "{:<40} {:>6} {:>9.0} {:>8} {:>17} {:>17} {:>17} {:>9} {:>10}",
                m.model,
                m.input_side,
                m.file_bytes as f64 / 1024.0,
                format!(
                    "{}|{}/{}",
                    m.rewrite.channel_last,
                    m.tract_default_rewrite.channel_last,
                    m.rewrite.convolutions
                ),
                ms(m.tract),
                ms(m.tract_default),
                m.onnxruntime.map(ms).unwrap_or_else(|| "-".into()),
                m.ratio
                    .map(|r| format!("{r:.2}"))
                    .unwrap_or_else(|| "-".into()),
                m.max_abs_diff
                    .map(|d| format!("{d:.1e}"))
                    .unwrap_or_else(|| "-".into()),
            );
            if let Some(n) = &m.onnxruntime_note {
                let _ = writeln!(s, "  onnxruntime: {n}");
            }
        }
        let _ = writeln!(
            s,
            "(NHWC: convolutions run channel-last in the detector's plan | in tract's own plan, of \
             all; tract default: the same file in tract's own plan, timed alternately with it)"
        );
        let st = &self.stages;
        let _ = writeln!(
            s,
            "\nStages on {} ROIs of 448 px from the s-path run (median / p90 ms)",
            st.rois
        );
        let rows = [
            ("resize + normalise (448 -> S)", st.resize_normalise),
            ("CNN network", st.cnn_network),
            ("sub-pixel refinement", st.refine),
            ("CNN detector, whole", st.cnn_detect),
            ("traditional detector", st.traditional_detect),
            ("localiser update (APF, N=2000)", st.localiser_update),
            ("pipeline per processed frame (sim)", st.pipeline_per_frame),
        ];
        for (name, t) in rows {
            let _ = writeln!(s, "{name:<40} {:>8.3} / {:.3}", t.median_ms, t.p90_ms);
        }
        let _ = writeln!(
            s,
            "{:<40} {:>8.2} / {:.2}",
            format!("search of a full frame ({} windows)", st.search_windows),
            st.search_full_frame.median_ms,
            st.search_full_frame.p90_ms
        );
        let _ = writeln!(
            s,
            "{:<40} {:>8.2} / {:.2}",
            format!("  network, {} windows one by one", st.search_windows),
            st.search_network_sequential.median_ms,
            st.search_network_sequential.p90_ms
        );
        match (&st.search_network_batched, &st.search_batched_note) {
            (Some(t), _) => {
                let _ = writeln!(
                    s,
                    "{:<40} {:>8.2} / {:.2}",
                    format!("  network, {} windows as one batch", st.search_windows),
                    t.median_ms,
                    t.p90_ms
                );
            }
            (None, Some(n)) => {
                let _ = writeln!(s, "  network, batched: {n}");
            }
            _ => {}
        }
        let _ = writeln!(
            s,
            "\nThroughput of the pipeline alone (render excluded): {:.0} frames/s tracking (median \
             frame), {:.1} frames/s while searching a whole frame with the CNN",
            1e3 / st.pipeline_per_frame.median_ms.max(1e-6),
            1e3 / st.search_full_frame.median_ms.max(1e-6)
        );
        let _ = writeln!(
            s,
            "\nThe whole loop per frame, 1080p YUYV in, the CNN (median / p90 ms, frames)"
        );
        for (name, t) in [
            ("tracking frame", st.loop_tracking),
            ("search frame (search_budget = 2)", st.loop_search),
            ("search frame (every window)", st.loop_search_every_window),
            ("(converting a whole frame, alone)", st.convert_whole_frame),
        ] {
            let _ = writeln!(
                s,
                "{name:<40} {:>8.2} / {:.2}  ({})",
                t.median_ms, t.p90_ms, t.samples
            );
        }
        let _ = writeln!(
            s,
            "search frame / tracking frame: {:.2} (budget 2), {:.2} (every window)",
            st.loop_search.median_ms / st.loop_tracking.median_ms,
            st.loop_search_every_window.median_ms / st.loop_tracking.median_ms
        );
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn timing_median_and_p90_of_known_values() {
        // 1..=11 ms: median 6 ms, p90 at index round(10 * 0.9) = 9 -> 10 ms.
        let t = Timing::from_seconds((1..=11).rev().map(|k| k as f64 * 1e-3).collect());
        assert!((t.median_ms - 6.0).abs() < 1e-9, "{t:?}");
        assert!((t.p90_ms - 10.0).abs() < 1e-9, "{t:?}");
        assert_eq!(t.samples, 11);
    }

    #[test]
    fn empty_model_list_is_an_option_error() {
        let o = BenchOptions {
            models: vec![],
            iterations: 5,
            warmup: 1,
            frames: 20,
            seed: 1,
            python: None,
        };
        assert!(matches!(
            run(&o, |_| {}),
            Err(BenchError::Option { name: "model", .. })
        ));
    }
}
