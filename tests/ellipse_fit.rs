//! Golden tests of the Halíř–Flusser fit against OpenCV's `cv2.fitEllipseDirect`
//! (fixtures from tests/fixtures/ellipse_fit/make_fixtures.py), plus property tests.

use ptzloc::detect::ellipse_fit::{conic_to_ellipse, fit_ellipse_direct, residual_px};
use ptzloc::types::{fold_half_pi, Ellipse};
use serde::Deserialize;

#[derive(Deserialize)]
struct Fixture {
    cases: Vec<Case>,
}

#[derive(Deserialize)]
struct Case {
    name: String,
    truth: Ellipse,
    noise_px: f64,
    points: Vec<[f64; 2]>,
    opencv_direct: Ellipse,
    opencv_direct_deterministic: bool,
}

fn load() -> Fixture {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/ellipse_fit/cases.json"
    );
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("reading {path}: {e}"));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("parsing {path}: {e}"))
}

/// Orientation difference modulo π.
fn dphi(a: f64, b: f64) -> f64 {
    fold_half_pi(a - b).abs()
}

/// φ is only compared when the ellipse is clearly not a circle: DESIGN.md's rule
/// (a − b)/a ≥ 0.05; below that the orientation is ill-conditioned and carries no information.
fn phi_meaningful(e: &Ellipse) -> bool {
    (e.a - e.b) / e.a >= 0.05
}

#[test]
fn matches_opencv_fit_ellipse_direct() {
    let fx = load();
    assert!(
        fx.cases.len() >= 25,
        "expected ~30 cases, got {}",
        fx.cases.len()
    );
    let mut compared_phi = 0;
    let (mut worst_px, mut worst_phi) = (0.0f64, 0.0f64);
    for c in &fx.cases {
        assert!(
            c.opencv_direct_deterministic,
            "{}: OpenCV's answer depended on its RNG",
            c.name
        );
        let ours = fit_ellipse_direct(&c.points)
            .unwrap_or_else(|| panic!("{}: our fit returned None", c.name));
        let cv = &c.opencv_direct;
        // OpenCV rounds its answer to f32 (≈1.2e-4 px at u ≈ 1900), hence 1e-3 px scaled by size.
        let tol = 1e-3 * (1.0 + cv.a / 100.0);
        worst_px = worst_px.max(
            [ours.u - cv.u, ours.v - cv.v, ours.a - cv.a, ours.b - cv.b]
                .iter()
                .fold(0.0f64, |m, d| m.max(d.abs())),
        );
        for (what, o, r) in [
            ("u", ours.u, cv.u),
            ("v", ours.v, cv.v),
            ("a", ours.a, cv.a),
            ("b", ours.b, cv.b),
        ] {
            assert!(
                (o - r).abs() <= tol,
                "{}: {what} ours {o} vs OpenCV {r} (tolerance {tol})",
                c.name
            );
        }
        if phi_meaningful(cv) {
            compared_phi += 1;
            let d = dphi(ours.phi, cv.phi);
            worst_phi = worst_phi.max(d);
            assert!(
                d <= 1e-4,
                "{}: phi ours {} vs OpenCV {} (|Δ| = {d} > 1e-4 rad)",
                c.name,
                ours.phi,
                cv.phi
            );
        }
        assert!(ours.phi > -std::f64::consts::FRAC_PI_2 && ours.phi <= std::f64::consts::FRAC_PI_2);
        assert!(ours.a >= ours.b);
    }
    eprintln!("worst |ours − OpenCV|: {worst_px:.2e} px, φ {worst_phi:.2e} rad");
    assert!(compared_phi >= 20, "only {compared_phi} cases compared φ");
}

#[test]
fn noise_free_fixtures_recover_truth() {
    // The fixtures round points to f32, which at u ≈ 1900 px moves them by up to 6e-5 px.
    for c in load().cases.iter().filter(|c| c.noise_px == 0.0) {
        let e = fit_ellipse_direct(&c.points).unwrap();
        let t = &c.truth;
        let tol = 1e-3 * (1.0 + t.a / 100.0);
        assert!(
            (e.u - t.u).abs() < tol && (e.v - t.v).abs() < tol,
            "{}",
            c.name
        );
        assert!(
            (e.a - t.a).abs() < tol && (e.b - t.b).abs() < tol,
            "{}",
            c.name
        );
        if phi_meaningful(t) {
            assert!(
                dphi(e.phi, t.phi) < 1e-4,
                "{}: {} vs {}",
                c.name,
                e.phi,
                t.phi
            );
        }
        assert!(residual_px(&e, &c.points) < 1e-3, "{}", c.name);
    }
}

fn exact_points(e: &Ellipse, n: usize, t0: f64, span: f64) -> Vec<[f64; 2]> {
    let (s, c) = e.phi.sin_cos();
    (0..n)
        .map(|i| {
            let t = t0 + span * i as f64 / n as f64;
            let (x, y) = (e.a * t.cos(), e.b * t.sin());
            [e.u + c * x - s * y, e.v + s * x + c * y]
        })
        .collect()
}

#[test]
fn exact_points_recovered_to_1e9() {
    let truths = [
        Ellipse::normalised(224.0, 224.0, 50.0, 20.0, 0.3),
        Ellipse::normalised(10.5, -3.25, 80.0, 79.0, -1.2),
        Ellipse::normalised(960.0, 540.0, 150.0, 15.0, std::f64::consts::FRAC_PI_2),
        Ellipse::normalised(100.0, 50.0, 7.0, 5.0, -0.7),
    ];
    for (k, t) in truths.iter().enumerate() {
        for (n, t0, span) in [
            (40, 0.1, 2.0 * std::f64::consts::PI),
            (9, -1.0, 3.5),
            (5, 0.3, 6.0),
        ] {
            let pts = exact_points(t, n, t0, span);
            let e = fit_ellipse_direct(&pts).unwrap_or_else(|| panic!("case {k} n={n}: None"));
            for (what, o, r) in [
                ("u", e.u, t.u),
                ("v", e.v, t.v),
                ("a", e.a, t.a),
                ("b", e.b, t.b),
            ] {
                assert!((o - r).abs() < 1e-9, "case {k} n={n}: {what} {o} vs {r}");
            }
            assert!(
                dphi(e.phi, t.phi) < 1e-9,
                "case {k} n={n}: phi {} vs {}",
                e.phi,
                t.phi
            );
            assert!(residual_px(&e, &pts) < 1e-9);
        }
    }
}

#[test]
fn phi_convention_v_down() {
    // Major axis along the image diagonal going right and DOWN: φ = +π/4.
    let pts: Vec<[f64; 2]> = (0..36)
        .map(|i| {
            let t = i as f64 * std::f64::consts::PI / 18.0;
            let (x, y) = (30.0 * t.cos(), 10.0 * t.sin());
            let r = std::f64::consts::FRAC_1_SQRT_2;
            [100.0 + r * (x - y), 100.0 + r * (x + y)]
        })
        .collect();
    let e = fit_ellipse_direct(&pts).unwrap();
    assert!(
        (e.phi - std::f64::consts::FRAC_PI_4).abs() < 1e-9,
        "phi = {}",
        e.phi
    );
    // Vertical major axis folds to +π/2 (the closed end of (−π/2, π/2]).
    let v = conic_to_ellipse([1.0 / 4.0, 0.0, 1.0 / 100.0, 0.0, 0.0, -1.0]).unwrap();
    assert!((v.a - 10.0).abs() < 1e-12 && (v.b - 2.0).abs() < 1e-12);
    assert!(
        (v.phi - std::f64::consts::FRAC_PI_2).abs() < 1e-12,
        "phi = {}",
        v.phi
    );
}

#[test]
fn degenerate_inputs_return_none() {
    let four = [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]];
    assert!(fit_ellipse_direct(&four).is_none());
    assert!(fit_ellipse_direct(&[]).is_none());
    let line: Vec<[f64; 2]> = (0..20).map(|i| [i as f64, 2.0 * i as f64 + 1.0]).collect();
    assert!(fit_ellipse_direct(&line).is_none());
    let same = vec![[3.0, 4.0]; 10];
    assert!(fit_ellipse_direct(&same).is_none());
    let mut pts = exact_points(&Ellipse::normalised(0.0, 0.0, 10.0, 5.0, 0.0), 20, 0.0, 6.0);
    pts[3][1] = f64::NAN;
    assert!(fit_ellipse_direct(&pts).is_none());
    pts[3][1] = f64::INFINITY;
    assert!(fit_ellipse_direct(&pts).is_none());
    // Points on a hyperbola: the best "ellipse" constraint cannot be met by a real ellipse
    // through them; either None or a finite, well-formed ellipse is acceptable, never a panic.
    let hyp: Vec<[f64; 2]> = (1..30)
        .map(|i| {
            let t = i as f64 * 0.1 - 1.5;
            [t.cosh(), t.sinh()]
        })
        .collect();
    if let Some(e) = fit_ellipse_direct(&hyp) {
        assert!(e.a.is_finite() && e.b > 0.0 && e.a >= e.b);
    }
}

#[test]
fn residual_is_radial_distance() {
    let e = Ellipse::normalised(0.0, 0.0, 10.0, 5.0, 0.0);
    // On the axes the radial distance is the geometric distance.
    let r = residual_px(&e, &[[12.0, 0.0], [0.0, -4.0]]);
    assert!((r - ((4.0 + 1.0) / 2.0f64).sqrt()).abs() < 1e-12, "r = {r}");
}
