//! `ptzloc run`: the appliance service.
//!
//! Threads (named, so `top -H` and the journal tell them apart):
//! - `capture`: the frame source → a one-frame slot (newest wins);
//! - `pipeline`: detect → control → estimate on the newest frame (stages `detect`, `control`,
//!   `estimate`, each with its own heartbeat);
//! - `ptz`: the PTZ worker (commands and position queries; never blocks the pipeline);
//! - `output`: trajectory log, UDP, MAVLink, the status board, `--record`;
//! - `status`: the status page's HTTP server;
//! - the main thread: systemd notifications (`READY=1`, `STATUS=`, `WATCHDOG=1` only while every
//!   stage's loop keeps turning, `STOPPING=1`), signals, the clean stop.
//!
//! Here: the wiring and the stop. The thread bodies are in [`threads`], the main thread's watch in
//! [`supervisor`], what they share in [`telemetry`], the frame slot in [`slot`], the source and
//! camera in [`source`], `--record` in [`recorder`].

pub mod health;
pub mod log;
pub mod recorder;
pub mod slot;
pub mod source;
pub mod supervisor;
pub mod telemetry;
pub mod threads;

use crate::clock::{Clock, MonotonicClock};
use crate::config::{Config, SourceConfig};
use crate::output::mavlink::MavlinkSink;
use crate::output::status::{StatusBoard, StatusServer};
use crate::output::trajlog::TrajectoryLog;
use crate::output::udp::UdpSink;
use crate::output::Sink;
use crate::pipeline::Pipeline;
use crate::ptz::limiter::Limited;
use crate::ptz::worker::{ThreadedWorker, WorkerParams};
use crate::types::StageId;
use health::Health;
use log::Level;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use supervisor::notify;
use telemetry::Telemetry;
use threads::Common;

/// Errors that end the service before or while starting.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// The configuration asks for something this box or build cannot do (exit 78).
    #[error("{0}")]
    Config(String),
    /// Starting failed (a port in use, a folder that cannot be written): exit 1, systemd retries.
    #[error("{0}")]
    Start(String),
}

/// Options from the command line.
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    /// Write frames (JPEG) and `frames.jsonl` here (`--record DIR`).
    pub record: Option<PathBuf>,
    /// When the process started (for the time-to-ready figure).
    pub process_start: Option<Instant>,
}

/// What a run did, for the last log line and for tests.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct RunSummary {
    pub ready_after_s: f64,
    pub first_frame_after_s: Option<f64>,
    pub frames: u64,
    pub estimates: u64,
    pub log_lines: u64,
    pub stop_took_s: f64,
    pub peak_rss_mib: Option<f64>,
}

/// Peak resident memory of this process (Linux `VmHWM`), MiB.
pub fn peak_rss_mib() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

/// The outputs of one run: the sinks (the status board among them), the board, and its server.
struct Outputs {
    sinks: Vec<Box<dyn Sink>>,
    board: StatusBoard,
    server: Option<StatusServer>,
}

/// The outputs the configuration names, opened before anything moves so that a bad folder or
/// port fails the start.
fn open_sinks(cfg: &Config, opts: &RunOptions, clock: &dyn Clock) -> Result<Outputs, ServiceError> {
    let start = |e: &dyn std::fmt::Display| ServiceError::Start(e.to_string());
    let mut sinks: Vec<Box<dyn Sink>> = Vec::new();
    if let Some(l) = &cfg.output.log {
        let t = TrajectoryLog::open(&l.dir, l.max_bytes, l.keep, l.flush_interval_s, clock.now())
            .map_err(|e| ServiceError::Start(format!("trajectory log: {e}")))?;
        if t.recovered_bytes > 0 {
            log::log(
                Level::Warning,
                &format!(
                    "{}: cut a torn last line ({} bytes) left by a power loss",
                    t.path().display(),
                    t.recovered_bytes
                ),
            );
        }
        sinks.push(Box::new(t));
    }
    if let Some(a) = cfg.output.udp {
        sinks.push(Box::new(UdpSink::open(a).map_err(|e| start(&e))?));
    }
    if let Some(m) = &cfg.output.mavlink {
        sinks.push(Box::new(MavlinkSink::open(m).map_err(|e| start(&e))?));
    }
    if let Some(d) = &opts.record {
        sinks.push(Box::new(recorder::Recorder::open(
            d,
            cfg.service.record_min_free_mb,
        )?));
    }
    let board = StatusBoard::default();
    sinks.push(Box::new(board.clone()));
    let server = match &cfg.status {
        Some(s) => {
            let limits = crate::output::http::Limits {
                max_connections: s.max_connections,
                max_header_bytes: s.max_header_bytes,
                idle_timeout: Duration::from_secs_f64(s.idle_timeout_s),
            };
            let log = |m: &str| log::log_keyed(Level::Warning, "status-server", m);
            let srv = StatusServer::start(s.listen, board.clone(), s.jpeg_quality, limits, log)
                .map_err(|e| start(&e))?;
            log::log(Level::Info, &format!("status page on http://{}/", srv.addr));
            Some(srv)
        }
        None => None,
    };
    Ok(Outputs {
        sinks,
        board,
        server,
    })
}

/// A named thread, or the start's error.
fn spawn(name: &str, f: impl FnOnce() + Send + 'static) -> Result<JoinHandle<()>, ServiceError> {
    std::thread::Builder::new()
        .name(name.into())
        .spawn(f)
        .map_err(|e| ServiceError::Start(format!("{name} thread: {e}")))
}

/// Processed frames waiting for the output stage, at most (about 1.3 s at 12.5 fps).
pub const OUTPUT_QUEUE: usize = 16;

/// Runs the service until SIGTERM/SIGINT (or the end of a finite source).
pub fn run(cfg: Config, opts: RunOptions) -> Result<RunSummary, ServiceError> {
    let process_start = opts.process_start.unwrap_or_else(Instant::now);
    let clock: Arc<dyn Clock> = Arc::new(MonotonicClock::new());
    let stop_signal = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
        signal_hook::flag::register(sig, stop_signal.clone())
            .map_err(|e| ServiceError::Start(format!("signal handler: {e}")))?;
    }
    log::log(
        Level::Info,
        &format!(
            "ptzloc {} starting: source {}, camera {}, detector {:?}",
            env!("CARGO_PKG_VERSION"),
            cfg.source.kind(),
            cfg.camera.url,
            cfg.detect.detector
        ),
    );
    let Outputs {
        sinks,
        board,
        server: status_server,
    } = open_sinks(&cfg, &opts, clock.as_ref())?;
    let built = source::build_source(&cfg, clock.clone())?;
    let replay = matches!(cfg.source, SourceConfig::Files { .. });
    let worker = match built.camera {
        Some(c) => {
            let limited = Limited::new(c, built.limits, clock.clone());
            let params = WorkerParams {
                poll_interval_s: cfg.camera.poll_interval_s,
                head_model: cfg.camera.head_model(),
                setup: cfg.camera.setup,
                ..WorkerParams::default()
            };
            Some(Arc::new(
                ThreadedWorker::spawn(Box::new(limited), clock.clone(), params)
                    .map_err(|e| ServiceError::Start(format!("PTZ thread: {e}")))?,
            ))
        }
        None => None,
    };
    let t_model = Instant::now();
    let mut pipeline = Pipeline::from_config(&cfg, built.width, built.height, built.fps, 1)
        .map_err(|e| ServiceError::Config(e.to_string()))?;
    log::log(
        Level::Info,
        &format!(
            "pipeline ready in {:.2} s: {}",
            t_model.elapsed().as_secs_f64(),
            serde_json::to_string(&pipeline.summary()).unwrap_or_default()
        ),
    );
    if let Some(w) = &worker {
        pipeline.set_command_period(w.command_period_s());
    }

    let common = Common {
        telemetry: Arc::new(Telemetry::default()),
        health: Health::new(&StageId::ALL, clock.clone(), cfg.service.stall_timeout_s),
        clock: clock.clone(),
        cfg: Arc::new(cfg),
    };
    let slot = Arc::new(slot::Slot::default());
    let (out_tx, out_rx) = mpsc::sync_channel(OUTPUT_QUEUE);
    let capture = {
        let (c, slot, source) = (common.clone(), slot.clone(), built.source);
        spawn("capture", move || threads::capture(c, source, slot, replay))?
    };
    let pipeline = {
        let (c, slot, w) = (common.clone(), slot.clone(), worker.clone());
        let size = (built.width, built.height);
        spawn("pipeline", move || {
            threads::pipeline(c, pipeline, slot, w, size, out_tx, process_start)
        })?
    };
    let output = {
        let c = common.clone();
        spawn("output", move || threads::output(c, sinks, out_rx))?
    };

    let ready_after_s = process_start.elapsed().as_secs_f64();
    supervisor::supervise(
        &common,
        worker.as_deref(),
        &board,
        &built.camera_name,
        &stop_signal,
        ready_after_s,
    );

    // The stop: the loops end, the camera is told to stop, the outputs drain and sync.
    let t_stop = Instant::now();
    notify(&[sd_notify::NotifyState::Stopping]);
    log::log(Level::Info, "stopping");
    common.telemetry.stop.store(true, Ordering::Relaxed);
    let _ = capture.join();
    let _ = pipeline.join();
    if let Some(w) = worker {
        match Arc::try_unwrap(w) {
            Ok(w) => {
                if !w.shutdown(Duration::from_millis(400)) {
                    log::log(Level::Warning, "the camera did not confirm the stop");
                }
            }
            Err(_) => log::log(Level::Warning, "PTZ worker still shared at stop"),
        }
    }
    let _ = output.join();
    drop(status_server);
    drop(built.emulator);
    let t = &common.telemetry;
    let summary = RunSummary {
        ready_after_s,
        first_frame_after_s: t.gauges().first_frame_s,
        frames: Telemetry::count(&t.frames),
        estimates: Telemetry::count(&t.estimates),
        log_lines: Telemetry::count(&t.log_lines),
        stop_took_s: t_stop.elapsed().as_secs_f64(),
        peak_rss_mib: peak_rss_mib(),
    };
    log::log(
        Level::Info,
        &format!(
            "stopped in {:.2} s: {} frames, {} estimates, {} log lines, {} frames skipped \
             ({} replaced in the slot), {} frames' outputs dropped, peak RSS {}",
            summary.stop_took_s,
            summary.frames,
            summary.estimates,
            summary.log_lines,
            Telemetry::count(&t.skipped),
            slot.dropped(),
            Telemetry::count(&t.output_dropped),
            summary
                .peak_rss_mib
                .map(|m| format!("{m:.0} MiB"))
                .unwrap_or_else(|| "?".into())
        ),
    );
    Ok(summary)
}
