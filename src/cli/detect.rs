//! `ptzloc detect IMAGE…`: a detector on image files, searched as the appliance searches a frame.

use super::{fail, CnnArgs, DetectorArg, EXIT_FAILURE, EXIT_NOINPUT};
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(clap::Args)]
pub(crate) struct DetectArgs {
    /// Image files (PNG or JPEG).
    #[arg(required = true, value_name = "IMAGE")]
    images: Vec<PathBuf>,
    /// The detector to run.
    #[arg(long, value_enum, default_value = "cnn")]
    detector: DetectorArg,
    #[command(flatten)]
    cnn: CnnArgs,
    /// One JSON object per line: {"file","present","score","u","v","a","b","phi"} or {"file","error"}.
    #[arg(long)]
    json: bool,
}

pub(crate) fn detect(a: DetectArgs) -> ExitCode {
    use ptzloc::control::ControllerParams;
    use ptzloc::detect::DetectError;
    use ptzloc::pipeline::search;
    let mut settings = ptzloc::config::Config::default().detect;
    settings.cnn = a.cnn.over(settings.cnn);
    let mut detector = match ptzloc::detect::build(a.detector.kind(), &settings) {
        Ok(d) => d,
        Err(e @ DetectError::Model { .. }) => return fail(EXIT_NOINPUT, e),
        Err(e) => return fail(EXIT_FAILURE, e),
    };
    let cp = ControllerParams::default();
    let mut failures = 0;
    let mut out = std::io::stdout().lock();
    for path in &a.images {
        let file = path.display().to_string();
        let img = match image::open(path) {
            Ok(i) => i.to_rgb8(),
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
        let det = match search::search_image(detector.as_mut(), &img, &cp) {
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
