//! The command line: help on every command, bad input gives a clear error and a documented exit
//! code.

mod util;
use util::*;

#[test]
fn help_on_every_command() {
    for args in [&["--help"][..], &["sim", "--help"], &["detect", "--help"]] {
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
