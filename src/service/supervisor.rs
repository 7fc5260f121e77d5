//! The main thread while the service runs: systemd (`READY=1`, `STATUS=`, `WATCHDOG=1` only while
//! every stage's loop keeps turning), the health report, the status page's service state, and
//! the wait for a stop signal or the end of a finite source.

use super::log::{self, Level};
use super::telemetry::Telemetry;
use super::threads::Common;
use crate::output::status::{ServiceState, StageState, StatusBoard};
use crate::ptz::worker::ThreadedWorker;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// Sends a notification to systemd (nothing outside systemd); a failure is logged once a window.
pub fn notify(states: &[sd_notify::NotifyState]) {
    if let Err(e) = sd_notify::notify(states) {
        log::log_keyed(
            Level::Warning,
            "notify",
            &format!("cannot notify systemd: {e}"),
        );
    }
}

/// The supervisor's memory between turns.
struct Watch {
    started: f64,
    last_ping: f64,
    last_status: String,
    last_status_t: f64,
    was_healthy: bool,
    first_frame_logged: bool,
    camera_failing: bool,
}

/// Tells systemd the service is ready, then supervises until `stop_signal` or the source ends.
pub fn supervise(
    c: &Common,
    worker: Option<&ThreadedWorker>,
    board: &StatusBoard,
    camera_name: &str,
    stop_signal: &AtomicBool,
    ready_after_s: f64,
) {
    notify(&[
        sd_notify::NotifyState::Ready,
        sd_notify::NotifyState::Status("started, waiting for frames"),
    ]);
    log::log(
        Level::Info,
        &format!("ready {ready_after_s:.2} s after start; camera: {camera_name}"),
    );
    let watchdog = sd_notify::watchdog_enabled();
    if let Some(w) = watchdog {
        log::log(
            Level::Info,
            &format!(
                "systemd watchdog: {:.1} s, pinged every half of it while healthy",
                w.as_secs_f64()
            ),
        );
    }
    let mut w = Watch {
        started: c.clock.now(),
        last_ping: f64::NEG_INFINITY,
        last_status: String::new(),
        last_status_t: f64::NEG_INFINITY,
        was_healthy: true,
        first_frame_logged: false,
        camera_failing: false,
    };
    while !stop_signal.load(Ordering::Relaxed) && !c.telemetry.source_ended.load(Ordering::Relaxed)
    {
        std::thread::sleep(Duration::from_millis(50));
        turn(c, &mut w, watchdog, worker, board, camera_name);
    }
}

/// One turn: health, watchdog ping, the camera's state, the page and `STATUS=`.
fn turn(
    c: &Common,
    w: &mut Watch,
    watchdog: Option<Duration>,
    worker: Option<&ThreadedWorker>,
    board: &StatusBoard,
    camera_name: &str,
) {
    let now = c.clock.now();
    let report = c.health.report();
    let healthy = report.iter().all(|r| r.2);
    if !healthy && w.was_healthy {
        let stalled: Vec<String> = report
            .iter()
            .filter(|r| !r.2)
            .map(|r| format!("{} ({:.1} s)", r.0, r.1))
            .collect();
        log::log(
            Level::Error,
            &format!(
                "stalled: {}; watchdog pings stop until it recovers",
                stalled.join(", ")
            ),
        );
    } else if healthy && !w.was_healthy {
        log::log(Level::Notice, "every stage is turning again");
    }
    w.was_healthy = healthy;
    if let Some(wd) = watchdog {
        if healthy && now - w.last_ping >= wd.as_secs_f64() / 2.0 {
            notify(&[sd_notify::NotifyState::Watchdog]);
            w.last_ping = now;
        }
    }
    let g = c.telemetry.gauges();
    if !w.first_frame_logged {
        if let Some(t) = g.first_frame_s {
            log::log(
                Level::Info,
                &format!("first frame processed {t:.2} s after start"),
            );
            w.first_frame_logged = true;
        }
    }
    let lock = g.mode.map(crate::output::lock_name).unwrap_or("starting");
    let cam = camera_state(w, worker, camera_name);
    let mut stages = std::collections::BTreeMap::new();
    for (s, (name, idle, ok)) in c.health.stages().iter().zip(report.iter()) {
        stages.insert(
            name.to_string(),
            StageState {
                healthy: *ok,
                idle_s: *idle,
                note: s.note(),
            },
        );
    }
    board.set_service(ServiceState {
        fps: g.fps,
        lock: lock.to_string(),
        frames: Telemetry::count(&c.telemetry.frames),
        estimates: Telemetry::count(&c.telemetry.estimates),
        healthy,
        uptime_s: now - w.started,
        stages,
        source: g.source_status.clone(),
        camera: cam.clone(),
        zoom_state: g.zoom_state,
        messages: log::recent(),
    });
    let mut status = format!(
        "{:.1} fps, {lock}, zoom {}",
        g.fps,
        g.zoom_state
            .map(|z| z.to_string())
            .unwrap_or_else(|| "?".into())
    );
    if !healthy {
        status.push_str(", STALLED");
    }
    if w.camera_failing {
        status.push_str(", camera not answering");
    }
    if let Some(n) = c
        .health
        .stages()
        .iter()
        .map(|s| s.note())
        .find(|n| !n.is_empty())
    {
        status.push_str(&format!(", {n}"));
    }
    if status != w.last_status && now - w.last_status_t >= 1.0 {
        notify(&[sd_notify::NotifyState::Status(&status)]);
        w.last_status_t = now;
        w.last_status = status;
    }
}

/// The camera in words, "not answering" after three failures in a row (logged when it changes).
fn camera_state(w: &mut Watch, worker: Option<&ThreadedWorker>, camera_name: &str) -> String {
    let Some(worker) = worker else {
        return camera_name.to_string();
    };
    let s = worker.stats();
    let failing = s.consecutive_failures >= 3;
    if failing != w.camera_failing {
        w.camera_failing = failing;
        if failing {
            log::log(
                Level::Warning,
                &format!(
                    "camera not answering: {}; retrying with backoff",
                    s.last_error.clone().unwrap_or_default()
                ),
            );
        } else {
            log::log(Level::Notice, "camera answering again");
        }
    }
    if failing {
        format!(
            "{camera_name}: not answering ({} failures: {})",
            s.consecutive_failures,
            s.last_error.unwrap_or_default()
        )
    } else {
        camera_name.to_string()
    }
}
