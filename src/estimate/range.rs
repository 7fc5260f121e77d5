//! Range from the ring's apparent size, Eq. (4) (§III-F): ρ = D·w/(2·d_o)·cot(HFOV/2).
//!
//! d_o = 2a is the observed diameter in full-frame pixels (the semi-major axis does not shrink
//! with the ring's tilt, §III-A), w the frame width in pixels. Since f = (w/2)·cot(HFOV/2) is the
//! focal length in pixels, this is the pinhole relation d_o = f·D/ρ for a ring near the optical
//! axis.

/// ρ in metres from the ring's diameter `diameter_m`, the frame width `width_px`, the observed
/// diameter `observed_diameter_px` (= 2a) and the horizontal field of view `hfov_rad` (Eq. (4)).
pub fn range_from_size(
    diameter_m: f64,
    width_px: f64,
    observed_diameter_px: f64,
    hfov_rad: f64,
) -> f64 {
    diameter_m * width_px / (2.0 * observed_diameter_px) / (hfov_rad / 2.0).tan()
}

/// The inverse of [`range_from_size`]: the observed diameter in pixels of a ring at `rho_m`.
pub fn size_from_range(diameter_m: f64, width_px: f64, rho_m: f64, hfov_rad: f64) -> f64 {
    diameter_m * width_px / (2.0 * rho_m) / (hfov_rad / 2.0).tan()
}

/// First-order standard deviation of ρ from the semi-major axis' pixel noise: ρ ∝ 1/a, so
/// σρ = ρ·σa/a.
pub fn range_sigma(rho: f64, a_px: f64, sigma_a_px: f64) -> f64 {
    rho * sigma_a_px / a_px
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{add, scale, CameraView};

    const D: f64 = 0.30;
    const W: f64 = 1920.0;

    #[test]
    fn size_and_range_round_trip() {
        for &hfov_deg in &[54.0, 30.67, 8.59] {
            let hfov = f64::to_radians(hfov_deg);
            for &rho in &[1.0, 7.5, 40.0, 120.0] {
                let d_o = size_from_range(D, W, rho, hfov);
                let back = range_from_size(D, W, d_o, hfov);
                assert!(
                    (back - rho).abs() < 1e-12 * rho,
                    "{rho} -> {d_o} px -> {back}"
                );
            }
        }
    }

    #[test]
    fn matches_pinhole_projection_of_a_fronto_parallel_disc() {
        // A disc of diameter D facing the camera on its optical axis, for several poses and
        // zooms: project the ends of a horizontal and a vertical diameter exactly and compare.
        for &(pan, tilt, hfov_deg, rho) in &[
            (0.0, 0.0, 54.0, 10.0),
            (0.7, 0.4, 24.21, 25.0),
            (-2.0, 1.2, 8.59, 80.0),
            (3.0, -0.3, 45.01, 2.0),
        ] {
            let view = CameraView {
                pan,
                tilt,
                hfov: f64::to_radians(hfov_deg),
                width: W,
                height: 1080.0,
            };
            let centre = scale(view.to_base([1.0, 0.0, 0.0]), rho);
            let side = scale(view.to_base([0.0, 1.0, 0.0]), D / 2.0);
            let up = scale(view.to_base([0.0, 0.0, 1.0]), D / 2.0);
            let span = |half: [f64; 3]| {
                let (u1, v1, _) = view.project(add(centre, half)).unwrap();
                let (u2, v2, _) = view.project(add(centre, scale(half, -1.0))).unwrap();
                ((u1 - u2).powi(2) + (v1 - v2).powi(2)).sqrt()
            };
            for d_o in [span(side), span(up)] {
                let est = range_from_size(D, W, d_o, view.hfov);
                assert!(
                    (est - rho).abs() < 1e-9 * rho,
                    "pose {pan},{tilt}: {est} vs {rho}"
                );
                let d_pred = size_from_range(D, W, rho, view.hfov);
                assert!((d_pred - d_o).abs() < 1e-9 * d_o);
            }
        }
    }

    #[test]
    fn range_sigma_is_first_order_propagation() {
        let hfov = f64::to_radians(54.0);
        let rho = 12.0;
        let a = size_from_range(D, W, rho, hfov) / 2.0;
        let sigma_a = 0.4;
        let sigma = range_sigma(rho, a, sigma_a);
        // Central difference of ρ(a) over ±σa.
        let r_plus = range_from_size(D, W, 2.0 * (a + sigma_a), hfov);
        let r_minus = range_from_size(D, W, 2.0 * (a - sigma_a), hfov);
        let slope = (r_minus - r_plus) / 2.0;
        assert!((sigma - slope).abs() < 0.01 * sigma, "{sigma} vs {slope}");
    }
}
