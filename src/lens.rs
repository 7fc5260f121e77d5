//! The camera's lens beyond the pinhole, and its mount: the principal point, radial distortion and
//! the level of the pan axis (issue 22). The rest of the geometry ([`crate::geometry`]) is an ideal
//! pinhole centred on the image with a vertical pan axis; this module maps what a real camera sees
//! onto it.
//!
//! Distortion is Brown's radial model on the focal plane at unit distance, relative to the
//! principal point (cx, cy): an ideal point x = (u − cx)/f appears at x·(1 + k1·r² + k2·r⁴),
//! r = |x|. The ideal pixel of the rest of the geometry is then w/2 + f·x: the principal point's
//! offset from the image centre is taken out with the distortion.
//!
//! Mount: the pan axis is the head frame's z and its pan reading's zero its x. The level base
//! frame (the one the outputs and the site use) is reached by turning the head frame about its z
//! by the yaw (the pan zero's azimuth in the base frame, positive left), then rolling it about x
//! (positive lifts y, the left side) and pitching it about y (positive lifts x, forward, as a
//! positive tilt does).

use crate::geometry::{self, Vec3};
use crate::types::Ellipse;
use serde::{Deserialize, Serialize};

/// The lens terms of one zoom position: principal point offset and k1, k2.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct LensAt {
    /// (cx − w/2, cy − h/2), pixels.
    pub offset_px: [f64; 2],
    pub k1: f64,
    pub k2: f64,
}

impl LensAt {
    pub fn is_ideal(&self) -> bool {
        self.offset_px == [0.0, 0.0] && self.k1 == 0.0 && self.k2 == 0.0
    }

    /// The radial factor 1 + k1·r² + k2·r⁴ at ideal radius `r`.
    fn factor(&self, r2: f64) -> f64 {
        1.0 + self.k1 * r2 + self.k2 * r2 * r2
    }

    /// Where an ideal focal-plane point appears.
    pub fn distort(&self, x: f64, y: f64) -> (f64, f64) {
        let s = self.factor(x * x + y * y);
        (x * s, y * s)
    }

    /// The ideal focal-plane point that appears at (xd, yd): Newton on the radius (the radial map
    /// is monotonic over the image wherever the configuration allows the coefficients).
    pub fn undistort(&self, xd: f64, yd: f64) -> (f64, f64) {
        let rd = (xd * xd + yd * yd).sqrt();
        if rd < 1e-12 || (self.k1 == 0.0 && self.k2 == 0.0) {
            return (xd, yd);
        }
        let mut r = rd;
        for _ in 0..12 {
            let r2 = r * r;
            let g = r * self.factor(r2) - rd;
            let dg = 1.0 + 3.0 * self.k1 * r2 + 5.0 * self.k2 * r2 * r2;
            if dg <= 1e-6 {
                break;
            }
            let step = g / dg;
            r -= step;
            if step.abs() < 1e-14 {
                break;
            }
        }
        (xd * r / rd, yd * r / rd)
    }

    /// The ideal (centred pinhole) pixel of an observed pixel, for focal length `f` and an image
    /// `w` × `h`.
    pub fn to_ideal_px(&self, u: f64, v: f64, f: f64, w: f64, h: f64) -> (f64, f64) {
        let xd = (u - w / 2.0 - self.offset_px[0]) / f;
        let yd = (v - h / 2.0 - self.offset_px[1]) / f;
        let (x, y) = self.undistort(xd, yd);
        (w / 2.0 + f * x, h / 2.0 + f * y)
    }

    /// The observed pixel of an ideal one (the inverse of [`to_ideal_px`](Self::to_ideal_px)).
    pub fn to_observed_px(&self, u: f64, v: f64, f: f64, w: f64, h: f64) -> (f64, f64) {
        let (x, y) = self.distort((u - w / 2.0) / f, (v - h / 2.0) / f);
        (
            w / 2.0 + self.offset_px[0] + f * x,
            h / 2.0 + self.offset_px[1] + f * y,
        )
    }

    /// An observed ellipse as the ideal camera would have seen it: the centre mapped exactly, the
    /// axes and angle through the map's Jacobian at the centre (the ring spans a few per cent of
    /// the image at most, where the map is linear to well under a pixel).
    pub fn ellipse_to_ideal(&self, e: &Ellipse, f: f64, w: f64, h: f64) -> Ellipse {
        if self.is_ideal() {
            return *e;
        }
        let (u0, v0) = self.to_ideal_px(e.u, e.v, f, w, h);
        // Central differences, ±1 px: the map's curvature is far below a pixel over that.
        let d = 1.0;
        let (ua, va) = self.to_ideal_px(e.u + d, e.v, f, w, h);
        let (ub, vb) = self.to_ideal_px(e.u - d, e.v, f, w, h);
        let (uc, vc) = self.to_ideal_px(e.u, e.v + d, f, w, h);
        let (ud, vd) = self.to_ideal_px(e.u, e.v - d, f, w, h);
        let j = [
            [(ua - ub) / (2.0 * d), (uc - ud) / (2.0 * d)],
            [(va - vb) / (2.0 * d), (vc - vd) / (2.0 * d)],
        ];
        let (a, b, phi) = map_ellipse_axes(e.a, e.b, e.phi, j);
        Ellipse::normalised(u0, v0, a, b, phi)
    }
}

/// The semi-axes and angle of the image of the ellipse (a, b, φ) under the linear map `j`: the
/// shape M·Mᵀ with M = J·R(φ)·diag(a, b), whose eigenvalues are the new axes squared.
pub fn map_ellipse_axes(a: f64, b: f64, phi: f64, j: [[f64; 2]; 2]) -> (f64, f64, f64) {
    let (s, c) = phi.sin_cos();
    // M = J·R·D, R's columns (c, s) and (−s, c).
    let m = [
        [
            (j[0][0] * c + j[0][1] * s) * a,
            (-j[0][0] * s + j[0][1] * c) * b,
        ],
        [
            (j[1][0] * c + j[1][1] * s) * a,
            (-j[1][0] * s + j[1][1] * c) * b,
        ],
    ];
    let sxx = m[0][0] * m[0][0] + m[0][1] * m[0][1];
    let syy = m[1][0] * m[1][0] + m[1][1] * m[1][1];
    let sxy = m[0][0] * m[1][0] + m[0][1] * m[1][1];
    let mean = (sxx + syy) / 2.0;
    let diff = ((sxx - syy) / 2.0).hypot(sxy);
    let l1 = mean + diff;
    let l2 = (mean - diff).max(0.0);
    let phi2 = 0.5 * (2.0 * sxy).atan2(sxx - syy);
    (l1.sqrt(), l2.sqrt(), phi2)
}

/// The lens over the zoom range: one value for every state, or one per state (interpolated
/// linearly at fractional zoom positions, held at the ends).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct LensModel {
    /// Principal point offsets from the image centre, pixels; empty = centred.
    pub offset_px: Vec<[f64; 2]>,
    /// k1 (empty = 0).
    pub k1: Vec<f64>,
    /// k2 (empty = 0).
    pub k2: Vec<f64>,
}

/// The value at a fractional state of a per-state list of `n` values read by `get`: none = 0,
/// one = every state, more = linear between states, held at the ends.
fn per_state(n: usize, zoom_pos: f64, get: impl Fn(usize) -> f64) -> f64 {
    match n {
        0 => 0.0,
        1 => get(0),
        n => {
            let z = if zoom_pos.is_finite() { zoom_pos } else { 0.0 }.clamp(0.0, (n - 1) as f64);
            let i = (z.floor() as usize).min(n - 2);
            let k = z - i as f64;
            get(i) + k * (get(i + 1) - get(i))
        }
    }
}

impl LensModel {
    /// The ideal lens (centred pinhole).
    pub fn ideal() -> Self {
        Self::default()
    }

    /// One lens at every zoom state.
    pub fn uniform(l: LensAt) -> Self {
        LensModel {
            offset_px: vec![l.offset_px],
            k1: vec![l.k1],
            k2: vec![l.k2],
        }
    }

    /// The same lens with every all-zero list emptied (one form for one lens, so that a file that
    /// writes the zeros and one that leaves them out compare equal).
    pub fn canonical(mut self) -> Self {
        if self.offset_px.iter().all(|o| *o == [0.0, 0.0]) {
            self.offset_px.clear();
        }
        if self.k1.iter().all(|&k| k == 0.0) {
            self.k1.clear();
        }
        if self.k2.iter().all(|&k| k == 0.0) {
            self.k2.clear();
        }
        self
    }

    pub fn is_ideal(&self) -> bool {
        self.offset_px.iter().all(|o| *o == [0.0, 0.0])
            && self.k1.iter().all(|&k| k == 0.0)
            && self.k2.iter().all(|&k| k == 0.0)
    }

    /// The lens at a (fractional) zoom state.
    pub fn at(&self, zoom_pos: f64) -> LensAt {
        let o = &self.offset_px;
        LensAt {
            offset_px: [
                per_state(o.len(), zoom_pos, |i| o[i][0]),
                per_state(o.len(), zoom_pos, |i| o[i][1]),
            ],
            k1: per_state(self.k1.len(), zoom_pos, |i| self.k1[i]),
            k2: per_state(self.k2.len(), zoom_pos, |i| self.k2[i]),
        }
    }
}

/// The smallest slope of the radial map r ↦ r·(1 + k1·r² + k2·r⁴) for r up to `r_max`: the map
/// is invertible (one ideal point per observed one) while it stays well above 0.
pub fn min_radial_slope(k1: f64, k2: f64, r_max: f64) -> f64 {
    (0..=64)
        .map(|i| {
            let r2 = (r_max * i as f64 / 64.0).powi(2);
            1.0 + 3.0 * k1 * r2 + 5.0 * k2 * r2 * r2
        })
        .fold(f64::INFINITY, f64::min)
}

/// The head's orientation in the level base frame: the pan zero's azimuth (yaw), and the pan
/// axis' tilt from the vertical (roll about the head's x, pitch about its y).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Mount {
    pub roll_rad: f64,
    pub pitch_rad: f64,
    pub yaw_rad: f64,
}

impl Mount {
    /// A level head whose pan zero is the base frame's x.
    pub fn is_level(&self) -> bool {
        self.roll_rad == 0.0 && self.pitch_rad == 0.0 && self.yaw_rad == 0.0
    }

    /// Head frame → level base frame: R_y(−pitch)·R_x(roll)·R_z(yaw)·p.
    pub fn head_to_level(&self, p: Vec3) -> Vec3 {
        if self.is_level() {
            return p;
        }
        let (sy, cy) = self.yaw_rad.sin_cos();
        let p = [cy * p[0] - sy * p[1], sy * p[0] + cy * p[1], p[2]];
        let (sr, cr) = self.roll_rad.sin_cos();
        let y1 = cr * p[1] - sr * p[2];
        let z1 = sr * p[1] + cr * p[2];
        let x1 = p[0];
        let (sp, cp) = self.pitch_rad.sin_cos();
        [cp * x1 - sp * z1, y1, sp * x1 + cp * z1]
    }

    /// Level base frame → head frame (the inverse).
    pub fn level_to_head(&self, p: Vec3) -> Vec3 {
        if self.is_level() {
            return p;
        }
        let (sp, cp) = self.pitch_rad.sin_cos();
        let x1 = cp * p[0] + sp * p[2];
        let z1 = -sp * p[0] + cp * p[2];
        let y1 = p[1];
        let (sr, cr) = self.roll_rad.sin_cos();
        let q = [x1, cr * y1 + sr * z1, -sr * y1 + cr * z1];
        let (sy, cy) = self.yaw_rad.sin_cos();
        [cy * q[0] + sy * q[1], -sy * q[0] + cy * q[1], q[2]]
    }

    /// The head → level rotation as a matrix (for covariances).
    pub fn matrix(&self) -> [[f64; 3]; 3] {
        let cols = [
            self.head_to_level([1.0, 0.0, 0.0]),
            self.head_to_level([0.0, 1.0, 0.0]),
            self.head_to_level([0.0, 0.0, 1.0]),
        ];
        let mut m = [[0.0; 3]; 3];
        for (j, c) in cols.iter().enumerate() {
            for i in 0..3 {
                m[i][j] = c[i];
            }
        }
        m
    }
}

/// Degrees between two directions (for tests and reports).
pub fn angle_between(a: Vec3, b: Vec3) -> f64 {
    let c = geometry::dot(geometry::normalize(a), geometry::normalize(b)).clamp(-1.0, 1.0);
    c.acos()
}

#[cfg(test)]
mod tests {
    use super::*;

    const W: f64 = 1920.0;
    const H: f64 = 1080.0;

    fn lens() -> LensAt {
        LensAt {
            offset_px: [14.0, -9.0],
            k1: -0.08,
            k2: 0.01,
        }
    }

    #[test]
    fn distortion_round_trips_over_the_whole_image() {
        let l = lens();
        let f = geometry::focal_px(54f64.to_radians(), W);
        for &(u, v) in &[
            (0.0, 0.0),
            (W, H),
            (960.0, 540.0),
            (100.0, 1000.0),
            (1800.0, 60.0),
        ] {
            let (iu, iv) = l.to_ideal_px(u, v, f, W, H);
            let (bu, bv) = l.to_observed_px(iu, iv, f, W, H);
            assert!(
                (bu - u).abs() < 1e-9 && (bv - v).abs() < 1e-9,
                "{u},{v} -> {bu},{bv}"
            );
        }
        // The principal point is where the ideal centre appears.
        let (pu, pv) = l.to_observed_px(W / 2.0, H / 2.0, f, W, H);
        assert!((pu - 974.0).abs() < 1e-12 && (pv - 531.0).abs() < 1e-12);
    }

    #[test]
    fn an_ellipse_maps_as_its_points_do() {
        // Points of an observed ellipse, undistorted one by one, lie on the mapped ellipse within
        // 0.1 px (the map's second order: 0.03 px here), near the corner of a wide view where distortion is strongest.
        let l = lens();
        let f = geometry::focal_px(54f64.to_radians(), W);
        let e = Ellipse::normalised(1700.0, 150.0, 40.0, 22.0, 0.4);
        let m = l.ellipse_to_ideal(&e, f, W, H);
        let (s, c) = m.phi.sin_cos();
        for k in 0..36 {
            let t = k as f64 * std::f64::consts::PI / 18.0;
            let (es, ec) = e.phi.sin_cos();
            let (x, y) = (e.a * t.cos(), e.b * t.sin());
            let (u, v) = (e.u + ec * x - es * y, e.v + es * x + ec * y);
            let (iu, iv) = l.to_ideal_px(u, v, f, W, H);
            // In the mapped ellipse's axes the point satisfies (x/a)² + (y/b)² = 1.
            let (du, dv) = (iu - m.u, iv - m.v);
            let (px, py) = (c * du + s * dv, -s * du + c * dv);
            let q = (px / m.a).powi(2) + (py / m.b).powi(2);
            let err_px = (q.sqrt() - 1.0) * m.b;
            assert!(err_px.abs() < 0.1, "point {k}: {err_px} px off");
        }
        // Barrel distortion (k1 < 0) shrinks the corner: the ideal ring is larger.
        assert!(m.a > e.a);
    }

    #[test]
    fn the_mount_rotates_as_documented() {
        let m = Mount {
            pitch_rad: 2f64.to_radians(),
            ..Mount::default()
        };
        // A positive pitch lifts the head's forward axis.
        let x = m.head_to_level([1.0, 0.0, 0.0]);
        assert!((x[2] - 2f64.to_radians().sin()).abs() < 1e-12);
        let r = Mount {
            roll_rad: 1f64.to_radians(),
            ..Mount::default()
        };
        // A positive yaw turns the pan zero to the left.
        let y = Mount {
            yaw_rad: 0.1,
            ..Mount::default()
        };
        assert!((y.head_to_level([1.0, 0.0, 0.0])[1] - 0.1f64.sin()).abs() < 1e-12);
        // A positive roll lifts the head's left axis.
        assert!(r.head_to_level([0.0, 1.0, 0.0])[2] > 0.0);
        let both = Mount {
            roll_rad: 0.7f64.to_radians(),
            pitch_rad: -0.4f64.to_radians(),
            yaw_rad: 1.5f64.to_radians(),
        };
        let p = [3.0, -2.0, 5.0];
        let back = both.level_to_head(both.head_to_level(p));
        assert!(geometry::norm(geometry::sub(back, p)) < 1e-12);
        let mm = both.matrix();
        let q = both.head_to_level(p);
        for i in 0..3 {
            let via: f64 = (0..3).map(|j| mm[i][j] * p[j]).sum();
            assert!((via - q[i]).abs() < 1e-12);
        }
    }

    #[test]
    fn per_state_values_interpolate_and_hold() {
        let m = LensModel {
            offset_px: vec![[0.0, 0.0], [10.0, -4.0]],
            k1: vec![-0.1, 0.0, 0.05],
            k2: vec![],
        };
        let l = m.at(0.5);
        assert!((l.offset_px[0] - 5.0).abs() < 1e-12 && (l.offset_px[1] + 2.0).abs() < 1e-12);
        assert!((l.k1 + 0.05).abs() < 1e-12 && l.k2 == 0.0);
        assert!((m.at(7.0).k1 - 0.05).abs() < 1e-12);
        assert!(LensModel::ideal().at(3.0).is_ideal());
        assert!(min_radial_slope(-0.1, 0.0, 0.6) > 0.8);
        assert!(min_radial_slope(-2.0, 0.0, 0.6) < 0.0);
    }
}
