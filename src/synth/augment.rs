//! Augmentations of §III-C: green speckles at random positions, and NoisyCutout (Oh et al.,
//! the paper's [R24]): blur, distractors and occlusions; plus what a real PTZ stream adds —
//! exposure changes, sensor noise and JPEG/H.264-like block artefacts.

use std::f64::consts::{PI, TAU};

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use super::canvas::{rect_coverage, span, Canvas, Mask, Rgb};
use super::ring::Ring;
use crate::types::RgbImage;

/// A shade of green that overlaps the marker's: G ∈ [90, 255], R, B ≤ G − 10.
fn green(rng: &mut ChaCha8Rng) -> Rgb {
    let g = rng.gen_range(90u8..=255);
    let r = rng.gen_range(0..=g - 10);
    let b = rng.gen_range(0..=g - 10);
    [r as f32 / 255.0, g as f32 / 255.0, b as f32 / 255.0]
}

/// A clearly non-green light colour (G at most half of R or B: red, orange, blue, magenta;
/// never the yellow-green the marker's R ≤ G − 15 rule allows).
fn not_green(rng: &mut ChaCha8Rng) -> Rgb {
    let hi = rng.gen_range(0.6f32..=1.0);
    let g = rng.gen_range(0.0..=0.5 * hi);
    match rng.gen_range(0..3) {
        0 => [hi, g, rng.gen_range(0.0..=hi)],
        1 => [rng.gen_range(0.0..=hi), g, hi],
        _ => [hi, g, hi],
    }
}

/// Green (mostly) or other colour for a distractor.
fn distractor_colour(rng: &mut ChaCha8Rng) -> Rgb {
    if rng.gen_bool(0.75) {
        green(rng)
    } else {
        not_green(rng)
    }
}

/// Paints `mask` either as an object or as a light with a glow.
fn paint(rng: &mut ChaCha8Rng, cv: &mut Canvas, m: &Mask, col: Rgb, k: f64) {
    if rng.gen_bool(0.5) {
        let gain = rng.gen_range(1.0f32..2.0);
        let g = m.blurred(rng.gen_range(0.5..4.0) * k);
        let glow = [col[0] * 0.8, col[1] * 0.8, col[2] * 0.8];
        m.composite_light(
            cv,
            [col[0] * gain, col[1] * gain, col[2] * gain],
            Some((&g, glow)),
        );
    } else {
        m.composite_over(cv, col, rng.gen_range(0.6..=1.0));
    }
}

/// Things that share the marker's colour but not its shape (filled discs, rectangles, straight
/// LED strips, text-like strokes, short arcs, rings far too small), and rings of other colours.
/// With `field`, the too-small rings stay under half the field set's smallest marker.
pub(crate) fn distractors(rng: &mut ChaCha8Rng, cv: &mut Canvas, n: usize, field: bool) {
    let s = cv.w as f64;
    let k = s / 299.0;
    for _ in 0..n {
        let col = distractor_colour(rng);
        let c = [rng.gen_range(0.0..s), rng.gen_range(0.0..s)];
        let mut m = Mask::new(cv.w, cv.h);
        match rng.gen_range(0..13) / 2 {
            0 => {
                // Filled blob / disc.
                let a = rng.gen_range(2.0..40.0) * k;
                let b = a * rng.gen_range(0.3..=1.0);
                let soft = if rng.gen_bool(0.5) {
                    rng.gen_range(0.0..a)
                } else {
                    0.0
                };
                cv.fill_ellipse(
                    c,
                    a,
                    b,
                    rng.gen_range(0.0..PI),
                    col,
                    rng.gen_range(0.5..=1.0),
                    soft,
                );
                continue;
            }
            1 => {
                // Straight line or straight chain of LEDs.
                let len = rng.gen_range(10.0..0.8 * s);
                let ang: f64 = rng.gen_range(0.0..PI);
                let e = [c[0] + len * ang.cos(), c[1] + len * ang.sin()];
                if rng.gen_bool(0.5) {
                    m.stroke(&[c, e], rng.gen_range(0.5..4.0) * k, 1.0);
                } else {
                    let n = rng.gen_range(5..40);
                    let r = rng.gen_range(0.7..3.0) * k;
                    for i in 0..n {
                        let t = i as f64 / n as f64;
                        m.disc([c[0] + t * (e[0] - c[0]), c[1] + t * (e[1] - c[1])], r, 1.0);
                    }
                }
            }
            2 => {
                // Text-like strokes: a row of glyphs of two to four short strokes each.
                let (gw, gh) = (rng.gen_range(4.0..20.0) * k, rng.gen_range(6.0..28.0) * k);
                let hw = rng.gen_range(0.5..2.5) * k;
                for g in 0..rng.gen_range(1..8) {
                    let ox = c[0] + g as f64 * gw * 1.3;
                    let mut p = [ox + rng.gen_range(0.0..gw), c[1] + rng.gen_range(0.0..gh)];
                    let mut pts = vec![p];
                    for _ in 0..rng.gen_range(2..5) {
                        p = [ox + rng.gen_range(0.0..gw), c[1] + rng.gen_range(0.0..gh)];
                        pts.push(p);
                    }
                    m.stroke(&pts, hw, 1.0);
                }
            }
            3 => {
                // A short arc (≤ 100°), nothing like §III-C's ≥ 180° marker arcs.
                let r = rng.gen_range(10.0..120.0) * k;
                let t0 = rng.gen_range(0.0..TAU);
                let span_t = rng.gen_range(0.2..1.75);
                let pts: Vec<[f64; 2]> = (0..=24)
                    .map(|i| {
                        let t = t0 + span_t * i as f64 / 24.0;
                        [c[0] + r * t.cos(), c[1] + r * t.sin()]
                    })
                    .collect();
                m.stroke(&pts, rng.gen_range(0.5..4.0) * k, 1.0);
            }
            4 => {
                // Rectangle, filled or outlined.
                let (hw, hh) = (rng.gen_range(3.0..50.0) * k, rng.gen_range(3.0..50.0) * k);
                let ang = rng.gen_range(0.0..PI);
                if rng.gen_bool(0.5) {
                    cv.fill_rect(c, hw, hh, ang, col, rng.gen_range(0.5..=1.0));
                    continue;
                }
                let (sn, cs) = ang.sin_cos();
                let corner = |x: f64, y: f64| [c[0] + cs * x - sn * y, c[1] + sn * x + cs * y];
                let pts = [
                    corner(-hw, -hh),
                    corner(hw, -hh),
                    corner(hw, hh),
                    corner(-hw, hh),
                    corner(-hw, -hh),
                ];
                m.stroke(&pts, rng.gen_range(0.5..3.0) * k, 1.0);
            }
            5 => {
                // A ring too small to be the marker (a ≥ 20·k): a small green circle.
                let r = if field {
                    rng.gen_range(1.0..0.5 * super::ring::FIELD_MIN_A) * k
                } else {
                    rng.gen_range(2.0..8.0) * k
                };
                m.stroke(
                    &(0..=20)
                        .map(|i| {
                            let t = TAU * i as f64 / 20.0;
                            [c[0] + r * t.cos(), c[1] + r * t.sin()]
                        })
                        .collect::<Vec<_>>(),
                    rng.gen_range(0.5..1.5) * k,
                    1.0,
                );
            }
            _ => {
                // A marker-shaped ring in a colour that is not green: colour matters, not shape.
                let mut ring = Ring::random(rng, cv.w, false);
                ring.colour = not_green(rng);
                ring.saturation = ring.saturation.min(0.4);
                ring.draw(cv, rng);
                continue;
            }
        }
        paint(rng, cv, &m, col, k);
    }
}

/// Green specks of varied shades at random positions (§III-C).
pub(crate) fn speckles(rng: &mut ChaCha8Rng, cv: &mut Canvas) {
    let s = cv.w as f64;
    let k = s / 299.0;
    let n = (rng.gen_range(0.0..400.0) * k * k) as usize;
    for _ in 0..n {
        let c = [rng.gen_range(0.0..s), rng.gen_range(0.0..s)];
        let r = rng.gen_range(0.3..1.5) * k;
        let col = green(rng);
        let gain = rng.gen_range(0.6f32..1.6);
        cv.fill_ellipse(
            c,
            r,
            r,
            0.0,
            [col[0] * gain, col[1] * gain, col[2] * gain],
            rng.gen_range(0.3..=1.0),
            0.0,
        );
    }
}

/// NoisyCutout's occlusions: rectangles of noise, of one colour, or of background moved from
/// elsewhere (the ring passing behind something). Rectangles may cover the ring, but at least
/// 60 % of its drawn arc stays visible so a "present" label stays honest.
pub(crate) fn occlusions(
    rng: &mut ChaCha8Rng,
    cv: &mut Canvas,
    clean: &Canvas,
    ring: Option<&[[f64; 2]]>,
) {
    let s = cv.w as f64;
    let n = rng.gen_range(1..=4);
    let mut hidden = vec![false; ring.map_or(0, |r| r.len())];
    for _ in 0..n {
        let mut chosen = None;
        for _try in 0..5 {
            let c = [rng.gen_range(0.0..s), rng.gen_range(0.0..s)];
            let (hw, hh) = (rng.gen_range(0.03..0.2) * s, rng.gen_range(0.03..0.2) * s);
            let ang = if rng.gen_bool(0.3) {
                rng.gen_range(0.0..PI)
            } else {
                0.0
            };
            let (sn, cs) = ang.sin_cos();
            let inside = |p: &[f64; 2]| {
                let (dx, dy) = (p[0] - c[0], p[1] - c[1]);
                (cs * dx + sn * dy).abs() < hw + 2.0 && (-sn * dx + cs * dy).abs() < hh + 2.0
            };
            let mut h2 = hidden.clone();
            if let Some(pts) = ring {
                for (h, p) in h2.iter_mut().zip(pts) {
                    *h |= inside(p);
                }
            }
            let visible = h2.iter().filter(|h| !**h).count();
            if visible as f64 >= 0.6 * h2.len() as f64 {
                hidden = h2;
                chosen = Some((c, hw, hh, ang));
                break;
            }
        }
        let Some((c, hw, hh, ang)) = chosen else {
            continue;
        };
        let kind = rng.gen_range(0..3);
        let base = [rng.gen::<f32>(), rng.gen::<f32>(), rng.gen::<f32>()];
        let amp = rng.gen_range(0.0f32..0.5);
        let (ox, oy) = (rng.gen_range(-0.5..0.5) * s, rng.gen_range(-0.5..0.5) * s);
        let (w, h) = (cv.w, cv.h);
        rect_coverage(c, hw, hh, ang, w, h, |x, y, cov| {
            let col = match kind {
                0 => {
                    let mut p = base;
                    for v in &mut p {
                        *v = (*v + amp * (rng.gen::<f32>() - 0.5)).clamp(0.0, 1.0);
                    }
                    p
                }
                1 => base,
                _ => clean.sample((x as f64 + 0.5 + ox) as f32, (y as f64 + 0.5 + oy) as f32),
            };
            cv.blend(y * w + x, col, cov);
        });
    }
}

/// NoisyCutout's blur: Gaussian (defocus) or linear motion (pan/tilt slews, a moving drone).
pub(crate) fn blur(rng: &mut ChaCha8Rng, cv: &mut Canvas) {
    let k = cv.w as f64 / 299.0;
    if rng.gen_bool(0.5) {
        cv.gaussian_blur(rng.gen_range(0.3..1.8) * k);
    } else {
        cv.motion_blur(rng.gen_range(2.0..10.0) * k, rng.gen_range(0.0..PI));
    }
}

/// Exposure: one gain for the whole frame, then the sensor clips.
pub(crate) fn expose(cv: &mut Canvas, gain: f32) {
    for p in &mut cv.px {
        for v in p.iter_mut() {
            *v = (*v * gain).clamp(0.0, 1.0);
        }
    }
}

/// Read noise plus signal-dependent shot noise, luminance-correlated or per channel.
pub(crate) fn sensor_noise(rng: &mut ChaCha8Rng, cv: &mut Canvas) {
    let read = rng.gen_range(0.0f32..0.03);
    let shot = rng.gen_range(0.0f32..0.05);
    let chroma = rng.gen_bool(0.4);
    for p in &mut cv.px {
        let common: f32 = rng.sample(StandardNormal);
        for v in p.iter_mut() {
            let z: f32 = if chroma {
                rng.sample(StandardNormal)
            } else {
                common
            };
            let sigma = read + shot * v.max(0.0).sqrt();
            *v = (*v + sigma * z).clamp(0.0, 1.0);
        }
    }
}

/// A JPEG round trip at a random quality: block and ringing artefacts like the camera's stream.
pub(crate) fn jpeg(rng: &mut ChaCha8Rng, img: &RgbImage) -> RgbImage {
    let q = rng.gen_range(20u8..=90);
    let mut buf = Vec::new();
    let enc = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut buf, q);
    if img.write_with_encoder(enc).is_err() {
        return img.clone();
    }
    match image::load_from_memory_with_format(&buf, image::ImageFormat::Jpeg) {
        Ok(d) => d.to_rgb8(),
        Err(_) => img.clone(),
    }
}

/// Mean luminance of `cv` at the given points (what lies under the ring before it is drawn).
pub(crate) fn luminance_at(cv: &Canvas, pts: &[[f64; 2]]) -> f32 {
    if pts.is_empty() {
        return 0.0;
    }
    let sum: f32 = pts
        .iter()
        .map(|p| {
            let c = cv.sample(p[0] as f32, p[1] as f32);
            0.3 * c[0] + 0.59 * c[1] + 0.11 * c[2]
        })
        .sum();
    sum / pts.len() as f32
}

/// How much the ring shows at the network's resolution: for each of `pts` (points on the
/// drawn arc), the mean over a `cell`-px box around it of the largest channel difference between
/// the image with the ring and the same image without it, in [0, 1]; the upper quartile over the
/// points (a ring of beads shows at its beads, a quarter or more of its arc, not between them).
pub(crate) fn contrast_along(
    without: &RgbImage,
    with: &RgbImage,
    pts: &[[f64; 2]],
    cell: f64,
) -> f32 {
    let (w, h) = (with.width() as usize, with.height() as usize);
    let (p0, p1) = (without.as_raw(), with.as_raw());
    let r = (0.5 * cell).max(0.5);
    let mut per_point: Vec<f32> = pts
        .iter()
        .map(|p| {
            let (x0, x1) = span(p[0], r, w);
            let (y0, y1) = span(p[1], r, h);
            let mut sum = 0u32;
            for y in y0..y1 {
                for x in x0..x1 {
                    let i = 3 * (y * w + x);
                    sum += (0..3)
                        .map(|k| p0[i + k].abs_diff(p1[i + k]))
                        .max()
                        .unwrap_or(0) as u32;
                }
            }
            let n = (x1 - x0) * (y1 - y0);
            if n == 0 {
                0.0
            } else {
                sum as f32 / (255.0 * n as f32)
            }
        })
        .collect();
    if per_point.is_empty() {
        return 0.0;
    }
    per_point.sort_by(f32::total_cmp);
    per_point[per_point.len() * 3 / 4]
}
