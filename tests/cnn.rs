//! The CNN detector's plumbing: tract loads a network exported by our training code and
//! computes what onnxruntime computes; the resize matches the training contract; bad model files
//! give errors naming the path. (`tiny.onnx` is a barely trained network of our architecture: these
//! tests check the machinery, not detection quality.)

mod util;
use ptzloc::detect::cnn::{CnnDetector, CnnParams, Layout, LedColour};
use ptzloc::detect::{DetectError, Detector};
use std::path::{Path, PathBuf};

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/cnn")
}

fn tiny(refine: bool) -> CnnDetector {
    CnnDetector::new(CnnParams {
        model: Some(fixtures().join("tiny.onnx")),
        refine,
        ..CnnParams::default()
    })
    .expect("tiny.onnx loads")
}

fn cases() -> Vec<serde_json::Value> {
    let text = std::fs::read_to_string(fixtures().join("cases.json")).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["cases"].as_array().unwrap().clone()
}

#[test]
fn tract_matches_onnxruntime_on_the_same_input() {
    let det = tiny(false);
    assert_eq!(det.input_side(), 64);
    for c in cases() {
        let input = image::open(fixtures().join(c["input"].as_str().unwrap()))
            .unwrap()
            .to_rgb8();
        let ours = det.raw_output(&input).unwrap();
        let theirs: Vec<f64> = c["onnxruntime_output"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        for (k, (a, b)) in ours.iter().zip(&theirs).enumerate() {
            // float32 with different kernel orders: 1e-4 relative to the value's scale.
            assert!(
                (a - b).abs() <= 1e-4 * (1.0 + b.abs()),
                "{} column {k}: tract {a} vs onnxruntime {b}",
                c["input"]
            );
        }
    }
}

#[test]
fn every_convolution_runs_channel_last_and_computes_what_tracts_own_plan_does() {
    // The detector rewrites its convolutions channel-last (the fast layout for tract's depthwise
    // convolutions here); tract's own plan must give the same numbers, for our tiny network and
    // the shipped one alike. The counts fail the test if any convolution is left NCHW.
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/ellipse_cnn.onnx");
    for (model, convolutions) in [(fixtures().join("tiny.onnx"), 18), (shipped, 18)] {
        let params = CnnParams {
            model: Some(model.clone()),
            refine: false,
            ..CnnParams::default()
        };
        let fast = CnnDetector::new(params.clone()).unwrap();
        let plain = CnnDetector::with_layout(params, Layout::TractDefault).unwrap();
        let (r, d) = (fast.rewrite(), plain.rewrite());
        assert_eq!(
            (r.convolutions, r.channel_last),
            (convolutions, convolutions),
            "{}",
            model.display()
        );
        assert_eq!(d.convolutions, convolutions);
        if cfg!(target_arch = "x86_64") {
            // tract has no channel-inner depthwise kernel here, so its own plan stays NCHW.
            assert_eq!(d.channel_last, 0);
        }
        for c in cases() {
            let roi = image::open(fixtures().join(c["roi"].as_str().unwrap()))
                .unwrap()
                .to_rgb8();
            let (a, b) = (
                fast.raw_output(&roi).unwrap(),
                plain.raw_output(&roi).unwrap(),
            );
            for (k, (x, y)) in a.iter().zip(&b).enumerate() {
                // The same float32 sums in another order: 1e-5 relative to the value's scale.
                assert!(
                    (x - y).abs() <= 1e-5 * (1.0 + y.abs()),
                    "{} on {} column {k}: channel-last {x} vs tract's own plan {y}",
                    model.display(),
                    c["roi"]
                );
            }
        }
    }
}

#[test]
fn resize_matches_the_training_resize() {
    // PIL's BILINEAR downscale (the training contract) against ours: same taps, same rounding.
    for c in cases() {
        let roi = image::open(fixtures().join(c["roi"].as_str().unwrap()))
            .unwrap()
            .to_rgb8();
        let pil = image::open(fixtures().join(c["input"].as_str().unwrap()))
            .unwrap()
            .to_rgb8();
        let ours = ptzloc::detect::resize::resize_bilinear_aa(&roi, pil.width(), pil.height());
        let diffs: Vec<i32> = ours
            .as_raw()
            .iter()
            .zip(pil.as_raw())
            .map(|(a, b)| (*a as i32 - *b as i32).abs())
            .collect();
        let mean = diffs.iter().sum::<i32>() as f64 / diffs.len() as f64;
        let max = *diffs.iter().max().unwrap();
        assert!(max == 0, "{}: mean {mean} max {max}", c["roi"]);
    }
}

#[test]
fn detections_map_back_to_roi_pixels() {
    let mut det = tiny(false);
    let c = &cases()[0];
    let roi = image::open(fixtures().join(c["roi"].as_str().unwrap()))
        .unwrap()
        .to_rgb8();
    let raw = det.raw_output(&roi).unwrap();
    let side = roi.width() as f64;
    // With a threshold of 0 every ROI gives an answer; its numbers are the raw output scaled.
    let mut det0 = CnnDetector::new(CnnParams {
        model: Some(fixtures().join("tiny.onnx")),
        refine: false,
        presence_threshold: 0.0,
        ..CnnParams::default()
    })
    .unwrap();
    let d = det0.detect(&roi).expect("threshold 0 always answers");
    assert!(
        (d.ellipse.u - raw[1] * side).abs() < 1e-6 && (d.ellipse.v - raw[2] * side).abs() < 1e-6
    );
    assert!((d.score - 1.0 / (1.0 + (-raw[0]).exp())).abs() < 1e-9);
    assert!(d.ellipse.a >= d.ellipse.b);
    let _ = det.detect(&roi);
}

#[test]
fn red_and_blue_leds_are_swapped_into_green() {
    let green = tiny(false);
    let red = CnnDetector::new(CnnParams {
        model: Some(fixtures().join("tiny.onnx")),
        led_colour: LedColour::Red,
        ..CnnParams::default()
    })
    .unwrap();
    let mut img = image::RgbImage::new(64, 64);
    for (i, p) in img.pixels_mut().enumerate() {
        *p = image::Rgb([(i % 251) as u8, (i % 97) as u8, (i % 13) as u8]);
    }
    let mut swapped = img.clone();
    for p in swapped.pixels_mut() {
        p.0.swap(0, 1);
    }
    let a = green.input_tensor(&swapped);
    let b = red.input_tensor(&img);
    let flat = |t: &tract_onnx::prelude::Tensor| {
        t.to_plain_array_view::<f32>()
            .unwrap()
            .iter()
            .copied()
            .collect::<Vec<f32>>()
    };
    assert_eq!(flat(&a), flat(&b));
}

#[test]
fn missing_and_corrupt_models_name_the_path() {
    let dir = util::TempDir::new("cnn-bad-model");
    let missing = dir.path().join("nope.onnx");
    let corrupt = dir.file("corrupt.onnx", "definitely not protobuf");
    for p in [&missing, &corrupt] {
        let r = CnnDetector::new(CnnParams {
            model: Some(p.clone()),
            ..CnnParams::default()
        });
        match r {
            Err(e @ DetectError::Model { .. }) => {
                assert!(e.to_string().contains(p.to_str().unwrap()), "{e}")
            }
            Err(e) => panic!("wrong error {e}"),
            Ok(_) => panic!("{} loaded", p.display()),
        }
    }
    let o = util::ptzloc(&[
        "detect",
        "--detector",
        "cnn",
        "--model",
        corrupt.to_str().unwrap(),
        "x.png",
    ]);
    assert_eq!(o.status.code(), Some(66));
    assert!(
        util::stderr(&o).contains("corrupt.onnx"),
        "{}",
        util::stderr(&o)
    );
}
