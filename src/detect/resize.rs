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

/// The taps of every output pixel padded to one length `k` (zero weights where a pixel has
/// fewer), each window moved to fit inside the input: `starts[i]` and `weights[i*k..(i+1)*k]`.
/// Zero weights add nothing to an integer sum, so the bytes are those of the unpadded taps.
fn padded_taps(input: usize, output: usize) -> (usize, Vec<usize>, Vec<i32>) {
    let t = taps(input, output);
    // Rounded up to a length `horizontal` has a compiled form for (448 -> 128 px has 7 taps).
    let most = t.iter().map(|t| t.weights.len()).max().unwrap_or(0);
    let k = match most {
        0..=4 => 4,
        5..=8 => 8,
        9..=16 => 16,
        n => n,
    }
    .min(input);
    let mut starts = Vec::with_capacity(output);
    let mut weights = vec![0i32; output * k];
    for (i, tp) in t.iter().enumerate() {
        let start = tp.start.min(input - k);
        let shift = tp.start - start;
        weights[i * k + shift..i * k + shift + tp.weights.len()].copy_from_slice(&tp.weights);
        starts.push(start);
    }
    (k, starts, weights)
}

/// The horizontal pass over interleaved RGB rows: `dst[y][x][c] = Σ_j src[y][start_x + j][c] ·
/// w[x][j]`, rounded to 8 bits. `K` is the padded tap count when known at compile time (the
/// tap loop then unrolls), 0 for any other count (`k`).
fn horizontal<const K: usize>(
    src: &[u8],
    iw: usize,
    dst: &mut [u8],
    w: usize,
    k: usize,
    starts: &[usize],
    weights: &[i32],
) {
    let half = 1i32 << (PRECISION_BITS - 1);
    let k = if K > 0 { K } else { k };
    for (srow, drow) in src.chunks_exact(iw * 3).zip(dst.chunks_exact_mut(w * 3)) {
        for ((d, &s), wt) in drow
            .chunks_exact_mut(3)
            .zip(starts)
            .zip(weights.chunks_exact(k))
        {
            let span = &srow[s * 3..(s + k) * 3];
            let mut acc = [half; 3];
            for (p, &wt) in span.chunks_exact(3).zip(wt) {
                acc[0] += p[0] as i32 * wt;
                acc[1] += p[1] as i32 * wt;
                acc[2] += p[2] as i32 * wt;
            }
            d[0] = clip8(acc[0]);
            d[1] = clip8(acc[1]);
            d[2] = clip8(acc[2]);
        }
    }
}

/// Resizes `img` to `w`×`h` into an interleaved RGB buffer: a horizontal pass into 8-bit rows,
/// then a vertical pass.
///
/// Accumulators are i32, as in the reference: the weights of one pixel sum to 2^22 within a few
/// units, so 255 · that sum plus the rounding half stays below 2^30. The vertical pass adds whole
/// rows tap by tap (the compiler vectorises it); integer sums in any order are the same bytes.
fn resize_rgb(img: &RgbImage, w: usize, h: usize) -> Vec<u8> {
    let (iw, ih) = (img.width() as usize, img.height() as usize);
    if iw == 0 || ih == 0 || w == 0 || h == 0 {
        return vec![0; w * h * 3];
    }
    let src = img.as_raw();
    let row = w * 3;
    let half = 1i32 << (PRECISION_BITS - 1);
    let (kx, sx, wx) = padded_taps(iw, w);
    let ty = taps(ih, h);
    // Horizontal pass, only over the rows some output row needs.
    let row_lo = ty.first().map_or(0, |t| t.start);
    let row_hi = ty
        .last()
        .map_or(0, |t| t.start + t.weights.len())
        .max(row_lo);
    let rows = &src[row_lo * iw * 3..row_hi * iw * 3];
    let mut mid = vec![0u8; (row_hi - row_lo) * row];
    match kx {
        4 => horizontal::<4>(rows, iw, &mut mid, w, kx, &sx, &wx),
        8 => horizontal::<8>(rows, iw, &mut mid, w, kx, &sx, &wx),
        16 => horizontal::<16>(rows, iw, &mut mid, w, kx, &sx, &wx),
        _ => horizontal::<0>(rows, iw, &mut mid, w, kx, &sx, &wx),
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
    out
}

/// Resizes `img` to `w`×`h` (the training contract's filter, see the module's note).
pub fn resize_bilinear_aa(img: &RgbImage, w: u32, h: u32) -> RgbImage {
    let out = resize_rgb(img, w as usize, h as usize);
    RgbImage::from_raw(w, h, out).expect("buffer matches the size")
}

/// [`resize_bilinear_aa`] split into three planes (the channels in order, each `w*h` bytes, row
/// by row), the layout of the network's input tensor.
pub fn resize_planar(img: &RgbImage, w: u32, h: u32) -> [Vec<u8>; 3] {
    // At scale 1 the filter is the identity (one tap of weight 1): split the image as it is.
    let rgb = if img.dimensions() == (w, h) {
        std::borrow::Cow::Borrowed(img.as_raw())
    } else {
        std::borrow::Cow::Owned(resize_rgb(img, w as usize, h as usize))
    };
    let n = rgb.len() / 3;
    let mut planes = [vec![0u8; n], vec![0u8; n], vec![0u8; n]];
    let [r, g, b] = &mut planes;
    for (((p, r), g), b) in rgb.chunks_exact(3).zip(r).zip(g).zip(b) {
        (*r, *g, *b) = (p[0], p[1], p[2]);
    }
    planes
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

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

    /// The filter written out plainly: each output pixel's own taps, channel by channel.
    fn reference(img: &RgbImage, w: u32, h: u32) -> RgbImage {
        let (tx, ty) = (
            taps(img.width() as usize, w as usize),
            taps(img.height() as usize, h as usize),
        );
        let half = 1i32 << (PRECISION_BITS - 1);
        let mid: Vec<Vec<[u8; 3]>> = (0..img.height())
            .map(|y| {
                tx.iter()
                    .map(|t| {
                        let mut px = [0u8; 3];
                        for (c, out) in px.iter_mut().enumerate() {
                            let acc = t.weights.iter().enumerate().fold(half, |a, (j, &wt)| {
                                a + img.get_pixel((t.start + j) as u32, y).0[c] as i32 * wt
                            });
                            *out = clip8(acc);
                        }
                        px
                    })
                    .collect()
            })
            .collect();
        RgbImage::from_fn(w, h, |x, y| {
            let t = &ty[y as usize];
            let mut px = [0u8; 3];
            for (c, out) in px.iter_mut().enumerate() {
                let acc = t.weights.iter().enumerate().fold(half, |a, (j, &wt)| {
                    a + mid[t.start + j][x as usize][c] as i32 * wt
                });
                *out = clip8(acc);
            }
            image::Rgb(px)
        })
    }

    #[test]
    fn padded_planar_passes_give_the_plain_filters_bytes() {
        // Downscales with 8 taps (448 -> 128), other tap counts, upscales, and a tiny input.
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        // 16 taps (900 -> 128 px), more than 16 (2000 -> 64 px) and the identity too.
        for (iw, ih, w, h) in [
            (448, 448, 128, 128),
            (300, 200, 128, 90),
            (200, 200, 50, 50),
            (900, 300, 128, 128),
            (2000, 60, 64, 10),
            (50, 40, 128, 128),
            (7, 5, 3, 2),
            (64, 64, 64, 64),
        ] {
            let img = RgbImage::from_fn(iw, ih, |_, _| image::Rgb(rng.gen()));
            let want = reference(&img, w, h);
            assert_eq!(resize_bilinear_aa(&img, w, h), want, "{iw}x{ih} -> {w}x{h}");
            let planes = resize_planar(&img, w, h);
            for (c, plane) in planes.iter().enumerate() {
                let channel: Vec<u8> = want.pixels().map(|p| p.0[c]).collect();
                assert_eq!(plane, &channel, "{iw}x{ih} -> {w}x{h}, plane {c}");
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
