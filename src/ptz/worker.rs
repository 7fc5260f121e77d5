// Size: one scheduler for the PTZ link (commands, queries, the camera set-up, back-off) and its two drivers, virtual time and a thread; 250 lines of tests.
//! The PTZ worker between the control loop and the camera (§III-E's ~130 ms control latency is
//! why it exists): the frame loop hands it commands and asks it for the pose at a frame's exposure
//! time, and never waits for the network or the serial line.
//!
//! Scheduling, one transaction at a time and at least the protocol's minimum interval apart:
//! pan/tilt commands share one slot and the newest wins (a rate that is stale by one frame is
//! worth nothing); zoom commands share another; a stop goes before everything else; position
//! queries run every `poll_interval_s` and alternate with commands when both are waiting, so
//! neither starves on a slow protocol. A command whose bytes equal the last one sent is dropped
//! without a transaction. Failures back off (50 ms doubling to 1 s); a failed stop, zoom or
//! absolute move is retried, a failed rate is not (the next frame brings a fresh one). Every
//! position reply is timestamped and goes into a [`PoseHistory`].
//!
//! The same state machine runs synchronously on the simulator's virtual time ([`PtzWorker`]) and on
//! its own thread in the appliance ([`ThreadedWorker`]).

use super::setup::{CameraSetup, SetupStep};
use super::{HeadModel, Motion, PoseHistory, PtzCamera, PtzCommand, PtzError, PtzReport};
use crate::clock::{Clock, ManualClock};
use crate::types::PtzPose;
use serde::Serialize;
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorkerParams {
    pub poll_interval_s: f64,
    pub backoff_min_s: f64,
    pub backoff_max_s: f64,
    /// How much pose history to keep, and how far past the newest reply to extrapolate.
    pub history_s: f64,
    pub max_extrapolation_s: f64,
    /// Follow the commands that went out between position replies (None: extrapolate the
    /// replies alone).
    pub head_model: Option<HeadModel>,
    /// The camera set-up sent before the first steering command and again after an outage
    /// (`OUTAGE_FAILURES` failed transactions in a row, then one that succeeds).
    pub setup: CameraSetup,
}

impl Default for WorkerParams {
    fn default() -> Self {
        WorkerParams {
            poll_interval_s: 0.04,
            backoff_min_s: 0.05,
            backoff_max_s: 1.0,
            history_s: 3.0,
            max_extrapolation_s: 0.1,
            head_model: Some(HeadModel::default()),
            setup: CameraSetup::default(),
        }
    }
}

/// Failed transactions in a row after which the camera counts as having been away: the next
/// success sends the set-up again (a camera that lost power is back in its automatic modes).
pub const OUTAGE_FAILURES: u32 = 3;

/// Counters for reports and `STATUS=` lines.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct WorkerStats {
    pub commands_sent: u64,
    pub commands_coalesced: u64,
    pub commands_unchanged: u64,
    pub queries: u64,
    pub errors: u64,
    pub consecutive_failures: u32,
    pub last_error: Option<String>,
    /// Time of the last transaction that succeeded.
    pub last_ok_s: Option<f64>,
    /// Set-up transactions the camera took, refused (unsupported there: dropped), and how many
    /// times the set-up was queued again after an outage.
    pub setup_sent: u64,
    pub setup_rejected: u64,
    pub setup_resent: u64,
}

/// One transaction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Job {
    Command(PtzCommand),
    Query,
    Setup(SetupStep),
}

/// The scheduling state (no I/O).
#[derive(Debug, Clone)]
pub struct WorkerState {
    p: WorkerParams,
    motion: Option<PtzCommand>,
    zoom: Option<PtzCommand>,
    last_tx: f64,
    /// The last transaction was a command (a due query goes next).
    last_was_command: bool,
    /// The last command taken was pan/tilt (so a waiting zoom goes next).
    last_was_motion: bool,
    next_poll: f64,
    backoff_until: f64,
    history: PoseHistory,
    /// Set-up steps still to send (before any steering command).
    setup_pending: std::collections::VecDeque<SetupStep>,
    pub stats: WorkerStats,
}

fn is_zoom(c: &PtzCommand) -> bool {
    matches!(
        c,
        PtzCommand::Zoom { .. } | PtzCommand::ZoomTo { .. } | PtzCommand::ZoomDrive { .. }
    )
}

/// Position replies arrive at most every max(poll interval, two transactions) on a paced protocol
/// (queries alternate with commands); extrapolate over about two such gaps.
fn extrapolation_for(p: &WorkerParams, min_interval_s: f64) -> WorkerParams {
    let gap = p.poll_interval_s.max(2.0 * min_interval_s);
    WorkerParams {
        max_extrapolation_s: p.max_extrapolation_s.max(2.0 * gap),
        ..*p
    }
}

/// How often a motion command can reach a camera whose transactions are `min_interval_s` apart:
/// position queries alternate with commands, so every second transaction (0 when unpaced).
pub fn command_period_s(min_interval_s: f64) -> f64 {
    2.0 * min_interval_s.max(0.0)
}

impl WorkerState {
    pub fn new(p: WorkerParams) -> Self {
        WorkerState {
            history: PoseHistory::new(p.history_s, p.max_extrapolation_s).with_model(p.head_model),
            p,
            motion: None,
            zoom: None,
            last_tx: f64::NEG_INFINITY,
            last_was_command: false,
            last_was_motion: false,
            next_poll: f64::NEG_INFINITY,
            backoff_until: f64::NEG_INFINITY,
            setup_pending: p.setup.steps().into(),
            stats: WorkerStats::default(),
        }
    }

    /// The set-up steps not sent yet.
    pub fn setup_pending(&self) -> usize {
        self.setup_pending.len()
    }

    /// The slot a command waits in: zoom commands in one, pan/tilt commands in the other.
    fn slot_for(&mut self, cmd: &PtzCommand) -> &mut Option<PtzCommand> {
        if is_zoom(cmd) {
            &mut self.zoom
        } else {
            &mut self.motion
        }
    }

    pub fn submit(&mut self, cmd: PtzCommand) {
        if self.slot_for(&cmd).replace(cmd).is_some() {
            self.stats.commands_coalesced += 1;
        }
    }

    pub fn has_pending_commands(&self) -> bool {
        self.motion.is_some() || self.zoom.is_some()
    }

    fn earliest(&self, min_interval_s: f64) -> f64 {
        (self.last_tx + min_interval_s).max(self.backoff_until)
    }

    /// When the next transaction is due.
    pub fn next_due(&self, min_interval_s: f64) -> f64 {
        let e = self.earliest(min_interval_s);
        if self.has_pending_commands() || !self.setup_pending.is_empty() {
            e
        } else {
            e.max(self.next_poll)
        }
    }

    /// The transaction to run at `now`, if one is due.
    pub fn take_job(&mut self, now: f64, min_interval_s: f64) -> Option<Job> {
        if now < self.earliest(min_interval_s) {
            return None;
        }
        let query_due = now >= self.next_poll;
        if matches!(self.motion, Some(PtzCommand::Stop)) {
            return self.motion.take().map(Job::Command);
        }
        // Position queries alternate with commands and set-up steps, so poses flow from the start.
        let waiting = self.has_pending_commands() || !self.setup_pending.is_empty();
        if query_due && (self.last_was_command || !waiting) {
            return Some(Job::Query);
        }
        // The set-up goes before any steering (after a stop: a moving head is stopped first).
        if let Some(step) = self.setup_pending.pop_front() {
            return Some(Job::Setup(step));
        }
        // Pan/tilt and zoom take turns: a rate arrives every frame, and on a paced protocol it
        // would otherwise hold the zoom back until the controller's zoom steps had piled up.
        let zoom_turn = self.zoom.is_some() && (self.last_was_motion || self.motion.is_none());
        if !zoom_turn {
            if let Some(c) = self.motion.take() {
                self.last_was_motion = true;
                return Some(Job::Command(c));
            }
        }
        if let Some(c) = self.zoom.take() {
            self.last_was_motion = false;
            return Some(Job::Command(c));
        }
        query_due.then_some(Job::Query)
    }

    /// Records the outcome of a job that was run at `now` (`None` result: dropped unsent).
    pub fn finish(
        &mut self,
        job: Job,
        result: Option<Result<Option<PtzReport>, PtzError>>,
        now: f64,
    ) {
        let Some(result) = result else {
            self.stats.commands_unchanged += 1;
            return;
        };
        self.last_tx = now;
        self.last_was_command = !matches!(job, Job::Query);
        if job == Job::Query {
            self.next_poll = if self.next_poll + self.p.poll_interval_s < now {
                now + self.p.poll_interval_s
            } else {
                self.next_poll + self.p.poll_interval_s
            };
        }
        match result {
            Ok(report) => {
                match job {
                    Job::Command(_) => self.stats.commands_sent += 1,
                    Job::Query => self.stats.queries += 1,
                    Job::Setup(_) => self.stats.setup_sent += 1,
                }
                if self.stats.consecutive_failures >= OUTAGE_FAILURES {
                    // Back after an outage: it may have restarted in its automatic modes.
                    let steps = self.p.setup.steps();
                    if !steps.is_empty() {
                        self.setup_pending = steps.into();
                        self.stats.setup_resent += 1;
                    }
                }
                if let Some(r) = report {
                    self.history.push(r);
                }
                self.stats.consecutive_failures = 0;
                self.stats.last_ok_s = Some(now);
                self.backoff_until = f64::NEG_INFINITY;
            }
            Err(e) if matches!(job, Job::Setup(_)) && !e.is_transient() => {
                // The camera does not have this setting (an unsupported command): not sent again,
                // and not a sign of an outage.
                self.stats.errors += 1;
                self.stats.setup_rejected += 1;
                self.stats.last_error = Some(e.to_string());
            }
            Err(e) => {
                self.stats.errors += 1;
                self.stats.consecutive_failures += 1;
                self.stats.last_error = Some(e.to_string());
                let n = self.stats.consecutive_failures.min(16) as i32;
                let backoff = (self.p.backoff_min_s * 2f64.powi(n - 1)).min(self.p.backoff_max_s);
                self.backoff_until = now + backoff;
                if let Job::Setup(step) = job {
                    self.setup_pending.push_front(step);
                }
                if let Job::Command(c) = job {
                    let retry = !matches!(c, PtzCommand::PanTiltRate { .. });
                    if retry && e.is_transient() {
                        let slot = self.slot_for(&c);
                        if slot.is_none() {
                            *slot = Some(c);
                        }
                    }
                }
            }
        }
    }

    pub fn pose_at(&self, t: f64) -> Option<PtzPose> {
        self.history.at(t)
    }

    /// Records a job run at `now` with what [`execute`] returned: the motion a command set goes
    /// into the pose history, the result into the scheduling (see [`finish`](Self::finish)).
    fn complete(&mut self, job: Job, (result, motion): Outcome, now: f64) {
        if let Some(m) = motion {
            self.history.push_motion(now, m);
        }
        self.finish(job, result, now);
    }

    pub fn history(&self) -> &PoseHistory {
        &self.history
    }
}

/// The outcome of one job: `None` when a command was dropped unsent; the motion a command that
/// went out set.
type Outcome = (Option<Result<Option<PtzReport>, PtzError>>, Option<Motion>);

/// Runs one job against the camera (the I/O part).
fn execute(camera: &mut dyn PtzCamera, job: Job, setup: &CameraSetup) -> Outcome {
    match job {
        Job::Setup(step) => (Some(camera.setup(&step, setup).map(|_| None)), None),
        Job::Command(c) => {
            if !camera.would_send(&c) {
                return (None, None);
            }
            let motion = camera.motion_of(&c);
            let r = camera.command(c).map(|_| None);
            let motion = r.is_ok().then_some(motion);
            (Some(r), motion)
        }
        Job::Query => (Some(camera.query().map(Some)), None),
    }
}

/// The worker driven synchronously on virtual time (the simulator).
pub struct PtzWorker<C: PtzCamera> {
    pub state: WorkerState,
    pub camera: C,
}

impl<C: PtzCamera> PtzWorker<C> {
    pub fn new(camera: C, p: WorkerParams) -> Self {
        let p = extrapolation_for(&p, camera.min_interval_s());
        PtzWorker {
            state: WorkerState::new(p),
            camera,
        }
    }

    pub fn submit(&mut self, cmd: PtzCommand) {
        self.state.submit(cmd);
    }

    /// Runs every transaction due up to time `t`, moving the virtual clock to each one's time.
    pub fn run_until(&mut self, clock: &ManualClock, t: f64) {
        let mi = self.camera.min_interval_s();
        loop {
            let due = self.state.next_due(mi).max(clock.now());
            if due > t {
                break;
            }
            clock.set(due);
            let Some(job) = self.state.take_job(due, mi) else {
                break;
            };
            let outcome = execute(&mut self.camera, job, &self.state.p.setup);
            self.state.complete(job, outcome, due);
        }
        clock.set(t.max(clock.now()));
    }

    pub fn pose_at(&self, t: f64) -> Option<PtzPose> {
        self.state.pose_at(t)
    }

    /// See [`command_period_s`].
    pub fn command_period_s(&self) -> f64 {
        command_period_s(self.camera.min_interval_s())
    }
}

struct Shared {
    state: Mutex<WorkerState>,
    wake: Condvar,
    stop: Mutex<bool>,
}

/// The worker on its own thread (the appliance). Every method takes the state's lock only for
/// bookkeeping, never across I/O, so the frame loop is not delayed by the camera.
pub struct ThreadedWorker {
    shared: Arc<Shared>,
    thread: Option<JoinHandle<()>>,
    protocol: &'static str,
    min_interval_s: f64,
}

impl ThreadedWorker {
    pub fn spawn(
        mut camera: Box<dyn PtzCamera>,
        clock: Arc<dyn Clock>,
        p: WorkerParams,
    ) -> std::io::Result<Self> {
        let p = extrapolation_for(&p, camera.min_interval_s());
        let shared = Arc::new(Shared {
            state: Mutex::new(WorkerState::new(p)),
            wake: Condvar::new(),
            stop: Mutex::new(false),
        });
        let protocol = camera.protocol();
        let min_interval_s = camera.min_interval_s();
        let sh = shared.clone();
        let thread = std::thread::Builder::new()
            .name("ptz".into())
            .spawn(move || {
                let mi = camera.min_interval_s();
                loop {
                    let job = {
                        let mut st = sh.state.lock().unwrap_or_else(|e| e.into_inner());
                        let stopping = *sh.stop.lock().unwrap_or_else(|e| e.into_inner());
                        if stopping && !st.has_pending_commands() {
                            return;
                        }
                        let now = clock.now();
                        match st.take_job(now, mi) {
                            Some(Job::Query) if stopping => None,
                            Some(j) => Some(j),
                            None => {
                                let wait = (st.next_due(mi) - now).clamp(0.0005, 0.5);
                                let _ = sh
                                    .wake
                                    .wait_timeout(st, Duration::from_secs_f64(wait))
                                    .unwrap_or_else(|e| e.into_inner());
                                None
                            }
                        }
                    };
                    if let Some(job) = job {
                        let outcome = execute(camera.as_mut(), job, &p.setup);
                        let now = clock.now();
                        sh.state
                            .lock()
                            .unwrap_or_else(|e| e.into_inner())
                            .complete(job, outcome, now);
                    }
                }
            })?;
        Ok(ThreadedWorker {
            shared,
            thread: Some(thread),
            protocol,
            min_interval_s,
        })
    }

    pub fn submit(&self, cmd: PtzCommand) {
        self.shared
            .state
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .submit(cmd);
        self.shared.wake.notify_one();
    }

    pub fn pose_at(&self, t: f64) -> Option<PtzPose> {
        self.shared
            .state
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .pose_at(t)
    }

    /// Time of the newest position reply.
    pub fn latest_reply_t(&self) -> Option<f64> {
        self.shared
            .state
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .history()
            .latest_t()
    }

    pub fn stats(&self) -> WorkerStats {
        self.shared
            .state
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .stats
            .clone()
    }

    pub fn protocol(&self) -> &'static str {
        self.protocol
    }

    /// See [`command_period_s`].
    pub fn command_period_s(&self) -> f64 {
        command_period_s(self.min_interval_s)
    }

    /// Sends a stop, waits up to `timeout` for it (and any other pending command) to go out, and
    /// ends the thread. Returns false if the camera did not take the stop in time.
    pub fn shutdown(mut self, timeout: Duration) -> bool {
        self.submit(PtzCommand::Stop);
        *self.shared.stop.lock().unwrap_or_else(|e| e.into_inner()) = true;
        self.shared.wake.notify_one();
        let t0 = std::time::Instant::now();
        while t0.elapsed() < timeout {
            if self.thread.as_ref().is_some_and(|t| t.is_finished()) {
                break;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        let sent = self.thread.as_ref().is_some_and(|t| t.is_finished());
        if sent {
            if let Some(t) = self.thread.take() {
                let _ = t.join();
            }
        }
        sent && self.stats().consecutive_failures == 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Scheduling without the camera set-up (its own tests below).
    fn no_setup() -> WorkerParams {
        WorkerParams {
            setup: CameraSetup::off(),
            ..WorkerParams::default()
        }
    }

    #[test]
    fn the_set_up_goes_after_a_stop_and_before_any_steering_and_again_after_an_outage() {
        let mut s = WorkerState::new(WorkerParams::default());
        let steps = CameraSetup::default().steps();
        s.submit(PtzCommand::PanTiltRate {
            pan_rad_s: 0.1,
            tilt_rad_s: 0.0,
        });
        s.submit(PtzCommand::Stop);
        assert_eq!(s.take_job(0.0, 0.13), Some(Job::Command(PtzCommand::Stop)));
        s.finish(Job::Command(PtzCommand::Stop), Some(Ok(None)), 0.0);
        s.submit(PtzCommand::Zoom { state: 1 });
        let mut t = 0.13;
        let mut sent = Vec::new();
        let mut queries = 0;
        while sent.len() < steps.len() {
            let job = s.take_job(t, 0.13);
            match job {
                Some(Job::Setup(step)) => sent.push(step),
                Some(Job::Query) => queries += 1,
                other => panic!("{other:?} before the set-up was done ({} of 5)", sent.len()),
            }
            s.finish(job.unwrap(), Some(Ok(None)), t);
            t += 0.13;
        }
        assert_eq!(
            sent, steps,
            "all of the set-up, in order, before the rate and the zoom"
        );
        assert!(
            queries >= 4,
            "position queries go between the steps ({queries})"
        );
        assert_eq!(s.stats.setup_sent, steps.len() as u64);
        // Three timeouts in a row, then an answer: the camera was away, the set-up goes again.
        for _ in 0..OUTAGE_FAILURES {
            t += 2.0;
            let job = s.take_job(t, 0.13).expect("a job is due");
            s.finish(job, Some(Err(PtzError::Timeout { timeout_ms: 250 })), t);
        }
        t += 2.0;
        let job = s.take_job(t, 0.13).expect("a job is due");
        s.finish(job, Some(Ok(None)), t);
        assert_eq!(s.stats.setup_resent, 1);
        assert_eq!(s.setup_pending(), steps.len());
        // The first transaction after a query that is not a query is the set-up's first step.
        let mut next = Job::Query;
        while next == Job::Query {
            t += 0.13;
            next = s.take_job(t, 0.13).expect("a job is due");
            s.finish(next, Some(Ok(None)), t);
        }
        assert_eq!(next, Job::Setup(SetupStep::FocusManual));
    }

    #[test]
    fn a_set_up_step_the_camera_lacks_is_dropped_and_a_timed_out_one_is_retried() {
        let mut s = WorkerState::new(WorkerParams::default());
        // The next set-up step due at `t` or later (the queries between answered).
        let next_setup = |s: &mut WorkerState, t: &mut f64| loop {
            *t += 1.5;
            match s.take_job(*t, 0.0) {
                Some(Job::Query) => s.finish(Job::Query, Some(Ok(None)), *t),
                Some(j) => return j,
                None => {}
            }
        };
        let mut t = -1.5;
        let first = next_setup(&mut s, &mut t);
        assert!(matches!(first, Job::Setup(_)), "{first:?}");
        s.finish(first, Some(Err(PtzError::Timeout { timeout_ms: 250 })), t);
        assert_eq!(next_setup(&mut s, &mut t), first, "a timeout is retried");
        s.finish(first, Some(Ok(None)), t);
        let n = s.setup_pending();
        let second = next_setup(&mut s, &mut t);
        s.finish(
            second,
            Some(Err(PtzError::Rejected("unsupported".into()))),
            t,
        );
        assert_eq!(
            s.setup_pending(),
            n - 1,
            "an unsupported step is not sent again"
        );
        assert_eq!(s.stats.setup_rejected, 1);
        assert_eq!(
            s.stats.consecutive_failures, 0,
            "a refusal is not an outage"
        );
    }

    #[test]
    fn stop_goes_first_and_rates_coalesce() {
        let mut s = WorkerState::new(no_setup());
        s.submit(PtzCommand::Zoom { state: 2 });
        s.submit(PtzCommand::PanTiltRate {
            pan_rad_s: 0.1,
            tilt_rad_s: 0.0,
        });
        s.submit(PtzCommand::PanTiltRate {
            pan_rad_s: 0.2,
            tilt_rad_s: 0.0,
        });
        assert_eq!(s.stats.commands_coalesced, 1);
        s.submit(PtzCommand::Stop);
        assert_eq!(s.take_job(0.0, 0.13), Some(Job::Command(PtzCommand::Stop)));
        s.finish(Job::Command(PtzCommand::Stop), Some(Ok(None)), 0.0);
        // The next transaction waits for the minimum interval; then a query (due) alternates with
        // the waiting zoom.
        assert_eq!(s.take_job(0.1, 0.13), None);
        assert!((s.next_due(0.13) - 0.13).abs() < 1e-12);
        assert_eq!(s.take_job(0.13, 0.13), Some(Job::Query));
        s.finish(Job::Query, Some(Ok(None)), 0.13);
        assert_eq!(
            s.take_job(0.26, 0.13),
            Some(Job::Command(PtzCommand::Zoom { state: 2 }))
        );
    }

    #[test]
    fn a_rate_every_frame_does_not_starve_the_zoom() {
        let mut s = WorkerState::new(no_setup());
        let rate = PtzCommand::PanTiltRate {
            pan_rad_s: 0.1,
            tilt_rad_s: 0.0,
        };
        let mut zooms = 0;
        let mut t = 0.0;
        for k in 0..40 {
            s.submit(rate);
            if k == 3 {
                s.submit(PtzCommand::Zoom { state: 1 });
            }
            while let Some(job) = s.take_job(t, 0.13) {
                if matches!(job, Job::Command(PtzCommand::Zoom { .. })) {
                    zooms += 1;
                    assert!(t < 0.3 + 0.08 * 3.0, "zoom waited until {t}");
                }
                s.finish(job, Some(Ok(None)), t);
            }
            t += 0.08;
        }
        assert_eq!(zooms, 1);
    }

    #[test]
    fn failures_back_off_and_a_failed_stop_is_retried() {
        let mut s = WorkerState::new(no_setup());
        s.submit(PtzCommand::Stop);
        let job = s.take_job(0.0, 0.0).unwrap();
        s.finish(job, Some(Err(PtzError::Timeout { timeout_ms: 300 })), 0.0);
        assert!((s.next_due(0.0) - 0.05).abs() < 1e-12);
        let job = s.take_job(0.05, 0.0).unwrap();
        assert_eq!(job, Job::Command(PtzCommand::Stop));
        s.finish(job, Some(Err(PtzError::Timeout { timeout_ms: 300 })), 0.05);
        // Doubled.
        assert!((s.next_due(0.0) - 0.15).abs() < 1e-12);
        assert_eq!(s.stats.consecutive_failures, 2);
        // A failed rate is not retried.
        let mut s = WorkerState::new(no_setup());
        let rate = PtzCommand::PanTiltRate {
            pan_rad_s: 0.1,
            tilt_rad_s: 0.0,
        };
        s.submit(rate);
        s.next_poll = 1.0;
        let job = s.take_job(0.0, 0.0).unwrap();
        s.finish(job, Some(Err(PtzError::Busy)), 0.0);
        assert!(!s.has_pending_commands());
    }

    /// The pose at each frame against the virtual head paced like a Panasonic camera (130 ms
    /// between transactions, a new rate every 0.4 s): following the commands keeps the pose far
    /// closer to the truth than extrapolating the replies.
    #[test]
    fn dead_reckoning_beats_extrapolation_on_a_paced_head() {
        use crate::ptz::virtual_ptz::{VirtualPtz, VirtualPtzParams};
        let worst = |model: Option<HeadModel>| {
            let clock = ManualClock::new(0.0);
            let vp = VirtualPtzParams {
                min_interval_s: 0.13,
                ..VirtualPtzParams::default()
            };
            let head = VirtualPtz::new(vp.clone(), Arc::new(clock.clone()));
            let mut w = PtzWorker::new(
                head.clone(),
                WorkerParams {
                    head_model: model,
                    ..WorkerParams::default()
                },
            );
            let (mut worst, mut t) = (0.0_f64, 0.0);
            for k in 0..150 {
                if k % 5 == 0 {
                    // A rate that changes sign and size every 0.4 s, as a tracking loop's does.
                    let r = 0.3 * ((k / 5) as f64 * 1.7).sin();
                    w.submit(PtzCommand::PanTiltRate {
                        pan_rad_s: r,
                        tilt_rad_s: -0.5 * r,
                    });
                }
                t += 0.08;
                w.run_until(&clock, t);
                if k > 20 {
                    let truth = head.true_state_at(t - 0.06);
                    let p = w.pose_at(t - 0.06).unwrap();
                    worst = worst
                        .max((p.pan_rad - truth.pan_rad).abs())
                        .max((p.tilt_rad - truth.tilt_rad).abs());
                }
            }
            worst
        };
        let reckoned = worst(Some(HeadModel::default()));
        let extrapolated = worst(None);
        assert!(
            reckoned < 0.25 * extrapolated,
            "worst error {reckoned} rad reckoned, {extrapolated} rad extrapolated"
        );
        assert!(reckoned < 0.2f64.to_radians(), "{reckoned} rad");
    }
}
