//! `ptzloc survey`: the camera's position, heading and mount level from the ring held at
//! surveyed points (issue 22 item 4).

use super::{fail, print, EXIT_CANTCREAT, EXIT_CONFIG, EXIT_DATAERR, EXIT_NOINPUT};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(clap::Args)]
pub(crate) struct SurveyArgs {
    /// The surveyed points: a CSV with the header `name,n_m,e_m,d_m,t_from_s,t_to_s` (the point
    /// in the site's local frame, north-east-down metres, and the log's t_mono_s while the ring
    /// was held there). At least 4 points, around the camera, low and high, as far away as the
    /// camera still tracks the ring (20–28 m at the widest zoom of the defaults): the level's error
    /// is the points' survey error over their distance. The answer states its expected errors.
    #[arg(long, value_name = "FILE.csv")]
    points: PathBuf,
    /// The trajectory log of that time (`ptzloc run`'s trajectory.jsonl, or `sim --out`'s
    /// estimates.jsonl).
    #[arg(long, value_name = "FILE.jsonl")]
    log: PathBuf,
    /// The configuration the log was made with (its [site] mount is taken out of the directions);
    /// several are layered as `run --config A --config B` does.
    #[arg(long, value_name = "FILE.toml")]
    config: Vec<PathBuf>,
    /// Write the [site] keys here (a fragment to paste into the configuration).
    #[arg(long, value_name = "FILE.toml")]
    out: Option<PathBuf>,
    /// Print the solution as one JSON object.
    #[arg(long)]
    json: bool,
}

pub(crate) fn survey(a: SurveyArgs) -> ExitCode {
    use ptzloc::survey;
    let cfg = match a.config.is_empty() {
        false => match ptzloc::config::load_layered(&a.config) {
            Ok(c) => c,
            Err(e) => return fail(EXIT_CONFIG, e),
        },
        true => ptzloc::config::Config::default(),
    };
    let read =
        |p: &PathBuf| std::fs::read_to_string(p).map_err(|e| format!("{}: {e}", p.display()));
    let points = match read(&a.points) {
        Ok(t) => match survey::parse_points(&t) {
            Ok(p) => p,
            Err(e) => return fail(EXIT_DATAERR, format!("{}: {e}", a.points.display())),
        },
        Err(e) => return fail(EXIT_NOINPUT, e),
    };
    let log = match read(&a.log) {
        Ok(t) => t,
        Err(e) => return fail(EXIT_NOINPUT, e),
    };
    let mut records = Vec::new();
    for (i, line) in log
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
    {
        match serde_json::from_str::<ptzloc::output::Record>(line) {
            Ok(r) => records.push(r),
            Err(e) => {
                return fail(
                    EXIT_DATAERR,
                    format!("{}:{}: not an estimate record: {e}", a.log.display(), i + 1),
                )
            }
        }
    }
    let obs = match survey::observations(&points, &records, &cfg.site.mount) {
        Ok(o) => o,
        Err(e) => return fail(EXIT_DATAERR, e),
    };
    let s = match survey::solve(&obs) {
        Ok(s) => s,
        Err(e) => return fail(EXIT_DATAERR, e),
    };
    let fragment = survey::site_fragment(&s);
    if let Some(out) = &a.out {
        if let Err(e) = std::fs::write(out, &fragment) {
            return fail(EXIT_CANTCREAT, format!("{}: {e}", out.display()));
        }
    }
    if a.json {
        let v = serde_json::json!({
            "points": points.len(),
            "camera_ned_m": s.camera_ned_m,
            "heading_deg": s.heading_rad.to_degrees(),
            "mount_roll_deg": s.mount.roll_rad.to_degrees(),
            "mount_pitch_deg": s.mount.pitch_rad.to_degrees(),
            "rms_angle_mrad": s.rms_angle_rad * 1e3,
            "rms_range_m": s.rms_range_m,
            "iterations": s.iterations,
            "sigma_position_m": s.sigma.position_m,
            "sigma_heading_deg": s.sigma.heading_rad.to_degrees(),
            "sigma_level_deg": s.sigma.level_rad.to_degrees(),
        });
        return print(&format!("{v}\n"));
    }
    print(&format!("{} points\n{fragment}", points.len()))
}
