//! Estimation (§III-F).

pub mod butterworth;
pub mod particle;
pub mod range;
