// Size: what every protocol and the worker share (the camera trait, commands, replies, zoom table, pose history with its head model); 142 lines of tests.
//! PTZ cameras (§III-E): the trait every camera implements, the zoom table, the simulated camera,
//! the real protocols (Panasonic AW over HTTP, VISCA over serial, UDP and TCP), a protocol-faithful
//! emulator of each, the worker that keeps the frame loop off the wire, and a limiter.

pub mod emulator;
pub mod limiter;
pub mod panasonic;
pub mod scale;
pub mod setup;
pub mod url;
pub mod virtual_ptz;
pub mod visca;
pub mod worker;

use serde::{Deserialize, Serialize};

/// Errors talking to a PTZ camera.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PtzError {
    #[error("camera did not answer within {timeout_ms} ms")]
    Timeout { timeout_ms: u64 },
    #[error("camera is busy; try again")]
    Busy,
    #[error("camera rejected the command: {0}")]
    Rejected(String),
    #[error("zoom state {state} is outside the zoom table (0..={max})")]
    ZoomOutOfRange { state: u8, max: u8 },
    #[error("camera reply could not be parsed: {0}")]
    Garbled(String),
    #[error("camera connection failed: {0}")]
    Io(String),
    #[error("invalid camera setting {name} = {value}: {allowed}")]
    Config {
        name: &'static str,
        value: String,
        allowed: &'static str,
    },
}

impl PtzError {
    /// Errors worth retrying later (the camera may answer next time).
    pub fn is_transient(&self) -> bool {
        matches!(
            self,
            PtzError::Timeout { .. } | PtzError::Busy | PtzError::Garbled(_) | PtzError::Io(_)
        )
    }
}

/// What the controller asks a camera to do. Angles are ours: pan positive left, tilt positive up.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum PtzCommand {
    /// Steer by speed (rad/s); the rate holds until the next command.
    PanTiltRate { pan_rad_s: f64, tilt_rad_s: f64 },
    /// Go to an absolute pan/tilt.
    PanTiltAbsolute { pan_rad: f64, tilt_rad: f64 },
    /// Go to a zoom state of the zoom table.
    Zoom { state: u8 },
    /// Go to a zoom position between states (units of zoom states; the emulator's absolute zoom).
    ZoomTo { zoom_pos: f64 },
    /// Zoom continuously: −1 towards wide, +1 towards tele, 0 stops the zoom.
    ZoomDrive { direction: i8 },
    /// Stop pan/tilt motion.
    Stop,
}

/// A timestamped position reply: where the head was at `t_s` (monotonic clock of the frames).
/// Protocols that read pan/tilt and zoom in separate transactions (Panasonic AW) say which part
/// this reply measured; the other part repeats the last value and is not used for interpolation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PtzReport {
    pub t_s: f64,
    pub pan_rad: f64,
    pub tilt_rad: f64,
    pub zoom_state: u8,
    /// The zoom position the camera reports, in units of zoom states (fractional while zooming).
    pub zoom_pos: f64,
    /// This reply measured pan/tilt.
    pub has_pan_tilt: bool,
    /// This reply measured the zoom.
    pub has_zoom: bool,
}

impl PtzReport {
    /// A reply that measured everything.
    pub fn full(t_s: f64, pan_rad: f64, tilt_rad: f64, zoom_pos: f64) -> Self {
        PtzReport {
            t_s,
            pan_rad,
            tilt_rad,
            zoom_state: zoom_pos.round().clamp(0.0, 255.0) as u8,
            zoom_pos,
            has_pan_tilt: true,
            has_zoom: true,
        }
    }
}

/// What a command that went out set the head doing, for dead reckoning between replies.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Motion {
    /// Pan/tilt at these rates (rad/s) until the next command.
    Rate(f64, f64),
    /// Pan/tilt doing something the model does not follow (an absolute move).
    Unknown,
    /// Zoom towards this position (units of zoom states).
    ZoomTo(f64),
    /// Zoom doing something the model does not follow (a continuous drive).
    ZoomUnknown,
}

impl Motion {
    /// The motion `cmd` asks for, with rates as given.
    pub fn of(cmd: &PtzCommand) -> Motion {
        match *cmd {
            PtzCommand::PanTiltRate {
                pan_rad_s,
                tilt_rad_s,
            } => Motion::Rate(pan_rad_s, tilt_rad_s),
            PtzCommand::Stop => Motion::Rate(0.0, 0.0),
            PtzCommand::PanTiltAbsolute { .. } => Motion::Unknown,
            PtzCommand::Zoom { state } => Motion::ZoomTo(state as f64),
            PtzCommand::ZoomTo { zoom_pos } => Motion::ZoomTo(zoom_pos),
            PtzCommand::ZoomDrive { .. } => Motion::ZoomUnknown,
        }
    }
}

/// The commands of one frame: at most four (the start's stop and zoom-out, one rate, one zoom
/// step), so a fixed capacity is the truth of the data.
pub type Commands = heapless::Vec<PtzCommand, 4>;

/// Appends to a frame's commands; the controller sends at most [`Commands`]' capacity a frame.
pub fn push_command(cmds: &mut Commands, c: PtzCommand) {
    cmds.push(c)
        .expect("at most four commands a frame: start (2), a rate, a zoom step");
}

/// The head's whole position (pan, tilt, zoom position), asking up to `tries` times: a
/// Panasonic AW answers pan/tilt and zoom in separate transactions, so one reply may hold half.
/// The error is the last transaction's, or a garbled reply when no try gave both halves.
pub fn query_complete(cam: &mut dyn PtzCamera, tries: usize) -> Result<(f64, f64, f64), PtzError> {
    let (mut pan_tilt, mut zoom, mut err) = (None, None, None);
    for _ in 0..tries {
        match cam.query() {
            Ok(r) => {
                if r.has_pan_tilt {
                    pan_tilt = Some((r.pan_rad, r.tilt_rad));
                }
                if r.has_zoom {
                    zoom = Some(r.zoom_pos);
                }
            }
            Err(e) => err = Some(e),
        }
        if let (Some((p, t)), Some(z)) = (pan_tilt, zoom) {
            return Ok((p, t, z));
        }
    }
    Err(err.unwrap_or_else(|| PtzError::Garbled("no complete position reply".into())))
}

/// A pan/tilt/zoom camera. Real ones speak a protocol; the simulated one models latency and limits.
pub trait PtzCamera: Send {
    /// Sends a command. It takes effect after the camera's latency; this call does not wait for it.
    fn command(&mut self, cmd: PtzCommand) -> Result<(), PtzError>;
    /// Asks for the head's position. The reply says for which time it holds.
    fn query(&mut self) -> Result<PtzReport, PtzError>;
    /// Shortest time between two transactions the camera accepts (Panasonic AW: 130 ms).
    fn min_interval_s(&self) -> f64 {
        0.0
    }
    /// False when sending `cmd` would put the same bytes on the wire as the last command did, so
    /// the worker can drop it without spending a transaction.
    fn would_send(&self, _cmd: &PtzCommand) -> bool {
        true
    }
    /// The protocol's name for logs and reports.
    fn protocol(&self) -> &'static str {
        "virtual"
    }
    /// The pan and tilt ranges the protocol can address, radians (smaller first); an absolute
    /// move beyond them is clamped to them. `None` where the camera states none.
    fn range_rad(&self) -> Option<((f64, f64), (f64, f64))> {
        None
    }
    /// What the head does once `cmd` takes effect, with rates as the protocol encodes them
    /// (speed codes are coarse).
    fn motion_of(&self, cmd: &PtzCommand) -> Motion {
        Motion::of(cmd)
    }
    /// One camera set-up transaction (focus, iris, white balance: [`setup`]). `s` carries the
    /// protocol details a step needs (VISCA's focus range).
    fn setup(&mut self, step: &setup::SetupStep, _s: &setup::CameraSetup) -> Result<(), PtzError> {
        Err(PtzError::Rejected(format!(
            "{step:?}: camera set-up is not supported by the {} protocol",
            self.protocol()
        )))
    }
}

impl PtzCamera for Box<dyn PtzCamera> {
    fn command(&mut self, cmd: PtzCommand) -> Result<(), PtzError> {
        (**self).command(cmd)
    }
    fn query(&mut self) -> Result<PtzReport, PtzError> {
        (**self).query()
    }
    fn min_interval_s(&self) -> f64 {
        (**self).min_interval_s()
    }
    fn would_send(&self, cmd: &PtzCommand) -> bool {
        (**self).would_send(cmd)
    }
    fn protocol(&self) -> &'static str {
        (**self).protocol()
    }
    fn motion_of(&self, cmd: &PtzCommand) -> Motion {
        (**self).motion_of(cmd)
    }
    fn range_rad(&self) -> Option<((f64, f64), (f64, f64))> {
        (**self).range_rad()
    }
    fn setup(&mut self, step: &setup::SetupStep, s: &setup::CameraSetup) -> Result<(), PtzError> {
        (**self).setup(step, s)
    }
}

/// The predefined zoom states and their calibrated horizontal field of view (§III-E).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ZoomTable {
    /// HFOV per state, radians, widest first.
    pub hfov_rad: Vec<f64>,
}

impl ZoomTable {
    /// The paper's AW-HE40 calibration: 54, 45.01, 37.87, 30.67, 24.21, 18.11, 12.99, 8.59°.
    pub fn paper() -> Self {
        ZoomTable {
            hfov_rad: [54.0, 45.01, 37.87, 30.67, 24.21, 18.11, 12.99, 8.59]
                .iter()
                .map(|d: &f64| d.to_radians())
                .collect(),
        }
    }

    pub fn max_state(&self) -> u8 {
        (self.hfov_rad.len() - 1) as u8
    }

    /// HFOV of a state; states past the table clamp to its ends.
    pub fn hfov(&self, state: u8) -> f64 {
        self.hfov_rad[(state as usize).min(self.hfov_rad.len() - 1)]
    }

    /// HFOV at a fractional zoom position between calibrated states. The focal length moves
    /// smoothly with the zoom, so interpolate log tan(HFOV/2) (log focal length).
    pub fn hfov_at(&self, zoom_pos: f64) -> f64 {
        let t = &self.hfov_rad;
        if t.len() == 1 || !zoom_pos.is_finite() {
            return t[0];
        }
        let z = zoom_pos.clamp(0.0, (t.len() - 1) as f64);
        let i = (z.floor() as usize).min(t.len() - 2);
        let k = z - i as f64;
        let l0 = (t[i] / 2.0).tan().ln();
        let l1 = (t[i + 1] / 2.0).tan().ln();
        2.0 * (l0 + k * (l1 - l0)).exp().atan()
    }
}

impl Default for ZoomTable {
    fn default() -> Self {
        Self::paper()
    }
}

/// Interpolates the pose at time `t` from timestamped reports (sorted by time). Outside the span
/// the nearest report holds; zoom takes the state of the report at or before `t`.
pub fn interpolate_pose(
    reports: &std::collections::VecDeque<PtzReport>,
    t: f64,
) -> Option<crate::types::PtzPose> {
    use crate::types::PtzPose;
    let first = reports.front()?;
    let last = reports.back()?;
    let pose = |r: &PtzReport| PtzPose {
        pan_rad: r.pan_rad,
        tilt_rad: r.tilt_rad,
        zoom_state: r.zoom_state,
        zoom_pos: r.zoom_pos,
    };
    if t <= first.t_s {
        return Some(pose(first));
    }
    if t >= last.t_s {
        return Some(pose(last));
    }
    let i = reports.partition_point(|r| r.t_s <= t);
    let (r0, r1) = (&reports[i - 1], &reports[i]);
    let span = r1.t_s - r0.t_s;
    let k = if span > 0.0 { (t - r0.t_s) / span } else { 1.0 };
    Some(PtzPose {
        pan_rad: r0.pan_rad + k * crate::geometry::wrap_pi(r1.pan_rad - r0.pan_rad),
        tilt_rad: r0.tilt_rad + k * (r1.tilt_rad - r0.tilt_rad),
        zoom_state: r0.zoom_state,
        zoom_pos: r0.zoom_pos + k * (r1.zoom_pos - r0.zoom_pos),
    })
}

/// How the head answers commands, for dead reckoning between position replies: the camera's
/// calibration, like its position age (AW-HE40-like defaults, the simulator's head).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeadModel {
    /// From a command's transaction to the head acting on it (§III-E: about 130 ms).
    pub latency_s: f64,
    /// Pan/tilt acceleration, rad/s².
    pub accel_rad_s2: f64,
    /// Zoom speed, zoom states per second.
    pub zoom_states_per_s: f64,
    /// Longest time past the newest reply that the model carries the pose on.
    pub max_horizon_s: f64,
}

impl Default for HeadModel {
    fn default() -> Self {
        HeadModel {
            latency_s: 0.13,
            accel_rad_s2: 150f64.to_radians(),
            zoom_states_per_s: 1.0 / 0.35,
            max_horizon_s: 1.0,
        }
    }
}

/// ∫₀^τ of a rate that ramps from `v0` to `v1` at `accel`, and the rate at τ.
fn ramp(v0: f64, v1: f64, accel: f64, tau: f64) -> (f64, f64) {
    let dv = v1 - v0;
    let d = if accel.is_finite() && accel > 0.0 {
        dv.abs() / accel
    } else {
        0.0
    };
    let sg = dv.signum() * accel;
    if tau <= d {
        (v0 * tau + 0.5 * sg * tau * tau, v0 + sg * tau)
    } else {
        (v0 * d + 0.5 * sg * d * d + v1 * (tau - d), v1)
    }
}

/// Recent position replies, for the pose at a frame's exposure time (DESIGN: never the pose read
/// later). Keeps a few seconds; pan/tilt and zoom are interpolated from the replies that measured
/// them. Past the newest reply (and between two replies, as a correction that still meets both)
/// the pose follows the commands that went out through a [`HeadModel`], when one is set and
/// the motion is one it follows; otherwise pan/tilt is extrapolated from the last two replies
/// for at most `max_extrapolation_s` and the zoom holds.
#[derive(Debug, Clone)]
pub struct PoseHistory {
    pan_tilt: std::collections::VecDeque<PtzReport>,
    zoom: std::collections::VecDeque<PtzReport>,
    keep_s: f64,
    max_extrapolation_s: f64,
    model: Option<HeadModel>,
    /// (time the head acts on it, pan rate, tilt rate); NaN rates: a motion the model cannot
    /// follow.
    rates: std::collections::VecDeque<(f64, f64, f64)>,
    /// (time the zoom starts moving, target position); NaN: not followed.
    zoom_targets: std::collections::VecDeque<(f64, f64)>,
    /// Entries were dropped, so the rate before the first kept one is unknown.
    rates_trimmed: bool,
}

fn push_bounded(q: &mut std::collections::VecDeque<PtzReport>, r: PtzReport, keep_s: f64) {
    if q.back().is_some_and(|last| r.t_s <= last.t_s) {
        return;
    }
    q.push_back(r);
    while q.len() > 2 && q.front().is_some_and(|f| f.t_s < r.t_s - keep_s) {
        q.pop_front();
    }
}

impl PoseHistory {
    pub fn new(keep_s: f64, max_extrapolation_s: f64) -> Self {
        PoseHistory {
            pan_tilt: std::collections::VecDeque::new(),
            zoom: std::collections::VecDeque::new(),
            keep_s,
            max_extrapolation_s,
            model: None,
            rates: std::collections::VecDeque::new(),
            zoom_targets: std::collections::VecDeque::new(),
            rates_trimmed: false,
        }
    }

    /// Follows the commands through `model` from now on.
    pub fn with_model(mut self, model: Option<HeadModel>) -> Self {
        self.model = model;
        self
    }

    /// Adds a reply; replies older than the newest one of their kind are ignored.
    pub fn push(&mut self, r: PtzReport) {
        if r.has_pan_tilt {
            push_bounded(&mut self.pan_tilt, r, self.keep_s);
        }
        if r.has_zoom {
            push_bounded(&mut self.zoom, r, self.keep_s);
        }
    }

    /// Records a command that went out at `t_sent`.
    pub fn push_motion(&mut self, t_sent: f64, m: Motion) {
        let Some(model) = self.model else {
            return;
        };
        let t = t_sent + model.latency_s;
        let keep_from = t - self.keep_s - model.max_horizon_s;
        match m {
            Motion::Rate(p, q) => self.rates.push_back((t, p, q)),
            Motion::Unknown => self.rates.push_back((t, f64::NAN, f64::NAN)),
            Motion::ZoomTo(z) => self.zoom_targets.push_back((t, z)),
            Motion::ZoomUnknown => self.zoom_targets.push_back((t, f64::NAN)),
        }
        // Keep one entry from before the window: it gives the rate the window starts with.
        while self.rates.len() > 1 && self.rates[1].0 < keep_from {
            self.rates.pop_front();
            self.rates_trimmed = true;
        }
        while self.zoom_targets.len() > 1 && self.zoom_targets[1].0 < keep_from {
            self.zoom_targets.pop_front();
        }
    }

    /// The newest pan/tilt reply.
    pub fn latest(&self) -> Option<&PtzReport> {
        self.pan_tilt.back()
    }

    /// Time of the newest reply of either kind.
    pub fn latest_t(&self) -> Option<f64> {
        let a = self.pan_tilt.back().map(|r| r.t_s);
        let b = self.zoom.back().map(|r| r.t_s);
        match (a, b) {
            (Some(a), Some(b)) => Some(a.max(b)),
            (a, b) => a.or(b),
        }
    }

    /// The pose at time `t`.
    pub fn at(&self, t: f64) -> Option<crate::types::PtzPose> {
        let mut pose = self.pan_tilt_at(t)?;
        if let Some((zoom_pos, zoom_state)) = self.zoom_at(t) {
            pose.zoom_pos = zoom_pos;
            pose.zoom_state = zoom_state;
        }
        Some(pose)
    }

    /// The pan and tilt the commanded rates add over [a, b], or `None` where the model does not
    /// know them.
    fn rate_integral(&self, a: f64, b: f64) -> Option<(f64, f64)> {
        let m = self.model?;
        if b <= a {
            return Some((0.0, 0.0));
        }
        if self.rates_trimmed && self.rates.front().is_none_or(|r| a < r.0) {
            return None;
        }
        let acc = m.accel_rad_s2;
        let (mut sum_p, mut sum_t) = (0.0, 0.0);
        // Segment [start, end) ramps from the rate `v` it starts with towards `target`; before
        // the first command the head is at rest (the controller's first command is a stop).
        let (mut start, mut v, mut target) = (f64::NEG_INFINITY, (0.0, 0.0), (0.0_f64, 0.0_f64));
        let n = self.rates.len();
        for i in 0..=n {
            let end = if i < n {
                self.rates[i].0
            } else {
                f64::INFINITY
            };
            let (lo, hi) = (a.max(start), b.min(end));
            if hi > lo {
                if target.0.is_nan() || target.1.is_nan() {
                    return None;
                }
                if start.is_finite() {
                    let int = |v0: f64, v1: f64| {
                        ramp(v0, v1, acc, hi - start).0 - ramp(v0, v1, acc, lo - start).0
                    };
                    sum_p += int(v.0, target.0);
                    sum_t += int(v.1, target.1);
                } else {
                    sum_p += target.0 * (hi - lo);
                    sum_t += target.1 * (hi - lo);
                }
            }
            if end >= b {
                break;
            }
            v = if target.0.is_nan() || target.1.is_nan() {
                // An absolute move ends at rest.
                (0.0, 0.0)
            } else if start.is_finite() {
                (
                    ramp(v.0, target.0, acc, end - start).1,
                    ramp(v.1, target.1, acc, end - start).1,
                )
            } else {
                target
            };
            start = end;
            target = (self.rates[i].1, self.rates[i].2);
        }
        Some((sum_p, sum_t))
    }

    fn zoom_at(&self, t: f64) -> Option<(f64, u8)> {
        let q = &self.zoom;
        let last = q.back()?;
        if let (Some(m), true) = (self.model, t > last.t_s) {
            // From the newest reply, move towards the target in force at each moment.
            let t_end = t.min(last.t_s + m.max_horizon_s);
            let t_reply = last.t_s;
            let mut z = last.zoom_pos;
            let mut tc = t_reply;
            let mut target = self
                .zoom_targets
                .iter()
                .rev()
                .find(|e| e.0 <= tc)
                .map(|e| e.1);
            let step = |z: f64, target: Option<f64>, dt: f64| match target {
                Some(g) if g.is_finite() => {
                    let d = m.zoom_states_per_s * dt;
                    z + (g - z).clamp(-d, d)
                }
                _ => z,
            };
            for e in self
                .zoom_targets
                .iter()
                .filter(|e| e.0 > t_reply && e.0 <= t_end)
            {
                z = step(z, target, e.0 - tc);
                tc = e.0;
                target = Some(e.1);
            }
            z = step(z, target, t_end - tc);
            return Some((z, z.round().clamp(0.0, 255.0) as u8));
        }
        interpolate_pose(q, t).map(|p| (p.zoom_pos, p.zoom_state))
    }

    fn pan_tilt_at(&self, t: f64) -> Option<crate::types::PtzPose> {
        use crate::types::PtzPose;
        let q = &self.pan_tilt;
        let n = q.len();
        let last = q.back()?;
        let shifted = |r: &PtzReport, (dp, dt): (f64, f64)| PtzPose {
            pan_rad: crate::geometry::wrap_pi(r.pan_rad + dp),
            tilt_rad: r.tilt_rad + dt,
            zoom_state: r.zoom_state,
            zoom_pos: r.zoom_pos,
        };
        if let Some(m) = self.model {
            if t > last.t_s {
                let t_end = t.min(last.t_s + m.max_horizon_s);
                if let Some(d) = self.rate_integral(last.t_s, t_end) {
                    return Some(shifted(last, d));
                }
            } else if n >= 2 && t > q[0].t_s && t < last.t_s {
                // Between two replies: the model's path, bent linearly so it meets both.
                let i = q.partition_point(|r| r.t_s <= t);
                let (r0, r1) = (&q[i - 1], &q[i]);
                if let (Some(full), Some(part)) = (
                    self.rate_integral(r0.t_s, r1.t_s),
                    self.rate_integral(r0.t_s, t),
                ) {
                    let k = (t - r0.t_s) / (r1.t_s - r0.t_s);
                    let miss_p = crate::geometry::wrap_pi(r1.pan_rad - r0.pan_rad) - full.0;
                    let miss_t = (r1.tilt_rad - r0.tilt_rad) - full.1;
                    return Some(shifted(r0, (part.0 + k * miss_p, part.1 + k * miss_t)));
                }
            }
        }
        if t > last.t_s && n >= 2 {
            let prev = &q[n - 2];
            let span = last.t_s - prev.t_s;
            if span > 0.0 {
                let dt = (t - last.t_s).min(self.max_extrapolation_s);
                let k = dt / span;
                return Some(PtzPose {
                    pan_rad: last.pan_rad
                        + k * crate::geometry::wrap_pi(last.pan_rad - prev.pan_rad),
                    tilt_rad: last.tilt_rad + k * (last.tilt_rad - prev.tilt_rad),
                    zoom_state: last.zoom_state,
                    zoom_pos: last.zoom_pos,
                });
            }
        }
        interpolate_pose(q, t)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rep(t: f64, pan: f64) -> PtzReport {
        PtzReport::full(t, pan, 0.5 * pan, 1.0)
    }

    #[test]
    fn pose_is_interpolated_and_briefly_extrapolated() {
        let mut h = PoseHistory::new(2.0, 0.1);
        h.push(rep(0.0, 0.0));
        h.push(rep(0.1, 0.1));
        h.push(rep(0.2, 0.3));
        let p = h.at(0.15).unwrap();
        assert!((p.pan_rad - 0.2).abs() < 1e-12 && (p.tilt_rad - 0.1).abs() < 1e-12);
        let p = h.at(0.25).unwrap();
        assert!((p.pan_rad - 0.4).abs() < 1e-12);
        // Extrapolation is capped at 0.1 s past the newest reply.
        let p = h.at(5.0).unwrap();
        assert!((p.pan_rad - 0.5).abs() < 1e-12);
        h.push(rep(0.1, 9.0));
        assert_eq!(h.latest().unwrap().t_s, 0.2);
    }

    #[test]
    fn pan_tilt_and_zoom_interpolate_from_their_own_replies() {
        let mut h = PoseHistory::new(2.0, 0.1);
        let mut pt = |t: f64, pan: f64| {
            let mut r = PtzReport::full(t, pan, 0.0, 0.0);
            r.has_zoom = false;
            r
        };
        let z = |t: f64, zoom: f64| {
            let mut r = PtzReport::full(t, 0.0, 0.0, zoom);
            r.has_pan_tilt = false;
            r
        };
        h.push(pt(0.0, 0.0));
        h.push(z(0.05, 1.0));
        h.push(pt(0.2, 0.2));
        h.push(z(0.25, 2.0));
        // The zoom reply's stale pan (0) must not pull the pan interpolation.
        let p = h.at(0.1).unwrap();
        assert!((p.pan_rad - 0.1).abs() < 1e-12, "pan {}", p.pan_rad);
        assert!((p.zoom_pos - 1.25).abs() < 1e-12, "zoom {}", p.zoom_pos);
        assert_eq!(h.latest_t(), Some(0.25));
        let _ = &mut pt;
    }

    #[test]
    fn zoom_table_matches_the_paper() {
        let z = ZoomTable::paper();
        assert_eq!(z.max_state(), 7);
        assert!((z.hfov(0).to_degrees() - 54.0).abs() < 1e-12);
        assert!((z.hfov(7).to_degrees() - 8.59).abs() < 1e-12);
        assert!((z.hfov(200) - z.hfov(7)).abs() < 1e-15);
    }

    fn model() -> HeadModel {
        HeadModel {
            latency_s: 0.1,
            accel_rad_s2: 2.0,
            zoom_states_per_s: 2.0,
            max_horizon_s: 1.0,
        }
    }

    #[test]
    fn the_pose_follows_the_commanded_rate_past_the_last_reply() {
        let mut h = PoseHistory::new(3.0, 0.1).with_model(Some(model()));
        h.push_motion(0.0, Motion::Rate(0.0, 0.0));
        h.push(PtzReport::full(0.05, 0.0, 0.0, 0.0));
        // 0.4 rad/s left from t = 0.2 (sent at 0.1): ramps at 2 rad/s² for 0.2 s, then holds.
        h.push_motion(0.1, Motion::Rate(0.4, -0.2));
        let p = h.at(0.3).unwrap();
        // ∫ over the ramp's first 0.1 s: ½·2·0.1² = 0.01.
        assert!((p.pan_rad - 0.01).abs() < 1e-12, "{}", p.pan_rad);
        let p = h.at(0.6).unwrap();
        // Ramp done at 0.4 (0.04 rad), then 0.4 rad/s for 0.2 s.
        assert!((p.pan_rad - 0.12).abs() < 1e-12, "{}", p.pan_rad);
        // Tilt ramps at the same acceleration to −0.2: 0.1 s, −0.01 rad, then −0.2 rad/s.
        assert!(
            (p.tilt_rad - (-0.01 - 0.2 * 0.3)).abs() < 1e-12,
            "{}",
            p.tilt_rad
        );
        // Carried on for at most max_horizon_s past the reply.
        let far = h.at(10.0).unwrap();
        let edge = h.at(1.05).unwrap();
        assert_eq!(far.pan_rad, edge.pan_rad);
    }

    #[test]
    fn between_replies_the_model_bends_to_meet_both() {
        let mut h = PoseHistory::new(3.0, 0.1).with_model(Some(model()));
        h.push_motion(-1.0, Motion::Rate(0.0, 0.0));
        h.push(PtzReport::full(0.0, 0.0, 0.0, 0.0));
        h.push_motion(-0.1, Motion::Rate(0.5, 0.0));
        // The head really moved 0.06 rad by t = 0.4 (the model says 0.1375).
        h.push(PtzReport::full(0.4, 0.06, 0.0, 0.0));
        assert!((h.at(0.0).unwrap().pan_rad - 0.0).abs() < 1e-12);
        assert!((h.at(0.4).unwrap().pan_rad - 0.06).abs() < 1e-12);
        // Halfway: the model's path (a ramp to 0.5 rad/s that ends at 0.25 s) plus half the miss.
        let model_at = |t: f64| {
            let r = super::ramp(0.0, 0.5, 2.0, t);
            r.0
        };
        let miss = 0.06 - model_at(0.4);
        let want = model_at(0.2) + 0.5 * miss;
        assert!((h.at(0.2).unwrap().pan_rad - want).abs() < 1e-12);
    }

    #[test]
    fn an_absolute_move_falls_back_to_extrapolation() {
        let mut h = PoseHistory::new(3.0, 0.1).with_model(Some(model()));
        h.push_motion(0.0, Motion::Unknown);
        h.push(PtzReport::full(0.2, 0.0, 0.0, 0.0));
        h.push(PtzReport::full(0.3, 0.1, 0.0, 0.0));
        // Linear from the last two replies, capped at 0.1 s.
        assert!((h.at(0.35).unwrap().pan_rad - 0.15).abs() < 1e-12);
        assert!((h.at(5.0).unwrap().pan_rad - 0.2).abs() < 1e-12);
    }

    #[test]
    fn the_zoom_moves_towards_its_target_between_replies() {
        let mut h = PoseHistory::new(3.0, 0.1).with_model(Some(model()));
        let mut r = PtzReport::full(0.0, 0.0, 0.0, 1.0);
        r.has_pan_tilt = false;
        h.push(r);
        h.push_motion(0.0, Motion::ZoomTo(3.0));
        // Starts at 0.1, 2 states per second: 1.5 at 0.35, there (3) from 1.1 on.
        assert!((h.zoom_at(0.35).unwrap().0 - 1.5).abs() < 1e-12);
        assert_eq!(h.zoom_at(0.35).unwrap().1, 2);
        assert!((h.zoom_at(0.95).unwrap().0 - 2.7).abs() < 1e-12);
        // Without a model the last reply holds.
        let mut h = PoseHistory::new(3.0, 0.1);
        h.push(r);
        h.push_motion(0.0, Motion::ZoomTo(3.0));
        assert_eq!(h.zoom_at(0.95).unwrap().0, 1.0);
    }
}
