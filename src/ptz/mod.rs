//! PTZ cameras (§III-E): the trait every camera implements, the zoom table, the simulated camera,
//! the real protocols (Panasonic AW over HTTP, VISCA over serial, UDP and TCP), a protocol-faithful
//! emulator of each, the worker that keeps the frame loop off the wire, and a limiter.

pub mod emulator;
pub mod limiter;
pub mod panasonic;
pub mod scale;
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

/// Recent position replies, for the pose at a frame's exposure time (DESIGN: never the pose read
/// later). Keeps a few seconds; pan/tilt and zoom are interpolated from the replies that measured
/// them; pan/tilt is extrapolated from the last two replies for at most `max_extrapolation_s`.
#[derive(Debug, Clone)]
pub struct PoseHistory {
    pan_tilt: std::collections::VecDeque<PtzReport>,
    zoom: std::collections::VecDeque<PtzReport>,
    keep_s: f64,
    max_extrapolation_s: f64,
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
        }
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
        if let Some(z) = self.zoom_at(t) {
            pose.zoom_pos = z.zoom_pos;
            pose.zoom_state = z.zoom_state;
        }
        Some(pose)
    }

    fn zoom_at(&self, t: f64) -> Option<crate::types::PtzPose> {
        interpolate_pose(&self.zoom, t)
    }

    fn pan_tilt_at(&self, t: f64) -> Option<crate::types::PtzPose> {
        let q = &self.pan_tilt;
        let n = q.len();
        let last = q.back()?;
        if t > last.t_s && n >= 2 {
            let prev = &q[n - 2];
            let span = last.t_s - prev.t_s;
            if span > 0.0 {
                let dt = (t - last.t_s).min(self.max_extrapolation_s);
                let k = dt / span;
                return Some(crate::types::PtzPose {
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
}
