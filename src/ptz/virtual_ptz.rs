//! Simulated PTZ.
