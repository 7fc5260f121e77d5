//! Post-processing: background smear along the camera's motion, upsampling of the background,
//! the robot layer, sensor noise and 8-bit quantisation (the JPEG round trip is in `jpeg`).

use std::sync::OnceLock;

use rand::RngCore;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use super::robot::Canvas;
use super::tex::to_u8;

/// Shot-noise variance per 8-bit level of signal, on top of the read noise σ².
const SHOT_VAR_PER_LEVEL: f32 = 0.03;
const NOISE_TABLE_BITS: u32 = 12;

/// Smears `buf` along the image displacement (du, dv) with a box of that length: every pixel
/// averages the pixels on the line segment centred on it. Cost is independent of the length:
/// the image is sheared so each line becomes a row, box-filtered with running sums, and sheared
/// back.
pub(crate) fn motion_blur(buf: &mut [f32], width: usize, height: usize, du: f64, dv: f64) {
    let horizontal = du.abs() >= dv.abs();
    let (mlen, nlen, slope, len) = if horizontal {
        (width, height, dv / du, du.abs())
    } else {
        (height, width, du / dv, dv.abs())
    };
    let taps = len.round() as usize;
    if taps < 2 {
        return;
    }
    let shifts: Vec<i64> = (0..mlen)
        .map(|m| (m as f64 * slope).round() as i64)
        .collect();
    let shift = |m: usize| shifts[m];
    let last = shift(mlen - 1);
    let smin = last.min(0);
    let smax = last.max(0);
    let rows = nlen + (smax - smin) as usize;
    let pix = |m: usize, n: usize| {
        if horizontal {
            n * width + m
        } else {
            m * width + n
        }
    };
    let src: &[f32] = buf;
    // Sheared rows: row r holds the line n = r − smax + shift(m); a fourth channel counts valid
    // samples so segments that leave the image average what is inside.
    let mut sheared = vec![0.0f32; rows * mlen * 4];
    sheared
        .par_chunks_mut(mlen * 4)
        .enumerate()
        .for_each(|(r, row)| {
            let mut prefix = vec![[0.0f32; 4]; mlen + 1];
            for m in 0..mlen {
                let n = r as i64 - smax + shift(m);
                let mut s = prefix[m];
                if n >= 0 && (n as usize) < nlen {
                    let i = pix(m, n as usize) * 3;
                    s[0] += src[i];
                    s[1] += src[i + 1];
                    s[2] += src[i + 2];
                    s[3] += 1.0;
                }
                prefix[m + 1] = s;
            }
            let back = taps / 2;
            for m in 0..mlen {
                let lo = m.saturating_sub(back);
                let hi = (m + taps - back).min(mlen);
                let a = prefix[lo];
                let b = prefix[hi];
                let cnt = (b[3] - a[3]).max(1.0);
                let o = &mut row[m * 4..m * 4 + 4];
                o[0] = (b[0] - a[0]) / cnt;
                o[1] = (b[1] - a[1]) / cnt;
                o[2] = (b[2] - a[2]) / cnt;
                o[3] = 1.0;
            }
        });
    buf.par_chunks_mut(width * 3)
        .enumerate()
        .for_each(|(y, row)| {
            for x in 0..width {
                let (m, n) = if horizontal { (x, y) } else { (y, x) };
                let r = (n as i64 - shift(m) + smax) as usize;
                let s = &sheared[(r * mlen + m) * 4..(r * mlen + m) * 4 + 3];
                row[x * 3..x * 3 + 3].copy_from_slice(s);
            }
        });
}

/// Standard normal quantiles at (i + ½)/4096, by numerically integrating the density once: a
/// table lookup per sample is much cheaper than Box–Muller on two million pixels.
fn normal_table() -> &'static [f32] {
    static TABLE: OnceLock<Vec<f32>> = OnceLock::new();
    TABLE.get_or_init(|| {
        let n = 1usize << NOISE_TABLE_BITS;
        let steps = 200_000;
        let (lo, hi) = (-6.0f64, 6.0f64);
        let h = (hi - lo) / steps as f64;
        let pdf = |x: f64| (-0.5 * x * x).exp() / (2.0 * std::f64::consts::PI).sqrt();
        let mut table = Vec::with_capacity(n);
        let mut cdf = 0.0;
        let mut x = lo;
        for i in 0..n {
            let q = (i as f64 + 0.5) / n as f64;
            while cdf + 0.5 * h * (pdf(x) + pdf(x + h)) < q && x < hi {
                cdf += 0.5 * h * (pdf(x) + pdf(x + h));
                x += h;
            }
            // Linear within the last step.
            let step = 0.5 * h * (pdf(x) + pdf(x + h));
            let frac = if step > 0.0 { (q - cdf) / step } else { 0.0 };
            table.push((x + frac.clamp(0.0, 1.0) * h) as f32);
        }
        table
    })
}

/// The per-frame key: a splitmix of (seed, frame index), so frames are independent streams.
pub(crate) fn frame_key(seed: u64, index: u64, purpose: u64) -> [u8; 32] {
    let mut s = seed ^ 0x9E37_79B9_7F4A_7C15u64.wrapping_mul(index.wrapping_add(1));
    s ^= purpose.wrapping_mul(0xD1B5_4A32_D192_ED03);
    let mut key = [0u8; 32];
    for chunk in key.chunks_exact_mut(8) {
        s = s.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = s;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        chunk.copy_from_slice(&z.to_le_bytes());
    }
    key
}

/// Bilinear reconstruction of the frame from background samples taken every `step` pixels
/// (sample (i, j) sits at frame coordinates (s·i + s/2, s·j + s/2)).
pub(crate) struct Upsampler<'a> {
    src: &'a [f32],
    cols: usize,
    rows: usize,
    /// Per frame column: left sample index and weight of the right one.
    xs: Vec<(usize, f32)>,
    step: usize,
}

impl<'a> Upsampler<'a> {
    pub(crate) fn new(src: &'a [f32], cols: usize, rows: usize, step: usize, width: usize) -> Self {
        let xs = (0..width).map(|x| Self::tap(x, step, cols)).collect();
        Upsampler {
            src,
            cols,
            rows,
            xs,
            step,
        }
    }

    fn tap(x: usize, step: usize, n: usize) -> (usize, f32) {
        let g = (x as f32 + 0.5) / step as f32 - 0.5;
        if g <= 0.0 {
            return (0, 0.0);
        }
        let i = g as usize;
        if i + 1 >= n {
            return (n - 1, 0.0);
        }
        (i, g - i as f32)
    }

    /// Fills `out` (one frame row, RGB) with the interpolated background of row `y`;
    /// `tmp` holds the vertically interpolated sample row (bilinear = vertical then horizontal).
    pub(crate) fn row(&self, y: usize, out: &mut [f32], tmp: &mut Vec<f32>) {
        let (j, fy) = Self::tap(y, self.step, self.rows);
        let j1 = (j + 1).min(self.rows - 1);
        let n = self.cols * 3;
        let r0 = &self.src[j * n..(j + 1) * n];
        let r1 = &self.src[j1 * n..(j1 + 1) * n];
        tmp.clear();
        tmp.extend(r0.iter().zip(r1).map(|(&a, &b)| a + (b - a) * fy));
        let last = self.cols - 1;
        for (px, &(i, fx)) in out.chunks_exact_mut(3).zip(&self.xs) {
            let i1 = (i + 1).min(last);
            let (a, b) = (&tmp[i * 3..i * 3 + 3], &tmp[i1 * 3..i1 * 3 + 3]);
            for c in 0..3 {
                px[c] = a[c] + (b[c] - a[c]) * fx;
            }
        }
    }
}

/// Builds each frame row (background from `up`, the robot layer over it), adds read + shot
/// noise and quantises to 8 bits; `gain` scales the light before the noise (the iris). Row y draws from ChaCha8 stream y of the frame's key, so the
/// bytes do not depend on how rows are spread over threads. `sigma == 0` gives a noise-free,
/// only quantised image.
/// A lens's remap of the frame: for each output pixel, where in the ideal (pinhole, centred)
/// render its light comes from. Exact on a grid every `STEP` pixels, bilinear between (the map is
/// smooth: well under 0.01 px off at k1 = 0.1).
pub(crate) struct Warp {
    grid: Vec<(f32, f32)>,
    cols: usize,
}

impl Warp {
    const STEP: usize = 8;

    /// `source(x, y)`: the ideal image coordinates of the output's continuous point (x, y).
    pub(crate) fn new(
        width: usize,
        height: usize,
        source: impl Fn(f64, f64) -> (f64, f64),
    ) -> Self {
        let cols = width / Self::STEP + 2;
        let rows = height / Self::STEP + 2;
        let mut grid = Vec::with_capacity(cols * rows);
        for r in 0..rows {
            for c in 0..cols {
                let (x, y) = source((c * Self::STEP) as f64 + 0.5, (r * Self::STEP) as f64 + 0.5);
                grid.push((x as f32, y as f32));
            }
        }
        Warp { grid, cols }
    }

    /// The ideal coordinates of output pixel (x, y)'s centre.
    fn at(&self, x: usize, y: usize) -> (f32, f32) {
        let (c, r) = (x / Self::STEP, y / Self::STEP);
        let fx = (x % Self::STEP) as f32 / Self::STEP as f32;
        let fy = (y % Self::STEP) as f32 / Self::STEP as f32;
        let g = |c: usize, r: usize| self.grid[r * self.cols + c];
        let (a, b) = (g(c, r), g(c + 1, r));
        let (d, e) = (g(c, r + 1), g(c + 1, r + 1));
        let top = (a.0 + (b.0 - a.0) * fx, a.1 + (b.1 - a.1) * fx);
        let bot = (d.0 + (e.0 - d.0) * fx, d.1 + (e.1 - d.1) * fx);
        (top.0 + (bot.0 - top.0) * fy, top.1 + (bot.1 - top.1) * fy)
    }

    /// Output row `y` sampled (bilinear, edges held) from the ideal image `src`.
    fn row(&self, src: &[f32], width: usize, height: usize, y: usize, out: &mut [f32]) {
        for x in 0..width {
            let (sx, sy) = self.at(x, y);
            let (px, py) = (sx - 0.5, sy - 0.5);
            let x0 = px.floor().clamp(0.0, (width - 1) as f32);
            let y0 = py.floor().clamp(0.0, (height - 1) as f32);
            let fx = (px - x0).clamp(0.0, 1.0);
            let fy = (py - y0).clamp(0.0, 1.0);
            let (x0, y0) = (x0 as usize, y0 as usize);
            let (x1, y1) = ((x0 + 1).min(width - 1), (y0 + 1).min(height - 1));
            for k in 0..3 {
                let p = |xx: usize, yy: usize| src[(yy * width + xx) * 3 + k];
                let t = p(x0, y0) + (p(x1, y0) - p(x0, y0)) * fx;
                let b = p(x0, y1) + (p(x1, y1) - p(x0, y1)) * fx;
                out[x * 3 + k] = t + (b - t) * fy;
            }
        }
    }
}

/// Composes the background and the robot layer, remaps them through the lens when `warp` is
/// given (before the sensor's noise, which is the sensor's own and is not remapped), then applies
/// the gain, noise and quantisation into `out`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn finish(
    out: &mut [u8],
    width: usize,
    sigma: f64,
    key: [u8; 32],
    up: &Upsampler,
    layer: Option<&Canvas>,
    gain: f32,
    warp: Option<&Warp>,
) {
    let table = normal_table();
    let sigma = sigma.max(0.0) as f32;
    let var0 = sigma * sigma;
    let shot = SHOT_VAR_PER_LEVEL * sigma;
    let mask = (1u64 << NOISE_TABLE_BITS) - 1;
    let height = out.len() / (width * 3);
    let compose = |y: usize, row: &mut [f32], tmp: &mut Vec<f32>| {
        up.row(y, row, tmp);
        if let Some(c) = layer {
            if y >= c.y0 && y < c.y0 + c.h {
                let src = &c.buf[(y - c.y0) * c.w * 4..(y - c.y0 + 1) * c.w * 4];
                let dst = &mut row[c.x0 * 3..(c.x0 + c.w) * 3];
                for (d, s) in dst.chunks_exact_mut(3).zip(src.chunks_exact(4)) {
                    for k in 0..3 {
                        d[k] = d[k] * s[0] + s[1 + k];
                    }
                }
            }
        }
    };
    // Through a lens, the whole ideal frame first: an output row draws on several ideal rows.
    let ideal: Option<Vec<f32>> = warp.map(|_| {
        let mut buf = vec![0.0f32; width * height * 3];
        buf.par_chunks_mut(width * 3)
            .enumerate()
            .for_each_init(Vec::new, |tmp, (y, row)| compose(y, row, tmp));
        buf
    });
    out.par_chunks_mut(width * 3).enumerate().for_each_init(
        || (vec![0.0f32; width * 3], Vec::new(), vec![0.0f32; width * 3]),
        |(row, tmp, z), (y, orow)| {
            match (warp, &ideal) {
                (Some(w), Some(src)) => w.row(src, width, height, y, row),
                _ => compose(y, row, tmp),
            }
            if gain != 1.0 {
                row.iter_mut().for_each(|v| *v *= gain);
            }
            if sigma == 0.0 {
                for (o, &v) in orow.iter_mut().zip(row.iter()) {
                    *o = to_u8(v);
                }
                return;
            }
            let mut rng = ChaCha8Rng::from_seed(key);
            rng.set_stream(y as u64);
            // Standard normal draws (table lookups), then a vector pass that scales them by
            // σ(signal) and quantises.
            for chunk in z.chunks_mut(5) {
                let mut bits = rng.next_u64();
                for v in chunk {
                    *v = table[(bits & mask) as usize];
                    bits >>= NOISE_TABLE_BITS;
                }
            }
            for ((o, &v), &n) in orow.iter_mut().zip(row.iter()).zip(z.iter()) {
                let s = (var0 + shot * v.clamp(0.0, 255.0)).sqrt();
                *o = to_u8(v + n * s);
            }
        },
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normal_table_has_unit_variance_and_zero_mean() {
        let t = normal_table();
        let n = t.len() as f64;
        let mean = t.iter().map(|&v| v as f64).sum::<f64>() / n;
        let var = t.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / n;
        assert!(mean.abs() < 1e-3, "mean {mean}");
        // Midpoint quantiles slightly under-represent the tails: allow 1 %.
        assert!((var - 1.0).abs() < 0.01, "variance {var}");
    }

    #[test]
    fn motion_blur_spreads_a_dot_along_the_motion() {
        let (w, h) = (64, 48);
        let mut buf = vec![0.0f32; w * h * 3];
        let c = (24 * w + 32) * 3;
        buf[c] = 100.0;
        motion_blur(&mut buf, w, h, 10.0, 0.0);
        // Total light is kept (within the box of 10 taps) and it lies on row 24 only.
        let row_sum: f32 = (0..w).map(|x| buf[(24 * w + x) * 3]).sum();
        let all: f32 = buf.iter().step_by(3).sum();
        assert!((row_sum - 100.0).abs() < 1e-3, "row sum {row_sum}");
        assert!((all - 100.0).abs() < 1e-3, "total {all}");
        let lit = (0..w).filter(|&x| buf[(24 * w + x) * 3] > 0.0).count();
        assert_eq!(lit, 10);
    }
}
