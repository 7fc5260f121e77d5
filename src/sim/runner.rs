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
use crate::config::Config;
use crate::control::{Controller, Mode};
use crate::detect::Detector;
use crate::estimate::localiser::{DirectionModel, Estimate, HfovSource, Localiser, RangeFilter};
use crate::geometry::{CameraView, Vec3};
use crate::pipeline::{search, Pipeline};
use crate::ptz::emulator::{EmulatedProtocol, Emulator, EmulatorConfig};
use crate::ptz::limiter::{Limited, Limits};
use crate::ptz::virtual_ptz::{PtzFaults, VirtualPtz, VirtualPtzParams};
use crate::ptz::worker::{PtzWorker, WorkerParams, WorkerStats};
use crate::ptz::PtzCamera;
use crate::types::{Detection, Frame, PtzPose, RgbImage};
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

pub use crate::detect::DetectorKind as DetectorChoice;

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
    /// Modelled processing time per detector window, and per frame besides.
    pub cost_per_window_s: f64,
    pub cost_per_frame_s: f64,
    /// The simulated head's true parameters; its zoom table is the configuration's.
    pub ptz: VirtualPtzParams,
    /// The configuration `ptzloc run` would read: the detector sections, the controller, the
    /// marker, the zoom table, the filter settings and the camera link (poll interval, timeout,
    /// position age, head model). `detector` and `output_filter` above choose among its parts.
    pub config: Config,
    /// Keep the rendered frames (for `--save-frames`); costs memory.
    pub keep_frames: bool,
    /// Draw the ROIs, the detected ellipse and the true ring on the kept frames.
    pub overlay: bool,
    /// Drive the virtual head through the emulator of this protocol on loopback (`--ptz`).
    pub ptz_protocol: Option<EmulatedProtocol>,
    /// Simulated times [start, end) during which the camera answers nothing (fault runs).
    pub ptz_outage_s: Option<(f64, f64)>,
    /// Simulated times [start, end) during which the marker is out of sight (it is rendered
    /// nowhere): a loss and a re-acquisition in every run, for the search's figures.
    pub marker_hidden_s: Option<(f64, f64)>,
    /// The camera the simulator really has where it is not the configured one
    /// (`--camera-error`, `[sim.camera_truth]`): the head's HFOV, the lens, the mount, the pan
    /// zero and the video latency (which then replaces `video_latency_s`).
    pub camera_truth: Option<super::truth::CameraTruth>,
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
            cost_per_window_s: 0.008,
            cost_per_frame_s: 0.003,
            ptz: VirtualPtzParams::default(),
            config: Config::default(),
            keep_frames: false,
            overlay: false,
            ptz_protocol: None,
            ptz_outage_s: None,
            marker_hidden_s: None,
            camera_truth: None,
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
    pub shadow_detection: Option<Detection>,
    /// How often the pipeline re-acquired the marker so far (the outputs' reset counter).
    pub reset_counter: u8,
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
    /// What the pipeline ran with (as `ptzloc run` logs it).
    pub pipeline: crate::pipeline::PipelineSummary,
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

/// `--overlay`: the ROIs (yellow), the detection (magenta) and the true ring (cyan: a circle of
/// the true projected diameter about the true centre) on a kept frame.
fn draw_overlay(image: &mut RgbImage, rois: &[crate::types::Roi], rec: &FrameRecord) {
    use crate::output::overlay;
    for r in rois {
        overlay::draw_rect(image, r, overlay::ROI);
    }
    if let Some((u, v, d)) = rec.truth_px {
        let circle = crate::types::Ellipse::normalised(u, v, d / 2.0, d / 2.0, 0.0);
        overlay::draw_ellipse(image, &circle, overlay::TRUTH);
    }
    if let Some(det) = &rec.detection {
        overlay::draw_ellipse(image, &det.ellipse, overlay::DETECTION);
    }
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

/// The frames a run delivers at `o.fps`, checked.
fn frame_count(scenario: &Scenario, o: &SimOptions) -> Result<u64, SimError> {
    if !(o.fps.is_finite() && o.fps > 0.0 && o.fps <= 120.0) {
        return Err(SimError::Option {
            name: "fps",
            value: o.fps.to_string(),
            allowed: "above 0 and at most 120 frames per second",
        });
    }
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
    Ok(total)
}

/// The simulated head and the link the pipeline drives it through.
struct Link {
    head: VirtualPtz,
    worker: PtzWorker<Limited<Box<dyn PtzCamera>>>,
    /// The protocol emulator in front of the head (`--ptz`), kept alive for the run.
    emulator: Option<Emulator>,
    protocol: String,
}

/// The installer aims the camera at the take-off point, zoomed out, a few degrees off; the head's
/// zoom table is the configuration's. In-process, or over a real protocol to the emulator on
/// loopback sharing the same head; the client's position age and head model are the
/// configuration's, as in `ptzloc run`.
fn open_link(scenario: &Scenario, o: &SimOptions, clock: &ManualClock) -> Result<Link, SimError> {
    let cfg = &o.config;
    let mut ptz_params = o.ptz.clone();
    (ptz_params.initial_pan_rad, ptz_params.initial_tilt_rad) = scenario.installer_aim();
    ptz_params.zoom_table = match &o.camera_truth {
        Some(t) => crate::ptz::ZoomTable {
            hfov_rad: t.hfov_deg.iter().map(|d| d.to_radians()).collect(),
        },
        None => cfg.zoom.clone(),
    };
    let states = ptz_params.zoom_table.hfov_rad.len();
    let head_limits = Limits {
        pan_rad: ptz_params.pan_limits_rad,
        tilt_rad: ptz_params.tilt_limits_rad,
        max_rate_rad_s: ptz_params.max_rate_rad_s,
        ..Limits::default()
    };
    // The configured limits within the head's, as `run` applies them.
    let limits = head_limits.narrowed(cfg.camera.pan_limits_rad, cfg.camera.tilt_limits_rad);
    let head = VirtualPtz::new(ptz_params, Arc::new(clock.clone()));
    let clock_arc: Arc<dyn Clock> = Arc::new(clock.clone());
    let (raw_camera, emulator): (Box<dyn PtzCamera>, Option<Emulator>) = match o.ptz_protocol {
        None => (Box::new(head.clone()), None),
        Some(proto) => {
            let listen = "127.0.0.1:0".parse().expect("literal address");
            let emu = Emulator::start(EmulatorConfig::new(proto, listen, states), head.clone())?;
            let url = crate::ptz::url::CameraUrl::parse(&emu.url())?;
            let mut oo = crate::ptz::url::OpenOptions::new(states);
            oo.timeout_s = Some(cfg.camera.timeout_s);
            oo.position_age_s = Some(cfg.camera.position_age_s);
            // The configured positions are the client's belief; the emulated camera keeps its
            // own (the even spread), as a real one keeps what it really does.
            oo.zoom_positions = cfg.camera.zoom_positions.clone();
            oo.scale_keys = cfg.camera.protocol.clone();
            (
                crate::ptz::url::open(&url, &oo, clock_arc.clone())?,
                Some(emu),
            )
        }
    };
    let protocol = raw_camera.protocol().to_string();
    let worker = PtzWorker::new(
        Limited::new(raw_camera, limits, clock_arc),
        WorkerParams {
            poll_interval_s: cfg.camera.poll_interval_s,
            head_model: cfg.camera.head_model(),
            setup: cfg.camera.setup,
            ..WorkerParams::default()
        },
    );
    Ok(Link {
        head,
        worker,
        emulator,
        protocol,
    })
}

/// The evaluation's chains, fed the pipeline's detections: every report row but the one that
/// feeds the outputs (the pipeline's own), the traditional detector in shadow with BW 1 Hz, and
/// the CNN's unrefined ellipse.
struct Evaluation {
    rows: usize,
    chains: Vec<Option<Localiser>>,
    baseline: Localiser,
    unrefined: Localiser,
    shadow: Option<Box<dyn Detector>>,
}

impl Evaluation {
    /// The chains, and the localiser of the output row for the pipeline (seeded as that row).
    fn new(o: &SimOptions) -> Result<(Evaluation, Localiser), SimError> {
        let cfg = &o.config;
        let lp = crate::pipeline::localiser_params(cfg, o.width, o.height, o.fps);
        let rows = report_rows();
        let out_row = rows
            .iter()
            .position(|r| r.1 == o.output_filter && r.2 == DirectionModel::Rotation)
            .unwrap_or(0);
        let mut chains = Vec::new();
        let mut own = None;
        for (k, (_, filter, dir, hfov)) in rows.iter().enumerate() {
            let mut p = lp.clone();
            p.direction = *dir;
            p.hfov_source = *hfov;
            let l = Localiser::new(p, *filter, o.seed.wrapping_add(k as u64 * 7919))?;
            if k == out_row {
                own = Some(l);
                chains.push(None);
            } else {
                chains.push(Some(l));
            }
        }
        // The baseline detector runs in shadow on the same ROIs when it is not the one driving.
        let shadow = match o.detector {
            DetectorChoice::Traditional => None,
            DetectorChoice::Cnn => Some(crate::detect::build(
                DetectorChoice::Traditional,
                &cfg.detect,
            )?),
        };
        let e = Evaluation {
            rows: rows.len(),
            chains,
            baseline: Localiser::new(lp.clone(), RangeFilter::Butterworth, o.seed)?,
            unrefined: Localiser::new(lp, RangeFilter::ApfEccentric, o.seed)?,
            shadow,
        };
        Ok((e, own.expect("the output row exists")))
    }

    /// Every chain's estimate for one processed frame (the pipeline's `step` in its own row);
    /// the shadow detector's answer on the same ROIs.
    fn update(
        &mut self,
        frame: &Frame,
        pose: &PtzPose,
        step: &crate::pipeline::Step,
        rec: &mut FrameRecord,
    ) {
        let t = frame.t_s;
        let detection = step.detection;
        let unrefined = detection.and_then(|d| d.network_answer());
        let shadow_detection = self
            .shadow
            .as_mut()
            .and_then(|s| search::detect_in_rois(s.as_mut(), &frame.image, &step.rois));
        for (i, chain) in self.chains.iter_mut().enumerate() {
            rec.estimates[i] = match chain {
                Some(c) => c.update(t, pose, detection.as_ref()),
                None => step.estimate,
            };
        }
        let base_det = if self.shadow.is_some() {
            shadow_detection.as_ref()
        } else {
            detection.as_ref()
        };
        rec.estimates[self.rows] = self.baseline.update(t, pose, base_det);
        rec.estimates[self.rows + 1] =
            self.unrefined
                .update(t, pose, unrefined.or(detection).as_ref());
        rec.detection = detection;
        rec.unrefined_detection = unrefined;
        rec.shadow_detection = shadow_detection;
    }
}

/// A frame's record before processing: its time and the truth.
fn blank_record(k: u64, t_s: f64, truth_m: Vec3, mode: Mode, chains: usize) -> FrameRecord {
    FrameRecord {
        index: k,
        t_s,
        processed: false,
        mode,
        pose: None,
        true_pan_rad: 0.0,
        true_tilt_rad: 0.0,
        true_hfov_rad: 0.0,
        truth_m,
        truth_px: None,
        windows: 0,
        detection: None,
        unrefined_detection: None,
        shadow_detection: None,
        reset_counter: 0,
        estimates: vec![None; chains],
        pipeline_wall_s: 0.0,
        render_wall_s: 0.0,
    }
}

/// The head's true state at the exposure's middle into the record.
fn record_truth(rec: &mut FrameRecord, h: &crate::ptz::virtual_ptz::HeadState) {
    rec.true_pan_rad = h.pan_rad;
    rec.true_tilt_rad = h.tilt_rad;
    rec.true_hfov_rad = h.hfov_rad;
}

/// The frame exposed at `t_exp` (frame `k`), rendered from the head's and the robot's true motion
/// over the exposure; the truth goes into `rec` (the simulator may read it; the pipeline may not).
fn render_frame(
    scenario: &Scenario,
    o: &SimOptions,
    renderer: &Renderer,
    head: &VirtualPtz,
    k: u64,
    t_exp: f64,
    rec: &mut FrameRecord,
) -> RgbImage {
    let scene = renderer.config();
    let exposure = scene.exposure_s;
    let t_traj = scenario.trajectory.start_s() + t_exp;
    // The true camera: its mount and pan zero (the scene turned into the head's frame: the
    // robot's position; its attitude and the backdrop are left as they are, a few degrees at
    // most), its lens.
    let (mount, lens) = match &o.camera_truth {
        Some(t) => (t.mount, t.lens),
        None => (
            crate::lens::Mount::default(),
            crate::lens::LensAt::default(),
        ),
    };
    let view = |h: &crate::ptz::virtual_ptz::HeadState| CameraView {
        pan: h.pan_rad,
        tilt: h.tilt_rad,
        hfov: h.hfov_rad,
        width: o.width as f64,
        height: o.height as f64,
    };
    let hm = head.true_state_at(t_exp);
    let v0 = view(&head.true_state_at(t_exp - exposure / 2.0));
    let v1 = view(&head.true_state_at(t_exp + exposure / 2.0));
    let vm = view(&hm);
    record_truth(rec, &hm);
    let ring_m = scene.ring_diameter_m;
    rec.truth_px = vm
        .project(mount.level_to_head(rec.truth_m))
        .map(|(u, v, depth)| {
            let (u, v) = lens.to_observed_px(u, v, vm.focal(), vm.width, vm.height);
            (u, v, ring_m * vm.focal() / depth.max(1e-6))
        });
    let mut r0 = robot_pose(scenario, t_traj - exposure / 2.0);
    let mut r1 = robot_pose(scenario, t_traj + exposure / 2.0);
    r0.position = mount.level_to_head(r0.position);
    r1.position = mount.level_to_head(r1.position);
    if o.marker_hidden_s
        .is_some_and(|(a, b)| (a..b).contains(&t_exp))
    {
        // Out of sight: behind the camera, in no view (the estimate's truth stays the path's).
        r0.position = [-1000.0, 0.0, 0.0];
        r1.position = r0.position;
        rec.truth_px = None;
    }
    let tr = Instant::now();
    let image = renderer.render_through(k, &v0, &v1, &r0, &r1, head.lens().exposure_gain(), &lens);
    rec.render_wall_s = tr.elapsed().as_secs_f64();
    image
}

/// Seconds of PTZ traffic before the first frame (see [`run`]).
pub const START_LEAD_S: f64 = 2.0;

/// Runs a scenario; `progress(done, total)` is called after each frame.
///
/// Frames are exposed at k/fps and reach the pipeline `video_latency_s` later; the pipeline takes
/// the newest when it is free (a frame that arrives while it is busy past the next one's arrival
/// is replaced), its processing time modelled per ROI.
pub fn run(
    scenario: &Scenario,
    o: &SimOptions,
    mut progress: impl FnMut(u64, u64),
) -> Result<SimRun, SimError> {
    let total = frame_count(scenario, o)?;
    let period = 1.0 / o.fps;
    let video_latency_s = o
        .camera_truth
        .as_ref()
        .map_or(o.video_latency_s, |t| t.video_latency_s);
    // The service is up before the flight starts: the PTZ link's first transactions (the start's
    // stop and zoom-out, the camera set-up: 2 s at most at the Panasonic's pacing, queries
    // between) run in the START_LEAD_S before the first frame.
    let clock = ManualClock::new(-START_LEAD_S);
    let Link {
        head,
        mut worker,
        emulator,
        protocol,
    } = open_link(scenario, o, &clock)?;
    let cfg = &o.config;
    let mut controller = Controller::new(cfg.controller, cfg.zoom.clone(), o.width, o.height)?;
    controller.set_command_period(worker.command_period_s());
    let mut scene = SceneConfig::for_scene(scenario.backdrop, scenario.lighting);
    scene.width = o.width;
    scene.height = o.height;
    let renderer = Renderer::new(scene, o.seed);
    let detector = crate::detect::build(o.detector, &cfg.detect)?;
    let (mut eval, own) = Evaluation::new(o)?;
    let mut pipeline = Pipeline::new(controller, detector, own, period);
    let summary = pipeline.summary();
    let chains = eval.rows + 2;

    let mut io_wall_max = 0.0_f64;
    let mut run_io = |worker: &mut PtzWorker<_>, until: f64| {
        let tio = Instant::now();
        worker.run_until(&clock, until);
        io_wall_max = io_wall_max.max(tio.elapsed().as_secs_f64());
    };
    let mut frames = Vec::with_capacity(total as usize);
    let mut saved = Vec::new();
    for cmd in pipeline.start() {
        worker.submit(cmd);
    }
    run_io(&mut worker, 0.0);
    let mut busy_until = 0.0_f64;
    for k in 0..total {
        let t_exp = k as f64 * period;
        let arrive = t_exp + video_latency_s;
        let start = arrive.max(busy_until);
        let truth = scenario
            .trajectory
            .position(scenario.trajectory.start_s() + t_exp);
        let mut rec = blank_record(k, t_exp, truth, pipeline.controller().mode(), chains);
        if start >= arrive + period {
            // Busy past the next frame's arrival: this one is replaced by the newer frame.
            clock.set(clock.now().max(arrive));
            record_truth(&mut rec, &head.true_state_at(t_exp));
            frames.push(rec);
            progress(k + 1, total);
            continue;
        }
        if let Some((a, b)) = o.ptz_outage_s {
            let silent = (a..b).contains(&t_exp);
            if head.faults().silent != silent {
                head.set_faults(PtzFaults {
                    silent,
                    ..head.faults()
                });
            }
        }
        // The PTZ worker's transactions up to the moment processing starts.
        run_io(&mut worker, start);
        clock.set(start);
        let image = render_frame(scenario, o, &renderer, &head, k, t_exp, &mut rec);

        // ---- the pipeline: pixels and replies only from here ----
        let tp = Instant::now();
        // The pipeline knows when the frame arrived, not when it was exposed: it takes the
        // configured video latency off (the simulator's true one is `video_latency_s`).
        let Some(pose) = worker.pose_at(arrive - o.config.camera.video_latency_s) else {
            // No position reply yet (a paced camera's first ones are its start commands): the
            // frame waits, as in the appliance, rather than being read with a made-up pose.
            frames.push(rec);
            progress(k + 1, total);
            continue;
        };
        let frame = Frame {
            index: k,
            t_s: t_exp,
            image: image.into(),
        };
        let step = pipeline.step(&frame, &pose);
        busy_until = start + o.cost_per_frame_s + o.cost_per_window_s * step.rois.len() as f64;
        clock.set(busy_until);
        for cmd in step.commands.iter() {
            // A lost command is not fatal: the next frame sends a fresh one.
            worker.submit(*cmd);
        }
        run_io(&mut worker, busy_until);
        eval.update(&frame, &pose, &step, &mut rec);
        rec.pipeline_wall_s = tp.elapsed().as_secs_f64();
        // ---- end of the pipeline ----

        rec.processed = true;
        rec.mode = step.mode;
        rec.reset_counter = step.reset_counter;
        rec.pose = Some(pose);
        rec.windows = step.rois.len();
        if o.keep_frames {
            let mut image = frame.image.into_rgb();
            if o.overlay {
                draw_overlay(&mut image, &step.rois, &rec);
            }
            saved.push((k, image));
        }
        frames.push(rec);
        progress(k + 1, total);
    }
    for cmd in pipeline.stop() {
        worker.submit(cmd);
    }
    let end = clock.now() + 1.0;
    run_io(&mut worker, end);
    let ptz = PtzRunStats {
        protocol,
        worker: worker.state.stats.clone(),
        emulator_requests: emulator.as_ref().map(|e| e.stats().requests),
        emulator_paced_out: emulator.as_ref().map(|e| e.stats().paced_out),
    };
    drop(emulator);
    let mut names: Vec<String> = report_rows().iter().map(|r| r.0.to_string()).collect();
    names.push("traditional + BW 1 Hz".into());
    names.push("APF |φ|·ecc, unrefined".into());
    Ok(SimRun {
        scenario: scenario.name.clone(),
        options: o.clone(),
        rows: names,
        frames,
        saved_frames: saved,
        ptz,
        pipeline: summary,
        ptz_io_wall_max_s: io_wall_max,
    })
}
