//! Digital low-pass Butterworth filters (§III-F): 3rd order at 0.6 Hz on HFOV while the zoom
//! changes, 1st order at 2 Hz on azimuth and elevation, 1st order at 1 Hz on ρ for the baseline.
//!
//! The coefficients are designed, not tabulated, the way `scipy.signal.butter(N, fc, fs=fs)` does
//! it: the analog prototype's poles on the unit circle, the cutoff pre-warped so the digital
//! response is −3 dB exactly at `fc`, the bilinear transform, and the gain set for unity at DC.
//! Frames can be dropped, so [`LowPass`] redesigns for the interval it actually sees.

use super::EstimateError;
use crate::geometry::wrap_pi;

/// The highest order [`Butterworth::lowpass`] designs; higher orders in transfer-function form
/// lose precision at the low normalised cutoffs used here, and §III-F needs at most 3.
pub const MAX_ORDER: usize = 8;

/// A change of 1/dt from the rate of the current design larger than this fraction triggers a
/// redesign; smaller jitter keeps the design (its response moves by a few per cent at most).
const REDESIGN_TOLERANCE: f64 = 0.10;

/// Off-nominal designs are cached on a logarithmic grid of this ratio (2 % steps, so a design is
/// within 1 % of the rate it serves).
const RATE_GRID_RATIO: f64 = 1.02;

/// Bound on the number of cached off-nominal designs (a pathological clock cannot grow memory).
const MAX_CACHED_DESIGNS: usize = 64;

/// Below this many samples per cutoff period (rate / cutoff) the interval is too long for any
/// filtering at that cutoff: the filter restarts at steady state on the new sample, which is what
/// a continuous filter would have settled near during such a gap.
const MIN_RATE_PER_CUTOFF: f64 = 2.2;

/// Minimal complex arithmetic for the pole computations (no extra dependency for four operations).
#[derive(Debug, Clone, Copy)]
struct C64 {
    re: f64,
    im: f64,
}

impl C64 {
    fn new(re: f64, im: f64) -> Self {
        C64 { re, im }
    }
    fn add(self, o: C64) -> C64 {
        C64::new(self.re + o.re, self.im + o.im)
    }
    fn sub(self, o: C64) -> C64 {
        C64::new(self.re - o.re, self.im - o.im)
    }
    fn mul(self, o: C64) -> C64 {
        C64::new(
            self.re * o.re - self.im * o.im,
            self.re * o.im + self.im * o.re,
        )
    }
    fn div(self, o: C64) -> C64 {
        let d = o.re * o.re + o.im * o.im;
        C64::new(
            (self.re * o.re + self.im * o.im) / d,
            (self.im * o.re - self.re * o.im) / d,
        )
    }
    fn scale(self, k: f64) -> C64 {
        C64::new(self.re * k, self.im * k)
    }
}

/// A designed digital low-pass Butterworth filter: b and a of H(z) = B(z)/A(z), a[0] = 1.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Butterworth {
    order: usize,
    cutoff_hz: f64,
    sample_rate_hz: f64,
    b: [f64; MAX_ORDER + 1],
    a: [f64; MAX_ORDER + 1],
}

impl Butterworth {
    /// Designs an `order`-th order low-pass with −3 dB at `cutoff_hz` for samples at
    /// `sample_rate_hz`; the coefficients equal `scipy.signal.butter(order, cutoff_hz,
    /// btype='low', fs=sample_rate_hz)`.
    pub fn lowpass(
        order: usize,
        cutoff_hz: f64,
        sample_rate_hz: f64,
    ) -> Result<Self, EstimateError> {
        if !(1..=MAX_ORDER).contains(&order) {
            return Err(EstimateError::ButterworthOrder {
                order,
                max: MAX_ORDER,
            });
        }
        if !(sample_rate_hz.is_finite() && sample_rate_hz > 0.0) {
            return Err(EstimateError::SampleRate {
                rate_hz: sample_rate_hz,
            });
        }
        if !(cutoff_hz.is_finite() && cutoff_hz > 0.0) {
            return Err(EstimateError::CutoffNotPositive { cutoff_hz });
        }
        let nyquist_hz = sample_rate_hz / 2.0;
        if cutoff_hz >= nyquist_hz {
            return Err(EstimateError::CutoffAboveNyquist {
                cutoff_hz,
                nyquist_hz,
            });
        }

        // Pre-warping: the bilinear map s = 2fs·(z − 1)/(z + 1) sends the analog frequency
        // 2fs·tan(πfc/fs) to fc, so scaling the unit-cutoff prototype by it puts −3 dB at fc.
        // With s normalised by 2fs, the scaled analog pole is t·p with t = tan(πfc/fs).
        let t = (std::f64::consts::PI * cutoff_hz / sample_rate_hz).tan();
        let n = order as f64;
        let mut poles = [C64::new(0.0, 0.0); MAX_ORDER];
        let mut gain_den = C64::new(1.0, 0.0);
        for (i, pole) in poles.iter_mut().take(order).enumerate() {
            // Prototype poles −exp(iπm/2N), m = −N+1, −N+3, …, N−1: the left half of the unit
            // circle, in scipy's `buttap` order so the polynomial expansion rounds the same way.
            let m = -(n - 1.0) + 2.0 * i as f64;
            let theta = std::f64::consts::PI * m / (2.0 * n);
            let p = C64::new(-theta.cos(), -theta.sin()).scale(t);
            let one = C64::new(1.0, 0.0);
            // Bilinear transform of the pole: z = (1 + s/2fs)/(1 − s/2fs).
            *pole = one.add(p).div(one.sub(p));
            gain_den = gain_den.mul(one.sub(p));
        }
        // Every analog zero is at infinity, so every digital zero is at z = −1. The gain
        // k = t^N / Π(1 − t·p) makes H(1) = 1 (unity DC gain) without summing coefficients, which
        // would cancel badly at low cutoffs.
        let k = C64::new(t.powi(order as i32), 0.0).div(gain_den).re;

        let mut poly = [C64::new(0.0, 0.0); MAX_ORDER + 1];
        poly[0] = C64::new(1.0, 0.0);
        for (deg, &r) in poles.iter().take(order).enumerate() {
            for j in (1..=deg + 1).rev() {
                poly[j] = poly[j].sub(r.mul(poly[j - 1]));
            }
        }
        let mut a = [0.0; MAX_ORDER + 1];
        let mut b = [0.0; MAX_ORDER + 1];
        let mut binom = 1.0;
        for j in 0..=order {
            // Poles come in conjugate pairs, so the imaginary parts are rounding only.
            a[j] = poly[j].re;
            b[j] = k * binom;
            binom = binom * (n - j as f64) / (j as f64 + 1.0);
        }
        Ok(Butterworth {
            order,
            cutoff_hz,
            sample_rate_hz,
            b,
            a,
        })
    }

    pub fn order(&self) -> usize {
        self.order
    }

    pub fn cutoff_hz(&self) -> f64 {
        self.cutoff_hz
    }

    pub fn sample_rate_hz(&self) -> f64 {
        self.sample_rate_hz
    }

    /// Numerator coefficients b[0..=order].
    pub fn b(&self) -> &[f64] {
        &self.b[..=self.order]
    }

    /// Denominator coefficients a[0..=order], a[0] = 1.
    pub fn a(&self) -> &[f64] {
        &self.a[..=self.order]
    }
}

/// A running low-pass Butterworth filter for irregularly spaced samples, in direct form II
/// transposed.
///
/// The first sample starts the filter at steady state for that value (output = input, like
/// scipy's `lfilter` with `zi = lfilter_zi(b, a)·x[0]`), so the output does not rise from zero.
/// When 1/dt moves more than 10 % from the rate of the design in use (dropped frames, a different
/// capture rate) the filter switches to a design for the actual rate; designs are cached on a 2 %
/// rate grid. On a switch the DF-II-T state is rebuilt for the new coefficients from the last
/// `order` inputs and outputs, so the filter's memory carries over and a constant input stays
/// exactly constant (reusing the old state vector as is would inject a step at every switch).
#[derive(Debug, Clone)]
pub struct LowPass {
    nominal: Butterworth,
    current: Butterworth,
    cache: Vec<(i32, Butterworth)>,
    /// DF-II-T state z[0..order].
    z: [f64; MAX_ORDER],
    /// The last `order` inputs and outputs, most recent first.
    hist_x: [f64; MAX_ORDER],
    hist_y: [f64; MAX_ORDER],
    value: Option<f64>,
}

impl LowPass {
    /// A filter of `order` with −3 dB at `cutoff_hz`, designed first for `nominal_rate_hz`.
    pub fn new(order: usize, cutoff_hz: f64, nominal_rate_hz: f64) -> Result<Self, EstimateError> {
        let nominal = Butterworth::lowpass(order, cutoff_hz, nominal_rate_hz)?;
        Ok(LowPass {
            nominal,
            current: nominal,
            cache: Vec::new(),
            z: [0.0; MAX_ORDER],
            hist_x: [0.0; MAX_ORDER],
            hist_y: [0.0; MAX_ORDER],
            value: None,
        })
    }

    /// The design in use now (the nominal one until the sample interval changes).
    pub fn design(&self) -> &Butterworth {
        &self.current
    }

    /// Filters sample `x` that arrived `dt` seconds after the previous one and returns the output.
    /// A non-finite or non-positive `dt` means "interval unknown": the nominal rate is used. A
    /// non-finite `x` is ignored (the state is kept) and the last output is returned, or `x` itself
    /// before the first valid sample.
    pub fn step(&mut self, x: f64, dt: f64) -> f64 {
        if !x.is_finite() {
            return self.value.unwrap_or(x);
        }
        if self.value.is_none() {
            self.current = self.nominal;
            self.start_at(x);
            return x;
        }
        let rate = if dt.is_finite() && dt > 0.0 {
            1.0 / dt
        } else {
            self.nominal.sample_rate_hz
        };
        if !self.select_design(rate) {
            // Too long a gap for this cutoff: nothing of the old memory would survive it.
            self.start_at(x);
            return x;
        }
        let n = self.current.order;
        let (b, a) = (&self.current.b, &self.current.a);
        let y = b[0] * x + self.z[0];
        for i in 0..n {
            let next = if i + 1 < n { self.z[i + 1] } else { 0.0 };
            self.z[i] = b[i + 1] * x - a[i + 1] * y + next;
        }
        self.hist_x.copy_within(0..n - 1, 1);
        self.hist_y.copy_within(0..n - 1, 1);
        self.hist_x[0] = x;
        self.hist_y[0] = y;
        self.value = Some(y);
        y
    }

    /// Forgets the signal: the next sample starts the filter afresh (designs stay cached).
    pub fn reset(&mut self) {
        self.value = None;
        self.current = self.nominal;
    }

    /// The last output, `None` before the first sample.
    pub fn value(&self) -> Option<f64> {
        self.value
    }

    /// Steady state for a constant input `x`: the history is all `x`, and since the DC gain is 1
    /// so is the output.
    fn start_at(&mut self, x: f64) {
        self.hist_x = [x; MAX_ORDER];
        self.hist_y = [x; MAX_ORDER];
        self.rebuild_state();
        self.value = Some(x);
    }

    /// The DF-II-T state after the latest sample k, from the history:
    /// z[i] = Σ_{j=i+1..N} (b[j]·x[k+i+1−j] − a[j]·y[k+i+1−j]).
    fn rebuild_state(&mut self) {
        let n = self.current.order;
        let (b, a) = (&self.current.b, &self.current.a);
        for i in 0..n {
            let mut s = 0.0;
            for j in i + 1..=n {
                let m = j - i - 1;
                s += b[j] * self.hist_x[m] - a[j] * self.hist_y[m];
            }
            self.z[i] = s;
        }
    }

    /// Makes `current` a design fit for `rate`; false when no design at this rate can filter.
    fn select_design(&mut self, rate: f64) -> bool {
        let close = |r: f64, design: f64| (r / design - 1.0).abs() <= REDESIGN_TOLERANCE;
        if close(rate, self.current.sample_rate_hz) {
            return true;
        }
        let next = if close(rate, self.nominal.sample_rate_hz) {
            self.nominal
        } else {
            if rate < MIN_RATE_PER_CUTOFF * self.nominal.cutoff_hz {
                return false;
            }
            let key = (rate.ln() / RATE_GRID_RATIO.ln()).round() as i32;
            match self.cache.iter().find(|(k, _)| *k == key) {
                Some((_, d)) => *d,
                None => {
                    let grid_rate = RATE_GRID_RATIO.powi(key);
                    match Butterworth::lowpass(
                        self.nominal.order,
                        self.nominal.cutoff_hz,
                        grid_rate,
                    ) {
                        Ok(d) => {
                            if self.cache.len() >= MAX_CACHED_DESIGNS {
                                self.cache.remove(0);
                            }
                            self.cache.push((key, d));
                            d
                        }
                        Err(_) => return false,
                    }
                }
            }
        };
        self.current = next;
        self.rebuild_state();
        true
    }
}

/// A [`LowPass`] for angles (azimuth, elevation): each input is unwrapped against the previous
/// one, so a crossing of ±π is a small step for the filter rather than a 2π jump. The output is
/// the filtered unwrapped angle; wrap it with [`wrap_pi`] where a principal value is needed.
#[derive(Debug, Clone)]
pub struct AngleLowPass {
    inner: LowPass,
    last_unwrapped: Option<f64>,
}

impl AngleLowPass {
    pub fn new(order: usize, cutoff_hz: f64, nominal_rate_hz: f64) -> Result<Self, EstimateError> {
        Ok(AngleLowPass {
            inner: LowPass::new(order, cutoff_hz, nominal_rate_hz)?,
            last_unwrapped: None,
        })
    }

    /// Filters `angle` (radians, any branch) arriving `dt` seconds after the previous sample.
    pub fn step(&mut self, angle: f64, dt: f64) -> f64 {
        if !angle.is_finite() {
            return self.inner.step(angle, dt);
        }
        let unwrapped = match self.last_unwrapped {
            Some(prev) => prev + wrap_pi(angle - prev),
            None => angle,
        };
        self.last_unwrapped = Some(unwrapped);
        self.inner.step(unwrapped, dt)
    }

    pub fn reset(&mut self) {
        self.inner.reset();
        self.last_unwrapped = None;
    }

    /// The last filtered (unwrapped) angle.
    pub fn value(&self) -> Option<f64> {
        self.inner.value()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::{FRAC_1_SQRT_2, PI};

    /// |H(e^{iω})| at frequency `f_hz`.
    fn magnitude(d: &Butterworth, f_hz: f64) -> f64 {
        let w = 2.0 * PI * f_hz / d.sample_rate_hz();
        let eval = |c: &[f64]| {
            let (mut re, mut im) = (0.0, 0.0);
            for (k, &ck) in c.iter().enumerate() {
                re += ck * (w * k as f64).cos();
                im -= ck * (w * k as f64).sin();
            }
            (re * re + im * im).sqrt()
        };
        eval(d.b()) / eval(d.a())
    }

    const DESIGNS: [(usize, f64, f64); 8] = [
        (1, 2.0, 12.5),
        (3, 0.6, 12.5),
        (1, 1.0, 12.5),
        (2, 1.0, 8.0),
        (4, 2.0, 25.0),
        (3, 0.6, 60.0),
        (8, 3.0, 30.0),
        (5, 5.9, 12.5),
    ];

    #[test]
    fn dc_gain_is_one() {
        for &(n, fc, fs) in &DESIGNS {
            let d = Butterworth::lowpass(n, fc, fs).unwrap();
            let g: f64 = d.b().iter().sum::<f64>() / d.a().iter().sum::<f64>();
            assert!((g - 1.0).abs() < 1e-9, "order {n} {fc}/{fs}: DC gain {g}");
            assert!((magnitude(&d, 0.0) - 1.0).abs() < 1e-9);
            assert_eq!(d.a()[0], 1.0);
            assert_eq!(d.b().len(), n + 1);
        }
    }

    #[test]
    fn half_power_at_cutoff_and_monotone() {
        for &(n, fc, fs) in &DESIGNS {
            let d = Butterworth::lowpass(n, fc, fs).unwrap();
            let m = magnitude(&d, fc);
            assert!(
                (m - FRAC_1_SQRT_2).abs() < 1e-9,
                "order {n} {fc}/{fs}: |H(fc)| = {m}"
            );
            // Butterworth responses fall monotonically up to Nyquist, where the zeros sit.
            let mut prev = 1.0 + 1e-12;
            for k in 0..=50 {
                let mk = magnitude(&d, fs / 2.0 * k as f64 / 50.0);
                assert!(mk <= prev + 1e-12, "not monotone at step {k}");
                prev = mk;
            }
            assert!(prev < 1e-6, "|H| at Nyquist {prev}");
        }
    }

    #[test]
    fn invalid_designs_name_the_value() {
        let e = Butterworth::lowpass(3, 7.0, 12.5).unwrap_err();
        assert_eq!(
            e.to_string(),
            "Butterworth cutoff 7 Hz must be below the Nyquist frequency 6.25 Hz"
        );
        let e = Butterworth::lowpass(0, 1.0, 12.5).unwrap_err();
        assert_eq!(e.to_string(), "Butterworth order 0 must be between 1 and 8");
        let e = Butterworth::lowpass(9, 1.0, 12.5).unwrap_err();
        assert!(e.to_string().contains("order 9"));
        let e = Butterworth::lowpass(2, -1.0, 12.5).unwrap_err();
        assert!(e.to_string().contains("cutoff -1 Hz"), "{e}");
        let e = Butterworth::lowpass(2, 1.0, f64::NAN).unwrap_err();
        assert!(e.to_string().contains("sample rate NaN Hz"), "{e}");
        assert!(Butterworth::lowpass(2, 6.25, 12.5).is_err());
        assert!(LowPass::new(1, 0.0, 12.5).is_err());
    }

    #[test]
    fn first_sample_starts_at_steady_state() {
        let mut f = LowPass::new(3, 0.6, 12.5).unwrap();
        assert_eq!(f.value(), None);
        assert_eq!(f.step(42.0, 0.08), 42.0);
        for _ in 0..50 {
            let y = f.step(42.0, 0.08);
            assert!((y - 42.0).abs() < 42.0 * 1e-12, "{y}");
        }
        f.reset();
        assert_eq!(f.value(), None);
        assert_eq!(f.step(-3.0, 0.08), -3.0);
    }

    #[test]
    fn dropped_frames_redesign_without_a_step() {
        let mut f = LowPass::new(3, 0.6, 12.5).unwrap();
        f.step(5.0, 0.08);
        // Two frames dropped: 1/dt = 4.17 Hz, a third of the design rate.
        let y = f.step(5.0, 0.24);
        assert!((f.design().sample_rate_hz() - 1.0 / 0.24).abs() < 0.01 / 0.24);
        assert!((y - 5.0).abs() < 1e-12, "{y}");
        let y = f.step(5.0, 0.08);
        assert_eq!(f.design().sample_rate_hz(), 12.5);
        assert!((y - 5.0).abs() < 1e-12, "{y}");
        // Jitter within 10 % keeps the design.
        f.step(5.0, 0.085);
        assert_eq!(f.design().sample_rate_hz(), 12.5);
        // Unknown intervals fall back to the nominal rate.
        f.step(5.0, 0.24);
        f.step(5.0, f64::NAN);
        assert_eq!(f.design().sample_rate_hz(), 12.5);
        f.step(5.0, 0.24);
        f.step(5.0, -1.0);
        assert_eq!(f.design().sample_rate_hz(), 12.5);
    }

    #[test]
    fn a_dropped_frame_approximates_the_regular_response() {
        // A 0.5 Hz sine sampled at 12.5 Hz, once with every frame and once with every other frame
        // dropped. Redesigned for 6.25 Hz, the thinned filter should follow the full one at the
        // shared instants; kept at the 12.5 Hz design it would see the sine at twice its
        // frequency and attenuate and delay it too much.
        let input = |k: usize| (2.0 * PI * 0.5 * 0.08 * k as f64).sin();
        let mut full = LowPass::new(1, 1.0, 12.5).unwrap();
        let mut thinned = LowPass::new(1, 1.0, 12.5).unwrap();
        let mut stale = LowPass::new(1, 1.0, 12.5).unwrap();
        full.step(input(0), 0.08);
        thinned.step(input(0), 0.08);
        stale.step(input(0), 0.08);
        let (mut gap, mut stale_gap) = (0.0f64, 0.0f64);
        for k in 1..200 {
            let yf = full.step(input(k), 0.08);
            if k % 2 == 0 {
                let yt = thinned.step(input(k), 0.16);
                // Told the wrong interval: the design never changes.
                let ys = stale.step(input(k), 0.08);
                if k >= 50 {
                    gap = gap.max((yf - yt).abs());
                    stale_gap = stale_gap.max((yf - ys).abs());
                }
            }
        }
        assert!(gap < 0.03, "thinned vs full {gap}");
        assert!(
            stale_gap > 5.0 * gap,
            "stale {stale_gap} vs redesigned {gap}"
        );
    }

    #[test]
    fn a_long_gap_restarts_at_the_new_value() {
        let mut f = LowPass::new(1, 2.0, 12.5).unwrap();
        f.step(0.0, 0.08);
        f.step(0.0, 0.08);
        // 1 s gap: 1 Hz sampling cannot carry a 2 Hz filter.
        assert_eq!(f.step(3.0, 1.0), 3.0);
        let y = f.step(3.0, 0.08);
        assert!((y - 3.0).abs() < 1e-12);
    }

    #[test]
    fn non_finite_samples_are_ignored() {
        let mut f = LowPass::new(1, 2.0, 12.5).unwrap();
        assert!(f.step(f64::NAN, 0.08).is_nan());
        assert_eq!(f.value(), None);
        f.step(1.0, 0.08);
        assert_eq!(f.step(f64::INFINITY, 0.08), 1.0);
        assert_eq!(f.value(), Some(1.0));
    }

    #[test]
    fn angle_filter_crosses_the_seam_smoothly() {
        let mut f = AngleLowPass::new(1, 2.0, 12.5).unwrap();
        // Azimuth drifting left across +π at 0.02 rad per frame; the wrapped input jumps to −π.
        let mut truth = PI - 0.2;
        let mut prev_out = f.step(truth, 0.08);
        for _ in 0..30 {
            truth += 0.02;
            let out = f.step(wrap_pi(truth), 0.08);
            // A first-order filter on a ramp lags by a bounded amount and never jumps.
            assert!((out - prev_out).abs() < 0.05, "jump {prev_out} -> {out}");
            assert!((out - truth).abs() < 0.1, "output {out}, truth {truth}");
            prev_out = out;
        }
        assert!(wrap_pi(f.value().unwrap()) < 0.0, "crossed the seam");
        // Contrast: the plain filter sees a 2π step.
        let mut plain = LowPass::new(1, 2.0, 12.5).unwrap();
        plain.step(PI - 0.01, 0.08);
        let y = plain.step(wrap_pi(PI + 0.01), 0.08);
        assert!((y - (PI - 0.01)).abs() > 1.0);
    }
}
