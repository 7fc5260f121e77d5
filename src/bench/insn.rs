//! Instructions per tracking frame on the box's architecture, counted under emulation
//! (`ptzloc bench --insn-count`). Timings under qemu mean nothing; instruction counts do, and they
//! compare models (fp32 vs int8) and detectors for the target CPU.
//!
//! Two halves:
//! - [`workload`] (`ptzloc bench --insn-marks`, run by the aarch64 binary under qemu): loads ROIs
//!   from a folder, warms the detector up, then for each ROI does what a tracking frame does —
//!   the detector on the 448-px ROI and the localiser's update — between two marks. A mark is a
//!   `write(-1, NULL, MARK)` system call: it fails with EBADF and costs nothing, and the qemu
//!   plugin in `tools/qemu-insn` records the instruction count at each one.
//! - [`run`] (on this machine): takes real ROIs from a short simulator run, writes them out, runs
//!   the aarch64 binary under `qemu-aarch64 -plugin` once per model and detector, and reports
//!   (count at the end mark − count at the start mark) / frames.

use crate::bench::BenchError;
use crate::control::{roi_around, ControllerParams};
use crate::detect::cnn::{CnnDetector, CnnParams};
use crate::detect::traditional::{TraditionalDetector, TraditionalParams};
use crate::detect::Detector;
use crate::estimate::localiser::{Localiser, LocaliserParams, RangeFilter};
use crate::sim::runner::{self, DetectorChoice, SimOptions};
use crate::sim::scenario::Scenario;
use crate::types::{Detection, PtzPose};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::process::Command;

/// The marks around the measured loop.
pub const MARK_START: u64 = 1;
pub const MARK_END: u64 = 2;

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

/// The marked loop: `detector` is "traditional" or "cnn" (with `model`).
pub fn workload(
    rois_dir: &Path,
    detector: &str,
    model: Option<&Path>,
) -> Result<usize, BenchError> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(rois_dir)
        .map_err(|e| {
            opt_err(
                "--rois",
                format!("{}: {e}", rois_dir.display()),
                "a folder of ROI PNGs",
            )
        })?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "png"))
        .collect();
    files.sort();
    let rois: Vec<_> = files
        .iter()
        .map(|p| {
            image::open(p)
                .map(|i| i.to_rgb8())
                .map_err(|e| opt_err("--rois", format!("{}: {e}", p.display()), "PNG files"))
        })
        .collect::<Result<_, _>>()?;
    if rois.is_empty() {
        return Err(opt_err(
            "--rois",
            rois_dir.display(),
            "at least one ROI PNG",
        ));
    }
    let mut det: Box<dyn Detector> = match detector {
        "traditional" => Box::new(TraditionalDetector::new(TraditionalParams::default())?),
        "cnn" => Box::new(CnnDetector::new(CnnParams {
            model: model.map(Path::to_path_buf),
            ..CnnParams::default()
        })?),
        other => return Err(opt_err("--detector", other, "traditional or cnn")),
    };
    let side = rois[0].width() as f64;
    let mut loc = Localiser::new(
        LocaliserParams::paper(side, side, 12.5),
        RangeFilter::ApfEccentric,
        1,
    )
    .map_err(|e| opt_err("localiser", e, "valid parameters"))?;
    let pose = PtzPose {
        pan_rad: 0.1,
        tilt_rad: 0.2,
        zoom_state: 3,
        zoom_pos: 3.0,
    };
    // Warm-up outside the marks: tract's first run plans its memory.
    let d0 = det.detect(&rois[0]);
    let _ = loc.update(0.0, &pose, d0.as_ref());
    let mut found = 0;
    mark(MARK_START);
    for (k, roi) in rois.iter().enumerate() {
        let d: Option<Detection> = det.detect(roi);
        found += d.is_some() as usize;
        let _ = loc.update(0.08 * (k + 1) as f64, &pose, d.as_ref());
    }
    mark(MARK_END);
    Ok(found)
}

/// One measured row.
#[derive(Debug, Clone, Serialize)]
pub struct InsnRow {
    pub detector: String,
    pub model: Option<String>,
    pub frames: usize,
    pub instructions_per_frame: f64,
    /// The whole process under qemu (start-up, model load, warm-up included).
    pub instructions_total: u64,
}

/// Where the emulator and its plugin are.
#[derive(Debug, Clone)]
pub struct InsnOptions {
    pub binary: PathBuf,
    pub plugin: PathBuf,
    pub qemu: String,
    pub sysroot: PathBuf,
    pub models: Vec<PathBuf>,
    pub frames: u64,
    pub seed: u64,
}

fn parse_marks(text: &str) -> Option<(u64, u64, u64)> {
    let mut start = None;
    let mut end = None;
    let mut total = None;
    for line in text.lines() {
        let f: Vec<&str> = line.split_whitespace().collect();
        match f.as_slice() {
            ["mark", m, n] if *m == MARK_START.to_string() => start = n.parse().ok(),
            ["mark", m, n] if *m == MARK_END.to_string() => end = n.parse().ok(),
            ["total", n] => total = n.parse().ok(),
            _ => {}
        }
    }
    Some((start?, end?, total?))
}

/// Runs the counts: real ROIs from `frames` of the S path, then each detector/model under qemu.
pub fn run(o: &InsnOptions, mut progress: impl FnMut(&str)) -> Result<Vec<InsnRow>, BenchError> {
    for (name, p) in [
        ("--aarch64-binary", &o.binary),
        ("--qemu-plugin", &o.plugin),
    ] {
        if !p.is_file() {
            return Err(opt_err(name, p.display(), "an existing file"));
        }
    }
    progress("simulating the S path for real ROIs");
    let scenario = Scenario::builtin("s-path", o.seed).map_err(runner::SimError::from)?;
    let so = SimOptions {
        seed: o.seed,
        frames: Some(o.frames),
        detector: DetectorChoice::Traditional,
        keep_frames: true,
        ..SimOptions::default()
    };
    let sim = runner::run(&scenario, &so, |_, _| {})?;
    let dir = std::env::temp_dir().join(format!("ptzloc-insn-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).map_err(|e| opt_err("temp", e, "a writable temp folder"))?;
    let side = ControllerParams::default().roi_px;
    let mut n = 0;
    for (index, img) in &sim.saved_frames {
        let Some(d) = sim
            .frames
            .iter()
            .find(|f| f.index == *index)
            .and_then(|f| f.detection)
        else {
            continue;
        };
        let roi = roi_around(d.ellipse.u, d.ellipse.v, img.width(), img.height(), side).crop(img);
        roi.save(dir.join(format!("roi{n:04}.png")))
            .map_err(|e| opt_err("temp", e, "a writable temp folder"))?;
        n += 1;
    }
    if n == 0 {
        return Err(BenchError::NoRois);
    }
    let mut cases: Vec<(&str, Option<PathBuf>)> = vec![("traditional", None)];
    for m in &o.models {
        cases.push(("cnn", Some(m.clone())));
    }
    let mut rows = Vec::new();
    for (det, model) in cases {
        progress(&format!(
            "counting {det}{} on {n} ROIs under {}",
            model
                .as_ref()
                .map(|m| format!(" ({})", m.display()))
                .unwrap_or_default(),
            o.qemu
        ));
        let out = dir.join("counts.txt");
        let _ = std::fs::remove_file(&out);
        let mut c = Command::new(&o.qemu);
        c.arg("-plugin")
            .arg(format!("{},out={}", o.plugin.display(), out.display()))
            .arg("-L")
            .arg(&o.sysroot)
            .arg(&o.binary)
            .args(["bench", "--insn-marks", "--rois"])
            .arg(&dir)
            .args(["--detector", det])
            .env("RAYON_NUM_THREADS", "1");
        if let Some(m) = &model {
            c.arg("--model").arg(m);
        }
        let st = c
            .output()
            .map_err(|e| opt_err("--qemu", format!("{}: {e}", o.qemu), "qemu-aarch64 on PATH"))?;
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
        let (a, b, total) = parse_marks(&text).ok_or_else(|| {
            opt_err(
                "--qemu-plugin",
                format!("no marks in {}", out.display()),
                "tools/qemu-insn's plugin (libptzloc_qemu_insn.so)",
            )
        })?;
        rows.push(InsnRow {
            detector: det.into(),
            model: model.map(|m| m.display().to_string()),
            frames: n,
            instructions_per_frame: (b - a) as f64 / n as f64,
            instructions_total: total,
        });
    }
    let _ = std::fs::remove_dir_all(&dir);
    Ok(rows)
}

/// The table.
pub fn to_text(rows: &[InsnRow]) -> String {
    let mut s = String::from(
        "aarch64 instructions per tracking frame (detector on the 448 px ROI + localiser update), counted under qemu\n\n\
         | detector | model | frames | instructions per frame | process total |\n|---|---|---|---|---|\n",
    );
    for r in rows {
        s.push_str(&format!(
            "| {} | {} | {} | {:.2} M | {:.0} M |\n",
            r.detector,
            r.model.as_deref().unwrap_or("–"),
            r.frames,
            r.instructions_per_frame / 1e6,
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
        assert_eq!(
            parse_marks("mark 1 100\nmark 2 350\ntotal 400\n"),
            Some((100, 350, 400))
        );
        assert_eq!(parse_marks("mark 1 100\ntotal 400\n"), None);
        // Natively the mark is a failing write: nothing happens.
        mark(MARK_START);
    }
}
