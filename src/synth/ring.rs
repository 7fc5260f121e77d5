//! The LED ring as the camera sees it (§III-B, §III-C): the projection of a circle of LEDs, an
//! ellipse (u, v, a, b, φ), drawn as a partial or full arc. At low zoom the LEDs blur into one
//! bright line with a saturated, near-white core and a green glow; at high zoom they separate
//! into beads. The emitter is rasterised from analytic distances (antialiased, sub-pixel exact)
//! and the glow is that emitter blurred, so the light stays centred on the ellipse's centre line.

use std::f64::consts::{FRAC_PI_2, PI, TAU};

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::canvas::{Canvas, Mask, Rgb};
use crate::types::Ellipse;

/// Which training set a ring is drawn for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Variant {
    /// §III-C's set, the one the shipped model was trained on: a ∈ [20, 140] px at 299 px.
    Paper,
    /// What the third-party renders showed missing (issue 21): rings from a ≈ 10 px of a 448-px
    /// ROI, separate beads close up, dim to saturated LEDs, green backgrounds by day, a drone's
    /// legs and skids in front, navigation lights and unlit rings as negatives and distractors.
    Field,
}

/// The smallest semi-major axis of a [`Variant::Field`] ring at 299 px: 10 px of a 448-px ROI.
pub const FIELD_MIN_A: f64 = 6.5;

/// How the LEDs appear.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Look {
    /// One continuous line of this half-width (pixels).
    Line { half_width: f64 },
    /// `count` LEDs equally spaced in the circle's angle, each a disc of this radius; the
    /// first at parametric angle `phase`.
    Beads {
        count: usize,
        radius: f64,
        phase: f64,
    },
}

/// One drawn ring: geometry plus appearance.
#[derive(Debug, Clone)]
pub(crate) struct Ring {
    pub u: f64,
    pub v: f64,
    pub a: f64,
    pub b: f64,
    /// Drawn orientation, unfolded (the label folds it).
    pub phi: f64,
    /// Parametric angles (the principal circle's angle) where the visible arc starts and ends.
    pub arc: (f64, f64),
    /// The LEDs' colour, (R, G, B)/255 with G ∈ [150, 255], R, B ∈ [0, G − 15] (§III-C).
    pub colour: Rgb,
    pub look: Look,
    /// Glow: σ of the scatter (pixels) and its strength.
    pub glow_sigma: f64,
    pub glow_gain: f32,
    /// Core whiteness in [0, 1] and emitter gain (> 1 over-exposes, the sensor clips to white).
    pub saturation: f32,
    pub led_gain: f32,
    /// Per-LED brightness spread (0 = identical LEDs).
    pub bead_spread: f32,
}

impl Ring {
    /// Draws the ring's parameters for an image of `size` pixels; a ∈ [20, 140] and line
    /// widths scale with size/299 (§III-C's sizes are for 299-px images).
    pub fn random(rng: &mut ChaCha8Rng, size: usize, full_arc: bool) -> Ring {
        Ring::random_as(rng, size, full_arc, Variant::Paper)
    }

    /// As [`Ring::random`], for a set of `variant`. [`Variant::Field`] draws a log-uniform from
    /// [`FIELD_MIN_A`] (rings far smaller than §III-C's), beads more often and as few as a real
    /// ring has (so close up they are separate dots), and LED strength from dim to saturated.
    pub fn random_as(rng: &mut ChaCha8Rng, size: usize, full_arc: bool, variant: Variant) -> Ring {
        let field = variant == Variant::Field;
        let k = size as f64 / 299.0;
        let g = rng.gen_range(150u8..=255);
        let r = rng.gen_range(0..=g - 15);
        let bl = rng.gen_range(0..=g - 15);
        let colour = [r as f32 / 255.0, g as f32 / 255.0, bl as f32 / 255.0];
        let a0 = if field {
            rng.gen_range(FIELD_MIN_A.ln()..=140f64.ln()).exp()
        } else {
            rng.gen_range(20.0..=140.0)
        };
        let a = a0 * k;
        let b = rng.gen_range(0.0..=a);
        let phi = rng.gen_range(-PI..=PI);
        // Beads are what high zoom (a large ring) shows; a line what low zoom shows.
        let p_beads = if field {
            (0.25 + 0.6 * (a0 - FIELD_MIN_A) / (140.0 - FIELD_MIN_A)).min(0.85)
        } else {
            0.15 + 0.5 * (a0 - 20.0) / 120.0
        };
        let look = if rng.gen_bool(p_beads) {
            let count = if field {
                rng.gen_range(20..=72)
            } else {
                rng.gen_range(30..=70)
            };
            let spacing = TAU * a / count as f64;
            let radius = (rng.gen_range(0.5..=4.0) * k).min((0.45 * spacing).max(0.5));
            Look::Beads {
                count,
                radius,
                phase: rng.gen_range(0.0..TAU),
            }
        } else {
            Look::Line {
                half_width: {
                    let w = 0.5 * (rng.gen_range(1.0..=8.0) * k).max(1.0);
                    // A far ring's line is no fatter than a third of its size.
                    if field {
                        w.min((0.3 * a).max(0.5))
                    } else {
                        w
                    }
                },
            }
        };
        let reach = match look {
            Look::Line { half_width } => half_width,
            Look::Beads { radius, .. } => radius,
        } + 1.0;
        // The whole ellipse (and its drawn width) inside the image: half-extents of the
        // rotated ellipse's bounding box.
        let (s, c) = phi.sin_cos();
        let hx = (a * a * c * c + b * b * s * s).sqrt() + reach;
        let hy = (a * a * s * s + b * b * c * c).sqrt() + reach;
        let sz = size as f64;
        let place = |rng: &mut ChaCha8Rng, h: f64| {
            if sz - h > h {
                rng.gen_range(h..=sz - h)
            } else {
                sz / 2.0
            }
        };
        let u = place(rng, hx);
        let v = place(rng, hy);
        // §III-C: start ∈ [−π/2, 0], end ∈ [π, 3π/2]; a share of complete rings as well,
        // since an unoccluded marker is the common case in flight.
        let partial = rng.gen_bool(0.6);
        let arc = if full_arc || !partial {
            (0.0, TAU)
        } else {
            (
                rng.gen_range(-FRAC_PI_2..=0.0),
                rng.gen_range(PI..=1.5 * PI),
            )
        };
        // Whiteness skewed low; the whiter the core, the stronger the green glow around it, which
        // is what keeps an over-exposed real ring looking green.
        let saturation = if rng.gen_bool(0.3) {
            0.0
        } else {
            rng.gen_range(0.0f32..=1.0).powi(2)
        };
        let glow_gain = rng.gen_range(0.2..=1.5) + saturation;
        let glow_sigma = rng.gen_range(0.5..=5.0) * k + 0.5 * (reach - 1.0);
        Ring {
            u,
            v,
            a,
            b,
            phi,
            arc,
            colour,
            look,
            glow_sigma,
            glow_gain,
            saturation,
            led_gain: if field {
                rng.gen_range(0.25f32.ln()..=3.0f32.ln()).exp()
            } else {
                rng.gen_range(1.0..=2.5)
            },
            bead_spread: rng.gen_range(0.0..=0.4),
        }
    }

    /// The point at parametric angle t: (u, v) + R(φ)·(a cos t, b sin t).
    pub fn point(&self, t: f64) -> [f64; 2] {
        let (s, c) = self.phi.sin_cos();
        let (x, y) = (self.a * t.cos(), self.b * t.sin());
        [self.u + c * x - s * y, self.v + s * x + c * y]
    }

    /// `n` points evenly spread (in t) along the visible arc.
    pub fn arc_points(&self, n: usize) -> Vec<[f64; 2]> {
        let (t0, t1) = self.arc;
        (0..n)
            .map(|i| self.point(t0 + (t1 - t0) * (i as f64 + 0.5) / n as f64))
            .collect()
    }

    /// The training label: a ≥ b, φ folded to (−π/2, π/2], φ = 0 for near-circles
    /// ((a − b)/a < 0.05, DESIGN "Frames, units, signs").
    pub fn label(&self) -> Ellipse {
        let mut e = Ellipse::normalised(self.u, self.v, self.a, self.b, self.phi);
        if (e.a - e.b) < 0.05 * e.a {
            e.phi = 0.0;
        }
        e
    }

    /// Lowers the core's whiteness on bright backgrounds: against a bright sky the real LEDs
    /// read as green, not as white lines that vanish into it.
    pub fn adapt_to(&mut self, bg_luminance: f32) {
        let max_sat = (1.2 - bg_luminance).clamp(0.0, 0.9);
        self.saturation = self.saturation.min(max_sat);
        if bg_luminance > 0.6 {
            self.led_gain = self.led_gain.min(1.3);
        }
    }

    /// Identical LEDs that do not clip: every pixel's light is then proportional to its
    /// coverage, which lets the tests check the drawing against the label.
    pub fn make_uniform(&mut self) {
        self.bead_spread = 0.0;
        let peak = (0..3)
            .map(|k| self.colour[k] + (1.0 - self.colour[k]) * self.saturation)
            .fold(0.0f32, f32::max);
        self.led_gain = self.led_gain.min(0.7 / peak.max(1e-3));
        self.glow_gain = self.glow_gain.min(0.2);
    }

    /// Draws the ring onto the canvas; `rng` draws each LED's brightness within the spread.
    pub fn draw(&self, cv: &mut Canvas, rng: &mut ChaCha8Rng) {
        let mut m = Mask::new(cv.w, cv.h);
        let (t0, t1) = self.arc;
        match self.look {
            Look::Line { half_width } => {
                // Segments of ≤ 1.5 px along the major axis: chord error a·Δt²/8 ≪ 0.01 px.
                let n = (((t1 - t0) * self.a.max(self.b) / 1.5).ceil() as usize).max(16);
                let pts: Vec<[f64; 2]> = (0..=n)
                    .map(|i| self.point(t0 + (t1 - t0) * i as f64 / n as f64))
                    .collect();
                m.stroke(&pts, half_width, 1.0);
            }
            Look::Beads {
                count,
                radius,
                phase,
            } => {
                for i in 0..count {
                    let level = 1.0 - rng.gen_range(0.0..=self.bead_spread);
                    let t = phase + TAU * i as f64 / count as f64;
                    // Into the arc's range [t0, t0 + 2π) before the visibility test.
                    let tt = t0 + (t - t0).rem_euclid(TAU);
                    if tt <= t1 {
                        m.disc(self.point(tt), radius, level);
                    }
                }
            }
        }
        let white = [1.0f32; 3];
        let mut core = [0.0f32; 3];
        let mut glow = [0.0f32; 3];
        for k in 0..3 {
            core[k] =
                (self.colour[k] + (white[k] - self.colour[k]) * self.saturation) * self.led_gain;
            glow[k] = self.colour[k] * self.glow_gain;
        }
        let g = m.blurred(self.glow_sigma);
        m.composite_light(cv, core, Some((&g, glow)));
    }
}
