//! Floating-point drawing surface for the generator: linear RGB in [0, 1] (values above 1 are
//! allowed until the sensor clips them), pixel (x, y) covering [x, x+1) × [y, y+1) so its centre
//! is (x + ½, y + ½), the crate's image convention. Every primitive is antialiased from an
//! analytic distance so shapes land where their parameters say to a fraction of a pixel.

use crate::types::RgbImage;

pub(crate) type Rgb = [f32; 3];

/// An RGB image in floating point.
#[derive(Clone)]
pub(crate) struct Canvas {
    pub w: usize,
    pub h: usize,
    pub px: Vec<Rgb>,
}

/// A single-channel image of the same size (coverage or emission intensity), with the
/// rectangle that holds its non-zero values so blurs only touch that part.
pub(crate) struct Mask {
    pub w: usize,
    pub h: usize,
    pub v: Vec<f32>,
    /// Non-empty region as [x0, y0, x1, y1), or None while everything is zero.
    pub bbox: Option<[usize; 4]>,
}

/// Integer pixel range [lo, hi) covering the real interval [c − r, c + r], clipped to [0, n).
/// Calls `f(x, y, coverage)` for every pixel of a `w`×`h` image that a rectangle of half-sizes
/// (hw, hh) centred at `c` and rotated by `ang` covers, in row order, coverage antialiased.
#[allow(clippy::too_many_arguments)]
pub(crate) fn rect_coverage(
    c: [f64; 2],
    hw: f64,
    hh: f64,
    ang: f64,
    w: usize,
    h: usize,
    mut f: impl FnMut(usize, usize, f32),
) {
    let (s, co) = ang.sin_cos();
    let r = hw.hypot(hh) + 1.0;
    let (x0, x1) = span(c[0], r, w);
    let (y0, y1) = span(c[1], r, h);
    for y in y0..y1 {
        for x in x0..x1 {
            let (dx, dy) = (x as f64 + 0.5 - c[0], y as f64 + 0.5 - c[1]);
            let (xr, yr) = (co * dx + s * dy, -s * dx + co * dy);
            let d = (hw - xr.abs()).min(hh - yr.abs());
            let cov = (d + 0.5).clamp(0.0, 1.0) as f32;
            if cov > 0.0 {
                f(x, y, cov);
            }
        }
    }
}

pub(crate) fn span(c: f64, r: f64, n: usize) -> (usize, usize) {
    let lo = (c - r).floor().max(0.0);
    let hi = (c + r).ceil().min(n as f64);
    if hi <= lo {
        (0, 0)
    } else {
        (lo as usize, hi as usize)
    }
}

/// Distance from p to the segment a–b.
pub(crate) fn seg_dist(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let (px, py) = (p[0] - a[0], p[1] - a[1]);
    let l2 = dx * dx + dy * dy;
    let t = if l2 > 0.0 {
        ((px * dx + py * dy) / l2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (px - t * dx).hypot(py - t * dy)
}

impl Canvas {
    pub fn new(w: usize, h: usize, fill: Rgb) -> Self {
        Canvas {
            w,
            h,
            px: vec![fill; w * h],
        }
    }

    pub fn to_rgb8(&self) -> RgbImage {
        let mut raw = Vec::with_capacity(self.w * self.h * 3);
        for p in &self.px {
            for c in p {
                raw.push((c.clamp(0.0, 1.0) * 255.0 + 0.5) as u8);
            }
        }
        RgbImage::from_raw(self.w as u32, self.h as u32, raw).expect("buffer matches size")
    }

    /// Mixes `col` into pixel i with weight `alpha`.
    #[inline]
    pub fn blend(&mut self, i: usize, col: Rgb, alpha: f32) {
        let p = &mut self.px[i];
        for k in 0..3 {
            p[k] += (col[k] - p[k]) * alpha;
        }
    }

    /// Bilinear sample at a real position (pixel centres at x + ½), clamped at the borders.
    pub fn sample(&self, x: f32, y: f32) -> Rgb {
        let fx = (x - 0.5).clamp(0.0, (self.w - 1) as f32);
        let fy = (y - 0.5).clamp(0.0, (self.h - 1) as f32);
        let (x0, y0) = (fx as usize, fy as usize);
        let (x1, y1) = ((x0 + 1).min(self.w - 1), (y0 + 1).min(self.h - 1));
        let (tx, ty) = (fx - x0 as f32, fy - y0 as f32);
        let g = |x: usize, y: usize| self.px[y * self.w + x];
        let (a, b, c, d) = (g(x0, y0), g(x1, y0), g(x0, y1), g(x1, y1));
        let mut o = [0.0; 3];
        for k in 0..3 {
            let top = a[k] + (b[k] - a[k]) * tx;
            let bot = c[k] + (d[k] - c[k]) * tx;
            o[k] = top + (bot - top) * ty;
        }
        o
    }

    /// Filled ellipse (centre, semi-axes, rotation) with an antialiased edge; `soft` widens the
    /// edge ramp to that many pixels (a blob rather than a disc).
    #[allow(clippy::too_many_arguments)]
    pub fn fill_ellipse(
        &mut self,
        c: [f64; 2],
        a: f64,
        b: f64,
        phi: f64,
        col: Rgb,
        alpha: f32,
        soft: f64,
    ) {
        let (a, b) = (a.max(0.3), b.max(0.3));
        let (s, co) = phi.sin_cos();
        let r = a.max(b) + soft + 1.0;
        let (x0, x1) = span(c[0], r, self.w);
        let (y0, y1) = span(c[1], r, self.h);
        let edge = a.min(b);
        let ramp = 1.0 + soft;
        for y in y0..y1 {
            for x in x0..x1 {
                let (dx, dy) = (x as f64 + 0.5 - c[0], y as f64 + 0.5 - c[1]);
                let (xr, yr) = (co * dx + s * dy, -s * dx + co * dy);
                let q = ((xr / a).powi(2) + (yr / b).powi(2)).sqrt();
                // (1 − q)·min(a, b) approximates the signed distance inside the edge.
                let cov = (((1.0 - q) * edge) / ramp + 0.5).clamp(0.0, 1.0) as f32;
                if cov > 0.0 {
                    self.blend(y * self.w + x, col, alpha * cov);
                }
            }
        }
    }

    /// Filled rectangle of half-sizes (hw, hh) rotated by `ang`, antialiased.
    #[allow(clippy::too_many_arguments)]
    pub fn fill_rect(&mut self, c: [f64; 2], hw: f64, hh: f64, ang: f64, col: Rgb, alpha: f32) {
        let w = self.w;
        rect_coverage(c, hw, hh, ang, self.w, self.h, |x, y, cov| {
            self.blend(y * w + x, col, alpha * cov)
        });
    }

    /// A stroke along a polyline with half-width `hw`, antialiased (coverage of the union).
    pub fn stroke(&mut self, pts: &[[f64; 2]], hw: f64, col: Rgb, alpha: f32) {
        let mut m = Mask::new(self.w, self.h);
        m.stroke(pts, hw, 1.0);
        m.composite_over(self, col, alpha);
    }

    /// Separable Gaussian blur of the whole image, borders clamped.
    pub fn gaussian_blur(&mut self, sigma: f64) {
        let k = gaussian_kernel(sigma);
        if k.len() <= 1 {
            return;
        }
        let r = (k.len() / 2) as isize;
        let (w, h) = (self.w as isize, self.h as isize);
        let mut tmp = vec![[0.0f32; 3]; self.px.len()];
        for y in 0..h {
            let row = (y * w) as usize;
            for x in 0..w {
                let mut acc = [0.0f32; 3];
                for (j, kv) in k.iter().enumerate() {
                    let xx = (x + j as isize - r).clamp(0, w - 1) as usize;
                    let p = self.px[row + xx];
                    for c in 0..3 {
                        acc[c] += kv * p[c];
                    }
                }
                tmp[row + x as usize] = acc;
            }
        }
        for y in 0..h {
            for x in 0..w {
                let mut acc = [0.0f32; 3];
                for (j, kv) in k.iter().enumerate() {
                    let yy = (y + j as isize - r).clamp(0, h - 1) as usize;
                    let p = tmp[yy * self.w + x as usize];
                    for c in 0..3 {
                        acc[c] += kv * p[c];
                    }
                }
                self.px[(y * w + x) as usize] = acc;
            }
        }
    }

    /// Linear motion blur: the mean of `n` bilinear samples along a centred segment of length
    /// `len` at angle `ang`. Centred, so it moves no shape's centre.
    pub fn motion_blur(&mut self, len: f64, ang: f64) {
        let n = (len.ceil() as usize).max(2) + 1;
        let (s, c) = ang.sin_cos();
        let offs: Vec<(f32, f32)> = (0..n)
            .map(|i| {
                let t = (i as f64 / (n - 1) as f64 - 0.5) * len;
                ((t * c) as f32, (t * s) as f32)
            })
            .collect();
        let src = self.clone();
        let inv = 1.0 / n as f32;
        for y in 0..self.h {
            for x in 0..self.w {
                let (cx, cy) = (x as f32 + 0.5, y as f32 + 0.5);
                let mut acc = [0.0f32; 3];
                for &(ox, oy) in &offs {
                    let p = src.sample(cx + ox, cy + oy);
                    for k in 0..3 {
                        acc[k] += p[k];
                    }
                }
                self.px[y * self.w + x] = [acc[0] * inv, acc[1] * inv, acc[2] * inv];
            }
        }
    }
}

/// Normalised Gaussian taps out to 3σ (a single tap for σ below a tenth of a pixel).
pub(crate) fn gaussian_kernel(sigma: f64) -> Vec<f32> {
    if sigma < 0.1 {
        return vec![1.0];
    }
    let r = (3.0 * sigma).ceil() as isize;
    let mut k: Vec<f32> = (-r..=r)
        .map(|i| (-(i as f64).powi(2) / (2.0 * sigma * sigma)).exp() as f32)
        .collect();
    let s: f32 = k.iter().sum();
    k.iter_mut().for_each(|v| *v /= s);
    k
}

impl Mask {
    pub fn new(w: usize, h: usize) -> Self {
        Mask {
            w,
            h,
            v: vec![0.0; w * h],
            bbox: None,
        }
    }

    fn grow(&mut self, x0: usize, y0: usize, x1: usize, y1: usize) {
        if x1 <= x0 || y1 <= y0 {
            return;
        }
        self.bbox = Some(match self.bbox {
            None => [x0, y0, x1, y1],
            Some(b) => [b[0].min(x0), b[1].min(y0), b[2].max(x1), b[3].max(y1)],
        });
    }

    /// Raises the mask to `level` × coverage of a disc of radius r (max, so overlaps stay ≤ 1).
    pub fn disc(&mut self, c: [f64; 2], r: f64, level: f32) {
        let (x0, x1) = span(c[0], r + 1.0, self.w);
        let (y0, y1) = span(c[1], r + 1.0, self.h);
        self.grow(x0, y0, x1, y1);
        // Below half a pixel a disc's coverage is its area, not its distance ramp.
        let rr = r.max(0.5);
        let peak = ((r * r) / (rr * rr)) as f32;
        for y in y0..y1 {
            for x in x0..x1 {
                let d = (x as f64 + 0.5 - c[0]).hypot(y as f64 + 0.5 - c[1]);
                let cov = ((rr + 0.5 - d).clamp(0.0, 1.0) as f32) * peak * level;
                let i = y * self.w + x;
                if cov > self.v[i] {
                    self.v[i] = cov;
                }
            }
        }
    }

    /// Raises the mask to `level` × coverage of a polyline stroke of half-width hw.
    pub fn stroke(&mut self, pts: &[[f64; 2]], hw: f64, level: f32) {
        // A line thinner than a pixel keeps its integrated brightness by dimming instead.
        let he = hw.max(0.5);
        let peak = (hw / he) as f32 * level;
        let reach = he + 1.0;
        for s in pts.windows(2) {
            let (a, b) = (s[0], s[1]);
            let (x0, x1) = span(
                0.5 * (a[0] + b[0]),
                0.5 * (a[0] - b[0]).abs() + reach,
                self.w,
            );
            let (y0, y1) = span(
                0.5 * (a[1] + b[1]),
                0.5 * (a[1] - b[1]).abs() + reach,
                self.h,
            );
            self.grow(x0, y0, x1, y1);
            for y in y0..y1 {
                for x in x0..x1 {
                    let d = seg_dist([x as f64 + 0.5, y as f64 + 0.5], a, b);
                    let cov = (he + 0.5 - d).clamp(0.0, 1.0) as f32 * peak;
                    let i = y * self.w + x;
                    if cov > self.v[i] {
                        self.v[i] = cov;
                    }
                }
            }
        }
    }

    /// Gaussian blur limited to the non-zero region grown by 3σ.
    pub fn blurred(&self, sigma: f64) -> Mask {
        let mut out = Mask::new(self.w, self.h);
        let Some(b) = self.bbox else { return out };
        let k = gaussian_kernel(sigma);
        let r = k.len() / 2;
        let (x0, y0) = (b[0].saturating_sub(r), b[1].saturating_sub(r));
        let (x1, y1) = ((b[2] + r).min(self.w), (b[3] + r).min(self.h));
        let mut tmp = vec![0.0f32; self.v.len()];
        for y in b[1]..b[3] {
            for x in x0..x1 {
                let mut acc = 0.0;
                for (j, kv) in k.iter().enumerate() {
                    let xx = x as isize + j as isize - r as isize;
                    if xx >= 0 && (xx as usize) < self.w {
                        acc += kv * self.v[y * self.w + xx as usize];
                    }
                }
                tmp[y * self.w + x] = acc;
            }
        }
        for y in y0..y1 {
            for x in x0..x1 {
                let mut acc = 0.0;
                for (j, kv) in k.iter().enumerate() {
                    let yy = y as isize + j as isize - r as isize;
                    if yy >= b[1] as isize && (yy as usize) < b[3] {
                        acc += kv * tmp[yy as usize * self.w + x];
                    }
                }
                out.v[y * self.w + x] = acc;
            }
        }
        out.bbox = Some([x0, y0, x1, y1]);
        out
    }

    /// Paints `col` over the canvas with opacity alpha × mask (a painted object).
    pub fn composite_over(&self, cv: &mut Canvas, col: Rgb, alpha: f32) {
        let Some(b) = self.bbox else { return };
        for y in b[1]..b[3] {
            for x in b[0]..b[2] {
                let i = y * self.w + x;
                let m = self.v[i];
                if m > 0.0 {
                    cv.blend(i, col, alpha * m);
                }
            }
        }
    }

    /// Composites a light source: the mask is the emitter (core colour, opaque where it covers
    /// a pixel), `glow` the light scattered around it, added on top. Values may exceed 1; the
    /// sensor clips them later, which is what turns an over-exposed LED core white.
    pub fn composite_light(&self, cv: &mut Canvas, core: Rgb, glow: Option<(&Mask, Rgb)>) {
        if let Some(b) = self.bbox {
            for y in b[1]..b[3] {
                for x in b[0]..b[2] {
                    let i = y * self.w + x;
                    let m = self.v[i];
                    if m > 0.0 {
                        let p = &mut cv.px[i];
                        for k in 0..3 {
                            p[k] = p[k] * (1.0 - m) + core[k] * m;
                        }
                    }
                }
            }
        }
        if let Some((g, gc)) = glow {
            if let Some(b) = g.bbox {
                for y in b[1]..b[3] {
                    for x in b[0]..b[2] {
                        let i = y * self.w + x;
                        let m = g.v[i];
                        if m > 0.0 {
                            let p = &mut cv.px[i];
                            for k in 0..3 {
                                p[k] += gc[k] * m;
                            }
                        }
                    }
                }
            }
        }
    }
}

/// Smooth value noise in [0, 1]: random values on a grid of `cells` cells across the larger
/// side, interpolated with a smoothstep, summed over octaves with halving amplitude.
pub(crate) fn value_noise(
    rng: &mut impl rand::Rng,
    w: usize,
    h: usize,
    cells: f64,
    octaves: usize,
) -> Vec<f32> {
    let mut out = vec![0.0f32; w * h];
    let mut amp = 1.0f32;
    let mut total = 0.0f32;
    let side = w.max(h) as f64;
    let mut c = cells.max(1.0);
    for _ in 0..octaves {
        let step = side / c;
        let gw = (w as f64 / step).ceil() as usize + 2;
        let gh = (h as f64 / step).ceil() as usize + 2;
        let grid: Vec<f32> = (0..gw * gh).map(|_| rng.gen::<f32>()).collect();
        let inv = (1.0 / step) as f32;
        for y in 0..h {
            let fy = (y as f32 + 0.5) * inv;
            let (gy, ty) = (fy as usize, fy.fract());
            let sy = ty * ty * (3.0 - 2.0 * ty);
            for x in 0..w {
                let fx = (x as f32 + 0.5) * inv;
                let (gx, tx) = (fx as usize, fx.fract());
                let sx = tx * tx * (3.0 - 2.0 * tx);
                let g = |i: usize, j: usize| grid[j * gw + i];
                let top = g(gx, gy) + (g(gx + 1, gy) - g(gx, gy)) * sx;
                let bot = g(gx, gy + 1) + (g(gx + 1, gy + 1) - g(gx, gy + 1)) * sx;
                out[y * w + x] += amp * (top + (bot - top) * sy);
            }
        }
        total += amp;
        amp *= 0.5;
        c *= 2.0;
    }
    out.iter_mut().for_each(|v| *v /= total);
    out
}
