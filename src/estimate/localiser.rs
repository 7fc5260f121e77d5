//! From one frame's ellipse and PTZ pose to a 3D position (§III-F): HFOV smoothed while zooming,
//! range from size (Eq. (4)), a range filter, azimuth/elevation smoothing, and the ray through the
//! pan/tilt pose.

use super::butterworth::{AngleLowPass, LowPass};
use super::particle::{Observation, ParticleFilter, PfParams, SigmaRule};
use super::range::range_from_size;
use super::EstimateError;
use crate::geometry::{self, CameraView, Vec3};
use crate::lens::{LensModel, Mount};
use crate::ptz::ZoomTable;
use crate::types::{Detection, PtzPose};
use serde::{Deserialize, Serialize};

/// Which filter smooths ρ.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RangeFilter {
    /// ρ straight from Eq. (4).
    None,
    /// The paper's baseline: 1st-order Butterworth at 1 Hz on ρ.
    Butterworth,
    /// SIR particle filter with a fixed RBF σ (the paper's σ = 0.5 and 3.0 baselines).
    ParticleFixed(f64),
    /// The paper's adaptive particle filter, σ = max(λ|φ|, σmin) (Eq. (6)).
    Apf,
    /// Our eccentricity-aware variant: φ counts only as far as the ellipse is eccentric.
    ApfEccentric,
}

impl RangeFilter {
    pub fn label(&self) -> String {
        match self {
            RangeFilter::None => "no filter".into(),
            RangeFilter::Butterworth => "BW 1 Hz".into(),
            RangeFilter::ParticleFixed(s) => format!("PF σ={s:.1}"),
            RangeFilter::Apf => "APF |φ|".into(),
            RangeFilter::ApfEccentric => "APF |φ|·ecc".into(),
        }
    }
}

/// How the direction of the marker is formed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DirectionModel {
    /// The pinhole ray rotated by the pose (exact; the product's choice).
    Rotation,
    /// The paper's Eq. (7): ψ0 + θp, ε0 + θt (exact only near level).
    Additive,
}

/// Where the HFOV of a frame comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HfovSource {
    /// The zoom table interpolated at the zoom position the camera reports for the frame's
    /// exposure time (ours: the zoom's real motion, no lag).
    ReportedPosition,
    /// The table's HFOV of the reported zoom state through a 3rd-order Butterworth at 0.6 Hz, the
    /// paper's way of bridging a zoom transition (§III-F).
    StateFiltered,
}

/// Parameters of the localiser, the paper's values by default.
#[derive(Debug, Clone, PartialEq)]
pub struct LocaliserParams {
    pub marker_diameter_m: f64,
    pub width_px: f64,
    pub height_px: f64,
    pub zoom_table: ZoomTable,
    /// Rate the filters are designed for; they redesign for the actual interval between frames.
    pub nominal_rate_hz: f64,
    /// 3rd-order Butterworth at 0.6 Hz on HFOV (§III-F).
    pub hfov_filter: (usize, f64),
    /// 1st-order Butterworth at 2 Hz on azimuth and elevation (§III-F).
    pub angle_filter: (usize, f64),
    /// 1st-order Butterworth at 1 Hz on ρ (the baseline of Tables II–III).
    pub range_butterworth: (usize, f64),
    pub pf: PfParams,
    /// λ of Eq. (6), m/rad.
    pub lambda: f64,
    /// σmin of Eq. (6), m.
    pub sigma_min: f64,
    pub direction: DirectionModel,
    pub hfov_source: HfovSource,
    /// Pixel noise of the ellipse centre (u and v each), for the covariance across the ray, where
    /// the detection states none (a fit on the LED pixels).
    pub centre_sigma_px: f64,
    /// Noise of the semi-major axis, for ρ's variance where the filter gives none.
    pub size_sigma_px: f64,
    /// After this long without a measurement the filters start afresh.
    pub reset_after_s: f64,
    /// The lens beyond the pinhole (principal point, radial distortion): detections are mapped
    /// to the ideal camera before range and direction.
    pub lens: LensModel,
    /// The head's pan zero and the pan axis' tilt: directions are rotated into the level base frame.
    pub mount: Mount,
}

/// A low-pass cutoff of `hz` for frames at `rate_hz`: as given while it is below 0.4 of the
/// Nyquist frequency (every rate from 10 fps up keeps the paper's cutoffs), else that fraction,
/// so a slow source (`[source] fps = 4`, `sim --fps 0.5`) still gets filters that can be designed.
pub fn follow_rate(hz: f64, rate_hz: f64) -> f64 {
    hz.min(0.4 * rate_hz / 2.0)
}

impl LocaliserParams {
    /// The paper's parameters for frames of `width_px` × `height_px` at `rate_hz`; the filters'
    /// cutoffs follow a rate too slow for them ([`follow_rate`]).
    pub fn paper(width_px: f64, height_px: f64, rate_hz: f64) -> Self {
        LocaliserParams {
            marker_diameter_m: 0.30,
            width_px,
            height_px,
            zoom_table: ZoomTable::paper(),
            nominal_rate_hz: rate_hz,
            hfov_filter: (3, follow_rate(0.6, rate_hz)),
            angle_filter: (1, follow_rate(2.0, rate_hz)),
            range_butterworth: (1, follow_rate(1.0, rate_hz)),
            pf: PfParams::default(),
            lambda: 15.0,
            sigma_min: 0.5,
            direction: DirectionModel::Rotation,
            hfov_source: HfovSource::ReportedPosition,
            centre_sigma_px: 1.0,
            size_sigma_px: 1.0,
            reset_after_s: 2.0,
            lens: LensModel::ideal(),
            mount: Mount::default(),
        }
    }
}

/// The covariance of p = ρ·d (DESIGN: "Covariance"): ρ's variance along the direction `d`, and the
/// centre's pixel noise (σ in u and in v, independent) through the Jacobian of the ray at pixel
/// (u, v): ∂ray/∂u = R·(I − n̂n̂ᵀ)·(0, −1, 0)/|r| for the camera-frame ray r = (f, −(u − w/2),
/// −(v − h/2)), n̂ = r/|r|, R the pan/tilt rotation; the same for v with (0, 0, −1). Off the image
/// centre a pixel spans a smaller angle (|r| > f), and the two directions differ.
pub fn position_covariance(
    view: &CameraView,
    u: f64,
    v: f64,
    d: Vec3,
    rho: f64,
    rho_var: f64,
    centre_sigma_px: f64,
) -> [[f64; 3]; 3] {
    use nalgebra::{Matrix3, Rotation3, Vector3};
    let r = Vector3::new(
        view.focal(),
        -(u - view.width / 2.0),
        -(v - view.height / 2.0),
    );
    let len = r.norm();
    let n = r / len;
    let across = (Matrix3::identity() - n * n.transpose()) / len;
    let rot = Rotation3::from_axis_angle(&Vector3::z_axis(), view.pan)
        * Rotation3::from_axis_angle(&Vector3::y_axis(), -view.tilt);
    let j_u = rot * (across * Vector3::new(0.0, -1.0, 0.0));
    let j_v = rot * (across * Vector3::new(0.0, 0.0, -1.0));
    let d = Vector3::from(d);
    let c = d * d.transpose() * rho_var
        + (j_u * j_u.transpose() + j_v * j_v.transpose()) * (rho * centre_sigma_px).powi(2);
    let mut out = [[0.0; 3]; 3];
    for (i, row) in out.iter_mut().enumerate() {
        for (k, x) in row.iter_mut().enumerate() {
            *x = c[(i, k)];
        }
    }
    out
}

/// One position estimate (DESIGN: the shared output schema's numbers).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Estimate {
    pub t_s: f64,
    /// Position of the ring centre in the camera base frame.
    pub position_m: Vec3,
    /// Covariance of the position, m², camera base frame.
    pub covariance_m2: [[f64; 3]; 3],
    /// Filtered range.
    pub rho_m: f64,
    /// Range from this frame's size alone.
    pub rho_measured_m: f64,
    pub rho_var_m2: f64,
    pub azimuth_rad: f64,
    pub elevation_rad: f64,
    pub hfov_rad: f64,
    pub zoom_state: u8,
    pub score: f64,
}

enum Filter {
    None,
    Butterworth(LowPass),
    Particle(ParticleFilter),
}

/// The estimator of one processing chain.
pub struct Localiser {
    p: LocaliserParams,
    kind: RangeFilter,
    hfov_lp: LowPass,
    az_lp: AngleLowPass,
    el_lp: AngleLowPass,
    filter: Filter,
    seed: u64,
    last_t: Option<f64>,
    last_measurement_t: Option<f64>,
    hfov: Option<f64>,
}

impl Localiser {
    pub fn new(p: LocaliserParams, kind: RangeFilter, seed: u64) -> Result<Self, EstimateError> {
        let rate = p.nominal_rate_hz;
        Ok(Localiser {
            hfov_lp: LowPass::new(p.hfov_filter.0, p.hfov_filter.1, rate)?,
            az_lp: AngleLowPass::new(p.angle_filter.0, p.angle_filter.1, rate)?,
            el_lp: AngleLowPass::new(p.angle_filter.0, p.angle_filter.1, rate)?,
            filter: Self::make_filter(&p, kind, seed)?,
            p,
            kind,
            seed,
            last_t: None,
            last_measurement_t: None,
            hfov: None,
        })
    }

    fn make_filter(
        p: &LocaliserParams,
        kind: RangeFilter,
        seed: u64,
    ) -> Result<Filter, EstimateError> {
        let pf = |rule| Filter::Particle(ParticleFilter::new(p.pf, rule, seed));
        Ok(match kind {
            RangeFilter::None => Filter::None,
            RangeFilter::Butterworth => Filter::Butterworth(LowPass::new(
                p.range_butterworth.0,
                p.range_butterworth.1,
                p.nominal_rate_hz,
            )?),
            RangeFilter::ParticleFixed(s) => pf(SigmaRule::Fixed(s)),
            RangeFilter::Apf => pf(SigmaRule::Phi {
                lambda: p.lambda,
                sigma_min: p.sigma_min,
            }),
            RangeFilter::ApfEccentric => pf(SigmaRule::PhiEccentric {
                lambda: p.lambda,
                sigma_min: p.sigma_min,
            }),
        })
    }

    pub fn kind(&self) -> RangeFilter {
        self.kind
    }

    pub fn params(&self) -> &LocaliserParams {
        &self.p
    }

    fn reset(&mut self) -> Result<(), EstimateError> {
        self.az_lp.reset();
        self.el_lp.reset();
        self.filter = Self::make_filter(&self.p, self.kind, self.seed)?;
        Ok(())
    }

    /// Feeds one processed frame: its exposure time, its pose, and the detection (full-frame px)
    /// if there was one. Returns an estimate when there was a measurement.
    pub fn update(&mut self, t: f64, pose: &PtzPose, det: Option<&Detection>) -> Option<Estimate> {
        let dt = self
            .last_t
            .map(|t0| t - t0)
            .unwrap_or(1.0 / self.p.nominal_rate_hz);
        self.last_t = Some(t);
        // HFOV runs every frame, so a zoom change is smoothed whether or not the marker was seen.
        let filtered = self
            .hfov_lp
            .step(self.p.zoom_table.hfov(pose.zoom_state), dt);
        let hfov = match self.p.hfov_source {
            HfovSource::StateFiltered => filtered,
            HfovSource::ReportedPosition => self.p.zoom_table.hfov_at(pose.zoom_pos),
        };
        self.hfov = Some(hfov);
        let det = det?;
        if self
            .last_measurement_t
            .is_some_and(|tm| t - tm > self.p.reset_after_s)
        {
            // Constructing the filters again cannot fail: the same parameters succeeded before.
            self.reset().ok()?;
        }
        let dt_meas = self
            .last_measurement_t
            .map(|tm| t - tm)
            .unwrap_or(1.0 / self.p.nominal_rate_hz);
        self.last_measurement_t = Some(t);
        let view = CameraView {
            pan: pose.pan_rad,
            tilt: pose.tilt_rad,
            hfov,
            width: self.p.width_px,
            height: self.p.height_px,
        };
        let e = self.p.lens.at(pose.zoom_pos).ellipse_to_ideal(
            &det.ellipse,
            view.focal(),
            view.width,
            view.height,
        );
        let (az_raw, el_raw) = match self.p.direction {
            DirectionModel::Rotation => {
                geometry::direction_to_az_el(self.p.mount.head_to_level(view.pixel_ray(e.u, e.v)))
            }
            DirectionModel::Additive => {
                let (az, el) = geometry::additive_az_el(&view, e.u, e.v);
                if self.p.mount.is_level() {
                    (az, el)
                } else {
                    let d = geometry::az_el_to_direction(az, el);
                    geometry::direction_to_az_el(self.p.mount.head_to_level(d))
                }
            }
        };
        let az = geometry::wrap_pi(self.az_lp.step(az_raw, dt_meas));
        let el = self.el_lp.step(el_raw, dt_meas);
        let rho_meas = range_from_size(
            self.p.marker_diameter_m,
            self.p.width_px,
            e.diameter(),
            hfov,
        );
        // The range σ the detection states for itself (0 unless the CNN's own ellipse went out), a
        // floor for both the variance reported and the filter's measurement σ.
        let stated_sigma = rho_meas * det.size_sigma_rel;
        let size_var = (rho_meas * self.p.size_sigma_px / e.a.max(1.0))
            .max(stated_sigma)
            .powi(2);
        let (rho, rho_var) = match &mut self.filter {
            Filter::None => (rho_meas, size_var),
            Filter::Butterworth(lp) => (lp.step(rho_meas, dt_meas), size_var),
            Filter::Particle(pf) => {
                let obs = Observation {
                    rho: rho_meas,
                    phi: e.phi,
                    axis_ratio: if e.a > 0.0 { e.b / e.a } else { 1.0 },
                    elevation_rad: el,
                };
                let r = pf.step_with_floor(&obs, dt_meas, stated_sigma);
                (r, pf.variance().unwrap_or(size_var))
            }
        };
        let d = geometry::az_el_to_direction(az, el);
        let position_m = geometry::scale(d, rho);
        let centre_sigma = if det.centre_sigma_px > 0.0 {
            det.centre_sigma_px
        } else {
            self.p.centre_sigma_px
        };
        let cov = if self.p.mount.is_level() {
            position_covariance(&view, e.u, e.v, d, rho, rho_var, centre_sigma)
        } else {
            // The ray's Jacobian is the head's; the covariance turns with the mount.
            let d_head = self.p.mount.level_to_head(d);
            let c = position_covariance(&view, e.u, e.v, d_head, rho, rho_var, centre_sigma);
            geometry::rotate_cov(&self.p.mount.matrix(), &c)
        };
        Some(Estimate {
            t_s: t,
            position_m,
            covariance_m2: cov,
            rho_m: rho,
            rho_measured_m: rho_meas,
            rho_var_m2: rho_var,
            azimuth_rad: az,
            elevation_rad: el,
            hfov_rad: hfov,
            zoom_state: pose.zoom_state,
            score: det.score,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A slow source still builds every filter (the cutoffs follow the rate, below Nyquist), and
    /// from 10 fps up the cutoffs are the paper's.
    #[test]
    fn the_filters_build_at_any_rate() {
        for rate in [0.5, 1.0, 4.0, 5.0, 10.0, 12.5, 25.0, 120.0] {
            let p = LocaliserParams::paper(1920.0, 1080.0, rate);
            for (_, hz) in [p.hfov_filter, p.angle_filter, p.range_butterworth] {
                assert!(hz < rate / 2.0, "{hz} Hz at {rate} fps");
            }
            for kind in [RangeFilter::Butterworth, RangeFilter::ApfEccentric] {
                assert!(Localiser::new(p.clone(), kind, 1).is_ok(), "{rate} fps");
            }
            if rate >= 10.0 {
                assert_eq!(
                    (p.hfov_filter.1, p.angle_filter.1, p.range_butterworth.1),
                    (0.6, 2.0, 1.0)
                );
            }
        }
    }

    /// The covariance through the ray's Jacobian, against finite differences of the ray itself:
    /// the across-ray part is ρ²σ²(J_u J_uᵀ + J_v J_vᵀ) with J the ray's change per pixel (to 1e-6
    /// relative), ρ's variance lies along the ray, and off-centre a pixel spans less than at the
    /// centre (the old isotropic (σ/f)²ρ² overstated it there).
    #[test]
    fn the_position_covariance_follows_the_rays_jacobian() {
        let view = CameraView {
            pan: 0.4,
            tilt: 0.7,
            hfov: 0.6,
            width: 1920.0,
            height: 1080.0,
        };
        let (rho, rho_var, sigma) = (12.0, 0.09, 2.0);
        for (u, v) in [(960.0, 540.0), (1700.0, 200.0)] {
            let d = view.pixel_ray(u, v);
            let c = position_covariance(&view, u, v, d, rho, rho_var, sigma);
            let h = 1e-3;
            let ju = geometry::scale(
                geometry::sub(view.pixel_ray(u + h, v), view.pixel_ray(u - h, v)),
                0.5 / h,
            );
            let jv = geometry::scale(
                geometry::sub(view.pixel_ray(u, v + h), view.pixel_ray(u, v - h)),
                0.5 / h,
            );
            for i in 0..3 {
                for k in 0..3 {
                    let want = rho_var * d[i] * d[k]
                        + (rho * sigma).powi(2) * (ju[i] * ju[k] + jv[i] * jv[k]);
                    assert!(
                        (c[i][k] - want).abs() <= 1e-6 * want.abs().max(1e-4),
                        "({u}, {v}) [{i}][{k}]: {} vs {want}",
                        c[i][k]
                    );
                }
            }
            // Along the ray: ρ's variance alone.
            let along: f64 = (0..3)
                .map(|i| (0..3).map(|k| d[i] * c[i][k] * d[k]).sum::<f64>())
                .sum();
            assert!((along - rho_var).abs() < 1e-9, "{along}");
            let across = (0..3).map(|i| c[i][i]).sum::<f64>() - along;
            let iso = 2.0 * (sigma / view.focal() * rho).powi(2);
            if u == 960.0 {
                assert!((across - iso).abs() < 1e-9 * iso, "{across} vs {iso}");
            } else {
                assert!(across < 0.95 * iso, "off-centre {across} vs {iso}");
            }
        }
    }

    /// A camera with a shifted principal point, barrel distortion and a tilted mount, its
    /// detections made by projecting the ring through that camera: the localiser configured with
    /// the same lens and mount puts the ring within 2 mm (the ring's linearised shape), the one
    /// that assumes an ideal, level camera is off by centimetres to decimetres.
    #[test]
    fn the_lens_and_the_mount_are_taken_out() {
        use crate::lens::{LensAt, LensModel, Mount};
        use crate::types::Ellipse;
        let lens = LensAt {
            offset_px: [18.0, -11.0],
            k1: -0.09,
            k2: 0.0,
        };
        let mount = Mount {
            roll_rad: 0.8f64.to_radians(),
            pitch_rad: -0.6f64.to_radians(),
            yaw_rad: 1.2f64.to_radians(),
        };
        let mut p = LocaliserParams::paper(1920.0, 1080.0, 12.5);
        p.lens = LensModel::uniform(lens);
        p.mount = mount;
        let ideal = LocaliserParams::paper(1920.0, 1080.0, 12.5);
        let mut worst = (0.0f64, f64::INFINITY);
        for (k, &(pan, tilt, target)) in [
            (0.1, 0.3, [9.0, 2.0, 5.0]),
            (-0.5, 0.8, [4.0, -3.0, 9.0]),
            (0.0, 0.05, [14.0, 0.5, 1.5]),
        ]
        .iter()
        .enumerate()
        {
            let pose = PtzPose {
                pan_rad: pan,
                tilt_rad: tilt,
                zoom_state: 0,
                zoom_pos: 0.0,
            };
            let view = CameraView {
                pan,
                tilt,
                hfov: ZoomTable::paper().hfov(0),
                width: 1920.0,
                height: 1080.0,
            };
            // Through the true camera: the head sees the level point turned by the mount; the
            // ideal ring (a disc facing the camera) then goes out through the lens.
            // Eq. (4) read backwards: the size an ideal camera gives a ring at this range.
            let (iu, iv, _) = view.project(mount.level_to_head(target)).unwrap();
            let a_ideal = 0.15 * view.focal() / geometry::norm(target);
            let (f, w, h) = (view.focal(), 1920.0, 1080.0);
            let (ou, ov) = lens.to_observed_px(iu, iv, f, w, h);
            // The ideal circle through the forward map's Jacobian at its centre.
            let fwd = |du: f64, dv: f64| lens.to_observed_px(iu + du, iv + dv, f, w, h);
            let (pu, pv) = (fwd(0.5, 0.0), fwd(-0.5, 0.0));
            let (qu, qv) = (fwd(0.0, 0.5), fwd(0.0, -0.5));
            let jac = [[pu.0 - pv.0, qu.0 - qv.0], [pu.1 - pv.1, qu.1 - qv.1]];
            let (a, b, phi) = crate::lens::map_ellipse_axes(a_ideal, a_ideal, 0.0, jac);
            let obs = Ellipse::normalised(ou, ov, a, b, phi);
            let det = Detection::fitted(obs, 1.0);
            let mut with = Localiser::new(p.clone(), RangeFilter::None, 1).unwrap();
            let mut without = Localiser::new(ideal.clone(), RangeFilter::None, 1).unwrap();
            let t = k as f64;
            let e1 = with.update(t, &pose, Some(&det)).unwrap();
            let e0 = without.update(t, &pose, Some(&det)).unwrap();
            let err = |e: &Estimate| geometry::norm(geometry::sub(e.position_m, target));
            worst.0 = worst.0.max(err(&e1));
            worst.1 = worst.1.min(err(&e0));
        }
        assert!(worst.0 < 0.002, "configured: {} m", worst.0);
        assert!(worst.1 > 0.05, "ideal: {} m", worst.1);
    }
}
