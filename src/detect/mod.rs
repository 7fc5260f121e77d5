//! Marker detection (§III-D): an ellipse (u, v, a, b, φ) and a presence score from an ROI.

pub mod beads;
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

/// A detector sees pixels only: it gets one ROI image and answers in that image's pixels, saying
/// with each answer where its ellipse came from ([`Provenance`](crate::types::Provenance)).
pub trait Detector: Send {
    /// Short name for reports ("traditional", "cnn").
    fn name(&self) -> &'static str;
    /// Finds the marker in `roi`, or `None` when it is not there.
    fn detect(&mut self, roi: &RgbImage) -> Option<Detection>;
    /// Whether this detector checks its answers on the LED pixels (the CNN with its refinement
    /// on): only then can a search insist on a confirmed answer (`acquire_needs_fit`).
    fn confirms(&self) -> bool {
        false
    }
    /// The score an answer no LED pixels confirm needs when no track vouches for it (the CNN's
    /// `unconfirmed_threshold`; 0 for a detector whose answers are all its own fits).
    fn unconfirmed_threshold(&self) -> f64 {
        0.0
    }
    /// A candidate from a cheaper detector run over the whole `frame`, for a second look where
    /// the search's windows found nothing (the CNN's assist proposes; the others have none).
    fn propose(&mut self, _frame: &RgbImage) -> Option<Detection> {
        None
    }
    /// Whether one ROI costs enough that a search frame keeps to `[controller] search_budget`
    /// (the CNN: a network run each); a cheap detector searches every window every frame.
    fn costly(&self) -> bool {
        false
    }
}

/// Which detector drives the loop (`[detect] detector`, `--detector`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum DetectorKind {
    Traditional,
    Cnn,
}

impl DetectorKind {
    pub fn name(self) -> &'static str {
        match self {
            DetectorKind::Traditional => "traditional",
            DetectorKind::Cnn => "cnn",
        }
    }
}

/// The detector sections of the configuration (`[detect]`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DetectConfig {
    pub detector: DetectorKind,
    pub traditional: traditional::TraditionalParams,
    /// The CNN's settings; its assist uses `traditional` (set by [`build`]).
    pub cnn: cnn::CnnParams,
}

/// The detector of `kind` with the settings of `d`: the one constructor every command uses.
pub fn build(kind: DetectorKind, d: &DetectConfig) -> Result<Box<dyn Detector>, DetectError> {
    Ok(match kind {
        DetectorKind::Traditional => Box::new(traditional::TraditionalDetector::new(
            d.traditional.clone(),
        )?),
        DetectorKind::Cnn => Box::new(cnn::CnnDetector::new(cnn::CnnParams {
            assist_params: d.traditional.clone(),
            ..d.cnn.clone()
        })?),
    })
}
