//! Backgrounds (§III-C "a background randomly chosen from Landscape and MIT Indoor Scenes"):
//! a random crop, scale and flip of a supplied photograph, or, without photographs, one of a
//! few procedural scene families that cover what the PTZ camera looks at (sky, building
//! facades, trees, rooms, night scenes) plus plain random shapes for domain randomisation.
//! Brightness and contrast vary widely: the camera runs at low exposure, so many frames are dark.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::canvas::{value_noise, Canvas, Rgb};
use crate::types::RgbImage;

fn lerp(a: Rgb, b: Rgb, t: f32) -> Rgb {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

fn scale(c: Rgb, k: f32) -> Rgb {
    [c[0] * k, c[1] * k, c[2] * k]
}

/// A random colour near `base`, each channel moved by up to ±`j`.
fn jitter(rng: &mut ChaCha8Rng, base: Rgb, j: f32) -> Rgb {
    let mut c = base;
    for v in &mut c {
        *v = (*v + rng.gen_range(-j..=j)).clamp(0.0, 1.0);
    }
    c
}

fn any_colour(rng: &mut ChaCha8Rng) -> Rgb {
    [rng.gen(), rng.gen(), rng.gen()]
}

/// Random crop (30–100 % of the shorter side, aspect 0.8–1.25), optional horizontal flip, and
/// resampling to size × size. Shrinking averages up to 4 × 4 bilinear taps per pixel so fine
/// texture does not alias into speckle.
pub(crate) fn from_photo(rng: &mut ChaCha8Rng, img: &RgbImage, size: usize) -> Canvas {
    let (w, h) = (img.width() as f64, img.height() as f64);
    let side = w.min(h) * rng.gen_range(0.3..=1.0);
    let aspect: f64 = rng.gen_range(0.8..=1.25);
    let cw = (side * aspect.sqrt()).min(w);
    let ch = (side / aspect.sqrt()).min(h);
    let x0 = rng.gen_range(0.0..=(w - cw).max(0.0));
    let y0 = rng.gen_range(0.0..=(h - ch).max(0.0));
    let flip = rng.gen_bool(0.5);
    let (sx, sy) = (cw / size as f64, ch / size as f64);
    let taps = (sx.max(sy).ceil() as usize).clamp(1, 4);
    let mut out = Canvas::new(size, size, [0.0; 3]);
    let inv = 1.0 / (taps * taps) as f32;
    for y in 0..size {
        for x in 0..size {
            let xo = if flip { size - 1 - x } else { x };
            let mut acc = [0.0f32; 3];
            for j in 0..taps {
                for i in 0..taps {
                    let fx = x0 + (xo as f64 + (i as f64 + 0.5) / taps as f64) * sx;
                    let fy = y0 + (y as f64 + (j as f64 + 0.5) / taps as f64) * sy;
                    let p = sample_u8(img, fx, fy);
                    for k in 0..3 {
                        acc[k] += p[k];
                    }
                }
            }
            out.px[y * size + x] = scale(acc, inv / 255.0);
        }
    }
    out
}

/// Bilinear sample of an 8-bit image at a real position (pixel centres at x + ½), in 0..255.
/// Sampling the photo directly avoids converting a many-megapixel photo to floats per image.
fn sample_u8(img: &RgbImage, x: f64, y: f64) -> Rgb {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let fx = (x - 0.5).clamp(0.0, (w - 1) as f64);
    let fy = (y - 0.5).clamp(0.0, (h - 1) as f64);
    let (x0, y0) = (fx as usize, fy as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (tx, ty) = ((fx - x0 as f64) as f32, (fy - y0 as f64) as f32);
    let raw = img.as_raw();
    let g = |x: usize, y: usize, k: usize| raw[(y * w + x) * 3 + k] as f32;
    let mut o = [0.0; 3];
    for (k, v) in o.iter_mut().enumerate() {
        let top = g(x0, y0, k) + (g(x1, y0, k) - g(x0, y0, k)) * tx;
        let bot = g(x0, y1, k) + (g(x1, y1, k) - g(x0, y1, k)) * tx;
        *v = top + (bot - top) * ty;
    }
    o
}

/// One procedural scene.
pub(crate) fn procedural(rng: &mut ChaCha8Rng, size: usize) -> Canvas {
    match rng.gen_range(0..7) {
        0 => sky(rng, size, true),
        1 => facade(rng, size),
        2 => foliage(rng, size),
        3 => indoor(rng, size),
        4 => dark(rng, size),
        5 => shapes(rng, size),
        _ => {
            // A building edge against the sky: the common view when tracking near a facade.
            let mut c = sky(rng, size, false);
            let f = facade(rng, size);
            let (edge, ang) = (
                rng.gen_range(0.2..0.8) * size as f64,
                rng.gen_range(-0.4..0.4f64),
            );
            let vertical = rng.gen_bool(0.5);
            for y in 0..size {
                for x in 0..size {
                    let (p, q) = if vertical { (x, y) } else { (y, x) };
                    if (p as f64) > edge + ang * (q as f64 - size as f64 / 2.0) {
                        c.px[y * size + x] = f.px[y * size + x];
                    }
                }
            }
            c
        }
    }
}

/// Global brightness, contrast, gamma and colour cast. The gain is drawn log-uniformly with
/// extra weight on dark frames (low-exposure PTZ video, night flights).
pub(crate) fn vary_exposure(rng: &mut ChaCha8Rng, c: &mut Canvas) {
    let gain: f32 = if rng.gen_bool(0.3) {
        rng.gen_range(0.03f32..0.35)
    } else {
        rng.gen_range(0.35f32.ln()..1.4f32.ln()).exp()
    };
    let contrast = rng.gen_range(0.4f32..1.6);
    let gamma = rng.gen_range(0.7f32..1.5);
    let cast = [
        rng.gen_range(0.8f32..1.2),
        rng.gen_range(0.85f32..1.15),
        rng.gen_range(0.8f32..1.2),
    ];
    let n = c.px.len() as f32;
    let mean = c.px.iter().map(|p| (p[0] + p[1] + p[2]) / 3.0).sum::<f32>() / n;
    for p in &mut c.px {
        for k in 0..3 {
            let v = ((p[k] - mean) * contrast + mean).clamp(0.0, 1.0);
            p[k] = v.powf(gamma) * gain * cast[k];
        }
    }
}

fn sky(rng: &mut ChaCha8Rng, size: usize, ground: bool) -> Canvas {
    let palettes: [(Rgb, Rgb); 5] = [
        ([0.25, 0.45, 0.85], [0.7, 0.8, 0.95]), // clear
        ([0.55, 0.58, 0.62], [0.8, 0.8, 0.82]), // overcast
        ([0.3, 0.3, 0.55], [0.95, 0.6, 0.35]),  // dusk
        ([0.02, 0.03, 0.1], [0.12, 0.12, 0.2]), // night
        ([0.5, 0.7, 0.9], [0.9, 0.9, 0.85]),    // hazy
    ];
    let (top, bot) = palettes[rng.gen_range(0..palettes.len())];
    let (top, bot) = (jitter(rng, top, 0.08), jitter(rng, bot, 0.08));
    let tilt = rng.gen_range(-0.3f32..0.3);
    let mut c = Canvas::new(size, size, top);
    let clouds = rng.gen_range(0.0f32..1.0);
    let noise = {
        let cells = rng.gen_range(2.0..6.0);
        value_noise(rng, size, size, cells, 4)
    };
    let cloud_col = jitter(rng, [0.85, 0.85, 0.88], 0.1);
    let s = size as f32;
    for y in 0..size {
        for x in 0..size {
            let t = ((y as f32 + tilt * (x as f32 - s / 2.0)) / s).clamp(0.0, 1.0);
            let i = y * size + x;
            let base = lerp(top, bot, t);
            let cl = ((noise[i] - 0.55 + 0.3 * clouds) * 4.0).clamp(0.0, 1.0) * clouds;
            c.px[i] = lerp(base, cloud_col, cl);
        }
    }
    if ground && rng.gen_bool(0.6) {
        // Skyline: trees (noisy top) or blocks, dark against the sky.
        let horizon = rng.gen_range(0.55..0.95) * s;
        let col = jitter(rng, [0.12, 0.14, 0.1], 0.08);
        let trees = rng.gen_bool(0.5);
        let mut tops = vec![horizon; size];
        if trees {
            let n = {
                let cells = rng.gen_range(6.0..20.0);
                value_noise(rng, size, 1, cells, 3)
            };
            for (x, t) in tops.iter_mut().enumerate() {
                *t = horizon - n[x] * 0.25 * s;
            }
        } else {
            let mut x = 0;
            while x < size {
                let wdt = rng.gen_range(size / 12..size / 3 + 1).max(1);
                let ht = horizon - rng.gen_range(0.0..0.35) * s;
                for t in tops.iter_mut().skip(x).take(wdt) {
                    *t = ht;
                }
                x += wdt;
            }
        }
        for y in 0..size {
            for (x, top) in tops.iter().enumerate() {
                let d = y as f32 + 0.5 - top;
                if d > -0.5 {
                    let i = y * size + x;
                    let a = (d + 0.5).min(1.0);
                    c.blend(i, col, a);
                }
            }
        }
    }
    c
}

fn facade(rng: &mut ChaCha8Rng, size: usize) -> Canvas {
    let walls: [Rgb; 5] = [
        [0.6, 0.6, 0.6],
        [0.55, 0.3, 0.22],
        [0.8, 0.75, 0.62],
        [0.9, 0.9, 0.88],
        [0.35, 0.42, 0.5],
    ];
    let pick = walls[rng.gen_range(0..walls.len())];
    let wall = jitter(rng, pick, 0.08);
    let glass = jitter(rng, [0.2, 0.25, 0.3], 0.15);
    let lit = jitter(rng, [0.95, 0.8, 0.5], 0.1);
    let frame = jitter(rng, [0.85, 0.85, 0.85], 0.15);
    let s = size as f64;
    let (px, py) = (rng.gen_range(0.08..0.35) * s, rng.gen_range(0.08..0.35) * s);
    let (fw, fh) = (rng.gen_range(0.35..0.85), rng.gen_range(0.35..0.8));
    let (ox, oy) = (rng.gen_range(0.0..px), rng.gen_range(0.0..py));
    let (sa, ca) = rng.gen_range(-0.15f64..0.15).sin_cos();
    let shear = rng.gen_range(-0.2..0.2);
    let fthick = rng.gen_range(0.0..0.06);
    let texture = {
        let cells = rng.gen_range(20.0..60.0);
        value_noise(rng, size, size, cells, 2)
    };
    let shade_dir = rng.gen_range(-0.5f32..0.5);
    let lit_p = rng.gen_range(0.0..0.5);
    let mut cells_lit = std::collections::HashMap::new();
    let mut c = Canvas::new(size, size, wall);
    for y in 0..size {
        for x in 0..size {
            let (xf, yf) = (x as f64 + 0.5, y as f64 + 0.5);
            let xr = ca * xf + sa * yf + shear * yf;
            let yr = -sa * xf + ca * yf;
            let (cx, cy) = (((xr - ox) / px).floor(), ((yr - oy) / py).floor());
            let (fx, fy) = (((xr - ox) / px).fract(), ((yr - oy) / py).fract());
            let (fx, fy) = (
                if fx < 0.0 { fx + 1.0 } else { fx },
                if fy < 0.0 { fy + 1.0 } else { fy },
            );
            let (mx, my) = ((1.0 - fw) / 2.0, (1.0 - fh) / 2.0);
            let i = y * size + x;
            let tex = 0.85 + 0.3 * texture[i];
            let shade = 1.0 + shade_dir * (x as f32 / size as f32 - 0.5);
            let mut col = scale(wall, tex * shade);
            if fx > mx && fx < 1.0 - mx && fy > my && fy < 1.0 - my {
                let key = (cx as i64, cy as i64);
                let on = *cells_lit.entry(key).or_insert_with(|| rng.gen_bool(lit_p));
                let inner = fx > mx + fthick
                    && fx < 1.0 - mx - fthick
                    && fy > my + fthick
                    && fy < 1.0 - my - fthick;
                col = if !inner {
                    frame
                } else if on {
                    lit
                } else {
                    // Reflections: glass brighter towards the top of each pane.
                    scale(glass, 0.7 + 0.6 * (1.0 - fy as f32))
                };
            }
            c.px[i] = col;
        }
    }
    c
}

pub(crate) fn foliage(rng: &mut ChaCha8Rng, size: usize) -> Canvas {
    let dark = jitter(rng, [0.06, 0.12, 0.04], 0.04);
    let light = jitter(rng, [0.35, 0.5, 0.2], 0.12);
    let brown = jitter(rng, [0.3, 0.22, 0.12], 0.08);
    let coarse = {
        let cells = rng.gen_range(3.0..8.0);
        value_noise(rng, size, size, cells, 3)
    };
    let fine = {
        let cells = rng.gen_range(30.0..80.0);
        value_noise(rng, size, size, cells, 2)
    };
    let holes = rng.gen_range(0.0f32..0.3);
    let sky = jitter(rng, [0.75, 0.82, 0.9], 0.1);
    let mut c = Canvas::new(size, size, dark);
    for i in 0..size * size {
        let t = (coarse[i] * 0.6 + fine[i] * 0.8 - 0.2).clamp(0.0, 1.0);
        let mut col = lerp(dark, light, t);
        if fine[i] < 0.3 {
            col = lerp(col, brown, 0.5);
        }
        // Sky showing through gaps in the canopy.
        if coarse[i] > 1.0 - holes && fine[i] > 0.6 {
            col = sky;
        }
        c.px[i] = col;
    }
    c
}

fn indoor(rng: &mut ChaCha8Rng, size: usize) -> Canvas {
    let wall = jitter(rng, [0.75, 0.72, 0.65], 0.2);
    let floor_a = jitter(rng, [0.45, 0.32, 0.2], 0.2);
    let floor_b = jitter(rng, floor_a, 0.1);
    let s = size as f64;
    let horizon = rng.gen_range(0.3..0.9) * s;
    let vanish_x = rng.gen_range(0.2..0.8) * s;
    let tile = rng.gen_range(0.3..1.5);
    let planks = rng.gen_bool(0.5);
    let light_x = rng.gen_range(0.0..s) as f32;
    let falloff = rng.gen_range(0.2f32..1.0);
    let mut c = Canvas::new(size, size, wall);
    for y in 0..size {
        for x in 0..size {
            let (xf, yf) = (x as f64 + 0.5, y as f64 + 0.5);
            let i = y * size + x;
            let lightk = 1.0 - falloff * ((x as f32 - light_x).abs() / size as f32).min(1.0);
            if yf > horizon {
                // Floor in perspective: depth ∝ 1/(v − horizon), lateral position ∝ depth.
                let z = s / (yf - horizon);
                let xw = (xf - vanish_x) / s * z;
                let (a, b) = ((xw / tile).floor() as i64, (z * 2.0 / tile).floor() as i64);
                let checker = if planks { a & 1 == 0 } else { (a + b) & 1 == 0 };
                let col = if checker { floor_a } else { floor_b };
                c.px[i] = scale(col, lightk * (1.0 - (0.3 * z / 20.0) as f32).max(0.5));
            } else {
                c.px[i] = scale(wall, lightk);
            }
        }
    }
    // Doors, pictures, shelves on the wall; a bright ceiling lamp or two.
    for _ in 0..rng.gen_range(0..5) {
        let col = any_colour(rng);
        let (cx, cy) = (rng.gen_range(0.0..s), rng.gen_range(0.0..horizon.max(1.0)));
        c.fill_rect(
            [cx, cy],
            rng.gen_range(0.03..0.2) * s,
            rng.gen_range(0.03..0.3) * s,
            0.0,
            col,
            1.0,
        );
    }
    for _ in 0..rng.gen_range(0..3) {
        let (cx, cy) = (rng.gen_range(0.0..s), rng.gen_range(0.0..0.2 * s));
        let lamp = [1.4, 1.35, 1.2];
        c.fill_ellipse(
            [cx, cy],
            rng.gen_range(0.02..0.1) * s,
            rng.gen_range(0.01..0.04) * s,
            0.0,
            lamp,
            1.0,
            3.0,
        );
    }
    c
}

fn dark(rng: &mut ChaCha8Rng, size: usize) -> Canvas {
    let base = jitter(rng, [0.03, 0.03, 0.04], 0.03);
    let noise = {
        let cells = rng.gen_range(2.0..10.0);
        value_noise(rng, size, size, cells, 3)
    };
    let mut c = Canvas::new(size, size, base);
    for (p, n) in c.px.iter_mut().zip(&noise) {
        *p = scale(base, 0.5 + *n);
    }
    let s = size as f64;
    // Silhouettes barely lit, then a few lights with halos (street lamps, windows, signals).
    for _ in 0..rng.gen_range(0..4) {
        let col = scale(any_colour(rng), 0.12);
        c.fill_rect(
            [rng.gen_range(0.0..s), rng.gen_range(0.0..s)],
            rng.gen_range(0.05..0.3) * s,
            rng.gen_range(0.05..0.3) * s,
            rng.gen_range(-0.3..0.3),
            col,
            1.0,
        );
    }
    let lights: [Rgb; 5] = [
        [1.0, 0.9, 0.6],
        [1.0, 1.0, 1.0],
        [1.0, 0.3, 0.2],
        [0.4, 0.6, 1.0],
        [1.0, 0.6, 0.2],
    ];
    for _ in 0..rng.gen_range(1..7) {
        let col = lights[rng.gen_range(0..lights.len())];
        let cen = [rng.gen_range(0.0..s), rng.gen_range(0.0..s)];
        let r = rng.gen_range(0.005..0.04) * s;
        c.fill_ellipse(cen, r * 4.0, r * 4.0, 0.0, scale(col, 0.25), 0.6, r * 3.0);
        c.fill_ellipse(
            cen,
            r,
            r * rng.gen_range(0.5..1.0),
            rng.gen_range(0.0..3.2),
            scale(col, 1.5),
            1.0,
            1.0,
        );
    }
    c
}

fn shapes(rng: &mut ChaCha8Rng, size: usize) -> Canvas {
    let mut c = Canvas::new(size, size, any_colour(rng));
    let s = size as f64;
    let n = value_noise(rng, size, size, 2.0, 2);
    let g = any_colour(rng);
    for (p, v) in c.px.iter_mut().zip(&n) {
        *p = lerp(*p, g, *v);
    }
    for _ in 0..rng.gen_range(5..30) {
        let col = any_colour(rng);
        let cen = [rng.gen_range(0.0..s), rng.gen_range(0.0..s)];
        let alpha = rng.gen_range(0.5f32..1.0);
        match rng.gen_range(0..3) {
            0 => c.fill_rect(
                cen,
                rng.gen_range(0.02..0.3) * s,
                rng.gen_range(0.02..0.3) * s,
                rng.gen_range(0.0..3.2),
                col,
                alpha,
            ),
            1 => c.fill_ellipse(
                cen,
                rng.gen_range(0.02..0.25) * s,
                rng.gen_range(0.02..0.25) * s,
                rng.gen_range(0.0..3.2),
                col,
                alpha,
                0.0,
            ),
            _ => {
                let end = [
                    cen[0] + rng.gen_range(-0.5..0.5) * s,
                    cen[1] + rng.gen_range(-0.5..0.5) * s,
                ];
                c.stroke(&[cen, end], rng.gen_range(0.5..0.03 * s + 1.0), col, alpha);
            }
        }
    }
    c
}
