//! The closed loop on the simulator: render → detect → control → estimate, on virtual time.
//!
//! Time model: frames are exposed at k/fps and reach the pipeline `video_latency_s` later. The
//! pipeline takes one frame at a time and always the newest: a frame that arrives while the
//! pipeline is busy waits in a one-frame slot and is dropped when a newer one arrives. Processing
//! time is modelled (a cost per detector window plus a fixed part), so a run is deterministic for
//! its seed on every machine; the wall-clock cost is measured beside it and kept out of it.

use super::render::{Renderer, RobotPose, SceneConfig};
use super::scenario::Scenario;
use crate::clock::{Clock, ManualClock};
use crate::control::{Controller, ControllerParams, Mode};
use crate::detect::cnn::{CnnDetector, CnnParams};
use crate::detect::traditional::{TraditionalDetector, TraditionalParams};
use crate::detect::{Detector, Stage};
use crate::estimate::localiser::{
    DirectionModel, Estimate, HfovSource, Localiser, LocaliserParams, RangeFilter,
};
use crate::geometry::{CameraView, Vec3};
use crate::ptz::emulator::{EmulatedProtocol, Emulator, EmulatorConfig};
use crate::ptz::limiter::{Limited, Limits};
use crate::ptz::virtual_ptz::{PtzFaults, VirtualPtz, VirtualPtzParams};
use crate::ptz::worker::{PtzWorker, WorkerParams, WorkerStats};
use crate::ptz::{HeadModel, PtzCamera, ZoomTable};
use crate::types::{Detection, PtzPose, RgbImage, Roi};
use std::sync::Arc;
use std::time::Instant;

/// Errors of a simulator run.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error(transparent)]
    Scenario(#[from] super::scenario::ScenarioError),
    #[error("invalid simulator option {name} = {value}: {allowed}")]
    Option {
        name: &'static str,
        value: String,
        allowed: &'static str,
    },
    #[error(transparent)]
    Control(#[from] crate::control::ControlError),
    #[error(transparent)]
    Estimate(#[from] crate::estimate::EstimateError),
    #[error(transparent)]
    Detect(#[from] crate::detect::DetectError),
    #[error("PTZ emulator: {0}")]
    Ptz(#[from] crate::ptz::PtzError),
}

/// Which detector drives the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DetectorChoice {
    Cnn,
    Traditional,
}

impl DetectorChoice {
    pub fn name(&self) -> &'static str {
        match self {
            DetectorChoice::Cnn => "cnn",
            DetectorChoice::Traditional => "traditional",
        }
    }
}

/// Options of one run.
#[derive(Debug, Clone)]
pub struct SimOptions {
    pub fps: f64,
    pub seed: u64,
    /// Frames delivered by the camera; `None` = the whole trajectory.
    pub frames: Option<u64>,
    pub detector: DetectorChoice,
    /// The filter that feeds outputs (all rows are computed regardless).
    pub output_filter: RangeFilter,
    pub width: u32,
    pub height: u32,
    pub video_latency_s: f64,
    /// Interval at which the PTZ worker asks for the position.
    pub poll_interval_s: f64,
    /// Modelled processing time per detector window, and per frame besides.
    pub cost_per_window_s: f64,
    pub cost_per_frame_s: f64,
    pub ptz: VirtualPtzParams,
    pub controller: ControllerParams,
    pub traditional: TraditionalParams,
    pub cnn: CnnParams,
    /// Keep the rendered frames (for `--save-frames`); costs memory.
    pub keep_frames: bool,
    /// Drive the virtual head through the emulator of this protocol on loopback (`--ptz`).
    pub ptz_protocol: Option<EmulatedProtocol>,
    /// Simulated times [start, end) during which the camera answers nothing (fault runs).
    pub ptz_outage_s: Option<(f64, f64)>,
    /// Client timeout over the real protocols, seconds of wall-clock time.
    pub ptz_timeout_s: f64,
}

impl Default for SimOptions {
    fn default() -> Self {
        SimOptions {
            fps: 12.5,
            seed: 1,
            frames: None,
            detector: DetectorChoice::Cnn,
            output_filter: RangeFilter::ApfEccentric,
            width: 1920,
            height: 1080,
            video_latency_s: 0.06,
            poll_interval_s: 0.04,
            cost_per_window_s: 0.008,
            cost_per_frame_s: 0.003,
            ptz: VirtualPtzParams::default(),
            controller: ControllerParams::default(),
            traditional: TraditionalParams::default(),
            cnn: CnnParams::default(),
            keep_frames: false,
            ptz_protocol: None,
            ptz_outage_s: None,
            ptz_timeout_s: 0.25,
        }
    }
}

/// The processing chains every run computes on the same detections.
/// Rows other than the last use the product's geometry (rotated ray, HFOV from the reported zoom
/// position); the paper-faithful row uses Eq. (7)'s additive angles and the paper's HFOV smoothing.
pub fn report_rows() -> Vec<(&'static str, RangeFilter, DirectionModel, HfovSource)> {
    use DirectionModel::{Additive, Rotation};
    use HfovSource::{ReportedPosition as Rep, StateFiltered};
    vec![
        ("no filter", RangeFilter::None, Rotation, Rep),
        ("BW 1 Hz", RangeFilter::Butterworth, Rotation, Rep),
        ("PF σ=0.5", RangeFilter::ParticleFixed(0.5), Rotation, Rep),
        ("PF σ=3.0", RangeFilter::ParticleFixed(3.0), Rotation, Rep),
        ("APF |φ|", RangeFilter::Apf, Rotation, Rep),
        ("APF |φ|·ecc", RangeFilter::ApfEccentric, Rotation, Rep),
        (
            "APF |φ|, paper geometry",
            RangeFilter::Apf,
            Additive,
            StateFiltered,
        ),
    ]
}

/// What happened to one delivered frame.
#[derive(Debug, Clone)]
pub struct FrameRecord {
    pub index: u64,
    pub t_s: f64,
    pub processed: bool,
    pub mode: Mode,
    /// The pose the pipeline used (interpolated from replies) and the true one.
    pub pose: Option<PtzPose>,
    pub true_pan_rad: f64,
    pub true_tilt_rad: f64,
    pub true_hfov_rad: f64,
    pub truth_m: Vec3,
    /// The ring's true projected centre and diameter, when in front of the camera.
    pub truth_px: Option<(f64, f64, f64)>,
    pub windows: usize,
    pub detection: Option<Detection>,
    /// The driving detector's answer before refinement (the CNN alone), when it refines.
    pub unrefined_detection: Option<Detection>,
    /// Where the driving detector's ellipse came from, when it refines.
    pub stage: Option<Stage>,
    pub shadow_detection: Option<Detection>,
    /// One entry per report row, then the "traditional + BW" chain and the unrefined chain.
    pub estimates: Vec<Option<Estimate>>,
    pub pipeline_wall_s: f64,
    pub render_wall_s: f64,
}

/// A finished run: every frame's record, plus the names of the chains.
pub struct SimRun {
    pub scenario: String,
    pub options: SimOptions,
    pub rows: Vec<String>,
    pub frames: Vec<FrameRecord>,
    pub saved_frames: Vec<(u64, RgbImage)>,
    pub ptz: PtzRunStats,
    /// Wall-clock time of the PTZ transactions between two frames, worst case (synchronous in the
    /// simulator; the appliance runs them on the worker thread, see `ptzloc bench --ptz-io-only`).
    pub ptz_io_wall_max_s: f64,
}

/// What the PTZ link did during a run.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct PtzRunStats {
    pub protocol: String,
    pub worker: WorkerStats,
    /// Requests and faults seen by the emulator (absent in-process).
    pub emulator_requests: Option<u64>,
    pub emulator_paced_out: Option<u64>,
}

fn make_detector(choice: DetectorChoice, o: &SimOptions) -> Result<Box<dyn Detector>, SimError> {
    Ok(match choice {
        DetectorChoice::Traditional => Box::new(TraditionalDetector::new(o.traditional.clone())?),
        DetectorChoice::Cnn => Box::new(CnnDetector::new(CnnParams {
            assist_params: o.traditional.clone(),
            ..o.cnn.clone()
        })?),
    })
}

/// Runs the detector over each ROI and keeps the best-scoring answer, in frame pixels.
pub fn detect_in_rois(det: &mut dyn Detector, image: &RgbImage, rois: &[Roi]) -> Option<Detection> {
    detect_in_rois_unrefined(det, image, rois).map(|(d, _, _)| d)
}

/// [`detect_in_rois_unrefined`], then, when the search's windows found the marker, a second look
/// in the ROI [`Controller::second_look`] gives (kept when it finds the marker there too). When
/// they found nothing, the detector's [`Detector::propose`] over the whole frame names where to
/// look, and the detector itself must find the marker in that ROI ([`Controller::look_at`]): a
/// flat ring at zoom 0 is ~1 px thick in a window's network input, and a few times that in its own.
/// An answer of [`Stage::Cnn`] (no LED pixels confirm it) does not count while searching with
/// `acquire_needs_fit` and a detector that [`confirms`](Detector::confirms), nor while tracking at
/// `pose` when its size is off the track's ([`Controller::size_plausible`]).
pub fn detect_with_second_look(
    det: &mut dyn Detector,
    image: &RgbImage,
    rois: &[Roi],
    controller: &Controller,
    pose: Option<&PtzPose>,
) -> Option<Found> {
    // Several ROIs: the search's windows (also while tracking, when the marker's predicted
    // direction falls outside the frame).
    let searching = rois.len() >= 2;
    let confirmed = searching && controller.params().acquire_needs_fit && det.confirms();
    // Tracking: an answer no LED pixels confirm must have about the size the track expects.
    let keep = |d: &Detection, stage: Option<Stage>| {
        stage != Some(Stage::Cnn)
            || (!confirmed
                && pose.is_none_or(|p| controller.size_plausible(d.ellipse.diameter(), p)))
    };
    let Some(first) = best_in_rois(det, image, rois, &keep) else {
        if !searching {
            return None;
        }
        let roi = controller.look_at(&det.propose(image)?)?;
        return best_in_rois(det, image, &[roi], &keep);
    };
    match controller.second_look(&first.0, rois) {
        Some(roi) => best_in_rois(det, image, &[roi], &keep).or(Some(first)),
        None => Some(first),
    }
}

/// What the best ROI gave: the detection, the detector's unrefined answer and its stage.
pub type Found = (Detection, Option<Detection>, Option<Stage>);

/// As [`detect_in_rois`], with the detector's unrefined answer and stage for the same ROI.
pub fn detect_in_rois_unrefined(
    det: &mut dyn Detector,
    image: &RgbImage,
    rois: &[Roi],
) -> Option<Found> {
    best_in_rois(det, image, rois, &|_, _| true)
}

/// The best-scoring answer over `rois` that `keep` accepts (given in frame pixels, with its
/// stage).
fn best_in_rois(
    det: &mut dyn Detector,
    image: &RgbImage,
    rois: &[Roi],
    keep: &dyn Fn(&Detection, Option<Stage>) -> bool,
) -> Option<Found> {
    let mut best: Option<Found> = None;
    let to_frame = |d: Detection, roi: &Roi| Detection {
        ellipse: d.ellipse.translated(roi.x as f64, roi.y as f64),
        ..d
    };
    for roi in rois {
        let crop = roi.crop(image);
        if let Some(d) = det.detect(&crop) {
            let stage = det.stage();
            let d = to_frame(d, roi);
            if !keep(&d, stage) {
                continue;
            }
            if best.is_none_or(|(b, _, _)| d.score > b.score) {
                best = Some((d, det.unrefined().map(|r| to_frame(r, roi)), stage));
            }
        }
    }
    best
}

fn robot_pose(s: &Scenario, t: f64) -> RobotPose {
    let [roll, pitch, yaw] = s.trajectory.attitude(t);
    RobotPose {
        position: s.trajectory.position(t),
        roll,
        pitch,
        yaw,
    }
}

/// Runs a scenario; `progress(done, total)` is called after each frame.
pub fn run(
    scenario: &Scenario,
    o: &SimOptions,
    mut progress: impl FnMut(u64, u64),
) -> Result<SimRun, SimError> {
    if !(o.fps.is_finite() && o.fps > 0.0 && o.fps <= 120.0) {
        return Err(SimError::Option {
            name: "fps",
            value: o.fps.to_string(),
            allowed: "above 0 and at most 120 frames per second",
        });
    }
    let period = 1.0 / o.fps;
    let total = o
        .frames
        .unwrap_or(((scenario.trajectory.duration_s()) * o.fps).floor() as u64);
    if total == 0 {
        return Err(SimError::Option {
            name: "frames",
            value: "0".into(),
            allowed: "at least 1 frame",
        });
    }
    let t0 = scenario.trajectory.start_s();
    let clock = ManualClock::new(0.0);
    // The installer aims the camera at the take-off point, zoomed out; a few degrees off.
    let mut ptz_params = o.ptz.clone();
    (ptz_params.initial_pan_rad, ptz_params.initial_tilt_rad) = scenario.installer_aim();
    let zoom_table: ZoomTable = ptz_params.zoom_table.clone();
    let limits = Limits {
        pan_rad: ptz_params.pan_limits_rad,
        tilt_rad: ptz_params.tilt_limits_rad,
        max_rate_rad_s: ptz_params.max_rate_rad_s,
        ..Limits::default()
    };
    let report_delay_s = ptz_params.report_delay_s;
    // The head's response, a calibration like the position age.
    let head_model = HeadModel {
        latency_s: ptz_params.latency_s,
        accel_rad_s2: ptz_params.accel_rad_s2,
        zoom_states_per_s: 1.0 / ptz_params.zoom_time_per_state_s.max(1e-3),
        ..HeadModel::default()
    };
    let head = VirtualPtz::new(ptz_params, Arc::new(clock.clone()));
    let clock_arc: Arc<dyn Clock> = Arc::new(clock.clone());
    // In-process, or over a real protocol to the emulator on loopback sharing the same head. The
    // client's position age is the head's report delay: a calibration the simulator knows.
    let (raw_camera, emulator): (Box<dyn PtzCamera>, Option<Emulator>) = match o.ptz_protocol {
        None => (Box::new(head.clone()), None),
        Some(proto) => {
            let listen = "127.0.0.1:0".parse().expect("literal address");
            let cfg = EmulatorConfig::new(proto, listen, zoom_table.hfov_rad.len());
            let emu = Emulator::start(cfg, head.clone())?;
            let url = crate::ptz::url::CameraUrl::parse(&emu.url())?;
            let mut oo = crate::ptz::url::OpenOptions::new(zoom_table.hfov_rad.len());
            oo.timeout_s = Some(o.ptz_timeout_s);
            oo.position_age_s = Some(report_delay_s);
            (
                crate::ptz::url::open(&url, &oo, clock_arc.clone())?,
                Some(emu),
            )
        }
    };
    let protocol = raw_camera.protocol().to_string();
    let camera = Limited::new(raw_camera, limits, clock_arc.clone());
    let mut worker = PtzWorker::new(
        camera,
        WorkerParams {
            poll_interval_s: o.poll_interval_s,
            head_model: Some(head_model),
            ..WorkerParams::default()
        },
    );
    let mut io_wall_max = 0.0_f64;
    let mut controller = Controller::new(o.controller, zoom_table.clone(), o.width, o.height)?;
    controller.set_command_period(worker.command_period_s());
    let mut scene = SceneConfig::for_scene(scenario.backdrop, scenario.lighting);
    scene.width = o.width;
    scene.height = o.height;
    let exposure = scene.exposure_s;
    let ring_m = scene.ring_diameter_m;
    let renderer = Renderer::new(scene, o.seed);
    let mut detector = make_detector(o.detector, o)?;
    // The baseline detector runs in shadow on the same ROIs when it is not the one driving.
    let mut shadow: Option<Box<dyn Detector>> = match o.detector {
        DetectorChoice::Traditional => None,
        DetectorChoice::Cnn => Some(make_detector(DetectorChoice::Traditional, o)?),
    };
    let mut lp = LocaliserParams::paper(o.width as f64, o.height as f64, o.fps);
    lp.zoom_table = zoom_table.clone();
    let rows = report_rows();
    let mut chains = Vec::new();
    for (k, (_, filter, dir, hfov)) in rows.iter().enumerate() {
        let mut p = lp.clone();
        p.direction = *dir;
        p.hfov_source = *hfov;
        chains.push(Localiser::new(
            p,
            *filter,
            o.seed.wrapping_add(k as u64 * 7919),
        )?);
    }
    let mut baseline = Localiser::new(lp.clone(), RangeFilter::Butterworth, o.seed)?;
    let mut unrefined_chain = Localiser::new(lp.clone(), RangeFilter::ApfEccentric, o.seed)?;

    let mut frames = Vec::with_capacity(total as usize);
    let mut saved = Vec::new();
    for cmd in controller.start() {
        worker.submit(cmd);
    }
    let mut busy_until = 0.0_f64;
    for k in 0..total {
        let t_exp = k as f64 * period;
        let t_traj = t0 + t_exp;
        let arrive = t_exp + o.video_latency_s;
        let next_arrive = arrive + period;
        let start = arrive.max(busy_until);
        let truth = scenario.trajectory.position(t_traj);
        let mut rec = FrameRecord {
            index: k,
            t_s: t_exp,
            processed: false,
            mode: controller.mode(),
            pose: None,
            true_pan_rad: 0.0,
            true_tilt_rad: 0.0,
            true_hfov_rad: 0.0,
            truth_m: truth,
            truth_px: None,
            windows: 0,
            detection: None,
            unrefined_detection: None,
            stage: None,
            shadow_detection: None,
            estimates: vec![None; rows.len() + 2],
            pipeline_wall_s: 0.0,
            render_wall_s: 0.0,
        };
        if start >= next_arrive {
            // Busy past the next frame's arrival: this one is replaced by the newer frame.
            clock.set(clock.now().max(arrive));
            let hs = head.true_state_at(t_exp);
            rec.true_pan_rad = hs.pan_rad;
            rec.true_tilt_rad = hs.tilt_rad;
            rec.true_hfov_rad = hs.hfov_rad;
            frames.push(rec);
            progress(k + 1, total);
            continue;
        }
        // The PTZ worker's transactions up to the moment processing starts.
        if let Some((a, b)) = o.ptz_outage_s {
            let silent = (a..b).contains(&t_exp);
            if head.faults().silent != silent {
                head.set_faults(PtzFaults {
                    silent,
                    ..head.faults()
                });
            }
        }
        let tio = Instant::now();
        worker.run_until(&clock, start);
        io_wall_max = io_wall_max.max(tio.elapsed().as_secs_f64());
        clock.set(start);
        // Truth for rendering (the simulator may read it; the pipeline may not).
        let h0 = head.true_state_at(t_exp - exposure / 2.0);
        let h1 = head.true_state_at(t_exp + exposure / 2.0);
        let hm = head.true_state_at(t_exp);
        let view = |h: &crate::ptz::virtual_ptz::HeadState| CameraView {
            pan: h.pan_rad,
            tilt: h.tilt_rad,
            hfov: h.hfov_rad,
            width: o.width as f64,
            height: o.height as f64,
        };
        let (v0, v1, vm) = (view(&h0), view(&h1), view(&hm));
        rec.true_pan_rad = hm.pan_rad;
        rec.true_tilt_rad = hm.tilt_rad;
        rec.true_hfov_rad = hm.hfov_rad;
        rec.truth_px = vm
            .project(truth)
            .map(|(u, v, depth)| (u, v, ring_m * vm.focal() / depth.max(1e-6)));
        let r0 = robot_pose(scenario, t_traj - exposure / 2.0);
        let r1 = robot_pose(scenario, t_traj + exposure / 2.0);
        let tr = Instant::now();
        let image = renderer.render(k, &v0, &v1, &r0, &r1);
        rec.render_wall_s = tr.elapsed().as_secs_f64();

        // ---- the pipeline: pixels and replies only from here ----
        let tp = Instant::now();
        let Some(pose) = worker.pose_at(t_exp) else {
            // No position reply yet (a paced camera's first ones are its start commands): the
            // frame waits, as in the appliance, rather than being read with a made-up pose.
            frames.push(rec);
            progress(k + 1, total);
            continue;
        };
        let rois = controller.plan(t_exp, &pose);
        let found =
            detect_with_second_look(detector.as_mut(), &image, &rois, &controller, Some(&pose));
        let detection = found.map(|(d, _, _)| d);
        let unrefined = found.and_then(|(_, r, _)| r);
        rec.stage = found.and_then(|(_, _, s)| s);
        let shadow_detection = shadow
            .as_mut()
            .and_then(|s| detect_in_rois(s.as_mut(), &image, &rois));
        let cost = o.cost_per_frame_s + o.cost_per_window_s * rois.len() as f64;
        busy_until = start + cost;
        clock.set(busy_until);
        for cmd in controller.update(t_exp, detection.as_ref(), &pose, period) {
            // A lost command is not fatal: the next frame sends a fresh one.
            worker.submit(cmd);
        }
        let tio = Instant::now();
        worker.run_until(&clock, busy_until);
        io_wall_max = io_wall_max.max(tio.elapsed().as_secs_f64());
        for (i, chain) in chains.iter_mut().enumerate() {
            rec.estimates[i] = chain.update(t_exp, &pose, detection.as_ref());
        }
        let base_det = if shadow.is_some() {
            shadow_detection.as_ref()
        } else {
            detection.as_ref()
        };
        rec.estimates[rows.len()] = baseline.update(t_exp, &pose, base_det);
        rec.estimates[rows.len() + 1] =
            unrefined_chain.update(t_exp, &pose, unrefined.or(detection).as_ref());
        rec.pipeline_wall_s = tp.elapsed().as_secs_f64();
        // ---- end of the pipeline ----

        rec.processed = true;
        rec.mode = controller.mode();
        rec.pose = Some(pose);
        rec.windows = rois.len();
        rec.detection = detection;
        rec.unrefined_detection = unrefined;
        rec.shadow_detection = shadow_detection;
        if o.keep_frames {
            saved.push((k, image));
        }
        frames.push(rec);
        progress(k + 1, total);
    }
    for cmd in controller.stop() {
        worker.submit(cmd);
    }
    let end = clock.now() + 1.0;
    worker.run_until(&clock, end);
    let ptz = PtzRunStats {
        protocol,
        worker: worker.state.stats.clone(),
        emulator_requests: emulator.as_ref().map(|e| e.stats().requests),
        emulator_paced_out: emulator.as_ref().map(|e| e.stats().paced_out),
    };
    drop(emulator);
    let mut names: Vec<String> = rows.iter().map(|r| r.0.to_string()).collect();
    names.push("traditional + BW 1 Hz".into());
    names.push("APF |φ|·ecc, unrefined".into());
    Ok(SimRun {
        scenario: scenario.name.clone(),
        options: o.clone(),
        rows: names,
        frames,
        saved_frames: saved,
        ptz,
        ptz_io_wall_max_s: io_wall_max,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::types::Ellipse;

    /// Sees a "ring" (the one white pixel of the image) only in crops at most `max_side` px wide,
    /// as the network sees a flat far ring only in a small ROI; proposes `proposal`.
    struct Narrow {
        max_side: u32,
        proposal: Option<(f64, f64)>,
    }

    fn at(u: f64, v: f64) -> Detection {
        Detection {
            ellipse: Ellipse {
                u,
                v,
                a: 16.0,
                b: 4.0,
                phi: 0.0,
            },
            score: 0.9,
            size_sigma_rel: 0.0,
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

    fn frame() -> RgbImage {
        let mut img = RgbImage::new(1920, 1080);
        img.put_pixel(1000, 500, image::Rgb([255, 255, 255]));
        img
    }

    #[test]
    fn a_proposal_is_looked_at_and_only_the_detector_decides() {
        let c =
            Controller::new(ControllerParams::default(), ZoomTable::paper(), 1920, 1080).unwrap();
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
        let (found, _, _) =
            detect_with_second_look(&mut d, &img, &windows, &c, None).expect("found");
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
            Some(d)
        }
        fn stage(&self) -> Option<Stage> {
            Some(self.stage)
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
        last: Stage,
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
            self.last = if window { Stage::Refined } else { self.small };
            white(roi)
        }
        fn stage(&self) -> Option<Stage> {
            Some(self.last)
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
        let c =
            Controller::new(ControllerParams::default(), ZoomTable::paper(), 1920, 1080).unwrap();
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
                last: Stage::Cnn,
            };
            let f = detect_with_second_look(&mut d, &img, &windows, &c, Some(&pose));
            assert_eq!(f.and_then(|f| f.2), Some(want), "second look {small:?}");
        }
        // The windows see nothing; the proposal's ROI answers CNN-only: no lock.
        for (small, found) in [(Stage::Cnn, false), (Stage::Refined, true)] {
            let mut d = Split {
                small,
                in_windows: false,
                last: Stage::Cnn,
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
                assert!(found.is_some_and(|f| f.2 == Some(stage)), "{stage:?}");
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
}
