//! ptzloc: a ground PTZ camera as a 3D localisation system for a robot carrying a circular LED
//! ring (Oh et al., "Marker-Based Localisation System Using an Active PTZ Camera and CNN-Based
//! Ellipse Detection"). Section and equation numbers in comments are the paper's.

pub mod bench;
pub mod bench_insn;
pub mod bench_ptz;
pub mod capture;
pub mod clock;
pub mod config;
pub mod control;
pub mod detect;
pub mod estimate;
pub mod geometry;
pub mod output;
pub mod ptz;
pub mod service;
pub mod sim;
pub mod synth;
pub mod types;
