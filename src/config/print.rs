//! The way back: a validated [`Config`] as the TOML a user writes (`ptzloc check-config`), so that
//! what it prints can be fed back to `run`, `sim --config` or `check-config` and means the same.
//! Degrees where the file has degrees, names where it has names, every key spelt out (the defaults
//! included), paths as resolved.

use super::raw::*;
use super::*;

/// The configuration as input TOML: `parse(to_input_toml(cfg))` gives `cfg` again (angles to
/// within the rounding of a degree↔radian round trip).
pub fn to_input_toml(cfg: &Config) -> Result<String, toml::ser::Error> {
    toml::to_string(&RawConfig::from(cfg))
}

impl From<&Config> for RawConfig {
    fn from(c: &Config) -> Self {
        RawConfig {
            source: source(&c.source),
            camera: camera(&c.camera),
            marker: RawMarker {
                diameter_m: Some(c.marker_diameter_m),
                colour: Some(c.led_colour),
            },
            zoom: RawZoom {
                hfov_deg: Some(c.zoom.hfov_rad.iter().map(|r| r.to_degrees()).collect()),
            },
            lens: lens(&c.lens),
            detect: RawDetect {
                detector: Some(c.detect.detector.name().into()),
                traditional: c.detect.traditional.clone(),
                cnn: c.detect.cnn.clone(),
            },
            controller: c.controller,
            filter: RawFilter {
                kind: Some(filter_name(c.filter.kind).into()),
                lambda_m_per_rad: Some(c.filter.lambda_m_per_rad),
                sigma_min_m: Some(c.filter.sigma_min_m),
                particles: Some(c.filter.particles),
            },
            site: RawSite {
                frame: Some(
                    match c.site.frame {
                        LocalFrame::LocalNed => "local_ned",
                        LocalFrame::LocalFrd => "local_frd",
                    }
                    .into(),
                ),
                heading_deg: Some(c.site.heading_rad.to_degrees()),
                camera_ned_m: Some(c.site.camera_ned_m),
                mount_roll_deg: Some(c.site.mount.roll_rad.to_degrees()),
                mount_pitch_deg: Some(c.site.mount.pitch_rad.to_degrees()),
                mount_yaw_deg: Some(c.site.mount.yaw_rad.to_degrees()),
                ring_to_vehicle_m: Some(c.site.ring_to_vehicle_m),
            },
            output: output(&c.output),
            status: c.status.as_ref().map(|s| RawStatus {
                listen: Some(s.listen.to_string()),
                jpeg_quality: Some(s.jpeg_quality),
                max_connections: Some(s.max_connections),
                max_header_bytes: Some(s.max_header_bytes),
                idle_timeout_s: Some(s.idle_timeout_s),
            }),
            service: RawService {
                stall_timeout_s: Some(c.service.stall_timeout_s),
                behind_window_s: Some(c.service.behind_window_s),
                behind_skip_fraction: Some(c.service.behind_skip_fraction),
                record_min_free_mb: Some(c.service.record_min_free_mb),
                state_dir: Some(c.service.state_dir.clone()),
            },
            sim: RawSim {
                camera_truth: c.sim_camera_truth.clone(),
            },
        }
    }
}

/// A per-state list as the file writes it: one value for every state, or the list.
fn per_state_value(items: Vec<toml::Value>) -> toml::Value {
    match items.len() {
        0 => toml::Value::Float(0.0),
        1 => items.into_iter().next().expect("one item"),
        _ => toml::Value::Array(items),
    }
}

fn lens(l: &crate::lens::LensModel) -> RawLens {
    let pair = |o: &[f64; 2]| toml::Value::Array(vec![o[0].into(), o[1].into()]);
    let offsets = if l.offset_px.is_empty() {
        pair(&[0.0, 0.0])
    } else {
        per_state_value(l.offset_px.iter().map(pair).collect())
    };
    let ks = |k: &[f64]| per_state_value(k.iter().map(|&x| x.into()).collect());
    RawLens {
        principal_offset_px: Some(offsets),
        k1: Some(ks(&l.k1)),
        k2: Some(ks(&l.k2)),
    }
}

fn source(s: &SourceConfig) -> RawSource {
    let kind = Some(s.kind().to_string());
    match s.clone() {
        SourceConfig::Sim {
            scenario,
            trajectory,
            seed,
            fps,
            width,
            height,
            repeat,
            faults,
        } => RawSource {
            kind,
            scenario: trajectory.is_none().then_some(scenario),
            trajectory,
            seed: Some(seed),
            fps: Some(fps),
            width: Some(width),
            height: Some(height),
            repeat: Some(repeat),
            faults: (faults != SimFaults::default()).then(|| RawFaults {
                source_stall_s: faults.source_stall_s.map(|(a, d)| [a, d]),
                marker_hidden_s: faults.marker_hidden_s.map(|(a, d)| [a, d]),
                camera_silent_s: faults.camera_silent_s.map(|(a, d)| [a, d]),
                corrupt_frames: faults.corrupt_frames,
                hang_stage: faults.hang.map(|(id, _, _)| id.name().into()),
                hang_s: faults.hang.map(|(_, a, d)| [a, d]),
            }),
            ..RawSource::default()
        },
        SourceConfig::Files { path, fps, repeat } => RawSource {
            kind,
            path: Some(path),
            fps: Some(fps),
            repeat: Some(repeat),
            ..RawSource::default()
        },
        SourceConfig::V4l2 {
            device,
            width,
            height,
            fps,
            format,
        } => RawSource {
            kind,
            device: Some(device),
            width: Some(width),
            height: Some(height),
            fps: Some(fps as f64),
            format,
            ..RawSource::default()
        },
    }
}

fn camera(c: &CameraConfig) -> RawCamera {
    RawCamera {
        url: Some(c.url.clone()),
        timeout_s: Some(c.timeout_s),
        poll_interval_s: Some(c.poll_interval_s),
        position_age_s: Some(c.position_age_s),
        stop_at_start: Some(c.stop_at_start),
        dead_reckoning: Some(c.dead_reckoning),
        latency_s: Some(c.latency_s),
        accel_deg_s2: Some(c.accel_deg_s2),
        zoom_time_per_state_s: Some(c.zoom_time_per_state_s),
        video_latency_s: Some(c.video_latency_s),
        zoom_positions: c
            .zoom_positions
            .as_ref()
            .map(|p| p.iter().map(|&v| v as i64).collect()),
        setup: Some(setup(&c.setup)),
        pan_limits_deg: c
            .pan_limits_rad
            .map(|(a, b)| [a.to_degrees(), b.to_degrees()]),
        tilt_limits_deg: c
            .tilt_limits_rad
            .map(|(a, b)| [a.to_degrees(), b.to_degrees()]),
        protocol: c.protocol.as_ref().map(RawProtocol::from_keys),
    }
}

fn setup(s: &crate::ptz::setup::CameraSetup) -> super::raw::RawSetup {
    use crate::ptz::setup::WhiteBalance;
    let pos = |v: Option<f64>| {
        Some(match v {
            Some(x) => toml::Value::Float(x),
            None => toml::Value::String("off".into()),
        })
    };
    super::raw::RawSetup {
        focus: pos(s.focus),
        iris: pos(s.iris),
        white_balance: Some(
            match s.white_balance {
                Some(WhiteBalance::Indoor) => "indoor",
                Some(WhiteBalance::Outdoor) => "outdoor",
                None => "off",
            }
            .into(),
        ),
        visca_focus_near: Some(s.visca_focus_near as i64),
        visca_focus_far: Some(s.visca_focus_far as i64),
    }
}

fn output(o: &OutputConfig) -> RawOutput {
    let log = match &o.log {
        None => RawLog {
            enabled: Some(false),
            ..RawLog::default()
        },
        Some(l) => RawLog {
            enabled: Some(true),
            dir: Some(l.dir.clone()),
            max_bytes: Some(l.max_bytes),
            keep: Some(l.keep),
            flush_interval_s: Some(l.flush_interval_s),
        },
    };
    RawOutput {
        log,
        udp: o.udp.map(|a| RawUdp {
            target: Some(a.to_string()),
        }),
        mavlink: o.mavlink.as_ref().map(|m| RawMavlink {
            url: Some(match &m.link {
                MavlinkLink::Udp(a) => format!("udp:{a}"),
                MavlinkLink::Serial { path, baud } => format!("serial:{}:{baud}", path.display()),
            }),
            system_id: Some(m.system_id),
            component_id: Some(m.component_id),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every number in `a` equals the one in `b` to a relative 1e-12 (degrees ↔ radians round
    /// trips are not exact); everything else is equal.
    fn close(a: &serde_json::Value, b: &serde_json::Value, at: &str) {
        use serde_json::Value;
        match (a, b) {
            (Value::Number(x), Value::Number(y)) => {
                let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
                assert!(
                    (x - y).abs() <= 1e-12 * x.abs().max(y.abs()).max(1.0),
                    "{at}: {x} vs {y}"
                );
            }
            (Value::Object(x), Value::Object(y)) => {
                assert_eq!(x.len(), y.len(), "{at}: keys differ");
                for (k, v) in x {
                    close(v, &y[k], &format!("{at}.{k}"));
                }
            }
            (Value::Array(x), Value::Array(y)) => {
                assert_eq!(x.len(), y.len(), "{at}: lengths differ");
                for (i, (v, w)) in x.iter().zip(y).enumerate() {
                    close(v, w, &format!("{at}[{i}]"));
                }
            }
            _ => assert_eq!(a, b, "{at}"),
        }
    }

    fn round_trip(text: &str) {
        let path = Path::new("/etc/ptzloc/ptzloc.toml");
        let cfg = parse(text, path).expect("the input parses");
        let printed = to_input_toml(&cfg).expect("prints");
        let again = parse(&printed, path)
            .unwrap_or_else(|e| panic!("the printed form does not parse: {e}\n{printed}"));
        close(
            &serde_json::to_value(&cfg).unwrap(),
            &serde_json::to_value(&again).unwrap(),
            "config",
        );
    }

    #[test]
    fn the_printed_form_is_input_that_means_the_same() {
        round_trip(DEFAULT_CONFIG);
        round_trip(
            r#"
            [source]
            kind = "sim"
            scenario = "indoor-dark"
            fps = 25
            [source.faults]
            corrupt_frames = [3, 9]
            hang_stage = "detect"
            hang_s = [2.0, 1.5]
            [camera]
            url = "emulated:visca-udp"
            [marker]
            colour = "red"
            [zoom]
            hfov_deg = [60.0, 30.0, 10.0]
            [detect]
            detector = "cnn"
            [detect.cnn]
            model = "m.onnx"
            presence_threshold = 0.4
            [filter]
            kind = "pf"
            sigma_min_m = 0.7
            [site]
            frame = "local_frd"
            heading_deg = 33.3
            [output.log]
            enabled = false
            [output.udp]
            target = "127.0.0.1:5600"
            [output.mavlink]
            url = "serial:/dev/ttyAMA0:921600"
            [status]
            listen = "0.0.0.0:8081"
            "#,
        );
        round_trip(
            "[source]\nkind = \"files\"\npath = \"rec\"\n[camera]\nurl = \"visca-tcp://10.0.0.2:5678\"\n\
             [output.mavlink]\nurl = \"udp:127.0.0.1:14550\"\n",
        );
    }

    #[test]
    fn the_printed_form_names_keys_as_the_file_does() {
        let text = to_input_toml(&Config::default()).unwrap();
        for want in [
            "heading_deg = ",
            "hfov_deg = ",
            "[output.log]",
            "kind = \"apf\"",
        ] {
            assert!(text.contains(want), "{want:?} missing from\n{text}");
        }
        for unwanted in ["heading_rad", "hfov_rad", "marker_diameter_m"] {
            assert!(!text.contains(unwanted), "{unwanted:?} in\n{text}");
        }
    }
}
