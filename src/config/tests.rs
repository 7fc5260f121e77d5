//! The configuration loader: defaults, errors that place the key, what is refused.
use super::*;

#[test]
fn empty_file_gives_the_defaults() {
    let c = parse("", Path::new("x.toml")).unwrap();
    assert_eq!(c, Config::default());
    assert_eq!(c.detect.detector, DetectorKind::Cnn);
    assert_eq!(c.zoom, ZoomTable::paper());
    assert_eq!(c.controller, ControllerParams::default());
    assert_eq!(c.detect.traditional, TraditionalParams::default());
}

#[test]
fn the_printed_default_is_the_default() {
    // Every key of the commented default is the value used when the key is absent.
    let printed = parse(DEFAULT_CONFIG, Path::new("/x/default.toml")).unwrap();
    let empty = parse("", Path::new("/x/empty.toml")).unwrap();
    assert_eq!(printed, empty);
}

#[test]
fn unknown_key_is_named_with_line_and_column() {
    let text = "[controller]\nroi_px = 448\nzoom_rule = 3\n";
    let e = parse(text, Path::new("site.toml")).unwrap_err().to_string();
    assert!(e.starts_with("site.toml:3:1"), "{e}");
    assert!(e.contains("zoom_rule"), "{e}");
    let e = parse("[output.udpp]\ntarget = \"a:1\"\n", Path::new("s.toml"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("udpp"), "{e}");
}

#[test]
fn dotted_and_inline_keys_are_placed() {
    let at = |text: &str| {
        let e = parse(text, Path::new("d.toml")).unwrap_err().to_string();
        e.split(": ").next().unwrap().to_string()
    };
    assert_eq!(at("# x\nfilter.particles = 3\n"), "d.toml:2:1");
    assert_eq!(at("[detect]\n\ncnn.presence_threshold = 7\n"), "d.toml:3:1");
    assert_eq!(
        at("\nfilter = { kind = \"apf\", particles = 3 }\n"),
        "d.toml:2:26"
    );
}

#[test]
fn a_real_camera_with_the_simulated_source_is_refused() {
    let e = parse(
        "[source]\nkind = \"sim\"\n[camera]\nurl = \"panasonic://10.0.0.9\"\n",
        Path::new("c.toml"),
    )
    .unwrap_err()
    .to_string();
    assert!(e.starts_with("c.toml:4:1: [camera] url"), "{e}");
    for ok in ["sim", "emulated:panasonic"] {
        let text = format!("[source]\nkind = \"sim\"\n[camera]\nurl = \"{ok}\"\n");
        assert!(parse(&text, Path::new("c.toml")).is_ok(), "{ok}");
    }
}

#[test]
fn errors_echo_a_bounded_value() {
    let long = "x".repeat(100_000);
    let e = parse(
        &format!("[filter]\nkind = \"{long}\"\n"),
        Path::new("l.toml"),
    )
    .unwrap_err()
    .to_string();
    assert!(e.len() < 400, "{} bytes", e.len());
    assert!(
        e.contains("more characters") && e.contains("l.toml:2:1"),
        "{e}"
    );
    let e = parse(
        &format!("[filter]\nparticles = \"{long}\"\n"),
        Path::new("l.toml"),
    )
    .unwrap_err()
    .to_string();
    assert!(e.len() < 600, "{} bytes", e.len());
}

#[test]
fn load_refuses_what_is_not_a_small_utf8_file() {
    let dir = std::env::temp_dir().join(format!("ptzloc-load-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // A device that never ends, and a folder: refused at once, nothing read.
    for p in [Path::new("/dev/zero"), dir.as_path()] {
        let e = load(p).unwrap_err().to_string();
        assert!(e.contains("not a regular file"), "{e}");
    }
    let big = dir.join("big.toml");
    std::fs::write(&big, vec![b'#'; (MAX_CONFIG_BYTES + 1) as usize]).unwrap();
    assert!(load(&big).unwrap_err().to_string().contains("at most"));
    let bad = dir.join("bad.toml");
    std::fs::write(&bad, b"[filter]\nparticles = 100\nkind = \"a\xffpf\"\n").unwrap();
    let e = load(&bad).unwrap_err().to_string();
    assert!(e.contains("bad.toml:3:10") && e.contains("UTF-8"), "{e}");
    #[cfg(unix)]
    {
        // A FIFO nobody writes would block a read for ever.
        let fifo = dir.join("fifo.toml");
        let ok = std::process::Command::new("mkfifo").arg(&fifo).status();
        if ok.map(|s| s.success()).unwrap_or(false) {
            let e = load(&fifo).unwrap_err().to_string();
            assert!(e.contains("not a regular file"), "{e}");
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn wrong_type_and_out_of_range_are_named() {
    let e = parse(
        "[detect.traditional]\ngreen_min = \"high\"\n",
        Path::new("a.toml"),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("a.toml:2:") && e.contains("invalid type"), "{e}");
    let e = parse(
        "# site\n[controller]\n\n  dead_band_deg = 45.0\n",
        Path::new("a.toml"),
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.starts_with("a.toml:4:3: [controller] dead_band_deg = 45"),
        "{e}"
    );
    assert!(e.contains("0 to 20"), "{e}");
    let e = parse(
        "[detect.traditional]\nmin_axis_ratio = 2.0\n",
        Path::new("a.toml"),
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("a.toml:2:1") && e.contains("min_axis_ratio"),
        "{e}"
    );
    let e = parse(
        "[detect.cnn]\npresence_threshold = 1.5\n",
        Path::new("a.toml"),
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("a.toml:2:1: [detect.cnn] presence_threshold = 1.5") && e.contains("below 1"),
        "{e}"
    );
    let e = parse("[marker]\ndiameter_m = -0.3\n", Path::new("a.toml"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("a.toml:2:1: [marker] diameter_m = -0.3"), "{e}");
    let e = parse("[source]\nkind = \"webcam\"\n", Path::new("a.toml"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("kind = webcam") && e.contains("v4l2"), "{e}");
    let e = parse("[output.udp]\ntarget = \"nowhere\"\n", Path::new("a.toml"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("[output.udp] target = nowhere"), "{e}");
}

/// A recording made on the simulator replays with the file it was made with: a replay drives
/// no camera, so `url = "sim"` is no error there; a live capture device still needs a camera.
#[test]
fn a_replay_accepts_the_simulators_camera_and_a_capture_device_does_not() {
    for url in ["sim", "emulated:panasonic"] {
        let text =
            format!("[source]\nkind = \"files\"\npath = \"rec\"\n[camera]\nurl = \"{url}\"\n");
        let c = parse(&text, Path::new("r.toml")).expect("a replay needs no camera");
        assert_eq!(c.camera.url, url);
        let live = text.replace("kind = \"files\"\npath = \"rec\"", "kind = \"v4l2\"");
        let e = parse(&live, Path::new("r.toml")).unwrap_err().to_string();
        assert!(
            e.contains("[camera] url") && e.contains("kind = \"sim\""),
            "{e}"
        );
    }
}

#[test]
fn keys_of_another_source_kind_are_refused() {
    let e = parse(
        "[source]\nkind = \"sim\"\ndevice = \"/dev/video0\"\n",
        Path::new("a.toml"),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("a.toml:3:1") && e.contains("device"), "{e}");
    assert!(e.contains("v4l2"), "{e}");
}

#[test]
fn the_live_simulator_flies_a_trajectory_file_named_relative_to_the_config() {
    let c = parse(
        "[source]\nkind = \"sim\"\ntrajectory = \"ring.csv\"\n",
        Path::new("/etc/ptzloc/a.toml"),
    )
    .unwrap();
    match &c.source {
        SourceConfig::Sim { trajectory, .. } => {
            assert_eq!(
                trajectory.as_deref(),
                Some(Path::new("/etc/ptzloc/ring.csv"))
            )
        }
        other => panic!("{other:?}"),
    }
    // Printed back, it reads the same.
    let back = parse(&print::to_input_toml(&c).unwrap(), Path::new("/x/b.toml")).unwrap();
    assert_eq!(back.source, c.source);
    for (text, key) in [
        (
            "[source]\nkind = \"sim\"\ntrajectory = \"a.csv\"\nscenario = \"s-path\"\n",
            "trajectory",
        ),
        (
            "[source]\nkind = \"files\"\npath = \"r\"\ntrajectory = \"a.csv\"\n",
            "trajectory",
        ),
    ] {
        let e = parse(text, Path::new("a.toml")).unwrap_err().to_string();
        assert!(e.contains(key), "{e}");
    }
}

#[test]
fn paths_are_relative_to_the_file() {
    let c = parse(
        "[detect.cnn]\nmodel = \"m.onnx\"\n[output.log]\ndir = \"logs\"\n[source]\nkind = \"files\"\npath = \"rec\"\n",
        Path::new("/etc/ptzloc/site.toml"),
    )
    .unwrap();
    assert_eq!(
        c.detect.cnn.model.unwrap(),
        PathBuf::from("/etc/ptzloc/m.onnx")
    );
    assert_eq!(c.output.log.unwrap().dir, PathBuf::from("/etc/ptzloc/logs"));
    match c.source {
        SourceConfig::Files { path, .. } => assert_eq!(path, PathBuf::from("/etc/ptzloc/rec")),
        other => panic!("{other:?}"),
    }
}

#[test]
fn degrees_become_radians_and_zoom_table_is_checked() {
    let c = parse(
        "[site]\nheading_deg = 90\n[zoom]\nhfov_deg = [60, 30, 10]\n",
        Path::new("a.toml"),
    )
    .unwrap();
    assert!((c.site.heading_rad - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
    assert_eq!(c.zoom.hfov_rad.len(), 3);
    assert!((c.zoom.hfov_rad[1] - 30f64.to_radians()).abs() < 1e-12);
    let e = parse("[zoom]\nhfov_deg = [30, 40]\n", Path::new("a.toml"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("hfov_deg") && e.contains("narrower"), "{e}");
}

#[test]
fn shipped_sample_configs_parse() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("board");
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let p = entry.unwrap().path();
        if p.extension().is_some_and(|e| e == "toml") {
            load(&p).unwrap_or_else(|e| panic!("{e}"));
            n += 1;
        }
    }
    assert!(n >= 2, "sample configurations under {}: {n}", dir.display());
}

#[test]
fn the_camera_set_up_takes_words_and_positions_and_names_a_bad_one() {
    use crate::ptz::setup::{CameraSetup, WhiteBalance};
    let c = parse("", Path::new("x.toml")).unwrap();
    assert_eq!(c.camera.setup, CameraSetup::default());
    let c = parse(
        "[camera.setup]\nfocus = 0.5\niris = \"off\"\nwhite_balance = \"indoor\"\n",
        Path::new("x.toml"),
    )
    .unwrap();
    assert_eq!(c.camera.setup.focus, Some(0.5));
    assert_eq!(c.camera.setup.iris, None);
    assert_eq!(c.camera.setup.white_balance, Some(WhiteBalance::Indoor));
    let c = parse("[camera.setup]\nfocus = \"off\"\n", Path::new("x.toml")).unwrap();
    assert_eq!(
        c.camera.setup.steps().len(),
        3,
        "iris and white balance only"
    );
    for (text, key) in [
        ("[camera.setup]\niris = 2\n", "iris"),
        ("[camera.setup]\niris = -0.1\n", "iris"),
        ("[camera.setup]\nfocus = \"near\"\n", "focus"),
        ("[camera.setup]\nfocus = true\n", "focus"),
        (
            "[camera.setup]\nwhite_balance = \"daylight\"\n",
            "white_balance",
        ),
        (
            "[camera.setup]\nvisca_focus_far = 70000\n",
            "visca_focus_far",
        ),
    ] {
        let e = parse(text, Path::new("x.toml")).unwrap_err();
        match &e {
            ConfigError::Invalid { detail, .. } => {
                assert_eq!(
                    (detail.section.as_str(), detail.key.as_str()),
                    ("camera.setup", key)
                )
            }
            other => panic!("{text}: {other}"),
        }
    }
    let e = parse("[camera.setup]\nexposure = 1\n", Path::new("x.toml")).unwrap_err();
    assert!(e.to_string().contains("exposure"), "{e}");
}

#[test]
fn zoom_positions_are_checked_against_the_protocol_and_the_zoom_table() {
    let ok = "[camera]\nurl = \"panasonic://10.0.0.2\"\nzoom_positions = [1365, 1600, 1900, 2200, 2600, 3000, 3500, 4095]\n[source]\nkind = \"v4l2\"\n";
    let c = parse(ok, Path::new("x.toml")).unwrap();
    assert_eq!(c.camera.zoom_positions.as_ref().unwrap()[1], 1600);
    assert_eq!(
        parse("", Path::new("x.toml"))
            .unwrap()
            .camera
            .zoom_positions,
        None
    );
    for (positions, why) in [
        ("[1365, 1600, 1900]", "3 positions for 8 states"),
        (
            "[1365, 1600, 1600, 2200, 2600, 3000, 3500, 4095]",
            "not increasing",
        ),
        (
            "[0, 1600, 1900, 2200, 2600, 3000, 3500, 4095]",
            "below 555h",
        ),
        (
            "[1365, 1600, 1900, 2200, 2600, 3000, 3500, 5000]",
            "above FFFh",
        ),
    ] {
        let text = format!(
            "[camera]\nurl = \"panasonic://10.0.0.2\"\nzoom_positions = {positions}\n[source]\nkind = \"v4l2\"\n"
        );
        match parse(&text, Path::new("x.toml")).unwrap_err() {
            ConfigError::Invalid { detail, .. } => {
                assert_eq!(
                    (detail.section.as_str(), detail.key.as_str()),
                    ("camera", "zoom_positions"),
                    "{why}"
                )
            }
            other => panic!("{why}: {other}"),
        }
    }
    // VISCA's range is 0–4000h.
    let visca = "[camera]\nurl = \"visca-udp://10.0.0.3\"\nzoom_positions = [0, 2000, 4000, 6000, 8000, 10000, 13000, 16384]\n[source]\nkind = \"v4l2\"\n";
    assert!(parse(visca, Path::new("x.toml")).is_ok());
}

#[test]
fn lens_and_mount_keys_are_read_and_a_bad_calibration_is_named() {
    let c = parse(
        "[lens]\nprincipal_offset_px = [12, -7.5]\nk1 = [-0.1, -0.08, -0.05, -0.02, 0, 0, 0, 0.01]\n\
         [site]\nmount_roll_deg = 0.5\nmount_pitch_deg = -1\nring_to_vehicle_m = [0, 0, -0.12]\n",
        Path::new("cal.toml"),
    )
    .unwrap();
    assert_eq!(c.lens.offset_px, vec![[12.0, -7.5]]);
    assert_eq!(c.lens.k1.len(), 8);
    assert!((c.lens.at(0.5).k1 + 0.09).abs() < 1e-12);
    assert!((c.site.mount.pitch_rad + 1f64.to_radians()).abs() < 1e-12);
    assert_eq!(c.site.ring_to_vehicle_m, [0.0, 0.0, -0.12]);
    // The printed form reads back the same.
    let printed = super::print::to_input_toml(&c).unwrap();
    let back = parse(&printed, Path::new("cal.toml")).unwrap();
    assert_eq!(back.lens, c.lens);
    assert!((back.site.mount.roll_rad - c.site.mount.roll_rad).abs() < 1e-12);
    for (text, key) in [
        ("[zoom]\nhfov_deg = [54, nan, 30]\n", "hfov_deg"),
        ("[zoom]\nhfov_deg = [54, 30, 45]\n", "hfov_deg"),
        ("[lens]\nk1 = [0.1, 0.1]\n", "k1"),
        ("[lens]\nk1 = nan\n", "k1"),
        ("[lens]\nk1 = -1\n", "k1"),
        (
            "[lens]\nprincipal_offset_px = [600, 0]\n",
            "principal_offset_px",
        ),
        (
            "[lens]\nprincipal_offset_px = [[1, 2], [3]]\n",
            "principal_offset_px",
        ),
        ("[site]\nmount_pitch_deg = 20\n", "mount_pitch_deg"),
        (
            "[site]\nring_to_vehicle_m = [0, 0, inf]\n",
            "ring_to_vehicle_m",
        ),
        (
            "[camera]\nurl = \"panasonic://cam\"\nzoom_positions = [1365, 2000, 4095]\n",
            "zoom_positions",
        ),
    ] {
        let e = parse(text, Path::new("cal.toml")).unwrap_err().to_string();
        assert!(e.contains(key), "{text:?}: {e}");
    }
}

#[test]
fn the_protocol_units_and_the_limits_are_keys() {
    let text = "[camera]\nurl = \"visca-udp://cam\"\npan_limits_deg = [-90, 120]\n\
                [camera.protocol]\npan_counts_per_deg = 14.4\npan_counts = [-2448, 2448]\n\
                pan_centre = 0\npan_counts_grow = \"left\"\ntilt_speed_deg_s = [0.5, 1, 4, 16]\n";
    let c = parse(text, Path::new("p.toml")).unwrap();
    let k = c.camera.protocol.clone().unwrap();
    assert_eq!(k.pan.counts, Some([-2448, 2448]));
    assert_eq!(k.pan.grow_positive, Some(true));
    let mut s = crate::ptz::scale::ProtocolScale::visca_sony(8);
    k.apply(&mut s);
    assert_eq!(s.pan.to_counts(10f64.to_radians()), 144);
    assert_eq!(s.tilt_speed.max_level, 4);
    let (lo, hi) = c.camera.pan_limits_rad.unwrap();
    assert!((lo + 90f64.to_radians()).abs() < 1e-12 && (hi - 120f64.to_radians()).abs() < 1e-12);
    let back = parse(
        &super::print::to_input_toml(&c).unwrap(),
        Path::new("p.toml"),
    )
    .unwrap();
    assert_eq!(back.camera.protocol, c.camera.protocol);
    for (extra, key) in [
        ("[camera]\ntilt_limits_deg = [20, 10]\n", "tilt_limits_deg"),
        (
            "[camera.protocol]\npan_speed_deg_s = [1, 1]\n",
            "pan_speed_deg_s",
        ),
        (
            "[camera.protocol]\ntilt_counts_grow = \"left\"\n",
            "tilt_counts_grow",
        ),
        ("[camera.protocol]\npan_counts = [5, 1]\n", "pan_counts"),
        (
            "[camera.protocol]\npan_counts_per_deg = nan\n",
            "pan_counts_per_deg",
        ),
        (
            "[camera.protocol]\ntilt_speed_exponent = 9\n",
            "tilt_speed_exponent",
        ),
    ] {
        let e = parse(extra, Path::new("p.toml")).unwrap_err().to_string();
        assert!(e.contains(key), "{extra:?}: {e}");
    }
}

#[test]
fn layered_files_replace_key_by_key_and_a_bad_value_names_its_file() {
    let dir = std::env::temp_dir().join(format!("ptzloc-layers-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let w = |name: &str, text: &str| {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    };
    let base = w(
        "base.toml",
        "[camera]\nvideo_latency_s = 0.05\nurl = \"sim\"\n[source]\nkind = \"sim\"\n\
         [zoom]\nhfov_deg = [54, 30, 12]\n[filter]\nparticles = 300\n",
    );
    let cal = w(
        "cal.toml",
        "# ptzloc calibrate\n[zoom]\nhfov_deg = [55.1, 29.8, 12.2]\n[camera]\nvideo_latency_s = 0.12\n",
    );
    let c = load_layered(&[base.clone(), cal.clone()]).unwrap();
    // The fragment's keys replace the base's; the base's other keys in the same tables stay.
    assert!((c.camera.video_latency_s - 0.12).abs() < 1e-12);
    assert_eq!(c.camera.url, "sim");
    assert!((c.zoom.hfov_rad[1] - 29.8f64.to_radians()).abs() < 1e-12);
    assert_eq!(c.filter.particles, 300);
    // The simulator's drawn camera stays around the base's table.
    let base_hfov: Vec<f64> = [54.0f64, 30.0, 12.0]
        .iter()
        .map(|d| d.to_radians())
        .collect();
    assert_eq!(c.nominal_hfov_rad(), base_hfov.as_slice());
    // One file alone reads as `load` reads it.
    assert_eq!(
        load_layered(std::slice::from_ref(&base)).unwrap(),
        load(&base).unwrap()
    );
    // A bad value is placed in the file that writes it; an unknown key in its own file.
    let bad = w("bad.toml", "[camera]\n\nvideo_latency_s = 7\n");
    let e = load_layered(&[base.clone(), bad]).unwrap_err().to_string();
    assert!(
        e.contains("bad.toml:3:1") && e.contains("video_latency_s"),
        "{e}"
    );
    let typo = w("typo.toml", "[zoom]\nhfov_dg = [1]\n");
    let e = load_layered(&[base.clone(), typo]).unwrap_err().to_string();
    assert!(e.contains("typo.toml:2") && e.contains("hfov_dg"), "{e}");
    // A fragment whose table no longer fits the base (a wrong count of states) is named too.
    let short = w("short.toml", "[lens]\nk1 = [0, 0]\n");
    let e = load_layered(&[base, short]).unwrap_err().to_string();
    assert!(e.contains("short.toml:2") && e.contains("k1"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}
