//! The command line: help on every command, bad input gives a clear error and a documented exit
//! code.

mod util;
use util::*;

#[test]
fn help_on_every_command() {
    let commands: [&[&str]; 16] = [
        &[],
        &["sim"],
        &["detect"],
        &["synth"],
        &["bench"],
        &["emulate-camera"],
        &["ptz"],
        &["ptz", "query"],
        &["ptz", "move"],
        &["ptz", "zoom"],
        &["ptz", "stop"],
        &["run"],
        &["check-config"],
        &["capture-check"],
        &["survey"],
        &["calibrate"],
    ];
    for command in commands {
        let args: Vec<&str> = command.iter().copied().chain(["--help"]).collect();
        let args = args.as_slice();
        let o = ptzloc(args);
        assert!(o.status.success(), "{args:?}: {}", stderr(&o));
        assert!(stdout(&o).contains("Usage"), "{args:?}");
    }
}

#[test]
fn unknown_scenario_is_a_usage_error() {
    let o = ptzloc(&["sim", "--scenario", "moon-base", "-q"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(e.contains("moon-base") && e.contains("s-path"), "{e}");
}

#[test]
fn missing_trajectory_file_exits_66() {
    let o = ptzloc(&["sim", "--trajectory", "/nonexistent/path.csv", "-q"]);
    assert_eq!(o.status.code(), Some(66));
    assert!(stderr(&o).contains("/nonexistent/path.csv"));
}

#[test]
fn bad_trajectory_files_name_file_line_and_field() {
    let dir = TempDir::new("cli-bad-csv");
    let cases = [
        ("empty.csv", "", "empty"),
        (
            "field.csv",
            "t_s,x_m,y_m,z_m\n0,9,0,3\n0.5,9,oops,3\n",
            ":3: field 'y_m'",
        ),
        (
            "nan.csv",
            "t_s,x_m,y_m,z_m\n0,9,0,3\n0.5,9,inf,3\n",
            "finite",
        ),
        ("header.csv", "time,x,y,z\n0,9,0,3\n", "header"),
        ("order.csv", "t_s,x_m,y_m,z_m\n0,9,0,3\n0,9,0,3\n", "t_s"),
    ];
    for (name, body, needle) in cases {
        let p = dir.file(name, body);
        let o = ptzloc(&["sim", "--trajectory", p.to_str().unwrap(), "-q"]);
        assert_eq!(o.status.code(), Some(65), "{name}: {}", stderr(&o));
        let e = stderr(&o);
        assert!(e.contains(name) && e.contains(needle), "{name}: {e}");
    }
}

#[test]
fn non_positive_fps_is_rejected() {
    let o = ptzloc(&["sim", "--fps", "0", "--frames", "3", "-q"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("fps"), "{}", stderr(&o));
}

#[test]
fn detect_reports_each_file_and_fails_at_the_end_for_bad_ones() {
    let dir = TempDir::new("cli-detect");
    let blank = dir.path().join("blank.png");
    image::RgbImage::from_pixel(320, 240, image::Rgb([30, 30, 30]))
        .save(&blank)
        .unwrap();
    let junk = dir.file("junk.png", "this is not a PNG");
    let missing = dir.path().join("missing.jpg");
    let o = ptzloc(&[
        "detect",
        "--json",
        junk.to_str().unwrap(),
        blank.to_str().unwrap(),
        missing.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    let lines: Vec<serde_json::Value> = stdout(&o)
        .lines()
        .map(|l| serde_json::from_str(l).expect("one JSON object per line"))
        .collect();
    assert_eq!(lines.len(), 3);
    assert!(
        lines[0]["error"].is_string() && lines[0]["file"].as_str().unwrap().ends_with("junk.png")
    );
    assert_eq!(lines[1]["present"], false);
    assert!(lines[2]["error"].is_string());
    assert!(stderr(&o).contains("2 of 3"));
}

#[test]
fn bad_configuration_exits_78_naming_file_line_and_key() {
    let dir = TempDir::new("cli-bad-config");
    let cases = [
        (
            "unknown.toml",
            "[controller]\nzoom_rule = 3\n",
            "unknown.toml:2:1",
            "zoom_rule",
        ),
        (
            "type.toml",
            "[detect.traditional]\ngreen_min = \"high\"\n",
            "type.toml:2:",
            "invalid type",
        ),
        (
            "range.toml",
            "[controller]\ngain_divisor = 0.5\n",
            "range.toml",
            "gain_divisor",
        ),
    ];
    for (name, body, place, needle) in cases {
        let p = dir.file(name, body);
        let o = ptzloc(&[
            "sim",
            "--config",
            p.to_str().unwrap(),
            "--frames",
            "2",
            "-q",
        ]);
        assert_eq!(o.status.code(), Some(78), "{name}: {}", stderr(&o));
        let e = stderr(&o);
        assert!(e.contains(place) && e.contains(needle), "{name}: {e}");
    }
    let o = ptzloc(&[
        "sim",
        "--config",
        "/nonexistent/site.toml",
        "--frames",
        "2",
        "-q",
    ]);
    assert_eq!(o.status.code(), Some(78));
    assert!(stderr(&o).contains("/nonexistent/site.toml"));
}

/// `ptzloc emulate-camera`, killed on drop; its URL is the first line it prints.
struct Emulated(std::process::Child, String);

impl Emulated {
    fn start(protocol: &str) -> Self {
        use std::io::BufRead;
        let mut child = ptzloc_command()
            .args(["emulate-camera", "--protocol", protocol])
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::null())
            .spawn()
            .expect("start the emulator");
        let mut line = String::new();
        std::io::BufReader::new(child.stdout.take().unwrap())
            .read_line(&mut line)
            .unwrap();
        Emulated(child, line.trim().to_string())
    }
}

impl Drop for Emulated {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[test]
fn ptz_tool_waits_clamps_aloud_and_prints_no_negative_zero() {
    let emu = Emulated::start("panasonic");
    let url = emu.1.as_str();
    // A fresh head stands at zero: "0.00", not "-0.00".
    let o = ptzloc(&["ptz", "--camera", url, "query"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stdout(&o).starts_with("pan 0.00° tilt 0.00°"),
        "{}",
        stdout(&o)
    );
    // 200° is beyond the AW-HE40's ±175°: said, clamped, and --wait prints where the head got to.
    let o = ptzloc(&["ptz", "--camera", url, "move", "200", "10", "--wait"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("pan 200.00° is beyond"),
        "{}",
        stderr(&o)
    );
    let reached = stdout(&o);
    let pan: f64 = reached
        .split("pan ")
        .nth(1)
        .and_then(|r| r.split('°').next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no pan in {reached:?}"));
    assert!((pan - 175.0).abs() <= 0.2, "{reached}");
    assert!(
        reached.contains("tilt 10.0") || reached.contains("tilt 9.9"),
        "{reached}"
    );
    let o = ptzloc(&["ptz", "--camera", url, "zoom", "3", "--wait"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("(state 3)"), "{}", stdout(&o));
    // A wait that cannot be met in time fails, naming the last pose.
    let o = ptzloc(&[
        "ptz",
        "--camera",
        url,
        "move",
        "-170",
        "0",
        "--wait",
        "--wait-timeout",
        "0.3",
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("did not get there"), "{}", stderr(&o));
    // --units: the zoom table's states and the camera's units come from a configuration.
    let dir = TempDir::new("cli-ptz-units");
    let units = dir.file(
        "units.toml",
        "[zoom]\nhfov_deg = [50, 30, 10]\n[camera]\nzoom_positions = [1365, 2000, 4095]\n",
    );
    let u = units.to_str().unwrap();
    let o = ptzloc(&["ptz", "--camera", url, "--units", u, "zoom", "3"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("allowed 0..=2"), "{}", stderr(&o));
    let o = ptzloc(&["ptz", "--camera", url, "--units", u, "zoom", "2", "--wait"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let bad = dir.file("bad.toml", "[camera.protocol]\npan_counts_grow = \"up\"\n");
    let o = ptzloc(&[
        "ptz",
        "--camera",
        url,
        "--units",
        bad.to_str().unwrap(),
        "query",
    ]);
    assert_eq!(o.status.code(), Some(78), "{}", stderr(&o));
    assert!(stderr(&o).contains("pan_counts_grow"), "{}", stderr(&o));
}

#[test]
fn ptz_tool_bounds_its_numbers() {
    for (args, needle) in [
        (&["--timeout", "1e30", "query"][..], "--timeout"),
        (&["--timeout", "nan", "query"], "--timeout"),
        (
            &["--zoom-states", "18446744073709551615", "query"],
            "--zoom-states",
        ),
        (&["--zoom-states", "100000000", "query"], "--zoom-states"),
    ] {
        let mut all = vec!["ptz", "--camera", "panasonic://127.0.0.1:9"];
        all.extend_from_slice(args);
        let o = ptzloc(&all);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        let e = stderr(&o);
        assert!(e.contains(needle) && e.len() < 300, "{args:?}: {e}");
    }
}

/// A 448-px ROI with a green ring of radius 60 px (4 px thick) on a dark background.
fn ring_image(format: image::ImageFormat, path: &std::path::Path) {
    let img = image::RgbImage::from_fn(448, 448, |x, y| {
        let r = ((x as f64 - 224.0).powi(2) + (y as f64 - 200.0).powi(2)).sqrt();
        if (r - 60.0).abs() < 2.0 {
            image::Rgb([40, 210, 60])
        } else {
            image::Rgb([25, 25, 30])
        }
    });
    img.save_with_format(path, format).unwrap();
}

fn detect_json(args: &[&str]) -> Vec<serde_json::Value> {
    let mut all = vec!["detect", "--json"];
    all.extend_from_slice(args);
    let o = ptzloc(&all);
    stdout(&o)
        .lines()
        .map(|l| serde_json::from_str(l).expect("one JSON object per line"))
        .collect()
}

#[test]
fn detect_takes_a_configuration_and_a_threshold_and_reads_by_content() {
    let dir = TempDir::new("cli-detect-config");
    // A JPEG named .png is read as the JPEG it is.
    let ring = dir.path().join("ring-really-a-jpeg.png");
    ring_image(image::ImageFormat::Jpeg, &ring);
    let ring = ring.to_str().unwrap();
    let found = detect_json(&["--detector", "traditional", ring]);
    assert_eq!(found[0]["present"], true, "{found:?}");
    assert!(
        (found[0]["a"].as_f64().unwrap() - 60.0).abs() < 3.0,
        "{found:?}"
    );
    // The configuration's [detect] sections apply: a green threshold above the ring's G hides it.
    let strict = dir.file(
        "strict.toml",
        "[detect]\ndetector = \"traditional\"\n[detect.traditional]\ngreen_min = 250\n",
    );
    let found = detect_json(&["--config", strict.to_str().unwrap(), ring]);
    assert_eq!(found[0]["present"], false, "{found:?}");
    let bad = dir.file("bad.toml", "[detect]\ndetector = \"hough\"\n");
    let o = ptzloc(&["detect", "--config", bad.to_str().unwrap(), ring]);
    assert_eq!(o.status.code(), Some(78), "{}", stderr(&o));
    assert!(stderr(&o).contains("bad.toml:2:1"), "{}", stderr(&o));
    // The CNN's presence threshold: with both thresholds at 0 every image has a ring, by default a
    // blank one has none; the presence threshold alone at 0 still leaves an answer no LED pixels
    // confirm to the unconfirmed threshold (0.75), which the network's guess on a blank ROI misses.
    let blank = dir.path().join("blank.png");
    image::RgbImage::from_pixel(448, 448, image::Rgb([30, 30, 30]))
        .save(&blank)
        .unwrap();
    let blank = blank.to_str().unwrap();
    assert_eq!(detect_json(&[blank])[0]["present"], false);
    assert_eq!(
        detect_json(&["--threshold", "0", "--unconfirmed-threshold", "0", blank])[0]["present"],
        true
    );
    assert_eq!(
        detect_json(&["--threshold", "0", blank])[0]["present"],
        false
    );
    let o = ptzloc(&["detect", "--threshold", "1.5", blank]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    // A file that is not an image says so, from its bytes, whatever its name.
    let md = dir.file("notes.md", "# notes\nnot an image\n");
    let e = &detect_json(&[md.to_str().unwrap()])[0]["error"];
    assert!(e.as_str().unwrap().contains("not a PNG or JPEG"), "{e}");
}

/// A slow frame rate builds every filter (their cutoffs follow the rate below Nyquist): it used
/// to exit 1 with a Butterworth message that named no option.
#[test]
fn a_slow_frame_rate_runs() {
    let o = ptzloc(&["sim", "--fps", "0.5", "--frames", "4", "-q", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).expect("the report");
    assert!(v.is_object());
}

/// Runs `ptzloc ARGS` to its end; returns (exit code, stdout, peak resident set in MiB, from the
/// kernel's accounting of the child: `wait4`'s `ru_maxrss`).
// The child is reaped by wait4 (for its rusage), not by Child::wait.
#[allow(clippy::zombie_processes)]
fn peak_rss_of(args: &[&str]) -> (Option<i32>, String, f64) {
    let child = ptzloc_command()
        .args(args)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let pid = child.id() as libc::pid_t;
    let mut out = String::new();
    std::io::Read::read_to_string(&mut child.stdout.unwrap(), &mut out).unwrap();
    let mut status = 0;
    // SAFETY: an all-zero rusage is a valid value; wait4 fills it for our own child.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    let r = unsafe { libc::wait4(pid, &mut status, 0, &mut usage) };
    assert_eq!(r, pid);
    let code = libc::WIFEXITED(status).then(|| libc::WEXITSTATUS(status));
    (code, out, usage.ru_maxrss as f64 / 1024.0)
}

/// Issue 24 item 16: a decompression bomb, a real PNG of 12000 × 12000 pixels (a few hundred KB
/// of deflated zeros), is refused from its header: `detect`'s peak RSS stays within 32 MiB of
/// the same command on a 320 × 240 image (it was 1.16 GB).
#[test]
fn a_decompression_bomb_costs_no_memory() {
    let dir = TempDir::new("cli-bomb");
    let bomb = dir.path().join("bomb.png");
    {
        let f = std::io::BufWriter::new(std::fs::File::create(&bomb).unwrap());
        let enc = image::codecs::png::PngEncoder::new_with_quality(
            f,
            image::codecs::png::CompressionType::Fast,
            image::codecs::png::FilterType::NoFilter,
        );
        let zeros = vec![0u8; 12_000 * 12_000];
        image::ImageEncoder::write_image(enc, &zeros, 12_000, 12_000, image::ExtendedColorType::L8)
            .unwrap();
    }
    let small = dir.path().join("small.png");
    image::RgbImage::from_pixel(320, 240, image::Rgb([30, 30, 30]))
        .save(&small)
        .unwrap();
    let kb = std::fs::metadata(&bomb).unwrap().len() / 1024;
    let (code_small, _, rss_small) = peak_rss_of(&["detect", small.to_str().unwrap()]);
    let (code, out, rss_bomb) = peak_rss_of(&["detect", bomb.to_str().unwrap()]);
    println!(
        "detect on a 12000 × 12000 PNG of {kb} KB: exit {code:?}, peak RSS {rss_bomb:.0} MiB \
         (a 320 × 240 PNG: {rss_small:.0} MiB)"
    );
    assert_eq!(code_small, Some(0));
    assert_eq!(code, Some(1), "{out}");
    assert!(out.contains("12000 × 12000"), "{out}");
    assert!(
        rss_bomb - rss_small < 32.0,
        "peak RSS {rss_bomb:.0} MiB against {rss_small:.0} MiB"
    );
}

/// `ptzloc survey` on a log of exact observations: a camera 1.5 m up at (2, −3), its pan zero at
/// heading 30°, its pan axis rolled 0.6° and pitched −0.4°, seen through five points around it
/// (12–20 m, low and high): the [site] keys come back within 1 mm and 0.001°. Bad input exits 65
/// naming the line, a missing log 66.
#[test]
fn survey_solves_the_site_from_a_log_and_names_bad_input() {
    use ptzloc::geometry::{az_el_to_direction, direction_to_az_el, norm, sub};
    let dir = TempDir::new("cli-survey");
    let camera = [2.0, -3.0, -1.5];
    let heading = 30f64.to_radians();
    let mount = ptzloc::lens::Mount {
        roll_rad: 0.6f64.to_radians(),
        pitch_rad: -0.4f64.to_radians(),
        yaw_rad: 0.0,
    };
    let (s, c) = heading.sin_cos();
    let mut points = String::from("name,n_m,e_m,d_m,t_from_s,t_to_s\n");
    let mut log = String::new();
    for (k, (az, el, rho)) in [
        (-2.4f64, 0.1f64, 14.0),
        (-1.2, 0.7, 18.0),
        (0.1, 0.05, 12.0),
        (1.3, 0.6, 20.0),
        (2.5, 0.12, 16.0),
    ]
    .iter()
    .enumerate()
    {
        // The ring in the level base frame, then north-east-down.
        let d_head = az_el_to_direction(*az, *el);
        let b = mount.head_to_level(d_head);
        let p = [
            camera[0] + rho * (c * b[0] + s * b[1]),
            camera[1] + rho * (s * b[0] - c * b[1]),
            camera[2] - rho * b[2],
        ];
        points.push_str(&format!(
            "p{k},{},{},{},{},{}\n",
            p[0],
            p[1],
            p[2],
            10.0 * k as f64,
            10.0 * k as f64 + 2.0
        ));
        // The log was made with a level mount configured: it holds the head's own direction.
        let (laz, lel) = direction_to_az_el(d_head);
        for j in 0..5 {
            let t = 10.0 * k as f64 + 0.5 * j as f64;
            log.push_str(&format!(
                "{{\"t_mono_s\":{t},\"t_utc\":\"2026-01-01T00:00:00Z\",\"time_usec\":0,\"frame_index\":{j},\"lock\":\"locked\",\
                 \"x_m\":0,\"y_m\":0,\"z_m\":0,\"covariance_m2\":[[0,0,0],[0,0,0],[0,0,0]],\
                 \"local\":{{\"frame\":\"local_ned\",\"n_m\":0,\"e_m\":0,\"d_m\":0,\"covariance_m2\":[[0,0,0],[0,0,0],[0,0,0]]}},\
                 \"rho_m\":{rho},\"rho_var_m2\":0.01,\"azimuth_rad\":{laz},\"elevation_rad\":{lel},\"pan_rad\":0,\"tilt_rad\":0,\
                 \"zoom_state\":0,\"hfov_rad\":0.9,\"score\":1,\"reset_counter\":0,\"quality\":90}}\n"
            ));
        }
    }
    let pts = dir.file("points.csv", &points);
    let lg = dir.file("log.jsonl", &log);
    let out = dir.path().join("site.toml");
    let o = ptzloc(&[
        "survey",
        "--points",
        pts.to_str().unwrap(),
        "--log",
        lg.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    let got: Vec<f64> = v["camera_ned_m"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    assert!(norm(sub([got[0], got[1], got[2]], camera)) < 1e-3, "{v}");
    for (key, want) in [
        ("heading_deg", 30.0),
        ("mount_roll_deg", 0.6),
        ("mount_pitch_deg", -0.4),
    ] {
        assert!((v[key].as_f64().unwrap() - want).abs() < 1e-3, "{key}: {v}");
    }
    // The fragment is configuration `run` accepts.
    let fragment = std::fs::read_to_string(&out).unwrap();
    let cfg = ptzloc::config::parse(&fragment, &out).unwrap();
    assert!((cfg.site.heading_rad.to_degrees() - 30.0).abs() < 1e-3);
    let bad = dir.file(
        "bad.csv",
        "name,n_m,e_m,d_m,t_from_s,t_to_s\np0,1,2,x,0,1\n",
    );
    let o = ptzloc(&[
        "survey",
        "--points",
        bad.to_str().unwrap(),
        "--log",
        lg.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(65), "{}", stderr(&o));
    assert!(stderr(&o).contains("line 2"), "{}", stderr(&o));
    let o = ptzloc(&[
        "survey",
        "--points",
        pts.to_str().unwrap(),
        "--log",
        "/nonexistent.jsonl",
    ]);
    assert_eq!(o.status.code(), Some(66), "{}", stderr(&o));
}

#[test]
fn check_config_lays_a_calibration_fragment_over_the_base() {
    let dir = TempDir::new("cli-layers");
    let base = dir.file(
        "base.toml",
        "[camera]\nvideo_latency_s = 0.05\n[filter]\nparticles = 300\n",
    );
    let cal = dir.file(
        "cal.toml",
        "[camera]\nvideo_latency_s = 0.12\n[lens]\nk1 = -0.04\n",
    );
    let (b, c) = (base.to_str().unwrap(), cal.to_str().unwrap());
    let o = ptzloc(&["check-config", b, c, "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(
        stdout(&o)
            .split_once('\n')
            .map(|(_, json)| json)
            .unwrap_or(""),
    )
    .unwrap();
    // Within 1e-12 of what each file says: the fragment's latency, the base's particles.
    assert!((v["camera"]["video_latency_s"].as_f64().unwrap() - 0.12).abs() < 1e-12);
    assert_eq!(v["filter"]["particles"].as_u64(), Some(300));
    assert!(
        (v["lens"]["k1"][0].as_f64().unwrap() + 0.04).abs() < 1e-12,
        "{}",
        v["lens"]
    );
    // The other order: the base's latency wins.
    let o = ptzloc(&["check-config", c, b, "--json"]);
    assert!(
        stdout(&o).contains("\"video_latency_s\": 0.05"),
        "{}",
        stdout(&o)
    );
    // A bad value in the fragment exits 78 naming the fragment.
    let bad = dir.file("bad.toml", "[lens]\nk1 = 3\n");
    let o = ptzloc(&["check-config", b, bad.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(78));
    assert!(stderr(&o).contains("bad.toml:2"), "{}", stderr(&o));
}

#[test]
fn calibrate_refuses_a_camera_that_does_not_go_with_the_source() {
    let dir = TempDir::new("cli-calibrate-camera");
    // The defaults read a capture device: an emulated camera does not go with it.
    let base = dir.file("base.toml", "# the defaults\n");
    let o = ptzloc(&[
        "calibrate",
        "--config",
        base.to_str().unwrap(),
        "--camera",
        "emulated:panasonic",
        "--home",
        "0,7",
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("--camera emulated:panasonic"),
        "{}",
        stderr(&o)
    );
    // A replay drives no camera at all.
    let rec = dir.file(
        "replay.toml",
        "[source]\nkind = \"files\"\npath = \"rec\"\n",
    );
    let o = ptzloc(&[
        "calibrate",
        "--config",
        rec.to_str().unwrap(),
        "--home",
        "0,7",
    ]);
    assert_ne!(o.status.code(), Some(0), "{}", stderr(&o));
}
