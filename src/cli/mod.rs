//! The commands' bodies: each parses nothing (clap did), checks what clap cannot, calls the
//! library, prints, and maps errors to the exit codes documented in `main.rs`.

pub mod bench;
pub mod calibrate;
pub mod camera;
pub mod detect;
pub mod service;
pub mod sim;
pub mod survey;
pub mod synth;

use clap::ValueEnum;
use ptzloc::detect::DetectorKind;
use ptzloc::estimate::localiser::RangeFilter;
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

pub(crate) const EXIT_FAILURE: u8 = 1;
pub(crate) const EXIT_DATAERR: u8 = 65;
pub(crate) const EXIT_NOINPUT: u8 = 66;
pub(crate) const EXIT_CANTCREAT: u8 = 73;
pub(crate) const EXIT_CONFIG: u8 = 78;
pub(crate) const EXIT_USAGE: u8 = 2;

#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum ProtocolArg {
    /// Panasonic AW over HTTP (/cgi-bin/aw_ptz), the paper's AW-HE40.
    Panasonic,
    /// Sony VISCA over IP (UDP, 8-byte header with sequence numbers).
    ViscaUdp,
    /// Raw VISCA over TCP.
    ViscaTcp,
}

impl ProtocolArg {
    fn protocol(self) -> ptzloc::ptz::emulator::EmulatedProtocol {
        use ptzloc::ptz::emulator::EmulatedProtocol as P;
        match self {
            ProtocolArg::Panasonic => P::Panasonic,
            ProtocolArg::ViscaUdp => P::ViscaUdp,
            ProtocolArg::ViscaTcp => P::ViscaTcp,
        }
    }
}

/// The CNN detector's options, shared by `sim` and `detect`.
#[derive(clap::Args)]
pub(crate) struct CnnArgs {
    /// The CNN's ONNX model (default: $PTZLOC_MODEL, beside the binary, /usr/share/ptzloc, models/).
    #[arg(long, value_name = "FILE.onnx")]
    model: Option<PathBuf>,
    /// Keep the CNN's ellipse as it is (no sub-pixel refinement on the LED pixels, no assist).
    #[arg(long)]
    no_refine: bool,
    /// Where the refinement does not take, keep the CNN's ellipse rather than the traditional
    /// fit of the same ROI.
    #[arg(long)]
    no_assist: bool,
    /// Where the CNN sees a ring but neither its ellipse nor the assist takes, do not look for a
    /// ring of separate bead spots in the ROI.
    #[arg(long)]
    no_beads: bool,
    /// The LEDs' colour; red or blue is swapped into the green channel the network was trained on.
    #[arg(long, value_enum, value_name = "COLOUR")]
    led_colour: Option<LedColourArg>,
    /// An answer no LED pixels confirm counts only when sigmoid(logit) reaches this (0 to 1;
    /// default: `[detect.cnn] unconfirmed_threshold`).
    #[arg(long, value_name = "P")]
    unconfirmed_threshold: Option<f64>,
}

#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum LedColourArg {
    Green,
    Red,
    Blue,
}

impl CnnArgs {
    /// Applies the command line over the configuration's `[detect.cnn]`.
    fn over(&self, mut p: ptzloc::detect::cnn::CnnParams) -> ptzloc::detect::cnn::CnnParams {
        if self.model.is_some() {
            p.model = self.model.clone();
        }
        if self.no_refine {
            p.refine = false;
        }
        if self.no_assist {
            p.assist = false;
        }
        if self.no_beads {
            p.beads = false;
        }
        if let Some(t) = self.unconfirmed_threshold {
            p.unconfirmed_threshold = t;
        }
        if let Some(c) = self.led_colour {
            use ptzloc::detect::cnn::LedColour;
            p.led_colour = match c {
                LedColourArg::Green => LedColour::Green,
                LedColourArg::Red => LedColour::Red,
                LedColourArg::Blue => LedColour::Blue,
            };
        }
        p
    }
}

#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum DetectorArg {
    /// The MobileNetV2 ellipse CNN (models/ellipse_cnn.onnx) with sub-pixel refinement and the
    /// traditional fit as its assist.
    Cnn,
    /// Colour threshold → contours → direct least-squares ellipse fit (the paper's baseline).
    Traditional,
}

impl DetectorArg {
    fn kind(self) -> DetectorKind {
        match self {
            DetectorArg::Cnn => DetectorKind::Cnn,
            DetectorArg::Traditional => DetectorKind::Traditional,
        }
    }
}

#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum FilterArg {
    /// Adaptive particle filter, σ = max(λ|φ|·eccentricity weight, σmin) (ours).
    Apf,
    /// The paper's adaptive particle filter, σ = max(λ|φ|, σmin).
    ApfPaper,
    /// Particle filter with fixed σ = 0.5 m.
    Pf,
    /// 1st-order Butterworth at 1 Hz on ρ.
    Butterworth,
    /// ρ straight from the ring's size.
    None,
}

impl FilterArg {
    fn filter(self) -> RangeFilter {
        match self {
            FilterArg::Apf => RangeFilter::ApfEccentric,
            FilterArg::ApfPaper => RangeFilter::Apf,
            FilterArg::Pf => RangeFilter::ParticleFixed(0.5),
            FilterArg::Butterworth => RangeFilter::Butterworth,
            FilterArg::None => RangeFilter::None,
        }
    }
}

pub(crate) fn parse_outage(s: &str) -> Result<(f64, f64), String> {
    let (a, b) = s
        .split_once(',')
        .ok_or_else(|| format!("{s:?}: expected START,END in seconds, e.g. 10,13"))?;
    let a: f64 = a
        .trim()
        .parse()
        .map_err(|_| format!("{a:?} is not a number"))?;
    let b: f64 = b
        .trim()
        .parse()
        .map_err(|_| format!("{b:?} is not a number"))?;
    if !(a.is_finite() && b.is_finite() && 0.0 <= a && a < b) {
        return Err(format!("{s:?}: need 0 <= START < END"));
    }
    Ok((a, b))
}

pub(crate) fn fail(code: u8, msg: impl std::fmt::Display) -> ExitCode {
    eprintln!("ptzloc: error: {msg}");
    ExitCode::from(code)
}

/// Writes `text` to stdout; a closed pipe is a failure (exit 1).
pub(crate) fn print(text: &str) -> ExitCode {
    if std::io::stdout().lock().write_all(text.as_bytes()).is_err() {
        return ExitCode::from(EXIT_FAILURE);
    }
    ExitCode::SUCCESS
}
