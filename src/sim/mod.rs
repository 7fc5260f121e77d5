//! The simulator: the product's digital twin (DESIGN.md "The simulator").

pub mod configured;
pub mod live;
pub mod out;
pub mod plot;
pub mod render;
pub mod replay;
pub mod report;
pub mod runner;
pub mod scenario;
pub mod truth;
