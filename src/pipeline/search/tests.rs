//! The search's looks and gates, with detectors that see what the tests draw.

use super::*;
use crate::types::{Ellipse, NetworkEllipse, Provenance, RgbImage};

/// Sees a "ring" (the one white pixel of the image) only in crops at most `max_side` px wide,
/// as the network sees a flat far ring only in a small ROI; proposes `proposal`.
struct Narrow {
    max_side: u32,
    proposal: Option<(f64, f64)>,
}

fn at(u: f64, v: f64) -> Detection {
    Detection::fitted(
        Ellipse {
            u,
            v,
            a: 16.0,
            b: 4.0,
            phi: 0.0,
        },
        0.9,
    )
}

/// Where a test detector's ellipse came from, as the CNN would say it.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Stage {
    Refined,
    Assisted,
    Cnn,
}

fn with_stage(mut d: Detection, stage: Stage) -> Detection {
    let network = NetworkEllipse {
        ellipse: d.ellipse,
        size_sigma_rel: 0.1,
        centre_sigma_px: 6.0,
    };
    d.provenance = match stage {
        Stage::Refined => Provenance::Refined(network),
        Stage::Assisted => Provenance::Assisted(network),
        Stage::Cnn => Provenance::Network,
    };
    d
}

fn stage_of(d: &Detection) -> Option<Stage> {
    match d.provenance {
        Provenance::Refined(_) => Some(Stage::Refined),
        Provenance::Assisted(_) => Some(Stage::Assisted),
        Provenance::Network => Some(Stage::Cnn),
        Provenance::Fit | Provenance::Beads => None,
    }
}

/// The "ring" at the image's one white pixel.
fn white(roi: &RgbImage) -> Option<Detection> {
    let (x, y, _) = roi.enumerate_pixels().find(|(_, _, p)| p.0[0] == 255)?;
    Some(at(x as f64, y as f64))
}

impl Detector for Narrow {
    fn name(&self) -> &'static str {
        "narrow"
    }
    fn detect(&mut self, roi: &RgbImage) -> Option<Detection> {
        if roi.width() > self.max_side {
            return None;
        }
        white(roi)
    }
    fn propose(&mut self, _frame: &RgbImage) -> Option<Detection> {
        self.proposal.map(|(u, v)| at(u, v))
    }
}

fn frame() -> Pixels {
    let mut img = RgbImage::new(1920, 1080);
    img.put_pixel(1000, 500, image::Rgb([255, 255, 255]));
    img.into()
}

#[test]
fn a_proposal_is_looked_at_and_only_the_detector_decides() {
    let c = Controller::new(ControllerParams::default(), ZoomTable::paper(), 1920, 1080).unwrap();
    let img = frame();
    let pose = PtzPose {
        pan_rad: 0.0,
        tilt_rad: 0.3,
        zoom_state: 0,
        zoom_pos: 0.0,
    };
    let windows = c.plan(0.0, &pose);
    assert!(windows.len() > 1, "searching");
    // The windows (448 px) miss it; the proposal, 3 px off, leads to it: the answer is the
    // detector's own, in frame pixels (within 0.5 px), not the proposal's.
    let mut d = Narrow {
        max_side: 300,
        proposal: Some((1003.0, 498.0)),
    };
    let found = detect_with_second_look(&mut d, &img, &windows, &c, None).expect("found");
    assert!(
        (found.ellipse.u - 1000.0).abs() < 0.5 && (found.ellipse.v - 500.0).abs() < 0.5,
        "{:?}",
        found.ellipse
    );
    // No proposal, or a detector that sees nothing where it points: nothing.
    d.proposal = None;
    assert!(detect_with_second_look(&mut d, &img, &windows, &c, None).is_none());
    let mut blind = Narrow {
        max_side: 0,
        proposal: Some((1000.0, 500.0)),
    };
    assert!(detect_with_second_look(&mut blind, &img, &windows, &c, None).is_none());
    // Tracking (one ROI) asks for no proposal.
    let mut d = Narrow {
        max_side: 300,
        proposal: Some((1000.0, 500.0)),
    };
    let track = [Roi {
        x: 800,
        y: 300,
        w: 448,
        h: 448,
    }];
    assert!(detect_with_second_look(&mut d, &img, &track, &c, None).is_none());
}

/// Answers every ROI with a ring of semi-major axis `a` at the image's white pixel, from
/// `stage`; `confirming` as [`Detector::confirms`].
struct Staged {
    a: f64,
    stage: Stage,
    confirming: bool,
}

impl Detector for Staged {
    fn name(&self) -> &'static str {
        "staged"
    }
    fn detect(&mut self, roi: &RgbImage) -> Option<Detection> {
        let mut d = white(roi)?;
        d.ellipse.a = self.a;
        Some(with_stage(d, self.stage))
    }
    fn confirms(&self) -> bool {
        self.confirming
    }
}

/// Confirmed in the search's 448-px windows, CNN-only in smaller ROIs (`small`) or nowhere
/// but in them (`!in_windows`); proposes the white pixel.
struct Split {
    small: Stage,
    in_windows: bool,
}

impl Detector for Split {
    fn name(&self) -> &'static str {
        "split"
    }
    fn detect(&mut self, roi: &RgbImage) -> Option<Detection> {
        let window = roi.width() >= 448;
        if window && !self.in_windows {
            return None;
        }
        let stage = if window { Stage::Refined } else { self.small };
        Some(with_stage(white(roi)?, stage))
    }
    fn confirms(&self) -> bool {
        true
    }
    fn propose(&mut self, _frame: &RgbImage) -> Option<Detection> {
        Some(at(1000.0, 500.0))
    }
}

#[test]
fn the_second_look_and_the_proposal_need_a_confirmed_answer_too() {
    let img = frame();
    let pose = pose_at_zoom(0.0);
    let c = Controller::new(ControllerParams::default(), ZoomTable::paper(), 1920, 1080).unwrap();
    let windows = c.plan(0.0, &pose);
    // The second look (a 16-px ring asks for a smaller ROI) answers CNN-only: the window's
    // confirmed answer stands; confirmed there too, the second look's is taken.
    for (small, want) in [
        (Stage::Cnn, Stage::Refined),
        (Stage::Assisted, Stage::Assisted),
    ] {
        let mut d = Split {
            small,
            in_windows: true,
        };
        let f = detect_with_second_look(&mut d, &img, &windows, &c, Some(&pose));
        assert_eq!(
            f.and_then(|f| stage_of(&f)),
            Some(want),
            "second look {small:?}"
        );
    }
    // The windows see nothing; the proposal's ROI answers CNN-only: no lock.
    for (small, found) in [(Stage::Cnn, false), (Stage::Refined, true)] {
        let mut d = Split {
            small,
            in_windows: false,
        };
        let f = detect_with_second_look(&mut d, &img, &windows, &c, Some(&pose));
        assert_eq!(f.is_some(), found, "proposal {small:?}");
    }
}

fn pose_at_zoom(zoom_pos: f64) -> PtzPose {
    PtzPose {
        pan_rad: 0.0,
        tilt_rad: 0.3,
        zoom_state: zoom_pos.round() as u8,
        zoom_pos,
    }
}

/// The CNN alone, at `score`, with `sure` as its unconfirmed threshold.
struct Unsure {
    score: f64,
    sure: f64,
}

impl Detector for Unsure {
    fn name(&self) -> &'static str {
        "unsure"
    }
    fn detect(&mut self, roi: &RgbImage) -> Option<Detection> {
        let mut d = with_stage(white(roi)?, Stage::Cnn);
        d.score = self.score;
        Some(d)
    }
    fn confirms(&self) -> bool {
        true
    }
    fn unconfirmed_threshold(&self) -> f64 {
        self.sure
    }
}

/// An answer no LED pixels confirm, below the unconfirmed threshold (0.5 against 0.75),
/// counts while a track vouches for it (one ROI at a pose) and nowhere else: not in a search
/// (with `acquire_needs_fit` off, which would refuse it anyway) nor without a pose
/// (`ptzloc detect`, on a frame or on an image of one ROI). At 0.8 it counts everywhere.
#[test]
fn an_unconfirmed_answer_needs_a_track_or_a_sure_network() {
    let img = frame();
    let pose = pose_at_zoom(0.0);
    let p = ControllerParams {
        acquire_needs_fit: false,
        ..ControllerParams::default()
    };
    let c = Controller::new(p, ZoomTable::paper(), 1920, 1080).unwrap();
    let windows = c.plan(0.0, &pose);
    assert!(windows.len() > 1, "searching");
    let track = [Roi {
        x: 800,
        y: 300,
        w: 448,
        h: 448,
    }];
    for (score, everywhere) in [(0.5, false), (0.8, true)] {
        let mut d = Unsure { score, sure: 0.75 };
        let tracked = detect_with_second_look(&mut d, &img, &track, &c, Some(&pose));
        assert!(tracked.is_some(), "score {score}, tracking");
        let searched = detect_with_second_look(&mut d, &img, &windows, &c, Some(&pose));
        assert_eq!(searched.is_some(), everywhere, "score {score}, searching");
        let alone = detect_with_second_look(&mut d, &img, &track, &c, None);
        assert_eq!(alone.is_some(), everywhere, "score {score}, no pose");
        // `ptzloc detect` on an image of one ROI's size.
        let mut roi = RgbImage::new(448, 448);
        roi.put_pixel(200, 200, image::Rgb([255, 255, 255]));
        let one = search_image(&mut d, &roi.into(), &p, &ProposalParams::default()).unwrap();
        assert_eq!(one.is_some(), everywhere, "score {score}, one ROI");
    }
}

/// In an image of one ROI, a coarse answer `a` px across (the network alone, unsure); in a
/// crop under 300 px, a confirmed one (as the refinement confirms a ring large enough).
struct Coarse {
    a: f64,
}

impl Detector for Coarse {
    fn name(&self) -> &'static str {
        "coarse"
    }
    fn detect(&mut self, roi: &RgbImage) -> Option<Detection> {
        let mut d = white(roi)?;
        if roi.width() > 300 {
            d = with_stage(d, Stage::Cnn);
            d.ellipse.a = self.a;
            d.score = 0.5;
        } else {
            d = with_stage(d, Stage::Refined);
        }
        Some(d)
    }
    fn confirms(&self) -> bool {
        true
    }
    fn unconfirmed_threshold(&self) -> f64 {
        0.75
    }
}

/// `ptzloc detect` on one ROI looks again where a small answer points, in the ROI the
/// tracking would give it (8a, at least roi_min_px = 224: under two thirds of 448 for a = 16),
/// and keeps what counts there; a large answer gets no second look (8 · 40 = 320 px).
#[test]
fn a_small_answer_is_looked_at_as_the_tracking_would() {
    let p = ControllerParams::default();
    let mut roi = RgbImage::new(448, 448);
    roi.put_pixel(300, 120, image::Rgb([255, 255, 255]));
    let img: Pixels = roi.into();
    let found = search_image(
        &mut Coarse { a: 16.0 },
        &img,
        &p,
        &ProposalParams::default(),
    )
    .unwrap();
    let d = found.expect("the closer look confirms the small ring");
    assert_eq!(stage_of(&d), Some(Stage::Refined));
    assert!(
        (d.ellipse.u - 300.0).abs() < 0.5 && (d.ellipse.v - 120.0).abs() < 0.5,
        "in the image's pixels: {:?}",
        d.ellipse
    );
    assert!(search_image(
        &mut Coarse { a: 40.0 },
        &img,
        &p,
        &ProposalParams::default()
    )
    .unwrap()
    .is_none());
}

/// An 8 × 8 patch of LED green at (`x`, `y`) with the "ring" (the white pixel) inside it.
fn green_patch(img: &mut RgbImage, x: u32, y: u32) {
    for dy in 0..8 {
        for dx in 0..8 {
            img.put_pixel(x + dx, y + dy, image::Rgb([0, 230, 0]));
        }
    }
    img.put_pixel(x + 3, y + 3, image::Rgb([255, 255, 255]));
}

/// `ptzloc detect` looks where the LED-colour candidates are, as the appliance's search does:
/// a detector that sees the ring only in ROIs up to 300 px finds it neither in one 448-px ROI
/// nor in a frame's 448-px windows, but in the 224-px ROI of the green patch, in both; without
/// the patch, nothing (nor from a frame of nothing but the white pixel).
#[test]
fn detect_looks_at_the_led_colour_candidates() {
    let p = ControllerParams::default();
    let props = ProposalParams::default();
    let narrow = || Narrow {
        max_side: 300,
        proposal: None,
    };
    for (w, h, x, y) in [(448, 448, 300, 120), (1920, 1080, 1400, 700)] {
        let mut img = RgbImage::new(w, h);
        img.put_pixel(x + 3, y + 3, image::Rgb([255, 255, 255]));
        let plain: Pixels = img.clone().into();
        assert!(
            search_image(&mut narrow(), &plain, &p, &props)
                .unwrap()
                .is_none(),
            "{w}x{h}: no candidate, no look small enough"
        );
        green_patch(&mut img, x, y);
        let d = search_image(&mut narrow(), &img.into(), &p, &props)
            .unwrap()
            .unwrap_or_else(|| panic!("{w}x{h}: found in the candidate's ROI"));
        assert!(
            (d.ellipse.u - (x + 3) as f64).abs() < 0.5
                && (d.ellipse.v - (y + 3) as f64).abs() < 0.5,
            "{w}x{h}: in the image's pixels: {:?}",
            d.ellipse
        );
    }
}

#[test]
fn a_search_locks_only_on_what_the_led_pixels_confirm() {
    let img = frame();
    let pose = pose_at_zoom(0.0);
    for needs_fit in [true, false] {
        let p = ControllerParams {
            acquire_needs_fit: needs_fit,
            ..ControllerParams::default()
        };
        let c = Controller::new(p, ZoomTable::paper(), 1920, 1080).unwrap();
        let windows = c.plan(0.0, &pose);
        assert!(windows.len() > 1, "searching");
        let mut cnn = Staged {
            a: 16.0,
            stage: Stage::Cnn,
            confirming: true,
        };
        let found = detect_with_second_look(&mut cnn, &img, &windows, &c, Some(&pose));
        assert_eq!(
            found.is_some(),
            !needs_fit,
            "CNN alone, acquire_needs_fit {needs_fit}"
        );
        // A detector that does not check its answers (the CNN with --no-refine) still locks.
        cnn.confirming = false;
        let found = detect_with_second_look(&mut cnn, &img, &windows, &c, Some(&pose));
        assert!(
            found.is_some(),
            "unconfirming, acquire_needs_fit {needs_fit}"
        );
        for stage in [Stage::Refined, Stage::Assisted] {
            let mut d = Staged {
                a: 16.0,
                stage,
                confirming: true,
            };
            let found = detect_with_second_look(&mut d, &img, &windows, &c, Some(&pose));
            assert!(
                found.is_some_and(|f| stage_of(&f) == Some(stage)),
                "{stage:?}"
            );
        }
    }
}

#[test]
fn a_track_drops_a_cnn_answer_whose_size_jumps() {
    let img = frame();
    let mut c =
        Controller::new(ControllerParams::default(), ZoomTable::paper(), 1920, 1080).unwrap();
    let k = c.params().track_size_jump;
    let pose0 = pose_at_zoom(0.0);
    let mut last = at(1000.0, 500.0);
    last.ellipse.a = 20.0;
    c.update(0.0, Some(&last), &pose0, 0.08);
    let track = c.plan(0.08, &pose0);
    assert_eq!(track.len(), 1, "tracking");
    let kept = |c: &Controller, a: f64, stage: Stage, pose: &PtzPose| {
        let mut d = Staged {
            a,
            stage,
            confirming: true,
        };
        detect_with_second_look(&mut d, &img, &track, c, Some(pose)).is_some()
    };
    // Same zoom: within the factor k of a = 20 px, kept; 5 % outside it, dropped.
    for (a, want) in [
        (20.0 * k * 0.95, true),
        (20.0 / k / 0.95, true),
        (20.0 * k * 1.05, false),
        (20.0 / k * 0.95, false),
    ] {
        assert_eq!(kept(&c, a, Stage::Cnn, &pose0), want, "a {a}");
        // A fit on the LED pixels is never dropped for its size.
        assert!(kept(&c, a, Stage::Refined, &pose0), "refined a {a}");
    }
    // One zoom state in: the expected size scales by the fields of view.
    let pose1 = pose_at_zoom(1.0);
    let z = ZoomTable::paper();
    let scale = (0.5 * z.hfov_at(0.0)).tan() / (0.5 * z.hfov_at(1.0)).tan();
    assert!(
        scale > 1.1,
        "the zoom table's first step magnifies ({scale})"
    );
    let e = c.expected_diameter(&pose1).expect("tracking");
    assert!((e - 40.0 * scale).abs() < 1e-9, "expected {e}");
    assert!(kept(&c, 20.0 * scale * k * 0.95, Stage::Cnn, &pose1));
    assert!(!kept(&c, 20.0 * scale * k * 1.05, Stage::Cnn, &pose1));
    // Off: any size.
    let mut off = Controller::new(
        ControllerParams {
            track_size_jump: 0.0,
            ..ControllerParams::default()
        },
        ZoomTable::paper(),
        1920,
        1080,
    )
    .unwrap();
    off.update(0.0, Some(&last), &pose0, 0.08);
    assert!(kept(&off, 20.0 * k * 3.0, Stage::Cnn, &pose0));
}
