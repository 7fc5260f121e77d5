//! Golden test: our Butterworth designs and steady-state-started filtering against scipy
//! (`tests/fixtures/butterworth/make_fixtures.py` wrote `cases.json`).

use ptzloc::estimate::butterworth::{Butterworth, LowPass};
use serde::Deserialize;

#[derive(Deserialize)]
struct Case {
    order: usize,
    cutoff_hz: f64,
    sample_rate_hz: f64,
    b: Vec<f64>,
    a: Vec<f64>,
    filtered: Option<Vec<f64>>,
}

#[derive(Deserialize)]
struct Fixture {
    signal: Vec<f64>,
    cases: Vec<Case>,
}

/// Coefficients agree to 1e-10 relative, or 1e-12 absolute where they are tiny (the b of a
/// 4th-order 0.6 Hz filter at 60 Hz is about 1e-6).
const COEFF_REL: f64 = 1e-10;
const COEFF_ABS: f64 = 1e-12;
/// Filtered outputs agree to 1e-9 (the signal is O(1–10)).
const SIGNAL_ABS: f64 = 1e-9;

fn load() -> Fixture {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/butterworth/cases.json"
    );
    let text = std::fs::read_to_string(path).expect("read cases.json");
    serde_json::from_str(&text).expect("parse cases.json")
}

fn close(ours: f64, theirs: f64) -> bool {
    let d = (ours - theirs).abs();
    d <= COEFF_ABS || d <= COEFF_REL * theirs.abs()
}

#[test]
fn coefficients_match_scipy_butter() {
    let fx = load();
    assert!(fx.cases.len() >= 28, "fixture has {} cases", fx.cases.len());
    for c in &fx.cases {
        let d = Butterworth::lowpass(c.order, c.cutoff_hz, c.sample_rate_hz).unwrap();
        let tag = format!(
            "order {} {} Hz at {} Hz",
            c.order, c.cutoff_hz, c.sample_rate_hz
        );
        assert_eq!(d.b().len(), c.b.len(), "{tag}: b length");
        assert_eq!(d.a().len(), c.a.len(), "{tag}: a length");
        for (i, (&ours, &theirs)) in d.b().iter().zip(&c.b).enumerate() {
            assert!(
                close(ours, theirs),
                "{tag}: b[{i}] {ours:e} vs scipy {theirs:e}"
            );
        }
        for (i, (&ours, &theirs)) in d.a().iter().zip(&c.a).enumerate() {
            assert!(
                close(ours, theirs),
                "{tag}: a[{i}] {ours:e} vs scipy {theirs:e}"
            );
        }
    }
}

#[test]
fn steady_state_start_matches_scipy_lfilter() {
    let fx = load();
    let mut checked = 0;
    for c in fx.cases.iter().filter(|c| c.filtered.is_some()) {
        let want = c.filtered.as_ref().unwrap();
        let mut f = LowPass::new(c.order, c.cutoff_hz, c.sample_rate_hz).unwrap();
        let dt = 1.0 / c.sample_rate_hz;
        for (k, (&x, &y)) in fx.signal.iter().zip(want).enumerate() {
            let ours = f.step(x, dt);
            assert!(
                (ours - y).abs() < SIGNAL_ABS,
                "order {} {} Hz at {} Hz, sample {k}: {ours} vs scipy {y}",
                c.order,
                c.cutoff_hz,
                c.sample_rate_hz
            );
        }
        checked += 1;
    }
    assert!(checked >= 4, "only {checked} filtered cases");
}
