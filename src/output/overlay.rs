//! What the status page and `sim --save-frames --overlay` draw on a frame: the ROIs looked at,
//! the detected ellipse and (in the simulator) the true ring, 2 px lines in fixed colours.

use crate::types::{Ellipse, RgbImage, Roi};

/// Yellow: the regions the detector looked at.
pub const ROI: [u8; 3] = [255, 200, 0];
/// Magenta: the detected ellipse.
pub const DETECTION: [u8; 3] = [255, 0, 255];
/// Cyan: the true ring (simulator only).
pub const TRUTH: [u8; 3] = [0, 230, 255];

fn put(img: &mut RgbImage, x: i64, y: i64, c: [u8; 3]) {
    if x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
        img.put_pixel(x as u32, y as u32, image::Rgb(c));
    }
}

/// A rectangle outline, 2 px inside `r`.
pub fn draw_rect(img: &mut RgbImage, r: &Roi, c: [u8; 3]) {
    let (x0, y0) = (r.x as i64, r.y as i64);
    let (x1, y1) = (x0 + r.w as i64 - 1, y0 + r.h as i64 - 1);
    for t in 0..2 {
        for x in x0..=x1 {
            put(img, x, y0 + t, c);
            put(img, x, y1 - t, c);
        }
        for y in y0..=y1 {
            put(img, x0 + t, y, c);
            put(img, x1 - t, y, c);
        }
    }
}

/// An ellipse outline, 3 px wide.
pub fn draw_ellipse(img: &mut RgbImage, e: &Ellipse, c: [u8; 3]) {
    let n = ((e.a * 8.0) as usize).clamp(64, 4096);
    let (s, co) = e.phi.sin_cos();
    for k in 0..n {
        let t = k as f64 / n as f64 * std::f64::consts::TAU;
        let (x, y) = (e.a * t.cos(), e.b * t.sin());
        let (u, v) = (e.u + x * co - y * s, e.v + x * s + y * co);
        for (dx, dy) in [(0, 0), (1, 0), (0, 1), (-1, 0), (0, -1)] {
            put(img, u.round() as i64 + dx, v.round() as i64 + dy, c);
        }
    }
}
