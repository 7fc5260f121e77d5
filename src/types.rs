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

/// A detector's answer for one image: the ellipse and a score in [0, 1].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Detection {
    pub ellipse: Ellipse,
    pub score: f64,
    /// The detector's own 1-σ uncertainty of the size a, as a fraction of a; 0 when it states
    /// none (the range filter's rule alone then sets the measurement's weight).
    #[serde(default)]
    pub size_sigma_rel: f64,
}

/// Pose of the PTZ head: pan ψ0 (positive left, about +z), tilt ε0 (positive up), zoom state.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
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
    pub image: RgbImage,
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
