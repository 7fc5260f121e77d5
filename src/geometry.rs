//! Camera geometry shared by the estimator, the controller and the simulator.
//!
//! Camera base frame (DESIGN.md): origin at the pan/tilt centre, x forward (pan = tilt = 0), y left,
//! z up. Pan ψ0 is positive to the left (about +z), tilt ε0 positive upwards. In the camera's own
//! frame the pinhole ray of pixel (u, v) is (f, −(u − w/2), −(v − h/2)), f = (w/2)/tan(HFOV/2), and
//! the base-frame direction is R_z(ψ0)·R_y(−ε0)·ray/|ray|.
//!
//! Hand-written on `[f64; 3]`: two closed-form rotations and a projection, which every recorded
//! figure was computed with to the last bit (nalgebra orders the sums differently, and the closed
//! loop turns such rounding into another trajectory); the estimator's covariance, real linear
//! algebra, is nalgebra's (`estimate::localiser::position_covariance`).

/// A 3-vector in metres (or a unit direction).
pub type Vec3 = [f64; 3];

pub fn dot(a: Vec3, b: Vec3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

pub fn norm(a: Vec3) -> f64 {
    dot(a, a).sqrt()
}

pub fn sub(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

pub fn add(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

pub fn scale(a: Vec3, k: f64) -> Vec3 {
    [a[0] * k, a[1] * k, a[2] * k]
}

pub fn cross(a: Vec3, b: Vec3) -> Vec3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

pub fn normalize(a: Vec3) -> Vec3 {
    let n = norm(a);
    scale(a, 1.0 / n)
}

/// Vertical field of view from the horizontal one: VFOV = 2·atan(tan(HFOV/2)·h/w).
pub fn vfov(hfov: f64, width: f64, height: f64) -> f64 {
    2.0 * ((hfov / 2.0).tan() * height / width).atan()
}

/// Focal length in pixels: f = (w/2)/tan(HFOV/2).
pub fn focal_px(hfov: f64, width: f64) -> f64 {
    (width / 2.0) / (hfov / 2.0).tan()
}

/// The pan/tilt orientation of a camera, with its field of view and image size.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraView {
    pub pan: f64,
    pub tilt: f64,
    pub hfov: f64,
    pub width: f64,
    pub height: f64,
}

impl CameraView {
    pub fn focal(&self) -> f64 {
        focal_px(self.hfov, self.width)
    }

    /// Camera-frame → base-frame rotation R_z(ψ0)·R_y(−ε0) applied to `r`.
    pub fn to_base(&self, r: Vec3) -> Vec3 {
        // R_y(−ε): a positive tilt raises the optical axis (x towards +z).
        let (st, ct) = self.tilt.sin_cos();
        let x1 = ct * r[0] - st * r[2];
        let z1 = st * r[0] + ct * r[2];
        let y1 = r[1];
        let (sp, cp) = self.pan.sin_cos();
        [cp * x1 - sp * y1, sp * x1 + cp * y1, z1]
    }

    /// Base-frame → camera-frame (the inverse of [`to_base`](Self::to_base)).
    pub fn to_camera(&self, p: Vec3) -> Vec3 {
        let (sp, cp) = self.pan.sin_cos();
        let x1 = cp * p[0] + sp * p[1];
        let y1 = -sp * p[0] + cp * p[1];
        let z1 = p[2];
        let (st, ct) = self.tilt.sin_cos();
        [ct * x1 + st * z1, y1, -st * x1 + ct * z1]
    }

    /// Unit direction in the base frame of the ray through pixel (u, v).
    pub fn pixel_ray(&self, u: f64, v: f64) -> Vec3 {
        let r = [
            self.focal(),
            -(u - self.width / 2.0),
            -(v - self.height / 2.0),
        ];
        normalize(self.to_base(r))
    }

    /// Projects a base-frame point to pixels; `None` when it is behind the camera.
    /// Also returns the depth along the optical axis.
    pub fn project(&self, p: Vec3) -> Option<(f64, f64, f64)> {
        let c = self.to_camera(p);
        if c[0] <= 1e-9 {
            return None;
        }
        let f = self.focal();
        let u = self.width / 2.0 - f * c[1] / c[0];
        let v = self.height / 2.0 - f * c[2] / c[0];
        Some((u, v, c[0]))
    }

    /// The marker's angular offsets (θp, θt) from the image centre in our signs (DESIGN.md):
    /// θp = −atan(2(u − w/2)/w · tan(HFOV/2)), θt = −atan(2(v − h/2)/h · tan(VFOV/2)).
    pub fn offset_angles(&self, u: f64, v: f64) -> (f64, f64) {
        let vf = vfov(self.hfov, self.width, self.height);
        let tp = -(2.0 * (u - self.width / 2.0) / self.width * (self.hfov / 2.0).tan()).atan();
        let tt = -(2.0 * (v - self.height / 2.0) / self.height * (vf / 2.0).tan()).atan();
        (tp, tt)
    }
}

/// Azimuth (about +z from +x, positive left) and elevation (up from the x–y plane) of a direction.
pub fn direction_to_az_el(d: Vec3) -> (f64, f64) {
    let az = d[1].atan2(d[0]);
    let el = d[2].atan2((d[0] * d[0] + d[1] * d[1]).sqrt());
    (az, el)
}

/// Unit direction from azimuth and elevation.
pub fn az_el_to_direction(az: f64, el: f64) -> Vec3 {
    let (sa, ca) = az.sin_cos();
    let (se, ce) = el.sin_cos();
    [ce * ca, ce * sa, se]
}

/// Spherical (ρ, azimuth, elevation) → Cartesian in the camera base frame (the rotation form of
/// Eq. (7), with our axes).
pub fn spherical_to_cartesian(rho: f64, az: f64, el: f64) -> Vec3 {
    scale(az_el_to_direction(az, el), rho)
}

/// Cartesian → spherical (ρ, azimuth, elevation).
pub fn cartesian_to_spherical(p: Vec3) -> (f64, f64, f64) {
    let rho = norm(p);
    let (az, el) = direction_to_az_el(p);
    (rho, az, el)
}

/// The paper-faithful additive direction of Eq. (7): azimuth ψ0 + θp and elevation ε0 + θt, exact
/// only near level (DESIGN.md); kept for the report's comparison row.
pub fn additive_az_el(view: &CameraView, u: f64, v: f64) -> (f64, f64) {
    let (tp, tt) = view.offset_angles(u, v);
    (view.pan + tp, view.tilt + tt)
}

/// R·C·Rᵀ.
pub fn rotate_cov(r: &[[f64; 3]; 3], c: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let mut rc = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            rc[i][j] = (0..3).map(|k| r[i][k] * c[k][j]).sum();
        }
    }
    let mut out = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            out[i][j] = (0..3).map(|k| rc[i][k] * r[j][k]).sum();
        }
    }
    out
}

/// Wraps an angle to (−π, π].
pub fn wrap_pi(a: f64) -> f64 {
    use std::f64::consts::PI;
    let mut x = (a + PI).rem_euclid(2.0 * PI) - PI;
    if x <= -PI {
        x += 2.0 * PI;
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;

    fn view(pan: f64, tilt: f64) -> CameraView {
        CameraView {
            pan,
            tilt,
            hfov: 54f64.to_radians(),
            width: 1920.0,
            height: 1080.0,
        }
    }

    #[test]
    fn spherical_cartesian_round_trip() {
        for &(rho, az, el) in &[
            (1.0, 0.0, 0.0),
            (12.5, 1.2, 0.7),
            (3.0, -2.9, -0.4),
            (40.0, 3.0, 1.5),
        ] {
            let p = spherical_to_cartesian(rho, az, el);
            let (r2, a2, e2) = cartesian_to_spherical(p);
            assert!((r2 - rho).abs() < 1e-12 * rho.max(1.0));
            assert!(wrap_pi(a2 - az).abs() < 1e-12);
            assert!((e2 - el).abs() < 1e-12);
        }
    }

    #[test]
    fn centre_pixel_looks_along_pose() {
        let v = view(0.3, 0.5);
        let d = v.pixel_ray(960.0, 540.0);
        let (az, el) = direction_to_az_el(d);
        assert!((az - 0.3).abs() < 1e-12 && (el - 0.5).abs() < 1e-12);
    }

    #[test]
    fn project_inverts_pixel_ray() {
        let v = view(-0.7, 0.9);
        for &(u, w) in &[(10.0, 20.0), (1900.0, 1000.0), (960.0, 3.0), (500.0, 700.0)] {
            let p = scale(v.pixel_ray(u, w), 7.0);
            let (u2, w2, depth) = v.project(p).unwrap();
            assert!(
                (u2 - u).abs() < 1e-9 && (w2 - w).abs() < 1e-9,
                "{u},{w} -> {u2},{w2}"
            );
            assert!(depth > 0.0);
        }
    }

    #[test]
    fn signs_right_is_negative_pan_up_is_positive_tilt() {
        let v = view(0.0, 0.0);
        let (tp, tt) = v.offset_angles(1500.0, 200.0);
        assert!(tp < 0.0 && tt > 0.0);
        let d = v.pixel_ray(1500.0, 200.0);
        assert!(d[1] < 0.0 && d[2] > 0.0);
        // Near level, additive and rotation forms agree to first order.
        let (az, el) = direction_to_az_el(v.pixel_ray(1000.0, 560.0));
        let (az2, el2) = additive_az_el(&v, 1000.0, 560.0);
        assert!((az - az2).abs() < 1e-3 && (el - el2).abs() < 1e-3);
    }

    #[test]
    fn edge_pixel_is_half_hfov_away() {
        let v = view(0.0, 0.0);
        let d = v.pixel_ray(1920.0, 540.0);
        let (az, _) = direction_to_az_el(d);
        assert!((az + 27f64.to_radians()).abs() < 1e-12);
    }
}
