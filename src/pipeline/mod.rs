//! The per-frame loop every command shares (`run`, `sim`, `detect`): plan the ROIs → detect →
//! control → estimate, as one state machine. It reads pixels, the frame's time and the pose
//! interpolated to it; nothing here knows whether the frame came from a camera, a recording or
//! the simulator. The service drives it from its pipeline thread, the simulator on virtual time.

pub mod proposals;
pub mod search;

use crate::config::Config;
use crate::control::{ControlError, Controller, Mode};
use crate::detect::{DetectError, Detector};
use crate::estimate::localiser::{Estimate, Localiser, LocaliserParams};
use crate::estimate::EstimateError;
use crate::ptz::Commands;
use crate::types::{Detection, Frame, PtzPose, Roi, StageId};
use proposals::ProposalParams;

/// Errors building a pipeline: a setting out of range, or a model that does not load.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    #[error(transparent)]
    Control(#[from] ControlError),
    #[error(transparent)]
    Detect(#[from] DetectError),
    #[error(transparent)]
    Estimate(#[from] EstimateError),
}

/// A change of the lock that a frame brought.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LockEvent {
    /// The first lock since the start.
    Acquired,
    /// Locked again after a loss (the outputs' reset counter counts these).
    Reacquired,
    /// The marker was not seen for longer than `lost_after_s`: searching.
    Lost,
}

/// What one frame gave.
#[derive(Debug, Clone)]
pub struct Step {
    /// The ROIs the detector looked at (one while tracking, the windows while searching). A `Vec`:
    /// the windows' count follows the frame size and `[controller] roi_px`, no fixed capacity.
    pub rois: Vec<Roi>,
    /// The answer that counted, in frame pixels, with where its ellipse came from.
    pub detection: Option<Detection>,
    /// What to send to the camera.
    pub commands: Commands,
    /// The controller's mode after this frame.
    pub mode: Mode,
    pub estimate: Option<Estimate>,
    pub event: Option<LockEvent>,
    /// How often the lock was re-acquired (wraps at 256, as MAVLink's reset_counter).
    pub reset_counter: u8,
    /// Seconds since the previous processed frame (the frame period for the first).
    pub dt_s: f64,
}

/// Called around each stage of a step (the service's heartbeats and fault injection).
pub trait StageObserver {
    fn entering(&mut self, _stage: StageId) {}
    fn left(&mut self, _stage: StageId) {}
}

/// Observes nothing.
pub struct Unobserved;

impl StageObserver for Unobserved {}

/// The localiser's parameters for frames of `width`×`height` at `fps`, with the configuration's
/// marker, zoom table and filter settings (the service's chain and the simulator's report rows).
pub fn localiser_params(cfg: &Config, width: u32, height: u32, fps: f64) -> LocaliserParams {
    let mut lp = LocaliserParams::paper(width as f64, height as f64, fps);
    lp.zoom_table = cfg.zoom.clone();
    lp.marker_diameter_m = cfg.marker_diameter_m;
    lp.lambda = cfg.filter.lambda_m_per_rad;
    lp.sigma_min = cfg.filter.sigma_min_m;
    lp.pf.n = cfg.filter.particles;
    lp.lens = cfg.lens.clone();
    lp.mount = cfg.site.mount;
    lp
}

/// The interval between two processed frames for the controller: a whole number of frame
/// periods when the measured one is within 5 % of it (frames come on the source's clock, so the
/// gap is frames dropped; a capture timestamp's jitter and the rounding of `t1 − t0` would
/// otherwise reach the rate commands), else the measured one; clamped to [1 ms, 1 s].
pub fn frame_interval(measured_s: f64, period_s: f64) -> f64 {
    let n = (measured_s / period_s).round();
    let dt = if n >= 1.0 && (measured_s - n * period_s).abs() <= 0.05 * period_s {
        n * period_s
    } else {
        measured_s
    };
    dt.clamp(1e-3, 1.0)
}

/// What a pipeline was built with, as `run` logs it and `sim` reports it (the same object, so a
/// test can hold the two side by side).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PipelineSummary {
    pub detector: String,
    /// The filter that feeds the outputs, by its configuration name (`[filter] kind`).
    pub filter: String,
    pub particles: usize,
    pub marker_diameter_m: f64,
    /// The zoom table: HFOV of each state, degrees.
    pub hfov_deg: Vec<f64>,
    pub roi_px: u32,
    pub frame_px: (u32, u32),
}

/// Detect → control → estimate on the newest frame.
pub struct Pipeline {
    controller: Controller,
    detector: Box<dyn Detector>,
    localiser: Localiser,
    nominal_period_s: f64,
    last_t: Option<f64>,
    ever_tracked: bool,
    reset_counter: u8,
    proposal_params: ProposalParams,
    /// The budgeted search's state: frames searched, the next window in turn, and the
    /// proposals the detector found nothing in lately (with the time).
    search_frames: u64,
    next_window: usize,
    rejected: Vec<(proposals::Proposal, f64)>,
}

/// A proposal the detector found nothing in ranks lower for this long.
const REJECTED_FOR_S: f64 = 1.0;

impl Pipeline {
    /// A pipeline from its parts; `nominal_period_s` stands in for the interval before the
    /// second frame.
    pub fn new(
        controller: Controller,
        detector: Box<dyn Detector>,
        localiser: Localiser,
        nominal_period_s: f64,
    ) -> Self {
        Pipeline {
            controller,
            detector,
            localiser,
            nominal_period_s,
            last_t: None,
            ever_tracked: false,
            reset_counter: 0,
            proposal_params: ProposalParams::default(),
            search_frames: 0,
            next_window: 0,
            rejected: Vec::new(),
        }
    }

    /// The colour test of the search's proposals (the marker's colour and the traditional
    /// detector's thresholds).
    pub fn with_proposals(mut self, p: ProposalParams) -> Self {
        self.proposal_params = p;
        self
    }

    /// The pipeline `cfg` describes, for frames of `width`×`height` at `fps`: its detector, its
    /// controller and its filter (`[filter] kind`, seeded with `seed`).
    pub fn from_config(
        cfg: &Config,
        width: u32,
        height: u32,
        fps: f64,
        seed: u64,
    ) -> Result<Self, PipelineError> {
        let controller = Controller::new(cfg.controller, cfg.zoom.clone(), width, height)?;
        let detector = crate::detect::build(cfg.detect.detector, &cfg.detect)?;
        let lp = localiser_params(cfg, width, height, fps);
        let localiser = Localiser::new(lp, cfg.filter.kind, seed)?;
        Ok(Pipeline::new(controller, detector, localiser, 1.0 / fps)
            .with_proposals(ProposalParams::of(cfg)))
    }

    pub fn controller(&self) -> &Controller {
        &self.controller
    }

    /// What this pipeline runs with.
    pub fn summary(&self) -> PipelineSummary {
        let lp = self.localiser.params();
        PipelineSummary {
            detector: self.detector.name().to_string(),
            filter: crate::config::filter_name(self.localiser.kind()).to_string(),
            particles: lp.pf.n,
            marker_diameter_m: lp.marker_diameter_m,
            hfov_deg: lp
                .zoom_table
                .hfov_rad
                .iter()
                .map(|h| h.to_degrees())
                .collect(),
            roi_px: self.controller.params().roi_px,
            frame_px: (lp.width_px as u32, lp.height_px as u32),
        }
    }

    /// Tells the controller how often a command can reach the camera
    /// ([`Controller::set_command_period`]).
    pub fn set_command_period(&mut self, seconds: f64) {
        self.controller.set_command_period(seconds);
    }

    /// Commands for the start: stop whatever a crashed run left moving, zoom out.
    pub fn start(&mut self) -> Commands {
        self.controller.start()
    }

    /// Commands for the end: never leave a rate running.
    pub fn stop(&mut self) -> Commands {
        self.controller.stop()
    }

    /// One frame at its pose.
    pub fn step(&mut self, frame: &Frame, pose: &PtzPose) -> Step {
        self.step_observed(frame, pose, &mut Unobserved)
    }

    /// [`step`](Self::step), telling `obs` as each stage starts and ends.
    pub fn step_observed(
        &mut self,
        frame: &Frame,
        pose: &PtzPose,
        obs: &mut dyn StageObserver,
    ) -> Step {
        let t = frame.t_s;
        let dt_s = self
            .last_t
            .map(|t0| frame_interval(t - t0, self.nominal_period_s))
            .unwrap_or(self.nominal_period_s);
        self.last_t = Some(t);

        obs.entering(StageId::Detect);
        let planned = self.controller.plan(t, pose);
        let budget = self.controller.params().search_budget as usize;
        let (rois, detection) = if planned.len() >= 2 && budget > 0 && self.detector.costly() {
            self.search_on_budget(frame, &planned, pose, budget)
        } else {
            let d = search::detect_with_second_look(
                self.detector.as_mut(),
                &frame.image,
                &planned,
                &self.controller,
                Some(pose),
            );
            (planned, d)
        };
        obs.left(StageId::Detect);

        obs.entering(StageId::Control);
        let before = self.controller.mode();
        let commands = self.controller.update(t, detection.as_ref(), pose, dt_s);
        let mode = self.controller.mode();
        let event = match (before, mode) {
            (Mode::Search, Mode::Track) if self.ever_tracked => {
                self.reset_counter = self.reset_counter.wrapping_add(1);
                Some(LockEvent::Reacquired)
            }
            (Mode::Search, Mode::Track) => {
                self.ever_tracked = true;
                Some(LockEvent::Acquired)
            }
            (Mode::Track, Mode::Search) => Some(LockEvent::Lost),
            _ => None,
        };
        obs.left(StageId::Control);

        obs.entering(StageId::Estimate);
        let estimate = self.localiser.update(t, pose, detection.as_ref());
        obs.left(StageId::Estimate);

        Step {
            rois,
            detection,
            commands,
            mode,
            estimate,
            event,
            reset_counter: self.reset_counter,
            dt_s,
        }
    }
}

impl Pipeline {
    /// A search frame of at most `budget` detector runs: the LED-colour proposals by their LED
    /// pixels (a quarter of them per rejection lately), and the sliding `windows` in turn, one at least every
    /// other frame (so a ring the colour pass misses is still found, within 2·15/budget frames
    /// on a 1080p frame) and all of the budget when there are no proposals.
    fn search_on_budget(
        &mut self,
        frame: &Frame,
        windows: &[Roi],
        pose: &PtzPose,
        budget: usize,
    ) -> (Vec<Roi>, Option<Detection>) {
        let t = frame.t_s;
        self.search_frames += 1;
        self.rejected.retain(|r| t - r.1 <= REJECTED_FOR_S);
        let mut props = proposals::led_blobs(&frame.image, &self.proposal_params);
        // Rejections lately at about the same place: each divides a candidate's rank by 4 (up
        // to 64), so that a blob the detector keeps finding nothing in (a green object of the
        // scene) soon yields to a weaker one, but not to a speck (a ring can appear in front of
        // the object without growing its blob). A candidate that grew since its last rejection (more LED pixels
        // or a larger extent: the ring may have appeared in it) counts as fresh.
        let rejections = |p: &proposals::Proposal| -> u32 {
            // The latest rejection near `p` and how many there were, in one pass.
            let (latest, near) = self
                .rejected
                .iter()
                .filter(|(q, _)| {
                    (p.u - q.u).hypot(p.v - q.v) <= q.radius_px.max(p.radius_px).max(32.0)
                })
                .fold((None::<&(proposals::Proposal, f64)>, 0u32), |(l, n), r| {
                    (Some(l.filter(|l| l.1 > r.1).unwrap_or(r)), n + 1)
                });
            let Some((last, _)) = latest else {
                return 0;
            };
            if p.score as f64 > 1.1 * last.score as f64 || p.radius_px > 1.1 * last.radius_px + 4.0
            {
                return 0;
            }
            near.min(3)
        };
        props.sort_by_key(|p| std::cmp::Reverse(p.score >> (2 * rejections(p))));
        let window_turn = usize::from(self.search_frames.is_multiple_of(2)).min(budget);
        let n_props = props.len().min(budget - window_turn);
        let n_windows = (budget - n_props).min(windows.len());
        let chosen: Vec<(Roi, proposals::Proposal)> = props[..n_props]
            .iter()
            .filter_map(|p| Some((self.controller.look_around(p.u, p.v, p.radius_px)?, *p)))
            .collect();
        let prop_rois: Vec<Roi> = chosen.iter().map(|c| c.0).collect();
        let turn: Vec<Roi> = (0..n_windows)
            .map(|i| windows[(self.next_window + i) % windows.len()])
            .collect();
        self.next_window = (self.next_window + n_windows) % windows.len();
        let look = search::search_budgeted(
            self.detector.as_mut(),
            &frame.image,
            &prop_rois,
            &turn,
            &self.controller,
            Some(pose),
        );
        for i in look.rejected {
            self.rejected.push((chosen[i].1, t));
        }
        (look.looked, look.detection)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::ControllerParams;
    use crate::estimate::localiser::RangeFilter;
    use crate::ptz::ZoomTable;
    use crate::types::{Ellipse, RgbImage};

    /// Sees a ring of a = 20 px at the frame's one white pixel.
    struct White;

    impl Detector for White {
        fn name(&self) -> &'static str {
            "white"
        }
        fn detect(&mut self, roi: &RgbImage) -> Option<Detection> {
            let (x, y, _) = roi.enumerate_pixels().find(|(_, _, p)| p.0[0] == 255)?;
            Some(Detection::fitted(
                Ellipse::normalised(x as f64, y as f64, 20.0, 18.0, 0.0),
                0.9,
            ))
        }
    }

    fn pipeline() -> Pipeline {
        let (w, h) = (640, 480);
        let c = Controller::new(ControllerParams::default(), ZoomTable::paper(), w, h).unwrap();
        let lp = LocaliserParams::paper(w as f64, h as f64, 10.0);
        let l = Localiser::new(lp, RangeFilter::ApfEccentric, 1).unwrap();
        Pipeline::new(c, Box::new(White), l, 0.1)
    }

    fn frame(index: u64, ring: bool) -> Frame {
        let mut image = RgbImage::new(640, 480);
        if ring {
            image.put_pixel(320, 240, image::Rgb([255, 255, 255]));
        }
        Frame {
            index,
            t_s: index as f64 * 0.1,
            image: image.into(),
        }
    }

    #[test]
    fn the_frame_interval_is_whole_periods_when_close_to_them() {
        let p = 0.08;
        // The rounding of t1 − t0 and a capture's jitter of a few ms: one period exactly.
        assert_eq!(frame_interval(6.0 * p - 5.0 * p, p), p);
        assert_eq!(frame_interval(0.083, p), p);
        // Two frames dropped: three periods.
        assert_eq!(frame_interval(0.238, p), 3.0 * p);
        // Off the grid (a source whose rate is not the configured one): as measured, clamped.
        assert!((frame_interval(0.12, p) - 0.12).abs() < 1e-12);
        assert_eq!(frame_interval(0.0, p), 1e-3);
        assert_eq!(frame_interval(7.0, p), 1.0);
    }

    /// Seen, unseen for 2 s (past lost_after_s = 0.5 s), seen again: acquired, lost, re-acquired,
    /// and the reset counter counts the re-acquisition only; dt is measured between frames.
    #[test]
    fn the_lock_events_and_the_reset_counter_follow_the_mode() {
        let mut p = pipeline();
        let pose = PtzPose {
            pan_rad: 0.0,
            tilt_rad: 0.2,
            zoom_state: 0,
            zoom_pos: 0.0,
        };
        let mut events = Vec::new();
        let mut last = None;
        for k in 0..40u64 {
            // Frames 10–29 without the ring; every third of them dropped before processing.
            if (10..30).contains(&k) && k % 3 == 0 {
                continue;
            }
            let s = p.step(&frame(k, !(10..30).contains(&k)), &pose);
            if let Some(e) = s.event {
                events.push((k, e));
            }
            if k == 13 {
                assert!(
                    (s.dt_s - 0.2).abs() < 1e-9,
                    "frame 12 was dropped: dt {}",
                    s.dt_s
                );
            }
            if !(10..30).contains(&k) {
                assert!(s.detection.is_some() && s.estimate.is_some(), "frame {k}");
            }
            last = Some(s);
        }
        let kinds: Vec<LockEvent> = events.iter().map(|e| e.1).collect();
        assert_eq!(
            kinds,
            [LockEvent::Acquired, LockEvent::Lost, LockEvent::Reacquired],
            "{events:?}"
        );
        assert_eq!(events[0].0, 0);
        assert_eq!(events[2].0, 30);
        let last = last.unwrap();
        assert_eq!(last.reset_counter, 1);
        assert_eq!(last.mode, Mode::Track);
        assert_eq!(last.rois.len(), 1, "tracking looks at one ROI");
    }

    /// [`White`] as costly as the CNN: its searches keep to the budget.
    struct CostlyWhite;

    impl Detector for CostlyWhite {
        fn name(&self) -> &'static str {
            "costly white"
        }
        fn costly(&self) -> bool {
            true
        }
        fn detect(&mut self, roi: &RgbImage) -> Option<Detection> {
            White.detect(roi)
        }
    }

    /// A 1080p pipeline searching from the start, with the search budget given.
    fn searching_1080p(budget: u32) -> Pipeline {
        let (w, h) = (1920, 1080);
        let params = ControllerParams {
            search_budget: budget,
            ..ControllerParams::default()
        };
        let c = Controller::new(params, ZoomTable::paper(), w, h).unwrap();
        let lp = LocaliserParams::paper(w as f64, h as f64, 12.5);
        let l = Localiser::new(lp, RangeFilter::ApfEccentric, 1).unwrap();
        Pipeline::new(c, Box::new(CostlyWhite), l, 0.08)
    }

    fn frame_1080p(index: u64, white_at: (u32, u32), green_blob: bool) -> Frame {
        let mut image = RgbImage::from_pixel(1920, 1080, image::Rgb([30, 30, 30]));
        let (x, y) = white_at;
        if green_blob {
            for dy in 0..12 {
                for dx in 0..12 {
                    image.put_pixel(x + dx - 6, y + dy - 6, image::Rgb([20, 220, 40]));
                }
            }
        }
        image.put_pixel(x, y, image::Rgb([255, 255, 255]));
        Frame {
            index,
            t_s: index as f64 * 0.08,
            image: image.into(),
        }
    }

    /// The budgeted search (issue 23): a ring the colour pass sees is found on the first search
    /// frame through its proposal; one it does not see (no LED colour) is found by the windows
    /// in turn, within 2·15/budget frames; no search frame runs the detector more than the
    /// budget allows (plus one second look); budget 0 runs all 15 windows a frame.
    #[test]
    fn the_budgeted_search_finds_by_proposal_and_by_windows_in_turn() {
        let pose = PtzPose {
            pan_rad: 0.0,
            tilt_rad: 0.2,
            zoom_state: 0,
            zoom_pos: 0.0,
        };
        let mut p = searching_1080p(2);
        let s = p.step(&frame_1080p(0, (1700, 900), true), &pose);
        assert!(s.detection.is_some(), "found through the proposal");
        assert!(s.rois.len() <= 2, "{:?}", s.rois);
        let d = s.detection.unwrap();
        assert!((d.ellipse.u - 1700.0).abs() < 1.0 && (d.ellipse.v - 900.0).abs() < 1.0);

        for budget in [1u32, 2, 4] {
            let mut p = searching_1080p(budget);
            let found = (0..40u64).find_map(|k| {
                let s = p.step(&frame_1080p(k, (1700, 900), false), &pose);
                assert!(
                    s.rois.len() <= budget as usize + 1,
                    "budget {budget}: {} ROIs",
                    s.rois.len()
                );
                s.detection.map(|_| k)
            });
            let k = found.unwrap_or_else(|| panic!("budget {budget}: never found"));
            assert!(
                k < 2 * 15 / budget as u64 + 1,
                "budget {budget}: found at frame {k}"
            );
        }

        let mut p = searching_1080p(0);
        let s = p.step(&frame_1080p(0, (1700, 900), false), &pose);
        assert_eq!(s.rois.len(), 15);
        assert!(s.detection.is_some());
    }
}
