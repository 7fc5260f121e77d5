//! How long the frame loop spends in PTZ I/O: each protocol's client runs on the worker thread
//! against the emulator on loopback in real time, while a 25 fps frame loop asks for the pose and
//! hands over a rate command every frame. Reported per protocol: the frame loop's time inside
//! those calls (median, p99, worst) and the transactions the worker managed.

use crate::clock::{Clock, MonotonicClock};
use crate::ptz::emulator::{EmulatedProtocol, Emulator, EmulatorConfig};
use crate::ptz::url::{open, CameraUrl, OpenOptions};
use crate::ptz::virtual_ptz::{VirtualPtz, VirtualPtzParams};
use crate::ptz::worker::{ThreadedWorker, WorkerParams};
use crate::ptz::{PtzCommand, PtzError};
use serde::Serialize;
use std::sync::Arc;
use std::time::{Duration, Instant};

#[derive(Debug, Clone, Serialize)]
pub struct PtzIoBench {
    pub protocol: String,
    pub frames: usize,
    pub frame_loop_us_median: f64,
    pub frame_loop_us_p99: f64,
    pub frame_loop_us_max: f64,
    pub commands_sent: u64,
    pub queries: u64,
    pub errors: u64,
    /// Age of the newest pose reply at the frame's time, median (ms).
    pub pose_age_ms_median: f64,
}

/// Runs the measurement for `seconds` per protocol.
pub fn run(seconds: f64, fps: f64) -> Result<Vec<PtzIoBench>, PtzError> {
    let mut out = Vec::new();
    for proto in [
        EmulatedProtocol::Panasonic,
        EmulatedProtocol::ViscaUdp,
        EmulatedProtocol::ViscaTcp,
    ] {
        let clock: Arc<dyn Clock> = Arc::new(MonotonicClock::new());
        let params = VirtualPtzParams::default();
        let states = params.zoom_table.hfov_rad.len();
        let head = VirtualPtz::new(params, clock.clone());
        let cfg = EmulatorConfig::new(proto, "127.0.0.1:0".parse().expect("literal"), states);
        let emu = Emulator::start(cfg, head)?;
        let url = CameraUrl::parse(&emu.url())?;
        let cam = open(&url, &OpenOptions::new(states), clock.clone())?;
        let worker = ThreadedWorker::spawn(cam, clock.clone(), WorkerParams::default())
            .map_err(|e| PtzError::Io(e.to_string()))?;
        let period = 1.0 / fps;
        let n = (seconds * fps).round().max(1.0) as usize;
        let mut spent = Vec::with_capacity(n);
        let mut ages = Vec::with_capacity(n);
        let t0 = clock.now();
        for k in 0..n {
            let t_frame = t0 + k as f64 * period;
            clock.sleep_until(t_frame);
            let rate = 0.2 * (k as f64 * 0.3).sin();
            let start = Instant::now();
            let pose = worker.pose_at(t_frame - 0.03);
            worker.submit(PtzCommand::PanTiltRate {
                pan_rad_s: rate,
                tilt_rad_s: -0.5 * rate,
            });
            spent.push(start.elapsed().as_secs_f64() * 1e6);
            let _ = pose;
            if let Some(t) = worker.latest_reply_t() {
                ages.push((clock.now() - t) * 1e3);
            }
        }
        let stats = worker.stats();
        worker.shutdown(Duration::from_secs(1));
        drop(emu);
        spent.sort_by(f64::total_cmp);
        ages.sort_by(f64::total_cmp);
        let q = |v: &[f64], f: f64| v.get(((v.len() - 1) as f64 * f).round() as usize).copied();
        out.push(PtzIoBench {
            protocol: proto.name().to_string(),
            frames: n,
            frame_loop_us_median: q(&spent, 0.5).unwrap_or(0.0),
            frame_loop_us_p99: q(&spent, 0.99).unwrap_or(0.0),
            frame_loop_us_max: spent.last().copied().unwrap_or(0.0),
            commands_sent: stats.commands_sent,
            queries: stats.queries,
            errors: stats.errors,
            pose_age_ms_median: if ages.is_empty() {
                f64::NAN
            } else {
                q(&ages, 0.5).unwrap_or(f64::NAN)
            },
        });
    }
    Ok(out)
}

/// The table as text.
pub fn to_text(rows: &[PtzIoBench]) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "PTZ I/O seen by the frame loop (worker thread, emulator on loopback, real time)"
    );
    let _ = writeln!(
        s,
        "{:<11} {:>7} {:>10} {:>10} {:>10} {:>9} {:>8} {:>7} {:>12}",
        "protocol",
        "frames",
        "median µs",
        "p99 µs",
        "max µs",
        "commands",
        "queries",
        "errors",
        "pose age ms"
    );
    for r in rows {
        let _ = writeln!(
            s,
            "{:<11} {:>7} {:>10.1} {:>10.1} {:>10.1} {:>9} {:>8} {:>7} {:>12.1}",
            r.protocol,
            r.frames,
            r.frame_loop_us_median,
            r.frame_loop_us_p99,
            r.frame_loop_us_max,
            r.commands_sent,
            r.queries,
            r.errors,
            r.pose_age_ms_median
        );
    }
    s
}
