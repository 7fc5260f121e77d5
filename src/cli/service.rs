//! `ptzloc run`, `ptzloc check-config` and `ptzloc capture-check`: the appliance service, its
//! configuration, and its capture device.

use super::{fail, EXIT_CONFIG, EXIT_FAILURE, EXIT_USAGE};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(clap::Args)]
pub(crate) struct CaptureCheckArgs {
    /// The capture device.
    #[arg(long, value_name = "PATH", default_value = "/dev/video0")]
    device: PathBuf,
    /// YUYV | UYVY | NV12 | RGB3 | MJPG (default: the first the device offers).
    #[arg(long, value_name = "FOURCC")]
    format: Option<String>,
    #[arg(long, default_value_t = 640)]
    width: u32,
    #[arg(long, default_value_t = 480)]
    height: u32,
    #[arg(long, default_value_t = 30)]
    fps: u32,
    /// Frames to grab; the bars are measured on the last.
    #[arg(long, default_value_t = 5)]
    frames: usize,
    /// Number of equal vertical bars to measure (8 for 75 % colour bars).
    #[arg(long, default_value_t = 8)]
    bars: u32,
    /// Seconds to wait for the frames.
    #[arg(long, default_value_t = 10.0)]
    timeout: f64,
    /// Then set the driver's "Percentage of Dropped Buffers" control (vivid) to 100 for 1.5 s:
    /// the source must time out without reopening and deliver again afterwards.
    #[arg(long)]
    stall_test: bool,
    /// Then press the driver's "Disconnect" control (vivid): the source must report the loss and
    /// deliver frames again within --reopen-timeout once the device is back.
    #[arg(long)]
    unplug_test: bool,
    /// Seconds from the disconnect to the reopened device's frames.
    #[arg(long, default_value_t = 30.0)]
    reopen_timeout: f64,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
pub(crate) struct RunArgs {
    /// The configuration file. Without it: $PTZLOC_CONFIG, then /boot/firmware/ptzloc.toml, then
    /// /etc/ptzloc/ptzloc.toml; none found exits 78 (never the simulator by default). Given more
    /// than once, each later file's keys replace the earlier ones' (a calibration or survey
    /// fragment laid over the base).
    #[arg(long, value_name = "FILE")]
    config: Vec<PathBuf>,
    /// Also write every processed frame (JPEG) and frames.jsonl (time, pose) to DIR; replay it
    /// with [source] kind = "files".
    #[arg(long, value_name = "DIR")]
    record: Option<PathBuf>,
    /// Print the commented default configuration and exit.
    #[arg(long)]
    print_default_config: bool,
}

#[derive(clap::Args)]
pub(crate) struct CheckConfigArgs {
    /// The configuration file to check; several are layered as `run --config A --config B` does.
    #[arg(required = true, num_args = 1.., value_name = "FILE")]
    files: Vec<PathBuf>,
    /// Print the resolved values as JSON (radians, absolute paths) instead of the input TOML.
    #[arg(long)]
    json: bool,
}

pub(crate) fn capture_check(a: CaptureCheckArgs) -> ExitCode {
    use ptzloc::capture::convert::PixelFormat;
    let format = match a.format.as_deref().map(|f| (f, PixelFormat::parse(f))) {
        None => None,
        Some((_, Some(f))) => Some(f),
        Some((f, None)) => {
            return fail(
                EXIT_USAGE,
                format!("--format {f:?}: expected YUYV, UYVY, NV12, RGB3 or MJPG"),
            )
        }
    };
    if !(a.timeout > 0.0 && a.reopen_timeout > 0.0) {
        return fail(EXIT_USAGE, "--timeout, --reopen-timeout: positive seconds");
    }
    let o = ptzloc::capture::check::CheckOptions {
        device: a.device,
        format,
        width: a.width,
        height: a.height,
        fps: a.fps,
        frames: a.frames,
        bars: a.bars,
        timeout_s: a.timeout,
        stall_test: a.stall_test,
        unplug_test: a.unplug_test,
        reopen_timeout_s: a.reopen_timeout,
    };
    #[cfg(feature = "v4l2")]
    {
        let r = ptzloc::capture::check::run(&o);
        if a.json {
            println!("{}", serde_json::to_string(&r).unwrap_or_default());
        } else {
            println!(
                "{}: {} {}x{} stride {} at {:.1} fps ({}), {} frames in {:.2} s",
                r.device,
                r.format.as_deref().unwrap_or("-"),
                r.width,
                r.height,
                r.stride,
                r.fps,
                r.matrix.as_deref().unwrap_or("-"),
                r.frames,
                r.seconds
            );
            for (i, b) in r.bars.iter().enumerate() {
                println!("bar {i}: R {:5.1} G {:5.1} B {:5.1}", b[0], b[1], b[2]);
            }
            if let Some(s) = &r.stall {
                println!("stall: {s:?}");
            }
            if let Some(u) = &r.unplug {
                println!("unplug: {u:?}");
            }
            println!("status: {}", r.status);
            for f in &r.failures {
                println!("FAILED: {f}");
            }
        }
        if r.failures.is_empty() {
            ExitCode::SUCCESS
        } else {
            ExitCode::from(EXIT_FAILURE)
        }
    }
    #[cfg(not(feature = "v4l2"))]
    {
        let _ = (o, a.json);
        fail(
            EXIT_FAILURE,
            "this ptzloc was built without V4L2 support (cargo feature `v4l2`)",
        )
    }
}

pub(crate) fn run_service(a: RunArgs, started: std::time::Instant) -> ExitCode {
    use ptzloc::service::{self, log, ServiceError};
    if a.print_default_config {
        print!("{}", ptzloc::config::DEFAULT_CONFIG);
        return ExitCode::SUCCESS;
    }
    let config_err = |e: &dyn std::fmt::Display| {
        log::log(log::Level::Error, &format!("configuration: {e}"));
        ExitCode::from(EXIT_CONFIG)
    };
    let paths = match a.config.is_empty() {
        false => a.config,
        true => match ptzloc::config::find(None) {
            Ok(p) => vec![p],
            Err(e) => return config_err(&e),
        },
    };
    let cfg = match ptzloc::config::load_layered(&paths) {
        Ok(c) => c,
        Err(e) => return config_err(&e),
    };
    let names: Vec<String> = paths.iter().map(|p| p.display().to_string()).collect();
    log::log(
        log::Level::Info,
        &format!("configuration {}", names.join(" + ")),
    );
    let opts = service::RunOptions {
        record: a.record,
        process_start: Some(started),
    };
    match service::run(cfg, opts) {
        Ok(_) => ExitCode::SUCCESS,
        Err(ServiceError::Config(e)) => config_err(&e),
        Err(e @ ServiceError::Start(_)) => {
            log::log(log::Level::Error, &e.to_string());
            ExitCode::from(EXIT_FAILURE)
        }
    }
}

pub(crate) fn check_config(a: CheckConfigArgs) -> ExitCode {
    let cfg = match ptzloc::config::load_layered(&a.files) {
        Ok(c) => c,
        Err(e) => return fail(EXIT_CONFIG, e),
    };
    let text = if a.json {
        serde_json::to_string_pretty(&cfg).unwrap_or_default()
    } else {
        match ptzloc::config::to_input_toml(&cfg) {
            Ok(t) => t,
            Err(e) => return fail(EXIT_FAILURE, e),
        }
    };
    let names: Vec<String> = a.files.iter().map(|p| p.display().to_string()).collect();
    println!("# {}: valid\n{text}", names.join(" + "));
    ExitCode::SUCCESS
}
