// Size: one raw struct and one validate() per configuration section, every key with its range: one schema, kept in one place.
//! The first stage: the file's sections as written. Unknown keys are refused by serde; values are
//! not yet checked (that is [`RawConfig::validate`]).

use super::*;
use crate::detect::cnn::CnnParams;
use crate::types::StageId;
use serde::{Deserialize, Serialize};

#[derive(Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawConfig {
    #[serde(default)]
    pub source: RawSource,
    #[serde(default)]
    pub camera: RawCamera,
    #[serde(default)]
    pub marker: RawMarker,
    #[serde(default)]
    pub zoom: RawZoom,
    #[serde(default)]
    pub lens: RawLens,
    #[serde(default)]
    pub detect: RawDetect,
    #[serde(default)]
    pub controller: ControllerParams,
    #[serde(default)]
    pub filter: RawFilter,
    #[serde(default)]
    pub site: RawSite,
    #[serde(default)]
    pub output: RawOutput,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub status: Option<RawStatus>,
    #[serde(default)]
    pub service: RawService,
    #[serde(default)]
    pub sim: RawSim,
}

#[derive(Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawSim {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub camera_truth: Option<CameraTruthSpec>,
}

impl RawSim {
    fn validate(self, zoom: &ZoomTable) -> Result<Option<CameraTruthSpec>, Invalid> {
        let Some(t) = self.camera_truth else {
            return Ok(None);
        };
        const S: &str = "sim.camera_truth";
        if let Some(h) = &t.hfov_deg {
            let n = zoom.hfov_rad.len();
            let ok = h.len() == n
                && h.iter().all(|d| d.is_finite() && *d > 0.5 && *d < 170.0)
                && h.windows(2).all(|w| w[1] < w[0]);
            if !ok {
                return Err(Invalid::new(
                    S,
                    "hfov_deg",
                    format!("{h:?}"),
                    format!("{n} angles between 0.5 and 170° (one per [zoom] state), each narrower than the one before"),
                ));
            }
        }
        if let Some(o) = t.principal_offset_px {
            if o.iter().any(|v| !v.is_finite() || v.abs() > 200.0) {
                return Err(Invalid::new(
                    S,
                    "principal_offset_px",
                    format!("{o:?}"),
                    "two offsets of -200 to 200 px",
                ));
            }
        }
        let opt = |key: &'static str, v: Option<f64>, lim: f64, allowed: &'static str| match v {
            Some(x) => range(S, key, x, |x| x.abs() <= lim, allowed).map(|_| ()),
            None => Ok(()),
        };
        opt("k1", t.k1, 0.5, "-0.5 to 0.5")?;
        opt("k2", t.k2, 0.5, "-0.5 to 0.5")?;
        opt("mount_roll_deg", t.mount_roll_deg, 10.0, "-10 to 10°")?;
        opt("mount_pitch_deg", t.mount_pitch_deg, 10.0, "-10 to 10°")?;
        opt("mount_yaw_deg", t.mount_yaw_deg, 30.0, "-30 to 30°")?;
        if let Some(l) = t.video_latency_s {
            range(
                S,
                "video_latency_s",
                l,
                |v| (0.0..=1.0).contains(&v),
                "0 to 1 s",
            )?;
        }
        Ok(Some(t))
    }
}

#[derive(Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawSource {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub kind: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scenario: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub trajectory: Option<PathBuf>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fps: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub width: Option<u32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub height: Option<u32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub repeat: Option<bool>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub path: Option<PathBuf>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub device: Option<PathBuf>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub format: Option<String>,
    #[serde(default)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub faults: Option<RawFaults>,
}

#[derive(Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawFaults {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub source_stall_s: Option<[f64; 2]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub marker_hidden_s: Option<[f64; 2]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub camera_silent_s: Option<[f64; 2]>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub corrupt_frames: Vec<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub hang_stage: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub hang_s: Option<[f64; 2]>,
}

#[derive(Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawCamera {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub url: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub timeout_s: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub poll_interval_s: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub position_age_s: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stop_at_start: Option<bool>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub dead_reckoning: Option<bool>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub latency_s: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub accel_deg_s2: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub zoom_time_per_state_s: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub video_latency_s: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub zoom_positions: Option<Vec<i64>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub setup: Option<RawSetup>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pan_limits_deg: Option<[f64; 2]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tilt_limits_deg: Option<[f64; 2]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub protocol: Option<RawProtocol>,
}

/// `[camera.setup]`: focus and iris take a word or a number, so they are read as TOML values.
/// `[camera.protocol]`: the camera model's units, as its protocol document gives them.
#[derive(Debug, Default, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawProtocol {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pan_centre: Option<i64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pan_counts_per_deg: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pan_counts: Option<[i64; 2]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pan_counts_grow: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pan_speed_deg_s: Option<Vec<f64>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pan_speed_codes: Option<u32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pan_speed_max_deg_s: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pan_speed_exponent: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tilt_centre: Option<i64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tilt_counts_per_deg: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tilt_counts: Option<[i64; 2]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tilt_counts_grow: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tilt_speed_deg_s: Option<Vec<f64>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tilt_speed_codes: Option<u32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tilt_speed_max_deg_s: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tilt_speed_exponent: Option<f64>,
}

impl RawProtocol {
    fn validate(self) -> Result<crate::ptz::scale::ScaleKeys, Invalid> {
        use crate::ptz::scale::{AxisKeys, ScaleKeys};
        const S: &str = "camera.protocol";
        #[allow(clippy::too_many_arguments)]
        fn axis(
            names: [&'static str; 8],
            words: [&'static str; 2],
            centre: Option<i64>,
            per_deg: Option<f64>,
            counts: Option<[i64; 2]>,
            grow: Option<String>,
            table: Option<Vec<f64>>,
            codes: Option<u32>,
            max: Option<f64>,
            exponent: Option<f64>,
        ) -> Result<AxisKeys, Invalid> {
            let opt = |key: &'static str, v: Option<f64>, ok: fn(f64) -> bool, allowed| match v {
                Some(x) => range(S, key, x, ok, allowed).map(Some),
                None => Ok(None),
            };
            let counts_per_deg = opt(
                names[1],
                per_deg,
                |v| v > 0.1 && v <= 1e5,
                "above 0.1 and at most 100000 counts per degree",
            )?;
            if let Some([lo, hi]) = counts {
                if lo >= hi || centre.is_some_and(|c| c < lo || c > hi) {
                    return Err(Invalid::new(
                        S,
                        names[2],
                        format!("[{lo}, {hi}]"),
                        "[min, max] counts, min below max, the centre between them",
                    ));
                }
            }
            let grow_positive = match grow.as_deref() {
                None => None,
                Some(w) if w == words[0] => Some(true),
                Some(w) if w == words[1] => Some(false),
                Some(w) => {
                    return Err(Invalid::new(
                        S,
                        names[3],
                        w,
                        format!("\"{}\" or \"{}\"", words[0], words[1]),
                    ))
                }
            };
            if let Some(t) = &table {
                let ok = !t.is_empty()
                    && t.len() <= 255
                    && t.iter().all(|v| v.is_finite() && *v > 0.0 && *v <= 1000.0)
                    && t.windows(2).all(|w| w[1] > w[0]);
                if !ok {
                    return Err(Invalid::new(S, names[4], format!("{t:?}"), "1 to 255 speeds in °/s (code 1 first), each above the one before, at most 1000"));
                }
            }
            if let Some(n) = codes {
                if !(1..=255).contains(&n) {
                    return Err(Invalid::new(S, names[5], n, "1 to 255 speed codes"));
                }
            }
            Ok(AxisKeys {
                centre,
                counts_per_deg,
                counts,
                grow_positive,
                speed_deg_s: table,
                speed_codes: codes,
                speed_max_deg_s: opt(
                    names[6],
                    max,
                    |v| v > 0.0 && v <= 1000.0,
                    "above 0 and at most 1000 °/s",
                )?,
                speed_exponent: opt(names[7], exponent, |v| (0.2..=5.0).contains(&v), "0.2 to 5")?,
            })
        }
        let p = self;
        Ok(ScaleKeys {
            pan: axis(
                [
                    "pan_centre",
                    "pan_counts_per_deg",
                    "pan_counts",
                    "pan_counts_grow",
                    "pan_speed_deg_s",
                    "pan_speed_codes",
                    "pan_speed_max_deg_s",
                    "pan_speed_exponent",
                ],
                ["left", "right"],
                p.pan_centre,
                p.pan_counts_per_deg,
                p.pan_counts,
                p.pan_counts_grow,
                p.pan_speed_deg_s,
                p.pan_speed_codes,
                p.pan_speed_max_deg_s,
                p.pan_speed_exponent,
            )?,
            tilt: axis(
                [
                    "tilt_centre",
                    "tilt_counts_per_deg",
                    "tilt_counts",
                    "tilt_counts_grow",
                    "tilt_speed_deg_s",
                    "tilt_speed_codes",
                    "tilt_speed_max_deg_s",
                    "tilt_speed_exponent",
                ],
                ["up", "down"],
                p.tilt_centre,
                p.tilt_counts_per_deg,
                p.tilt_counts,
                p.tilt_counts_grow,
                p.tilt_speed_deg_s,
                p.tilt_speed_codes,
                p.tilt_speed_max_deg_s,
                p.tilt_speed_exponent,
            )?,
        })
    }

    /// The keys as the file writes them (`check-config`).
    pub fn from_keys(k: &crate::ptz::scale::ScaleKeys) -> Self {
        let word =
            |g: Option<bool>, w: [&str; 2]| g.map(|g| (if g { w[0] } else { w[1] }).to_string());
        RawProtocol {
            pan_centre: k.pan.centre,
            pan_counts_per_deg: k.pan.counts_per_deg,
            pan_counts: k.pan.counts,
            pan_counts_grow: word(k.pan.grow_positive, ["left", "right"]),
            pan_speed_deg_s: k.pan.speed_deg_s.clone(),
            pan_speed_codes: k.pan.speed_codes,
            pan_speed_max_deg_s: k.pan.speed_max_deg_s,
            pan_speed_exponent: k.pan.speed_exponent,
            tilt_centre: k.tilt.centre,
            tilt_counts_per_deg: k.tilt.counts_per_deg,
            tilt_counts: k.tilt.counts,
            tilt_counts_grow: word(k.tilt.grow_positive, ["up", "down"]),
            tilt_speed_deg_s: k.tilt.speed_deg_s.clone(),
            tilt_speed_codes: k.tilt.speed_codes,
            tilt_speed_max_deg_s: k.tilt.speed_max_deg_s,
            tilt_speed_exponent: k.tilt.speed_exponent,
        }
    }
}

#[derive(Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawSetup {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub focus: Option<toml::Value>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub iris: Option<toml::Value>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub white_balance: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub visca_focus_near: Option<i64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub visca_focus_far: Option<i64>,
}

impl RawSetup {
    fn validate(self) -> Result<crate::ptz::setup::CameraSetup, Invalid> {
        use crate::ptz::setup::{CameraSetup, WhiteBalance};
        const SEC: &str = "camera.setup";
        let d = CameraSetup::default();
        // A position 0–1, or one of `words` (each with the value it stands for).
        let position = |key: &str,
                        v: Option<toml::Value>,
                        default: Option<f64>,
                        words: &[(&str, Option<f64>)],
                        allowed: &str|
         -> Result<Option<f64>, Invalid> {
            let bad = |v: &dyn std::fmt::Display| Invalid::new(SEC, key, v, allowed);
            match v {
                None => Ok(default),
                Some(toml::Value::String(w)) => words
                    .iter()
                    .find(|(name, _)| *name == w)
                    .map(|(_, x)| *x)
                    .ok_or_else(|| bad(&format!("{w:?}"))),
                Some(toml::Value::Float(x)) if (0.0..=1.0).contains(&x) => Ok(Some(x)),
                Some(toml::Value::Integer(i)) if (0..=1).contains(&i) => Ok(Some(i as f64)),
                Some(other) => Err(bad(&other)),
            }
        };
        let focus = position(
            "focus",
            self.focus,
            d.focus,
            &[("far", Some(1.0)), ("off", None)],
            "\"far\" (manual, at the far end), \"off\" (left to the camera) or a manual position from 0 (near) to 1 (far)",
        )?;
        let iris = position(
            "iris",
            self.iris,
            d.iris,
            &[("off", None)],
            "\"off\" (left to the camera's automatic exposure) or a manual opening from 0 (closed) to 1 (open)",
        )?;
        let white_balance = match self.white_balance.as_deref() {
            None => d.white_balance,
            Some("indoor") => Some(WhiteBalance::Indoor),
            Some("outdoor") => Some(WhiteBalance::Outdoor),
            Some("off") => None,
            Some(w) => {
                return Err(Invalid::new(
                    SEC,
                    "white_balance",
                    format!("{w:?}"),
                    "\"indoor\" (3200 K), \"outdoor\" (5600 K) or \"off\" (left to the camera)",
                ))
            }
        };
        let counts = |key: &str, v: Option<i64>, default: u16| -> Result<u16, Invalid> {
            match v {
                None => Ok(default),
                Some(c) if (0..=0xFFFF).contains(&c) => Ok(c as u16),
                Some(c) => Err(Invalid::new(
                    SEC,
                    key,
                    c,
                    "a VISCA focus position, 0 to 65535",
                )),
            }
        };
        Ok(CameraSetup {
            focus,
            iris,
            white_balance,
            visca_focus_near: counts(
                "visca_focus_near",
                self.visca_focus_near,
                d.visca_focus_near,
            )?,
            visca_focus_far: counts("visca_focus_far", self.visca_focus_far, d.visca_focus_far)?,
        })
    }
}

#[derive(Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawMarker {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub diameter_m: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub colour: Option<LedColour>,
}

#[derive(Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawZoom {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub hfov_deg: Option<Vec<f64>>,
}

#[derive(Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawLens {
    /// `[du, dv]` from the image centre for every zoom state, or one per state.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub principal_offset_px: Option<toml::Value>,
    /// One number, or one per zoom state.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub k1: Option<toml::Value>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub k2: Option<toml::Value>,
}

#[derive(Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawDetect {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub detector: Option<String>,
    #[serde(default)]
    pub traditional: TraditionalParams,
    #[serde(default)]
    pub cnn: CnnParams,
}

#[derive(Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawFilter {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub kind: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lambda_m_per_rad: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sigma_min_m: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub particles: Option<usize>,
}

#[derive(Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawSite {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub frame: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub heading_deg: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub camera_ned_m: Option<[f64; 3]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mount_roll_deg: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mount_pitch_deg: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mount_yaw_deg: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ring_to_vehicle_m: Option<[f64; 3]>,
}

#[derive(Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawOutput {
    #[serde(default)]
    pub log: RawLog,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub udp: Option<RawUdp>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mavlink: Option<RawMavlink>,
}

#[derive(Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawLog {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub enabled: Option<bool>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub dir: Option<PathBuf>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_bytes: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub keep: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub flush_interval_s: Option<f64>,
}

#[derive(Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawUdp {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub target: Option<String>,
}

#[derive(Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawMavlink {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub url: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub system_id: Option<u8>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub component_id: Option<u8>,
}

#[derive(Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawStatus {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub listen: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub jpeg_quality: Option<u8>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_connections: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_header_bytes: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub idle_timeout_s: Option<f64>,
}

#[derive(Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawService {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stall_timeout_s: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub behind_window_s: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub behind_skip_fraction: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub record_min_free_mb: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub state_dir: Option<PathBuf>,
}

/// Checks a number against a range; `allowed` says it in words.
fn range(
    section: &str,
    key: &str,
    v: f64,
    ok: impl Fn(f64) -> bool,
    allowed: &str,
) -> Result<f64, Invalid> {
    if v.is_finite() && ok(v) {
        Ok(v)
    } else {
        Err(Invalid::new(section, key, v, allowed))
    }
}

fn resolve(base: &Path, p: PathBuf) -> PathBuf {
    if p.is_relative() {
        base.join(p)
    } else {
        p
    }
}

fn addr(section: &str, key: &str, s: &str) -> Result<SocketAddr, Invalid> {
    use std::net::ToSocketAddrs;
    s.to_socket_addrs()
        .ok()
        .and_then(|mut a| a.next())
        .ok_or_else(|| Invalid::new(section, key, s, "HOST:PORT, for example 192.168.1.10:14550"))
}

/// The state folder when the file names none: systemd's `$STATE_DIRECTORY`, else /var/lib/ptzloc.
fn default_state_dir() -> PathBuf {
    std::env::var_os("STATE_DIRECTORY")
        .filter(|s| !s.is_empty())
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("/var/lib/ptzloc"))
}

const SOURCE_KINDS: &str = "sim, files or v4l2";

impl RawSource {
    fn validate(self, base: &Path) -> Result<SourceConfig, Invalid> {
        let s = "source";
        let kind = self.kind.clone().unwrap_or_else(|| "v4l2".into());
        // Keys that only one kind reads are refused for the others, so a typo'd kind is caught.
        let owners: [(&str, bool, &str); 7] = [
            ("scenario", self.scenario.is_some(), "sim"),
            ("trajectory", self.trajectory.is_some(), "sim"),
            ("seed", self.seed.is_some(), "sim"),
            ("faults", self.faults.is_some(), "sim"),
            ("path", self.path.is_some(), "files"),
            ("device", self.device.is_some(), "v4l2"),
            ("format", self.format.is_some(), "v4l2"),
        ];
        if matches!(kind.as_str(), "sim" | "files" | "v4l2") {
            for (key, present, owner) in owners {
                if present && owner != kind {
                    return Err(Invalid::new(
                        s,
                        key,
                        format!("(given with kind = \"{kind}\")"),
                        format!("only read when kind = \"{owner}\""),
                    ));
                }
            }
            if self.repeat.is_some() && kind == "v4l2" {
                return Err(Invalid::new(
                    s,
                    "repeat",
                    "(given with kind = \"v4l2\")",
                    "only read when kind = \"sim\" or \"files\"",
                ));
            }
        }
        let fps = |default: f64| {
            range(
                s,
                "fps",
                self.fps.unwrap_or(default),
                |v| v > 0.0 && v <= 120.0,
                "above 0 and at most 120 frames per second",
            )
        };
        let size = |key: &str, v: Option<u32>, default: u32| {
            let v = v.unwrap_or(default);
            if (64..=8192).contains(&v) {
                Ok(v)
            } else {
                Err(Invalid::new(s, key, v, "64 to 8192 pixels"))
            }
        };
        match kind.as_str() {
            "sim" => {
                let both = self.trajectory.is_some() && self.scenario.is_some();
                let scenario = self.scenario.unwrap_or_else(|| "s-path".into());
                let known = crate::sim::scenario::SCENARIOS;
                if !known.contains(&scenario.as_str()) {
                    return Err(Invalid::new(s, "scenario", &scenario, known.join(", ")));
                }
                let faults = match self.faults {
                    None => SimFaults::default(),
                    Some(f) => f.validate()?,
                };
                if both {
                    return Err(Invalid::new(
                        s,
                        "trajectory",
                        "(given with scenario)",
                        "one of scenario or trajectory",
                    ));
                }
                Ok(SourceConfig::Sim {
                    scenario,
                    trajectory: self.trajectory.map(|p| resolve(base, p)),
                    seed: self.seed.unwrap_or(1),
                    fps: fps(12.5)?,
                    width: size("width", self.width, 1920)?,
                    height: size("height", self.height, 1080)?,
                    repeat: self.repeat.unwrap_or(true),
                    faults,
                })
            }
            "files" => {
                let path = self
                    .path
                    .ok_or_else(|| Invalid::new(s, "path", "(missing)", "the recorded folder"))?;
                if self.width.is_some() || self.height.is_some() {
                    return Err(Invalid::new(
                        s,
                        if self.width.is_some() {
                            "width"
                        } else {
                            "height"
                        },
                        "(given with kind = \"files\")",
                        "the recording's images give the size",
                    ));
                }
                Ok(SourceConfig::Files {
                    path: resolve(base, path),
                    fps: fps(12.5)?,
                    repeat: self.repeat.unwrap_or(false),
                })
            }
            "v4l2" => {
                if let Some(f) = &self.format {
                    if crate::capture::convert::PixelFormat::parse(f).is_none() {
                        return Err(Invalid::new(
                            s,
                            "format",
                            f,
                            "YUYV, UYVY, NV12, RGB3 or MJPG",
                        ));
                    }
                }
                let fps = fps(30.0)?;
                Ok(SourceConfig::V4l2 {
                    device: self.device.unwrap_or_else(|| PathBuf::from("/dev/video0")),
                    width: size("width", self.width, 1920)?,
                    height: size("height", self.height, 1080)?,
                    fps: fps.round().max(1.0) as u32,
                    format: self.format,
                })
            }
            other => Err(Invalid::new(s, "kind", other, SOURCE_KINDS)),
        }
    }
}

impl RawFaults {
    fn validate(self) -> Result<SimFaults, Invalid> {
        let s = "source.faults";
        let window = |key: &str, w: Option<[f64; 2]>| -> Result<Option<(f64, f64)>, Invalid> {
            match w {
                None => Ok(None),
                Some([a, d]) if a.is_finite() && d.is_finite() && a >= 0.0 && d > 0.0 => {
                    Ok(Some((a, d)))
                }
                Some([a, d]) => Err(Invalid::new(
                    s,
                    key,
                    format!("[{a}, {d}]"),
                    "[start_s, duration_s] with start at least 0 and duration above 0",
                )),
            }
        };
        let hang = match (self.hang_stage, window("hang_s", self.hang_s)?) {
            (None, None) => None,
            (Some(stage), Some((a, d))) => match StageId::parse(&stage) {
                Some(id) => Some((id, a, d)),
                None => return Err(Invalid::new(s, "hang_stage", &stage, StageId::names())),
            },
            (Some(_), None) => {
                return Err(Invalid::new(
                    s,
                    "hang_s",
                    "(missing)",
                    "[start_s, duration_s] with hang_stage",
                ))
            }
            (None, Some(_)) => {
                return Err(Invalid::new(s, "hang_stage", "(missing)", StageId::names()))
            }
        };
        Ok(SimFaults {
            source_stall_s: window("source_stall_s", self.source_stall_s)?,
            marker_hidden_s: window("marker_hidden_s", self.marker_hidden_s)?,
            camera_silent_s: window("camera_silent_s", self.camera_silent_s)?,
            corrupt_frames: self.corrupt_frames,
            hang,
        })
    }
}

impl RawConfig {
    /// The second stage: every value checked and typed, section by section.
    pub fn validate(self, base: &Path) -> Result<Config, Invalid> {
        let source = self.source.validate(base)?;
        let camera = self.camera.validate(&source)?;
        let marker_diameter_m = range(
            "marker",
            "diameter_m",
            self.marker.diameter_m.unwrap_or(0.30),
            |v| v > 0.01 && v <= 10.0,
            "above 0.01 and at most 10 m",
        )?;
        let zoom = self.zoom.validate()?;
        let lens = self.lens.validate(&zoom, &source)?;
        if let Some(p) = &camera.zoom_positions {
            let n = zoom.hfov_rad.len();
            if p.len() != n {
                return Err(Invalid::new(
                    "camera",
                    "zoom_positions",
                    format!("{} positions", p.len()),
                    format!(
                        "one protocol zoom position per zoom state: {n}, as [zoom] hfov_deg has"
                    ),
                ));
            }
        }
        let (detect, led_colour) = self.detect.validate(base, self.marker.colour)?;
        self.controller.validate().map_err(|e| match e {
            crate::control::ControlError::OutOfRange {
                name,
                value,
                allowed,
            } => Invalid::new("controller", name, value, allowed),
        })?;
        let filter = self.filter.validate()?;
        let site = self.site.validate()?;
        let service = self.service.validate(base)?;
        let output = self.output.validate(base, service.state_dir.clone())?;
        let status = match self.status {
            None => None,
            Some(s) => Some(s.validate()?),
        };
        let sim_camera_truth = self.sim.validate(&zoom)?;
        Ok(Config {
            source,
            camera,
            marker_diameter_m,
            led_colour,
            zoom,
            lens,
            detect,
            controller: self.controller,
            filter,
            site,
            output,
            status,
            service,
            sim_camera_truth,
            sim_nominal_hfov_rad: None,
        })
    }
}

/// A `[min, max]` pair of degrees within `bounds`, as radians.
fn limits(
    key: &'static str,
    v: Option<[f64; 2]>,
    bounds: (f64, f64),
) -> Result<Option<(f64, f64)>, Invalid> {
    let Some([lo, hi]) = v else { return Ok(None) };
    let inside = |x: f64| x.is_finite() && (bounds.0..=bounds.1).contains(&x);
    if !(inside(lo) && inside(hi) && lo < hi) {
        return Err(Invalid::new(
            "camera",
            key,
            format!("[{lo}, {hi}]"),
            format!("[min, max] degrees in our signs (pan left, tilt up positive), min below max, within {} to {}", bounds.0, bounds.1),
        ));
    }
    Ok(Some((lo.to_radians(), hi.to_radians())))
}

/// Whether camera `url` goes with `source`: the simulator's head (`sim`, `emulated:…`) with the
/// simulated source (or a replay), a real camera with a real one.
pub fn check_camera_url(url: &str, source: &SourceConfig) -> Result<(), Invalid> {
    let simulated = is_simulated_head(url);
    // A replay drives no camera: the file it was recorded with may name the simulator's.
    let needs_camera = !matches!(
        source,
        SourceConfig::Sim { .. } | SourceConfig::Files { .. }
    );
    if simulated && needs_camera {
        return Err(Invalid::new(
            "camera",
            "url",
            url,
            "a camera URL (panasonic://, visca-udp://, visca-tcp://, visca-serial://); \
             \"sim\" and \"emulated:…\" need [source] kind = \"sim\"",
        ));
    }
    if !simulated && matches!(source, SourceConfig::Sim { .. }) {
        // The simulated source renders what its own head sees: a real camera would be ignored.
        return Err(Invalid::new(
            "camera",
            "url",
            url,
            "\"sim\" or \"emulated:panasonic|visca-udp|visca-tcp\" with [source] kind = \"sim\" \
             (the simulator steers its own head; a real camera needs a real source)",
        ));
    }
    Ok(())
}

/// The simulator's own head (`sim`) or the emulator of a protocol (`emulated:…`).
fn is_simulated_head(url: &str) -> bool {
    url == "sim" || url.starts_with("emulated:")
}

impl RawCamera {
    fn validate(self, source: &SourceConfig) -> Result<CameraConfig, Invalid> {
        let c = self;
        let url = c.url.unwrap_or_else(|| match source {
            SourceConfig::Sim { .. } => "sim".into(),
            _ => "panasonic://192.168.0.10".into(),
        });
        check_camera_url(&url, source)?;
        let simulated = is_simulated_head(&url);
        if let Some(p) = url.strip_prefix("emulated:") {
            if !["panasonic", "visca-udp", "visca-tcp"].contains(&p) {
                return Err(Invalid::new(
                    "camera",
                    "url",
                    &url,
                    "emulated:panasonic, emulated:visca-udp or emulated:visca-tcp",
                ));
            }
        } else if !simulated {
            crate::ptz::url::CameraUrl::parse(&url)
                .map_err(|e| Invalid::new("camera", "url", &url, e.to_string()))?;
        }
        let zoom_positions = match c.zoom_positions {
            None => None,
            Some(p) => {
                // The protocol's zoom range: Panasonic AW 555h–FFFh, VISCA 0–4000h.
                let (lo, hi, name) = if url.starts_with("panasonic:") || url == "emulated:panasonic"
                {
                    (0x555, 0xFFF, "1365 to 4095 (555h–FFFh, Panasonic AW)")
                } else if url == "sim" {
                    (0, 0xFFFF, "0 to 65535")
                } else {
                    (0, 0x4000, "0 to 16384 (0–4000h, VISCA)")
                };
                let shown = format!("{p:?}");
                if p.len() < 2
                    || p.iter().any(|&v| !(lo..=hi).contains(&v))
                    || p.windows(2).any(|w| w[1] <= w[0])
                {
                    return Err(Invalid::new(
                        "camera",
                        "zoom_positions",
                        shown,
                        format!("protocol zoom positions, wide to tele, strictly increasing, each {name}"),
                    ));
                }
                Some(p.iter().map(|&v| v as u32).collect())
            }
        };
        let camera = CameraConfig {
            url,
            timeout_s: range(
                "camera",
                "timeout_s",
                c.timeout_s.unwrap_or(0.25),
                |v| (0.01..=10.0).contains(&v),
                "0.01 to 10 s",
            )?,
            poll_interval_s: range(
                "camera",
                "poll_interval_s",
                c.poll_interval_s.unwrap_or(0.04),
                |v| (0.0..=2.0).contains(&v),
                "0 to 2 s",
            )?,
            position_age_s: range(
                "camera",
                "position_age_s",
                c.position_age_s.unwrap_or(0.04),
                |v| (0.0..=1.0).contains(&v),
                "0 to 1 s",
            )?,
            stop_at_start: c.stop_at_start.unwrap_or(true),
            dead_reckoning: c.dead_reckoning.unwrap_or(true),
            latency_s: range(
                "camera",
                "latency_s",
                c.latency_s.unwrap_or(0.13),
                |v| (0.0..=2.0).contains(&v),
                "0 to 2 s",
            )?,
            accel_deg_s2: range(
                "camera",
                "accel_deg_s2",
                c.accel_deg_s2.unwrap_or(150.0),
                |v| v > 0.0 && v <= 100_000.0,
                "above 0 and at most 100000 °/s²",
            )?,
            zoom_time_per_state_s: range(
                "camera",
                "zoom_time_per_state_s",
                c.zoom_time_per_state_s.unwrap_or(0.35),
                |v| v > 0.0 && v <= 30.0,
                "above 0 and at most 30 s",
            )?,
            zoom_positions,
            video_latency_s: range(
                "camera",
                "video_latency_s",
                c.video_latency_s.unwrap_or(0.06),
                |v| (0.0..=1.0).contains(&v),
                "0 to 1 s",
            )?,
            setup: c.setup.unwrap_or_default().validate()?,
            pan_limits_rad: limits("pan_limits_deg", c.pan_limits_deg, (-360.0, 360.0))?,
            tilt_limits_rad: limits("tilt_limits_deg", c.tilt_limits_deg, (-90.0, 90.0))?,
            protocol: c.protocol.map(RawProtocol::validate).transpose()?,
        };
        Ok(camera)
    }
}

impl RawZoom {
    fn validate(self) -> Result<ZoomTable, Invalid> {
        Ok(match self.hfov_deg {
            None => ZoomTable::paper(),
            Some(h) => {
                let shown = format!("{h:?}");
                let ok_each = h.iter().all(|d| d.is_finite() && *d > 0.5 && *d < 170.0);
                let narrowing = h.windows(2).all(|w| w[1] < w[0]);
                if h.is_empty() || h.len() > 64 || !ok_each || !narrowing {
                    return Err(Invalid::new(
                        "zoom",
                        "hfov_deg",
                        shown,
                        "1 to 64 angles between 0.5 and 170°, each state narrower than the one before",
                    ));
                }
                ZoomTable {
                    hfov_rad: h.iter().map(|d| d.to_radians()).collect(),
                }
            }
        })
    }
}

/// Numbers of a per-zoom-state key: one value (every state) or one per state, as `toml::Value`.
fn per_state_list(
    section: &'static str,
    key: &'static str,
    v: &toml::Value,
    states: usize,
    width: usize,
) -> Result<Vec<Vec<f64>>, Invalid> {
    let shown = v.to_string();
    let allowed = || {
        if width == 1 {
            format!("a number, or a list of {states} numbers (one per zoom state)")
        } else {
            format!(
                "[{}], or a list of {states} such (one per zoom state)",
                vec!["number"; width].join(", ")
            )
        }
    };
    let num = |x: &toml::Value| x.as_float().or_else(|| x.as_integer().map(|i| i as f64));
    let tuple = |x: &toml::Value| -> Option<Vec<f64>> {
        if width == 1 {
            return num(x).map(|n| vec![n]);
        }
        let a = x.as_array()?;
        (a.len() == width).then_some(())?;
        a.iter().map(num).collect()
    };
    if let Some(one) = tuple(v) {
        return Ok(vec![one]);
    }
    let list = v
        .as_array()
        .filter(|a| a.len() == states)
        .and_then(|a| a.iter().map(tuple).collect::<Option<Vec<_>>>())
        .ok_or_else(|| Invalid::new(section, key, &shown, allowed()))?;
    Ok(list)
}

impl RawLens {
    /// Principal points near the centre, |k1|, |k2| ≤ 1, and a radial map that
    /// stays invertible out to the frame's corners at every state's field of view.
    fn validate(
        self,
        zoom: &ZoomTable,
        source: &SourceConfig,
    ) -> Result<crate::lens::LensModel, Invalid> {
        let states = zoom.hfov_rad.len();
        // A recording's frame size is known only when it plays: a 1080p frame is assumed here.
        let (w, h) = match source {
            SourceConfig::Sim { width, height, .. } | SourceConfig::V4l2 { width, height, .. } => {
                (*width as f64, *height as f64)
            }
            SourceConfig::Files { .. } => (1920.0, 1080.0),
        };
        let mut lens = crate::lens::LensModel::ideal();
        if let Some(v) = &self.principal_offset_px {
            let list = per_state_list("lens", "principal_offset_px", v, states, 2)?;
            if list.iter().any(|p| {
                !(p[0].is_finite() && p[1].is_finite())
                    || p[0].abs() > w / 4.0
                    || p[1].abs() > h / 4.0
            }) {
                return Err(Invalid::new(
                    "lens",
                    "principal_offset_px",
                    v.to_string(),
                    format!(
                        "pixels from the frame's centre, at most a quarter of the frame ({} across, {} down)",
                        w / 4.0,
                        h / 4.0
                    ),
                ));
            }
            lens.offset_px = list.iter().map(|p| [p[0], p[1]]).collect();
        }
        for (key, raw) in [("k1", &self.k1), ("k2", &self.k2)] {
            let Some(v) = raw else { continue };
            let list = per_state_list("lens", key, v, states, 1)?;
            if list
                .iter()
                .any(|k| !(k[0].is_finite() && k[0].abs() <= 1.0))
            {
                return Err(Invalid::new(
                    "lens",
                    key,
                    v.to_string(),
                    "numbers from -1 to 1",
                ));
            }
            let ks: Vec<f64> = list.iter().map(|k| k[0]).collect();
            if key == "k1" {
                lens.k1 = ks;
            } else {
                lens.k2 = ks;
            }
        }
        for s in 0..states {
            let l = lens.at(s as f64);
            let r_max = (w / 2.0).hypot(h / 2.0) / crate::geometry::focal_px(zoom.hfov(s as u8), w);
            if crate::lens::min_radial_slope(l.k1, l.k2, r_max) < 0.2 {
                return Err(Invalid::new(
                    "lens",
                    if self.k2.is_some() { "k2" } else { "k1" },
                    format!("k1 = {}, k2 = {} at zoom state {s}", l.k1, l.k2),
                    "a distortion that folds the frame's corners back (its radial slope must stay above 0.2 \
                     out to the corners): check the sign and the scale (r on the focal plane at 1)",
                ));
            }
        }
        Ok(lens.canonical())
    }
}

impl RawDetect {
    /// The detector sections, and the marker's colour (`[marker] colour`, else the CNN's).
    fn validate(
        self,
        base: &Path,
        marker_colour: Option<LedColour>,
    ) -> Result<(DetectConfig, LedColour), Invalid> {
        let d = self;
        let detector = match d.detector.as_deref().unwrap_or("cnn") {
            "traditional" => DetectorKind::Traditional,
            "cnn" => DetectorKind::Cnn,
            other => {
                return Err(Invalid::new(
                    "detect",
                    "detector",
                    other,
                    "cnn or traditional",
                ))
            }
        };
        d.traditional
            .validate()
            .map_err(|e| detect_invalid("detect.traditional", e))?;
        let mut cnn = d.cnn;
        // One colour for both detectors: `[marker] colour`, or the older `[detect.cnn] led_colour`.
        let led_colour = marker_colour.unwrap_or(cnn.led_colour);
        cnn.validate()
            .map_err(|e| detect_invalid("detect.cnn", e))?;
        cnn.model = cnn.model.map(|m| resolve(base, m));
        // The marker's colour is one setting for both detectors.
        cnn.led_colour = led_colour;
        // The CNN's assist fits with the configured traditional detector.
        cnn.assist_params = d.traditional.clone();
        let detect = DetectConfig {
            detector,
            traditional: d.traditional,
            cnn,
        };
        Ok((detect, led_colour))
    }
}

impl RawFilter {
    fn validate(self) -> Result<FilterConfig, Invalid> {
        let f = self;
        let kind = match f.kind.as_deref().unwrap_or("apf") {
            "apf" => RangeFilter::ApfEccentric,
            "apf-paper" => RangeFilter::Apf,
            "pf" => RangeFilter::ParticleFixed(f.sigma_min_m.unwrap_or(0.5)),
            "butterworth" => RangeFilter::Butterworth,
            "none" => RangeFilter::None,
            other => {
                return Err(Invalid::new(
                    "filter",
                    "kind",
                    other,
                    "apf, apf-paper, pf, butterworth or none",
                ))
            }
        };
        let filter = FilterConfig {
            kind,
            lambda_m_per_rad: range(
                "filter",
                "lambda_m_per_rad",
                f.lambda_m_per_rad.unwrap_or(15.0),
                |v| (0.0..=1000.0).contains(&v),
                "0 to 1000 m/rad",
            )?,
            sigma_min_m: range(
                "filter",
                "sigma_min_m",
                f.sigma_min_m.unwrap_or(0.5),
                |v| v > 0.0 && v <= 100.0,
                "above 0 and at most 100 m",
            )?,
            particles: {
                let n = f.particles.unwrap_or(2000);
                if !(10..=100_000).contains(&n) {
                    return Err(Invalid::new("filter", "particles", n, "10 to 100000"));
                }
                n
            },
        };
        Ok(filter)
    }
}

impl RawSite {
    fn validate(self) -> Result<SiteConfig, Invalid> {
        let st = self;
        let frame = match st.frame.as_deref().unwrap_or("local_ned") {
            "local_ned" => LocalFrame::LocalNed,
            "local_frd" => LocalFrame::LocalFrd,
            other => {
                return Err(Invalid::new(
                    "site",
                    "frame",
                    other,
                    "local_ned or local_frd",
                ))
            }
        };
        let heading = range(
            "site",
            "heading_deg",
            st.heading_deg.unwrap_or(0.0),
            |v| (-360.0..=360.0).contains(&v),
            "-360 to 360°",
        )?;
        let cam = st.camera_ned_m.unwrap_or([0.0; 3]);
        if cam.iter().any(|v| !v.is_finite() || v.abs() > 1e6) {
            return Err(Invalid::new(
                "site",
                "camera_ned_m",
                format!("{cam:?}"),
                "three finite numbers in metres",
            ));
        }
        let level = |key: &'static str, v: Option<f64>, lim: f64, allowed: &'static str| {
            range("site", key, v.unwrap_or(0.0), |v| v.abs() <= lim, allowed).map(f64::to_radians)
        };
        let mount = crate::lens::Mount {
            roll_rad: level("mount_roll_deg", st.mount_roll_deg, 10.0, "-10 to 10°")?,
            pitch_rad: level("mount_pitch_deg", st.mount_pitch_deg, 10.0, "-10 to 10°")?,
            yaw_rad: level("mount_yaw_deg", st.mount_yaw_deg, 180.0, "-180 to 180°")?,
        };
        let arm = st.ring_to_vehicle_m.unwrap_or([0.0; 3]);
        if arm.iter().any(|v| !v.is_finite() || v.abs() > 10.0) {
            return Err(Invalid::new(
                "site",
                "ring_to_vehicle_m",
                format!("{arm:?}"),
                "three numbers in metres, each -10 to 10",
            ));
        }
        let site = SiteConfig {
            frame,
            heading_rad: heading.to_radians(),
            camera_ned_m: cam,
            mount,
            ring_to_vehicle_m: arm,
        };
        Ok(site)
    }
}

impl RawService {
    fn validate(self, base: &Path) -> Result<ServiceConfig, Invalid> {
        let sv = self;
        let state_dir = sv
            .state_dir
            .map(|p| resolve(base, p))
            .unwrap_or_else(default_state_dir);
        let service = ServiceConfig {
            stall_timeout_s: range(
                "service",
                "stall_timeout_s",
                sv.stall_timeout_s.unwrap_or(5.0),
                |v| (0.2..=600.0).contains(&v),
                "0.2 to 600 s",
            )?,
            behind_window_s: range(
                "service",
                "behind_window_s",
                sv.behind_window_s.unwrap_or(10.0),
                |v| (1.0..=3600.0).contains(&v),
                "1 to 3600 s",
            )?,
            behind_skip_fraction: range(
                "service",
                "behind_skip_fraction",
                sv.behind_skip_fraction.unwrap_or(0.5),
                |v| v > 0.0 && v <= 1.0,
                "above 0 and at most 1 (1: never degraded)",
            )?,
            record_min_free_mb: {
                let v = sv.record_min_free_mb.unwrap_or(256);
                if v > 1 << 24 {
                    return Err(Invalid::new(
                        "service",
                        "record_min_free_mb",
                        v,
                        "0 to 16777216 MiB",
                    ));
                }
                v
            },
            state_dir,
        };
        Ok(service)
    }
}

impl RawOutput {
    /// The outputs; the trajectory log goes to `state_dir` unless `[output.log] dir` says.
    fn validate(self, base: &Path, state_dir: PathBuf) -> Result<OutputConfig, Invalid> {
        let o = self;
        let log = if o.log.enabled.unwrap_or(true) {
            let l = o.log;
            Some(LogConfig {
                dir: l.dir.map(|p| resolve(base, p)).unwrap_or(state_dir),
                max_bytes: {
                    let v = l.max_bytes.unwrap_or(64 << 20);
                    if !(4096..=1 << 40).contains(&v) {
                        return Err(Invalid::new(
                            "output.log",
                            "max_bytes",
                            v,
                            "4096 bytes to 1 TiB",
                        ));
                    }
                    v
                },
                keep: {
                    let v = l.keep.unwrap_or(8);
                    if !(1..=1000).contains(&v) {
                        return Err(Invalid::new("output.log", "keep", v, "1 to 1000 files"));
                    }
                    v
                },
                flush_interval_s: range(
                    "output.log",
                    "flush_interval_s",
                    l.flush_interval_s.unwrap_or(1.0),
                    |v| v > 0.0 && v <= 1.0,
                    "above 0 and at most 1 s (a power cut loses at most this much)",
                )?,
            })
        } else {
            None
        };
        let udp = match o.udp {
            None => None,
            Some(u) => {
                let t = u.target.ok_or_else(|| {
                    Invalid::new("output.udp", "target", "(missing)", "HOST:PORT")
                })?;
                Some(addr("output.udp", "target", &t)?)
            }
        };
        let mavlink = match o.mavlink {
            None => None,
            Some(m) => Some(m.validate()?),
        };
        Ok(OutputConfig { log, udp, mavlink })
    }
}

impl RawMavlink {
    fn validate(self) -> Result<MavlinkConfig, Invalid> {
        let m = self;
        let s = "output.mavlink";
        let url = m.url.ok_or_else(|| {
            Invalid::new(
                s,
                "url",
                "(missing)",
                "udp:HOST:PORT or serial:/dev/ttyX:BAUD",
            )
        })?;
        let link = if let Some(a) = url.strip_prefix("udp:") {
            MavlinkLink::Udp(addr(s, "url", a)?)
        } else if let Some(rest) = url.strip_prefix("serial:") {
            let (p, b) = rest.rsplit_once(':').unwrap_or((rest, "57600"));
            let baud: u32 = b
                .parse()
                .ok()
                .filter(|b| (1200..=4_000_000).contains(b))
                .ok_or_else(|| {
                    Invalid::new(
                        s,
                        "url",
                        &url,
                        "serial:/dev/ttyX:BAUD with BAUD 1200 to 4000000",
                    )
                })?;
            MavlinkLink::Serial {
                path: PathBuf::from(p),
                baud,
            }
        } else {
            return Err(Invalid::new(
                s,
                "url",
                &url,
                "udp:HOST:PORT or serial:/dev/ttyX:BAUD",
            ));
        };
        let system_id = m.system_id.unwrap_or(1);
        if system_id == 0 {
            return Err(Invalid::new(s, "system_id", 0, "1 to 255 (the vehicle's)"));
        }
        let component_id = m.component_id.unwrap_or(197);
        if component_id == 0 {
            return Err(Invalid::new(s, "component_id", 0, "1 to 255"));
        }
        Ok(MavlinkConfig {
            link,
            system_id,
            component_id,
        })
    }
}

impl RawStatus {
    fn validate(self) -> Result<StatusConfig, Invalid> {
        let s = self;
        Ok(StatusConfig {
            listen: addr(
                "status",
                "listen",
                s.listen.as_deref().unwrap_or("127.0.0.1:8080"),
            )?,
            jpeg_quality: {
                let q = s.jpeg_quality.unwrap_or(75);
                if !(10..=100).contains(&q) {
                    return Err(Invalid::new("status", "jpeg_quality", q, "10 to 100"));
                }
                q
            },
            max_connections: {
                let n = s.max_connections.unwrap_or(64);
                if !(1..=4096).contains(&n) {
                    return Err(Invalid::new("status", "max_connections", n, "1 to 4096"));
                }
                n
            },
            max_header_bytes: {
                let n = s.max_header_bytes.unwrap_or(8192);
                if !(1024..=1 << 20).contains(&n) {
                    return Err(Invalid::new(
                        "status",
                        "max_header_bytes",
                        n,
                        "1024 to 1048576 bytes",
                    ));
                }
                n
            },
            idle_timeout_s: range(
                "status",
                "idle_timeout_s",
                s.idle_timeout_s.unwrap_or(5.0),
                |v| (0.1..=600.0).contains(&v),
                "0.1 to 600 s",
            )?,
        })
    }
}

fn detect_invalid(section: &str, e: crate::detect::DetectError) -> Invalid {
    match e {
        crate::detect::DetectError::InvalidParameter {
            name,
            value,
            allowed,
        } => Invalid::new(section, name, value, allowed),
        other => Invalid::new(section, "?", "", other.to_string()),
    }
}
