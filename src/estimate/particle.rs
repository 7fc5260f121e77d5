// Size: the SIR and adaptive particle filters of Alg. 1; 321 lines are their tests.
//! The adaptive SIR particle filter on the range ρ (§III-F, Algorithm 1, Eqs. (5)–(6)).
//!
//! State (ρ, ρ̇) with constant-velocity prediction ρk = ρk−1 + ρ̇k−1·dt, ρ̇k = ρ̇k−1 (the paper's
//! "ρk = ρ̇k−1·dt" is a typo, DESIGN.md), Gaussian process noise, the RBF weight of Eq. (5) with
//! the measurement's σ from a [`SigmaRule`], the weighted mean as the estimate, and systematic
//! resampling every step.

use rand::Rng;
use rand_chacha::rand_core::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use super::EstimateError;

/// Filter parameters; [`Default`] holds the paper's values (Algorithm 1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PfParams {
    /// Number of particles N.
    pub n: usize,
    /// Process noise on ρ per reference interval, metres.
    pub sigma_rho: f64,
    /// Process noise on ρ̇ per reference interval, m/s.
    pub sigma_rho_dot: f64,
    /// The interval the process noise is quoted for; noise scales by √(dt/dt_ref) (a random walk
    /// keeps its variance per second whatever the frame rate).
    pub dt_ref: f64,
    /// Spread of the initial particles around the first measurement, metres.
    pub init_sigma_rho: f64,
    /// Spread of the initial velocities around 0, m/s.
    pub init_sigma_rho_dot: f64,
}

impl Default for PfParams {
    /// N = 2000, σρ = 0.3 m, σρ̇ = 0.1 m/s at the paper's ~8 Hz (dt_ref = 0.125 s). The paper does
    /// not give the initial spread; we start ρ with σ = 0.5 m, the σrbf,min of Eq. (6), i.e. the
    /// first measurement is trusted as much as a good detection, and ρ̇ with σ = 1 m/s, the order
    /// of a slow UAV's radial speed, since the first frame says nothing about velocity.
    fn default() -> Self {
        PfParams {
            n: 2000,
            sigma_rho: 0.3,
            sigma_rho_dot: 0.1,
            dt_ref: 0.125,
            init_sigma_rho: 0.5,
            init_sigma_rho_dot: 1.0,
        }
    }
}

impl PfParams {
    /// Checks the parameters: N ≥ 1, noise levels finite and ≥ 0, dt_ref finite and > 0.
    pub fn validate(&self) -> Result<(), EstimateError> {
        if self.n == 0 {
            return Err(EstimateError::ParticleCount { n: self.n });
        }
        for (name, value) in [
            ("sigma_rho", self.sigma_rho),
            ("sigma_rho_dot", self.sigma_rho_dot),
            ("init_sigma_rho", self.init_sigma_rho),
            ("init_sigma_rho_dot", self.init_sigma_rho_dot),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(EstimateError::FilterParameter {
                    name,
                    value,
                    allowed: "at least 0",
                });
            }
        }
        if !(self.dt_ref.is_finite() && self.dt_ref > 0.0) {
            return Err(EstimateError::FilterParameter {
                name: "dt_ref",
                value: self.dt_ref,
                allowed: "above 0 s",
            });
        }
        Ok(())
    }
}

/// One range measurement with the ellipse shape the σ rules read.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation {
    /// Range from Eq. (4), metres.
    pub rho: f64,
    /// The ellipse's angle φ ∈ (−π/2, π/2], radians.
    pub phi: f64,
    /// b/a ∈ [0, 1].
    pub axis_ratio: f64,
    /// Elevation of the marker's direction, radians (for geometric rules; see [`SigmaRule`]).
    pub elevation_rad: f64,
}

/// Eccentricity 1 − b/a below which φ carries no information (DESIGN.md: the labels set φ = 0
/// and the angle loss is masked there).
pub const PHI_ECCENTRICITY_MIN: f64 = 0.05;

/// Eccentricity 1 − b/a from which φ counts fully in [`SigmaRule::PhiEccentric`].
pub const PHI_ECCENTRICITY_FULL: f64 = 0.20;

/// The paper's λ of Eq. (6), metres per radian.
pub const PAPER_LAMBDA: f64 = 15.0;

/// The paper's σrbf,min of Eq. (6), metres.
pub const PAPER_SIGMA_MIN: f64 = 0.5;

/// How the RBF width σ of Eq. (5) is chosen for each measurement.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SigmaRule {
    /// A fixed σ: the paper's non-adaptive baselines use 0.5 and 3.0 m (Table III).
    Fixed(f64),
    /// Eq. (6): σ = max(λ·|φ|, σmin), λ = 15 m/rad and σmin = 0.5 m in the paper.
    Phi { lambda: f64, sigma_min: f64 },
    /// Eq. (6) with |φ| weighted by how well the ellipse's shape determines φ:
    ///
    /// σ = max(λ·|φ|·w, σmin),  w = clamp((e − e0)/(e1 − e0), 0, 1),  e = 1 − b/a,
    /// e0 = [`PHI_ECCENTRICITY_MIN`] = 0.05, e1 = [`PHI_ECCENTRICITY_FULL`] = 0.20.
    ///
    /// Why: the paper reads a large |φ| as a bad detection because a level ring seen from the side
    /// appears with a horizontal major axis. Seen from below the ring is nearly a circle
    /// (b/a ≈ sin ε at elevation ε) and the fitted φ is noise, so plain |φ| distrusts good
    /// measurements overhead. A fit's angle error scales like σa/(a − b) = (σa/a)/e, so φ's
    /// meaning depends on the observed eccentricity e itself: below e0 φ is meaningless (w = 0,
    /// σ = σmin, the size measurement is trusted), from e1 it is as reliable as in the paper's
    /// side views (w = 1, the paper's rule), linear in between.
    ///
    /// We weight by the observed shape rather than by the ratio to the expected sin ε: an
    /// overhead view expects e ≈ 0.02, and dividing by that would give full weight to a φ that
    /// is pure noise. The elevation is carried in [`Observation`] for the report's analysis.
    /// A non-finite b/a falls back to the paper's rule (w = 1).
    PhiEccentric { lambda: f64, sigma_min: f64 },
}

impl SigmaRule {
    /// The paper's adaptive rule, Eq. (6), λ = 15 m/rad, σmin = 0.5 m.
    pub fn paper_phi() -> Self {
        SigmaRule::Phi {
            lambda: PAPER_LAMBDA,
            sigma_min: PAPER_SIGMA_MIN,
        }
    }

    /// The eccentricity-aware rule with the paper's λ and σmin.
    pub fn paper_phi_eccentric() -> Self {
        SigmaRule::PhiEccentric {
            lambda: PAPER_LAMBDA,
            sigma_min: PAPER_SIGMA_MIN,
        }
    }

    /// Checks σ (Fixed) or σmin (> 0, finite) and λ (≥ 0, finite).
    pub fn validate(&self) -> Result<(), EstimateError> {
        let (sigma, lambda) = match *self {
            SigmaRule::Fixed(s) => (s, 0.0),
            SigmaRule::Phi { lambda, sigma_min } => (sigma_min, lambda),
            SigmaRule::PhiEccentric { lambda, sigma_min } => (sigma_min, lambda),
        };
        if !(sigma.is_finite() && sigma > 0.0) {
            return Err(EstimateError::FilterParameter {
                name: "RBF sigma",
                value: sigma,
                allowed: "above 0 m",
            });
        }
        if !(lambda.is_finite() && lambda >= 0.0) {
            return Err(EstimateError::FilterParameter {
                name: "lambda",
                value: lambda,
                allowed: "at least 0 m/rad",
            });
        }
        Ok(())
    }

    /// σ of Eq. (5) for this measurement, metres. A non-finite φ counts as the largest |φ|, π/2:
    /// a detector that cannot say the angle is not trusted.
    pub fn sigma(&self, obs: &Observation) -> f64 {
        let abs_phi = if obs.phi.is_finite() {
            obs.phi.abs().min(std::f64::consts::FRAC_PI_2)
        } else {
            std::f64::consts::FRAC_PI_2
        };
        match *self {
            SigmaRule::Fixed(s) => s,
            SigmaRule::Phi { lambda, sigma_min } => (lambda * abs_phi).max(sigma_min),
            SigmaRule::PhiEccentric { lambda, sigma_min } => {
                let w = if obs.axis_ratio.is_finite() {
                    let e = 1.0 - obs.axis_ratio.clamp(0.0, 1.0);
                    ((e - PHI_ECCENTRICITY_MIN) / (PHI_ECCENTRICITY_FULL - PHI_ECCENTRICITY_MIN))
                        .clamp(0.0, 1.0)
                } else {
                    1.0
                };
                (lambda * abs_phi * w).max(sigma_min)
            }
        }
    }
}

/// Systematic resampling (Kitagawa): N pointers (u0 + j)/N, j = 0..N, one random offset `u0` in
/// [0, 1), walked along the cumulative weights; `out` receives the N chosen indices in ascending
/// order. Particle i is chosen ⌊N·wi⌋ or ⌈N·wi⌉ times. `weights` must be normalised.
pub fn systematic_resample(weights: &[f64], u0: f64, out: &mut Vec<usize>) {
    out.clear();
    let n = weights.len();
    if n == 0 {
        return;
    }
    let step = 1.0 / n as f64;
    let mut i = 0;
    let mut cum = weights[0];
    for j in 0..n {
        let u = (u0 + j as f64) * step;
        // The `i + 1 < n` guard absorbs a cumulative sum that rounds to just below 1.
        while u >= cum && i + 1 < n {
            i += 1;
            cum += weights[i];
        }
        out.push(i);
    }
}

/// The SIR particle filter of Algorithm 1 on (ρ, ρ̇). All buffers are allocated once; a step
/// allocates nothing.
#[derive(Debug, Clone)]
pub struct ParticleFilter {
    params: PfParams,
    rule: SigmaRule,
    rng: ChaCha8Rng,
    rho: Vec<f64>,
    rho_dot: Vec<f64>,
    /// Normalised weights of the last update, paired with `prev_rho`.
    weights: Vec<f64>,
    /// The particles as weighted at the last update (the resampling source buffer).
    prev_rho: Vec<f64>,
    prev_rho_dot: Vec<f64>,
    indices: Vec<usize>,
    estimate: Option<f64>,
    variance: Option<f64>,
    velocity: Option<f64>,
}

impl ParticleFilter {
    /// A filter with `params` and σ `rule`, its random numbers from ChaCha8 seeded with `seed`.
    ///
    /// # Panics
    /// When `params` or `rule` fail [`PfParams::validate`] / [`SigmaRule::validate`]; a caller
    /// building them from configuration validates first to report the error.
    pub fn new(params: PfParams, rule: SigmaRule, seed: u64) -> Self {
        if let Err(e) = params.validate().and_then(|_| rule.validate()) {
            panic!("invalid particle filter configuration: {e}");
        }
        let n = params.n;
        ParticleFilter {
            params,
            rule,
            rng: ChaCha8Rng::seed_from_u64(seed),
            rho: Vec::with_capacity(n),
            rho_dot: Vec::with_capacity(n),
            weights: Vec::with_capacity(n),
            prev_rho: Vec::with_capacity(n),
            prev_rho_dot: Vec::with_capacity(n),
            indices: Vec::with_capacity(n),
            estimate: None,
            variance: None,
            velocity: None,
        }
    }

    pub fn params(&self) -> &PfParams {
        &self.params
    }

    pub fn rule(&self) -> &SigmaRule {
        &self.rule
    }

    /// One frame with a measurement `dt` seconds after the previous frame: predict, weight by
    /// Eq. (5), estimate, resample. The first call initialises the particles around `obs.rho`
    /// instead. Returns the estimate of ρ. A non-finite `obs.rho` is no measurement (prediction
    /// only); a non-finite or non-positive `dt` is taken as `dt_ref`.
    pub fn step(&mut self, obs: &Observation, dt: f64) -> f64 {
        self.step_with_floor(obs, dt, 0.0)
    }

    /// As [`ParticleFilter::step`], the measurement's σ at least `sigma_floor` metres (the
    /// detector's own size uncertainty, when it states one).
    pub fn step_with_floor(&mut self, obs: &Observation, dt: f64, sigma_floor: f64) -> f64 {
        if !obs.rho.is_finite() {
            return self.predict_only(dt).unwrap_or(f64::NAN);
        }
        if self.rho.is_empty() {
            self.initialise(obs.rho);
            return obs.rho;
        }
        self.predict(dt);
        self.update(obs.rho, self.rule.sigma(obs).max(sigma_floor));
        self.resample();
        self.estimate.unwrap_or(obs.rho)
    }

    /// A frame without a measurement: the particles move and spread; the estimate is their mean.
    /// `None` before the first measurement.
    pub fn predict_only(&mut self, dt: f64) -> Option<f64> {
        if self.rho.is_empty() {
            return None;
        }
        self.predict(dt);
        // Weights are uniform after resampling, so the weighted mean is the plain mean.
        let n = self.rho.len() as f64;
        let mean = self.rho.iter().sum::<f64>() / n;
        let var = self.rho.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / n;
        self.estimate = Some(mean);
        self.variance = Some(var);
        self.velocity = Some(self.rho_dot.iter().sum::<f64>() / n);
        self.estimate
    }

    /// The latest estimate of ρ, metres.
    pub fn estimate(&self) -> Option<f64> {
        self.estimate
    }

    /// Weighted variance of ρ at the last update, before resampling, m² (after
    /// [`predict_only`](Self::predict_only): the spread of the predicted particles).
    pub fn variance(&self) -> Option<f64> {
        self.variance
    }

    /// The latest weighted mean of ρ̇, m/s.
    pub fn velocity(&self) -> Option<f64> {
        self.velocity
    }

    /// Number of particles held: 0 before the first measurement, N after.
    pub fn len(&self) -> usize {
        self.rho.len()
    }

    pub fn is_empty(&self) -> bool {
        self.rho.is_empty()
    }

    /// Forgets the target; the next measurement initialises afresh. The random stream continues.
    pub fn reset(&mut self) {
        self.rho.clear();
        self.rho_dot.clear();
        self.weights.clear();
        self.prev_rho.clear();
        self.prev_rho_dot.clear();
        self.estimate = None;
        self.variance = None;
        self.velocity = None;
    }

    /// Current particle ranges (after resampling, equally weighted).
    pub fn rho_particles(&self) -> &[f64] {
        &self.rho
    }

    /// Current particle velocities.
    pub fn rho_dot_particles(&self) -> &[f64] {
        &self.rho_dot
    }

    /// Normalised weights of the last update; they belong to [`weighted_rho`](Self::weighted_rho).
    pub fn weights(&self) -> &[f64] {
        &self.weights
    }

    /// The particle ranges as they were weighted at the last update, before resampling.
    pub fn weighted_rho(&self) -> &[f64] {
        &self.prev_rho
    }

    fn initialise(&mut self, rho: f64) {
        let p = self.params;
        self.rho.clear();
        self.rho_dot.clear();
        for _ in 0..p.n {
            let a: f64 = self.rng.sample(StandardNormal);
            let b: f64 = self.rng.sample(StandardNormal);
            self.rho.push(rho + p.init_sigma_rho * a);
            self.rho_dot.push(p.init_sigma_rho_dot * b);
        }
        self.weights.clear();
        self.weights.resize(p.n, 1.0 / p.n as f64);
        self.prev_rho.clone_from(&self.rho);
        self.prev_rho_dot.clone_from(&self.rho_dot);
        let n = p.n as f64;
        let mean = self.rho.iter().sum::<f64>() / n;
        self.estimate = Some(rho);
        self.variance = Some(self.rho.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / n);
        self.velocity = Some(self.rho_dot.iter().sum::<f64>() / n);
    }

    /// Algorithm 1, step 2: constant velocity plus noise scaled by √(dt/dt_ref).
    fn predict(&mut self, dt: f64) {
        let dt = if dt.is_finite() && dt > 0.0 {
            dt
        } else {
            self.params.dt_ref
        };
        let k = (dt / self.params.dt_ref).sqrt();
        let (s_rho, s_vel) = (self.params.sigma_rho * k, self.params.sigma_rho_dot * k);
        for (r, v) in self.rho.iter_mut().zip(self.rho_dot.iter_mut()) {
            let a: f64 = self.rng.sample(StandardNormal);
            let b: f64 = self.rng.sample(StandardNormal);
            *r += *v * dt + s_rho * a;
            *v += s_vel * b;
        }
    }

    /// Algorithm 1, steps 3–4: Eq. (5) weights in log space (a measurement far from every
    /// particle leaves the nearest ones weighted instead of all weights underflowing to 0),
    /// normalised; the estimate is the weighted mean.
    fn update(&mut self, z: f64, sigma: f64) {
        let inv = 1.0 / (2.0 * sigma * sigma);
        self.weights.clear();
        let mut max_log = f64::NEG_INFINITY;
        for &r in &self.rho {
            let lw = -(z - r) * (z - r) * inv;
            max_log = max_log.max(lw);
            self.weights.push(lw);
        }
        let mut sum = 0.0;
        for w in self.weights.iter_mut() {
            *w = (*w - max_log).exp();
            sum += *w;
        }
        // sum ≥ 1: the largest weight is exp(0).
        let (mut mean, mut vel) = (0.0, 0.0);
        for ((w, &r), &v) in self.weights.iter_mut().zip(&self.rho).zip(&self.rho_dot) {
            *w /= sum;
            mean += *w * r;
            vel += *w * v;
        }
        let var = self
            .weights
            .iter()
            .zip(&self.rho)
            .map(|(w, r)| w * (r - mean) * (r - mean))
            .sum::<f64>();
        self.estimate = Some(mean);
        self.variance = Some(var);
        self.velocity = Some(vel);
    }

    /// Algorithm 1, step 5: systematic resampling into the spare buffers, then swap, so the
    /// weighted set stays readable until the next step.
    fn resample(&mut self) {
        let u0: f64 = self.rng.gen();
        systematic_resample(&self.weights, u0, &mut self.indices);
        std::mem::swap(&mut self.rho, &mut self.prev_rho);
        std::mem::swap(&mut self.rho_dot, &mut self.prev_rho_dot);
        self.rho.clear();
        self.rho_dot.clear();
        for &i in &self.indices {
            self.rho.push(self.prev_rho[i]);
            self.rho_dot.push(self.prev_rho_dot[i]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand_distr::Distribution;

    fn obs(rho: f64, phi: f64) -> Observation {
        Observation {
            rho,
            phi,
            axis_ratio: 0.5,
            elevation_rad: 0.3,
        }
    }

    #[test]
    fn weights_normalise_and_n_is_kept() {
        let mut pf = ParticleFilter::new(PfParams::default(), SigmaRule::paper_phi(), 1);
        assert_eq!(pf.len(), 0);
        assert_eq!(pf.estimate(), None);
        assert_eq!(pf.predict_only(0.1), None);
        pf.step(&obs(10.0, 0.0), 0.125);
        assert_eq!(pf.len(), 2000);
        for k in 0..20 {
            pf.step(&obs(10.0 + 0.3 * (k as f64).sin(), 0.1), 0.125);
            let s: f64 = pf.weights().iter().sum();
            assert!((s - 1.0).abs() < 1e-12, "sum of weights {s}");
            assert_eq!(pf.len(), 2000);
            assert_eq!(pf.weights().len(), 2000);
            assert_eq!(pf.rho_dot_particles().len(), 2000);
        }
        pf.reset();
        assert!(pf.is_empty() && pf.estimate().is_none());
    }

    #[test]
    fn estimate_is_the_weighted_mean_and_variance_before_resampling() {
        let mut pf = ParticleFilter::new(PfParams::default(), SigmaRule::Fixed(0.5), 2);
        pf.step(&obs(10.0, 0.0), 0.125);
        let est = pf.step(&obs(10.4, 0.0), 0.125);
        let (w, r) = (pf.weights(), pf.weighted_rho());
        let mean: f64 = w.iter().zip(r).map(|(w, r)| w * r).sum();
        let var: f64 = w.iter().zip(r).map(|(w, r)| w * (r - mean).powi(2)).sum();
        assert!((est - mean).abs() < 1e-12);
        assert!((pf.variance().unwrap() - var).abs() < 1e-12);
        // The resampled set's plain mean is the weighted mean up to resampling noise.
        let plain = pf.rho_particles().iter().sum::<f64>() / 2000.0;
        assert!((plain - mean).abs() < 0.05, "{plain} vs {mean}");
    }

    /// A detector's stated size uncertainty floors the measurement's σ: settled at 10 m, one
    /// 12 m measurement pulls the estimate by less than half as far with a 3 m floor as with the
    /// rule's 0.5 m, and a floor below the rule's σ changes nothing.
    #[test]
    fn a_sigma_floor_weighs_a_coarse_measurement_less() {
        let run = |floor: f64| {
            let mut pf = ParticleFilter::new(PfParams::default(), SigmaRule::Fixed(0.5), 3);
            for _ in 0..30 {
                pf.step(&obs(10.0, 0.0), 0.125);
            }
            pf.step_with_floor(&obs(12.0, 0.0), 0.125, floor) - 10.0
        };
        let (sharp, coarse, low) = (run(0.0), run(3.0), run(0.2));
        assert!(sharp > 0.2, "the rule's σ follows the measurement: {sharp}");
        assert!(coarse < 0.5 * sharp, "floored {coarse} vs {sharp}");
        assert_eq!(low, sharp);
    }

    #[test]
    fn systematic_resample_counts_follow_the_weights() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut out = Vec::new();
        for &n in &[1usize, 5, 100, 2000] {
            let mut w: Vec<f64> = (0..n).map(|_| rng.gen::<f64>().powi(3)).collect();
            let s: f64 = w.iter().sum();
            w.iter_mut().for_each(|x| *x /= s);
            for &u0 in &[0.0, 0.3, 0.999_999, rng.gen::<f64>()] {
                systematic_resample(&w, u0, &mut out);
                assert_eq!(out.len(), n);
                assert!(out.windows(2).all(|p| p[0] <= p[1]));
                let mut counts = vec![0usize; n];
                out.iter().for_each(|&i| counts[i] += 1);
                for (i, (&c, &wi)) in counts.iter().zip(&w).enumerate() {
                    let expect = n as f64 * wi;
                    assert!(
                        (c as f64 - expect).abs() <= 1.0 + 1e-9,
                        "n {n} u0 {u0}: particle {i} drawn {c} times, N·w = {expect}"
                    );
                }
            }
        }
        // A single dominant weight takes every pointer.
        systematic_resample(&[0.0, 1.0, 0.0], 0.5, &mut out);
        assert_eq!(out, vec![1, 1, 1]);
    }

    #[test]
    fn static_target_converges() {
        // Process noise sized for a hovering target (no velocity): the filter averages the
        // measurements, so after 100 steps of σ = 0.5 m noise its error is ~0.5/√100 = 0.05 m.
        // With the paper's noise the steady-state error is ~0.3 m (a Kalman filter with the same
        // model gives that too), which is what `paper_filter_reduces_measurement_noise` checks.
        // Ten seeded runs: RMS error below 0.1 m, and no run off by 4σ.
        let params = PfParams {
            sigma_rho: 0.01,
            sigma_rho_dot: 0.0,
            init_sigma_rho_dot: 0.0,
            ..PfParams::default()
        };
        let noise = rand_distr::Normal::new(0.0, 0.5).unwrap();
        let mut sq = 0.0;
        for seed in 0..10u64 {
            let mut pf = ParticleFilter::new(params, SigmaRule::paper_phi(), seed);
            let mut rng = ChaCha8Rng::seed_from_u64(100 + seed);
            let mut est = 0.0;
            for _ in 0..100 {
                est = pf.step(&obs(10.0 + noise.sample(&mut rng), 0.0), 0.125);
            }
            assert!((est - 10.0).abs() < 0.2, "seed {seed}: estimate {est}");
            sq += (est - 10.0).powi(2);
        }
        let rms = (sq / 10.0).sqrt();
        assert!(rms < 0.1, "RMS error after 100 steps {rms}");
    }

    #[test]
    fn paper_filter_reduces_measurement_noise() {
        let mut pf = ParticleFilter::new(PfParams::default(), SigmaRule::paper_phi(), 5);
        let noise = rand_distr::Normal::new(0.0, 0.5).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let (mut se_est, mut se_raw) = (0.0, 0.0);
        for k in 0..300 {
            let z = 10.0 + noise.sample(&mut rng);
            let est = pf.step(&obs(z, 0.0), 0.125);
            if k >= 50 {
                se_est += (est - 10.0).powi(2);
                se_raw += (z - 10.0).powi(2);
            }
        }
        let (rmse_est, rmse_raw) = ((se_est / 250.0).sqrt(), (se_raw / 250.0).sqrt());
        assert!(
            rmse_est < 0.8 * rmse_raw,
            "filtered {rmse_est} vs raw {rmse_raw}"
        );
    }

    #[test]
    fn tracks_constant_radial_velocity() {
        let mut pf = ParticleFilter::new(PfParams::default(), SigmaRule::Fixed(0.5), 8);
        let mut est = 0.0;
        let mut t = 0.0;
        for _ in 0..160 {
            est = pf.step(&obs(5.0 + 1.0 * t, 0.0), 0.125);
            t += 0.125;
        }
        let truth = 5.0 + 1.0 * (t - 0.125);
        assert!((est - truth).abs() < 0.3, "estimate {est} vs {truth}");
        let v = pf.velocity().unwrap();
        assert!((v - 1.0).abs() < 0.3, "velocity {v}");
    }

    /// Steps a filter converged at 10 m by one outlier at 15 m with angle `phi`; returns the pull.
    fn pull(rule: SigmaRule, phi: f64, axis_ratio: f64) -> f64 {
        let mut pf = ParticleFilter::new(PfParams::default(), rule, 9);
        for _ in 0..50 {
            pf.step(&obs(10.0, 0.0), 0.125);
        }
        let before = pf.estimate().unwrap();
        let o = Observation {
            rho: 15.0,
            phi,
            axis_ratio,
            elevation_rad: 0.3,
        };
        pf.step(&o, 0.125) - before
    }

    #[test]
    fn large_phi_pulls_less() {
        let small = pull(SigmaRule::paper_phi(), 0.02, 0.5);
        let large = pull(SigmaRule::paper_phi(), 0.6, 0.5);
        assert!(small > 0.5, "small-φ outlier pulled {small}");
        assert!(
            large < 0.5 * small,
            "large φ pulled {large}, small φ {small}"
        );
    }

    #[test]
    fn eccentric_rule_ignores_phi_of_a_near_circle() {
        let rule = SigmaRule::paper_phi_eccentric();
        let near_circle = Observation {
            rho: 10.0,
            phi: 0.8,
            axis_ratio: 0.98,
            elevation_rad: 1.4,
        };
        assert_eq!(rule.sigma(&near_circle), PAPER_SIGMA_MIN);
        assert!((SigmaRule::paper_phi().sigma(&near_circle) - 12.0).abs() < 1e-12);
        // A clearly eccentric ellipse gets the paper's σ; in between, a partial weight.
        let eccentric = Observation {
            axis_ratio: 0.5,
            ..near_circle
        };
        assert!((rule.sigma(&eccentric) - 12.0).abs() < 1e-12);
        let between = Observation {
            axis_ratio: 1.0 - 0.125,
            ..near_circle
        };
        assert!((rule.sigma(&between) - 6.0).abs() < 1e-9);
        // In the filter, the near-circle's φ changes nothing.
        let ignored = pull(rule, 0.8, 0.98);
        let zero_phi = pull(rule, 0.0, 0.98);
        assert!((ignored - zero_phi).abs() < 1e-12);
        assert!(pull(rule, 0.8, 0.5) < 0.5 * ignored);
        // Fallbacks.
        let nan_ratio = Observation {
            axis_ratio: f64::NAN,
            ..near_circle
        };
        assert!((rule.sigma(&nan_ratio) - 12.0).abs() < 1e-12);
        let nan_phi = Observation {
            phi: f64::NAN,
            ..eccentric
        };
        assert!((SigmaRule::paper_phi().sigma(&nan_phi) - 7.5 * std::f64::consts::PI).abs() < 1e-9);
        assert_eq!(SigmaRule::Fixed(3.0).sigma(&nan_phi), 3.0);
    }

    #[test]
    fn far_outlier_is_finite() {
        let mut pf = ParticleFilter::new(PfParams::default(), SigmaRule::Fixed(0.5), 10);
        for _ in 0..20 {
            pf.step(&obs(10.0, 0.0), 0.125);
        }
        let top = pf
            .rho_particles()
            .iter()
            .fold(f64::NEG_INFINITY, |m, &r| m.max(r));
        let est = pf.step(&obs(1000.0, 0.0), 0.125);
        assert!(est.is_finite() && pf.variance().unwrap().is_finite());
        assert!(pf.weights().iter().all(|w| w.is_finite()));
        // The estimate moves to the cloud's near edge, never towards 1000 m.
        assert!(est < top + 2.0, "estimate {est}, top particle {top}");
        let after = pf.step(&obs(10.0, 0.0), 0.125);
        assert!(after.is_finite());
    }

    #[test]
    fn process_noise_scales_with_root_dt() {
        let params = PfParams {
            n: 20_000,
            sigma_rho_dot: 0.0,
            init_sigma_rho: 0.0,
            init_sigma_rho_dot: 0.0,
            ..PfParams::default()
        };
        for &dt in &[0.125, 0.5, 0.04] {
            let mut pf = ParticleFilter::new(params, SigmaRule::Fixed(0.5), 11);
            pf.step(&obs(10.0, 0.0), dt);
            pf.predict_only(dt);
            let var = pf.variance().unwrap();
            let want = 0.3 * 0.3 * dt / 0.125;
            // Sample variance of 20 000 normals: relative standard error √(2/N) = 1 %.
            assert!(
                (var / want - 1.0).abs() < 0.05,
                "dt {dt}: variance {var}, want {want}"
            );
        }
        // Unknown intervals fall back to dt_ref.
        let mut pf = ParticleFilter::new(params, SigmaRule::Fixed(0.5), 12);
        pf.step(&obs(10.0, 0.0), 0.125);
        pf.predict_only(f64::NAN);
        assert!((pf.variance().unwrap() / 0.09 - 1.0).abs() < 0.05);
    }

    #[test]
    fn same_seed_same_estimates() {
        let run = |seed| {
            let mut pf = ParticleFilter::new(PfParams::default(), SigmaRule::paper_phi(), seed);
            (0..30)
                .map(|k| pf.step(&obs(10.0 + 0.1 * k as f64, 0.05), 0.125))
                .collect::<Vec<_>>()
        };
        assert_eq!(run(13), run(13));
        assert_ne!(run(13), run(14));
    }

    #[test]
    fn invalid_parameters_name_the_value() {
        let p = PfParams {
            n: 0,
            ..PfParams::default()
        };
        assert_eq!(
            p.validate().unwrap_err().to_string(),
            "particle count 0 must be at least 1"
        );
        let p = PfParams {
            sigma_rho: -0.1,
            ..PfParams::default()
        };
        assert_eq!(
            p.validate().unwrap_err().to_string(),
            "particle filter sigma_rho = -0.1 must be finite and at least 0"
        );
        let e = SigmaRule::Fixed(0.0).validate().unwrap_err();
        assert!(e.to_string().contains("RBF sigma = 0"), "{e}");
        assert!(PfParams::default().validate().is_ok());
        assert!(SigmaRule::paper_phi_eccentric().validate().is_ok());
    }

    #[test]
    #[should_panic(expected = "particle count 0")]
    fn new_rejects_invalid_parameters() {
        let p = PfParams {
            n: 0,
            ..PfParams::default()
        };
        let _ = ParticleFilter::new(p, SigmaRule::Fixed(0.5), 0);
    }
}
