//! Plain data passed between stages (STYLE: keep a stage's state inside the stage).
//!
//! Units: metres, seconds, radians. Image coordinates are full-frame pixels, u right, v down,
//! origin at the top-left corner (DESIGN.md "Frames, units, signs").

use serde::{Deserialize, Serialize};

/// An RGB image, 8 bits per channel.
pub type RgbImage = image::RgbImage;

/// An ellipse in image pixels: centre (u, v), semi-axes a ≥ b, and φ the angle of the major axis
/// from +u towards +v, folded to (−π/2, π/2].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Ellipse {
    pub u: f64,
    pub v: f64,
    pub a: f64,
    pub b: f64,
    pub phi: f64,
}

impl Ellipse {
    /// Builds an ellipse with a ≥ b and φ folded to (−π/2, π/2], whatever order the axes came in.
    pub fn normalised(u: f64, v: f64, a: f64, b: f64, phi: f64) -> Self {
        let (a, b, phi) = if a >= b {
            (a, b, phi)
        } else {
            (b, a, phi + std::f64::consts::FRAC_PI_2)
        };
        Ellipse {
            u,
            v,
            a,
            b,
            phi: fold_half_pi(phi),
        }
    }

    /// The same ellipse moved by (du, dv) pixels (ROI → frame coordinates).
    pub fn translated(&self, du: f64, dv: f64) -> Self {
        Ellipse {
            u: self.u + du,
            v: self.v + dv,
            ..*self
        }
    }

    /// The same ellipse scaled by `k` about the image origin (resized ROI → ROI pixels).
    pub fn scaled(&self, k: f64) -> Self {
        Ellipse {
            u: self.u * k,
            v: self.v * k,
            a: self.a * k,
            b: self.b * k,
            phi: self.phi,
        }
    }

    /// Observed diameter d_o = 2a of Eq. (4).
    pub fn diameter(&self) -> f64 {
        2.0 * self.a
    }
}

/// Folds an orientation angle (period π) into (−π/2, π/2].
pub fn fold_half_pi(phi: f64) -> f64 {
    use std::f64::consts::{FRAC_PI_2, PI};
    if !phi.is_finite() {
        return phi;
    }
    let mut p = phi.rem_euclid(PI); // [0, π)
    if p > FRAC_PI_2 {
        p -= PI;
    }
    p
}

/// A detector's answer for one image: the ellipse, a score in [0, 1], and where the ellipse came
/// from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Detection {
    pub ellipse: Ellipse,
    pub score: f64,
    /// The detector's own 1-σ uncertainty of the size a, as a fraction of a; 0 when it states
    /// none (the range filter's rule alone then sets the measurement's weight).
    pub size_sigma_rel: f64,
    /// The detector's own 1-σ uncertainty of the centre (u and v each), pixels; 0 when it states
    /// none (the localiser's `centre_sigma_px` then).
    pub centre_sigma_px: f64,
    pub provenance: Provenance,
}

impl Detection {
    /// A fit on the LED pixels (the traditional detector's kind of answer).
    pub fn fitted(ellipse: Ellipse, score: f64) -> Self {
        Detection {
            ellipse,
            score,
            size_sigma_rel: 0.0,
            centre_sigma_px: 0.0,
            provenance: Provenance::Fit,
        }
    }

    /// The same answer moved by (du, dv) pixels (ROI → frame coordinates), the network's own
    /// ellipse with it.
    pub fn translated(&self, du: f64, dv: f64) -> Self {
        let provenance = match self.provenance {
            Provenance::Refined(n) => Provenance::Refined(n.translated(du, dv)),
            Provenance::Assisted(n) => Provenance::Assisted(n.translated(du, dv)),
            p => p,
        };
        Detection {
            ellipse: self.ellipse.translated(du, dv),
            provenance,
            ..*self
        }
    }

    /// Whether LED pixels confirm the ellipse (a fit, refined or assisted; not the network's own).
    pub fn confirmed(&self) -> bool {
        self.provenance != Provenance::Network
    }

    /// The network's answer before refinement: itself when it is the network's own, the kept
    /// network ellipse when refined or assisted, none for a fit.
    pub fn network_answer(&self) -> Option<Detection> {
        match self.provenance {
            Provenance::Fit | Provenance::Beads => None,
            Provenance::Network => Some(*self),
            Provenance::Refined(n) | Provenance::Assisted(n) => Some(Detection {
                ellipse: n.ellipse,
                score: self.score,
                size_sigma_rel: n.size_sigma_rel,
                centre_sigma_px: n.centre_sigma_px,
                provenance: Provenance::Network,
            }),
        }
    }
}

/// Where a detection's ellipse came from. The detector says it with each answer, so nothing
/// depends on asking the detector afterwards.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Provenance {
    /// Fitted on the LED pixels (colour threshold → contours → ellipse fit).
    Fit,
    /// The network's ellipse, refined on the LED pixels; the network's own is kept.
    Refined(NetworkEllipse),
    /// The refinement did not take; the traditional fit of the ROI agreed with the network.
    Assisted(NetworkEllipse),
    /// The network's own ellipse: no LED pixel confirms it.
    Network,
    /// The network called a ring present, but neither its ellipse nor the assist took: the
    /// ellipse through the ROI's separate bead spots, confirmed (the CNN detector's last try; the
    /// network's ellipse is not kept).
    Beads,
}

impl Provenance {
    /// The name reports and `ptzloc detect --json` use ("stage"): `refined`, `assisted`, `cnn`,
    /// `beads`, or none for a fit.
    pub fn stage_name(&self) -> Option<&'static str> {
        match self {
            Provenance::Fit => None,
            Provenance::Refined(_) => Some("refined"),
            Provenance::Assisted(_) => Some("assisted"),
            Provenance::Network => Some("cnn"),
            Provenance::Beads => Some("beads"),
        }
    }
}

/// The network's own answer, kept beside a refined or assisted ellipse.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NetworkEllipse {
    pub ellipse: Ellipse,
    /// The size uncertainty the network's ellipse carries on its own (fraction of a).
    pub size_sigma_rel: f64,
    /// The centre's uncertainty it carries on its own, pixels.
    pub centre_sigma_px: f64,
}

impl NetworkEllipse {
    fn translated(&self, du: f64, dv: f64) -> Self {
        NetworkEllipse {
            ellipse: self.ellipse.translated(du, dv),
            ..*self
        }
    }
}

/// The stages of the per-frame loop and the service's threads, as the watchdog and the fault
/// injection name them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum StageId {
    Capture,
    Detect,
    Control,
    Estimate,
    Output,
}

impl StageId {
    pub const ALL: [StageId; 5] = [
        StageId::Capture,
        StageId::Detect,
        StageId::Control,
        StageId::Estimate,
        StageId::Output,
    ];

    pub fn name(self) -> &'static str {
        match self {
            StageId::Capture => "capture",
            StageId::Detect => "detect",
            StageId::Control => "control",
            StageId::Estimate => "estimate",
            StageId::Output => "output",
        }
    }

    pub fn parse(s: &str) -> Option<StageId> {
        StageId::ALL.into_iter().find(|x| x.name() == s)
    }

    /// The names, comma-separated (for error messages).
    pub fn names() -> String {
        StageId::ALL.map(StageId::name).join(", ")
    }
}

impl Serialize for StageId {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

impl std::fmt::Display for StageId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Pose of the PTZ head: pan ψ0 (positive left, about +z), tilt ε0 (positive up), zoom state.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct PtzPose {
    pub pan_rad: f64,
    pub tilt_rad: f64,
    pub zoom_state: u8,
    /// Zoom position in units of zoom states, fractional while the zoom moves.
    pub zoom_pos: f64,
}

/// One video frame as the pipeline sees it: pixels, the capture (exposure) time on the monotonic
/// clock, and the frame's index as delivered by the source (gaps mean dropped frames).
#[derive(Debug, Clone)]
pub struct Frame {
    pub index: u64,
    pub t_s: f64,
    /// RGB, or the capture device's own format (converted where looked at).
    pub image: crate::capture::convert::Pixels,
}

/// A rectangle in full-frame pixels (x, y of the top-left corner; width, height).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Roi {
    pub x: u32,
    pub y: u32,
    pub w: u32,
    pub h: u32,
}

impl Roi {
    /// Copies this region out of `img` (the region must lie inside it).
    pub fn crop(&self, img: &RgbImage) -> RgbImage {
        image::imageops::crop_imm(img, self.x, self.y, self.w, self.h).to_image()
    }
}
