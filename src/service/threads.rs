//! The bodies of the service's threads, one function each: `capture` (frame source → slot),
//! `pipeline` (slot → [`Pipeline::step`] → PTZ worker and outputs) and `output` (a loop over the
//! sinks).

use super::health::Health;
use super::log::{self, Level};
use super::slot::Slot;
use super::telemetry::Telemetry;
use crate::capture::{CaptureError, FrameSource};
use crate::clock::Clock;
use crate::config::{Config, SiteConfig, SourceConfig};
use crate::estimate::localiser::Estimate;
use crate::output::{FrameOutput, Record, RecordInput, Sink};
use crate::pipeline::{LockEvent, Pipeline, StageObserver};
use crate::ptz::worker::ThreadedWorker;
use crate::ptz::Commands;
use crate::types::{PtzPose, StageId};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// What every thread shares.
#[derive(Clone)]
pub struct Common {
    pub telemetry: Arc<Telemetry>,
    pub health: Health,
    pub clock: Arc<dyn Clock>,
    pub cfg: Arc<Config>,
}

impl Common {
    /// The longest a loop waits for work in one turn: a quarter of the stall timeout (at most
    /// 200 ms), so that a loop that waits is never mistaken for one that is stuck.
    pub fn turn(&self) -> Duration {
        Duration::from_secs_f64((self.cfg.service.stall_timeout_s / 4.0).clamp(0.01, 0.2))
    }
}

/// A stuck stage for fault runs: sleeps through the configured window once (no beats meanwhile).
fn maybe_hang(cfg: &Config, stage: StageId, clock: &dyn Clock, done: &mut bool, stop: &AtomicBool) {
    if *done {
        return;
    }
    let SourceConfig::Sim { faults, .. } = &cfg.source else {
        return;
    };
    let Some((s, a, d)) = &faults.hang else {
        return;
    };
    let now = clock.now();
    if *s == stage && now >= *a && now < a + d {
        *done = true;
        log::log(
            Level::Warning,
            &format!(
                "fault injection: stage {stage} hangs for {:.1} s",
                a + d - now
            ),
        );
        while clock.now() < a + d && !stop.load(Ordering::Relaxed) {
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

/// The capture loop: frames into the slot; a replay waits for the pipeline, a live source keeps
/// only the newest. Beats while it waits for a device that delivers nothing.
pub fn capture(c: Common, mut source: Box<dyn FrameSource>, slot: Arc<Slot>, replay: bool) {
    let (t, health, clock) = (&c.telemetry, &c.health, c.clock.as_ref());
    let mut hung = false;
    let mut quiet_since = clock.now();
    let mut errors = 0u64;
    while !t.stopping() {
        health.beat(StageId::Capture);
        maybe_hang(&c.cfg, StageId::Capture, clock, &mut hung, &t.stop);
        match source.next_frame(c.turn()) {
            Ok(Some(f)) => {
                quiet_since = clock.now();
                let pose = source.pose();
                // A replay hands over every frame (the pipeline sets the pace when it is slower
                // than the recording); a live source keeps only the newest.
                if replay {
                    while slot.is_full() && !t.stopping() {
                        health.beat(StageId::Capture);
                        std::thread::sleep(Duration::from_millis(2));
                    }
                }
                slot.put(f, pose);
                health.stage(StageId::Capture).set_note("");
            }
            Ok(None) => {
                let quiet = clock.now() - quiet_since;
                if quiet > 1.0 {
                    let msg = format!("no frame for {quiet:.0} s");
                    log::log_keyed(
                        Level::Warning,
                        "capture-quiet",
                        &format!("capture: {msg} ({})", source.status()),
                    );
                    health.stage(StageId::Capture).set_note(msg);
                }
            }
            Err(CaptureError::Ended(what)) => {
                log::log(Level::Notice, &format!("capture: {what}: no more frames"));
                t.source_ended.store(true, Ordering::Relaxed);
                break;
            }
            Err(e) => {
                errors += 1;
                log::log_keyed(
                    Level::Warning,
                    "capture-error",
                    &format!("capture: {e} ({errors} frames lost so far)"),
                );
            }
        }
        let status = source.status();
        t.update(|g| g.source_status = status);
    }
}

/// The pipeline thread's view of a step's stages: each beats when it ends, and a fault run's
/// hang happens as it starts.
struct Beats<'a> {
    c: &'a Common,
    hung: [bool; 3],
}

impl StageObserver for Beats<'_> {
    fn entering(&mut self, stage: StageId) {
        let i = match stage {
            StageId::Detect => 0,
            StageId::Control => 1,
            StageId::Estimate => 2,
            _ => return,
        };
        let c = self.c;
        maybe_hang(
            &c.cfg,
            stage,
            c.clock.as_ref(),
            &mut self.hung[i],
            &c.telemetry.stop,
        );
    }
    fn left(&mut self, stage: StageId) {
        self.c.health.beat(stage);
    }
}

/// What the pipeline hands the output thread for each processed frame.
pub struct Processed {
    pub frame: FrameOutput,
    pub estimate: Option<Estimate>,
    pub reset_counter: u8,
}

/// The pipeline loop: the newest frame and its pose (recorded, or the worker's at the exposure
/// time) through [`Pipeline::step`]; commands to the worker, the result to the outputs.
pub fn pipeline(
    c: Common,
    mut pipeline: Pipeline,
    slot: Arc<Slot>,
    worker: Option<Arc<ThreadedWorker>>,
    frame_size: (u32, u32),
    out: mpsc::SyncSender<Processed>,
    process_start: Instant,
) {
    let t = &c.telemetry;
    // A replay has no camera: its commands go nowhere.
    let submit = |cmds: Commands| {
        if let Some(w) = &worker {
            cmds.into_iter().for_each(|c| w.submit(c));
        }
    };
    if c.cfg.camera.stop_at_start {
        submit(pipeline.start());
    }
    let mut observer = Beats {
        c: &c,
        hung: [false; 3],
    };
    let mut fps_ema = 0.0f64;
    let mut at_rest_said = false;
    let replay = matches!(c.cfg.source, SourceConfig::Files { .. });
    let mut last_index: Option<u64> = None;
    let (width, height) = frame_size;
    while !t.stopping() {
        for s in [StageId::Detect, StageId::Control, StageId::Estimate] {
            c.health.beat(s);
        }
        let Some((frame, recorded_pose)) = slot.take(c.turn()) else {
            continue;
        };
        // Frames the source delivered that are not processed: gaps in the indices (dropped by the
        // driver or the simulator, replaced in the slot) and, below, frames taken but not
        // processed. A recording's indices have the live run's gaps: a replay counts none.
        if !replay {
            if let Some(prev) = last_index {
                let gap = frame.index.saturating_sub(prev + 1);
                t.skipped.fetch_add(gap, Ordering::Relaxed);
            }
            last_index = Some(frame.index);
        }
        let skip = || {
            t.skipped.fetch_add(1, Ordering::Relaxed);
        };
        if frame.image.width() != width || frame.image.height() != height {
            log::log_keyed(
                Level::Warning,
                "frame-size",
                &format!(
                    "frame {}: {}x{} where {width}x{height} was negotiated: dropped",
                    frame.index,
                    frame.image.width(),
                    frame.image.height()
                ),
            );
            skip();
            continue;
        }
        let pose: Option<PtzPose> = match (&worker, recorded_pose) {
            (_, Some(p)) => Some(p),
            // The pose when the frame was exposed: its arrival less the video path's latency.
            (Some(w), None) => w.pose_at(frame.t_s - c.cfg.camera.video_latency_s),
            // Plain images with no camera and no recorded pose: a camera at rest, said once.
            (None, None) => {
                if !at_rest_said {
                    at_rest_said = true;
                    log::log(
                        Level::Notice,
                        "the frames carry no PTZ pose and no camera is driven: the camera is \
                         taken as at rest at pan 0°, tilt 0°, zoom state 0",
                    );
                }
                Some(PtzPose::default())
            }
        };
        let Some(pose) = pose else {
            log::log_keyed(
                Level::Warning,
                "no-pose",
                "no PTZ position yet: frames wait for the camera's first reply",
            );
            skip();
            continue;
        };
        let step = pipeline.step_observed(&frame, &pose, &mut observer);
        submit(step.commands);
        match step.event {
            Some(LockEvent::Acquired) => log::log(Level::Notice, "marker acquired"),
            // A marker at the edge of detection comes and goes many times a minute: the changes
            // share one key, so they are counted rather than printed within the log's window.
            Some(LockEvent::Reacquired) => {
                log::log_keyed(Level::Notice, "lock-change", "marker re-acquired")
            }
            Some(LockEvent::Lost) => {
                log::log_keyed(Level::Notice, "lock-change", "marker lost: searching")
            }
            None => {}
        }
        fps_ema = if fps_ema == 0.0 {
            1.0 / step.dt_s
        } else {
            0.9 * fps_ema + 0.1 / step.dt_s
        };
        let first = t.frames.fetch_add(1, Ordering::Relaxed) == 0;
        t.update(|g| {
            if first {
                g.first_frame_s = Some(process_start.elapsed().as_secs_f64());
            }
            g.fps = fps_ema;
            g.mode = Some(step.mode);
            g.zoom_state = Some(pose.zoom_state);
        });
        let p = Processed {
            frame: FrameOutput {
                index: frame.index,
                t_s: frame.t_s,
                image: Arc::new(frame.image),
                detection: step.detection,
                rois: step.rois,
                pose,
                mode: step.mode,
                record: None,
            },
            estimate: step.estimate,
            reset_counter: step.reset_counter,
        };
        // The queue to the outputs is bounded (a 1080p frame is 6 MB): a stalled output stage
        // costs frames, never memory.
        match out.try_send(p) {
            Ok(()) => {}
            Err(mpsc::TrySendError::Full(_)) => {
                let n = t.output_dropped.fetch_add(1, Ordering::Relaxed) + 1;
                log::log_keyed(
                    Level::Warning,
                    "output-full",
                    &format!(
                        "the output stage is behind: frame {}'s outputs dropped ({n} so far)",
                        frame.index
                    ),
                );
            }
            Err(mpsc::TrySendError::Disconnected(_)) => break,
        }
    }
    // Rate commands are never left running.
    submit(pipeline.stop());
}

/// The record of an estimate, its UTC time read off the wall clock now.
fn record_of(site: &SiteConfig, p: &Processed, e: &Estimate, clock: &dyn Clock) -> Record {
    let wall = crate::output::wall_time(e.t_s, clock.now(), std::time::SystemTime::now());
    Record::new(
        site,
        RecordInput {
            estimate: e,
            pose: &p.frame.pose,
            frame_index: p.frame.index,
            mode: p.frame.mode,
            wall,
            reset_counter: p.reset_counter,
        },
    )
}

/// The output loop: each processed frame to every sink (its record made once), every sink
/// ticked each turn, closed at the end. A sink's failure is logged by its name and does not stop
/// the others.
pub fn output(c: Common, mut sinks: Vec<Box<dyn Sink>>, rx: mpsc::Receiver<Processed>) {
    let (t, clock) = (&c.telemetry, c.clock.as_ref());
    let report = |sink: &dyn Sink, e: crate::output::OutputError| {
        log::log_keyed(
            Level::Error,
            &format!("sink-{}", sink.name()),
            &format!("{}: {e}", sink.name()),
        );
    };
    let mut hung = false;
    // The sinks whose last call failed, and how: a health fault until the sink succeeds again.
    let mut failing: std::collections::BTreeMap<&'static str, String> = Default::default();
    let mut settle = |sink: &mut dyn Sink, r: Result<(), crate::output::OutputError>| {
        let name = sink.name();
        // The gauges are published only when the set of failing sinks or their errors change:
        // this runs for every sink on every frame and every turn.
        let changed = match r {
            Ok(()) => failing.remove(name).is_some(),
            Err(e) => {
                let msg = e.to_string();
                report(sink, e);
                failing.insert(name, msg.clone()).as_ref() != Some(&msg)
            }
        };
        if let Some(n) = sink.take_notice() {
            log::log(Level::Notice, &format!("{name}: {n}"));
        }
        if changed {
            let faults: Vec<String> = failing.iter().map(|(k, v)| format!("{k}: {v}")).collect();
            t.update(|g| g.output_faults = faults);
        }
    };
    loop {
        c.health.beat(StageId::Output);
        let msg = rx.recv_timeout(c.turn().min(Duration::from_millis(100)));
        let now = clock.now();
        match msg {
            Ok(mut p) => {
                maybe_hang(&c.cfg, StageId::Output, clock, &mut hung, &t.stop);
                if let Some(e) = &p.estimate {
                    p.frame.record = Some(record_of(&c.cfg.site, &p, e, clock));
                    t.estimates.fetch_add(1, Ordering::Relaxed);
                }
                for s in sinks.iter_mut() {
                    let r = s.record(&p.frame, now);
                    settle(s.as_mut(), r);
                }
                let logged = sinks.iter().filter_map(|s| s.lines_logged()).sum();
                t.log_lines.store(logged, Ordering::Relaxed);
            }
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
        }
        for s in sinks.iter_mut() {
            let r = s.tick(now);
            settle(s.as_mut(), r);
        }
    }
    for s in sinks.iter_mut() {
        if let Err(e) = s.close() {
            report(s.as_ref(), e);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::MonotonicClock;
    use crate::types::Frame;

    /// A live source with nothing to deliver: waits out each turn's timeout, as a capture device
    /// with no signal does.
    struct Silent;
    impl FrameSource for Silent {
        fn next_frame(&mut self, timeout: Duration) -> Result<Option<Frame>, CaptureError> {
            std::thread::sleep(timeout);
            Ok(None)
        }
        fn status(&self) -> String {
            "silent".into()
        }
        fn pose(&self) -> Option<PtzPose> {
            None
        }
    }

    /// Issue 24 item 8: at the shortest stall timeout (0.2 s) a loop that waits for work beats
    /// at least twice per stall timeout, so that waiting is never taken for being stuck. The
    /// capture loop waited 200 ms a turn: its stage's age reached the timeout itself and a healthy
    /// service flapped STALLED. Sampled every 2 ms for 1.5 s; the largest age must stay under half
    /// the timeout (0.1 s; the loop turns every 0.05 s).
    #[test]
    fn a_waiting_loop_beats_well_within_the_shortest_stall_timeout() {
        let mut cfg = Config::default();
        cfg.service.stall_timeout_s = 0.2;
        let clock: Arc<dyn Clock> = Arc::new(MonotonicClock::new());
        let c = Common {
            telemetry: Arc::new(Telemetry::default()),
            health: Health::new(&StageId::ALL, clock.clone(), 0.2),
            clock,
            cfg: Arc::new(cfg),
        };
        let slot = Arc::new(Slot::default());
        let (c2, s2) = (c.clone(), slot.clone());
        let h = std::thread::spawn(move || capture(c2, Box::new(Silent), s2, false));
        std::thread::sleep(Duration::from_millis(100));
        let t0 = Instant::now();
        let mut oldest: f64 = 0.0;
        while t0.elapsed() < Duration::from_millis(1500) {
            let r = c.health.report();
            let capture = r.iter().find(|s| s.0 == "capture").unwrap();
            oldest = oldest.max(capture.1);
            std::thread::sleep(Duration::from_millis(2));
        }
        c.telemetry.stop.store(true, Ordering::Relaxed);
        h.join().unwrap();
        assert!(
            oldest < 0.1,
            "the capture stage's last beat grew {oldest:.3} s old"
        );
    }
}
