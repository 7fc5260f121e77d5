//! Golden tests of the shipped CNN (models/ellipse_cnn.onnx, and the int8 file when shipped):
//! on committed 448-px ROIs (16 from `ptzloc synth --seed 4242`, 4 from simulator frames; see
//! tests/fixtures/golden/make_fixtures.py) tract must compute what onnxruntime computed when the
//! fixtures were made, and the detections must lie within the stated tolerances of the truth.

use ptzloc::detect::cnn::{CnnDetector, CnnParams};
use ptzloc::detect::Detector;
use std::path::{Path, PathBuf};

mod util;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn fixtures() -> PathBuf {
    root().join("tests/fixtures/golden")
}

struct Case {
    file: String,
    kind: String,
    truth: serde_json::Value,
    ort: serde_json::Value,
    image: ptzloc::types::RgbImage,
}

fn cases() -> (Vec<String>, Vec<Case>) {
    let text = std::fs::read_to_string(fixtures().join("cases.json")).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let models = v["models"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m.as_str().unwrap().to_string())
        .collect();
    let cases = v["cases"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| {
            let file = c["file"].as_str().unwrap().to_string();
            Case {
                image: image::open(fixtures().join(&file)).unwrap().to_rgb8(),
                file,
                kind: c["kind"].as_str().unwrap().to_string(),
                truth: c["truth"].clone(),
                ort: c["onnxruntime"].clone(),
            }
        })
        .collect();
    (models, cases)
}

fn detector(model: &Path, refine: bool) -> CnnDetector {
    CnnDetector::new(CnnParams {
        model: Some(model.to_path_buf()),
        refine,
        ..CnnParams::default()
    })
    .unwrap_or_else(|e| panic!("{}: {e}", model.display()))
}

fn f(v: &serde_json::Value, k: &str) -> f64 {
    v[k].as_f64().unwrap_or_else(|| panic!("{k} in {v}"))
}

/// The fixtures were made for the files now in models/ (a retrained model needs new fixtures).
#[test]
fn golden_fixtures_cover_the_shipped_models() {
    let (models, _) = cases();
    assert!(models.iter().any(|m| m == "ellipse_cnn.onnx"), "{models:?}");
    for m in &models {
        assert!(
            root().join("models").join(m).is_file(),
            "models/{m} missing"
        );
    }
}

/// tract resizes with `image`'s triangle filter, the fixtures with PIL's: the inputs differ by up
/// to 2/255 in a few pixels, so the outputs are compared in ROI pixels (0.75 px on centre and
/// axes, 2° on φ for clear ellipses) and on the decision (logits within 0.5, or both far from 0).
#[test]
fn tract_agrees_with_onnxruntime_on_the_golden_rois() {
    let (models, cases) = cases();
    for m in &models {
        let det = detector(&root().join("models").join(m), false);
        for c in &cases {
            let ours = det.raw_output(&c.image).unwrap();
            let theirs: Vec<f64> = c.ort[m]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap())
                .collect();
            let what = format!("{m} {}: tract {ours:?} onnxruntime {theirs:?}", c.file);
            assert!((ours[0] - theirs[0]).abs() < 0.5, "logit: {what}");
            if theirs[0] < 0.0 {
                continue;
            }
            for k in 1..5 {
                assert!(
                    (ours[k] - theirs[k]).abs() * 448.0 < 0.75,
                    "column {k}: {what}"
                );
            }
            let ecc = 1.0 - theirs[4].min(theirs[3]) / theirs[3].max(theirs[4]);
            if ecc > 0.2 {
                let d = (ours[5] - theirs[5]) * std::f64::consts::FRAC_PI_2;
                let d = (2.0 * d).sin().atan2((2.0 * d).cos()).abs() / 2.0;
                assert!(d.to_degrees() < 2.0, "phi: {what}");
            }
        }
    }
}

/// Detection quality on the golden ROIs, with the refinement and threshold as shipped. What the
/// shipped model does there (models/MODEL_CARD.md): all 8 synth rings found, 7 of them within
/// 0.06·a of the true centre; 4 of the 8 ring-free synth ROIs called present (the generator's
/// distractors); all 4 simulator rings found, within 0.15·a. Tolerances, in 448-px ROI pixels:
/// presence right on at least 11 of 16 synth ROIs and on every ring, at least 7 synth rings
/// within 0.1·a; every simulator ring found, centre within 0.2·a and a within 25 %. A wrong
/// resize, channel order or output mapping breaks these by far.
#[test]
fn the_shipped_model_finds_the_golden_rings() {
    let (_, cases) = cases();
    let mut det = detector(&root().join("models/ellipse_cnn.onnx"), true);
    let (mut right, mut synth, mut close) = (0, 0, 0);
    for c in &cases {
        let found = det.detect(&c.image);
        let present = c.truth["present"].as_bool().unwrap();
        if present {
            assert!(found.is_some(), "{}: ring not found", c.file);
        }
        let err = |d: &ptzloc::types::Detection| {
            (d.ellipse.u - f(&c.truth, "u")).hypot(d.ellipse.v - f(&c.truth, "v"))
        };
        if c.kind == "synth" {
            synth += 1;
            if found.is_some() == present {
                right += 1;
            }
            if let (Some(d), true) = (found, present) {
                if err(&d) <= 0.1 * f(&c.truth, "a") {
                    close += 1;
                }
            }
        } else {
            let d = found.unwrap();
            let a = f(&c.truth, "a");
            assert!(
                err(&d) < 0.2 * a,
                "{}: centre off by {:.1} px (a = {a:.1})",
                c.file,
                err(&d)
            );
            assert!(
                (d.ellipse.a - a).abs() < 0.25 * a,
                "{}: a = {:.2} px, truth {a:.2} px",
                c.file,
                d.ellipse.a
            );
        }
    }
    assert_eq!(synth, 16);
    assert!(
        right >= 11,
        "presence right on {right} of {synth} synth ROIs"
    );
    assert!(close >= 7, "{close} synth rings within 0.1·a of the truth");
}

/// A whole simulator frame through `ptzloc detect`, searched as the appliance searches: the S
/// path's first frame at seed 2 holds a flat far ring (2a ≈ 53 px, b ≈ 3 px at zoom 0) that the
/// network misses in every 448-px window; its assist's proposal leads it to a ROI where it finds
/// it. Tolerances: centre within 3 px of the rendered truth, a within 15 % of it.
#[test]
fn a_flat_far_ring_in_a_whole_frame_is_found_through_the_proposal() {
    let dir = util::TempDir::new("golden-frame");
    let out = dir.path().to_str().unwrap();
    let o = util::ptzloc(&[
        "sim",
        "--seed",
        "2",
        "--frames",
        "1",
        "--out",
        out,
        "--save-frames",
        "-q",
    ]);
    assert!(o.status.success(), "{}", util::stderr(&o));
    let csv = std::fs::read_to_string(dir.path().join("frames.csv")).unwrap();
    let mut lines = csv.lines();
    let names: Vec<&str> = lines.next().unwrap().split(',').collect();
    let row: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |n: &str| -> f64 {
        let i = names.iter().position(|&c| c == n).unwrap();
        row[i]
            .parse()
            .unwrap_or_else(|_| panic!("{n} = {:?}", row[i]))
    };
    let (u, v, a) = (col("true_u_px"), col("true_v_px"), col("true_d_px") / 2.0);
    let frame = dir.path().join("frames/000000.jpg");
    let o = util::ptzloc(&["detect", "--json", frame.to_str().unwrap()]);
    assert!(o.status.success(), "{}", util::stderr(&o));
    let d: serde_json::Value = serde_json::from_str(util::stdout(&o).trim()).unwrap();
    assert_eq!(d["present"], true, "{d}");
    // A whole frame is searched, and a search takes only what the LED pixels confirm.
    assert!(
        matches!(d["stage"].as_str(), Some("refined" | "assisted" | "beads")),
        "stage: {d}"
    );
    let (du, dv, da) = (f(&d, "u"), f(&d, "v"), f(&d, "a"));
    let dc = ((du - u).powi(2) + (dv - v).powi(2)).sqrt();
    assert!(
        dc < 3.0,
        "centre {dc:.2} px off: {d} vs truth ({u:.1}, {v:.1}, a {a:.1})"
    );
    assert!((da - a).abs() < 0.15 * a, "a {da:.2} px vs {a:.2}: {d}");
}
