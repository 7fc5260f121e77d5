//! Protocol units ↔ ours: pan/tilt counts ↔ radians, zoom positions ↔ zoom states, speed codes ↔
//! rates. Every protocol client and its emulator share one [`ProtocolScale`], so a camera and the
//! emulator of it agree by construction; a user's camera gets its own from the configuration.

use super::PtzError;
use serde::{Deserialize, Serialize};

/// One axis: `rad = sign · (counts − centre) / counts_per_rad`, counts limited to `[min, max]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AxisScale {
    pub centre: i64,
    pub counts_per_rad: f64,
    /// +1 when counts grow in our positive direction (pan left, tilt up), −1 when they grow the
    /// other way (Panasonic AW: pan counts grow to the right, tilt counts downwards).
    pub sign: f64,
    pub min_count: i64,
    pub max_count: i64,
}

impl AxisScale {
    pub fn to_rad(&self, counts: i64) -> f64 {
        self.sign * (counts - self.centre) as f64 / self.counts_per_rad
    }

    /// Counts for an angle, clamped to the axis' range.
    pub fn to_counts(&self, rad: f64) -> i64 {
        let c = self.centre as f64 + self.sign * rad * self.counts_per_rad;
        (c.round() as i64).clamp(self.min_count, self.max_count)
    }

    /// The axis' range in our radians, smaller first.
    pub fn limits_rad(&self) -> (f64, f64) {
        let a = self.to_rad(self.min_count);
        let b = self.to_rad(self.max_count);
        (a.min(b), a.max(b))
    }

    pub fn in_range(&self, counts: i64) -> bool {
        (self.min_count..=self.max_count).contains(&counts)
    }
}

/// Zoom positions of the zoom states (the calibration of §III-E), increasing from wide to tele.
/// Positions between states map linearly to fractional states.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ZoomScale {
    pub positions: Vec<u32>,
}

impl ZoomScale {
    /// `n` states spaced evenly over `[wide, tele]` (a starting point until the user calibrates).
    pub fn linear(n: usize, wide: u32, tele: u32) -> Self {
        let n = n.max(2);
        ZoomScale {
            positions: (0..n)
                .map(|i| {
                    (wide as f64 + (tele as f64 - wide as f64) * i as f64 / (n - 1) as f64).round()
                        as u32
                })
                .collect(),
        }
    }

    pub fn validate(&self) -> Result<(), PtzError> {
        if self.positions.len() < 2 || self.positions.windows(2).any(|w| w[1] <= w[0]) {
            return Err(PtzError::Config {
                name: "zoom_positions",
                value: format!("{:?}", self.positions),
                allowed: "at least two positions, strictly increasing from wide to tele",
            });
        }
        Ok(())
    }

    pub fn wide(&self) -> u32 {
        self.positions[0]
    }

    pub fn tele(&self) -> u32 {
        *self.positions.last().unwrap_or(&0)
    }

    /// The protocol position of a (fractional) zoom state.
    pub fn position_of(&self, zoom_pos: f64) -> u32 {
        let p = &self.positions;
        let z = if zoom_pos.is_finite() { zoom_pos } else { 0.0 }.clamp(0.0, (p.len() - 1) as f64);
        let i = (z.floor() as usize).min(p.len() - 2);
        let k = z - i as f64;
        (p[i] as f64 + k * (p[i + 1] as f64 - p[i] as f64)).round() as u32
    }

    /// The fractional zoom state of a protocol position (clamped to the table).
    pub fn state_of(&self, position: u32) -> f64 {
        let p = &self.positions;
        if position <= p[0] {
            return 0.0;
        }
        let last = p.len() - 1;
        if position >= p[last] {
            return last as f64;
        }
        let i = p.partition_point(|&q| q <= position) - 1;
        i as f64 + (position - p[i]) as f64 / (p[i + 1] - p[i]) as f64
    }
}

/// Speed codes: level 1..=`max_level` in either direction maps to
/// `max_rate_rad_s · (level / max_level)^exponent` (1 = linear; cameras are finer at low speed),
/// or, where the camera's table is known, to `table_rad_s[level − 1]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SpeedScale {
    pub max_level: u32,
    pub max_rate_rad_s: f64,
    pub exponent: f64,
    /// The rate of each code from 1 up, increasing (`[camera.protocol] pan_speed_deg_s`); empty:
    /// the power law.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub table_rad_s: Vec<f64>,
}

impl SpeedScale {
    /// A measured table of rates, code 1 first.
    pub fn from_table(table_rad_s: Vec<f64>) -> Self {
        SpeedScale {
            max_level: table_rad_s.len() as u32,
            max_rate_rad_s: table_rad_s.last().copied().unwrap_or(0.0),
            exponent: 1.0,
            table_rad_s,
        }
    }

    /// Signed level for a rate in our direction convention (0 = stop).
    pub fn level(&self, rate_rad_s: f64) -> i32 {
        if !rate_rad_s.is_finite() {
            return 0;
        }
        let r = rate_rad_s.abs();
        let l = if self.table_rad_s.is_empty() {
            let x = (r / self.max_rate_rad_s).min(1.0);
            (x.powf(1.0 / self.exponent) * self.max_level as f64).round()
        } else {
            // The nearest code, with stop below half of code 1 (the power law's rounding).
            let t = &self.table_rad_s;
            if r < t[0] / 2.0 {
                0.0
            } else {
                let i = t.partition_point(|&q| q < r).min(t.len() - 1);
                let best = if i > 0 && (r - t[i - 1]) < (t[i] - r) {
                    i - 1
                } else {
                    i
                };
                (best + 1) as f64
            }
        };
        (rate_rad_s.signum() * l) as i32
    }

    pub fn rate(&self, level: i32) -> f64 {
        let l = level.clamp(-(self.max_level as i32), self.max_level as i32);
        if l == 0 {
            return 0.0;
        }
        if !self.table_rad_s.is_empty() {
            return (l.signum() as f64) * self.table_rad_s[l.unsigned_abs() as usize - 1];
        }
        let x = l.unsigned_abs() as f64 / self.max_level as f64;
        (l.signum() as f64) * x.powf(self.exponent) * self.max_rate_rad_s
    }
}

/// The AW-HE40's speed range, 0.08°/s to 60°/s over codes 1–49 from stop: a power law through
/// both ends, (1/49)^k = 0.08/60 gives k = ln 750 / ln 49 ≈ 1.70.
pub const HE40_SPEED: SpeedScale = SpeedScale {
    max_level: 49,
    max_rate_rad_s: 60.0 * std::f64::consts::PI / 180.0,
    exponent: 1.70,
    table_rad_s: Vec::new(),
};

/// One axis' keys of `[camera.protocol]`; each left out keeps the protocol's default.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct AxisKeys {
    pub centre: Option<i64>,
    pub counts_per_deg: Option<f64>,
    /// `[min, max]` counts.
    pub counts: Option<[i64; 2]>,
    /// True when counts grow in our positive direction (pan left, tilt up).
    pub grow_positive: Option<bool>,
    /// Speed codes: a measured table (°/s of code 1, 2, …), or the power law's ends and exponent.
    pub speed_deg_s: Option<Vec<f64>>,
    pub speed_codes: Option<u32>,
    pub speed_max_deg_s: Option<f64>,
    pub speed_exponent: Option<f64>,
}

/// `[camera.protocol]`: a camera model's own units over the protocol's defaults.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ScaleKeys {
    pub pan: AxisKeys,
    pub tilt: AxisKeys,
}

impl AxisKeys {
    fn apply(&self, axis: &mut AxisScale, speed: &mut SpeedScale) {
        if let Some(c) = self.centre {
            axis.centre = c;
        }
        if let Some(k) = self.counts_per_deg {
            axis.counts_per_rad = k.to_degrees();
        }
        if let Some([lo, hi]) = self.counts {
            axis.min_count = lo;
            axis.max_count = hi;
        }
        if let Some(g) = self.grow_positive {
            axis.sign = if g { 1.0 } else { -1.0 };
        }
        if let Some(t) = &self.speed_deg_s {
            *speed = SpeedScale::from_table(t.iter().map(|d| d.to_radians()).collect());
        } else {
            if let Some(n) = self.speed_codes {
                speed.max_level = n;
            }
            if let Some(m) = self.speed_max_deg_s {
                speed.max_rate_rad_s = m.to_radians();
            }
            if let Some(e) = self.speed_exponent {
                speed.exponent = e;
            }
        }
    }
}

impl ScaleKeys {
    /// These keys over a protocol's scale.
    pub fn apply(&self, s: &mut ProtocolScale) {
        self.pan.apply(&mut s.pan, &mut s.pan_speed);
        self.tilt.apply(&mut s.tilt, &mut s.tilt_speed);
    }
}

/// Everything a protocol needs to convert between the wire and our units.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProtocolScale {
    pub pan: AxisScale,
    pub tilt: AxisScale,
    pub zoom: ZoomScale,
    pub pan_speed: SpeedScale,
    pub tilt_speed: SpeedScale,
}

impl ProtocolScale {
    /// The motion a command sets, with rates as the speed codes carry them (the rates the head
    /// really turns at).
    pub fn quantized_motion(&self, cmd: &super::PtzCommand) -> super::Motion {
        let q = |s: &SpeedScale, r: f64| s.rate(s.level(r));
        match super::Motion::of(cmd) {
            super::Motion::Rate(p, t) => {
                super::Motion::Rate(q(&self.pan_speed, p), q(&self.tilt_speed, t))
            }
            other => other,
        }
    }

    /// Panasonic AW-HE40 (DESIGN: pan 2D09h–D2F5h = ±175°, tilt 5555h = 90° up to 8E38h = 30°
    /// down, both around 8000h and growing right/down: 121.36 counts per degree; zoom 555h–FFFh;
    /// speed codes 01–99 around 50).
    pub fn panasonic_he40(zoom_states: usize) -> Self {
        // (D2F5h − 8000h) / 175° = 21237 / 175 = 121.35; (8000h − 5555h) / 90° = 121.37.
        let per_rad = 121.36_f64.to_degrees();
        ProtocolScale {
            pan: AxisScale {
                centre: 0x8000,
                counts_per_rad: per_rad,
                sign: -1.0,
                min_count: 0x2D09,
                max_count: 0xD2F5,
            },
            tilt: AxisScale {
                centre: 0x8000,
                counts_per_rad: per_rad,
                sign: -1.0,
                min_count: 0x5555,
                max_count: 0x8E38,
            },
            zoom: ZoomScale::linear(zoom_states, 0x555, 0xFFF),
            pan_speed: HE40_SPEED,
            tilt_speed: HE40_SPEED,
        }
    }

    /// A Sony-style VISCA camera (SRG-300H-like: pan ±170° = DE00h–2200h, 51.2 counts per degree,
    /// growing to the right; tilt −20°…+90° growing upwards; zoom 0000h–4000h optical; pan speed
    /// 01–18h, tilt 01–17h).
    pub fn visca_sony(zoom_states: usize) -> Self {
        let per_rad = 51.2_f64.to_degrees();
        ProtocolScale {
            pan: AxisScale {
                centre: 0,
                counts_per_rad: per_rad,
                sign: -1.0,
                min_count: -8704,
                max_count: 8704,
            },
            tilt: AxisScale {
                centre: 0,
                counts_per_rad: per_rad,
                sign: 1.0,
                min_count: -1024,
                max_count: 4608,
            },
            zoom: ZoomScale::linear(zoom_states, 0, 0x4000),
            pan_speed: SpeedScale {
                max_level: 0x18,
                max_rate_rad_s: 60f64.to_radians(),
                exponent: 1.0,
                table_rad_s: Vec::new(),
            },
            tilt_speed: SpeedScale {
                max_level: 0x17,
                max_rate_rad_s: 60f64.to_radians(),
                exponent: 1.0,
                table_rad_s: Vec::new(),
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_speed_table_maps_rates_to_the_nearest_code() {
        let t = SpeedScale::from_table([0.1, 0.5, 2.0, 10.0, 40.0].map(f64::to_radians).to_vec());
        assert_eq!(t.max_level, 5);
        assert_eq!(t.level(0.04f64.to_radians()), 0);
        assert_eq!(t.level(0.06f64.to_radians()), 1);
        assert_eq!(t.level(-1.1f64.to_radians()), -2);
        assert_eq!(t.level(1.3f64.to_radians()), 3);
        assert_eq!(t.level(500f64.to_radians()), 5);
        assert!((t.rate(-3) + 2f64.to_radians()).abs() < 1e-12);
        assert_eq!(t.rate(0), 0.0);
        // Keys over the HE40's scale: a VISCA-like count direction and a new table.
        let mut s = ProtocolScale::panasonic_he40(8);
        let keys = ScaleKeys {
            pan: AxisKeys {
                counts_per_deg: Some(100.0),
                grow_positive: Some(true),
                speed_deg_s: Some(vec![1.0, 2.0]),
                ..AxisKeys::default()
            },
            tilt: AxisKeys::default(),
        };
        keys.apply(&mut s);
        assert_eq!(s.pan.to_counts(1f64.to_radians()), 0x8000 + 100);
        assert_eq!(s.pan_speed.max_level, 2);
        assert_eq!(s.tilt, ProtocolScale::panasonic_he40(8).tilt);
    }

    #[test]
    fn he40_limits_match_the_published_degrees() {
        let s = ProtocolScale::panasonic_he40(8);
        let (pl, ph) = s.pan.limits_rad();
        // 2D09h is 175° to the left... of 8000h in counts, i.e. our +175° (pan positive left).
        assert!((s.pan.to_rad(0x2D09).to_degrees() - 175.0).abs() < 0.01);
        assert!((ph.to_degrees() - 175.0).abs() < 0.01 && (pl.to_degrees() + 175.0).abs() < 0.01);
        assert!((s.tilt.to_rad(0x5555).to_degrees() - 90.0).abs() < 0.01);
        assert!((s.tilt.to_rad(0x8E38).to_degrees() + 30.0).abs() < 0.01);
        assert_eq!(s.pan.to_counts(0.0), 0x8000);
        // Beyond the range, counts clamp.
        assert_eq!(s.tilt.to_counts(2.0), 0x5555);
    }

    #[test]
    fn zoom_positions_round_trip_between_states() {
        let z = ZoomScale::linear(8, 0x555, 0xFFF);
        assert!(z.validate().is_ok());
        assert_eq!(z.position_of(0.0), 0x555);
        assert_eq!(z.position_of(7.0), 0xFFF);
        for k in 0..=70 {
            let s = k as f64 / 10.0;
            let back = z.state_of(z.position_of(s));
            // One count of 3 hex digits is 1/390 of a state.
            assert!((back - s).abs() < 0.003, "{s} -> {back}");
        }
        assert!(ZoomScale {
            positions: vec![5, 5]
        }
        .validate()
        .is_err());
    }

    #[test]
    fn speed_levels_saturate_and_keep_sign() {
        let s = SpeedScale {
            max_level: 49,
            max_rate_rad_s: 1.0,
            exponent: 1.0,
            table_rad_s: Vec::new(),
        };
        assert_eq!(s.level(0.5), 25);
        assert_eq!(s.level(-9.0), -49);
        assert_eq!(s.level(0.004), 0);
        assert!((s.rate(49) - 1.0).abs() < 1e-12);
        let h = HE40_SPEED;
        assert!(
            (h.rate(1).to_degrees() - 0.08).abs() < 0.002,
            "{}",
            h.rate(1).to_degrees()
        );
        assert!((h.rate(-49).to_degrees() + 60.0).abs() < 1e-9);
        for l in -49..=49 {
            assert_eq!(h.level(h.rate(l)), l, "level {l} round trip");
        }
    }

    #[test]
    fn quantized_motion_is_the_speed_code_value() {
        use crate::ptz::{Motion, PtzCommand};
        for scale in [
            ProtocolScale::panasonic_he40(8),
            ProtocolScale::visca_sony(8),
        ] {
            for r in [-0.9, -0.2, -0.011, 0.0, 0.004, 0.05, 0.3, 2.0] {
                let cmd = PtzCommand::PanTiltRate {
                    pan_rad_s: r,
                    tilt_rad_s: -r,
                };
                let Motion::Rate(p, t) = scale.quantized_motion(&cmd) else {
                    panic!("a rate command sets a rate");
                };
                // The value the camera turns at encodes to the same code, keeps the sign, and is
                // within one code step of what was asked.
                let lp = scale.pan_speed.level(r);
                assert_eq!(scale.pan_speed.level(p), lp);
                assert_eq!(scale.tilt_speed.level(t), scale.tilt_speed.level(-r));
                assert!(p == 0.0 || p.signum() == r.signum());
                let step =
                    (scale.pan_speed.rate(lp.abs() + 1) - scale.pan_speed.rate(lp.abs())).abs();
                assert!(
                    (p - r.clamp(
                        -scale.pan_speed.max_rate_rad_s,
                        scale.pan_speed.max_rate_rad_s
                    ))
                    .abs()
                        <= step + 1e-12
                );
            }
            assert_eq!(
                scale.quantized_motion(&PtzCommand::Stop),
                Motion::Rate(0.0, 0.0)
            );
            assert_eq!(
                scale.quantized_motion(&PtzCommand::Zoom { state: 3 }),
                Motion::ZoomTo(3.0)
            );
        }
    }
}
