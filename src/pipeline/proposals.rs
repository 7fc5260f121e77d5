//! Where a lost ring may be, from one cheap pass over the whole frame: the blobs of LED-coloured
//! pixels, ranked. The search runs the network on the best few of them (and on one sliding
//! window in turn) instead of on all fifteen windows of a 1080p frame; the network still decides.
//!
//! The pass looks at every 4th pixel of every other row (an eighth of the frame, converted from
//! the capture format for this and nothing else), marks the
//! 8 × 8-pixel cells holding an LED-coloured pixel (the traditional detector's colour test:
//! the LED channel ≥ `level_min` and that much above both others by `margin`), joins touching
//! cells into blobs and dots closer than `GROUP_GAP_CELLS` into one candidate (a close ring's
//! beads are separate dots; a larger blob is never joined, so a ring beside a green object stays
//! its own candidate), and ranks the candidates by their LED pixels. Candidates wider than
//! `max_extent_px` (a lawn, a green wall) or with fewer than `MIN_SCORE` sampled LED pixels (a
//! speck of noise) are not proposed.

use crate::capture::convert::Pixels;
use crate::detect::cnn::LedColour;

/// Side of a cell of the coarse grid, pixels.
const CELL: usize = 8;
/// The pass samples every 4th pixel of every other row (an eighth of the frame): a ring's rows
/// are sampled every 2 px, its columns every 4 px, enough for the thinnest far annulus (2 px)
/// on its top and bottom arcs.
const SAMPLE_X: usize = 4;
const SAMPLE_Y: usize = 2;
/// Blobs whose bounding boxes are this many cells apart or closer are one candidate (40 px: a
/// 0.3-m ring of 24 beads as large as the zoom rule lets it grow has its beads 34 px apart).
const GROUP_GAP_CELLS: usize = 5;
/// Candidates with fewer LED pixels than this among those sampled are noise (a ring of a = 5 px,
/// 2 px wide, has about 8).
const MIN_SCORE: u32 = 3;
/// A blob at most this many cells a side is a dot (a bead seen close, a small light); only dots
/// are grouped, so a ring is never merged with a larger green thing beside it.
const BEAD_CELLS: usize = 4;
/// At most this many blobs are grouped (the largest); a frame of noise does not cost more.
const MAX_BLOBS: usize = 256;

/// The colour test of the pass.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProposalParams {
    pub colour: LedColour,
    pub level_min: u8,
    pub margin: u8,
    /// Candidates wider or taller than this are not proposed.
    pub max_extent_px: u32,
}

impl Default for ProposalParams {
    fn default() -> Self {
        ProposalParams {
            colour: LedColour::Green,
            level_min: 100,
            margin: 40,
            max_extent_px: 896,
        }
    }
}

impl ProposalParams {
    /// The colour test `cfg` describes: the marker's colour and the traditional detector's
    /// thresholds; candidates up to two search ROIs wide.
    pub fn of(cfg: &crate::config::Config) -> Self {
        ProposalParams {
            colour: cfg.led_colour,
            level_min: cfg.detect.traditional.green_min,
            margin: cfg.detect.traditional.green_margin,
            max_extent_px: 2 * cfg.controller.roi_px,
        }
    }
}

/// A place to look: the centre and half the larger side of the candidate's bounding box, in
/// frame pixels, and its LED pixels counted in the pass (the rank).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Proposal {
    pub u: f64,
    pub v: f64,
    pub radius_px: f64,
    pub score: u32,
}

#[derive(Debug, Clone, Copy)]
struct Blob {
    x0: usize,
    y0: usize,
    x1: usize,
    y1: usize,
    count: u32,
    /// Made of dots only (blobs at most `BEAD_CELLS` a side): a close ring's separate beads.
    beads: bool,
}

impl Blob {
    fn gap_to(&self, o: &Blob) -> usize {
        let dx =
            o.x0.saturating_sub(self.x1)
                .max(self.x0.saturating_sub(o.x1));
        let dy =
            o.y0.saturating_sub(self.y1)
                .max(self.y0.saturating_sub(o.y1));
        dx.max(dy)
    }
    fn join(&mut self, o: &Blob) {
        self.x0 = self.x0.min(o.x0);
        self.y0 = self.y0.min(o.y0);
        self.x1 = self.x1.max(o.x1);
        self.y1 = self.y1.max(o.y1);
        self.count += o.count;
        self.beads &= o.beads;
    }
    fn is_dot(&self) -> bool {
        self.x1 - self.x0 < BEAD_CELLS && self.y1 - self.y0 < BEAD_CELLS
    }
}

/// The candidates of `img`, best first.
pub fn led_blobs(img: &Pixels, p: &ProposalParams) -> Vec<Proposal> {
    let (w, h) = (img.width() as usize, img.height() as usize);
    if w == 0 || h == 0 {
        return Vec::new();
    }
    let (gw, gh) = (w.div_ceil(CELL), h.div_ceil(CELL));
    let mut cells = vec![0u32; gw * gh];
    let (lead, o1, o2) = match p.colour {
        LedColour::Green => (1, 0, 2),
        LedColour::Red => (0, 1, 2),
        LedColour::Blue => (2, 0, 1),
    };
    let (level_min, margin) = (p.level_min, p.margin as i16);
    // Every SAMPLE_X-th pixel of every SAMPLE_Y-th row: the only pixels of the frame converted.
    let sampled = img.subsampled(SAMPLE_X as u32, SAMPLE_Y as u32);
    let sw = sampled.width() as usize;
    let (per_cell_x, per_cell_y) = (CELL / SAMPLE_X, CELL / SAMPLE_Y);
    for (y, row) in sampled.as_raw().chunks_exact(3 * sw).enumerate() {
        let cell_row = &mut cells[(y / per_cell_y) * gw..(y / per_cell_y + 1) * gw];
        for (x, px) in row.chunks_exact(3).enumerate() {
            let led =
                (px[lead] >= level_min) & (px[lead] as i16 - px[o1].max(px[o2]) as i16 >= margin);
            cell_row[x / per_cell_x] += led as u32;
        }
    }
    // Touching cells (8-connected) into blobs: a flood over the coarse grid.
    let mut blobs: Vec<Blob> = Vec::new();
    let mut seen = vec![false; gw * gh];
    let mut stack = Vec::new();
    for start in 0..gw * gh {
        if cells[start] == 0 || seen[start] {
            continue;
        }
        seen[start] = true;
        stack.push(start);
        let mut b = Blob {
            x0: start % gw,
            y0: start / gw,
            x1: start % gw,
            y1: start / gw,
            count: 0,
            beads: true,
        };
        while let Some(i) = stack.pop() {
            let (cx, cy) = (i % gw, i / gw);
            b.join(&Blob {
                x0: cx,
                y0: cy,
                x1: cx,
                y1: cy,
                count: cells[i],
                beads: true,
            });
            for ny in cy.saturating_sub(1)..=(cy + 1).min(gh - 1) {
                for nx in cx.saturating_sub(1)..=(cx + 1).min(gw - 1) {
                    let j = ny * gw + nx;
                    if cells[j] > 0 && !seen[j] {
                        seen[j] = true;
                        stack.push(j);
                    }
                }
            }
        }
        b.beads = b.is_dot();
        blobs.push(b);
    }
    blobs.sort_by_key(|b| std::cmp::Reverse(b.count));
    blobs.truncate(MAX_BLOBS);
    // Near blobs into one candidate, until no two are near (a few passes: the lists are short).
    let mut merged = true;
    while merged {
        merged = false;
        let mut out: Vec<Blob> = Vec::with_capacity(blobs.len());
        for b in blobs {
            // Parts one empty cell apart are one thing (the sparse sampling can split a thin
            // ring); dots are joined across the beads' spacing.
            let near = |o: &&mut Blob| {
                let gap = o.gap_to(&b);
                gap <= 2 || (b.beads && o.beads && gap <= GROUP_GAP_CELLS)
            };
            match out.iter_mut().find(near) {
                Some(o) => {
                    o.join(&b);
                    merged = true;
                }
                None => out.push(b),
            }
        }
        blobs = out;
    }
    let mut out: Vec<Proposal> = blobs
        .iter()
        .filter_map(|b| {
            let (x0, y0) = ((b.x0 * CELL) as f64, (b.y0 * CELL) as f64);
            let (x1, y1) = (
                ((b.x1 + 1) * CELL).min(w) as f64,
                ((b.y1 + 1) * CELL).min(h) as f64,
            );
            let extent = (x1 - x0).max(y1 - y0);
            (extent <= p.max_extent_px as f64 && b.count >= MIN_SCORE).then_some(Proposal {
                u: (x0 + x1) / 2.0,
                v: (y0 + y1) / 2.0,
                radius_px: extent / 2.0,
                score: b.count,
            })
        })
        .collect();
    out.sort_by_key(|p| std::cmp::Reverse(p.score));
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::types::RgbImage;

    fn blobs(img: &RgbImage, p: &ProposalParams) -> Vec<Proposal> {
        led_blobs(&Pixels::from(img.clone()), p)
    }

    fn ring(img: &mut RgbImage, cu: f64, cv: f64, r: f64, beads: usize, bead_r: f64, c: [u8; 3]) {
        for k in 0..beads {
            let t = k as f64 * std::f64::consts::TAU / beads as f64;
            let (bu, bv) = (cu + r * t.cos(), cv + r * t.sin());
            for y in (bv - bead_r).floor() as i64..=(bv + bead_r).ceil() as i64 {
                for x in (bu - bead_r).floor() as i64..=(bu + bead_r).ceil() as i64 {
                    let d = ((x as f64 - bu).powi(2) + (y as f64 - bv).powi(2)).sqrt();
                    if d <= bead_r
                        && (0..img.width() as i64).contains(&x)
                        && (0..img.height() as i64).contains(&y)
                    {
                        img.put_pixel(x as u32, y as u32, image::Rgb(c));
                    }
                }
            }
        }
    }

    /// A far ring (beads merged), a close ring of separate beads and a small green light: each
    /// is one candidate, centred within a cell (8 px) and sized within two cells; the rings
    /// rank above the light; a lawn as wide as the frame is not proposed.
    #[test]
    fn rings_are_one_candidate_each_and_rank_by_their_leds() {
        let mut img = RgbImage::from_pixel(1920, 1080, image::Rgb([40, 45, 40]));
        ring(&mut img, 400.0, 300.0, 12.0, 24, 2.0, [30, 220, 40]);
        ring(&mut img, 1300.0, 600.0, 150.0, 24, 4.0, [30, 220, 40]);
        ring(&mut img, 900.0, 900.0, 0.0, 1, 3.0, [30, 220, 40]);
        let got = blobs(&img, &ProposalParams::default());
        assert_eq!(got.len(), 3, "{got:?}");
        let near = |u: f64, v: f64| {
            got.iter()
                .position(|p| (p.u - u).abs() <= 8.0 && (p.v - v).abs() <= 8.0)
                .unwrap_or_else(|| panic!("nothing at ({u}, {v}): {got:?}"))
        };
        let (far, close, light) = (near(400.0, 300.0), near(1300.0, 600.0), near(900.0, 900.0));
        assert!((got[close].radius_px - 154.0).abs() <= 16.0, "{got:?}");
        assert!((got[far].radius_px - 14.0).abs() <= 16.0, "{got:?}");
        assert!(light > far && light > close, "{got:?}");
        // A lawn: green everywhere in the lower half.
        for y in 700..1080 {
            for x in 0..1920 {
                img.put_pixel(x, y, image::Rgb([40, 180, 50]));
            }
        }
        let got = blobs(&img, &ProposalParams::default());
        assert!(
            got.iter().all(|p| p.v < 700.0),
            "the lawn is no candidate: {got:?}"
        );
    }

    /// A ring beside a larger green object (24 px apart) is its own candidate, not part of
    /// the object's.
    #[test]
    fn a_ring_beside_a_green_object_stays_its_own_candidate() {
        let mut img = RgbImage::from_pixel(1280, 720, image::Rgb([40, 45, 40]));
        ring(&mut img, 500.0, 360.0, 56.0, 24, 3.0, [30, 220, 40]);
        for y in 250..470 {
            for x in 583..800 {
                img.put_pixel(x, y, image::Rgb([50, 200, 60]));
            }
        }
        let got = blobs(&img, &ProposalParams::default());
        assert!(
            got.iter().any(|p| (p.u - 500.0).abs() <= 8.0
                && (p.v - 360.0).abs() <= 8.0
                && (p.radius_px - 59.0).abs() <= 12.0),
            "{got:?}"
        );
    }

    /// Red LEDs are tested on the red channel; a green ring is then nothing.
    #[test]
    fn the_colour_decides_the_channel() {
        let mut img = RgbImage::from_pixel(640, 480, image::Rgb([40, 40, 40]));
        ring(&mut img, 200.0, 200.0, 20.0, 24, 2.0, [230, 40, 30]);
        ring(&mut img, 450.0, 300.0, 20.0, 24, 2.0, [30, 230, 40]);
        let red = ProposalParams {
            colour: LedColour::Red,
            ..ProposalParams::default()
        };
        let got = blobs(&img, &red);
        assert_eq!(got.len(), 1, "{got:?}");
        assert!((got[0].u - 200.0).abs() <= 8.0 && (got[0].v - 200.0).abs() <= 8.0);
        assert!(blobs(&RgbImage::new(0, 0), &red).is_empty());
        assert!(blobs(&RgbImage::new(1, 1), &red).is_empty());
        assert!(blobs(&RgbImage::new(641, 3), &red).is_empty());
    }
}
