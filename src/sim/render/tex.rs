//! Cheap procedural texture helpers: integer hashes, value noise, anti-aliased stripes.
//!
//! Everything here is pure arithmetic on `f32` so the background can be evaluated per pixel within
//! the frame budget (no trig, no allocation).

pub(crate) type C3 = [f32; 3];

/// A well-mixed 32-bit hash of two lattice coordinates and a salt.
#[inline]
pub(crate) fn hash_u32(x: i32, y: i32, salt: u32) -> u32 {
    let mut h = (x as u32).wrapping_mul(0x8da6_b343)
        ^ (y as u32).wrapping_mul(0xd816_3841)
        ^ salt.wrapping_mul(0xcb1a_b31f);
    h ^= h >> 15;
    h = h.wrapping_mul(0x2c1b_3c6d);
    h ^= h >> 12;
    h = h.wrapping_mul(0x297a_2d39);
    h ^= h >> 15;
    h
}

/// Hash mapped to [0, 1).
#[inline]
pub(crate) fn hash01(x: i32, y: i32, salt: u32) -> f32 {
    (hash_u32(x, y, salt) >> 8) as f32 * (1.0 / 16_777_216.0)
}

/// Floor without a libm call (the baseline x86-64 target has no SSE4.1 `roundps`); exact for
/// |x| < 2³¹.
#[inline]
pub(crate) fn ffloor(x: f32) -> f32 {
    let t = x as i32 as f32;
    if t > x {
        t - 1.0
    } else {
        t
    }
}

/// Value noise in [0, 1) with smooth interpolation between lattice points.
#[inline]
pub(crate) fn vnoise(x: f32, y: f32, salt: u32) -> f32 {
    let xf = ffloor(x);
    let yf = ffloor(y);
    let (xi, yi) = (xf as i32, yf as i32);
    let fx = x - xf;
    let fy = y - yf;
    let sx = fx * fx * (3.0 - 2.0 * fx);
    let sy = fy * fy * (3.0 - 2.0 * fy);
    let a = hash01(xi, yi, salt);
    let b = hash01(xi + 1, yi, salt);
    let c = hash01(xi, yi + 1, salt);
    let d = hash01(xi + 1, yi + 1, salt);
    let top = a + (b - a) * sx;
    let bot = c + (d - c) * sx;
    top + (bot - top) * sy
}

/// Two octaves of value noise, in [0, 1).
#[inline]
pub(crate) fn fbm2(x: f32, y: f32, salt: u32) -> f32 {
    0.65 * vnoise(x, y, salt) + 0.35 * vnoise(x * 2.7 + 11.3, y * 2.7 - 5.1, salt ^ 0x5bd1)
}

/// Fine grain: a hash of the coordinate quantised at `cell` metres, centred on zero, in [−0.5, 0.5).
/// Aliases when a cell is smaller than a pixel, which reads as sensor-like texture, not as a pattern.
#[inline]
pub(crate) fn grain(x: f32, y: f32, cell: f32, salt: u32) -> f32 {
    hash01(ffloor(x / cell) as i32, ffloor(y / cell) as i32, salt) - 0.5
}

/// Coverage in [0, 1] of periodic lines of width `lw` every `period` (lines centred on multiples
/// of `period`) seen through a pixel of footprint `fp` (metres per pixel): a box filter, so thin
/// far lines fade to their mean coverage instead of flickering.
#[inline]
pub(crate) fn line_cov(s: f32, period: f32, lw: f32, fp: f32) -> f32 {
    if fp >= period * 0.5 {
        return (lw / period).min(1.0);
    }
    let q = s / period;
    let dist = (q - ffloor(q + 0.5)).abs() * period;
    let lo = (dist - fp * 0.5).max(-lw * 0.5);
    let hi = (dist + fp * 0.5).min(lw * 0.5);
    ((hi - lo) / fp).clamp(0.0, 1.0)
}

/// Inside an axis-aligned rectangle.
#[inline]
pub(crate) fn in_rect(a: f32, b: f32, a0: f32, a1: f32, b0: f32, b1: f32) -> bool {
    a >= a0 && a <= a1 && b >= b0 && b <= b1
}

#[inline]
pub(crate) fn mix(a: C3, b: C3, t: f32) -> C3 {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

#[inline]
pub(crate) fn mul(a: C3, k: f32) -> C3 {
    [a[0] * k, a[1] * k, a[2] * k]
}

#[inline]
pub(crate) fn add(a: C3, b: C3) -> C3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

/// e^x for x ≤ 88 to about 2·10⁻⁷·(1 + |x|) relative (a libm call per pixel costs as much as the rest of
/// the shading): 2^k by the exponent bits times e^r, |r| ≤ ln2/2, by its Taylor series to r⁶.
/// Results below ~10⁻³⁸ are returned as that (never denormal).
#[inline]
pub(crate) fn fast_exp(x: f32) -> f32 {
    let t = (x * std::f32::consts::LOG2_E).clamp(-126.0, 127.0);
    let k = ffloor(t + 0.5);
    let r = (t - k) * std::f32::consts::LN_2;
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
    p * f32::from_bits(((k as i32 + 127) as u32) << 23)
}

/// Rounds to nearest and saturates to a byte. Adding 2²³ leaves the rounded integer in the low
/// mantissa bits, which, unlike a saturating float-to-int cast, compiles to vector code.
#[inline(always)]
pub(crate) fn to_u8(x: f32) -> u8 {
    (x.clamp(0.0, 255.0) + 8_388_608.0).to_bits() as u8
}

/// A fast atan2 (error below 0.005 rad): texture lookups by azimuth only, never geometry.
#[inline]
pub(crate) fn fast_atan2(y: f32, x: f32) -> f32 {
    use std::f32::consts::{FRAC_PI_2, PI};
    let ax = x.abs();
    let ay = y.abs();
    let (mn, mx) = if ax > ay { (ay, ax) } else { (ax, ay) };
    if mx == 0.0 {
        return 0.0;
    }
    let a = mn / mx;
    let s = a * a;
    let mut r = ((-0.046_496_475 * s + 0.159_314_22) * s - 0.327_622_77) * s * a + a;
    if ay > ax {
        r = FRAC_PI_2 - r;
    }
    if x < 0.0 {
        r = PI - r;
    }
    if y < 0.0 {
        -r
    } else {
        r
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_atan2_is_close_to_std() {
        for i in 0..720 {
            let a = (i as f32 - 360.0).to_radians() * 0.499;
            let (s, c) = a.sin_cos();
            for r in [0.3f32, 7.0] {
                let e = (fast_atan2(s * r, c * r) - s.atan2(c)).abs();
                assert!(e < 0.005, "angle {a}: error {e}");
            }
        }
    }

    #[test]
    fn fast_exp_is_close_to_std() {
        for i in 0..=20_000 {
            let x = -80.0 + i as f32 * (80.0 + 5.0) / 20_000.0;
            let (got, want) = (fast_exp(x), x.exp());
            assert!(
                ((got - want) / want).abs() < 2e-7 * (1.0 + x.abs()),
                "exp({x}) = {want}, fast_exp gives {got}"
            );
        }
    }

    #[test]
    fn line_coverage_averages_to_duty_cycle() {
        // Averaged over a period the box-filtered coverage equals lw/period, whatever the footprint.
        for fp in [0.001f32, 0.01, 0.04] {
            let n = 4000;
            let mean: f32 = (0..n)
                .map(|i| line_cov(i as f32 / n as f32 * 0.15, 0.15, 0.012, fp))
                .sum::<f32>()
                / n as f32;
            assert!((mean - 0.08).abs() < 0.01, "fp {fp}: mean {mean}");
        }
    }
}
