//! Marker detection (§III-D): an ellipse (u, v, a, b, φ) and a presence score from an ROI.

pub mod cnn;
pub mod ellipse_fit;
pub mod refine;
pub mod resize;
pub mod traditional;

use crate::types::{Detection, RgbImage};
use serde::Serialize;

/// Errors of the detection stage.
#[derive(Debug, thiserror::Error)]
pub enum DetectError {
    #[error("invalid detector parameter {name} = {value}: {allowed}")]
    InvalidParameter {
        name: &'static str,
        value: String,
        allowed: &'static str,
    },
    #[error("model {path}: {problem}")]
    Model { path: String, problem: String },
}

/// A detector sees pixels only: it gets one ROI image and answers in that image's pixels.
pub trait Detector: Send {
    /// Short name for reports ("traditional", "cnn").
    fn name(&self) -> &'static str;
    /// Finds the marker in `roi`, or `None` when it is not there.
    fn detect(&mut self, roi: &RgbImage) -> Option<Detection>;
    /// For detectors with a refinement step: the answer of the last `detect` before refinement.
    fn unrefined(&self) -> Option<Detection> {
        None
    }
    /// For detectors with a refinement step: where the last detection's ellipse came from.
    fn stage(&self) -> Option<Stage> {
        None
    }
    /// Whether this detector checks its answers on the LED pixels (the CNN with its refinement
    /// on): only then can a search insist on a confirmed answer (`acquire_needs_fit`).
    fn confirms(&self) -> bool {
        false
    }
    /// A candidate from a cheaper detector run over the whole `frame`, for a second look where
    /// the search's windows found nothing (the CNN's assist proposes; the others have none).
    fn propose(&mut self, _frame: &RgbImage) -> Option<Detection> {
        None
    }
}

/// Where a detection's ellipse came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    /// The sub-pixel refinement of the CNN's ellipse took.
    Refined,
    /// The refinement did not take; the traditional fit on the ROI agreed with the CNN.
    Assisted,
    /// Neither: the CNN's own ellipse.
    Cnn,
}
