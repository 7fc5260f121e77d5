//! MAVLink 2 to a flight controller: `ODOMETRY` (#331) per estimate and `HEARTBEAT` at 1 Hz, over
//! UDP or a serial port. Messages are encoded by the `mavlink` crate; the link is ours (a UDP
//! socket or `serialport`, so no libudev is needed).
//!
//! ODOMETRY as PX4's EKF2 and ArduPilot read an external vision position: frame_id
//! MAV_FRAME_LOCAL_NED (or LOCAL_FRD), child_frame_id MAV_FRAME_BODY_FRD, estimator_type
//! MAV_ESTIMATOR_TYPE_VISION (EKF2 ignores MOCAP), orientation and velocity unknown (NaN, so the
//! autopilot fuses the position only), pose_covariance's position block from the filter and NaN
//! elsewhere, quality 1–100, reset_counter bumped when the track is re-acquired.

use super::{OutputError, Record};
use crate::config::{LocalFrame, MavlinkConfig, MavlinkLink};
use mavlink::dialects::common::{
    MavAutopilot, MavEstimatorType, MavFrame, MavMessage, MavModeFlag, MavState, MavType,
    HEARTBEAT_DATA, ODOMETRY_DATA,
};
use mavlink::{MavHeader, MavlinkVersion};
use std::io::Write;
use std::net::{SocketAddr, UdpSocket};

enum Link {
    Udp(UdpSocket, SocketAddr),
    Serial(Box<dyn serialport::SerialPort>),
}

pub struct MavlinkSink {
    link: Link,
    system_id: u8,
    component_id: u8,
    sequence: u8,
    last_heartbeat_s: f64,
    pub sent: u64,
    pub errors: u64,
    what: String,
}

/// Index of (row, column) in the upper-right triangle of a 6×6 matrix, row-major.
pub fn upper_index(i: usize, j: usize) -> usize {
    let (i, j) = if i <= j { (i, j) } else { (j, i) };
    i * 6 - i * (i + 1) / 2 + j
}

/// The ODOMETRY message of a record.
pub fn odometry(r: &Record) -> ODOMETRY_DATA {
    let mut pose_covariance = [f32::NAN; 21];
    for i in 0..3 {
        for j in i..3 {
            pose_covariance[upper_index(i, j)] = r.local.covariance_m2[i][j] as f32;
        }
    }
    let mut velocity_covariance = [0.0f32; 21];
    velocity_covariance[0] = f32::NAN;
    ODOMETRY_DATA {
        time_usec: r.time_usec,
        x: r.local.n_m as f32,
        y: r.local.e_m as f32,
        z: r.local.d_m as f32,
        q: [f32::NAN, 0.0, 0.0, 0.0],
        vx: f32::NAN,
        vy: f32::NAN,
        vz: f32::NAN,
        rollspeed: f32::NAN,
        pitchspeed: f32::NAN,
        yawspeed: f32::NAN,
        pose_covariance,
        velocity_covariance,
        frame_id: match r.local.frame {
            LocalFrame::LocalNed => MavFrame::MAV_FRAME_LOCAL_NED,
            LocalFrame::LocalFrd => MavFrame::MAV_FRAME_LOCAL_FRD,
        },
        child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
        reset_counter: r.reset_counter,
        estimator_type: MavEstimatorType::MAV_ESTIMATOR_TYPE_VISION,
        quality: r.quality.min(100) as i8,
    }
}

fn heartbeat() -> HEARTBEAT_DATA {
    HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    }
}

impl MavlinkSink {
    pub fn open(c: &MavlinkConfig) -> Result<Self, OutputError> {
        let (link, what) = match &c.link {
            MavlinkLink::Udp(a) => {
                let what = format!("MAVLink to udp:{a}");
                let s = super::udp_sender(*a, &what)?;
                (Link::Udp(s, *a), what)
            }
            MavlinkLink::Serial { path, baud } => {
                let what = format!("MAVLink on {}", path.display());
                let p = serialport::new(path.to_string_lossy(), *baud)
                    .timeout(std::time::Duration::from_millis(50))
                    .open()
                    .map_err(|e| OutputError::io(&what, std::io::Error::other(e.to_string())))?;
                (Link::Serial(p), what)
            }
        };
        Ok(MavlinkSink {
            link,
            system_id: c.system_id,
            component_id: c.component_id,
            sequence: 0,
            last_heartbeat_s: f64::NEG_INFINITY,
            sent: 0,
            errors: 0,
            what,
        })
    }

    pub fn describe(&self) -> &str {
        &self.what
    }

    fn send(&mut self, msg: &MavMessage) {
        let header = MavHeader {
            system_id: self.system_id.into(),
            component_id: self.component_id,
            sequence: self.sequence,
        };
        self.sequence = self.sequence.wrapping_add(1);
        let mut buf = Vec::with_capacity(300);
        if mavlink::write_versioned_msg(&mut buf, MavlinkVersion::V2, header, msg).is_err() {
            self.errors += 1;
            return;
        }
        let ok = match &mut self.link {
            Link::Udp(s, a) => s.send_to(&buf, *a).is_ok(),
            Link::Serial(p) => p.write_all(&buf).is_ok(),
        };
        if ok {
            self.sent += 1;
        } else {
            self.errors += 1;
        }
    }

    /// Sends HEARTBEAT when a second has passed; call it regularly.
    pub fn tick(&mut self, now_s: f64) {
        if now_s - self.last_heartbeat_s >= 1.0 {
            self.last_heartbeat_s = now_s;
            self.send(&MavMessage::HEARTBEAT(heartbeat()));
        }
    }

    pub fn send_record(&mut self, r: &Record) {
        self.send(&MavMessage::ODOMETRY(odometry(r)));
    }
}

impl super::Sink for MavlinkSink {
    fn name(&self) -> &'static str {
        "MAVLink"
    }
    fn record(&mut self, f: &super::FrameOutput, _now_s: f64) -> Result<(), OutputError> {
        if let Some(r) = &f.record {
            self.send_record(r);
        }
        Ok(())
    }
    fn tick(&mut self, now_s: f64) -> Result<(), OutputError> {
        MavlinkSink::tick(self, now_s);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn upper_triangle_indices_follow_the_mavlink_layout() {
        // Row 0 holds 0..6, row 1 starts at 6, row 2 at 11, row 3 at 15, row 4 at 18, row 5 at 20.
        assert_eq!(upper_index(0, 0), 0);
        assert_eq!(upper_index(0, 5), 5);
        assert_eq!(upper_index(1, 1), 6);
        assert_eq!(upper_index(2, 2), 11);
        assert_eq!(upper_index(3, 3), 15);
        assert_eq!(upper_index(4, 4), 18);
        assert_eq!(upper_index(5, 5), 20);
        assert_eq!(upper_index(2, 1), upper_index(1, 2));
    }

    #[test]
    fn odometry_round_trips_through_the_wire_format() {
        let r: Record =
            serde_json::from_str(include_str!("../../tests/fixtures/record.json")).unwrap();
        let mut buf = Vec::new();
        let header = MavHeader {
            system_id: 7,
            component_id: 197,
            sequence: 3,
        };
        mavlink::write_versioned_msg(
            &mut buf,
            MavlinkVersion::V2,
            header,
            &MavMessage::ODOMETRY(odometry(&r)),
        )
        .unwrap();
        assert_eq!(buf[0], 0xFD, "MAVLink 2 magic");
        let mut reader = mavlink::MavlinkReader::new(&buf[..]);
        let (h, m) = reader
            .read_message::<MavMessage>(MavlinkVersion::V2)
            .unwrap();
        assert_eq!((h.system_id, h.component_id), (7, 197));
        match m {
            MavMessage::ODOMETRY(o) => {
                assert_eq!(o.time_usec, r.time_usec);
                assert!((o.x as f64 - r.local.n_m).abs() < 1e-4);
                assert_eq!(
                    o.estimator_type,
                    MavEstimatorType::MAV_ESTIMATOR_TYPE_VISION
                );
                assert_eq!(o.frame_id, MavFrame::MAV_FRAME_LOCAL_NED);
                assert!(o.q[0].is_nan() && o.pose_covariance[15].is_nan());
                assert!((o.pose_covariance[6] as f64 - r.local.covariance_m2[1][1]).abs() < 1e-6);
                assert_eq!(o.quality as u8, r.quality);
            }
            other => panic!("{other:?}"),
        }
    }
}
