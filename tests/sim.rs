//! The simulator end to end: determinism for a seed, a short run that must localise, CSV
//! trajectories and the report's outputs.

mod util;
use ptzloc::sim::report::Report;
use ptzloc::sim::runner::{self, DetectorChoice, SimOptions};
use ptzloc::sim::scenario::Scenario;
use util::*;

fn run(name: &str, frames: u64, seed: u64, detector: DetectorChoice) -> Report {
    let s = Scenario::builtin(name, seed).unwrap();
    let o = SimOptions {
        frames: Some(frames),
        seed,
        detector,
        ..SimOptions::default()
    };
    Report::from_run(&runner::run(&s, &o, |_, _| {}).unwrap())
}

fn without_timing(mut r: Report) -> Report {
    r.timing = ptzloc::sim::report::TimingReport {
        pipeline_ms_mean: 0.0,
        pipeline_ms_p95: 0.0,
        pipeline_ms_max: 0.0,
        pipeline_fraction_of_period: 0.0,
        render_ms_mean: 0.0,
        ptz_io_ms_max: 0.0,
    };
    r
}

#[test]
fn a_run_is_deterministic_for_its_seed() {
    let a = without_timing(run("s-path", 40, 7, DetectorChoice::Cnn));
    let b = without_timing(run("s-path", 40, 7, DetectorChoice::Cnn));
    assert_eq!(a, b);
    // While it searches (15 windows, 123 ms modelled per frame at 80 ms per frame) every other
    // frame is dropped; the CNN misses the small zoom-0 ring for most of these 3.2 s.
    assert!(a.frames_processed > 20, "{a:?}");
}

/// 200 frames (16 s) of the S path with the traditional detector. The bound: at about 10 m the
/// controller holds the ring at 2a ≈ 112–261 px of the ROI, so a detector error of ~2 px in a is
/// 2–4 % of ρ, 0.2–0.4 m; 0.6 m on the median leaves room for the zoom-0 start while a wrong sign,
/// axis or unit in the geometry gives errors of metres.
#[test]
fn a_short_s_path_run_localises() {
    let r = run("s-path", 200, 1, DetectorChoice::Traditional);
    let row = |name: &str| r.rows.iter().find(|row| row.name == name).unwrap().clone();
    let apf = row("APF |φ|·ecc");
    assert!(apf.estimates > 100, "{r:?}");
    let med = apf.err3d_median_m.unwrap();
    assert!(med < 0.6, "3D median error {med} m");
    assert!(r.detection.rate.unwrap() > 0.6, "{:?}", r.detection);
    assert!(r.lock.time_tracking_fraction > 0.7, "{:?}", r.lock);
}

/// The same 200 frames with the shipped CNN driving (the default) and the traditional detector in
/// shadow on the same ROIs. Measured: the CNN finds 99.5 % of the frames with the ring in view
/// (the traditional detector 86 % driving), its ellipse refined in 101, from the assist in 70, its
/// own in 28 (the zoom-0 start), APF 3D median 0.27 m. Bounds: at least 95 % found, no false
/// detection, the refinement and the assist both used and the CNN alone in under a quarter of the
/// detections, and the APF's 3D median under the same 0.6 m as the baseline's.
#[test]
fn a_short_s_path_run_with_the_cnn_localises() {
    let r = run("s-path", 200, 1, DetectorChoice::Cnn);
    let row = |name: &str| r.rows.iter().find(|row| row.name == name).unwrap().clone();
    let apf = row("APF |φ|·ecc");
    let med = apf.err3d_median_m.unwrap();
    assert!(med < 0.6, "3D median error {med} m");
    let d = &r.detection;
    assert!(d.rate.unwrap() >= 0.95, "{d:?}");
    assert_eq!(d.false_detections, 0, "{d:?}");
    let st = d.stages.as_ref().expect("the CNN reports its stages");
    assert_eq!(
        st.refined + st.assisted + st.cnn_only + st.beads,
        d.frames_detected
    );
    assert!(st.refined > 0 && st.assisted > 0, "{st:?}");
    assert!(4 * st.cnn_only < d.frames_detected, "{st:?}");
}

#[test]
fn csv_trajectory_runs_and_json_has_the_documented_keys() {
    let dir = TempDir::new("sim-csv");
    let mut csv = String::from("t_s,x_m,y_m,z_m\n");
    for i in 0..=40 {
        let t = i as f64 * 0.25;
        csv.push_str(&format!(
            "{t},{},{},{}\n",
            9.0,
            -1.0 + 0.1 * t,
            3.0 + 0.05 * t
        ));
    }
    let p = dir.file("path.csv", &csv);
    let out = dir.path().join("out");
    let o = ptzloc(&[
        "sim",
        "--trajectory",
        p.to_str().unwrap(),
        "--frames",
        "25",
        "--json",
        "-q",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).expect("one JSON document");
    for key in [
        "scenario",
        "seed",
        "fps",
        "detector",
        "output_filter",
        "frames_delivered",
        "frames_processed",
        "simulated_s",
        "detection",
        "shadow_detection",
        "lock",
        "rows",
        "timing",
    ] {
        assert!(v.get(key).is_some(), "missing key {key}");
    }
    assert_eq!(v["frames_delivered"], 25);
    let rows = v["rows"].as_array().unwrap();
    assert_eq!(
        rows.len(),
        9,
        "the report rows of runner::report_rows, the traditional and the unrefined chain"
    );
    for key in [
        "name",
        "estimates",
        "rho_median_m",
        "rho_rmse_m",
        "err3d_median_m",
        "err3d_rmse_m",
    ] {
        assert!(rows[0].get(key).is_some(), "rows[] lacks {key}");
    }
    for f in [
        "frames.csv",
        "estimates.jsonl",
        "report.json",
        "report.txt",
        "path.png",
        "range.png",
        "error.png",
    ] {
        let meta = std::fs::metadata(out.join(f)).unwrap_or_else(|_| panic!("{f} missing"));
        assert!(meta.len() > 0, "{f} is empty");
    }
    let csv_lines = std::fs::read_to_string(out.join("frames.csv"))
        .unwrap()
        .lines()
        .count();
    assert_eq!(csv_lines, 26, "header + one row per delivered frame");
    // estimates.jsonl carries the service's record, the trajectory log's schema.
    let text = std::fs::read_to_string(out.join("estimates.jsonl")).unwrap();
    let recs: Vec<ptzloc::output::Record> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}")))
        .collect();
    assert!(recs.len() >= 20, "{} estimates of 25 frames", recs.len());
    for r in &recs {
        assert_eq!(r.base_frame, ptzloc::output::CAMERA_BASE);
        assert!(r.lock == "locked" || r.lock == "searching", "{}", r.lock);
        let d = ((r.x_m.powi(2) + r.y_m.powi(2) + r.z_m.powi(2)).sqrt() - r.rho_m).abs();
        assert!(d < 1e-6 * r.rho_m, "position is rho along the ray: {d}");
    }
}

/// `[camera] video_latency_s` is what the pipeline takes off a frame's arrival to find the pose it
/// was exposed at. Configured as the simulator's true 60 ms, the pose is the exposure's; configured
/// 300 ms off, the rays lag the turning head and the 3D error grows (measured on these 200 frames:
/// median 0.21 m matched against 1.03 m 300 ms off; bound: at least twice, and 0.1 m, worse).
#[test]
fn a_wrong_video_latency_costs_accuracy() {
    let s = Scenario::builtin("s-path", 1).unwrap();
    let median = |latency: f64| {
        let mut o = SimOptions {
            frames: Some(200),
            seed: 1,
            detector: DetectorChoice::Traditional,
            ..SimOptions::default()
        };
        o.config.camera.video_latency_s = latency;
        let r = Report::from_run(&runner::run(&s, &o, |_, _| {}).unwrap());
        let apf = r.rows.iter().find(|row| row.name == "APF |φ|·ecc").unwrap();
        apf.err3d_median_m.unwrap()
    };
    let truth = SimOptions::default().video_latency_s;
    let (matched, off) = (median(truth), median(truth + 0.3));
    eprintln!("3D median: {matched:.3} m matched, {off:.3} m with 300 ms too much");
    assert!(
        off > 2.0 * matched && off > matched + 0.1,
        "{matched} vs {off}"
    );
}

/// `--camera-error`: the simulator's camera differs from the configured one as a real one does
/// (drawn from seed 1: HFOV 0.4–3.6 % off per state, principal point (8, 5) px, k1 −0.035, mount
/// within 0.3°, pan zero 0.9°, video latency 155 ms). With the configuration's default camera the
/// error grows; configured with the true camera (`--camera-known`) it is back near a perfect
/// camera's. Measured on these 200 frames: 3D median 0.375 m with the default camera configured,
/// 0.210 m with the true one; bounds: uncalibrated at least 0.1 m and 1.5× worse, known under the
/// short run's 0.6 m bound.
#[test]
fn a_camera_that_is_not_the_configured_one_costs_accuracy_until_configured() {
    use ptzloc::sim::truth::CameraTruth;
    let s = Scenario::builtin("s-path", 1).unwrap();
    let base = SimOptions {
        frames: Some(200),
        seed: 1,
        detector: DetectorChoice::Traditional,
        ..SimOptions::default()
    };
    let truth = CameraTruth::draw(&base.config, 1);
    let median = |known: bool| {
        let mut o = base.clone();
        o.camera_truth = Some(truth.clone());
        if known {
            truth.apply_to(&mut o.config);
        }
        let r = Report::from_run(&runner::run(&s, &o, |_, _| {}).unwrap());
        assert!(
            r.camera_lines
                .iter()
                .any(|l| l.contains("--camera-error 1")),
            "{:?}",
            r.camera_lines
        );
        let apf = r.rows.iter().find(|row| row.name == "APF |φ|·ecc").unwrap();
        apf.err3d_median_m.unwrap()
    };
    let (default, known) = (median(false), median(true));
    eprintln!("3D median: {default:.3} m with the default camera configured, {known:.3} m with the true one");
    assert!(known < 0.6, "{known}");
    assert!(
        default > 1.5 * known && default > known + 0.1,
        "{default} vs {known}"
    );
}
