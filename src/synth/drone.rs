//! What [`Variant::Field`](super::ring::Variant::Field) adds around the ring, from the
//! failures on third-party renders (issue 21): the drone that carries it (body, arms, legs and
//! skids, some in front of the ring), its red and green navigation lights, an unlit ring of
//! white beads, and green lamps that are not a ring. In a picture without the ring these are the
//! hard negatives; beside a lit ring they are distractors.

use std::f64::consts::{PI, TAU};

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::canvas::{Canvas, Mask, Rgb};
use super::ring::{Look, Ring};

/// Where a drone stands in the picture: its ring's centre and size (the ring itself may be
/// drawn or not).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Frame {
    pub c: [f64; 2],
    pub a: f64,
    pub b: f64,
    pub phi: f64,
}

impl Frame {
    pub fn of(r: &Ring) -> Frame {
        Frame {
            c: [r.u, r.v],
            a: r.a,
            b: r.b,
            phi: r.phi,
        }
    }

    /// A point of the ring's plane at radius `rho` (in units of a) and angle `t`, projected as
    /// the ring is.
    fn at(&self, rho: f64, t: f64) -> [f64; 2] {
        let (s, c) = self.phi.sin_cos();
        let (x, y) = (rho * self.a * t.cos(), rho * self.b * t.sin());
        [self.c[0] + c * x - s * y, self.c[1] + s * x + c * y]
    }
}

fn dark_grey(rng: &mut ChaCha8Rng) -> Rgb {
    let l = rng.gen_range(0.02f32..0.25);
    let t = rng.gen_range(-0.02f32..0.02);
    [l + t, l, l - t]
}

/// The drone's body, arms and motors behind the ring (it hangs under the drone, nearer the
/// camera below it); returns the arm tips, where navigation lights sit.
pub(crate) fn body(rng: &mut ChaCha8Rng, cv: &mut Canvas, f: &Frame) -> Vec<[f64; 2]> {
    let col = if rng.gen_bool(0.8) {
        dark_grey(rng)
    } else {
        let l = rng.gen_range(0.5f32..0.9);
        [l, l, l]
    };
    // Seen from below and off-axis, the body sits up from the ring's centre.
    let up = [
        rng.gen_range(-0.3..0.3) * f.a,
        -rng.gen_range(0.0..0.6) * (f.a - f.b),
    ];
    let c = [f.c[0] + up[0], f.c[1] + up[1]];
    let r = rng.gen_range(0.25..0.6) * f.a;
    cv.fill_ellipse(c, r, r * rng.gen_range(0.5..1.0), f.phi, col, 1.0, 0.0);
    let arm = rng.gen_range(0.9..1.7);
    let hw = (rng.gen_range(0.03..0.08) * f.a).max(0.5);
    let t0 = rng.gen_range(0.0..TAU);
    let mut tips = Vec::with_capacity(4);
    for i in 0..4 {
        let t = t0 + i as f64 * PI / 2.0;
        let e = f.at(arm, t);
        let tip = [e[0] + up[0], e[1] + up[1]];
        cv.stroke(&[c, tip], hw, col, 1.0);
        cv.fill_ellipse(tip, 2.5 * hw, 2.0 * hw, 0.0, col, 1.0, 0.0);
        // A blurred propeller disc, faint.
        if rng.gen_bool(0.5) {
            let pr = rng.gen_range(0.3..0.6) * f.a;
            cv.fill_ellipse(
                tip,
                pr,
                pr * f.b / f.a.max(1e-6),
                f.phi,
                col,
                0.25,
                pr * 0.3,
            );
        }
        tips.push(tip);
    }
    tips
}

/// Legs from the ring's rim downwards and the skids joining their feet, in front of the ring.
pub(crate) fn legs(rng: &mut ChaCha8Rng, cv: &mut Canvas, f: &Frame) {
    let col = dark_grey(rng);
    let hw = (rng.gen_range(0.02..0.06) * f.a).max(0.5);
    let drop = rng.gen_range(0.4..1.2) * f.a;
    let splay = rng.gen_range(0.0..0.4) * f.a;
    let t0 = rng.gen_range(0.0..TAU);
    let n = if rng.gen_bool(0.5) { 2 } else { 4 };
    let mut feet = Vec::with_capacity(n);
    for i in 0..n {
        let t = t0 + TAU * i as f64 / n as f64;
        let top = f.at(rng.gen_range(0.3..0.9), t);
        let out = (top[0] - f.c[0]).signum();
        let foot = [top[0] + out * splay, top[1] + drop];
        cv.stroke(&[top, foot], hw, col, 1.0);
        feet.push(foot);
    }
    if rng.gen_bool(0.6) {
        // Skids: a bar under each pair of feet, a little longer than their spacing.
        for pair in feet.chunks(2) {
            if let [p, q] = pair {
                let d = [q[0] - p[0], q[1] - p[1]];
                let ext = rng.gen_range(0.1..0.4);
                let a = [p[0] - ext * d[0], p[1] - ext * d[1]];
                let b = [q[0] + ext * d[0], q[1] + ext * d[1]];
                cv.stroke(&[a, b], 1.3 * hw, col, 1.0);
            }
        }
    }
}

/// A light of `col`: a disc of radius `r` with a glow, `gain` > 1 clipping to white.
fn lamp(rng: &mut ChaCha8Rng, cv: &mut Canvas, c: [f64; 2], r: f64, col: Rgb, k: f64) {
    let mut m = Mask::new(cv.w, cv.h);
    m.disc(c, r.max(0.4), 1.0);
    let gain = rng.gen_range(0.8f32..3.0);
    let white = rng.gen_range(0.0f32..0.6);
    let core = [
        (col[0] + (1.0 - col[0]) * white) * gain,
        (col[1] + (1.0 - col[1]) * white) * gain,
        (col[2] + (1.0 - col[2]) * white) * gain,
    ];
    let g = m.blurred(rng.gen_range(0.5..4.0) * k + r);
    let glow_gain = rng.gen_range(0.3f32..1.5);
    m.composite_light(
        cv,
        core,
        Some((
            &g,
            [col[0] * glow_gain, col[1] * glow_gain, col[2] * glow_gain],
        )),
    );
}

/// Red and green navigation lights at the arm tips (one colour per side), sometimes a white
/// one at the tail.
pub(crate) fn nav_lights(rng: &mut ChaCha8Rng, cv: &mut Canvas, tips: &[[f64; 2]], k: f64) {
    let r = rng.gen_range(0.5..2.5) * k;
    let red = [1.0, rng.gen_range(0.0f32..0.2), rng.gen_range(0.0f32..0.15)];
    let green = [rng.gen_range(0.0f32..0.3), 1.0, rng.gen_range(0.1f32..0.6)];
    for (i, &t) in tips.iter().enumerate() {
        let col = if i < tips.len() / 2 { red } else { green };
        lamp(rng, cv, t, r, col, k);
    }
}

/// An unlit ring: the beads as white or grey objects on a dark hoop, no light of their own.
pub(crate) fn unlit_ring(rng: &mut ChaCha8Rng, cv: &mut Canvas, r: &Ring) {
    let hoop = dark_grey(rng);
    let pts: Vec<[f64; 2]> = (0..=96).map(|i| r.point(TAU * i as f64 / 96.0)).collect();
    let hw = (0.02 * r.a).max(0.6);
    cv.stroke(&pts, hw, hoop, rng.gen_range(0.6..1.0));
    let count = match r.look {
        Look::Beads { count, .. } => count,
        Look::Line { .. } => rng.gen_range(20..=72),
    };
    let radius = (2.0 * hw).min(0.45 * TAU * r.a / count as f64).max(0.5);
    let l = rng.gen_range(0.55f32..1.0);
    let tint = rng.gen_range(0.0f32..0.1);
    let bead = [l - tint, l, l - tint];
    let mut m = Mask::new(cv.w, cv.h);
    let phase = rng.gen_range(0.0..TAU);
    for i in 0..count {
        m.disc(r.point(phase + TAU * i as f64 / count as f64), radius, 1.0);
    }
    m.composite_over(cv, bead, rng.gen_range(0.7..1.0));
}

/// 2–10 green lamps that are not a ring: scattered, or in a row (a strip, a runway edge).
pub(crate) fn green_lamps(rng: &mut ChaCha8Rng, cv: &mut Canvas, k: f64) {
    let s = cv.w as f64;
    let n = rng.gen_range(2..=10);
    let r = rng.gen_range(0.5..3.0) * k;
    let g = rng.gen_range(0.6f32..1.0);
    let col = [rng.gen_range(0.0..0.5 * g), g, rng.gen_range(0.0..0.6 * g)];
    let row = rng.gen_bool(0.4);
    let start = [rng.gen_range(0.0..s), rng.gen_range(0.0..s)];
    let step = rng.gen_range(4.0..30.0) * k;
    let ang: f64 = rng.gen_range(0.0..PI);
    for i in 0..n {
        let c = if row {
            [
                start[0] + i as f64 * step * ang.cos(),
                start[1] + i as f64 * step * ang.sin(),
            ]
        } else {
            [rng.gen_range(0.0..s), rng.gen_range(0.0..s)]
        };
        lamp(rng, cv, c, r, col, k);
    }
}
