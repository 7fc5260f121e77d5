//! Estimation (§III-F): range from the ring's apparent size (Eq. (4)), the adaptive SIR particle
//! filter on ρ (Algorithm 1, Eqs. (5)–(6)) and the Butterworth smoothers on HFOV and the angles.

pub mod butterworth;
pub mod localiser;
pub mod particle;
pub mod range;

/// Errors of the estimation stage. Each message names the offending value and what is allowed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EstimateError {
    #[error("Butterworth order {order} must be between 1 and {max}")]
    ButterworthOrder { order: usize, max: usize },
    #[error("Butterworth sample rate {rate_hz} Hz must be finite and positive")]
    SampleRate { rate_hz: f64 },
    #[error("Butterworth cutoff {cutoff_hz} Hz must be finite and above 0 Hz")]
    CutoffNotPositive { cutoff_hz: f64 },
    #[error(
        "Butterworth cutoff {cutoff_hz} Hz must be below the Nyquist frequency {nyquist_hz} Hz"
    )]
    CutoffAboveNyquist { cutoff_hz: f64, nyquist_hz: f64 },
    #[error("particle count {n} must be at least 1")]
    ParticleCount { n: usize },
    #[error("particle filter {name} = {value} must be finite and {allowed}")]
    FilterParameter {
        name: &'static str,
        value: f64,
        allowed: &'static str,
    },
}
