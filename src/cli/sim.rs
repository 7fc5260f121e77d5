//! `ptzloc sim`: the pipeline against the built-in simulator, and the accuracy report.

use super::{fail, parse_outage, CnnArgs, DetectorArg, FilterArg, ProtocolArg};
use super::{EXIT_CANTCREAT, EXIT_CONFIG, EXIT_DATAERR, EXIT_FAILURE, EXIT_NOINPUT, EXIT_USAGE};
use ptzloc::detect::DetectorKind;
use ptzloc::estimate::localiser::RangeFilter;
use ptzloc::sim::report::Report;
use ptzloc::sim::runner::{self, SimError, SimOptions};
use ptzloc::sim::scenario::{Scenario, ScenarioError};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(clap::Args)]
pub(crate) struct SimArgs {
    /// Built-in scenario: s-path, indoor-square, indoor-dark, outdoor-square [default: s-path, or
    /// the configuration's [source] scenario].
    #[arg(long, conflicts_with = "trajectory")]
    scenario: Option<String>,
    /// A trajectory CSV instead: t_s,x_m,y_m,z_m[,roll_rad,pitch_rad,yaw_rad] in the camera base frame.
    #[arg(long, value_name = "FILE.csv")]
    trajectory: Option<PathBuf>,
    /// Replay a recording (`ptzloc run --record DIR`) through the pipeline --config describes, on
    /// its own times and poses, instead of simulating: prints a summary and, with --out, writes
    /// estimates.jsonl (what `ptzloc run` with [source] kind = "files" logs for it).
    #[arg(long, value_name = "DIR", conflicts_with_all = ["scenario", "trajectory", "ptz"])]
    replay: Option<PathBuf>,
    /// The detector that drives the loop (the CNN has the traditional one in shadow) [default:
    /// cnn, or the configuration's [detect] detector].
    #[arg(long, value_enum)]
    detector: Option<DetectorArg>,
    #[command(flatten)]
    cnn: CnnArgs,
    /// The configuration `ptzloc run` reads: the same pipeline is built from it ([detect],
    /// [controller], [marker], [zoom], [filter], the camera link), [source] kind = "sim" sets
    /// the scenario, seed, rate and size; the sections a simulation does not use are named. Given
    /// more than once, each later file's keys replace the earlier ones' (as `run`).
    #[arg(long, value_name = "FILE.toml")]
    config: Vec<PathBuf>,
    /// The filter that feeds outputs (the report always shows every chain) [default: apf, or the
    /// configuration's [filter] kind].
    #[arg(long, value_enum)]
    filter: Option<FilterArg>,
    /// Camera frame rate [default: 12.5, or the configuration's [source] fps].
    #[arg(long)]
    fps: Option<f64>,
    /// Seed of every random choice in the run (scene, noise, wobble, filters) [default: 1, or the
    /// configuration's [source] seed].
    #[arg(long)]
    seed: Option<u64>,
    /// Frames delivered by the camera (simulated time = N/fps); default: the whole path.
    #[arg(long)]
    frames: Option<u64>,
    /// Print the report as one JSON document.
    #[arg(long)]
    json: bool,
    /// Write frames.csv, estimates.jsonl, report.json/.txt and PNG plots here.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Also write every processed frame as JPEG under DIR/frames (needs --out).
    #[arg(long, requires = "out")]
    save_frames: bool,
    /// With --save-frames: draw on each frame the ROIs looked at (yellow), the detected ellipse
    /// (magenta) and the true ring (cyan).
    #[arg(long, requires = "save_frames")]
    overlay: bool,
    /// Drive the virtual head over a real protocol: the emulator runs on loopback inside the run.
    #[arg(long, value_enum, value_name = "PROTOCOL")]
    ptz: Option<ProtocolArg>,
    /// In-process only: pace the virtual head's transactions this far apart (seconds), e.g. 0.13 to
    /// compare with `--ptz panasonic` at the same timing.
    #[arg(long, value_name = "S", conflicts_with = "ptz")]
    ptz_min_interval: Option<f64>,
    /// Make the camera answer nothing from START to END seconds of simulated time (fault run).
    #[arg(long, value_name = "START,END", value_parser = parse_outage)]
    ptz_outage: Option<(f64, f64)>,
    /// Give the simulator a camera that is not the configured one, drawn from SEED as real ones
    /// differ: HFOV per state ±4 %, zoom positions off the even spread, k1 ±0.1, principal point
    /// ±20 px, mount roll/pitch ±1°, pan zero ±2°, video latency 60–200 ms. The pipeline keeps
    /// the configuration: the report says which camera was true and what the difference cost
    /// (over `[sim.camera_truth]`, which fixes such a camera in the configuration).
    #[arg(long, value_name = "SEED")]
    camera_error: Option<u64>,
    /// With --camera-error or [sim.camera_truth]: configure the pipeline with the true camera
    /// (what a perfect calibration and survey give), for the side-by-side figure.
    #[arg(long, conflicts_with = "camera_calibrated")]
    camera_known: bool,
    /// As --camera-known but the mount left as configured (a perfect calibration before the
    /// site survey): the run to survey from.
    #[arg(long)]
    camera_calibrated: bool,
    /// No progress on stderr.
    #[arg(long, short)]
    quiet: bool,
}

pub(crate) fn sim(a: SimArgs) -> ExitCode {
    use ptzloc::sim::configured;
    let configured = !a.config.is_empty();
    let (mut cfg, applied) = match configured {
        true => match ptzloc::config::load_layered(&a.config) {
            Ok(c) => {
                let mut written = Vec::new();
                for p in &a.config {
                    let text = std::fs::read_to_string(p).unwrap_or_default();
                    written.extend(configured::written_keys(&text));
                }
                written.sort();
                written.dedup();
                let applied = configured::from_config(&c, &written);
                (c, applied)
            }
            Err(e) => return fail(EXIT_CONFIG, e),
        },
        false => (
            ptzloc::config::Config::default(),
            configured::FromConfig::default(),
        ),
    };
    if let Some(dir) = &a.replay {
        return replay(&a, dir, &cfg);
    }
    if !a.quiet {
        for u in &applied.unused {
            eprintln!("ptzloc sim: not used by the simulator: {u}");
        }
    }
    let seed = a.seed.or(applied.seed).unwrap_or(1);
    let scenario_name = a
        .scenario
        .clone()
        .or(applied.scenario.clone())
        .unwrap_or_else(|| "s-path".into());
    // The command line's scenario or trajectory, else the file's trajectory, else a scenario.
    let trajectory = match (&a.trajectory, &a.scenario) {
        (Some(p), _) => Some(p.clone()),
        (None, Some(_)) => None,
        (None, None) => applied.trajectory.clone(),
    };
    let scenario = match &trajectory {
        Some(p) => Scenario::from_csv(p),
        None => Scenario::builtin(&scenario_name, seed),
    };
    let scenario = match scenario {
        Ok(s) => s,
        Err(e @ ScenarioError::Io { .. }) => return fail(EXIT_NOINPUT, e),
        Err(e @ ScenarioError::UnknownScenario(_)) => return fail(EXIT_USAGE, e),
        Err(e) => return fail(EXIT_DATAERR, e),
    };
    cfg.detect.cnn = a.cnn.over(cfg.detect.cnn.clone());
    if let Some(mi) = a.ptz_min_interval {
        if !(mi.is_finite() && (0.0..=2.0).contains(&mi)) {
            return fail(
                EXIT_USAGE,
                format!("--ptz-min-interval {mi}: allowed 0 to 2 seconds"),
            );
        }
    }
    // The command line, else the configuration, else the simulator's own defaults (the CNN
    // drives; the eccentricity-aware APF feeds the outputs).
    let detector = match (a.detector, configured) {
        (Some(d), _) => d.kind(),
        (None, true) => cfg.detect.detector,
        (None, false) => DetectorKind::Cnn,
    };
    let output_filter = match (a.filter, configured) {
        (Some(f), _) => f.filter(),
        (None, true) => cfg.filter.kind,
        (None, false) => RangeFilter::ApfEccentric,
    };
    let camera_truth = match (a.camera_error, &cfg.sim_camera_truth) {
        (Some(seed), _) => Some(ptzloc::sim::truth::CameraTruth::draw(&cfg, seed)),
        (None, Some(spec)) => Some(ptzloc::sim::truth::CameraTruth::from_spec(&cfg, spec)),
        (None, None) => None,
    };
    if a.camera_known || a.camera_calibrated {
        match &camera_truth {
            Some(t) if a.camera_known => t.apply_to(&mut cfg),
            Some(t) => t.apply_calibration_to(&mut cfg),
            None => {
                return fail(
                    EXIT_USAGE,
                    "--camera-known and --camera-calibrated need --camera-error SEED or a [sim.camera_truth] table",
                )
            }
        }
    }
    let defaults = SimOptions::default();
    let (width, height) = applied.size.unwrap_or((defaults.width, defaults.height));
    let opts = SimOptions {
        fps: a.fps.or(applied.fps).unwrap_or(defaults.fps),
        seed,
        frames: a.frames,
        detector,
        output_filter,
        width,
        height,
        keep_frames: a.save_frames,
        overlay: a.overlay,
        ptz_protocol: a.ptz.map(ProtocolArg::protocol).or(applied.ptz_protocol),
        ptz: ptzloc::ptz::virtual_ptz::VirtualPtzParams {
            min_interval_s: a.ptz_min_interval.unwrap_or(0.0),
            ..Default::default()
        },
        ptz_outage_s: a.ptz_outage.or(applied.ptz_outage_s),
        marker_hidden_s: applied.marker_hidden_s,
        camera_truth,
        config: cfg,
        ..defaults
    };
    let quiet = a.quiet;
    let mut last_pct = u64::MAX;
    let run = runner::run(&scenario, &opts, |done, total| {
        let pct = done * 100 / total;
        if !quiet && pct / 10 != last_pct / 10 {
            last_pct = pct;
            eprint!(
                "\rsimulating {}: {done}/{total} frames ({pct} %)",
                scenario.name
            );
            if done == total {
                eprintln!();
            }
        }
    });
    let run = match run {
        Ok(r) => r,
        Err(e @ SimError::Option { .. }) => return fail(EXIT_USAGE, e),
        Err(e @ SimError::Detect(ptzloc::detect::DetectError::Model { .. })) => {
            return fail(EXIT_NOINPUT, e)
        }
        Err(e) => return fail(EXIT_FAILURE, e),
    };
    let report = Report::from_run(&run);
    if let Some(dir) = &a.out {
        match ptzloc::sim::out::write_all(dir, &run, &report) {
            Ok(files) => {
                if !quiet {
                    eprintln!("wrote {} files under {}", files.len(), dir.display());
                }
            }
            Err(e) => return fail(EXIT_CANTCREAT, e),
        }
    }
    let text = if a.json {
        serde_json::to_string_pretty(&report).unwrap_or_default() + "\n"
    } else {
        report.to_text()
    };
    super::print(&text)
}

/// `--replay DIR`: the recording through the configured pipeline.
fn replay(a: &SimArgs, dir: &std::path::Path, cfg: &ptzloc::config::Config) -> ExitCode {
    use ptzloc::config::SourceConfig;
    let fps = match (a.fps, &cfg.source) {
        (Some(f), _) => f,
        (None, SourceConfig::Files { fps, .. }) => *fps,
        (None, _) => SimOptions::default().fps,
    };
    let quiet = a.quiet;
    let r = ptzloc::sim::replay::replay(dir, cfg, fps, |done, total| {
        if !quiet && (done % 50 == 0 || done == total) {
            eprint!("\rreplaying {}: {done}/{total} frames", dir.display());
            if done == total {
                eprintln!();
            }
        }
    });
    let r = match r {
        Ok(r) => r,
        Err(e @ ptzloc::sim::replay::ReplayError::Pipeline(_)) => return fail(EXIT_CONFIG, e),
        Err(e) => return fail(EXIT_NOINPUT, e),
    };
    if let Some(out) = &a.out {
        let path = out.join("estimates.jsonl");
        let written = std::fs::create_dir_all(out)
            .map_err(|e| format!("{}: {e}", out.display()))
            .and_then(|_| {
                ptzloc::sim::out::write_records(&path, &r.records).map_err(|e| e.to_string())
            });
        if let Err(e) = written {
            return fail(EXIT_CANTCREAT, e);
        }
    }
    let summary = serde_json::json!({
        "replay": dir.display().to_string(),
        "pipeline": r.pipeline,
        "frames": r.frames,
        "frames_without_pose": r.without_pose,
        "frames_unreadable": r.unreadable,
        "estimates": r.records.len(),
    });
    let text = if a.json {
        serde_json::to_string_pretty(&summary).unwrap_or_default() + "\n"
    } else {
        format!(
            "replayed {}: {} frames ({} without a pose, {} unreadable), {} estimates\n",
            dir.display(),
            r.frames,
            r.without_pose,
            r.unreadable,
            r.records.len()
        )
    };
    super::print(&text)
}
