// Size: the paper's baseline end to end (colour mask, closing, components, grouping, fit, gates); 374 lines are its tests.
//! Traditional ellipse detection, the paper's baseline "TED" (§IV, Fig. 6, Tables II–III):
//! colour threshold → binary mask → contours → direct ellipse fit → gates, best candidate wins.
//!
//! Pipeline for one image (ROI or full frame; answers in that image's pixels, pixel (x, y)
//! covering [x, x+1) × [y, y+1) so its centre is (x + ½, y + ½)):
//! 1. Mask: green LED pixels (G ≥ `green_min` and G − max(R, B) ≥ `green_margin`), plus
//!    saturated near-white pixels (min(R, G, B) ≥ `saturated_min`) connected to green ones —
//!    the LED cores clip to white while their glow stays green.
//! 2. Morphological closing (square, `close_radius_px`) bridges small gaps between beads.
//! 3. Connected components (8-connected); their boundary pixels are the contours. At low zoom
//!    the ring is one annulus (outer and inner contour); at high zoom a chain of separate beads,
//!    so components closer than `group_gap_px` are also grouped into one candidate.
//! 4. Each candidate's contour points are fitted (Halíř–Flusser); the points are then split
//!    into those outside and inside that first fit (outer/inner contour of an annulus, or the
//!    outer/inner halves of beads), each side is fitted again and the two are averaged, which
//!    puts the answer on the LEDs' centre line rather than on the glow's outer edge.
//! 5. Gates: semi-major axis, axis ratio, fit residual, angular coverage of the contour around
//!    the ellipse (occlusion allowed down to `min_coverage`), and interior fill (a ring is hollow,
//!    a green disc or patch is not). Score = coverage · (1 − fill) / (1 + (residual/max)²).
//!
//! Contours are extracted here rather than through a crate: a labelling pass and a boundary test
//! are a few dozen lines, and no lightweight, well-kept crate does just this without pulling in
//! a whole vision stack.

// `!(x >= lo)` is deliberate in the gates: it rejects NaN as well as out-of-range values.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use serde::{Deserialize, Serialize};

use super::ellipse_fit::{fit_ellipse_direct, residual_px};
use super::{DetectError, Detector};
use crate::types::{Detection, Ellipse, RgbImage};

/// Thresholds of the traditional detector; they live in the configuration (`[detect.traditional]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TraditionalParams {
    /// Minimum green level of an LED pixel (0–255).
    pub green_min: u8,
    /// How far G must exceed max(R, B) (0–255).
    pub green_margin: u8,
    /// Level all three channels must reach for a saturated core pixel (accepted only when
    /// connected to green pixels) (1–255).
    pub saturated_min: u8,
    /// Saturated pixels count only within this many steps (through saturated pixels) of a
    /// green one: LED cores are small, a white wall behind the ring is not (0–20).
    pub saturated_reach_px: u32,
    /// Radius of the square closing that bridges gaps between beads, px (0–10).
    pub close_radius_px: u32,
    /// Components smaller than this are speckle and ignored, px² (≥ 1).
    pub min_blob_area_px: u32,
    /// Components whose bounding boxes are at most this far apart form one candidate, px (0–200).
    pub group_gap_px: f64,
    /// The LEDs on the ring (0: not known). Close up they are separate dots further apart than
    /// `group_gap_px`; a second grouping then joins components up to 1.5 times the spacing they
    /// have on a ring of the expected size (2πa/leds; a from the CNN's answer when it asks, else
    /// the spacing of the candidate beads themselves, see [`TraditionalDetector::detect_expecting`]).
    pub ring_leds: u32,
    /// Gate on the fitted semi-major axis, px.
    pub min_semi_major_px: f64,
    pub max_semi_major_px: f64,
    /// Gate on b/a (0–1]: a ring seen almost edge-on is rejected.
    pub min_axis_ratio: f64,
    /// Gate on the RMS radial residual of the contour points to their side's fit, px.
    pub max_residual_px: f64,
    /// Minimum fraction of the ellipse's 36 angular sectors holding contour points (0–1).
    pub min_coverage: f64,
    /// Maximum fraction of the ellipse's inner part (normalised radius ≤ 0.4) that is mask (0–1).
    pub max_interior_fill: f64,
    /// Minimum number of contour points of a candidate (≥ 5).
    pub min_contour_points: u32,
    /// At most this many components (largest first) are considered (≥ 1).
    pub max_components: u32,
}

impl Default for TraditionalParams {
    /// Defaults tuned on the simulator's renderings: the camera runs with brightness low
    /// (§III-E), so the LEDs are the brightest green in the image.
    fn default() -> Self {
        TraditionalParams {
            green_min: 100,
            green_margin: 40,
            saturated_min: 220,
            saturated_reach_px: 4,
            close_radius_px: 1,
            min_blob_area_px: 3,
            group_gap_px: 12.0,
            ring_leds: 0,
            min_semi_major_px: 5.0,
            max_semi_major_px: 1000.0,
            min_axis_ratio: 0.1,
            max_residual_px: 3.0,
            min_coverage: 0.5,
            max_interior_fill: 0.25,
            min_contour_points: 12,
            max_components: 256,
        }
    }
}

impl TraditionalParams {
    /// Checks every field against its allowed range.
    pub fn validate(&self) -> Result<(), DetectError> {
        fn bad(name: &'static str, value: impl ToString, allowed: &'static str) -> DetectError {
            DetectError::InvalidParameter {
                name,
                value: value.to_string(),
                allowed,
            }
        }
        let p = self;
        if p.saturated_min == 0 {
            return Err(bad("saturated_min", p.saturated_min, "1 to 255"));
        }
        if p.saturated_reach_px > 20 {
            return Err(bad("saturated_reach_px", p.saturated_reach_px, "0 to 20"));
        }
        if p.close_radius_px > 10 {
            return Err(bad("close_radius_px", p.close_radius_px, "0 to 10"));
        }
        if p.min_blob_area_px == 0 {
            return Err(bad("min_blob_area_px", p.min_blob_area_px, "at least 1"));
        }
        if !(0.0..=200.0).contains(&p.group_gap_px) {
            return Err(bad("group_gap_px", p.group_gap_px, "0 to 200 px"));
        }
        if p.ring_leds > 4096 {
            return Err(bad("ring_leds", p.ring_leds, "0 (not known) to 4096"));
        }
        if !(p.min_semi_major_px >= 2.0 && p.min_semi_major_px.is_finite()) {
            return Err(bad(
                "min_semi_major_px",
                p.min_semi_major_px,
                "at least 2 px",
            ));
        }
        if !(p.max_semi_major_px > p.min_semi_major_px && p.max_semi_major_px <= 1e5) {
            return Err(bad(
                "max_semi_major_px",
                p.max_semi_major_px,
                "greater than min_semi_major_px and at most 100000 px",
            ));
        }
        if !(p.min_axis_ratio > 0.0 && p.min_axis_ratio <= 1.0) {
            return Err(bad("min_axis_ratio", p.min_axis_ratio, "in (0, 1]"));
        }
        if !(p.max_residual_px > 0.0 && p.max_residual_px <= 100.0) {
            return Err(bad("max_residual_px", p.max_residual_px, "in (0, 100] px"));
        }
        if !(0.0..=1.0).contains(&p.min_coverage) {
            return Err(bad("min_coverage", p.min_coverage, "0 to 1"));
        }
        if !(0.0..=1.0).contains(&p.max_interior_fill) {
            return Err(bad("max_interior_fill", p.max_interior_fill, "0 to 1"));
        }
        if p.min_contour_points < 5 {
            return Err(bad(
                "min_contour_points",
                p.min_contour_points,
                "at least 5",
            ));
        }
        if p.max_components == 0 {
            return Err(bad("max_components", p.max_components, "at least 1"));
        }
        Ok(())
    }
}

/// The paper's baseline detector (threshold → contours → ellipse fit → gates).
#[derive(Debug, Clone)]
pub struct TraditionalDetector {
    params: TraditionalParams,
}

/// Number of angular sectors for the coverage measure.
const SECTORS: usize = 36;

impl TraditionalDetector {
    /// Builds a detector after validating `params`.
    pub fn new(params: TraditionalParams) -> Result<Self, DetectError> {
        params.validate()?;
        Ok(TraditionalDetector { params })
    }

    pub fn params(&self) -> &TraditionalParams {
        &self.params
    }

    /// Step 1: the LED colour mask (1 = LED).
    fn colour_mask(&self, img: &RgbImage) -> Vec<u8> {
        let p = &self.params;
        let (w, h) = (img.width() as usize, img.height() as usize);
        let raw = img.as_raw();
        let mut mask = vec![0u8; w * h];
        let mut sat = vec![false; w * h];
        // Without branches, so the loop vectorises: the pixels' colours decide both flags.
        let (green_min, margin, sat_min) = (p.green_min, p.green_margin as i16, p.saturated_min);
        for ((m, s), px) in mask.iter_mut().zip(sat.iter_mut()).zip(raw.chunks_exact(3)) {
            let (r, g, b) = (px[0], px[1], px[2]);
            let green = (g >= green_min) & (g as i16 - r.max(b) as i16 >= margin);
            *m = green as u8;
            *s = !green & (r.min(g).min(b) >= sat_min);
        }
        // Saturated cores count when their saturated region reaches green (8-neighbours), up to
        // `saturated_reach_px` steps away: a breadth-first flood with a depth limit.
        let mut frontier: Vec<usize> = Vec::new();
        for (i, _) in sat.iter().enumerate().filter(|&(_, &s)| s) {
            if neighbours8(i % w, i / w, w, h).any(|j| mask[j] == 1) {
                frontier.push(i);
            }
        }
        for _ in 0..p.saturated_reach_px {
            if frontier.is_empty() {
                break;
            }
            for &i in &frontier {
                mask[i] = 2; // mark now so the next ring of the flood does not revisit
            }
            let mut next = Vec::new();
            for &i in &frontier {
                let (x, y) = (i % w, i / w);
                next.extend(neighbours8(x, y, w, h).filter(|&j| sat[j] && mask[j] == 0));
            }
            next.sort_unstable();
            next.dedup();
            frontier = next;
        }
        for m in mask.iter_mut() {
            *m = (*m != 0) as u8;
        }
        mask
    }
}

fn neighbours8(x: usize, y: usize, w: usize, h: usize) -> impl Iterator<Item = usize> {
    let x0 = x.saturating_sub(1);
    let x1 = (x + 1).min(w - 1);
    let y0 = y.saturating_sub(1);
    let y1 = (y + 1).min(h - 1);
    (y0..=y1)
        .flat_map(move |yy| (x0..=x1).map(move |xx| (xx, yy)))
        .filter(move |&(xx, yy)| xx != x || yy != y)
        .map(move |(xx, yy)| yy * w + xx)
}

/// Binary dilation (`grow`) or erosion with a (2r+1)² square, separably: each output pixel is
/// the OR (dilation) or AND (erosion) of the window's pixels that lie inside the image. So outside
/// the image counts as background for dilation and as foreground for erosion, and a closing does
/// not eat into shapes cut by the image edge. The mask holds 0 and 1 only. Both passes fold whole
/// shifted rows, which the compiler vectorises.
fn morph(mask: &[u8], w: usize, h: usize, r: usize, grow: bool) -> Vec<u8> {
    let op = |o: &mut u8, s: u8| {
        if grow {
            *o |= s
        } else {
            *o &= s
        }
    };
    if w == 0 || h == 0 {
        return mask.to_vec();
    }
    // Horizontal: within each row, fold in the row shifted left and right by 1..=r.
    let mut horiz = mask.to_vec();
    for (out, src) in horiz.chunks_exact_mut(w).zip(mask.chunks_exact(w)) {
        for d in 1..=r.min(w - 1) {
            for (o, &s) in out[..w - d].iter_mut().zip(&src[d..]) {
                op(o, s);
            }
            for (o, &s) in out[d..].iter_mut().zip(&src[..w - d]) {
                op(o, s);
            }
        }
    }
    // Vertical: each row folds in the rows up to r above and below it.
    let mut out = horiz.clone();
    for y in 0..h {
        let row = &mut out[y * w..(y + 1) * w];
        for yy in y.saturating_sub(r)..=(y + r).min(h - 1) {
            if yy != y {
                for (o, &s) in row.iter_mut().zip(&horiz[yy * w..(yy + 1) * w]) {
                    op(o, s);
                }
            }
        }
    }
    out
}

/// One candidate's fitted ellipse and its quality figures.
#[derive(Debug, Clone, Copy)]
struct Scored {
    ellipse: Ellipse,
    score: f64,
}

struct Component {
    area: usize,
    bbox: [usize; 4], // x0, y0, x1, y1 inclusive
    contour: Vec<[f64; 2]>,
}

impl Detector for TraditionalDetector {
    fn name(&self) -> &'static str {
        "traditional"
    }

    fn detect(&mut self, roi: &RgbImage) -> Option<Detection> {
        self.detect_expecting(roi, None)
    }
}

impl TraditionalDetector {
    /// [`Detector::detect`] for a ring expected to have semi-major axis `expect_a` px (the CNN's
    /// answer, when it asks for the fit): besides the grouping at `group_gap_px`, components are
    /// also grouped up to 1.5 times the bead spacing 2π·a/`ring_leds`. Without an expectation, or
    /// with `ring_leds` 0, the spacing is the beads' own: the median distance from each small
    /// component to its nearest neighbour, when there are at least 6 of them.
    pub fn detect_expecting(&mut self, roi: &RgbImage, expect_a: Option<f64>) -> Option<Detection> {
        let p = &self.params;
        let (w, h) = (roi.width() as usize, roi.height() as usize);
        if w < 3 || h < 3 {
            return None;
        }
        let mut mask = self.colour_mask(roi);
        let r = p.close_radius_px as usize;
        if r > 0 {
            mask = morph(&morph(&mask, w, h, r, true), w, h, r, false);
        }
        let comps = components(
            &mask,
            w,
            h,
            p.min_blob_area_px as usize,
            p.max_components as usize,
        );
        if comps.is_empty() {
            return None;
        }
        let mut candidates = group(&comps, p.group_gap_px, p.min_semi_major_px);
        if let Some(gap) = bead_gap(&comps, expect_a, p.ring_leds) {
            if gap > p.group_gap_px {
                for c in group(&comps, gap.min(MAX_BEAD_GAP_PX), p.min_semi_major_px) {
                    if !candidates.contains(&c) {
                        candidates.push(c);
                    }
                }
            }
        }

        let mut best: Option<Scored> = None;
        let mut pts: Vec<[f64; 2]> = Vec::new();
        for cand in &candidates {
            pts.clear();
            for &m in cand {
                pts.extend_from_slice(&comps[m].contour);
            }
            if let Some(s) = self.evaluate(&pts, &mask, roi) {
                if best.is_none_or(|b| s.score > b.score) {
                    best = Some(s);
                }
            }
        }
        best.map(|s| Detection::fitted(s.ellipse, s.score))
    }

    /// Steps 4–5 for one candidate's contour points.
    fn evaluate(&self, pts: &[[f64; 2]], mask: &[u8], img: &RgbImage) -> Option<Scored> {
        let p = &self.params;
        let (w, h) = (img.width() as usize, img.height() as usize);
        if pts.len() < p.min_contour_points as usize {
            return None;
        }
        let e0 = fit_ellipse_direct(pts)?;
        if e0.a > 2.0 * p.max_semi_major_px {
            return None;
        }
        // Split into outer and inner side of the first fit and refit each (centre line of the
        // LEDs instead of the glow's edge).
        let (outer, inner): (Vec<[f64; 2]>, Vec<[f64; 2]>) =
            pts.iter().partition(|q| norm_radius(&e0, q) >= 1.0);
        let min_side = 6.max(pts.len() / 7);
        let mut ellipse = e0;
        let mut residual = residual_px(&e0, pts);
        if outer.len() >= min_side && inner.len() >= min_side {
            if let (Some(eo), Some(ei)) = (fit_ellipse_direct(&outer), fit_ellipse_direct(&inner)) {
                let centre_gap = (eo.u - ei.u).hypot(eo.v - ei.v);
                if centre_gap <= 2.0_f64.max(0.25 * e0.b) {
                    ellipse = average(&eo, &ei);
                    let ro = residual_px(&eo, &outer);
                    let ri = residual_px(&ei, &inner);
                    residual = ((ro * ro * outer.len() as f64 + ri * ri * inner.len() as f64)
                        / pts.len() as f64)
                        .sqrt();
                }
            }
        }
        let e = ellipse;
        if !(e.a >= p.min_semi_major_px && e.a <= p.max_semi_major_px) {
            return None;
        }
        if !(e.b / e.a >= p.min_axis_ratio) || !(residual <= p.max_residual_px) {
            return None;
        }
        // Angular coverage: sectors of the ellipse's own parametric angle holding contour points
        // near the ellipse.
        let (sin, cos) = e.phi.sin_cos();
        let mut sectors = [false; SECTORS];
        for q in pts {
            let (du, dv) = (q[0] - e.u, q[1] - e.v);
            let x = (cos * du + sin * dv) / e.a;
            let y = (-sin * du + cos * dv) / e.b;
            let rr = x.hypot(y);
            if (0.5..=1.5).contains(&rr) {
                let t = y.atan2(x).rem_euclid(std::f64::consts::TAU);
                let s = ((t / std::f64::consts::TAU) * SECTORS as f64) as usize;
                sectors[s.min(SECTORS - 1)] = true;
            }
        }
        let coverage = sectors.iter().filter(|&&s| s).count() as f64 / SECTORS as f64;
        if coverage < p.min_coverage {
            return None;
        }
        // A few collinear beads: the points spread across the ellipse far less than its own
        // b/a says (any arc of 180° or more spreads at least 0.43·b/a, measured as below).
        if spread_ratio(pts) < COLLINEAR_SPREAD * e.b / e.a {
            return None;
        }
        // Interior fill: a ring is hollow. Samples at normalised radii 0, 0.2, 0.4.
        // One bead or a lamp: its clipped white core is the "hole" a green halo rings, where a
        // ring's hole shows the scene behind it.
        let mut inside = 0usize;
        let mut white = 0usize;
        let mut total = 0usize;
        for (rad, n) in [(0.0, 1usize), (0.2, 8), (0.4, 16)] {
            for k in 0..n {
                let t = std::f64::consts::TAU * k as f64 / n as f64;
                let (x, y) = (rad * e.a * t.cos(), rad * e.b * t.sin());
                let u = e.u + cos * x - sin * y;
                let v = e.v + sin * x + cos * y;
                if u >= 0.0 && v >= 0.0 && (u as usize) < w && (v as usize) < h {
                    total += 1;
                    inside += mask[v as usize * w + u as usize] as usize;
                    let px = img.get_pixel(u as u32, v as u32).0;
                    white += (px[0].min(px[1]).min(px[2]) >= p.saturated_min) as usize;
                }
            }
        }
        let (fill, whiteness) = if total == 0 {
            (0.0, 0.0)
        } else {
            (inside as f64 / total as f64, white as f64 / total as f64)
        };
        if fill > p.max_interior_fill || whiteness > MAX_INTERIOR_WHITE {
            return None;
        }
        let score = coverage * (1.0 - fill) / (1.0 + (residual / p.max_residual_px).powi(2));
        Some(Scored {
            ellipse: e,
            score: score.clamp(0.0, 1.0),
        })
    }
}

/// The widest bead-spacing gap the second grouping uses, px.
const MAX_BEAD_GAP_PX: f64 = 200.0;
/// A fit is refused when its points spread across it less than this times its b/a
/// ([`spread_ratio`]): a full ellipse's points give 1, a 180° arc at least 0.43.
const COLLINEAR_SPREAD: f64 = 0.3;
/// A fit is refused when more than this share of its interior samples is clipped white.
const MAX_INTERIOR_WHITE: f64 = 0.5;

/// √(λmin/λmax) of the points' covariance: b/a for points spread evenly around an ellipse,
/// 0 for points on a line.
fn spread_ratio(pts: &[[f64; 2]]) -> f64 {
    let n = pts.len() as f64;
    if n < 2.0 {
        return 0.0;
    }
    let (mu, mv) = pts
        .iter()
        .fold((0.0, 0.0), |(a, b), q| (a + q[0] / n, b + q[1] / n));
    let (mut suu, mut svv, mut suv) = (0.0, 0.0, 0.0);
    for q in pts {
        let (du, dv) = (q[0] - mu, q[1] - mv);
        suu += du * du;
        svv += dv * dv;
        suv += du * dv;
    }
    let tr = 0.5 * (suu + svv);
    let d = (0.25 * (suu - svv).powi(2) + suv * suv).sqrt();
    let (hi, lo) = (tr + d, (tr - d).max(0.0));
    if hi <= 0.0 {
        0.0
    } else {
        (lo / hi).sqrt()
    }
}

/// The candidates of single-linkage grouping on bounding-box gaps up to `gap` px (high zoom:
/// separate beads); a group's large members also stand alone (the ring with a distractor
/// grouped beside it).
fn group(comps: &[Component], gap: f64, min_semi_major: f64) -> Vec<Vec<usize>> {
    let k = comps.len();
    let mut parent: Vec<usize> = (0..k).collect();
    fn find(parent: &mut [usize], mut i: usize) -> usize {
        while parent[i] != i {
            parent[i] = parent[parent[i]];
            i = parent[i];
        }
        i
    }
    for i in 0..k {
        for j in i + 1..k {
            if bbox_gap(&comps[i].bbox, &comps[j].bbox) <= gap {
                let (ri, rj) = (find(&mut parent, i), find(&mut parent, j));
                parent[ri] = rj;
            }
        }
    }
    let mut groups: std::collections::BTreeMap<usize, Vec<usize>> = Default::default();
    for i in 0..k {
        let root = find(&mut parent, i);
        groups.entry(root).or_default().push(i);
    }
    let mut candidates: Vec<Vec<usize>> = Vec::new();
    for members in groups.into_values() {
        if members.len() > 1 {
            for &m in &members {
                let b = comps[m].bbox;
                let size = (b[2] - b[0]).max(b[3] - b[1]) as f64 + 1.0;
                if size >= 2.0 * min_semi_major {
                    candidates.push(vec![m]);
                }
            }
        }
        candidates.push(members);
    }
    candidates
}

/// The gap between two inclusive bounding boxes, px (negative when they overlap).
fn bbox_gap(a: &[usize; 4], b: &[usize; 4]) -> f64 {
    let gx = (b[0] as f64 - a[2] as f64).max(a[0] as f64 - b[2] as f64) - 1.0;
    let gy = (b[1] as f64 - a[3] as f64).max(a[1] as f64 - b[3] as f64) - 1.0;
    gx.max(gy)
}

/// The second grouping's gap: 1.5 bead spacings. From the expected a and the LED count when
/// both are known; else from the median nearest-neighbour distance of the small components (at
/// most 4 times the median area), when there are at least 6.
fn bead_gap(comps: &[Component], expect_a: Option<f64>, leds: u32) -> Option<f64> {
    if let (Some(a), true) = (expect_a, leds > 0) {
        return (a.is_finite() && a > 0.0).then(|| 1.5 * std::f64::consts::TAU * a / leds as f64);
    }
    // Beads are the small components: at most 4 times the median area.
    let mut areas: Vec<usize> = comps.iter().map(|c| c.area).collect();
    areas.sort_unstable();
    let median = *areas.get(areas.len() / 2)?;
    let beads: Vec<[f64; 2]> = comps
        .iter()
        .filter(|c| c.area <= 4 * median)
        .map(|c| {
            [
                0.5 * (c.bbox[0] + c.bbox[2]) as f64,
                0.5 * (c.bbox[1] + c.bbox[3]) as f64,
            ]
        })
        .collect();
    if beads.len() < 6 {
        return None;
    }
    let mut nn: Vec<f64> = beads
        .iter()
        .enumerate()
        .map(|(i, p)| {
            beads
                .iter()
                .enumerate()
                .filter(|&(j, _)| j != i)
                .map(|(_, q)| (p[0] - q[0]).hypot(p[1] - q[1]))
                .fold(f64::INFINITY, f64::min)
        })
        .collect();
    nn.sort_by(f64::total_cmp);
    let spacing = nn[nn.len() / 2];
    let gap = 1.5 * spacing;
    // Limited by the expected ring when there is one: no more than a sixth of its circumference.
    Some(match expect_a {
        Some(a) if a.is_finite() && a > 0.0 => gap.min(std::f64::consts::TAU * a / 6.0),
        _ => gap,
    })
}

/// √((x/a)² + (y/b)²) of `q` in `e`'s axes: 1 on the ellipse.
fn norm_radius(e: &Ellipse, q: &[f64; 2]) -> f64 {
    let (sin, cos) = e.phi.sin_cos();
    let (du, dv) = (q[0] - e.u, q[1] - e.v);
    let x = cos * du + sin * dv;
    let y = -sin * du + cos * dv;
    (x / e.a).hypot(y / e.b)
}

/// Mean of the outer and inner contour fits; φ averaged on the doubled angle (period π),
/// weighted by eccentricity so a near-circle's meaningless φ does not pull.
fn average(o: &Ellipse, i: &Ellipse) -> Ellipse {
    let wo = (o.a - o.b) / o.a + 1e-9;
    let wi = (i.a - i.b) / i.a + 1e-9;
    let c = wo * (2.0 * o.phi).cos() + wi * (2.0 * i.phi).cos();
    let s = wo * (2.0 * o.phi).sin() + wi * (2.0 * i.phi).sin();
    Ellipse::normalised(
        0.5 * (o.u + i.u),
        0.5 * (o.v + i.v),
        0.5 * (o.a + i.a),
        0.5 * (o.b + i.b),
        0.5 * s.atan2(c),
    )
}

/// 8-connected components of `mask` with at least `min_area` pixels, largest first, at most
/// `max_count`; each with its contour: pixels with a 4-neighbour in the background (the image
/// edge does not count, so a ring cut by the ROI border gains no straight contour along it).
fn components(
    mask: &[u8],
    w: usize,
    h: usize,
    min_area: usize,
    max_count: usize,
) -> Vec<Component> {
    let mut label = vec![u32::MAX; w * h];
    let mut comps: Vec<Component> = Vec::new();
    let mut stack: Vec<usize> = Vec::new();
    for start in 0..w * h {
        if mask[start] == 0 || label[start] != u32::MAX {
            continue;
        }
        let id = comps.len() as u32;
        let mut c = Component {
            area: 0,
            bbox: [usize::MAX, usize::MAX, 0, 0],
            contour: Vec::new(),
        };
        label[start] = id;
        stack.push(start);
        while let Some(i) = stack.pop() {
            let (x, y) = (i % w, i / w);
            c.area += 1;
            c.bbox = [
                c.bbox[0].min(x),
                c.bbox[1].min(y),
                c.bbox[2].max(x),
                c.bbox[3].max(y),
            ];
            let edge = (x > 0 && mask[i - 1] == 0)
                || (x + 1 < w && mask[i + 1] == 0)
                || (y > 0 && mask[i - w] == 0)
                || (y + 1 < h && mask[i + w] == 0);
            if edge {
                c.contour.push([x as f64 + 0.5, y as f64 + 0.5]);
            }
            for j in neighbours8(x, y, w, h) {
                if mask[j] != 0 && label[j] == u32::MAX {
                    label[j] = id;
                    stack.push(j);
                }
            }
        }
        comps.push(c);
    }
    comps.retain(|c| c.area >= min_area);
    comps.sort_by_key(|c| std::cmp::Reverse(c.area));
    comps.truncate(max_count);
    comps
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Dark scene (camera brightness low, §III-E) with sensor noise.
    fn dark(w: u32, h: u32, seed: u64) -> RgbImage {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        RgbImage::from_fn(w, h, |_, _| {
            let n: u8 = rng.gen_range(0..12);
            image::Rgb([8 + n, 10 + n, 9 + n])
        })
    }

    /// Cluttered scene: rectangles of sky, walls, foliage (dim, weakly green), bright windows.
    fn cluttered(w: u32, h: u32, seed: u64) -> RgbImage {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut img = dark(w, h, seed + 1);
        let palette = [
            [120u8, 160, 220],
            [90, 90, 95],
            [130, 95, 60],
            [60, 95, 55],
            [200, 200, 190],
            [250, 250, 250],
            [40, 70, 40],
        ];
        for _ in 0..40 {
            let c = palette[rng.gen_range(0..palette.len())];
            let (x0, y0) = (rng.gen_range(0..w), rng.gen_range(0..h));
            let (rw, rh) = (rng.gen_range(5..w / 3), rng.gen_range(5..h / 3));
            for y in y0..(y0 + rh).min(h) {
                for x in x0..(x0 + rw).min(w) {
                    let n = rng.gen_range(0..16) as i16 - 8;
                    let px = c.map(|v| (v as i16 + n).clamp(0, 255) as u8);
                    img.put_pixel(x, y, image::Rgb(px));
                }
            }
        }
        img
    }

    /// Draws LED beads evenly spaced in parametric angle over [t0, t1) on `e`, each a saturated
    /// core of radius `core` px with a green Gaussian glow of σ = `glow` px, added to the image.
    fn draw_ring(
        img: &mut RgbImage,
        e: &Ellipse,
        beads: usize,
        core: f64,
        glow: f64,
        arc: (f64, f64),
    ) {
        let (sin, cos) = e.phi.sin_cos();
        let reach = core + 3.0 * glow;
        for k in 0..beads {
            let t = arc.0 + (arc.1 - arc.0) * k as f64 / beads as f64;
            let (x, y) = (e.a * t.cos(), e.b * t.sin());
            let (cu, cv) = (e.u + cos * x - sin * y, e.v + sin * x + cos * y);
            let (u0, u1) = (
                (cu - reach).floor().max(0.0) as u32,
                (cu + reach).ceil() as u32,
            );
            let (v0, v1) = (
                (cv - reach).floor().max(0.0) as u32,
                (cv + reach).ceil() as u32,
            );
            for py in v0..v1.min(img.height()) {
                for px in u0..u1.min(img.width()) {
                    let d = (px as f64 + 0.5 - cu).hypot(py as f64 + 0.5 - cv);
                    let p = img.get_pixel_mut(px, py);
                    if d <= core {
                        *p = image::Rgb([255, 255, 255]);
                        continue;
                    }
                    let gl = (-(d - core).powi(2) / (2.0 * glow * glow)).exp();
                    let add = [60.0 * gl, 300.0 * gl, 80.0 * gl];
                    for (ch, extra) in p.0.iter_mut().zip(add) {
                        *ch = (*ch as f64 + extra).min(255.0) as u8;
                    }
                }
            }
        }
    }

    fn fill_disc(img: &mut RgbImage, cu: f64, cv: f64, r: f64, c: [u8; 3]) {
        for y in 0..img.height() {
            for x in 0..img.width() {
                if (x as f64 + 0.5 - cu).hypot(y as f64 + 0.5 - cv) <= r {
                    img.put_pixel(x, y, image::Rgb(c));
                }
            }
        }
    }

    fn fill_rect(img: &mut RgbImage, x0: u32, y0: u32, w: u32, h: u32, c: [u8; 3]) {
        for y in y0..y0 + h {
            for x in x0..x0 + w {
                img.put_pixel(x, y, image::Rgb(c));
            }
        }
    }

    fn detector() -> TraditionalDetector {
        TraditionalDetector::new(TraditionalParams::default()).unwrap()
    }

    const FULL: (f64, f64) = (0.0, std::f64::consts::TAU);

    fn assert_close(d: &Detection, truth: &Ellipse, what: &str) {
        let e = &d.ellipse;
        let dc = (e.u - truth.u).hypot(e.v - truth.v);
        eprintln!(
            "{what}: centre error {dc:.2} px, a error {:+.2} px, score {:.3}",
            e.a - truth.a,
            d.score
        );
        assert!(
            dc <= 2.0,
            "{what}: centre off by {dc} px: {e:?} vs {truth:?}"
        );
        assert!(
            (e.a - truth.a).abs() <= 3.0,
            "{what}: a = {} vs {}",
            e.a,
            truth.a
        );
        assert!((0.0..=1.0).contains(&d.score), "{what}: score {}", d.score);
    }

    #[test]
    fn low_zoom_annulus_on_dark() {
        let truth = Ellipse::normalised(200.3, 251.7, 20.0, 15.0, 0.3);
        let mut img = dark(448, 448, 1);
        draw_ring(&mut img, &truth, 24, 1.0, 1.5, FULL);
        let d = detector().detect(&img).expect("ring not found");
        assert_close(&d, &truth, "low zoom");
    }

    #[test]
    fn high_zoom_beads_on_dark() {
        let truth = Ellipse::normalised(230.0, 215.0, 150.0, 110.0, -0.4);
        let mut img = dark(448, 448, 2);
        draw_ring(&mut img, &truth, 60, 2.5, 2.0, FULL);
        let d = detector().detect(&img).expect("ring not found");
        assert_close(&d, &truth, "high zoom");
    }

    /// A close ring of 24 separate beads, 30 px apart at the major axis's ends (bounding boxes
    /// 20–25 px apart, beyond the 12-px grouping): the default grouping alone misses it; the
    /// second grouping finds it within `assert_close`'s tolerances, from the beads' own spacing,
    /// and from the CNN's expected a with `ring_leds` set.
    #[test]
    fn separate_beads_are_grouped_by_their_spacing() {
        let truth = Ellipse::normalised(224.0, 230.0, 120.0, 95.0, 0.3);
        let mut img = dark(448, 448, 5);
        draw_ring(&mut img, &truth, 24, 2.5, 1.5, FULL);
        let d = detector()
            .detect(&img)
            .expect("found from the beads' own spacing");
        assert_close(&d, &truth, "own spacing");
        let mut p = TraditionalParams {
            ring_leds: 24,
            ..TraditionalParams::default()
        };
        let mut det = TraditionalDetector::new(p.clone()).unwrap();
        let d = det
            .detect_expecting(&img, Some(100.0))
            .expect("found from the expected size");
        assert_close(&d, &truth, "expected size");
        // Without the second grouping (its gap no wider than the first), nothing fits.
        let comps = {
            let mask = det.colour_mask(&img);
            let m = morph(&morph(&mask, 448, 448, 1, true), 448, 448, 1, false);
            components(&m, 448, 448, 3, 256)
        };
        p.ring_leds = 0;
        let gap = bead_gap(&comps, None, 0).expect("24 beads give a spacing");
        assert!(gap > 2.0 * p.group_gap_px, "gap {gap}");
        let singles = group(&comps, p.group_gap_px, p.min_semi_major_px);
        assert!(singles.iter().all(|c| c.len() <= 2), "{singles:?}");
    }

    /// A lamp (a clipped white disc in a green halo, a navigation light or one bead close up)
    /// looks like a small annulus to the mask; its white interior refuses it. The same halo
    /// around a dark hole (a small ring) is kept.
    #[test]
    fn a_lamp_with_a_white_core_is_not_a_ring() {
        let mut img = dark(200, 200, 6);
        fill_disc(&mut img, 100.0, 100.0, 16.0, [40, 230, 70]);
        fill_disc(&mut img, 100.0, 100.0, 11.0, [255, 255, 255]);
        assert!(detector().detect(&img).is_none(), "a lamp taken for a ring");
        fill_disc(&mut img, 100.0, 100.0, 11.0, [12, 14, 12]);
        let d = detector().detect(&img).expect("the small ring");
        assert!((d.ellipse.a - 13.5).abs() < 2.0, "{:?}", d.ellipse);
    }

    /// The spread measure behind the collinearity refusal: b/a for a whole ellipse's points
    /// (to 1e-3), at least 0.43·b/a for any 180° arc of it, under 0.01 for points on a line.
    #[test]
    fn the_spread_of_points_is_their_ellipse_b_over_a() {
        let e = Ellipse::normalised(50.0, 60.0, 40.0, 16.0, 0.7);
        let on = |t0: f64, span: f64| -> Vec<[f64; 2]> {
            let (s, c) = e.phi.sin_cos();
            (0..400)
                .map(|i| {
                    let t = t0 + span * i as f64 / 400.0;
                    let (x, y) = (e.a * t.cos(), e.b * t.sin());
                    [e.u + c * x - s * y, e.v + s * x + c * y]
                })
                .collect()
        };
        let ratio = e.b / e.a;
        assert!((spread_ratio(&on(0.0, std::f64::consts::TAU)) - ratio).abs() < 1e-3);
        for k in 0..12 {
            let t0 = k as f64 * std::f64::consts::TAU / 12.0;
            let r = spread_ratio(&on(t0, std::f64::consts::PI));
            assert!(
                r >= 0.43 * ratio && r >= COLLINEAR_SPREAD * ratio,
                "t0 {t0}: {r}"
            );
        }
        let line: Vec<[f64; 2]> = (0..10)
            .map(|i| [3.0 * i as f64, 2.0 * i as f64 + 1.0])
            .collect();
        assert!(spread_ratio(&line) < 0.01);
    }

    #[test]
    fn ring_on_cluttered_background() {
        for (seed, truth) in [
            (3, Ellipse::normalised(224.0, 224.0, 60.0, 35.0, 0.1)),
            (4, Ellipse::normalised(150.0, 290.0, 35.0, 30.0, 1.2)),
            (5, Ellipse::normalised(260.0, 200.0, 100.0, 60.0, -1.0)),
        ] {
            let mut img = cluttered(448, 448, seed);
            draw_ring(&mut img, &truth, 48, 1.5, 1.8, FULL);
            let d = detector()
                .detect(&img)
                .unwrap_or_else(|| panic!("seed {seed}: not found"));
            assert_close(&d, &truth, &format!("cluttered seed {seed}"));
        }
    }

    #[test]
    fn occluded_ring_arc() {
        // Three quarters of the ring visible (§III-C's arcs): still found, still centred.
        let truth = Ellipse::normalised(224.0, 224.0, 70.0, 50.0, 0.2);
        let mut img = dark(448, 448, 6);
        draw_ring(
            &mut img,
            &truth,
            36,
            1.5,
            1.8,
            (-0.5, -0.5 + 1.5 * std::f64::consts::PI),
        );
        let d = detector().detect(&img).expect("arc not found");
        assert_close(&d, &truth, "arc");
    }

    #[test]
    fn no_ring_gives_none() {
        for seed in 10..14 {
            assert!(detector().detect(&dark(448, 448, seed)).is_none());
            let det = detector().detect(&cluttered(448, 448, seed));
            assert!(det.is_none(), "seed {seed}: false detection {det:?}");
        }
    }

    #[test]
    fn green_distractors_rejected_or_lower() {
        let green = [40u8, 230, 50];
        let mut only = cluttered(448, 448, 20);
        fill_disc(&mut only, 120.0, 120.0, 30.0, green);
        fill_rect(&mut only, 280, 300, 90, 50, green);
        let distractor = detector().detect(&only);

        let truth = Ellipse::normalised(300.0, 150.0, 50.0, 40.0, 0.5);
        let mut with_ring = only.clone();
        draw_ring(&mut with_ring, &truth, 40, 1.5, 1.8, FULL);
        let d = detector()
            .detect(&with_ring)
            .expect("ring not found beside distractors");
        assert_close(&d, &truth, "ring beside distractors");
        if let Some(x) = distractor {
            assert!(x.score < d.score, "distractor {x:?} scored ≥ ring {d:?}");
        }
    }

    #[test]
    fn params_validated_with_field_names() {
        assert!(TraditionalDetector::new(TraditionalParams::default()).is_ok());
        let cases: Vec<(TraditionalParams, &str)> = vec![
            (
                TraditionalParams {
                    min_axis_ratio: 0.0,
                    ..Default::default()
                },
                "min_axis_ratio",
            ),
            (
                TraditionalParams {
                    max_semi_major_px: 3.0,
                    ..Default::default()
                },
                "max_semi_major_px",
            ),
            (
                TraditionalParams {
                    min_coverage: 1.5,
                    ..Default::default()
                },
                "min_coverage",
            ),
            (
                TraditionalParams {
                    max_residual_px: f64::NAN,
                    ..Default::default()
                },
                "max_residual_px",
            ),
            (
                TraditionalParams {
                    close_radius_px: 11,
                    ..Default::default()
                },
                "close_radius_px",
            ),
            (
                TraditionalParams {
                    min_contour_points: 4,
                    ..Default::default()
                },
                "min_contour_points",
            ),
        ];
        for (p, field) in cases {
            let msg = TraditionalDetector::new(p).unwrap_err().to_string();
            assert!(msg.contains(field), "message {msg:?} does not name {field}");
        }
    }

    #[test]
    fn params_serde_defaults_and_unknown_fields() {
        let p: TraditionalParams = serde_json::from_str(r#"{"green_min": 90}"#).unwrap();
        assert_eq!(
            p,
            TraditionalParams {
                green_min: 90,
                ..Default::default()
            }
        );
        assert!(serde_json::from_str::<TraditionalParams>(r#"{"green_mn": 90}"#).is_err());
        let back: TraditionalParams =
            serde_json::from_str(&serde_json::to_string(&p).unwrap()).unwrap();
        assert_eq!(back, p);
    }

    /// The definition, written plainly: the OR or AND over the window's in-image pixels.
    fn morph_by_definition(mask: &[u8], w: usize, h: usize, r: usize, grow: bool) -> Vec<u8> {
        let mut out = vec![0u8; w * h];
        for y in 0..h {
            for x in 0..w {
                let mut window = (y.saturating_sub(r)..=(y + r).min(h - 1)).flat_map(|yy| {
                    (x.saturating_sub(r)..=(x + r).min(w - 1)).map(move |xx| mask[yy * w + xx])
                });
                let on = if grow {
                    window.any(|m| m == 1)
                } else {
                    window.all(|m| m == 1)
                };
                out[y * w + x] = on as u8;
            }
        }
        out
    }

    #[test]
    fn morph_is_the_windowed_or_and_and_with_the_image_edge_clipped() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let sizes = [
            (1, 1),
            (1, 7),
            (7, 1),
            (2, 5),
            (3, 3),
            (9, 4),
            (31, 17),
            (64, 48),
        ];
        for &(w, h) in &sizes {
            for density in [0.1, 0.5, 0.9] {
                let mask: Vec<u8> = (0..w * h).map(|_| rng.gen_bool(density) as u8).collect();
                for r in 0..=4 {
                    for grow in [true, false] {
                        assert_eq!(
                            morph(&mask, w, h, r, grow),
                            morph_by_definition(&mask, w, h, r, grow),
                            "{w}x{h}, density {density}, r {r}, grow {grow}"
                        );
                    }
                }
            }
        }
        // Erosion keeps a shape that touches the edge; dilation does not wrap across rows.
        let (w, h) = (6, 3);
        let mut mask = vec![0u8; w * h];
        mask[w - 1] = 1; // top-right corner
        let grown = morph(&mask, w, h, 1, true);
        assert_eq!(grown[w], 0, "the next row's first pixel is not a neighbour");
        assert_eq!(morph(&vec![1u8; w * h], w, h, 2, false), vec![1u8; w * h]);
    }

    #[test]
    fn tiny_and_uniform_images_do_not_panic() {
        let mut d = detector();
        assert!(d.detect(&RgbImage::new(1, 1)).is_none());
        assert!(d.detect(&RgbImage::new(0, 0)).is_none());
        assert!(d
            .detect(&RgbImage::from_pixel(64, 64, image::Rgb([40, 250, 40])))
            .is_none());
        assert!(d
            .detect(&RgbImage::from_pixel(64, 64, image::Rgb([255, 255, 255])))
            .is_none());
    }

    /// Timing figure (never asserted): `cargo test --release --lib traditional -- --ignored --nocapture`.
    #[test]
    #[ignore]
    fn timing_448_roi() {
        let truth = Ellipse::normalised(224.0, 224.0, 60.0, 35.0, 0.1);
        let mut img = cluttered(448, 448, 3);
        draw_ring(&mut img, &truth, 48, 1.5, 1.8, FULL);
        let mut full = cluttered(1920, 1080, 7);
        draw_ring(
            &mut full,
            &truth.translated(800.0, 300.0),
            48,
            1.5,
            1.8,
            FULL,
        );
        let mut d = detector();
        for (name, im, reps) in [("448x448 ROI", &img, 200), ("1920x1080 frame", &full, 20)] {
            let t = std::time::Instant::now();
            for _ in 0..reps {
                std::hint::black_box(d.detect(im));
            }
            let ms = t.elapsed().as_secs_f64() * 1e3 / reps as f64;
            println!("traditional detector, {name}: {ms:.3} ms per image");
        }
    }
}
