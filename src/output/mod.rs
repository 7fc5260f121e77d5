//! Outputs. Every one carries the same object per estimate ([`Record`], DESIGN "Outputs share one
//! schema"): the trajectory log ([`trajlog`]), the UDP stream ([`udp`]), the status page's `/state`
//! ([`status`]); MAVLink ([`mavlink`]) carries its numbers in ODOMETRY.

pub mod http;
pub mod mavlink;
pub mod overlay;
pub mod status;
pub mod trajlog;
pub mod udp;

use crate::config::{LocalFrame, SiteConfig};
use crate::control::Mode;
use crate::estimate::localiser::Estimate;
use crate::types::{Detection, PtzPose, Roi};
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// Errors of an output; each names the file or address.
#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    #[error("{what}: {source}")]
    Io {
        what: String,
        source: std::io::Error,
    },
}

impl OutputError {
    pub fn io(what: impl std::fmt::Display, source: std::io::Error) -> Self {
        OutputError::Io {
            what: what.to_string(),
            source,
        }
    }
}

/// One processed frame as the outputs receive it: what the pipeline found, and the record of its
/// estimate when there was one.
pub struct FrameOutput {
    pub index: u64,
    pub t_s: f64,
    /// As captured: an output that wants RGB converts it on its own thread.
    pub image: Arc<crate::capture::convert::Pixels>,
    pub detection: Option<Detection>,
    pub rois: Vec<Roi>,
    pub pose: PtzPose,
    pub mode: Mode,
    pub record: Option<Record>,
}

/// Where processed frames go: the trajectory log, UDP, MAVLink, the status page, the recorder.
/// The service's output thread is a loop over sinks: `record` for each frame, `tick` every turn
/// (also without frames), `close` once at the end.
pub trait Sink: Send {
    /// Names the sink in log lines and counts.
    fn name(&self) -> &'static str;
    fn record(&mut self, frame: &FrameOutput, now_s: f64) -> Result<(), OutputError>;
    fn tick(&mut self, _now_s: f64) -> Result<(), OutputError> {
        Ok(())
    }
    fn close(&mut self) -> Result<(), OutputError> {
        Ok(())
    }
    /// Lines a log sink has written since it opened (the run summary's `log_lines`); none for a
    /// sink that keeps no log.
    fn lines_logged(&self) -> Option<u64> {
        None
    }
    /// Something the sink has to say once (a log that resumed after failed writes, and how many
    /// records it lost); the output thread logs it.
    fn take_notice(&mut self) -> Option<String> {
        None
    }
}

/// A non-blocking UDP socket on an ephemeral port of `target`'s address family (UDP JSON and
/// MAVLink send from one); `what` names the output in errors.
pub fn udp_sender(
    target: std::net::SocketAddr,
    what: &str,
) -> Result<std::net::UdpSocket, OutputError> {
    let any: std::net::SocketAddr = if target.is_ipv4() {
        (std::net::Ipv4Addr::UNSPECIFIED, 0).into()
    } else {
        (std::net::Ipv6Addr::UNSPECIFIED, 0).into()
    };
    let s = std::net::UdpSocket::bind(any).map_err(|e| OutputError::io(what, e))?;
    s.set_nonblocking(true)
        .map_err(|e| OutputError::io(what, e))?;
    Ok(s)
}

/// The position in the vehicle's local frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LocalPosition {
    pub frame: LocalFrame,
    /// North (forward for local_frd), east (right), down, metres.
    pub n_m: f64,
    pub e_m: f64,
    pub d_m: f64,
    pub covariance_m2: [[f64; 3]; 3],
}

/// One estimate, as every output carries it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Record {
    /// Exposure time of the frame on the process's monotonic clock.
    pub t_mono_s: f64,
    /// The same instant in UTC (RFC 3339) and as UNIX microseconds (MAVLink's time_usec).
    pub t_utc: String,
    pub time_usec: u64,
    pub frame_index: u64,
    /// "locked" while tracking, "searching" while the controller hunts for the marker.
    pub lock: String,
    /// The frame x_m, y_m, z_m and covariance_m2 are in: "camera_base", the camera's base frame
    /// (x forward at pan 0, y left, z up; origin at the pan/tilt centre).
    #[serde(default = "camera_base")]
    pub base_frame: String,
    pub x_m: f64,
    pub y_m: f64,
    pub z_m: f64,
    pub covariance_m2: [[f64; 3]; 3],
    pub local: LocalPosition,
    pub rho_m: f64,
    pub rho_var_m2: f64,
    pub azimuth_rad: f64,
    pub elevation_rad: f64,
    pub pan_rad: f64,
    pub tilt_rad: f64,
    pub zoom_state: u8,
    pub hfov_rad: f64,
    pub score: f64,
    /// Counts the times the track was re-acquired (the position may jump then).
    pub reset_counter: u8,
    /// 1 (worst) to 100 (best); from the detection score and the range's spread.
    pub quality: u8,
}

/// The name of the camera base frame in [`Record::base_frame`].
pub const CAMERA_BASE: &str = "camera_base";

fn camera_base() -> String {
    CAMERA_BASE.into()
}

/// The lock state's name in the outputs.
pub fn lock_name(mode: Mode) -> &'static str {
    match mode {
        Mode::Track => "locked",
        Mode::Search => "searching",
    }
}

/// Camera base (x forward, y left, z up) → the site's local frame (x north/forward, y east/right,
/// z down): a rotation by the heading about the vertical, y and z flipped, then the camera's
/// position, and the vehicle's reference point from the ring (`ring_to_vehicle_m`). Returns the
/// rotation too (for the covariance).
pub fn to_local(site: &SiteConfig, p: [f64; 3]) -> ([f64; 3], [[f64; 3]; 3]) {
    let (s, c) = site.heading_rad.sin_cos();
    // Columns: where the base frame's x, y (left), z (up) point in north-east-down.
    let r = [[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]];
    let mut out = site.camera_ned_m;
    for (i, o) in out.iter_mut().enumerate() {
        *o += r[i][0] * p[0] + r[i][1] * p[1] + r[i][2] * p[2] + site.ring_to_vehicle_m[i];
    }
    (out, r)
}

pub use crate::geometry::rotate_cov;

/// Quality 1–100: the detection's confidence, halved where ρ's standard deviation reaches 5 % of ρ.
pub fn quality(score: f64, rho_m: f64, rho_var_m2: f64) -> u8 {
    let rel = rho_var_m2.max(0.0).sqrt() / rho_m.abs().max(0.1);
    let spread = 1.0 / (1.0 + (rel / 0.05).powi(2));
    (score.clamp(0.0, 1.0) * spread * 100.0)
        .round()
        .clamp(1.0, 100.0) as u8
}

/// The wall-clock instant of a monotonic time, given one simultaneous reading of both clocks.
pub fn wall_time(
    t_mono_s: f64,
    now_mono_s: f64,
    now_wall: std::time::SystemTime,
) -> std::time::SystemTime {
    let back = now_mono_s - t_mono_s;
    if back >= 0.0 {
        now_wall - std::time::Duration::from_secs_f64(back)
    } else {
        now_wall + std::time::Duration::from_secs_f64(-back)
    }
}

/// The UTC a record gets for a time with no calendar (the simulator's virtual time, a replayed
/// recording): counted from the UNIX epoch, so `t_utc` 1970-01-01T00:00:…Z is the time itself.
pub fn epoch_wall(t_s: f64) -> std::time::SystemTime {
    std::time::UNIX_EPOCH + std::time::Duration::from_secs_f64(t_s.max(0.0))
}

/// Everything a record is made from.
pub struct RecordInput<'a> {
    pub estimate: &'a Estimate,
    pub pose: &'a PtzPose,
    pub frame_index: u64,
    pub mode: Mode,
    pub wall: std::time::SystemTime,
    pub reset_counter: u8,
}

impl Record {
    pub fn new(site: &SiteConfig, i: RecordInput<'_>) -> Record {
        let e = i.estimate;
        let p = e.position_m;
        let (l, r) = to_local(site, p);
        let time_usec = i
            .wall
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_micros() as u64)
            .unwrap_or(0);
        // Rounded to the microsecond so t_utc and time_usec name the same instant.
        let wall = std::time::UNIX_EPOCH + std::time::Duration::from_micros(time_usec);
        Record {
            t_mono_s: e.t_s,
            t_utc: humantime::format_rfc3339_micros(wall).to_string(),
            time_usec,
            frame_index: i.frame_index,
            lock: lock_name(i.mode).to_string(),
            base_frame: camera_base(),
            x_m: p[0],
            y_m: p[1],
            z_m: p[2],
            covariance_m2: e.covariance_m2,
            local: LocalPosition {
                frame: site.frame,
                n_m: l[0],
                e_m: l[1],
                d_m: l[2],
                covariance_m2: rotate_cov(&r, &e.covariance_m2),
            },
            rho_m: e.rho_m,
            rho_var_m2: e.rho_var_m2,
            azimuth_rad: e.azimuth_rad,
            elevation_rad: e.elevation_rad,
            pan_rad: i.pose.pan_rad,
            tilt_rad: i.pose.tilt_rad,
            zoom_state: e.zoom_state,
            hfov_rad: e.hfov_rad,
            score: e.score,
            reset_counter: i.reset_counter,
            quality: quality(e.score, e.rho_m, e.rho_var_m2),
        }
    }
}

#[cfg(test)]
/// Records of equal length for i < 900 (the rotation test counts lines by size).
pub(crate) fn sample_record(i: u64) -> Record {
    let i = 100 + i;
    Record {
        t_mono_s: i as f64,
        t_utc: "2026-12-12T00:00:00.000000Z".into(),
        time_usec: 1_800_000_000_000_000 + i * 80_000,
        frame_index: i,
        lock: "locked".into(),
        base_frame: "camera_base".into(),
        x_m: 10.0,
        y_m: 1.0,
        z_m: 2.0,
        covariance_m2: [[0.1, 0.0, 0.0], [0.0, 0.1, 0.0], [0.0, 0.0, 0.1]],
        local: LocalPosition {
            frame: crate::config::LocalFrame::LocalNed,
            n_m: 10.0,
            e_m: -1.0,
            d_m: -2.0,
            covariance_m2: [[0.1, 0.0, 0.0], [0.0, 0.1, 0.0], [0.0, 0.0, 0.1]],
        },
        rho_m: 10.2,
        rho_var_m2: 0.2,
        azimuth_rad: 0.1,
        elevation_rad: 0.2,
        pan_rad: 0.1,
        tilt_rad: 0.2,
        zoom_state: 3,
        hfov_rad: 0.5,
        score: 0.9,
        reset_counter: 0,
        quality: 80,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn site(h_deg: f64) -> SiteConfig {
        SiteConfig {
            frame: LocalFrame::LocalNed,
            heading_rad: h_deg.to_radians(),
            camera_ned_m: [1.0, 2.0, -1.5],
            mount: crate::lens::Mount::default(),
            ring_to_vehicle_m: [0.0; 3],
        }
    }

    #[test]
    fn base_frame_to_ned() {
        // Facing north: forward is north, left is west, up is −down.
        let (l, _) = to_local(&site(0.0), [10.0, 3.0, 4.0]);
        let want = [11.0, -1.0, -5.5];
        for k in 0..3 {
            assert!((l[k] - want[k]).abs() < 1e-12, "{l:?}");
        }
        // Facing east: forward is east, left is north.
        let (l, _) = to_local(&site(90.0), [10.0, 3.0, 0.0]);
        let want = [4.0, 12.0, -1.5];
        for k in 0..3 {
            assert!((l[k] - want[k]).abs() < 1e-12, "{l:?}");
        }
    }

    #[test]
    fn covariance_rotates_with_the_frame() {
        let (_, r) = to_local(&site(90.0), [0.0; 3]);
        let c = [[4.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 9.0]];
        let l = rotate_cov(&r, &c);
        // Forward variance (4) lands on east, left's (1) on north, up's on down.
        assert!((l[0][0] - 1.0).abs() < 1e-12 && (l[1][1] - 4.0).abs() < 1e-12);
        assert!((l[2][2] - 9.0).abs() < 1e-12 && l[0][1].abs() < 1e-12);
    }

    #[test]
    fn quality_falls_with_spread_and_stays_in_range() {
        let good = quality(0.9, 10.0, 0.01);
        let poor = quality(0.9, 10.0, 4.0);
        assert!(good > 80 && (1..20).contains(&poor), "{good} {poor}");
        assert_eq!(quality(0.0, 10.0, 0.0), 1);
        assert_eq!(quality(1.0, 10.0, 0.0), 100);
    }
}
