//! `ptzloc bench`: per-stage timings, the CNN beside onnxruntime, PTZ I/O, aarch64 instruction
//! counts.

use super::{fail, print, EXIT_FAILURE, EXIT_NOINPUT, EXIT_USAGE};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(clap::Args)]
pub(crate) struct BenchArgs {
    /// Model files to time (default: the shipped ellipse_cnn.onnx and, beside it,
    /// ellipse_cnn.int8.onnx when present).
    #[arg(long = "model", value_name = "FILE.onnx")]
    models: Vec<PathBuf>,
    /// Timed runs per measurement.
    #[arg(long, default_value_t = 200)]
    iterations: usize,
    /// Untimed runs before each measurement.
    #[arg(long, default_value_t = 20)]
    warmup: usize,
    /// Frames of the s-path simulator run that supplies real ROIs.
    #[arg(long, default_value_t = 80)]
    frames: u64,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// The Python interpreter that has onnxruntime (e.g. models/train's virtual environment).
    #[arg(long, value_name = "PYTHON", default_value = "python3")]
    python: PathBuf,
    /// Skip the onnxruntime comparison.
    #[arg(long)]
    no_onnxruntime: bool,
    /// Only measure how long PTZ I/O holds up the frame loop, per protocol.
    #[arg(long)]
    ptz_io_only: bool,
    /// Seconds of frame loop per protocol for the PTZ I/O measurement.
    #[arg(long, default_value_t = 5.0)]
    ptz_io_seconds: f64,
    /// Print the figures as one JSON document.
    #[arg(long)]
    json: bool,
    /// Count aarch64 instructions per frame of the whole loop (a tracking and a search frame,
    /// from the capture's YUYV to the output record): run BINARY (an aarch64 ptzloc) under
    /// qemu-aarch64 with the instruction-counting plugin, per --cpu, once for the traditional
    /// detector and once per --model, on --frames frames of the S path (see .ci/aarch64.sh).
    #[arg(long, value_name = "BINARY")]
    insn_count: Option<PathBuf>,
    /// The CPU models for --insn-count (qemu's -cpu), comma-separated.
    #[arg(
        long = "cpu",
        value_name = "CPU,…",
        value_delimiter = ',',
        default_value = "cortex-a72,cortex-a76,neoverse-n1"
    )]
    cpus: Vec<String>,
    /// The plugin for --insn-count (tools/qemu-insn: target/release/libptzloc_qemu_insn.so).
    #[arg(
        long,
        value_name = "FILE.so",
        default_value = "tools/qemu-insn/target/release/libptzloc_qemu_insn.so"
    )]
    qemu_plugin: PathBuf,
    /// The emulator for --insn-count.
    #[arg(long, default_value = "qemu-aarch64")]
    qemu: String,
    /// The target's library root for the emulator (-L).
    #[arg(long, default_value = "/usr/aarch64-linux-gnu")]
    sysroot: PathBuf,
    /// (Run under the emulator by --insn-count.) The marked workload on the recorded folder
    /// --frames-dir.
    #[arg(long, hide = true)]
    insn_marks: bool,
    #[arg(long, hide = true, value_name = "DIR")]
    frames_dir: Option<PathBuf>,
    #[arg(long, hide = true, default_value = "cnn")]
    detector: String,
}

pub(crate) fn bench(a: BenchArgs) -> ExitCode {
    use ptzloc::bench::{self, BenchError, BenchOptions};
    if a.insn_marks {
        let Some(dir) = &a.frames_dir else {
            return fail(EXIT_USAGE, "--insn-marks needs --frames-dir DIR");
        };
        return match ptzloc::bench::insn::workload(
            dir,
            &a.detector,
            a.models.first().map(|p| p.as_path()),
        ) {
            Ok(_) => ExitCode::SUCCESS,
            Err(e) => fail(EXIT_FAILURE, e),
        };
    }
    if let Some(binary) = &a.insn_count {
        let o = ptzloc::bench::insn::InsnOptions {
            binary: binary.clone(),
            plugin: a.qemu_plugin.clone(),
            qemu: a.qemu.clone(),
            sysroot: a.sysroot.clone(),
            models: a.models.clone(),
            cpus: a.cpus.clone(),
            frames: a.frames,
            seed: a.seed,
        };
        let rows = match ptzloc::bench::insn::run(&o, |s| eprintln!("bench: {s}")) {
            Ok(r) => r,
            Err(e @ BenchError::Option { .. }) => return fail(EXIT_USAGE, e),
            Err(e) => return fail(EXIT_FAILURE, e),
        };
        let text = if a.json {
            serde_json::to_string_pretty(&serde_json::json!({ "aarch64_instructions": rows }))
                .unwrap_or_default()
                + "\n"
        } else {
            ptzloc::bench::insn::to_text(&rows)
        };
        return print(&text);
    }
    if !(a.ptz_io_seconds > 0.0 && a.ptz_io_seconds <= 600.0) {
        return fail(EXIT_USAGE, "--ptz-io-seconds: above 0 and at most 600");
    }
    eprintln!("bench: PTZ I/O, {} s per protocol", a.ptz_io_seconds);
    let ptz_io = match ptzloc::bench::ptz::run(a.ptz_io_seconds, 25.0) {
        Ok(r) => r,
        Err(e) => return fail(EXIT_FAILURE, e),
    };
    if a.ptz_io_only {
        let text = if a.json {
            serde_json::to_string_pretty(&serde_json::json!({ "ptz_io": ptz_io }))
                .unwrap_or_default()
                + "\n"
        } else {
            ptzloc::bench::ptz::to_text(&ptz_io)
        };
        return print(&text);
    }
    let models = if a.models.is_empty() {
        match bench::default_models() {
            Some(m) => m,
            None => {
                return fail(
                    EXIT_NOINPUT,
                    "no model file found; pass --model FILE.onnx (see models/MODEL_CARD.md)",
                )
            }
        }
    } else {
        a.models.clone()
    };
    let opts = BenchOptions {
        models,
        iterations: a.iterations,
        warmup: a.warmup,
        frames: a.frames,
        seed: a.seed,
        python: (!a.no_onnxruntime).then(|| a.python.clone()),
    };
    let report = match bench::run(&opts, |line| eprintln!("bench: {line}")) {
        Ok(r) => r,
        Err(e @ BenchError::Option { .. }) => return fail(EXIT_USAGE, e),
        Err(e @ BenchError::Detect(_)) => return fail(EXIT_NOINPUT, e),
        Err(e) => return fail(EXIT_FAILURE, e),
    };
    let text = if a.json {
        let mut v = serde_json::to_value(&report).unwrap_or_default();
        v["ptz_io"] = serde_json::to_value(&ptz_io).unwrap_or_default();
        serde_json::to_string_pretty(&v).unwrap_or_default() + "\n"
    } else {
        report.to_text() + "\n" + &ptzloc::bench::ptz::to_text(&ptz_io)
    };
    print(&text)
}
