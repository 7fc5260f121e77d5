//! Simulator.

pub mod render;
