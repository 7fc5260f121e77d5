//! PTZ cameras (§III-E): the trait every camera implements, the zoom table, and the simulated
//! camera.

pub mod virtual_ptz;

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
    /// Stop pan/tilt motion.
    Stop,
}

/// A timestamped position reply: where the head was at `t_s` (monotonic clock of the frames).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PtzReport {
    pub t_s: f64,
    pub pan_rad: f64,
    pub tilt_rad: f64,
    pub zoom_state: u8,
    /// The zoom position the camera reports, in units of zoom states (fractional while zooming).
    pub zoom_pos: f64,
}

/// A pan/tilt/zoom camera. Real ones speak a protocol; the simulated one models latency and limits.
pub trait PtzCamera: Send {
    /// Sends a command. It takes effect after the camera's latency; this call does not wait for it.
    fn command(&mut self, cmd: PtzCommand) -> Result<(), PtzError>;
    /// Asks for the head's position. The reply says for which time it holds.
    fn query(&mut self) -> Result<PtzReport, PtzError>;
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
pub fn interpolate_pose(reports: &[PtzReport], t: f64) -> Option<crate::types::PtzPose> {
    use crate::types::PtzPose;
    let first = reports.first()?;
    let last = reports.last()?;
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
/// later). Keeps a few seconds; extrapolates from the last two replies for at most
/// `max_extrapolation_s` past the newest one.
#[derive(Debug, Clone)]
pub struct PoseHistory {
    reports: std::collections::VecDeque<PtzReport>,
    keep_s: f64,
    max_extrapolation_s: f64,
}

impl PoseHistory {
    pub fn new(keep_s: f64, max_extrapolation_s: f64) -> Self {
        PoseHistory {
            reports: std::collections::VecDeque::new(),
            keep_s,
            max_extrapolation_s,
        }
    }

    /// Adds a reply; replies older than the newest one are ignored.
    pub fn push(&mut self, r: PtzReport) {
        if self.reports.back().is_some_and(|last| r.t_s <= last.t_s) {
            return;
        }
        self.reports.push_back(r);
        while self
            .reports
            .front()
            .is_some_and(|f| f.t_s < r.t_s - self.keep_s)
        {
            self.reports.pop_front();
        }
    }

    pub fn latest(&self) -> Option<&PtzReport> {
        self.reports.back()
    }

    /// The pose at time `t`.
    pub fn at(&self, t: f64) -> Option<crate::types::PtzPose> {
        let n = self.reports.len();
        let last = self.reports.back()?;
        if t > last.t_s && n >= 2 {
            let prev = &self.reports[n - 2];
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
        let (a, b) = self.reports.as_slices();
        if b.is_empty() {
            interpolate_pose(a, t)
        } else {
            let v: Vec<PtzReport> = self.reports.iter().copied().collect();
            interpolate_pose(&v, t)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rep(t: f64, pan: f64) -> PtzReport {
        PtzReport {
            t_s: t,
            pan_rad: pan,
            tilt_rad: 0.5 * pan,
            zoom_state: 1,
            zoom_pos: 1.0,
        }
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
    fn zoom_table_matches_the_paper() {
        let z = ZoomTable::paper();
        assert_eq!(z.max_state(), 7);
        assert!((z.hfov(0).to_degrees() - 54.0).abs() < 1e-12);
        assert!((z.hfov(7).to_degrees() - 8.59).abs() < 1e-12);
        assert!((z.hfov(200) - z.hfov(7)).abs() < 1e-15);
    }
}
