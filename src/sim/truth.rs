//! The camera the simulator really has (issue 22): by default the configured one, or one that
//! differs as real cameras do (`sim --camera-error SEED`, `[sim.camera_truth]`). The pipeline is
//! built from the configuration as always; only the virtual head, the renderer and the frame
//! timing use the truth, so a run shows what a wrong configuration costs.

use crate::config::{CameraTruthSpec, Config};
use crate::lens::{LensAt, Mount};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

/// The true camera of a run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CameraTruth {
    /// Where it came from: "configured", "--camera-error N", "[sim.camera_truth]".
    pub origin: String,
    /// The head's HFOV at each zoom state's position of the protocol's even spread (what the
    /// camera really shows when the configured state is commanded at the default positions).
    pub hfov_deg: Vec<f64>,
    /// The fraction of a zoom state by which the true position of each configured HFOV is off the
    /// even spread (drawn; folded into `hfov_deg`, kept to report).
    pub zoom_offset_states: Vec<f64>,
    pub lens: LensAt,
    /// The pan axis' level and the pan zero's azimuth (`yaw_rad`, positive left).
    pub mount: Mount,
    /// Exposure → frame at the pipeline, seconds.
    pub video_latency_s: f64,
}

/// The ranges `--camera-error` draws from (issue 22: "as real ones do").
pub const HFOV_ERROR: f64 = 0.04;
pub const ZOOM_OFFSET_STATES: f64 = 0.15;
pub const K1_RANGE: f64 = 0.1;
pub const PRINCIPAL_PX: f64 = 20.0;
pub const MOUNT_DEG: f64 = 1.0;
pub const PAN_ZERO_DEG: f64 = 2.0;
pub const VIDEO_LATENCY_S: (f64, f64) = (0.06, 0.2);

/// log tan(HFOV/2) (log of the inverse focal length) through knots (position, HFOV) at `s`,
/// straight beyond the end knots.
fn hfov_through(knots: &[(f64, f64)], s: f64) -> f64 {
    let l = |h: f64| (h.to_radians() / 2.0).tan().ln();
    let n = knots.len();
    if n == 1 {
        return knots[0].1;
    }
    let i = knots
        .iter()
        .position(|k| k.0 > s)
        .unwrap_or(n)
        .clamp(1, n - 1)
        - 1;
    let (s0, h0) = knots[i];
    let (s1, h1) = knots[i + 1];
    let t = (s - s0) / (s1 - s0);
    let lt = l(h0) + t * (l(h1) - l(h0));
    (2.0 * lt.exp().atan()).to_degrees()
}

impl CameraTruth {
    /// The configured camera itself.
    pub fn configured(cfg: &Config) -> Self {
        let lens = cfg.lens.at(0.0);
        CameraTruth {
            origin: "configured".into(),
            hfov_deg: cfg.zoom.hfov_rad.iter().map(|h| h.to_degrees()).collect(),
            zoom_offset_states: vec![0.0; cfg.zoom.hfov_rad.len()],
            lens,
            mount: cfg.site.mount,
            video_latency_s: cfg.camera.video_latency_s,
        }
    }

    /// A camera that differs from the configured one as a real one does: HFOV per state within
    /// ±4 %, the zoom states' true positions up to 0.15 of a state off the even spread, k1 within
    /// ±0.1, the principal point within ±20 px, the mount within ±1° of level, the pan zero within
    /// ±2°, the video latency 60–200 ms, around the HFOV table of the configuration's first file.
    /// The same seed gives the same camera.
    pub fn draw(cfg: &Config, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xCA3E_77A0_0000_0000);
        let mut u = |r: f64| rng.gen_range(-r..=r);
        // Around the base configuration's camera: a calibration laid over it (`--config base
        // --config cal`) does not move the simulated one.
        let nominal: Vec<f64> = cfg
            .nominal_hfov_rad()
            .iter()
            .map(|h| h.to_degrees())
            .collect();
        let n = nominal.len();
        let offsets: Vec<f64> = (0..n).map(|_| u(ZOOM_OFFSET_STATES)).collect();
        let knots: Vec<(f64, f64)> = nominal
            .iter()
            .zip(&offsets)
            .enumerate()
            .map(|(k, (h, o))| (k as f64 + o, h * (1.0 + u(HFOV_ERROR))))
            .collect();
        let mut hfov_deg: Vec<f64> = (0..n).map(|k| hfov_through(&knots, k as f64)).collect();
        // Every state narrower than the one before (a lens' focal length grows with its zoom).
        for k in 1..n {
            hfov_deg[k] = hfov_deg[k].min(hfov_deg[k - 1] * 0.995);
        }
        let lens = LensAt {
            offset_px: [u(PRINCIPAL_PX), u(PRINCIPAL_PX)],
            k1: u(K1_RANGE),
            k2: 0.0,
        };
        let mount = Mount {
            roll_rad: u(MOUNT_DEG).to_radians(),
            pitch_rad: u(MOUNT_DEG).to_radians(),
            yaw_rad: u(PAN_ZERO_DEG).to_radians(),
        };
        let (lo, hi) = VIDEO_LATENCY_S;
        let video_latency_s = lo + (hi - lo) * (u(0.5) + 0.5);
        CameraTruth {
            origin: format!("--camera-error {seed}"),
            hfov_deg,
            zoom_offset_states: offsets,
            lens,
            mount,
            video_latency_s,
        }
    }

    /// The configured camera, or the one its `seed` draws, with the keys `spec` gives replaced.
    pub fn from_spec(cfg: &Config, spec: &CameraTruthSpec) -> Self {
        let mut t = match spec.seed {
            Some(seed) => Self::draw(cfg, seed),
            None => Self::configured(cfg),
        };
        t.origin = match spec.seed {
            Some(seed) => format!("[sim.camera_truth] seed = {seed}"),
            None => "[sim.camera_truth]".into(),
        };
        if let Some(h) = &spec.hfov_deg {
            t.hfov_deg = h.clone();
        }
        if let Some(o) = spec.principal_offset_px {
            t.lens.offset_px = o;
        }
        if let Some(k) = spec.k1 {
            t.lens.k1 = k;
        }
        if let Some(k) = spec.k2 {
            t.lens.k2 = k;
        }
        if let Some(r) = spec.mount_roll_deg {
            t.mount.roll_rad = r.to_radians();
        }
        if let Some(p) = spec.mount_pitch_deg {
            t.mount.pitch_rad = p.to_radians();
        }
        if let Some(y) = spec.mount_yaw_deg {
            t.mount.yaw_rad = y.to_radians();
        }
        if let Some(l) = spec.video_latency_s {
            t.video_latency_s = l;
        }
        t
    }

    /// The configuration with this camera in it: what a perfect calibration and survey would
    /// give (`sim --camera-known`).
    pub fn apply_to(&self, cfg: &mut Config) {
        self.apply_calibration_to(cfg);
        cfg.site.mount = self.mount;
    }

    /// The configuration with this camera's HFOV, lens and video latency in it, the mount left as
    /// configured: what a perfect `calibrate` gives before the site survey.
    pub fn apply_calibration_to(&self, cfg: &mut Config) {
        cfg.zoom.hfov_rad = self.hfov_deg.iter().map(|d| d.to_radians()).collect();
        cfg.lens = crate::lens::LensModel::uniform(self.lens).canonical();
        cfg.camera.video_latency_s = self.video_latency_s;
    }

    /// The lines of the report that say which camera was true and which configured.
    pub fn describe(&self, cfg: &Config) -> Vec<String> {
        let list = |v: &[f64]| {
            v.iter()
                .map(|x| format!("{x:.2}"))
                .collect::<Vec<_>>()
                .join(", ")
        };
        let cfg_hfov: Vec<f64> = cfg.zoom.hfov_rad.iter().map(|h| h.to_degrees()).collect();
        let err: Vec<f64> = self
            .hfov_deg
            .iter()
            .zip(&cfg_hfov)
            .map(|(t, c)| 100.0 * (t / c - 1.0))
            .collect();
        let cl = cfg.lens.at(0.0);
        vec![
            format!("camera: true = {}, configured = the configuration", self.origin),
            format!("  HFOV °, true:       {}", list(&self.hfov_deg)),
            format!("  HFOV °, configured: {}", list(&cfg_hfov)),
            format!("  HFOV error %:       {}", list(&err)),
            format!(
                "  principal point offset px: true ({:.1}, {:.1}), configured ({:.1}, {:.1}); k1: true {:.3}, configured {:.3}",
                self.lens.offset_px[0], self.lens.offset_px[1], cl.offset_px[0], cl.offset_px[1], self.lens.k1, cl.k1
            ),
            format!(
                "  mount roll/pitch/yaw °: true {:.2}/{:.2}/{:.2}, configured {:.2}/{:.2}/{:.2}; video latency: true {:.0} ms, configured {:.0} ms",
                self.mount.roll_rad.to_degrees(),
                self.mount.pitch_rad.to_degrees(),
                self.mount.yaw_rad.to_degrees(),
                cfg.site.mount.roll_rad.to_degrees(),
                cfg.site.mount.pitch_rad.to_degrees(),
                cfg.site.mount.yaw_rad.to_degrees(),
                self.video_latency_s * 1e3,
                cfg.camera.video_latency_s * 1e3
            ),
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_drawn_camera_stays_within_the_stated_ranges_and_repeats() {
        let cfg = Config::default();
        for seed in 1..=20 {
            let t = CameraTruth::draw(&cfg, seed);
            assert_eq!(t, CameraTruth::draw(&cfg, seed));
            for (k, (h, c)) in t.hfov_deg.iter().zip(&cfg.zoom.hfov_rad).enumerate() {
                let rel = h / c.to_degrees() - 1.0;
                // ±4 %, plus what 0.15 of a state moves the focal length (≤ 0.15·ln 1.6 ≈ 7 %).
                assert!(rel.abs() < 0.12, "seed {seed} state {k}: {rel}");
            }
            assert!(t.hfov_deg.windows(2).all(|w| w[1] < w[0]));
            assert!(t.lens.k1.abs() <= K1_RANGE && t.lens.offset_px[0].abs() <= PRINCIPAL_PX);
            assert!(t.mount.roll_rad.abs() <= MOUNT_DEG.to_radians() + 1e-12);
            assert!(t.mount.yaw_rad.abs() <= PAN_ZERO_DEG.to_radians() + 1e-12);
            assert!((0.06..=0.2).contains(&t.video_latency_s));
        }
        assert_ne!(CameraTruth::draw(&cfg, 1), CameraTruth::draw(&cfg, 2));
        // The knots' curve passes through its knots.
        let knots = [(0.0, 54.0), (1.1, 45.0), (2.0, 38.0)];
        assert!((hfov_through(&knots, 1.1) - 45.0).abs() < 1e-9);
        assert!(hfov_through(&knots, 1.0) < 54.0 && hfov_through(&knots, 1.0) > 45.0);
    }
}
