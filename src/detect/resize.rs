//! The CNN's input resize: the training contract's anti-aliased bilinear (triangle) filter, with
//! the same taps and the same 8-bit fixed-point rounding as the Pillow resize the training code
//! uses (models/train/dataset.py), so tract sees the bytes the network was trained on.
//!
//! Written here rather than taken from `image::imageops::resize` because that one differs from
//! the training resize by up to a few levels and costs ~2.8 ms for 448 → 128 px (measured by
//! `ptzloc bench`), more than half the CNN's time budget; this one is a plain separable filter
//! with precomputed integer taps.

use crate::types::RgbImage;

/// Fixed-point fraction bits of the taps (32 bits less 8 for the pixel and 2 for headroom).
const PRECISION_BITS: u32 = 22;

/// Taps of one output pixel: the first input index and the integer weights.
struct Taps {
    start: usize,
    weights: Vec<i32>,
}

/// The filter's taps for resizing `input` samples to `output` samples: triangle of half-width
/// max(scale, 1) around each output pixel's centre, normalised, then rounded to fixed point.
fn taps(input: usize, output: usize) -> Vec<Taps> {
    let scale = input as f64 / output as f64;
    let filter_scale = scale.max(1.0);
    let support = filter_scale; // the triangle's support is 1 at scale 1
    (0..output)
        .map(|i| {
            let centre = (i as f64 + 0.5) * scale;
            let lo = ((centre - support + 0.5).floor() as isize).max(0) as usize;
            let hi = ((centre + support + 0.5).floor() as isize).min(input as isize) as usize;
            let w: Vec<f64> = (lo..hi)
                .map(|x| {
                    let t = ((x as f64 - centre + 0.5) / filter_scale).abs();
                    (1.0 - t).max(0.0)
                })
                .collect();
            let sum: f64 = w.iter().sum();
            let one = (1i64 << PRECISION_BITS) as f64;
            let weights = w
                .iter()
                .map(|&k| {
                    let k = if sum > 0.0 { k / sum } else { 0.0 };
                    // Round half away from zero, as the reference does.
                    if k < 0.0 {
                        (k * one - 0.5) as i32
                    } else {
                        (k * one + 0.5) as i32
                    }
                })
                .collect();
            Taps { start: lo, weights }
        })
        .collect()
}

fn clip8(acc: i32) -> u8 {
    (acc >> PRECISION_BITS).clamp(0, 255) as u8
}

/// Resizes `img` to `w`×`h`: a horizontal pass into 8-bit rows, then a vertical pass.
///
/// Accumulators are i32, as in the reference: the weights of one pixel sum to 2^22 within a few
/// units, so 255 · that sum plus the rounding half stays below 2^30. The vertical pass adds whole
/// rows tap by tap (the compiler vectorises it); integer sums in any order are the same bytes.
pub fn resize_bilinear_aa(img: &RgbImage, w: u32, h: u32) -> RgbImage {
    let (iw, ih) = (img.width() as usize, img.height() as usize);
    let (w, h) = (w as usize, h as usize);
    let src = img.as_raw();
    // Bytes per input row and per output row.
    let (src_row, row) = (iw * 3, w * 3);
    let half = 1i32 << (PRECISION_BITS - 1);
    let tx = taps(iw, w);
    let ty = taps(ih, h);
    // Horizontal pass, only over the rows some output row needs.
    let row_lo = ty.first().map_or(0, |t| t.start);
    let row_hi = ty
        .last()
        .map_or(0, |t| t.start + t.weights.len())
        .max(row_lo);
    let mut mid = vec![0u8; (row_hi - row_lo) * row];
    for (srow, drow) in src[row_lo * src_row..row_hi * src_row]
        .chunks_exact(src_row)
        .zip(mid.chunks_exact_mut(row))
    {
        for (t, d) in tx.iter().zip(drow.chunks_exact_mut(3)) {
            let span = &srow[t.start * 3..(t.start + t.weights.len()) * 3];
            let mut acc = [half; 3];
            for (p, &wt) in span.chunks_exact(3).zip(&t.weights) {
                acc[0] += p[0] as i32 * wt;
                acc[1] += p[1] as i32 * wt;
                acc[2] += p[2] as i32 * wt;
            }
            d[0] = clip8(acc[0]);
            d[1] = clip8(acc[1]);
            d[2] = clip8(acc[2]);
        }
    }
    // Vertical pass: each output row is the weighted sum of its taps' rows.
    let mut out = vec![0u8; h * row];
    let mut acc = vec![0i32; row];
    for (t, drow) in ty.iter().zip(out.chunks_exact_mut(row)) {
        acc.fill(half);
        let taps_rows = mid[(t.start - row_lo) * row..].chunks_exact(row);
        for (&wt, mrow) in t.weights.iter().zip(taps_rows) {
            for (a, &m) in acc.iter_mut().zip(mrow) {
                *a += m as i32 * wt;
            }
        }
        for (d, &a) in drow.iter_mut().zip(&acc) {
            *d = clip8(a);
        }
    }
    RgbImage::from_raw(w as u32, h as u32, out).expect("buffer matches the size")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn taps_sum_to_one_and_cover_the_input() {
        for (i, o) in [(448, 128), (299, 128), (448, 448), (100, 300)] {
            let t = taps(i, o);
            assert_eq!(t.len(), o);
            for tp in &t {
                let s: i64 = tp.weights.iter().map(|&w| w as i64).sum();
                // Each weight is rounded: the sum is within one unit per tap of 2^22.
                assert!(
                    (s - (1 << PRECISION_BITS)).abs() <= tp.weights.len() as i64,
                    "{i}->{o}: {s}"
                );
                assert!(tp.start + tp.weights.len() <= i);
            }
        }
    }

    #[test]
    fn a_flat_image_stays_flat_and_same_size_is_identity() {
        let img = RgbImage::from_pixel(448, 448, image::Rgb([10, 200, 255]));
        let small = resize_bilinear_aa(&img, 128, 128);
        assert!(small.pixels().all(|p| p.0 == [10, 200, 255]));
        let mut grad = RgbImage::new(64, 64);
        for (x, y, p) in grad.enumerate_pixels_mut() {
            p.0 = [(x * 4) as u8, (y * 4) as u8, 7];
        }
        assert_eq!(resize_bilinear_aa(&grad, 64, 64), grad);
    }
}
