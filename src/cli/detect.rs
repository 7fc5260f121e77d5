//! `ptzloc detect IMAGE…`: a detector on image files, searched as the appliance searches a frame.

use super::{fail, CnnArgs, DetectorArg, EXIT_CONFIG, EXIT_FAILURE, EXIT_NOINPUT, EXIT_USAGE};
use ptzloc::detect::DetectorKind;
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(clap::Args)]
pub(crate) struct DetectArgs {
    /// Image files (PNG or JPEG, told by their bytes).
    #[arg(required = true, value_name = "IMAGE")]
    images: Vec<PathBuf>,
    /// The detector to run [default: the configuration's `[detect] detector` with --config, else
    /// cnn].
    #[arg(long, value_enum)]
    detector: Option<DetectorArg>,
    /// Take the detector settings (`[detect]`, `[detect.traditional]`, `[detect.cnn]`,
    /// `[marker] colour`) and the search's ROI size (`[controller]`) from this configuration file;
    /// the options here win over it.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// The CNN's presence threshold: a ring is present when sigmoid(logit) is above it (0 to 1;
    /// default: `[detect.cnn] presence_threshold`, 0.15). Raise it when false rings are found.
    #[arg(long, value_name = "P")]
    threshold: Option<f64>,
    #[command(flatten)]
    cnn: CnnArgs,
    /// One JSON object per line: {"file","present","score","u","v","a","b","phi","stage"} or
    /// {"file","error"}. `stage` says where the ellipse came from: "refined" (the CNN's, refined
    /// on the LED pixels), "assisted" (the traditional fit the CNN agreed with) or "cnn" (the
    /// CNN's own, unconfirmed); null for the traditional detector and when there is no ring.
    #[arg(long)]
    json: bool,
}

pub(crate) fn detect(a: DetectArgs) -> ExitCode {
    use ptzloc::detect::DetectError;
    use ptzloc::pipeline::search;
    let cfg = match &a.config {
        None => ptzloc::config::Config::default(),
        Some(p) => match ptzloc::config::load(p) {
            Ok(c) => c,
            Err(e) => return fail(EXIT_CONFIG, e),
        },
    };
    let mut settings = cfg.detect.clone();
    settings.cnn = a.cnn.over(settings.cnn);
    if let Some(t) = a.threshold {
        if !(t.is_finite() && (0.0..1.0).contains(&t)) {
            return fail(EXIT_USAGE, format!("--threshold {t}: 0 to below 1"));
        }
        settings.cnn.presence_threshold = t;
    }
    let kind = match (a.detector, &a.config) {
        (Some(d), _) => d.kind(),
        (None, Some(_)) => cfg.detect.detector,
        (None, None) => DetectorKind::Cnn,
    };
    let mut detector = match ptzloc::detect::build(kind, &settings) {
        Ok(d) => d,
        Err(e @ DetectError::Model { .. }) => return fail(EXIT_NOINPUT, e),
        Err(e) => return fail(EXIT_FAILURE, e),
    };
    let cp = cfg.controller;
    let props = ptzloc::pipeline::proposals::ProposalParams {
        colour: settings.cnn.led_colour,
        ..ptzloc::pipeline::proposals::ProposalParams::of(&cfg)
    };
    let mut failures = 0;
    let mut out = std::io::stdout().lock();
    for path in &a.images {
        let file = path.display().to_string();
        let img = match ptzloc::capture::image_file::read_rgb(path) {
            Ok(i) => ptzloc::capture::convert::Pixels::from(i),
            Err(e) => {
                failures += 1;
                let line = if a.json {
                    serde_json::json!({ "file": file, "error": e.to_string() }).to_string()
                } else {
                    format!("{file}: error: {e}")
                };
                let _ = writeln!(out, "{line}");
                continue;
            }
        };
        let det = match search::search_image(detector.as_mut(), &img, &cp, &props) {
            Ok(d) => d,
            Err(e) => return fail(EXIT_FAILURE, e),
        };
        let line = match (det.map(|d| (d, d.provenance.stage_name())), a.json) {
            (Some((d, stage)), true) => serde_json::json!({
                "file": file, "present": true, "score": d.score,
                "u": d.ellipse.u, "v": d.ellipse.v, "a": d.ellipse.a, "b": d.ellipse.b, "phi": d.ellipse.phi,
                "stage": stage,
            })
            .to_string(),
            (None, true) => serde_json::json!({
                "file": file, "present": false, "score": 0.0,
                "u": null, "v": null, "a": null, "b": null, "phi": null, "stage": null,
            })
            .to_string(),
            (Some((d, _)), false) => format!(
                "{file}: ring at ({:.1}, {:.1}) px, a {:.1} b {:.1} px, phi {:.3} rad, score {:.2}",
                d.ellipse.u, d.ellipse.v, d.ellipse.a, d.ellipse.b, d.ellipse.phi, d.score
            ),
            (None, false) => format!("{file}: no ring"),
        };
        let _ = writeln!(out, "{line}");
    }
    if failures > 0 {
        eprintln!(
            "ptzloc: error: {failures} of {} file(s) could not be read",
            a.images.len()
        );
        return ExitCode::from(EXIT_FAILURE);
    }
    ExitCode::SUCCESS
}
