//! The simulated PTZ head: the real camera's limits (command latency, slew rate and acceleration,
//! 0.02° steps, pan/tilt range, the zoom table with a transition time) and position replies that
//! come back with their own delay. Clones are handles on one head: the simulator keeps one to read
//! the true pose at a frame's exposure, the pipeline drives another through [`PtzCamera`].

use super::setup::{CameraSetup, LensState, SetupStep};
use super::{PtzCamera, PtzCommand, PtzError, PtzReport, ZoomTable};
use crate::clock::Clock;
use std::collections::VecDeque;
use std::sync::{Arc, Mutex};

/// Limits and timing of the simulated head (AW-HE40-like defaults, §IV).
#[derive(Debug, Clone, PartialEq)]
pub struct VirtualPtzParams {
    /// Time from a command being sent to the head starting to act on it (§III-E: ~130 ms).
    pub latency_s: f64,
    /// Age of the pose a position reply carries when it arrives.
    pub report_delay_s: f64,
    pub max_rate_rad_s: f64,
    pub accel_rad_s2: f64,
    /// Pan/tilt resolution (§IV: about 0.02°).
    pub step_rad: f64,
    pub pan_limits_rad: (f64, f64),
    pub tilt_limits_rad: (f64, f64),
    /// Time to move the zoom by one state.
    pub zoom_time_per_state_s: f64,
    pub zoom_table: ZoomTable,
    pub initial_pan_rad: f64,
    pub initial_tilt_rad: f64,
    /// Shortest gap between transactions the head accepts in-process (0: any rate). Set it to
    /// a protocol's pacing (Panasonic AW: 0.13 s) to compare that protocol with the same timing.
    pub min_interval_s: f64,
    /// Focus, iris and white balance at start: as the default set-up leaves them (a PTZ head
    /// keeps its settings over a power cycle); [`LensState::factory`] for a camera fresh from
    /// the box, whose automatic iris opens up and lets the LEDs bloom.
    pub initial_lens: LensState,
}

impl Default for VirtualPtzParams {
    fn default() -> Self {
        VirtualPtzParams {
            latency_s: 0.13,
            report_delay_s: 0.04,
            max_rate_rad_s: 60f64.to_radians(),
            accel_rad_s2: 150f64.to_radians(),
            step_rad: 0.02f64.to_radians(),
            pan_limits_rad: (-175f64.to_radians(), 175f64.to_radians()),
            tilt_limits_rad: (-30f64.to_radians(), 90f64.to_radians()),
            zoom_time_per_state_s: 0.35,
            zoom_table: ZoomTable::paper(),
            initial_pan_rad: 0.0,
            initial_tilt_rad: 0.0,
            min_interval_s: 0.0,
            initial_lens: LensState::set_up(),
        }
    }
}

/// The head's true state at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeadState {
    pub t_s: f64,
    pub pan_rad: f64,
    pub tilt_rad: f64,
    /// Continuous zoom position in units of zoom states (fractional while zooming).
    pub zoom_pos: f64,
    pub hfov_rad: f64,
}

/// Faults the simulated head can be told to show (tests and fault runs).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PtzFaults {
    /// While set, every call times out and commands are lost.
    pub silent: bool,
    /// Every n-th query answers garbage (0 = never).
    pub garble_every: u32,
}

#[derive(Debug)]
struct Inner {
    p: VirtualPtzParams,
    t: f64,
    pan: f64,
    tilt: f64,
    pan_rate: f64,
    tilt_rate: f64,
    target_rate: (f64, f64),
    target_abs: Option<(f64, f64)>,
    zoom_pos: f64,
    zoom_target: f64,
    pending: VecDeque<(f64, PtzCommand)>,
    history: VecDeque<HeadState>,
    faults: PtzFaults,
    queries: u32,
    commands_received: u64,
    lens: LensState,
    setup_received: u64,
}

const STEP_S: f64 = 0.002;
const HISTORY_S: f64 = 3.0;

impl Inner {
    fn hfov_at(&self, zoom_pos: f64) -> f64 {
        self.p.zoom_table.hfov_at(zoom_pos)
    }

    fn snapshot(&self) -> HeadState {
        let q = |x: f64| (x / self.p.step_rad).round() * self.p.step_rad;
        HeadState {
            t_s: self.t,
            pan_rad: q(self.pan),
            tilt_rad: q(self.tilt),
            zoom_pos: self.zoom_pos,
            hfov_rad: self.hfov_at(self.zoom_pos),
        }
    }

    fn apply(&mut self, cmd: PtzCommand) {
        match cmd {
            PtzCommand::PanTiltRate {
                pan_rad_s,
                tilt_rad_s,
            } => {
                let m = self.p.max_rate_rad_s;
                self.target_rate = (pan_rad_s.clamp(-m, m), tilt_rad_s.clamp(-m, m));
                self.target_abs = None;
            }
            PtzCommand::PanTiltAbsolute { pan_rad, tilt_rad } => {
                self.target_abs = Some((
                    pan_rad.clamp(self.p.pan_limits_rad.0, self.p.pan_limits_rad.1),
                    tilt_rad.clamp(self.p.tilt_limits_rad.0, self.p.tilt_limits_rad.1),
                ));
            }
            PtzCommand::Zoom { state } => {
                self.zoom_target = state.min(self.p.zoom_table.max_state()) as f64;
            }
            PtzCommand::ZoomTo { zoom_pos } => {
                let max = self.p.zoom_table.max_state() as f64;
                if zoom_pos.is_finite() {
                    self.zoom_target = zoom_pos.clamp(0.0, max);
                }
            }
            PtzCommand::ZoomDrive { direction } => {
                self.zoom_target = match direction.signum() {
                    1 => self.p.zoom_table.max_state() as f64,
                    -1 => 0.0,
                    _ => self.zoom_pos,
                };
            }
            PtzCommand::Stop => {
                self.target_rate = (0.0, 0.0);
                self.target_abs = None;
            }
        }
    }

    /// One integration step of the head's dynamics.
    fn integrate(&mut self, dt: f64) {
        let (mut want_pan, mut want_tilt) = self.target_rate;
        if let Some((tp, tt)) = self.target_abs {
            // Absolute move: the fastest profile that can still stop at the target.
            let a = self.p.accel_rad_s2;
            let toward = |err: f64| err.signum() * (2.0 * a * err.abs()).sqrt();
            want_pan = toward(tp - self.pan).clamp(-self.p.max_rate_rad_s, self.p.max_rate_rad_s);
            want_tilt = toward(tt - self.tilt).clamp(-self.p.max_rate_rad_s, self.p.max_rate_rad_s);
        }
        let dv = self.p.accel_rad_s2 * dt;
        if let Some((tp, tt)) = self.target_abs {
            // Arrived: within half a step and slow enough to stop in one integration step.
            let arrived = |pos: f64, rate: f64, target: f64| {
                (pos - target).abs() <= self.p.step_rad / 2.0 && rate.abs() <= dv
            };
            if arrived(self.pan, self.pan_rate, tp) && arrived(self.tilt, self.tilt_rate, tt) {
                self.pan = tp;
                self.tilt = tt;
                self.pan_rate = 0.0;
                self.tilt_rate = 0.0;
                want_pan = 0.0;
                want_tilt = 0.0;
            }
        }
        self.pan_rate += (want_pan - self.pan_rate).clamp(-dv, dv);
        self.tilt_rate += (want_tilt - self.tilt_rate).clamp(-dv, dv);
        self.pan += self.pan_rate * dt;
        self.tilt += self.tilt_rate * dt;
        let (pl, ph) = self.p.pan_limits_rad;
        let (tl, th) = self.p.tilt_limits_rad;
        if self.pan <= pl || self.pan >= ph {
            self.pan = self.pan.clamp(pl, ph);
            self.pan_rate = 0.0;
        }
        if self.tilt <= tl || self.tilt >= th {
            self.tilt = self.tilt.clamp(tl, th);
            self.tilt_rate = 0.0;
        }
        let zv = dt / self.p.zoom_time_per_state_s;
        self.zoom_pos += (self.zoom_target - self.zoom_pos).clamp(-zv, zv);
    }

    fn advance_to(&mut self, t: f64) {
        while self.t + 1e-12 < t {
            // Apply commands whose latency has passed, in order.
            while let Some(&(ta, cmd)) = self.pending.front() {
                if ta <= self.t + 1e-12 {
                    self.pending.pop_front();
                    self.apply(cmd);
                } else {
                    break;
                }
            }
            let dt = STEP_S.min(t - self.t);
            self.integrate(dt);
            self.t += dt;
            let snap = self.snapshot();
            self.history.push_back(snap);
            while self
                .history
                .front()
                .is_some_and(|h| h.t_s < self.t - HISTORY_S)
            {
                self.history.pop_front();
            }
        }
    }

    fn state_at(&self, t: f64) -> HeadState {
        let h = &self.history;
        if h.is_empty() || t >= self.t {
            return self.snapshot();
        }
        let i = h.partition_point(|s| s.t_s <= t);
        if i == 0 {
            return h[0];
        }
        if i >= h.len() {
            return h[h.len() - 1];
        }
        let (a, b) = (h[i - 1], h[i]);
        let k = (t - a.t_s) / (b.t_s - a.t_s);
        let zoom_pos = a.zoom_pos + k * (b.zoom_pos - a.zoom_pos);
        HeadState {
            t_s: t,
            // Positions move in whole steps: take the nearer sample rather than interpolating.
            pan_rad: if k < 0.5 { a.pan_rad } else { b.pan_rad },
            tilt_rad: if k < 0.5 { a.tilt_rad } else { b.tilt_rad },
            zoom_pos,
            hfov_rad: self.hfov_at(zoom_pos),
        }
    }
}

/// The simulated camera. See the module documentation.
#[derive(Clone)]
pub struct VirtualPtz {
    inner: Arc<Mutex<Inner>>,
    clock: Arc<dyn Clock>,
}

impl VirtualPtz {
    pub fn new(params: VirtualPtzParams, clock: Arc<dyn Clock>) -> Self {
        let t = clock.now();
        let params_lens = params.initial_lens;
        let mut inner = Inner {
            pan: params.initial_pan_rad,
            tilt: params.initial_tilt_rad,
            p: params,
            t,
            pan_rate: 0.0,
            tilt_rate: 0.0,
            target_rate: (0.0, 0.0),
            target_abs: None,
            zoom_pos: 0.0,
            zoom_target: 0.0,
            pending: VecDeque::new(),
            history: VecDeque::new(),
            faults: PtzFaults::default(),
            queries: 0,
            commands_received: 0,
            lens: params_lens,
            setup_received: 0,
        };
        let snap = inner.snapshot();
        inner.history.push_back(snap);
        VirtualPtz {
            inner: Arc::new(Mutex::new(inner)),
            clock,
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Inner> {
        // A panic while holding the lock leaves plain numbers behind; keep going with them.
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// The true state of the head at time `t` (the simulator's truth, for rendering and evaluation;
    /// `t` may be up to a few seconds in the past).
    pub fn true_state_at(&self, t: f64) -> HeadState {
        let mut g = self.lock();
        let now = self.clock.now().max(t);
        g.advance_to(now);
        g.state_at(t)
    }

    pub fn params(&self) -> VirtualPtzParams {
        self.lock().p.clone()
    }

    pub fn set_faults(&self, faults: PtzFaults) {
        self.lock().faults = faults;
    }

    pub fn faults(&self) -> PtzFaults {
        self.lock().faults
    }

    /// The head's clock (the emulator paces and timestamps with it).
    pub fn clock(&self) -> Arc<dyn Clock> {
        self.clock.clone()
    }

    /// True when no pan/tilt command is waiting and an absolute move (if any) has arrived and
    /// stopped. The emulator holds a VISCA socket until then.
    pub fn pan_tilt_settled(&self) -> bool {
        let now = self.clock.now();
        let mut g = self.lock();
        g.advance_to(now);
        let waiting = g.pending.iter().any(|(_, c)| {
            matches!(
                c,
                PtzCommand::PanTiltAbsolute { .. }
                    | PtzCommand::PanTiltRate { .. }
                    | PtzCommand::Stop
            )
        });
        let arrived = match g.target_abs {
            None => true,
            Some((tp, tt)) => {
                (g.pan - tp).abs() <= g.p.step_rad
                    && (g.tilt - tt).abs() <= g.p.step_rad
                    && g.pan_rate.abs() < 1e-3
                    && g.tilt_rate.abs() < 1e-3
            }
        };
        !waiting && arrived
    }

    /// True when no zoom command is waiting and the zoom has reached its target.
    pub fn zoom_settled(&self) -> bool {
        let now = self.clock.now();
        let mut g = self.lock();
        g.advance_to(now);
        let waiting = g.pending.iter().any(|(_, c)| {
            matches!(
                c,
                PtzCommand::Zoom { .. } | PtzCommand::ZoomTo { .. } | PtzCommand::ZoomDrive { .. }
            )
        });
        !waiting && (g.zoom_pos - g.zoom_target).abs() < 1e-9
    }

    /// Number of commands that reached the head (tests count traffic with it).
    pub fn commands_received(&self) -> u64 {
        self.lock().commands_received
    }

    /// Focus, iris and white balance now (the renderer exposes by the iris).
    pub fn lens(&self) -> LensState {
        self.lock().lens
    }

    /// Number of set-up transactions that reached the head.
    pub fn setup_received(&self) -> u64 {
        self.lock().setup_received
    }

    /// Applies a set-up step as the camera would (the emulator's and the in-process path).
    pub fn apply_setup(&self, step: &SetupStep) -> Result<(), PtzError> {
        let mut g = self.lock();
        if g.faults.silent {
            return Err(PtzError::Timeout { timeout_ms: 500 });
        }
        g.lens.apply(step);
        g.setup_received += 1;
        Ok(())
    }
}

impl PtzCamera for VirtualPtz {
    fn command(&mut self, cmd: PtzCommand) -> Result<(), PtzError> {
        let now = self.clock.now();
        let mut g = self.lock();
        g.advance_to(now);
        if g.faults.silent {
            return Err(PtzError::Timeout { timeout_ms: 500 });
        }
        if let PtzCommand::Zoom { state } = cmd {
            let max = g.p.zoom_table.max_state();
            if state > max {
                return Err(PtzError::ZoomOutOfRange { state, max });
            }
        }
        let at = now + g.p.latency_s;
        g.pending.push_back((at, cmd));
        g.commands_received += 1;
        Ok(())
    }

    fn query(&mut self) -> Result<PtzReport, PtzError> {
        let now = self.clock.now();
        let mut g = self.lock();
        g.advance_to(now);
        if g.faults.silent {
            return Err(PtzError::Timeout { timeout_ms: 500 });
        }
        g.queries += 1;
        if g.faults.garble_every > 0 && g.queries.is_multiple_of(g.faults.garble_every) {
            return Err(PtzError::Garbled("simulated garbage reply".into()));
        }
        let t = now - g.p.report_delay_s;
        let s = g.state_at(t);
        Ok(PtzReport::full(t, s.pan_rad, s.tilt_rad, s.zoom_pos))
    }

    fn min_interval_s(&self) -> f64 {
        self.lock().p.min_interval_s
    }

    fn setup(&mut self, step: &SetupStep, _s: &CameraSetup) -> Result<(), PtzError> {
        self.apply_setup(step)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::ManualClock;

    fn head() -> (VirtualPtz, ManualClock) {
        let clock = ManualClock::new(0.0);
        (
            VirtualPtz::new(VirtualPtzParams::default(), Arc::new(clock.clone())),
            clock,
        )
    }

    #[test]
    fn commands_wait_for_latency() {
        let (mut ptz, clock) = head();
        ptz.command(PtzCommand::PanTiltRate {
            pan_rad_s: 0.5,
            tilt_rad_s: 0.0,
        })
        .unwrap();
        clock.set(0.12);
        assert_eq!(
            ptz.true_state_at(0.12).pan_rad,
            0.0,
            "moved before the 130 ms latency"
        );
        clock.set(1.0);
        let s = ptz.true_state_at(1.0);
        // After latency and the acceleration ramp the head has covered most of 0.5·0.87 rad.
        assert!(
            s.pan_rad > 0.35 && s.pan_rad < 0.5 * 0.87 + 1e-3,
            "pan {}",
            s.pan_rad
        );
    }

    #[test]
    fn slew_rate_is_limited_and_positions_are_quantised() {
        let (mut ptz, clock) = head();
        ptz.command(PtzCommand::PanTiltRate {
            pan_rad_s: 10.0,
            tilt_rad_s: -10.0,
        })
        .unwrap();
        clock.set(2.0);
        let a = ptz.true_state_at(1.5);
        let b = ptz.true_state_at(2.0);
        let rate = (b.pan_rad - a.pan_rad) / 0.5;
        assert!((rate - 60f64.to_radians()).abs() < 0.01, "rate {rate}");
        let step = 0.02f64.to_radians();
        assert!(((b.pan_rad / step) - (b.pan_rad / step).round()).abs() < 1e-6);
        // Tilt stops at its lower limit of −30°.
        assert!(
            (b.tilt_rad + 30f64.to_radians()).abs() < 1e-3,
            "tilt {}",
            b.tilt_rad
        );
    }

    #[test]
    fn zoom_transition_takes_time_and_reports_lag() {
        let (mut ptz, clock) = head();
        ptz.command(PtzCommand::Zoom { state: 2 }).unwrap();
        clock.set(0.13 + 0.35);
        let mid = ptz.true_state_at(0.13 + 0.35);
        assert!((mid.zoom_pos - 1.0).abs() < 0.02, "zoom {}", mid.zoom_pos);
        let table = ZoomTable::paper();
        assert!(mid.hfov_rad < table.hfov(0) && mid.hfov_rad > table.hfov(2));
        clock.set(2.0);
        let r = ptz.query().unwrap();
        assert_eq!(r.zoom_state, 2);
        assert!((r.t_s - (2.0 - 0.04)).abs() < 1e-12);
        assert!(matches!(
            ptz.command(PtzCommand::Zoom { state: 9 }),
            Err(PtzError::ZoomOutOfRange { state: 9, max: 7 })
        ));
    }

    #[test]
    fn absolute_move_arrives_and_stops() {
        let (mut ptz, clock) = head();
        ptz.command(PtzCommand::PanTiltAbsolute {
            pan_rad: -0.4,
            tilt_rad: 0.3,
        })
        .unwrap();
        clock.set(3.0);
        let s = ptz.true_state_at(3.0);
        assert!((s.pan_rad + 0.4).abs() < 0.001 && (s.tilt_rad - 0.3).abs() < 0.001);
    }

    #[test]
    fn silent_camera_times_out() {
        let (mut ptz, _clock) = head();
        ptz.set_faults(PtzFaults {
            silent: true,
            garble_every: 0,
        });
        assert!(matches!(ptz.query(), Err(PtzError::Timeout { .. })));
        assert!(ptz.command(PtzCommand::Stop).is_err());
    }
}
