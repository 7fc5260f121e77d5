//! A wrapper that keeps any camera inside configured limits, whatever its protocol: pan/tilt
//! ranges (absolute targets clamped; a rate that would push past a limit is cut to zero within a
//! margin of it), the largest rate, the change of rate per second (slew), and the pan rate near
//! the zenith, where a small offset in the image asks for a large pan (DESIGN: limit it there).

use super::{Motion, PtzCamera, PtzCommand, PtzError, PtzReport};
use crate::clock::Clock;
use std::sync::Arc;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    pub pan_rad: (f64, f64),
    pub tilt_rad: (f64, f64),
    pub max_rate_rad_s: f64,
    /// Largest change of commanded rate per second.
    pub max_accel_rad_s2: f64,
    /// Within this of a limit, motion towards it stops.
    pub margin_rad: f64,
    /// Above this tilt the pan rate is scaled by cos(tilt)/cos(this), down to `min_pan_scale`.
    pub zenith_from_rad: f64,
    pub min_pan_scale: f64,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            pan_rad: (-175f64.to_radians(), 175f64.to_radians()),
            tilt_rad: (-30f64.to_radians(), 90f64.to_radians()),
            max_rate_rad_s: 60f64.to_radians(),
            max_accel_rad_s2: 300f64.to_radians(),
            margin_rad: 0.5f64.to_radians(),
            zenith_from_rad: 80f64.to_radians(),
            min_pan_scale: 0.15,
        }
    }
}

impl Limits {
    /// These limits narrowed to the configured ranges (`[camera] pan_limits_deg`,
    /// `tilt_limits_deg`): a configured range never reaches past what the head allows.
    pub fn narrowed(self, pan: Option<(f64, f64)>, tilt: Option<(f64, f64)>) -> Limits {
        let within = |c: Option<(f64, f64)>, h: (f64, f64)| match c {
            Some((lo, hi)) => {
                let lo = lo.max(h.0);
                (lo, hi.min(h.1).max(lo))
            }
            None => h,
        };
        Limits {
            pan_rad: within(pan, self.pan_rad),
            tilt_rad: within(tilt, self.tilt_rad),
            ..self
        }
    }
}

/// The limiting wrapper.
pub struct Limited<C: PtzCamera> {
    inner: C,
    limits: Limits,
    clock: Arc<dyn Clock>,
    last_pos: Option<(f64, f64)>,
    last_rate: (f64, f64),
    last_rate_t: Option<f64>,
}

impl<C: PtzCamera> Limited<C> {
    pub fn new(inner: C, limits: Limits, clock: Arc<dyn Clock>) -> Self {
        Limited {
            inner,
            limits,
            clock,
            last_pos: None,
            last_rate: (0.0, 0.0),
            last_rate_t: None,
        }
    }

    pub fn inner(&self) -> &C {
        &self.inner
    }

    /// The command actually sent for `cmd` given what is known now.
    pub fn limit(&self, cmd: PtzCommand, now: f64) -> PtzCommand {
        let l = &self.limits;
        match cmd {
            PtzCommand::PanTiltAbsolute { pan_rad, tilt_rad } => PtzCommand::PanTiltAbsolute {
                pan_rad: pan_rad.clamp(l.pan_rad.0, l.pan_rad.1),
                tilt_rad: tilt_rad.clamp(l.tilt_rad.0, l.tilt_rad.1),
            },
            PtzCommand::PanTiltRate {
                pan_rad_s,
                tilt_rad_s,
            } => {
                let m = l.max_rate_rad_s;
                let clean = |x: f64| if x.is_finite() { x } else { 0.0 };
                let mut p = clean(pan_rad_s).clamp(-m, m);
                let mut t = clean(tilt_rad_s).clamp(-m, m);
                if let Some((pan, tilt)) = self.last_pos {
                    if tilt.abs() > l.zenith_from_rad {
                        p *= (tilt.cos().abs() / l.zenith_from_rad.cos()).max(l.min_pan_scale);
                    }
                    let toward = |pos: f64, rate: f64, (lo, hi): (f64, f64)| {
                        (rate > 0.0 && pos >= hi - l.margin_rad)
                            || (rate < 0.0 && pos <= lo + l.margin_rad)
                    };
                    if toward(pan, p, l.pan_rad) {
                        p = 0.0;
                    }
                    if toward(tilt, t, l.tilt_rad) {
                        t = 0.0;
                    }
                }
                if let Some(t0) = self.last_rate_t {
                    let dv = l.max_accel_rad_s2 * (now - t0).clamp(0.0, 1.0);
                    p = self.last_rate.0 + (p - self.last_rate.0).clamp(-dv, dv);
                    t = self.last_rate.1 + (t - self.last_rate.1).clamp(-dv, dv);
                }
                PtzCommand::PanTiltRate {
                    pan_rad_s: p,
                    tilt_rad_s: t,
                }
            }
            other => other,
        }
    }
}

impl<C: PtzCamera> PtzCamera for Limited<C> {
    fn command(&mut self, cmd: PtzCommand) -> Result<(), PtzError> {
        let now = self.clock.now();
        let c = self.limit(cmd, now);
        self.inner.command(c)?;
        match c {
            PtzCommand::PanTiltRate {
                pan_rad_s,
                tilt_rad_s,
            } => {
                self.last_rate = (pan_rad_s, tilt_rad_s);
                self.last_rate_t = Some(now);
            }
            PtzCommand::Stop | PtzCommand::PanTiltAbsolute { .. } => {
                self.last_rate = (0.0, 0.0);
                self.last_rate_t = None;
            }
            _ => {}
        }
        Ok(())
    }

    fn query(&mut self) -> Result<PtzReport, PtzError> {
        let r = self.inner.query()?;
        if r.has_pan_tilt {
            self.last_pos = Some((r.pan_rad, r.tilt_rad));
        }
        Ok(r)
    }

    fn min_interval_s(&self) -> f64 {
        self.inner.min_interval_s()
    }

    fn would_send(&self, cmd: &PtzCommand) -> bool {
        self.inner.would_send(&self.limit(*cmd, self.clock.now()))
    }

    fn protocol(&self) -> &'static str {
        self.inner.protocol()
    }

    fn motion_of(&self, cmd: &PtzCommand) -> Motion {
        self.inner.motion_of(&self.limit(*cmd, self.clock.now()))
    }

    fn setup(
        &mut self,
        step: &super::setup::SetupStep,
        s: &super::setup::CameraSetup,
    ) -> Result<(), PtzError> {
        self.inner.setup(step, s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::ManualClock;

    struct Recorder(Vec<PtzCommand>, PtzReport);
    impl PtzCamera for Recorder {
        fn command(&mut self, cmd: PtzCommand) -> Result<(), PtzError> {
            self.0.push(cmd);
            Ok(())
        }
        fn query(&mut self) -> Result<PtzReport, PtzError> {
            Ok(self.1)
        }
    }

    fn rate(p: f64, t: f64) -> PtzCommand {
        PtzCommand::PanTiltRate {
            pan_rad_s: p,
            tilt_rad_s: t,
        }
    }

    #[test]
    fn limits_ranges_rates_and_slew() {
        let clock = ManualClock::new(0.0);
        let at_top = PtzReport::full(0.0, 0.0, 89.9f64.to_radians(), 0.0);
        let mut l = Limited::new(
            Recorder(vec![], at_top),
            Limits::default(),
            Arc::new(clock.clone()),
        );
        l.command(PtzCommand::PanTiltAbsolute {
            pan_rad: 4.0,
            tilt_rad: -2.0,
        })
        .unwrap();
        l.query().unwrap();
        // Tilting further up at the 90° limit is cut; pan is scaled down near the zenith.
        l.command(rate(0.5, 0.5)).unwrap();
        clock.set(1.0);
        // Slew: from 0.075 rad/s to at most 300°/s² × 1 s later; the rate clamps to 60°/s first.
        l.command(rate(-9.0, -9.0)).unwrap();
        let c = &l.inner().0;
        assert_eq!(
            c[0],
            PtzCommand::PanTiltAbsolute {
                pan_rad: 175f64.to_radians(),
                tilt_rad: -30f64.to_radians()
            }
        );
        let PtzCommand::PanTiltRate {
            pan_rad_s,
            tilt_rad_s,
        } = c[1]
        else {
            panic!("{:?}", c[1])
        };
        assert!((pan_rad_s - 0.5 * 0.15).abs() < 1e-9 && tilt_rad_s == 0.0);
        let PtzCommand::PanTiltRate {
            pan_rad_s,
            tilt_rad_s,
        } = c[2]
        else {
            panic!()
        };
        assert!((pan_rad_s + 60f64.to_radians() * 0.15).abs() < 1e-9);
        assert!((tilt_rad_s + 60f64.to_radians()).abs() < 1e-9);
        // Slew within 10 ms: at most 3°/s of change.
        clock.set(1.01);
        l.command(rate(0.0, 1.0)).unwrap();
        let PtzCommand::PanTiltRate { tilt_rad_s, .. } = l.inner().0[3] else {
            panic!()
        };
        assert!(
            (tilt_rad_s - (-60f64 + 3.0).to_radians()).abs() < 1e-9,
            "{tilt_rad_s}"
        );
    }
}
