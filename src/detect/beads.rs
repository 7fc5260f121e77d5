//! A ring of separate beads, found without the network (ours, beyond the paper).
//!
//! Close up, or when its LEDs are dim, the ring is a row of separate dots rather than a glowing
//! line: the traditional detector's contours see each dot alone, and the network, which sees the
//! ROI at 128 px, often misses them. Each bead is a small bright spot of the LED colour, and their
//! centres lie on the ring's ellipse. So: the local maxima of the LED channel that stand above
//! their surroundings and are of the LED colour, and the ellipse through as many of them as a
//! random-sample search (RANSAC, 5 points a try, a fixed seed) finds. That ellipse counts only
//! when the refinement ([`refine_ellipse`]) confirms it on the LED pixels with every gate it has,
//! or when its spots are evenly spaced around it as a ring's beads are (not in one line); and in
//! either case the LED channel along it must rise and fall bead by bead.
//! [`confirmed_bead_ring`] is the CNN detector's last try in an ROI where the network calls a ring
//! present but its ellipse is not confirmed (`[detect.cnn] beads`).

use super::cnn::LedColour;
use super::ellipse_fit::{fit_ellipse_direct, radial_distances};
use super::refine::{
    channel_index, led_level4, parametric_angles, refine_ellipse, sectors_reached, shows_beads,
    RefineParams,
};
use crate::types::{Ellipse, RgbImage};
use rand::{Rng, SeedableRng};

/// Half-width of the box a bead is measured in (3 × 3 px) and of the box its surroundings are
/// (11 × 11 px).
const INNER: usize = 1;
const OUTER: usize = 5;
/// A bead's box must stand this many levels above its surroundings.
const MIN_CONTRAST: f32 = 18.0;
/// ... and its LED colour's excess over the other channels (3 × 3 box) must stand at least this
/// many levels above that of its surroundings (or above zero, where they are of other colours) ...
const MIN_TINT: f32 = 6.0;
/// ... and at least this share of how far it stands out: a white bead is bright in every channel.
const TINT_SHARE: f32 = 0.25;
/// Local maxima within this many pixels of a stronger one are the same bead.
const NMS: usize = 2;
/// The strongest spots kept (bounds the search's cost whatever the scene).
const MAX_SPOTS: usize = 64;
/// Tries of the random-sample search; fixed seed, so the same ROI gives the same answer.
const TRIES: usize = 600;
const SEED: u64 = 0x6265_6164;
/// A spot is on an ellipse when its radial distance is within this many pixels plus this
/// fraction of a.
const ON_PX: f64 = 1.2;
const ON_FRACTION: f64 = 0.03;
/// An ellipse needs this many spots on it, reaching this many of 16 sectors, to be a guess.
const MIN_ON: usize = 8;
const MIN_GUESS_SECTORS: usize = 8;
/// The smallest ring this looks for (a, px): below it the beads merge into a line.
const MIN_A: f64 = 8.0;

/// Box sums of a `w × h` integer map from its summed-area table (one row and column of zeros in
/// front).
struct Sums {
    w: usize,
    sat: Vec<i64>,
}

impl Sums {
    /// The tables of the two maps `f` gives of each RGB pixel of `raw` (`w × h`, row-major).
    fn two(raw: &[u8], w: usize, h: usize, f: impl Fn(&[u8]) -> (i32, i32)) -> (Self, Self) {
        let w1 = w + 1;
        let (mut sa, mut sb) = (vec![0i64; w1 * (h + 1)], vec![0i64; w1 * (h + 1)]);
        for (y, src) in raw.chunks_exact(3 * w).enumerate() {
            let (done_a, rest_a) = sa.split_at_mut((y + 1) * w1);
            let (done_b, rest_b) = sb.split_at_mut((y + 1) * w1);
            let (up_a, up_b) = (&done_a[y * w1 + 1..], &done_b[y * w1 + 1..]);
            let (out_a, out_b) = (&mut rest_a[1..w1], &mut rest_b[1..w1]);
            let (mut ra, mut rb) = (0i64, 0i64);
            for (x, p) in src.chunks_exact(3).enumerate() {
                let (va, vb) = f(p);
                ra += va as i64;
                rb += vb as i64;
                out_a[x] = up_a[x] + ra;
                out_b[x] = up_b[x] + rb;
            }
        }
        (Sums { w, sat: sa }, Sums { w, sat: sb })
    }

    /// Into `out` (w + 1 long), the sums of each column of the table over rows y − r to y + r:
    /// the box sum about (x, y) is then `out[x + r + 1] − out[x − r]`.
    fn band(&self, y: usize, r: usize, out: &mut [i64]) {
        let w1 = self.w + 1;
        let top = &self.sat[(y - r) * w1..(y - r + 1) * w1];
        let bottom = &self.sat[(y + r + 1) * w1..(y + r + 2) * w1];
        for ((o, b), t) in out.iter_mut().zip(bottom).zip(top) {
            *o = b - t;
        }
    }

    /// The sum over the box of half-width `r` about (x, y), which must lie inside the map.
    fn sum(&self, x: usize, y: usize, r: usize) -> i64 {
        let (w1, sat) = (self.w + 1, &self.sat);
        let (x0, y0, x1, y1) = (x - r, y - r, x + r + 1, y + r + 1);
        sat[y1 * w1 + x1] - sat[y0 * w1 + x1] - sat[y1 * w1 + x0] + sat[y0 * w1 + x0]
    }
}

/// The bead spots of `img` (sub-pixel centres), strongest first, at most [`MAX_SPOTS`].
pub fn spots(img: &RgbImage, colour: LedColour) -> Vec<[f64; 2]> {
    let (w, h) = (img.width() as usize, img.height() as usize);
    if w < 2 * OUTER + 3 || h < 2 * OUTER + 3 {
        return Vec::new();
    }
    // Summed-area tables of the refinement's level ×4 and of the LED colour's excess over the
    // brighter other channel, in one pass over the pixels.
    let ch = channel_index(colour);
    let (o1, o2) = ((ch + 1) % 3, (ch + 2) % 3);
    let level4 = |p: &[u8]| led_level4(p[ch] as i32, p[o1].max(p[o2]) as i32);
    let (level_sums, excess_sums) = Sums::two(img.as_raw(), w, h, |p| {
        let (own, other) = (p[ch] as i32, p[o1].max(p[o2]) as i32);
        (led_level4(own, other), own - other)
    });
    let (n_in, n_out) = (
        ((2 * INNER + 1).pow(2)) as f32,
        ((2 * OUTER + 1).pow(2)) as f32,
    );
    // In sums: stands ≥ MIN_CONTRAST ⇔ n_out·S_in − n_in·S_out ≥ 4·n_in·n_out·MIN_CONTRAST.
    let (k_in, k_out) = (n_out as i64, n_in as i64);
    let min_stand = (4.0 * n_in * n_out * MIN_CONTRAST).ceil() as i64;
    let mut contrast = vec![f32::MIN; w * h];
    // Row by row: the box sums of a column band (the table's rows below less those above), then
    // along it, in slices the compiler can vectorise.
    let (mut band_in, mut band_out) = (vec![0i64; w + 1], vec![0i64; w + 1]);
    for y in OUTER..h - OUTER {
        level_sums.band(y, INNER, &mut band_in);
        level_sums.band(y, OUTER, &mut band_out);
        let s_in = band_in[2 * INNER + 1..].iter().zip(&band_in[..]);
        let s_out = band_out[2 * OUTER + 1..].iter().zip(&band_out[..]);
        let sums = s_in.skip(OUTER - INNER).zip(s_out);
        for (x, ((ri, li), (ro, lo))) in (OUTER..w - OUTER).zip(sums) {
            let (s_in, s_out) = (ri - li, ro - lo);
            if k_in * s_in - k_out * s_out < min_stand {
                continue;
            }
            let stands = s_in as f32 / (4.0 * n_in) - s_out as f32 / (4.0 * n_out);
            // The spot must be of the LED colour, not only bright: an unlit white bead, a pink
            // ring's white core or a white light in front of green leaves is not. Greener than
            // its surroundings is not enough next to a red wall: green itself.
            let own = excess_sums.sum(x, y, INNER) as f32 / n_in;
            let around = (excess_sums.sum(x, y, OUTER) as f32 / n_out).max(0.0);
            if own - around >= MIN_TINT.max(TINT_SHARE * stands) {
                contrast[y * w + x] = stands;
            }
        }
    }
    let mut found: Vec<(f32, [f64; 2])> = Vec::new();
    for y in OUTER..h - OUTER {
        for x in OUTER..w - OUTER {
            let c = contrast[y * w + x];
            if c < MIN_CONTRAST {
                continue;
            }
            // A strict maximum over its neighbourhood, ties going to the first in raster order.
            let mut top = true;
            'n: for yy in y - NMS..=y + NMS {
                for xx in x - NMS..=x + NMS {
                    let o = contrast[yy * w + xx];
                    let before = (yy, xx) < (y, x);
                    if o > c || (before && o == c) {
                        top = false;
                        break 'n;
                    }
                }
            }
            if !top {
                continue;
            }
            // The centre: the level above the surroundings, weighted over the 3 × 3 box.
            let bg = level_sums.sum(x, y, OUTER) as f64 / (4.0 * n_out as f64);
            let (mut sw, mut sx, mut sy) = (0f64, 0f64, 0f64);
            for yy in y - 1..=y + 1 {
                for xx in x - 1..=x + 1 {
                    let at = 3 * (yy * w + xx);
                    let k = (level4(&img.as_raw()[at..at + 3]) as f64 / 4.0 - bg).max(0.0);
                    sw += k;
                    sx += k * (xx as f64 + 0.5);
                    sy += k * (yy as f64 + 0.5);
                }
            }
            let centre = if sw > 0.0 {
                [sx / sw, sy / sw]
            } else {
                [x as f64 + 0.5, y as f64 + 0.5]
            };
            found.push((c, centre));
        }
    }
    found.sort_by(|a, b| b.0.total_cmp(&a.0));
    found.truncate(MAX_SPOTS);
    found.into_iter().map(|(_, c)| c).collect()
}

/// Whether each spot lies within [`ON_PX`] + [`ON_FRACTION`]·a of `e`, by the radial distance
/// of [`radial_distances`].
fn on_mask<'a>(e: &Ellipse, pts: &'a [[f64; 2]]) -> impl Iterator<Item = (bool, &'a [f64; 2])> {
    let tol = ON_PX + ON_FRACTION * e.a;
    radial_distances(e, pts).map(move |d| d <= tol).zip(pts)
}

/// The spots on `e` (see [`on_mask`]).
fn on(e: &Ellipse, pts: &[[f64; 2]]) -> Vec<[f64; 2]> {
    on_mask(e, pts)
        .filter(|(k, _)| *k)
        .map(|(_, q)| *q)
        .collect()
}

/// Whether `e` is a ring this looks for in an image `side` px across.
fn plausible(e: &Ellipse, side: f64) -> bool {
    e.a.is_finite() && e.a >= MIN_A && e.a <= 0.75 * side && e.b >= 0.08 * e.a
}

/// The ring of bead spots [`bead_ring_guess`] found.
#[derive(Debug, Clone, PartialEq)]
pub struct BeadRing {
    pub ellipse: Ellipse,
    /// The spots on it.
    pub spots: Vec<[f64; 2]>,
}

/// Of the gaps between neighbouring spots along a ring, at least this share must be one bead
/// step (within [`STEP_TOLERANCE`] of the median gap) or two (a bead hidden or too dim) ...
const MIN_EVEN_SHARE: f64 = 0.7;
const STEP_TOLERANCE: f64 = 0.25;
/// ... and at least this many one bead step: the beads of a real ring are evenly spaced, spots
/// that happen to lie on some ellipse (noise, glints, leaves) are not.
const MIN_STEPS: usize = 10;

/// A ring whose spots lie this much on one line (within this many pixels) is refused.
const MAX_IN_LINE: f64 = 0.5;
const LINE_PX: f64 = 2.0;

impl BeadRing {
    /// Whether the spots are evenly spaced along the ellipse, as a ring's beads are: equal steps
    /// around the circle are equal steps of the ellipse's parametric angle in its image (an
    /// affine view; a ring is small against its range). The gaps are those in that angle between
    /// neighbours; the largest (the part of the ring the body or the edge hides) is left out.
    pub fn evenly_spaced(&self) -> bool {
        let mut ts: Vec<f64> = parametric_angles(&self.ellipse, &self.spots).collect();
        ts.sort_by(f64::total_cmp);
        let n = ts.len();
        if n < MIN_STEPS + 1 {
            return false;
        }
        let mut gaps: Vec<f64> = (0..n)
            .map(|i| (ts[(i + 1) % n] - ts[i]).rem_euclid(std::f64::consts::TAU))
            .collect();
        let widest = gaps
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .map_or(0, |(i, _)| i);
        gaps.swap_remove(widest);
        let mut sorted = gaps.clone();
        sorted.sort_by(f64::total_cmp);
        let step = sorted[sorted.len() / 2];
        if step.is_nan() || step <= 0.0 {
            return false;
        }
        let near = |g: f64, k: f64| (g / (k * step) - 1.0).abs() <= STEP_TOLERANCE;
        let steps = gaps.iter().filter(|&&g| near(g, 1.0)).count();
        let even = gaps
            .iter()
            .filter(|&&g| near(g, 1.0) || near(g, 2.0))
            .count();
        steps >= MIN_STEPS
            && even as f64 >= MIN_EVEN_SHARE * gaps.len() as f64
            && !self.mostly_in_line()
    }

    /// Whether [`MAX_IN_LINE`] of the spots lie within [`LINE_PX`] of one straight line through
    /// two of them: a row of lights, one side of a flat ellipse, with a few stray spots for the
    /// rest.
    fn mostly_in_line(&self) -> bool {
        let pts = &self.spots;
        let need = (MAX_IN_LINE * pts.len() as f64).ceil() as usize;
        for (i, p) in pts.iter().enumerate() {
            for q in &pts[i + 1..] {
                let (dx, dy) = (q[0] - p[0], q[1] - p[1]);
                let len = dx.hypot(dy);
                if len <= 0.0 {
                    continue;
                }
                let near = pts
                    .iter()
                    .filter(|r| ((r[0] - p[0]) * dy - (r[1] - p[1]) * dx).abs() <= LINE_PX * len)
                    .count();
                if near >= need {
                    return true;
                }
            }
        }
        false
    }
}

/// The ellipse through the most bead spots of `img`, when at least [`MIN_ON`] of them lie on it
/// and reach [`MIN_GUESS_SECTORS`] of 16 sectors; a guess for the refinement to confirm.
pub fn bead_ring_guess(img: &RgbImage, colour: LedColour) -> Option<BeadRing> {
    let pts = spots(img, colour);
    if pts.len() < MIN_ON {
        return None;
    }
    let side = img.width().max(img.height()) as f64;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(SEED);
    let mut best: Option<(usize, Ellipse)> = None;
    let mut pick = [[0.0; 2]; 5];
    for _ in 0..TRIES {
        let mut idx = [usize::MAX; 5];
        for k in 0..5 {
            loop {
                let i = rng.gen_range(0..pts.len());
                if !idx[..k].contains(&i) {
                    idx[k] = i;
                    break;
                }
            }
            pick[k] = pts[idx[k]];
        }
        let Some(e) = fit_ellipse_direct(&pick).filter(|e| plausible(e, side)) else {
            continue;
        };
        let n = on_mask(&e, &pts).filter(|(k, _)| *k).count();
        if best.as_ref().is_none_or(|(m, _)| n > *m) {
            best = Some((n, e));
        }
    }
    let (_, mut e) = best?;
    // Refit on the spots it holds, twice: five points place it roughly, all of them well.
    for _ in 0..2 {
        let held = on(&e, &pts);
        e = fit_ellipse_direct(&held).filter(|f| plausible(f, side))?;
    }
    let held = on(&e, &pts);
    (held.len() >= MIN_ON && sectors_reached(&e, &held) >= MIN_GUESS_SECTORS).then_some(BeadRing {
        ellipse: e,
        spots: held,
    })
}

/// The ring of separate beads in `img`, confirmed: [`bead_ring_guess`] refined on the LED pixels
/// by the refinement's gates, or, where those do not pass (the body hides the ring's back, too
/// few sectors), the spots' own ellipse when they are a ring's evenly spaced beads. Either must
/// show separate beads along it: the refinement's first sweep asks none of a continuous ring.
pub fn confirmed_bead_ring(img: &RgbImage, colour: LedColour, p: &RefineParams) -> Option<Ellipse> {
    let ring = bead_ring_guess(img, colour)?;
    refine_ellipse(img, &ring.ellipse, colour, p)
        .or_else(|| ring.evenly_spaced().then_some(ring.ellipse))
        .filter(|e| shows_beads(img, e, colour, p))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    /// `n` beads of Gaussian radius `sigma` px evenly around `e`, on the first `arc` of it (the
    /// rest hidden), each adding `gain` × 260 levels per channel over a dark hoop-grey wall.
    fn draw(e: &Ellipse, n: usize, sigma: f64, arc: f64, gain: [f64; 3]) -> RgbImage {
        let mut img = RgbImage::from_pixel(448, 448, image::Rgb([35, 38, 42]));
        let (sp, cp) = e.phi.sin_cos();
        let beads: Vec<[f64; 2]> = (0..n)
            .map(|k| std::f64::consts::TAU * k as f64 / n as f64)
            .filter(|t| *t < arc * std::f64::consts::TAU)
            .map(|t| {
                let (lx, ly) = (e.a * t.cos(), e.b * t.sin());
                [e.u + cp * lx - sp * ly, e.v + sp * lx + cp * ly]
            })
            .collect();
        for (x, y, px) in img.enumerate_pixels_mut() {
            let (fx, fy) = (x as f64 + 0.5, y as f64 + 0.5);
            let g: f64 = beads
                .iter()
                .map(|b| {
                    let d2 = (fx - b[0]).powi(2) + (fy - b[1]).powi(2);
                    260.0 * (-d2 / (2.0 * sigma * sigma)).exp()
                })
                .sum();
            for (i, v) in px.0.iter_mut().enumerate() {
                *v = (*v as f64 + gain[i] * g).min(255.0) as u8;
            }
        }
        img
    }

    const GREEN: [f64; 3] = [0.35, 1.0, 0.45];

    fn assert_near(got: &Ellipse, truth: &Ellipse, centre_px: f64, a_frac: f64) {
        let dc = (got.u - truth.u).hypot(got.v - truth.v);
        assert!(
            dc <= centre_px,
            "centre {dc:.2} px off: {got:?} for {truth:?}"
        );
        assert!(
            (got.a - truth.a).abs() <= a_frac * truth.a,
            "{got:?} for {truth:?}"
        );
        assert!(
            (got.b - truth.b).abs() <= a_frac * truth.a,
            "{got:?} for {truth:?}"
        );
    }

    #[test]
    fn a_ring_of_separate_beads_with_its_back_hidden_is_found() {
        // 28 beads 21 px apart, the back 40 % hidden: too few sectors for the refinement's bead
        // sweep, so the spots' own ellipse must carry it.
        let truth = Ellipse::normalised(212.6, 240.3, 110.0, 72.0, 0.35);
        let img = draw(&truth, 28, 2.0, 0.6, GREEN);
        let guess = Ellipse::normalised(216.0, 236.0, 118.0, 66.0, 0.3);
        assert!(refine_ellipse(&img, &guess, LedColour::Green, &RefineParams::default()).is_none());
        let e = confirmed_bead_ring(&img, LedColour::Green, &RefineParams::default())
            .expect("the ring of beads");
        assert_near(&e, &truth, 0.5, 0.01);
        // The whole ring, beads closer: the refinement confirms the spots' guess.
        let whole = draw(&truth, 40, 1.6, 1.0, GREEN);
        let e = confirmed_bead_ring(&whole, LedColour::Green, &RefineParams::default())
            .expect("the whole ring");
        assert_near(&e, &truth, 0.3, 0.005);
    }

    #[test]
    fn beads_of_another_colour_or_white_make_no_spots() {
        let truth = Ellipse::normalised(224.0, 224.0, 100.0, 80.0, 0.0);
        let green = draw(&truth, 30, 1.8, 1.0, GREEN);
        assert!(spots(&green, LedColour::Green).len() >= 30);
        for gain in [[1.0, 1.0, 1.0], [0.95, 1.0, 0.95], [1.0, 0.5, 1.0]] {
            let other = draw(&truth, 30, 1.8, 1.0, gain);
            assert!(spots(&other, LedColour::Green).is_empty(), "{gain:?}");
            assert!(
                confirmed_bead_ring(&other, LedColour::Green, &RefineParams::default()).is_none()
            );
        }
        // The same pink ring is a red one's beads.
        let red = draw(&truth, 30, 1.8, 1.0, [1.0, 0.3, 0.45]);
        assert!(spots(&red, LedColour::Red).len() >= 30);
    }

    /// Spots on `e` at parametric angles `ts`.
    fn at(e: &Ellipse, ts: impl Iterator<Item = f64>) -> Vec<[f64; 2]> {
        let (sp, cp) = e.phi.sin_cos();
        ts.map(|t| {
            let (lx, ly) = (e.a * t.cos(), e.b * t.sin());
            [e.u + cp * lx - sp * ly, e.v + sp * lx + cp * ly]
        })
        .collect()
    }

    #[test]
    fn only_evenly_spaced_spots_are_a_ring() {
        let e = Ellipse::normalised(224.0, 224.0, 120.0, 70.0, 0.2);
        let step = std::f64::consts::TAU / 26.0;
        // 18 of 26 beads, two of them dim: even.
        let beads = at(
            &e,
            (0..18)
                .filter(|k| *k != 5 && *k != 11)
                .map(|k| k as f64 * step),
        );
        let ring = BeadRing {
            ellipse: e,
            spots: beads,
        };
        assert!(ring.evenly_spaced());
        // As many spots at random angles over the same arc: not.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut uneven = 0;
        for _ in 0..50 {
            let ts: Vec<f64> = (0..16).map(|_| rng.gen_range(0.0..18.0 * step)).collect();
            let ring = BeadRing {
                ellipse: e,
                spots: at(&e, ts.into_iter()),
            };
            uneven += usize::from(!ring.evenly_spaced());
        }
        assert!(uneven >= 48, "{uneven} of 50 random rows refused");
    }

    #[test]
    fn a_row_of_lights_with_strays_is_not_a_ring() {
        // One side of a flat ellipse is nearly straight: 14 evenly spaced lights along a line,
        // and 6 strays where the ellipse's far side would be, evenly spaced too.
        let e = Ellipse::normalised(224.0, 224.0, 150.0, 12.0, 0.0);
        let mut spots: Vec<[f64; 2]> = (0..14).map(|k| [120.0 + 16.0 * k as f64, 236.0]).collect();
        spots.extend((0..6).map(|k| [160.0 + 16.0 * k as f64, 212.0]));
        let ring = BeadRing { ellipse: e, spots };
        assert!(ring.mostly_in_line());
        assert!(!ring.evenly_spaced());
        // A ring seen nearly edge-on keeps its curve: not in line.
        let flat = Ellipse::normalised(224.0, 224.0, 100.0, 25.0, 0.0);
        let step = std::f64::consts::TAU / 24.0;
        let ring = BeadRing {
            ellipse: flat,
            spots: at(&flat, (0..24).map(|k| k as f64 * step)),
        };
        assert!(!ring.mostly_in_line());
        assert!(ring.evenly_spaced());
    }
}
