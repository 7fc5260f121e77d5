//! The `ptzloc` command line: parses, dispatches to the library, maps errors to exit codes.
//!
//! Exit codes: 0 success; 1 a run failed; 2 bad command line (clap); 65 bad input data (a
//! trajectory file that does not parse); 66 an input file that cannot be read; 73 an output that
//! cannot be written; 78 a bad configuration file (EX_CONFIG: the systemd unit names it in
//! RestartPreventExitStatus).

mod cli;

use clap::{Parser, Subcommand};
use cli::{bench, calibrate, camera, detect, service, sim, survey, synth};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "ptzloc",
    version,
    about = "One ground PTZ camera as a 3D localisation system for a robot carrying a circular LED ring"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the whole pipeline against the built-in simulator and print the accuracy report.
    Sim(sim::SimArgs),
    /// Run a detector on image files (an image of at most 448 px a side is one ROI; a larger one is
    /// searched with the sliding window).
    Detect(detect::DetectArgs),
    /// Write a synthetic training set (§III-C): images/NNNNNN.png and labels.jsonl.
    Synth(synth::SynthArgs),
    /// Time each stage on this machine, and the CNN in tract beside onnxruntime (one thread).
    Bench(bench::BenchArgs),
    /// A camera on loopback that speaks Panasonic AW (HTTP) or VISCA (UDP, TCP) byte for byte,
    /// backed by the simulator's virtual PTZ head; runs until interrupted.
    EmulateCamera(camera::EmulateArgs),
    /// The installer's tool for a real camera: query its position, move it, zoom, stop.
    Ptz(camera::PtzArgs),
    /// The appliance service: capture → detect → control → estimate → outputs, with systemd
    /// notifications and watchdog; stops cleanly on SIGTERM/SIGINT.
    Run(service::RunArgs),
    /// Validate a configuration file and print it back as complete input TOML (every key, the
    /// defaults included); --json prints the resolved values (SI units, absolute paths).
    CheckConfig(service::CheckConfigArgs),
    /// Open a V4L2 capture device the way `run` does, grab frames, print the negotiated format and
    /// the mean RGB of vertical bars (colour bars from a generator show wrong colours at once);
    /// exits 1 when a frame or an asked-for test did not come (needs the `v4l2` build feature).
    CaptureCheck(service::CaptureCheckArgs),
    /// Solve the camera's position, heading and mount level from the ring held at surveyed points
    /// (a points CSV and the trajectory log of that time); prints the [site] keys.
    Survey(survey::SurveyArgs),
    /// Measure the camera's HFOV and zoom position per zoom state, principal point, distortion and
    /// video latency through its own protocol and capture, from small moves at texture; prints the
    /// keys (optionally checked on the ring at a measured distance).
    Calibrate(calibrate::CalibrateArgs),
}

fn main() -> ExitCode {
    let started = std::time::Instant::now();
    let cli = Cli::parse();
    match cli.command {
        Command::Sim(a) => sim::sim(a),
        Command::Detect(a) => detect::detect(a),
        Command::Synth(a) => synth::synth(a),
        Command::Bench(a) => bench::bench(a),
        Command::EmulateCamera(a) => camera::emulate_camera(a),
        Command::Ptz(a) => camera::ptz_tool(a),
        Command::Run(a) => service::run_service(a, started),
        Command::CheckConfig(a) => service::check_config(a),
        Command::CaptureCheck(a) => service::capture_check(a),
        Command::Survey(a) => survey::survey(a),
        Command::Calibrate(a) => calibrate::calibrate(a),
    }
}
