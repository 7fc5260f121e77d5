//! Sub-pixel refinement of a detected ellipse on the LED pixels (ours, beyond the paper).
//!
//! Range error is size error, σρ/ρ = σa/a (Eq. (4)), and a CNN regressing from a 128-px input is
//! limited to about a pixel of the 448-px ROI. The LEDs themselves are sharp at full resolution:
//! along the normal of the predicted ellipse at many angles, the intensity-weighted centroid of the
//! LED channel's profile is a sub-pixel point on the ring's centre line. A direct least-squares
//! fit to those points gives the refined ellipse, kept only where it agrees with the prediction.

use super::cnn::LedColour;
use super::ellipse_fit::{fit_ellipse_direct, residual_px};
use crate::types::{Ellipse, RgbImage};
use serde::{Deserialize, Serialize};

/// Tunables of the refinement.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RefineParams {
    /// Angles sampled around the ellipse.
    pub samples: usize,
    /// Where those give too few points, the angles of a second try (0: none): by day a ring's
    /// beads are separate dots on a dark hoop, each under one or two of 90 angles, and a
    /// finer sweep puts several points on every bead (the support asked stays
    /// `min_support · samples` points).
    pub bead_samples: usize,
    /// Half-length of each normal profile: max(this, band_fraction·a) pixels.
    pub band_px: f64,
    pub band_fraction: f64,
    /// The first pass looks max(band_px, capture_fraction·a) either side of the CNN's ellipse
    /// (inwards at most 0.8·b, so a flat ellipse's profiles do not reach its other side): the
    /// CNN's ellipse is off by several pixels, the later passes by a fraction of one.
    pub capture_fraction: f64,
    /// A profile counts when its peak stands this many levels above its own floor.
    pub min_prominence: f64,
    /// At least this fraction of the angles must give a point.
    pub min_support: f64,
    /// Refined and predicted must agree within max(this, agree_fraction·a) pixels on centre, a, b.
    pub agree_px: f64,
    pub agree_fraction: f64,
    /// RMS residual of the refined fit must stay below this.
    pub max_residual_px: f64,
}

impl Default for RefineParams {
    fn default() -> Self {
        RefineParams {
            samples: 90,
            bead_samples: 360,
            band_px: 5.0,
            band_fraction: 0.12,
            capture_fraction: 0.3,
            min_prominence: 30.0,
            min_support: 0.35,
            agree_px: 3.0,
            agree_fraction: 0.25,
            max_residual_px: 1.5,
        }
    }
}

pub(crate) fn channel_index(c: LedColour) -> usize {
    match c {
        LedColour::Green => 1,
        LedColour::Red => 0,
        LedColour::Blue => 2,
    }
}

/// Bilinear sample of one channel at continuous pixel coordinates (pixel centres at +½).
fn sample(img: &RgbImage, ch: usize, x: f64, y: f64) -> Option<f64> {
    let (w, h) = img.dimensions();
    let fx = x - 0.5;
    let fy = y - 0.5;
    if fx < 0.0 || fy < 0.0 || fx >= (w - 1) as f64 || fy >= (h - 1) as f64 {
        return None;
    }
    let (x0, y0) = (fx.floor() as u32, fy.floor() as u32);
    let (kx, ky) = (fx - x0 as f64, fy - y0 as f64);
    let p = |xx: u32, yy: u32| level_of(img.get_pixel(xx, yy).0, ch);
    Some(
        (1.0 - ky) * ((1.0 - kx) * p(x0, y0) + kx * p(x0 + 1, y0))
            + ky * ((1.0 - kx) * p(x0, y0 + 1) + kx * p(x0 + 1, y0 + 1)),
    )
}

/// How strongly one pixel shows an LED of channel `ch`: the LED's own channel, less the brighter
/// of the others: saturated white cores and a white wall both score low on the excess, so use the
/// channel itself but damp greys.
fn level_of(px: [u8; 3], ch: usize) -> f64 {
    let other = px[(ch + 1) % 3].max(px[(ch + 2) % 3]);
    led_level4(px[ch] as i32, other as i32) as f64 / 4.0
}

/// Four times [`level_of`], of a pixel whose LED channel is `own` and whose brighter other channel
/// is `other`: own − ½·max(other − own, 0) − ¼·min(other, own), exact in integers.
pub(crate) fn led_level4(own: i32, other: i32) -> i32 {
    4 * own - 2 * (other - own).max(0) - other.min(own)
}

/// The point of `e` at parametric angle `t` and the unit normal there: (cos t / a, sin t / b)
/// rotated by φ (`b` at least 0.5 px, so a flat ellipse keeps a normal).
fn point_and_normal(e: &Ellipse, t: f64) -> ([f64; 2], [f64; 2]) {
    let (sp, cp) = e.phi.sin_cos();
    let b = e.b.max(0.5);
    let (st, ct) = t.sin_cos();
    let (lx, ly) = (e.a * ct, b * st);
    let (nlx, nly) = (ct / e.a, st / b);
    let nn = (nlx * nlx + nly * nly).sqrt();
    (
        [e.u + cp * lx - sp * ly, e.v + sp * lx + cp * ly],
        [(cp * nlx - sp * nly) / nn, (sp * nlx + cp * nly) / nn],
    )
}

/// How the profiles of one pass are taken: at `samples` angles, each running from `inner`
/// pixels inside the ellipse to `outer` outside in steps of `step` px; `ridge` asks for a peak
/// that falls on both of its sides.
#[derive(Debug, Clone, Copy)]
struct Sweep {
    samples: usize,
    inner: f64,
    outer: f64,
    step: f64,
    ridge: bool,
}

/// The centre-line points of the ring near `e`, one per angle of `sweep` where the LEDs show.
fn ridge_points_in(
    img: &RgbImage,
    e: &Ellipse,
    colour: LedColour,
    p: &RefineParams,
    sweep: Sweep,
) -> Vec<[f64; 2]> {
    let Sweep {
        samples,
        inner,
        outer,
        step,
        ridge,
    } = sweep;
    let ch = channel_index(colour);
    let n_steps = ((inner + outer) / step).round() as usize + 1;
    let mut points = Vec::with_capacity(samples);
    let mut prof = vec![0.0; n_steps];
    for k in 0..samples {
        let t = std::f64::consts::TAU * k as f64 / samples as f64;
        let ([px, py], [nx, ny]) = point_and_normal(e, t);
        let mut ok = true;
        for (i, v) in prof.iter_mut().enumerate() {
            let s = -inner + i as f64 * step;
            match sample(img, ch, px + s * nx, py + s * ny) {
                Some(x) => *v = x,
                None => {
                    ok = false;
                    break;
                }
            }
        }
        if !ok {
            continue;
        }
        // With `ridge`, a ridge and not an edge: the peak must also stand above the profile on
        // its lower side, by a quarter of its prominence. In sunlight a bright sky beside the
        // drone's dark body is a step as tall as an LED's glow, and the LEDs it hides would
        // otherwise put their points on that step. Without (the first pass, from a coarse
        // guess), a line beyond the profile's end still shows as a peak there and pulls the
        // next pass towards it.
        let (ipeak, peak) =
            prof.iter()
                .cloned()
                .enumerate()
                .fold(
                    (0, f64::NEG_INFINITY),
                    |m, (i, v)| if v > m.1 { (i, v) } else { m },
                );
        let low = |s: &[f64]| s.iter().cloned().fold(f64::INFINITY, f64::min);
        let (before, after) = (low(&prof[..=ipeak]), low(&prof[ipeak..]));
        let floor = before.min(after);
        let base = if ridge { before.max(after) } else { floor };
        if peak - floor < p.min_prominence || peak - base < RIDGE_DROP * (peak - floor) {
            continue;
        }
        // Centroid of the run around the peak above half its prominence: the line's centre.
        let thr = base + 0.5 * (peak - base);
        let first = prof[..ipeak]
            .iter()
            .rposition(|&v| v <= thr)
            .map_or(0, |i| i + 1);
        let last = prof[ipeak..]
            .iter()
            .position(|&v| v <= thr)
            .map_or(prof.len(), |i| ipeak + i);
        let (mut sw, mut ss) = (0.0, 0.0);
        for (i, &v) in prof.iter().enumerate().take(last).skip(first) {
            let w = v - thr;
            sw += w;
            ss += w * (-inner + i as f64 * step);
        }
        if sw > 0.0 {
            let s = ss / sw;
            points.push([px + s * nx, py + s * ny]);
        }
    }
    points
}

/// A ridge point shows the LED colour when, within this many px of it (or 6 % of a, up to
/// 12 px), the LED channel's excess over both others peaks this many levels above its median
/// there (a median below 0, another colour's glow, counts as 0): green glow stands out of a dark
/// scene and of green foliage alike, white beads of neither. 12 levels: the dimmest LED colours
/// `ptzloc synth` draws leave an excess of about 15 (20 refused some of its rings).
const COLOUR_REACH_PX: f64 = 3.0;
const COLOUR_EXCESS: i16 = 12;
/// The share of ridge points that must show the LED colour: a clipped white core still has a
/// green glow beside it, while a ring of white beads, a pink one's white core or a white line
/// has none.
const MIN_COLOURED: f64 = 0.5;

/// Whether at least [`MIN_COLOURED`] of `pts` show the LED colour near them.
fn coloured(img: &RgbImage, pts: &[[f64; 2]], ch: usize, a: f64) -> bool {
    if pts.is_empty() {
        return false;
    }
    let (w, h) = (img.width() as i64, img.height() as i64);
    let r = COLOUR_REACH_PX.max(0.06 * a).min(12.0).round() as i64;
    let mut window: Vec<i16> = Vec::with_capacity(((2 * r + 1) * (2 * r + 1)) as usize);
    let mut shows = |q: &[f64; 2]| {
        let (cx, cy) = (q[0].floor() as i64, q[1].floor() as i64);
        window.clear();
        for y in (cy - r).max(0)..=(cy + r).min(h - 1) {
            for x in (cx - r).max(0)..=(cx + r).min(w - 1) {
                let px = img.get_pixel(x as u32, y as u32).0;
                let other = (0..3)
                    .filter(|&i| i != ch)
                    .map(|i| px[i] as i16)
                    .max()
                    .unwrap_or(0);
                window.push(px[ch] as i16 - other);
            }
        }
        if window.is_empty() {
            return false;
        }
        let mid = window.len() / 2;
        let median = (*window.select_nth_unstable(mid).1).max(0);
        let peak = window.iter().copied().max().unwrap_or(median);
        peak - median >= COLOUR_EXCESS
    };
    let n = pts.iter().filter(|q| shows(q)).count();
    n as f64 >= MIN_COLOURED * pts.len() as f64
}

/// The sectors of equal angle (about the ellipse's centre, in its own frame) of the ring, and
/// how many of them the bead sweep's points must reach: a ring of 24 beads or more puts one in
/// every sector, legs or the body hide a few.
const SECTORS: usize = 16;
const MIN_SECTORS: usize = 12;

/// Whether `pts` reach at least [`MIN_SECTORS`] of the [`SECTORS`] sectors of `e`.
fn around(e: &Ellipse, pts: &[[f64; 2]]) -> bool {
    sectors_reached(e, pts) >= MIN_SECTORS
}

/// How many of the [`SECTORS`] sectors of `e` the points `pts` reach.
pub(crate) fn sectors_reached(e: &Ellipse, pts: &[[f64; 2]]) -> usize {
    let mut hit = [false; SECTORS];
    for t in parametric_angles(e, pts) {
        let t = t.rem_euclid(std::f64::consts::TAU);
        let k = ((t / std::f64::consts::TAU * SECTORS as f64) as usize).min(SECTORS - 1);
        hit[k] = true;
    }
    hit.iter().filter(|&&h| h).count()
}

/// The angle of each of `pts` about the centre of `e` in its own frame scaled to a circle
/// (the parametric angle of a point on it), in (−π, π].
pub(crate) fn parametric_angles<'a>(
    e: &'a Ellipse,
    pts: &'a [[f64; 2]],
) -> impl Iterator<Item = f64> + 'a {
    let (sp, cp) = e.phi.sin_cos();
    pts.iter().map(move |q| {
        let (dx, dy) = (q[0] - e.u, q[1] - e.v);
        let (x, y) = (
            (cp * dx + sp * dy) / e.a,
            (-sp * dx + cp * dy) / e.b.max(0.5),
        );
        y.atan2(x)
    })
}

/// The beads the bead sweep's ellipse must show along it, each a peak between two dips.
const MIN_BEADS: usize = 10;
/// Angles at which [`beads_along`] reads the ellipse.
const BEAD_READS: usize = 720;

/// Whether the LED channel along `e` (the best of 3 reads across it, 1 px apart) rises and falls
/// at least [`MIN_BEADS`] times: above 60 % of its 10–90 % range, then back below 30 %, with that
/// range at least `min_range` levels. Separate beads do; a continuous glow or a
/// lit panel's edge does not.
fn beads_along(img: &RgbImage, e: &Ellipse, ch: usize, min_range: f64) -> bool {
    let mut v: Vec<f64> = Vec::with_capacity(BEAD_READS);
    for k in 0..BEAD_READS {
        let t = std::f64::consts::TAU * k as f64 / BEAD_READS as f64;
        let ([px, py], [nx, ny]) = point_and_normal(e, t);
        let best = [-1.0, 0.0, 1.0]
            .iter()
            .filter_map(|s| sample(img, ch, px + s * nx, py + s * ny))
            .fold(f64::NEG_INFINITY, f64::max);
        if best.is_finite() {
            v.push(best);
        }
    }
    if v.len() < BEAD_READS / 2 {
        return false;
    }
    let mut sorted = v.clone();
    sorted.sort_by(f64::total_cmp);
    let (p10, p90) = (sorted[sorted.len() / 10], sorted[sorted.len() * 9 / 10]);
    let range = p90 - p10;
    if range < min_range {
        return false;
    }
    let (hi, lo) = (p10 + 0.6 * range, p10 + 0.3 * range);
    // Start below, where the ring dips, so that a bead across angle 0 counts once.
    let start = v.iter().position(|&x| x < lo).unwrap_or(0);
    let (mut up, mut peaks) = (false, 0);
    for &x in v[start..].iter().chain(&v[..start]) {
        if !up && x > hi {
            up = true;
            peaks += 1;
        } else if up && x < lo {
            up = false;
        }
    }
    peaks >= MIN_BEADS
}

/// Whether the LED channel along `e` shows separate beads ([`beads_along`] with the bead
/// sweep's range).
pub(crate) fn shows_beads(
    img: &RgbImage,
    e: &Ellipse,
    colour: LedColour,
    p: &RefineParams,
) -> bool {
    beads_along(img, e, channel_index(colour), 0.5 * p.min_prominence)
}

/// How far, as a fraction of its prominence, a profile's peak must stand above its lower side.
const RIDGE_DROP: f64 = 0.25;

/// A direct fit that drops points beyond max(1 px, 2.5 × the median distance) and fits again,
/// up to three times; returns the fit and the points it kept.
fn trimmed_fit(pts: &[[f64; 2]]) -> Option<(Ellipse, Vec<[f64; 2]>)> {
    let mut keep = pts.to_vec();
    let mut fit = fit_ellipse_direct(&keep)?;
    for _ in 0..3 {
        let d: Vec<f64> = keep
            .iter()
            .map(|q| residual_px(&fit, std::slice::from_ref(q)))
            .collect();
        let mut sorted = d.clone();
        sorted.sort_by(f64::total_cmp);
        let thr = (2.5 * sorted[sorted.len() / 2]).max(1.0);
        let next: Vec<[f64; 2]> = keep
            .iter()
            .zip(&d)
            .filter(|(_, &x)| x <= thr)
            .map(|(q, _)| *q)
            .collect();
        if next.len() == keep.len() || next.len() < 6 {
            break;
        }
        keep = next;
        fit = fit_ellipse_direct(&keep)?;
    }
    Some((fit, keep))
}

/// The refined ellipse, or `None` when the LEDs do not support one that agrees with `e`.
pub fn refine_ellipse(
    img: &RgbImage,
    e: &Ellipse,
    colour: LedColour,
    p: &RefineParams,
) -> Option<Ellipse> {
    if !(e.a.is_finite() && e.a > 2.0) {
        return None;
    }
    refine_with(img, e, colour, p, p.samples).or_else(|| {
        if p.bead_samples > p.samples {
            refine_with(img, e, colour, p, p.bead_samples)
        } else {
            None
        }
    })
}

/// [`refine_ellipse`] with profiles at `samples` angles.
fn refine_with(
    img: &RgbImage,
    e: &Ellipse,
    colour: LedColour,
    p: &RefineParams,
    samples: usize,
) -> Option<Ellipse> {
    // A wide first pass around the CNN's ellipse, then two narrow ones around the last fit; each
    // fit drops the points far from it (the drone's body, a leg's glint) and fits again. The
    // first pass asks for ridges, and where too few show (a guess so coarse that the line lies
    // beyond the profiles' ends) takes one-sided peaks instead.
    let supported = |pts: &[[f64; 2]]| {
        trimmed_fit(pts).filter(|(_, kept)| kept.len() as f64 >= p.min_support * p.samples as f64)
    };
    let half = |e: &Ellipse| p.band_px.max(p.band_fraction * e.a);
    let wide = p.band_px.max(p.capture_fraction * e.a);
    let inner = wide.min(0.8 * e.b).max(1.0);
    let sweep = |inner, outer, step, ridge| Sweep {
        samples,
        inner,
        outer,
        step,
        ridge,
    };
    // The bead sweep's wide pass in whole pixels and asking for ridges only: a bead is several
    // pixels across, the narrow passes place it, and it costs about what the first sweep does.
    let beads = samples > p.samples;
    let wide_step = if beads { 1.0 } else { 0.5 };
    let (mut cur, _) = supported(&ridge_points_in(
        img,
        e,
        colour,
        p,
        sweep(inner, wide, wide_step, true),
    ))
    .or_else(|| {
        if beads {
            return None;
        }
        supported(&ridge_points_in(
            img,
            e,
            colour,
            p,
            sweep(inner, wide, 0.5, false),
        ))
    })?;
    let mut support = Vec::new();
    for _ in 1..3 {
        let h = half(&cur);
        let (fit, kept) = supported(&ridge_points_in(
            img,
            &cur,
            colour,
            p,
            sweep(h, h, 0.5, true),
        ))?;
        if residual_px(&fit, &kept) > p.max_residual_px {
            return None;
        }
        cur = fit;
        support = kept;
    }
    let ch = channel_index(colour);
    if !coloured(img, &support, ch, cur.a) {
        return None;
    }
    // A finer sweep finds several points on every bright dot, so a few green lights in a row
    // would give it the support it asks for: the points must also reach around the ring, and
    // what it fitted must be beads (the edge of a lit green panel is a ridge too).
    if beads && !(around(&cur, &support) && shows_beads(img, &cur, colour, p)) {
        return None;
    }
    let tol = p.agree_px.max(p.agree_fraction * e.a);
    let dc = ((cur.u - e.u).powi(2) + (cur.v - e.v).powi(2)).sqrt();
    if dc > tol || (cur.a - e.a).abs() > tol || (cur.b - e.b).abs() > tol {
        return None;
    }
    Some(cur)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A ring of 56 glowing LED beads in channel `ch` (the others at 40 % of it) on a grey wall,
    /// drawn with known sub-pixel geometry.
    pub(crate) fn ring_in(e: &Ellipse, w: u32, ch: usize) -> RgbImage {
        beads_in(e, w, ch, 56, 1.6, 1.0)
    }

    /// `n` beads of Gaussian radius `sigma` px evenly around `e`, on the first `arc` of it (1:
    /// the whole ring), drawn as [`ring_in`] draws its 56.
    fn beads_in(e: &Ellipse, w: u32, ch: usize, n: usize, sigma: f64, arc: f64) -> RgbImage {
        let mut img = RgbImage::from_pixel(w, w, image::Rgb([40, 45, 50]));
        let (sp, cp) = e.phi.sin_cos();
        let beads: Vec<(f64, f64)> = (0..n)
            .map(|k| {
                let t = arc * std::f64::consts::TAU * k as f64 / n as f64;
                let (lx, ly) = (e.a * t.cos(), e.b * t.sin());
                (e.u + cp * lx - sp * ly, e.v + sp * lx + cp * ly)
            })
            .collect();
        for (x, y, px) in img.enumerate_pixels_mut() {
            let (fx, fy) = (x as f64 + 0.5, y as f64 + 0.5);
            let g: f64 = beads
                .iter()
                .map(|&(bx, by)| {
                    260.0 * (-((fx - bx).powi(2) + (fy - by).powi(2)) / (2.0 * sigma.powi(2))).exp()
                })
                .sum();
            for (i, v) in px.0.iter_mut().enumerate() {
                let k = if i == ch { 1.0 } else { 0.4 };
                *v = (*v as f64 + k * g).min(255.0) as u8;
            }
        }
        img
    }

    /// A green ring.
    fn ring(e: &Ellipse, w: u32) -> RgbImage {
        ring_in(e, w, 1)
    }

    /// Refines `guess` on a drawn `truth`: centre and b within 0.3 px, a within `a_tol` px.
    fn assert_refines_to(truth: Ellipse, guess: Ellipse, a_tol: f64) {
        assert_refines_in(&ring(&truth, 448), truth, guess, a_tol, 0.3);
    }

    /// Refines `guess` on `img`: centre and b within `tol` px of `truth`, a within `a_tol` px.
    fn assert_refines_in(img: &RgbImage, truth: Ellipse, guess: Ellipse, a_tol: f64, tol: f64) {
        let r = refine_ellipse(img, &guess, LedColour::Green, &RefineParams::default())
            .expect("refined");
        assert!(
            (r.u - truth.u).abs() < tol && (r.v - truth.v).abs() < tol,
            "{r:?}"
        );
        assert!(
            (r.a - truth.a).abs() < a_tol && (r.b - truth.b).abs() < tol,
            "{r:?}"
        );
    }

    /// A ring of white beads (unlit, in daylight), also in front of green foliage, gives ridges
    /// as sharp as LEDs but no green beside them: not confirmed. The same ring with its cores
    /// clipped white and a green glow around them is (centre within 0.3 px).
    #[test]
    fn refinement_asks_for_the_led_colour_beside_the_ridge() {
        let truth = Ellipse::normalised(224.0, 230.0, 90.0, 60.0, 0.5);
        let guess = Ellipse::normalised(228.0, 226.0, 96.0, 57.0, 0.45);
        let p = RefineParams::default();
        let green = ring(&truth, 448);
        let mut white = green.clone();
        for px in white.pixels_mut() {
            let m = *px.0.iter().max().expect("3 channels");
            px.0 = [m, m, m];
        }
        assert!(refine_ellipse(&white, &guess, LedColour::Green, &p).is_none());
        let mut foliage = white.clone();
        for px in foliage.pixels_mut() {
            px.0[1] = px.0[1].max(140);
        }
        assert!(refine_ellipse(&foliage, &guess, LedColour::Green, &p).is_none());
        let mut clipped = green.clone();
        for px in clipped.pixels_mut() {
            if px.0[1] >= 200 {
                px.0 = [255, 255, 255];
            }
        }
        let r = refine_ellipse(&clipped, &guess, LedColour::Green, &p).expect("clipped cores");
        assert!(
            (r.u - truth.u).abs() < 0.3 && (r.v - truth.v).abs() < 0.3,
            "{r:?}"
        );
        assert!(refine_ellipse(&green, &guess, LedColour::Green, &p).is_some());
    }

    #[test]
    fn refinement_recovers_the_ring_from_a_rough_guess() {
        assert_refines_to(
            Ellipse::normalised(220.3, 231.7, 95.4, 61.2, 0.3),
            Ellipse::normalised(221.8, 230.4, 97.0, 60.0, 0.25),
            0.3,
        );
    }

    /// Close up by day: 24 small beads on a ring of a = 120 px, 27 px apart or more, each under
    /// one or two of the 90 angles. The sweep at 90 angles finds too few points; the bead sweep
    /// refines the coarse guess to within 0.3 px on centre, a and b.
    #[test]
    fn separate_beads_are_refined_by_the_finer_sweep() {
        let truth = Ellipse::normalised(224.3, 230.6, 120.4, 88.2, 0.3);
        let img = beads_in(&truth, 448, 1, 24, 1.0, 1.0);
        let guess = Ellipse::normalised(230.0, 226.0, 128.0, 84.0, 0.25);
        let coarse = RefineParams {
            bead_samples: 0,
            ..RefineParams::default()
        };
        assert!(refine_ellipse(&img, &guess, LedColour::Green, &coarse).is_none());
        assert_refines_in(&img, truth, guess, 0.3, 0.3);
    }

    /// Sixteen green lights on a third of an ellipse give the bead sweep points enough, on 6 of
    /// its 16 sectors: refused, as a ring must reach around (a whole ring of the same lights is
    /// refined).
    #[test]
    fn the_bead_sweep_refuses_an_arc_of_lights() {
        let truth = Ellipse::normalised(224.3, 230.6, 120.4, 88.2, 0.3);
        let guess = Ellipse::normalised(230.0, 226.0, 128.0, 84.0, 0.25);
        let arc = beads_in(&truth, 448, 1, 16, 1.6, 1.0 / 3.0);
        assert!(refine_ellipse(&arc, &guess, LedColour::Green, &RefineParams::default()).is_none());
        let whole = beads_in(&truth, 448, 1, 48, 1.6, 1.0);
        assert_refines_in(&whole, truth, guess, 0.3, 0.3);
    }

    /// Along the true ellipse, 24 separate beads are counted as beads; 400 of them, which merge
    /// into one glowing line, and a blank wall are not.
    #[test]
    fn beads_along_counts_separate_beads_only() {
        let truth = Ellipse::normalised(224.3, 230.6, 120.4, 88.2, 0.3);
        let min_range = 0.5 * RefineParams::default().min_prominence;
        assert!(beads_along(
            &beads_in(&truth, 448, 1, 24, 1.0, 1.0),
            &truth,
            1,
            min_range
        ));
        let line = beads_in(&truth, 448, 1, 400, 1.6, 1.0);
        assert!(!beads_along(&line, &truth, 1, min_range));
        let blank = RgbImage::from_pixel(448, 448, image::Rgb([40, 45, 50]));
        assert!(!beads_along(&blank, &truth, 1, min_range));
    }

    #[test]
    fn refinement_refuses_without_leds() {
        let img = RgbImage::from_pixel(448, 448, image::Rgb([40, 45, 50]));
        let guess = Ellipse::normalised(220.0, 230.0, 90.0, 60.0, 0.0);
        assert!(refine_ellipse(&img, &guess, LedColour::Green, &RefineParams::default()).is_none());
    }

    #[test]
    fn refinement_refuses_a_ring_far_from_the_guess() {
        let truth = Ellipse::normalised(220.0, 230.0, 95.0, 60.0, 0.0);
        let img = ring(&truth, 448);
        // 35 px inside the ring: beyond the first pass's reach (0.3·a = 18 px) and the gate.
        let guess = Ellipse::normalised(220.0, 230.0, 60.0, 40.0, 0.0);
        assert!(refine_ellipse(&img, &guess, LedColour::Green, &RefineParams::default()).is_none());
    }

    /// Outdoors: a green ring against a bright sky, the drone's dark body hiding the middle of
    /// its lower arc and reaching below it. Where the LEDs are hidden, each profile runs from
    /// sky onto the body: a step as tall as the LEDs' prominence, which must not become a point
    /// (it pulled refined ellipses 7 px down and b 50 % wide in the simulator's outdoor square;
    /// here the refinement refused the ring before the ridge test).
    #[test]
    fn refinement_ignores_the_edge_of_a_dark_body_against_the_sky() {
        let truth = Ellipse::normalised(224.0, 200.0, 100.0, 35.0, 0.0);
        let mut img = ring(&truth, 448);
        for (x, y, px) in img.enumerate_pixels_mut() {
            let sky = [115.0, 125.0, 160.0];
            let bg = [40.0, 45.0, 50.0];
            for i in 0..3 {
                px.0[i] = (px.0[i] as f64 - bg[i] + sky[i]).clamp(0.0, 255.0) as u8;
            }
            if (164..284).contains(&x) && (150..244).contains(&y) {
                px.0 = [22, 22, 26];
            }
        }
        let guess = Ellipse::normalised(226.0, 204.0, 94.0, 39.0, 0.02);
        assert_refines_in(&img, truth, guess, 0.5, 0.5);
    }

    /// The CNN's typical miss on a simulator ROI: centre 12 px off, a 12 % short, a flat ring.
    /// At the ends of so flat an ellipse the beads' glow curves inwards and pulls the centre line
    /// in slightly: a within 0.5 px (0.8 %), the rest within 0.3 px.
    #[test]
    fn refinement_captures_a_flat_ring_from_a_coarse_guess() {
        assert_refines_to(
            Ellipse::normalised(224.4, 224.7, 64.4, 13.0, 0.02),
            Ellipse::normalised(236.0, 227.0, 56.5, 11.5, 0.07),
            0.5,
        );
    }
}
