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
    match send_notify(states) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => log::log_keyed(
            Level::Warning,
            "notify",
            "systemd's notify socket is full (nobody reads it): a notification was dropped",
        ),
        Err(e) => log::log_keyed(
            Level::Warning,
            "notify",
            &format!("cannot notify systemd: {e}"),
        ),
    }
}

/// sd_notify's datagram to `$NOTIFY_SOCKET` (a path, or `@name` in the abstract namespace), sent
/// without blocking: a manager that reads nothing fills the socket's queue, and a blocking send
/// would then hold the supervisor (and SIGTERM's handling) for as long. sd-notify's own `notify`
/// sends blocking, so only the message text (its `Display`) is taken from it.
fn send_notify(states: &[sd_notify::NotifyState]) -> std::io::Result<()> {
    use std::os::unix::ffi::OsStrExt;
    use std::os::unix::net::UnixDatagram;
    let Some(path) = std::env::var_os("NOTIFY_SOCKET").filter(|p| !p.is_empty()) else {
        return Ok(());
    };
    let msg: String = states.iter().map(|s| format!("{s}\n")).collect();
    let sock = UnixDatagram::unbound()?;
    sock.set_nonblocking(true)?;
    let sent = match path.as_bytes().strip_prefix(b"@") {
        #[cfg(target_os = "linux")]
        Some(name) => {
            use std::os::linux::net::SocketAddrExt;
            let addr = std::os::unix::net::SocketAddr::from_abstract_name(name)?;
            sock.send_to_addr(msg.as_bytes(), &addr)?
        }
        _ => sock.send_to(msg.as_bytes(), &path)?,
    };
    if sent != msg.len() {
        return Err(std::io::Error::new(
            std::io::ErrorKind::WriteZero,
            "incomplete notify datagram",
        ));
    }
    Ok(())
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
    behind: Behind,
    /// Frames whose outputs were dropped so far, and when that count last grew.
    output_dropped: (u64, f64),
}

/// Falling behind: the fraction of delivered frames that were never processed, over a window.
struct Behind {
    window_s: f64,
    fraction: f64,
    /// (time, frames processed, frames skipped), oldest first, spanning the window.
    samples: std::collections::VecDeque<(f64, u64, u64)>,
    /// The reason while degraded.
    now: Option<String>,
}

impl Behind {
    fn new(window_s: f64, fraction: f64) -> Self {
        Behind {
            window_s,
            fraction,
            samples: std::collections::VecDeque::new(),
            now: None,
        }
    }

    /// Takes the counters at `t`; returns a change of state: `Some(true)` fell behind (the
    /// reason is in `now`), `Some(false)` keeping up again. Judged only once the samples span a
    /// whole window (a slow first second is no fault) and frames came (a stalled source is the
    /// capture stage's fault, not this).
    fn update(&mut self, t: f64, processed: u64, skipped: u64) -> Option<bool> {
        // A sample every quarter second bounds the queue at 4 per second of window.
        if self.samples.back().is_none_or(|b| t - b.0 >= 0.25) {
            self.samples.push_back((t, processed, skipped));
        }
        while self.samples.len() > 1 && t - self.samples[1].0 >= self.window_s {
            self.samples.pop_front();
        }
        let &(t0, p0, s0) = self.samples.front()?;
        let span = t - t0;
        let (dp, ds) = (processed.saturating_sub(p0), skipped.saturating_sub(s0));
        if span + 1e-9 < self.window_s || dp + ds == 0 {
            return None;
        }
        let f = ds as f64 / (dp + ds) as f64;
        // Degraded above the fraction, recovered only below half of it: no flapping at the edge.
        let limit = if self.now.is_some() {
            0.5 * self.fraction
        } else {
            self.fraction
        };
        if f > limit {
            let was = self.now.is_some();
            self.now = Some(format!(
                "falling behind: {:.0} % of frames skipped over {:.0} s ({:.1} of {:.1} fps processed)",
                100.0 * f,
                span,
                dp as f64 / span,
                (dp + ds) as f64 / span
            ));
            (!was).then_some(true)
        } else {
            self.now.take().map(|_| false)
        }
    }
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
        behind: Behind::new(
            c.cfg.service.behind_window_s,
            c.cfg.service.behind_skip_fraction,
        ),
        output_dropped: (0, f64::NEG_INFINITY),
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
    let processed = Telemetry::count(&c.telemetry.frames);
    let skipped = Telemetry::count(&c.telemetry.skipped);
    match w.behind.update(now, processed, skipped) {
        Some(true) => log::log(
            Level::Warning,
            &format!("degraded: {}", w.behind.now.as_deref().unwrap_or_default()),
        ),
        Some(false) => log::log(Level::Notice, "keeping up again: every frame processed"),
        None => {}
    }
    let mut degraded: Vec<String> = w.behind.now.iter().cloned().collect();
    degraded.extend(
        g.output_faults
            .iter()
            .map(|f| format!("output failing: {f}")),
    );
    let dropped = Telemetry::count(&c.telemetry.output_dropped);
    if dropped > w.output_dropped.0 {
        w.output_dropped = (dropped, now);
    }
    if now - w.output_dropped.1 < c.cfg.service.behind_window_s {
        degraded.push(format!(
            "the output stage is behind: {dropped} frames' outputs dropped so far"
        ));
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
        frames: processed,
        skipped,
        degraded: degraded.clone(),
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
        let stalled: Vec<&str> = report.iter().filter(|r| !r.2).map(|r| r.0).collect();
        status.push_str(&format!(", STALLED: {}", stalled.join(", ")));
    }
    if w.camera_failing {
        status.push_str(", camera not answering");
    }
    for d in &degraded {
        status.push_str(&format!(", DEGRADED: {d}"));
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

#[cfg(test)]
mod tests {
    use super::Behind;

    /// 12.5 frames a second delivered; `processed_fps` of them processed, the rest skipped.
    fn feed(b: &mut Behind, from_s: f64, to_s: f64, processed_fps: f64, counts: &mut (f64, f64)) {
        let mut changes = Vec::new();
        let mut t = from_s;
        while t < to_s {
            t += 0.05;
            counts.0 += processed_fps * 0.05;
            counts.1 += (12.5 - processed_fps) * 0.05;
            if let Some(c) = b.update(t, counts.0 as u64, counts.1 as u64) {
                changes.push((t, c));
            }
        }
        assert!(changes.len() <= 1, "flapping: {changes:?}");
    }

    #[test]
    fn falling_behind_is_judged_over_a_whole_window() {
        let mut b = Behind::new(2.0, 0.5);
        let mut counts = (0.0, 0.0);
        // Keeping up: never degraded.
        feed(&mut b, 0.0, 5.0, 12.5, &mut counts);
        assert!(b.now.is_none());
        // 1 fps of 12.5: degraded once the window holds mostly the slow part, and said why.
        feed(&mut b, 5.0, 6.0, 1.0, &mut counts);
        assert!(b.now.is_none(), "half a window is not enough: {:?}", b.now);
        feed(&mut b, 6.0, 8.0, 1.0, &mut counts);
        let why = b.now.clone().expect("degraded");
        assert!(why.contains("92 % of frames skipped"), "{why}");
        // 6 of 12.5 processed (52 % skipped) is above half the threshold: still degraded; 10 of
        // 12.5 (20 % skipped) is below it: recovered.
        feed(&mut b, 8.0, 11.0, 6.0, &mut counts);
        assert!(b.now.is_some());
        feed(&mut b, 11.0, 14.0, 10.0, &mut counts);
        assert!(b.now.is_none(), "{:?}", b.now);
        // A fraction of 1 never degrades.
        let mut never = Behind::new(1.0, 1.0);
        let mut counts = (0.0, 0.0);
        feed(&mut never, 0.0, 5.0, 0.0, &mut counts);
        assert!(never.now.is_none());
    }
}
