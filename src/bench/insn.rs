//! Instructions per frame of the whole loop on the box's architecture, counted under emulation
//! (`ptzloc bench --insn-count`), per CPU model. Timings under qemu mean nothing; instruction
//! counts do, and they compare models, detectors and CPUs for the target.
//!
//! Two halves:
//! - [`workload`] (`ptzloc bench --insn-marks`, run by the aarch64 binary under qemu): loads a
//!   recorded folder (frames and their PTZ poses), encodes each frame as the YUYV a capture device
//!   delivers, then for each frame does what the service's pipeline thread does with it — the
//!   pipeline's step (the ROIs converted from YUYV, the search's colour pass, the detector, the
//!   controller, the localiser) and the output record of its estimate, serialised — between two
//!   marks; the end mark says whether it was a tracking frame (one ROI) or a search frame. A mark
//!   is a `write(-1, NULL, MARK)` system call: it fails with EBADF and costs nothing, and the qemu
//!   plugin in `tools/qemu-insn` records the instruction count at each one.
//! - [`run`] (on this machine): records a short simulator run of the S path in which the marker is
//!   out of sight for a while (so that some frames are searched), runs the aarch64 binary under
//!   `qemu-aarch64 -cpu CPU -plugin` once per CPU, detector and model, and reports the mean and
//!   the largest count of each kind of frame.

use crate::bench::BenchError;
use crate::capture::convert::{rgb_to_yuyv, PixelFormat, Pixels, YuvMatrix};
use crate::config::Config;
use crate::detect::DetectorKind;
use crate::output::{Record, RecordInput};
use crate::pipeline::Pipeline;
use crate::sim::runner::{self, DetectorChoice, SimOptions};
use crate::sim::scenario::Scenario;
use crate::types::{Frame, PtzPose};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::process::Command;

/// A frame's start; its end as a tracking frame, or as a search frame.
pub const MARK_FRAME: u64 = 3;
pub const MARK_TRACKING: u64 = 4;
pub const MARK_SEARCH: u64 = 5;
/// Frames at the start left out of the figures: tract plans its memory on its first runs.
const WARM_UP_FRAMES: usize = 2;
/// The CPU models counted by default: Raspberry Pi 4 (Cortex-A72), Raspberry Pi 5 (Cortex-A76),
/// and for a Jetson Orin's Cortex-A78AE the closest this qemu has, the Neoverse-N1 (an A76
/// derivative with the same Armv8.2 extensions the A78 has: FP16 arithmetic, dot product).
pub const CPUS: [&str; 3] = ["cortex-a72", "cortex-a76", "neoverse-n1"];

/// Tells an instruction-counting emulator where the program is (no effect natively).
pub fn mark(id: u64) {
    // SAFETY: write(2) on an invalid descriptor with a null buffer fails with EBADF without
    // touching memory; the call is only a signal to the emulator's system-call hook.
    unsafe {
        libc::write(-1, std::ptr::null(), id as usize);
    }
}

fn opt_err(name: &'static str, value: impl ToString, allowed: &'static str) -> BenchError {
    BenchError::Option {
        name,
        value: value.to_string(),
        allowed,
    }
}

/// A recorded frame: index, time, the YUYV a capture device would deliver, size, PTZ pose.
pub type YuyvFrame = (u64, f64, Vec<u8>, (u32, u32), PtzPose);

/// The frames [`run`] wrote to `dir`: `loop.jsonl` names each YUYV file with its size, time
/// and pose (raw YUYV, so that nothing is decoded or encoded under the emulator).
pub fn load_yuyv(dir: &Path) -> Result<Vec<YuyvFrame>, BenchError> {
    let bad = |e: String| {
        opt_err(
            "--frames-dir",
            e,
            "a folder `ptzloc bench --insn-count` wrote",
        )
    };
    let index = dir.join("loop.jsonl");
    let text =
        std::fs::read_to_string(&index).map_err(|e| bad(format!("{}: {e}", index.display())))?;
    let mut frames = Vec::new();
    for line in text.lines().filter(|l| !l.trim().is_empty()) {
        let v: serde_json::Value =
            serde_json::from_str(line).map_err(|e| bad(format!("{}: {e}", index.display())))?;
        let num = |k: &str| v[k].as_f64().ok_or_else(|| bad(format!("{line}: no {k}")));
        let file = v["file"]
            .as_str()
            .ok_or_else(|| bad(format!("{line}: no file")))?;
        let data = std::fs::read(dir.join(file)).map_err(|e| bad(format!("{file}: {e}")))?;
        let pose = PtzPose {
            pan_rad: num("pan_rad")?,
            tilt_rad: num("tilt_rad")?,
            zoom_state: num("zoom_pos")?.round().clamp(0.0, 255.0) as u8,
            zoom_pos: num("zoom_pos")?,
        };
        let size = (num("width")? as u32, num("height")? as u32);
        frames.push((num("index")? as u64, num("t_mono_s")?, data, size, pose));
    }
    Ok(frames)
}

/// Writes `frames` to `dir` as [`load_yuyv`] reads them.
pub fn save_yuyv(dir: &Path, frames: &[YuyvFrame]) -> std::io::Result<()> {
    std::fs::create_dir_all(dir)?;
    let mut index = String::new();
    for (k, t, data, (w, h), pose) in frames {
        let file = format!("{k:06}.yuyv");
        std::fs::write(dir.join(&file), data)?;
        index.push_str(
            &serde_json::json!({"file": file, "t_mono_s": t, "index": k, "width": w, "height": h,
                "pan_rad": pose.pan_rad, "tilt_rad": pose.tilt_rad, "zoom_pos": pose.zoom_pos})
            .to_string(),
        );
        index.push('\n');
    }
    std::fs::write(dir.join("loop.jsonl"), index)
}

/// [`record_s_path`] as YUYV.
pub fn record_s_path_yuyv(n: u64, seed: u64) -> Result<Vec<YuyvFrame>, BenchError> {
    Ok(record_s_path(n, seed)?
        .into_iter()
        .map(|(k, t, img, pose)| yuyv_frame(k, t, &img, pose))
        .collect())
}

fn yuyv_frame(index: u64, t_s: f64, rgb: &crate::types::RgbImage, pose: PtzPose) -> YuyvFrame {
    (
        index,
        t_s,
        rgb_to_yuyv(rgb, YuvMatrix::Bt709),
        rgb.dimensions(),
        pose,
    )
}

/// The S path's first `n` frames as the camera saw them, with the marker out of sight for the
/// middle third (so that the search runs): (index, time, frame, pose) of each processed frame.
pub fn record_s_path(
    n: u64,
    seed: u64,
) -> Result<Vec<(u64, f64, crate::types::RgbImage, PtzPose)>, BenchError> {
    let scenario = Scenario::builtin("s-path", seed).map_err(runner::SimError::from)?;
    let third = n as f64 / 12.5 / 3.0;
    let so = SimOptions {
        seed,
        frames: Some(n),
        detector: DetectorChoice::Traditional,
        keep_frames: true,
        marker_hidden_s: Some((third, 2.0 * third)),
        ..SimOptions::default()
    };
    let sim = runner::run(&scenario, &so, |_, _| {})?;
    Ok(sim
        .saved_frames
        .into_iter()
        .filter_map(|(k, img)| {
            let f = sim.frames.iter().find(|f| f.index == k)?;
            Some((k, f.t_s, img, f.pose?))
        })
        .collect())
}

/// The whole loop over `frames` as the service's pipeline thread runs it, with the pipeline
/// `cfg` builds: `at(MARK_FRAME)` before each frame's work, `at(MARK_TRACKING)` or
/// `at(MARK_SEARCH)` after it. The capture thread's part (the buffer kept as captured) is
/// outside.
pub fn whole_loop(
    frames: &[YuyvFrame],
    cfg: &Config,
    mut at: impl FnMut(u64),
) -> Result<(), BenchError> {
    let Some(&(_, _, _, (w, h), _)) = frames.first() else {
        return Err(opt_err("--frames-dir", "no frames", "at least one frame"));
    };
    let mut pipeline = Pipeline::from_config(cfg, w, h, 12.5, 1)
        .map_err(|e| opt_err("pipeline", e, "a pipeline the configuration builds"))?;
    for (index, t_s, yuyv, _, pose) in frames {
        let image = Pixels::capture(PixelFormat::Yuyv, w, h, 0, YuvMatrix::Bt709, yuyv)
            .map_err(|e| opt_err("--frames-dir", e, "frames of one size"))?;
        let frame = Frame {
            index: *index,
            t_s: *t_s,
            image,
        };
        at(MARK_FRAME);
        let step = pipeline.step(&frame, pose);
        if let Some(e) = &step.estimate {
            let r = Record::new(
                &cfg.site,
                RecordInput {
                    estimate: e,
                    pose,
                    frame_index: frame.index,
                    mode: step.mode,
                    wall: std::time::UNIX_EPOCH,
                    reset_counter: step.reset_counter,
                },
            );
            std::hint::black_box(serde_json::to_string(&r).unwrap_or_default());
        }
        at(if step.rois.len() >= 2 {
            MARK_SEARCH
        } else {
            MARK_TRACKING
        });
    }
    Ok(())
}

/// The default configuration with `detector` ("traditional" or "cnn", with `model`).
pub fn config_for(detector: &str, model: Option<&Path>) -> Result<Config, BenchError> {
    let mut cfg = Config::default();
    cfg.detect.detector = match detector {
        "traditional" => DetectorKind::Traditional,
        "cnn" => DetectorKind::Cnn,
        other => return Err(opt_err("--detector", other, "traditional or cnn")),
    };
    cfg.detect.cnn.model = model.map(Path::to_path_buf);
    Ok(cfg)
}

/// The marked loop over the recorded folder `dir` (run under qemu by [`run`]): `detector` is
/// "traditional" or "cnn" (with `model`). Returns the frames processed.
pub fn workload(dir: &Path, detector: &str, model: Option<&Path>) -> Result<usize, BenchError> {
    let cfg = config_for(detector, model)?;
    let frames = load_yuyv(dir)?;
    whole_loop(&frames, &cfg, mark)?;
    Ok(frames.len())
}

/// One measured row: a CPU model, a detector (and model), and its frames by kind.
#[derive(Debug, Clone, Serialize)]
pub struct InsnRow {
    pub cpu: String,
    pub detector: String,
    pub model: Option<String>,
    pub tracking: FrameCounts,
    pub search: FrameCounts,
    /// The whole process under qemu (start-up, model load, decoding the frames included).
    pub instructions_total: u64,
}

/// Instructions per frame of one kind.
#[derive(Debug, Clone, Default, Serialize)]
pub struct FrameCounts {
    pub frames: usize,
    pub mean: f64,
    pub max: u64,
}

/// Where the emulator and its plugin are.
#[derive(Debug, Clone)]
pub struct InsnOptions {
    pub binary: PathBuf,
    pub plugin: PathBuf,
    pub qemu: String,
    pub sysroot: PathBuf,
    pub models: Vec<PathBuf>,
    pub cpus: Vec<String>,
    pub frames: u64,
    pub seed: u64,
}

/// Per-frame counts from the plugin's file: (tracking, search, process total), the first
/// [`WARM_UP_FRAMES`] frames left out.
fn parse_marks(text: &str) -> Option<(Vec<u64>, Vec<u64>, u64)> {
    let mut total = None;
    let mut start: Option<u64> = None;
    let (mut tracking, mut search) = (Vec::new(), Vec::new());
    let mut seen = 0;
    for line in text.lines() {
        let f: Vec<&str> = line.split_whitespace().collect();
        match f.as_slice() {
            ["mark", m, n] => {
                let (m, n): (u64, u64) = (m.parse().ok()?, n.parse().ok()?);
                match m {
                    MARK_FRAME => start = Some(n),
                    MARK_TRACKING | MARK_SEARCH => {
                        let a = start.take()?;
                        seen += 1;
                        if seen > WARM_UP_FRAMES {
                            let v = if m == MARK_TRACKING {
                                &mut tracking
                            } else {
                                &mut search
                            };
                            v.push(n.checked_sub(a)?);
                        }
                    }
                    _ => {}
                }
            }
            ["total", n] => total = n.parse().ok(),
            _ => {}
        }
    }
    Some((tracking, search, total?))
}

fn counts(v: &[u64]) -> FrameCounts {
    FrameCounts {
        frames: v.len(),
        mean: if v.is_empty() {
            0.0
        } else {
            v.iter().sum::<u64>() as f64 / v.len() as f64
        },
        max: v.iter().copied().max().unwrap_or(0),
    }
}

/// Runs the counts: a recorded S path (the marker out of sight for its middle third, so that
/// the search runs), then each CPU, detector and model under qemu.
pub fn run(o: &InsnOptions, mut progress: impl FnMut(&str)) -> Result<Vec<InsnRow>, BenchError> {
    for (name, p) in [
        ("--aarch64-binary", &o.binary),
        ("--qemu-plugin", &o.plugin),
    ] {
        if !p.is_file() {
            return Err(opt_err(name, p.display(), "an existing file"));
        }
    }
    progress("simulating the S path for real frames");
    let recorded = record_s_path_yuyv(o.frames, o.seed)?;
    if recorded.is_empty() {
        return Err(BenchError::NoRois);
    }
    let dir = std::env::temp_dir().join(format!("ptzloc-insn-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    save_yuyv(&dir, &recorded).map_err(|e| opt_err("temp", e, "a writable temp folder"))?;
    let mut cases: Vec<(&str, Option<PathBuf>)> = vec![("traditional", None)];
    for m in &o.models {
        cases.push(("cnn", Some(m.clone())));
    }
    let mut rows = Vec::new();
    for cpu in &o.cpus {
        for (det, model) in &cases {
            progress(&format!(
                "counting {det}{} on {} frames under {} -cpu {cpu}",
                model
                    .as_ref()
                    .map(|m| format!(" ({})", m.display()))
                    .unwrap_or_default(),
                recorded.len(),
                o.qemu
            ));
            let out = dir.join("counts.txt");
            let _ = std::fs::remove_file(&out);
            let mut c = Command::new(&o.qemu);
            c.args(["-cpu", cpu])
                .arg("-plugin")
                .arg(format!("{},out={}", o.plugin.display(), out.display()))
                .arg("-L")
                .arg(&o.sysroot)
                .arg(&o.binary)
                .args(["bench", "--insn-marks", "--frames-dir"])
                .arg(&dir)
                .args(["--detector", det])
                .env("RAYON_NUM_THREADS", "1");
            if let Some(m) = model {
                c.arg("--model").arg(m);
            }
            let st = c.output().map_err(|e| {
                opt_err("--qemu", format!("{}: {e}", o.qemu), "qemu-aarch64 on PATH")
            })?;
            if !st.status.success() {
                return Err(opt_err(
                    "--aarch64-binary",
                    format!(
                        "{} failed: {}",
                        o.binary.display(),
                        String::from_utf8_lossy(&st.stderr)
                    ),
                    "an aarch64 ptzloc that runs under qemu",
                ));
            }
            let text = std::fs::read_to_string(&out).unwrap_or_default();
            let (tracking, search, total) = parse_marks(&text).ok_or_else(|| {
                opt_err(
                    "--qemu-plugin",
                    format!("no marks in {}", out.display()),
                    "tools/qemu-insn's plugin (libptzloc_qemu_insn.so)",
                )
            })?;
            rows.push(InsnRow {
                cpu: cpu.clone(),
                detector: det.to_string(),
                model: model.as_ref().map(|m| m.display().to_string()),
                tracking: counts(&tracking),
                search: counts(&search),
                instructions_total: total,
            });
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
    Ok(rows)
}

/// The table.
pub fn to_text(rows: &[InsnRow]) -> String {
    let mut s = String::from(
        "aarch64 instructions per frame of the whole loop (the pipeline thread's work on a 1080p \
         YUYV frame, and the output record), counted under qemu; mean (largest) over the frames\n\n\
         | CPU | detector | model | tracking frame | search frame | process total |\n\
         |---|---|---|---|---|---|\n",
    );
    let m = |c: &FrameCounts| {
        if c.frames == 0 {
            "–".to_string()
        } else {
            format!(
                "{:.1} M ({:.1} M), {} frames",
                c.mean / 1e6,
                c.max as f64 / 1e6,
                c.frames
            )
        }
    };
    for r in rows {
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} | {:.0} M |\n",
            r.cpu,
            r.detector,
            r.model.as_deref().unwrap_or("–"),
            m(&r.tracking),
            m(&r.search),
            r.instructions_total as f64 / 1e6
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn marks_file_parses_and_a_native_mark_is_harmless() {
        let text = "mark 3 0\nmark 4 10\nmark 3 10\nmark 5 30\nmark 3 100\nmark 4 150\n\
                    mark 3 150\nmark 5 400\nmark 3 400\nmark 4 460\ntotal 999\n";
        let (t, s, total) = parse_marks(text).unwrap();
        // The first two frames are the warm-up.
        assert_eq!((t, s, total), (vec![50, 60], vec![250], 999));
        assert_eq!(
            parse_marks("mark 4 100\ntotal 400\n"),
            None,
            "an end without a start"
        );
        assert_eq!(parse_marks("mark 3 100\n"), None, "no total");
        // Natively the mark is a failing write: nothing happens.
        mark(MARK_FRAME);
    }

    /// The workload runs natively on a folder [`save_yuyv`] wrote: every frame processed.
    #[test]
    fn the_workload_processes_a_saved_folder() {
        let dir = std::env::temp_dir().join(format!("ptzloc-insn-test-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let pose = PtzPose {
            pan_rad: 0.0,
            tilt_rad: 0.1,
            zoom_state: 0,
            zoom_pos: 0.0,
        };
        let frames: Vec<YuyvFrame> = (0..12u64)
            .map(|k| {
                let mut img =
                    crate::types::RgbImage::from_pixel(640, 480, image::Rgb([30, 30, 30]));
                if !(4..10).contains(&k) {
                    for (x, y, p) in img.enumerate_pixels_mut() {
                        let r = ((x as f64 - 320.0).powi(2) + (y as f64 - 240.0).powi(2)).sqrt();
                        if (r - 30.0).abs() < 2.5 {
                            *p = image::Rgb([40, 230, 60]);
                        }
                    }
                }
                yuyv_frame(k, k as f64 * 0.08, &img, pose)
            })
            .collect();
        save_yuyv(&dir, &frames).unwrap();
        let back = load_yuyv(&dir).unwrap();
        assert_eq!(back.len(), 12);
        assert_eq!(back[3].2, frames[3].2);
        assert_eq!((back[3].0, back[3].3), (3, (640, 480)));
        assert_eq!(workload(&dir, "traditional", None).unwrap(), 12);
        assert!(workload(&dir, "sift", None).is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
