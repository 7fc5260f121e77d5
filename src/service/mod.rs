//! `ptzloc run`: the appliance service.
//!
//! Threads (named, so `top -H` and the journal tell them apart):
//! - `capture`: the frame source → a one-frame slot (newest wins);
//! - `pipeline`: detect → control → estimate on the newest frame (stages `detect`, `control`,
//!   `estimate`, each with its own heartbeat);
//! - `ptz`: the PTZ worker (commands and position queries; never blocks the pipeline);
//! - `output`: trajectory log, UDP, MAVLink, the status board, `--record`;
//! - `status`: the status page's HTTP server;
//! - the main thread: systemd notifications (`READY=1`, `STATUS=`, `WATCHDOG=1` only while every
//!   stage's loop keeps turning, `STOPPING=1`), signals, the clean stop.

pub mod health;
pub mod log;

use crate::capture::{CaptureError, FrameSource};
use crate::clock::{Clock, MonotonicClock};
use crate::config::{Config, DetectorKind, SourceConfig};
use crate::control::{Controller, Mode};
use crate::detect::cnn::CnnDetector;
use crate::detect::traditional::TraditionalDetector;
use crate::detect::Detector;
use crate::estimate::localiser::{Localiser, LocaliserParams};
use crate::output::mavlink::MavlinkSink;
use crate::output::status::{FrameView, ServiceState, StageState, StatusBoard, StatusServer};
use crate::output::trajlog::TrajectoryLog;
use crate::output::udp::UdpSink;
use crate::output::{Record, RecordInput};
use crate::ptz::limiter::{Limited, Limits};
use crate::ptz::worker::{ThreadedWorker, WorkerParams};
use crate::ptz::PtzCamera;
use crate::types::{Detection, Frame, PtzPose, Roi};
use health::Health;
use log::Level;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

/// The stages the watchdog watches.
pub const STAGES: [&str; 5] = ["capture", "detect", "control", "estimate", "output"];

/// Errors that end the service before or while starting.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// The configuration asks for something this box or build cannot do (exit 78).
    #[error("{0}")]
    Config(String),
    /// Starting failed (a port in use, a folder that cannot be written): exit 1, systemd retries.
    #[error("{0}")]
    Start(String),
}

/// Options from the command line.
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    /// Write frames (JPEG) and `frames.jsonl` here (`--record DIR`).
    pub record: Option<PathBuf>,
    /// When the process started (for the time-to-ready figure).
    pub process_start: Option<Instant>,
}

/// What a run did, for the last log line and for tests.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct RunSummary {
    pub ready_after_s: f64,
    pub first_frame_after_s: Option<f64>,
    pub frames: u64,
    pub estimates: u64,
    pub log_lines: u64,
    pub stop_took_s: f64,
    pub peak_rss_mib: Option<f64>,
}

/// Peak resident memory of this process (Linux `VmHWM`), MiB.
pub fn peak_rss_mib() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

fn notify(states: &[sd_notify::NotifyState]) {
    if let Err(e) = sd_notify::notify(states) {
        log::log_keyed(
            Level::Warning,
            "notify",
            &format!("cannot notify systemd: {e}"),
        );
    }
}

/// A frame and the pose recorded with it (replays carry their own).
struct Slot {
    frame: Mutex<Option<(Frame, Option<PtzPose>)>>,
    ready: Condvar,
    dropped: AtomicU64,
}

impl Slot {
    fn put(&self, f: Frame, pose: Option<PtzPose>) {
        let mut g = self.frame.lock().unwrap_or_else(|e| e.into_inner());
        if g.replace((f, pose)).is_some() {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
        self.ready.notify_one();
    }
    fn is_full(&self) -> bool {
        self.frame
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .is_some()
    }
    fn take(&self, timeout: Duration) -> Option<(Frame, Option<PtzPose>)> {
        let g = self.frame.lock().unwrap_or_else(|e| e.into_inner());
        let (mut g, _) = self
            .ready
            .wait_timeout_while(g, timeout, |f| f.is_none())
            .unwrap_or_else(|e| e.into_inner());
        g.take()
    }
}

/// Replays a recording at its own pace, re-timed onto this process's clock.
struct Paced {
    inner: crate::capture::files::FilesSource,
    clock: Arc<dyn Clock>,
    offset: Option<f64>,
    pending: Option<Frame>,
}

impl FrameSource for Paced {
    fn next_frame(&mut self, timeout: Duration) -> Result<Option<Frame>, CaptureError> {
        let f = match self.pending.take() {
            Some(f) => f,
            None => match self.inner.next_frame(timeout)? {
                Some(f) => f,
                None => return Ok(None),
            },
        };
        let now = self.clock.now();
        let offset = *self.offset.get_or_insert(now - f.t_s);
        let due = f.t_s + offset;
        if due > now + timeout.as_secs_f64() {
            self.clock.sleep_until(now + timeout.as_secs_f64());
            self.pending = Some(f);
            return Ok(None);
        }
        self.clock.sleep_until(due);
        Ok(Some(Frame { t_s: due, ..f }))
    }
    fn status(&self) -> String {
        self.inner.status()
    }
    fn pose(&self) -> Option<PtzPose> {
        if self.pending.is_some() {
            None
        } else {
            self.inner.pose()
        }
    }
}

/// What the pipeline hands to the outputs for each processed frame.
struct Processed {
    index: u64,
    t_s: f64,
    image: Arc<crate::types::RgbImage>,
    detection: Option<Detection>,
    rois: Vec<Roi>,
    pose: PtzPose,
    mode: Mode,
    estimate: Option<crate::estimate::localiser::Estimate>,
    reset_counter: u8,
}

/// Shared counters and flags.
#[derive(Default)]
struct Shared {
    stop: AtomicBool,
    source_ended: AtomicBool,
    frames: AtomicU64,
    estimates: AtomicU64,
    log_lines: AtomicU64,
    first_frame_s: Mutex<Option<f64>>,
    fps: Mutex<f64>,
    mode: Mutex<Option<Mode>>,
    zoom_state: Mutex<Option<u8>>,
    source_status: Mutex<String>,
}

/// A stuck stage for fault runs: sleeps through the configured window once (no beats meanwhile).
fn maybe_hang(cfg: &Config, stage: &str, clock: &dyn Clock, done: &mut bool, stop: &AtomicBool) {
    if *done {
        return;
    }
    if let SourceConfig::Sim { faults, .. } = &cfg.source {
        if let Some((s, a, d)) = &faults.hang {
            let now = clock.now();
            if s == stage && now >= *a && now < a + d {
                *done = true;
                log::log(
                    Level::Warning,
                    &format!(
                        "fault injection: stage {stage} hangs for {:.1} s",
                        a + d - now
                    ),
                );
                while clock.now() < a + d && !stop.load(Ordering::Relaxed) {
                    std::thread::sleep(Duration::from_millis(20));
                }
            }
        }
    }
}

fn make_detector(cfg: &Config) -> Result<Box<dyn Detector>, ServiceError> {
    let d = &cfg.detect;
    match d.detector {
        DetectorKind::Traditional => TraditionalDetector::new(d.traditional.clone())
            .map(|d| Box::new(d) as Box<dyn Detector>)
            .map_err(|e| ServiceError::Config(e.to_string())),
        DetectorKind::Cnn => CnnDetector::new(d.cnn.clone())
            .map(|d| Box::new(d) as Box<dyn Detector>)
            .map_err(|e| ServiceError::Config(e.to_string())),
    }
}

type Built = (
    Box<dyn FrameSource>,
    Option<Box<dyn PtzCamera>>,
    Option<crate::ptz::emulator::Emulator>,
    (u32, u32, f64),
    Limits,
    String,
);

/// The frame source and the camera the configuration names.
fn build_source(cfg: &Config, clock: Arc<dyn Clock>) -> Result<Built, ServiceError> {
    let zoom_states = cfg.zoom.hfov_rad.len();
    let open_url = |url: &str| -> Result<Box<dyn PtzCamera>, ServiceError> {
        let u = crate::ptz::url::CameraUrl::parse(url)
            .map_err(|e| ServiceError::Config(format!("[camera] url = {url}: {e}")))?;
        let mut o = crate::ptz::url::OpenOptions::new(zoom_states);
        o.timeout_s = Some(cfg.camera.timeout_s);
        o.position_age_s = Some(cfg.camera.position_age_s);
        crate::ptz::url::open(&u, &o, clock.clone())
            .map_err(|e| ServiceError::Start(format!("camera {url}: {e}")))
    };
    match &cfg.source {
        SourceConfig::Sim {
            scenario,
            seed,
            fps,
            width,
            height,
            repeat,
            faults,
        } => {
            let sc = crate::sim::scenario::Scenario::builtin(scenario, *seed)
                .map_err(|e| ServiceError::Config(e.to_string()))?;
            let live = crate::sim::live::LiveSim::new(
                sc,
                *seed,
                *fps,
                *width,
                *height,
                *repeat,
                faults.clone(),
                cfg.zoom.clone(),
                clock.clone(),
            );
            let head = live.head();
            let hp = head.params();
            let limits = Limits {
                pan_rad: hp.pan_limits_rad,
                tilt_rad: hp.tilt_limits_rad,
                max_rate_rad_s: hp.max_rate_rad_s,
                ..Limits::default()
            };
            let (camera, emulator, name): (Box<dyn PtzCamera>, _, String) = match cfg
                .camera
                .url
                .strip_prefix("emulated:")
            {
                None => (Box::new(head), None, "simulated head (in-process)".into()),
                Some(p) => {
                    use crate::ptz::emulator::{EmulatedProtocol as P, Emulator, EmulatorConfig};
                    let proto = match p {
                        "panasonic" => P::Panasonic,
                        "visca-udp" => P::ViscaUdp,
                        _ => P::ViscaTcp,
                    };
                    let listen = "127.0.0.1:0".parse().expect("literal address");
                    let emu =
                        Emulator::start(EmulatorConfig::new(proto, listen, zoom_states), head)
                            .map_err(|e| ServiceError::Start(format!("camera emulator: {e}")))?;
                    let url = emu.url();
                    (
                        open_url(&url)?,
                        Some(emu),
                        format!("simulated head behind {url}"),
                    )
                }
            };
            Ok((
                Box::new(live),
                Some(camera),
                emulator,
                (*width, *height, *fps),
                limits,
                name,
            ))
        }
        SourceConfig::Files { path, fps, .. } => {
            let files = crate::capture::files::FilesSource::open(path, *fps)
                .map_err(|e| ServiceError::Config(format!("[source] path: {e}")))?;
            let first = files.entries()[0].path.clone();
            let (w, h) = image::image_dimensions(&first)
                .map_err(|e| ServiceError::Config(format!("{}: {e}", first.display())))?;
            let src = Paced {
                inner: files,
                clock,
                offset: None,
                pending: None,
            };
            // A replay carries its own poses; the camera is not driven.
            Ok((
                Box::new(src),
                None,
                None,
                (w, h, *fps),
                Limits::default(),
                "none (replaying recorded poses)".into(),
            ))
        }
        #[cfg(feature = "v4l2")]
        SourceConfig::V4l2 {
            device,
            width,
            height,
            fps,
            format,
        } => {
            let mut p = crate::capture::v4l2::V4l2Params::new(device.clone());
            p.width = *width;
            p.height = *height;
            p.fps = *fps;
            p.format = format
                .as_deref()
                .and_then(crate::capture::convert::PixelFormat::parse);
            let src = crate::capture::v4l2::V4l2Source::new(p, clock.clone());
            let url = cfg.camera.url.clone();
            Ok((
                Box::new(src),
                Some(open_url(&url)?),
                None,
                (*width, *height, *fps as f64),
                Limits::default(),
                url,
            ))
        }
        #[cfg(not(feature = "v4l2"))]
        SourceConfig::V4l2 { device, .. } => Err(ServiceError::Config(format!(
            "[source] kind = \"v4l2\" ({}): this ptzloc was built without V4L2 support \
             (cargo feature `v4l2`; the Debian package has it); use kind = \"files\" or \"sim\"",
            device.display()
        ))),
    }
}

/// Writes `--record DIR`: frames as JPEG and one `frames.jsonl` line per frame (time and pose),
/// the format [`crate::capture::files`] replays.
struct Recorder {
    dir: PathBuf,
    index: std::fs::File,
}

impl Recorder {
    fn open(dir: &std::path::Path) -> Result<Self, ServiceError> {
        std::fs::create_dir_all(dir.join("frames"))
            .map_err(|e| ServiceError::Start(format!("--record {}: {e}", dir.display())))?;
        let index = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(dir.join("frames.jsonl"))
            .map_err(|e| ServiceError::Start(format!("--record {}: {e}", dir.display())))?;
        Ok(Recorder {
            dir: dir.to_path_buf(),
            index,
        })
    }
    fn write(&mut self, p: &Processed) -> std::io::Result<()> {
        use std::io::Write;
        let name = format!("frames/{:06}.jpg", p.index);
        let f = std::fs::File::create(self.dir.join(&name))?;
        let mut w = std::io::BufWriter::new(f);
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut w, 90)
            .encode_image(p.image.as_ref())
            .map_err(std::io::Error::other)?;
        w.flush()?;
        let line = serde_json::json!({
            "file": name, "t_mono_s": p.t_s, "index": p.index,
            "pan_rad": p.pose.pan_rad, "tilt_rad": p.pose.tilt_rad, "zoom_pos": p.pose.zoom_pos,
        });
        // The image first, then its index line: a cut never indexes a missing frame.
        writeln!(self.index, "{line}")
    }
}

/// Runs the service until SIGTERM/SIGINT (or the end of a finite source).
pub fn run(cfg: Config, opts: RunOptions) -> Result<RunSummary, ServiceError> {
    let process_start = opts.process_start.unwrap_or_else(Instant::now);
    let clock: Arc<dyn Clock> = Arc::new(MonotonicClock::new());
    let shared = Arc::new(Shared::default());
    let stop_signal = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
        signal_hook::flag::register(sig, stop_signal.clone())
            .map_err(|e| ServiceError::Start(format!("signal handler: {e}")))?;
    }
    log::log(
        Level::Info,
        &format!(
            "ptzloc {} starting: source {}, camera {}, detector {:?}",
            env!("CARGO_PKG_VERSION"),
            cfg.source.kind(),
            cfg.camera.url,
            cfg.detect.detector
        ),
    );
    let t_model = Instant::now();
    let mut detector = make_detector(&cfg)?;
    log::log(
        Level::Info,
        &format!("detector ready in {:.2} s", t_model.elapsed().as_secs_f64()),
    );

    // Outputs are opened before anything moves, so a bad folder or port fails the start.
    let log_out = match &cfg.output.log {
        Some(l) => {
            let t =
                TrajectoryLog::open(&l.dir, l.max_bytes, l.keep, l.flush_interval_s, clock.now())
                    .map_err(|e| ServiceError::Start(format!("trajectory log: {e}")))?;
            if t.recovered_bytes > 0 {
                log::log(
                    Level::Warning,
                    &format!(
                        "{}: cut a torn last line ({} bytes) left by a power loss",
                        t.path().display(),
                        t.recovered_bytes
                    ),
                );
            }
            Some(t)
        }
        None => None,
    };
    let udp = match cfg.output.udp {
        Some(a) => Some(UdpSink::open(a).map_err(|e| ServiceError::Start(e.to_string()))?),
        None => None,
    };
    let mav = match &cfg.output.mavlink {
        Some(m) => Some(MavlinkSink::open(m).map_err(|e| ServiceError::Start(e.to_string()))?),
        None => None,
    };
    let recorder = match &opts.record {
        Some(d) => Some(Recorder::open(d)?),
        None => None,
    };
    let board = StatusBoard::default();
    let status_server = match &cfg.status {
        Some(s) => {
            let srv = StatusServer::start(s.listen, board.clone(), s.jpeg_quality)
                .map_err(|e| ServiceError::Start(e.to_string()))?;
            log::log(Level::Info, &format!("status page on http://{}/", srv.addr));
            Some(srv)
        }
        None => None,
    };

    let (mut source, camera, emulator, (width, height, fps), limits, camera_name) =
        build_source(&cfg, clock.clone())?;
    let replay = matches!(cfg.source, SourceConfig::Files { .. });
    let worker = match camera {
        Some(c) => {
            let limited = Limited::new(c, limits, clock.clone());
            Some(Arc::new(
                ThreadedWorker::spawn(
                    Box::new(limited),
                    clock.clone(),
                    WorkerParams {
                        poll_interval_s: cfg.camera.poll_interval_s,
                        head_model: cfg.camera.head_model(),
                        ..WorkerParams::default()
                    },
                )
                .map_err(|e| ServiceError::Start(format!("PTZ thread: {e}")))?,
            ))
        }
        None => None,
    };
    let mut controller = Controller::new(cfg.controller, cfg.zoom.clone(), width, height)
        .map_err(|e| ServiceError::Config(e.to_string()))?;
    if let Some(w) = &worker {
        controller.set_command_period(w.command_period_s());
    }
    let mut lp = LocaliserParams::paper(width as f64, height as f64, fps);
    lp.zoom_table = cfg.zoom.clone();
    lp.marker_diameter_m = cfg.marker_diameter_m;
    lp.lambda = cfg.filter.lambda_m_per_rad;
    lp.sigma_min = cfg.filter.sigma_min_m;
    lp.pf.n = cfg.filter.particles;
    let mut localiser =
        Localiser::new(lp, cfg.filter.kind, 1).map_err(|e| ServiceError::Config(e.to_string()))?;

    let health = Health::new(&STAGES, clock.clone(), cfg.service.stall_timeout_s);
    let slot = Arc::new(Slot {
        frame: Mutex::new(None),
        ready: Condvar::new(),
        dropped: AtomicU64::new(0),
    });
    let cfg = Arc::new(cfg);

    // ---- capture ----
    let capture = {
        let (sh, slot, health, clock, cfg) = (
            shared.clone(),
            slot.clone(),
            health.clone(),
            clock.clone(),
            cfg.clone(),
        );
        std::thread::Builder::new()
            .name("capture".into())
            .spawn(move || {
                let mut hung = false;
                let mut quiet_since = clock.now();
                let mut errors = 0u64;
                while !sh.stop.load(Ordering::Relaxed) {
                    health.beat("capture");
                    maybe_hang(&cfg, "capture", clock.as_ref(), &mut hung, &sh.stop);
                    match source.next_frame(Duration::from_millis(200)) {
                        Ok(Some(f)) => {
                            quiet_since = clock.now();
                            let pose = source.pose();
                            // A replay hands over every frame (the pipeline sets the pace when it
                            // is slower than the recording); a live source keeps only the newest.
                            if replay {
                                while slot.is_full() && !sh.stop.load(Ordering::Relaxed) {
                                    health.beat("capture");
                                    std::thread::sleep(Duration::from_millis(2));
                                }
                            }
                            slot.put(f, pose);
                            health.stage("capture").set_note("");
                        }
                        Ok(None) => {
                            let quiet = clock.now() - quiet_since;
                            if quiet > 1.0 {
                                let msg = format!("no frame for {quiet:.0} s");
                                log::log_keyed(
                                    Level::Warning,
                                    "capture-quiet",
                                    &format!("capture: {msg} ({})", source.status()),
                                );
                                health.stage("capture").set_note(msg);
                            }
                        }
                        Err(CaptureError::Ended(what)) => {
                            log::log(Level::Notice, &format!("capture: {what}: no more frames"));
                            sh.source_ended.store(true, Ordering::Relaxed);
                            break;
                        }
                        Err(e) => {
                            errors += 1;
                            log::log_keyed(
                                Level::Warning,
                                "capture-error",
                                &format!("capture: {e} ({errors} frames lost so far)"),
                            );
                        }
                    }
                    *sh.source_status.lock().unwrap_or_else(|e| e.into_inner()) = source.status();
                }
            })
            .map_err(|e| ServiceError::Start(format!("capture thread: {e}")))?
    };

    // ---- pipeline: detect → control → estimate ----
    let (out_tx, out_rx) = mpsc::channel::<Processed>();
    let pipeline = {
        let (sh, slot, health, clock, cfg, worker) = (
            shared.clone(),
            slot.clone(),
            health.clone(),
            clock.clone(),
            cfg.clone(),
            worker.clone(),
        );
        std::thread::Builder::new()
            .name("pipeline".into())
            .spawn(move || {
                // A replay has no camera: its commands go nowhere.
                let submit = |cmds: Vec<crate::ptz::PtzCommand>| {
                    if let Some(w) = &worker {
                        cmds.into_iter().for_each(|c| w.submit(c));
                    }
                };
                if cfg.camera.stop_at_start {
                    submit(controller.start());
                }
                let beat_all = |h: &Health| {
                    for s in ["detect", "control", "estimate"] {
                        h.beat(s);
                    }
                };
                let mut hung = [false; 3];
                let mut last_t: Option<f64> = None;
                let mut ever_tracked = false;
                let mut last_mode = controller.mode();
                let mut reset_counter = 0u8;
                let mut fps_ema = 0.0f64;
                while !sh.stop.load(Ordering::Relaxed) {
                    beat_all(&health);
                    let Some((frame, recorded_pose)) = slot.take(Duration::from_millis(200)) else {
                        continue;
                    };
                    if frame.image.width() != width || frame.image.height() != height {
                        log::log_keyed(
                            Level::Warning,
                            "frame-size",
                            &format!(
                                "frame {}: {}x{} where {width}x{height} was negotiated: dropped",
                                frame.index,
                                frame.image.width(),
                                frame.image.height()
                            ),
                        );
                        continue;
                    }
                    let pose = recorded_pose
                        .or_else(|| worker.as_ref().and_then(|w| w.pose_at(frame.t_s)));
                    let Some(pose) = pose else {
                        log::log_keyed(
                            Level::Warning,
                            "no-pose",
                            "no PTZ position yet: frames wait for the camera's first reply",
                        );
                        continue;
                    };
                    let dt = last_t
                        .map(|t| (frame.t_s - t).clamp(1e-3, 1.0))
                        .unwrap_or(1.0 / fps);
                    last_t = Some(frame.t_s);
                    fps_ema = if fps_ema == 0.0 {
                        1.0 / dt
                    } else {
                        0.9 * fps_ema + 0.1 / dt
                    };

                    maybe_hang(&cfg, "detect", clock.as_ref(), &mut hung[0], &sh.stop);
                    let rois = controller.plan(frame.t_s, &pose);
                    let detection = crate::sim::runner::detect_with_second_look(
                        detector.as_mut(),
                        &frame.image,
                        &rois,
                        &controller,
                        Some(&pose),
                    )
                    .map(|(d, _, _)| d);
                    health.beat("detect");

                    maybe_hang(&cfg, "control", clock.as_ref(), &mut hung[1], &sh.stop);
                    submit(controller.update(frame.t_s, detection.as_ref(), &pose, dt));
                    health.beat("control");
                    let mode = controller.mode();
                    if mode == Mode::Track && last_mode == Mode::Search {
                        if ever_tracked {
                            reset_counter = reset_counter.wrapping_add(1);
                            log::log(Level::Notice, "marker re-acquired");
                        } else {
                            log::log(Level::Notice, "marker acquired");
                        }
                        ever_tracked = true;
                    } else if mode == Mode::Search && last_mode == Mode::Track {
                        log::log(Level::Notice, "marker lost: searching");
                    }
                    last_mode = mode;

                    maybe_hang(&cfg, "estimate", clock.as_ref(), &mut hung[2], &sh.stop);
                    let estimate = localiser.update(frame.t_s, &pose, detection.as_ref());
                    health.beat("estimate");

                    let n = sh.frames.fetch_add(1, Ordering::Relaxed) + 1;
                    if n == 1 {
                        *sh.first_frame_s.lock().unwrap_or_else(|e| e.into_inner()) =
                            Some(process_start.elapsed().as_secs_f64());
                    }
                    *sh.fps.lock().unwrap_or_else(|e| e.into_inner()) = fps_ema;
                    *sh.mode.lock().unwrap_or_else(|e| e.into_inner()) = Some(mode);
                    *sh.zoom_state.lock().unwrap_or_else(|e| e.into_inner()) =
                        Some(pose.zoom_state);
                    let p = Processed {
                        index: frame.index,
                        t_s: frame.t_s,
                        image: Arc::new(frame.image),
                        detection,
                        rois,
                        pose,
                        mode,
                        estimate,
                        reset_counter,
                    };
                    if out_tx.send(p).is_err() {
                        break;
                    }
                }
                // Rate commands are never left running.
                submit(controller.stop());
            })
            .map_err(|e| ServiceError::Start(format!("pipeline thread: {e}")))?
    };

    // ---- outputs ----
    let output = {
        let (sh, health, clock, cfg, board) = (
            shared.clone(),
            health.clone(),
            clock.clone(),
            cfg.clone(),
            board.clone(),
        );
        let (mut log_out, mut udp, mut mav, mut recorder) = (log_out, udp, mav, recorder);
        std::thread::Builder::new()
            .name("output".into())
            .spawn(move || {
                let mut hung = false;
                loop {
                    health.beat("output");
                    let msg = out_rx.recv_timeout(Duration::from_millis(100));
                    let now = clock.now();
                    match msg {
                        Ok(p) => {
                            maybe_hang(&cfg, "output", clock.as_ref(), &mut hung, &sh.stop);
                            if let Some(e) = &p.estimate {
                                let wall = crate::output::wall_time(
                                    e.t_s,
                                    clock.now(),
                                    std::time::SystemTime::now(),
                                );
                                let rec = Record::new(
                                    &cfg.site,
                                    RecordInput {
                                        estimate: e,
                                        pose: &p.pose,
                                        frame_index: p.index,
                                        mode: p.mode,
                                        wall,
                                        reset_counter: p.reset_counter,
                                    },
                                );
                                if let Some(l) = log_out.as_mut() {
                                    match l.write(&rec, now) {
                                        Ok(()) => {
                                            sh.log_lines.fetch_add(1, Ordering::Relaxed);
                                        }
                                        Err(e) => log::log_keyed(
                                            Level::Error,
                                            "log-write",
                                            &format!("trajectory log: {e}"),
                                        ),
                                    }
                                }
                                if let Some(u) = udp.as_mut() {
                                    u.send(&rec);
                                }
                                if let Some(m) = mav.as_mut() {
                                    m.send_record(&rec);
                                }
                                sh.estimates.fetch_add(1, Ordering::Relaxed);
                                board.set_estimate(Some(rec));
                            }
                            if let Some(r) = recorder.as_mut() {
                                if let Err(e) = r.write(&p) {
                                    log::log_keyed(
                                        Level::Error,
                                        "record",
                                        &format!("--record: {e}"),
                                    );
                                }
                            }
                            board.set_frame(FrameView {
                                index: p.index,
                                image: p.image,
                                detection: p.detection,
                                rois: p.rois,
                            });
                        }
                        Err(mpsc::RecvTimeoutError::Timeout) => {}
                        Err(mpsc::RecvTimeoutError::Disconnected) => break,
                    }
                    if let Some(l) = log_out.as_mut() {
                        if let Err(e) = l.tick(now) {
                            log::log_keyed(
                                Level::Error,
                                "log-write",
                                &format!("trajectory log: {e}"),
                            );
                        }
                    }
                    if let Some(m) = mav.as_mut() {
                        m.tick(now);
                    }
                }
                if let Some(l) = log_out.as_mut() {
                    if let Err(e) = l.sync() {
                        log::log(Level::Error, &format!("trajectory log: {e}"));
                    }
                }
            })
            .map_err(|e| ServiceError::Start(format!("output thread: {e}")))?
    };

    // ---- main: systemd, health, signals ----
    let ready_after_s = process_start.elapsed().as_secs_f64();
    notify(&[
        sd_notify::NotifyState::Ready,
        sd_notify::NotifyState::Status("started, waiting for frames"),
    ]);
    log::log(
        Level::Info,
        &format!("ready {ready_after_s:.2} s after start; camera: {camera_name}"),
    );
    let watchdog = sd_notify::watchdog_enabled();
    if let Some(w) = watchdog {
        log::log(
            Level::Info,
            &format!(
                "systemd watchdog: {:.1} s, pinged every half of it while healthy",
                w.as_secs_f64()
            ),
        );
    }
    let started = clock.now();
    let mut last_ping = f64::NEG_INFINITY;
    let mut last_status = String::new();
    let mut last_status_t = f64::NEG_INFINITY;
    let mut was_healthy = true;
    let mut first_frame_logged = false;
    let mut camera_failing = false;
    loop {
        if stop_signal.load(Ordering::Relaxed) || shared.source_ended.load(Ordering::Relaxed) {
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
        let now = clock.now();
        let report = health.report();
        let healthy = report.iter().all(|r| r.2);
        if !healthy && was_healthy {
            let stalled: Vec<String> = report
                .iter()
                .filter(|r| !r.2)
                .map(|r| format!("{} ({:.1} s)", r.0, r.1))
                .collect();
            log::log(
                Level::Error,
                &format!(
                    "stalled: {}; watchdog pings stop until it recovers",
                    stalled.join(", ")
                ),
            );
        } else if healthy && !was_healthy {
            log::log(Level::Notice, "every stage is turning again");
        }
        was_healthy = healthy;
        if let Some(w) = watchdog {
            if healthy && now - last_ping >= w.as_secs_f64() / 2.0 {
                notify(&[sd_notify::NotifyState::Watchdog]);
                last_ping = now;
            }
        }
        if !first_frame_logged {
            if let Some(t) = *shared
                .first_frame_s
                .lock()
                .unwrap_or_else(|e| e.into_inner())
            {
                log::log(
                    Level::Info,
                    &format!("first frame processed {t:.2} s after start"),
                );
                first_frame_logged = true;
            }
        }
        let fps_now = *shared.fps.lock().unwrap_or_else(|e| e.into_inner());
        let mode = *shared.mode.lock().unwrap_or_else(|e| e.into_inner());
        let lock = mode.map(crate::output::lock_name).unwrap_or("starting");
        let zoom = *shared.zoom_state.lock().unwrap_or_else(|e| e.into_inner());
        let cam = match &worker {
            Some(w) => {
                let s = w.stats();
                let failing = s.consecutive_failures >= 3;
                if failing != camera_failing {
                    camera_failing = failing;
                    if failing {
                        log::log(
                            Level::Warning,
                            &format!(
                                "camera not answering: {}; retrying with backoff",
                                s.last_error.clone().unwrap_or_default()
                            ),
                        );
                    } else {
                        log::log(Level::Notice, "camera answering again");
                    }
                }
                if failing {
                    format!(
                        "{camera_name}: not answering ({} failures: {})",
                        s.consecutive_failures,
                        s.last_error.unwrap_or_default()
                    )
                } else {
                    camera_name.clone()
                }
            }
            None => camera_name.clone(),
        };
        let src = shared
            .source_status
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone();
        let mut stages = std::collections::BTreeMap::new();
        for (s, (name, idle, ok)) in health.stages().iter().zip(report.iter()) {
            stages.insert(
                name.to_string(),
                StageState {
                    healthy: *ok,
                    idle_s: *idle,
                    note: s.note(),
                },
            );
        }
        board.set_service(ServiceState {
            fps: fps_now,
            lock: lock.to_string(),
            frames: shared.frames.load(Ordering::Relaxed),
            estimates: shared.estimates.load(Ordering::Relaxed),
            healthy,
            uptime_s: now - started,
            stages,
            source: src,
            camera: cam.clone(),
            zoom_state: zoom,
            messages: log::recent(),
        });
        let mut status = format!(
            "{fps_now:.1} fps, {lock}, zoom {}",
            zoom.map(|z| z.to_string()).unwrap_or_else(|| "?".into())
        );
        if !healthy {
            status.push_str(", STALLED");
        }
        if cam.contains("not answering") {
            status.push_str(", camera not answering");
        }
        if let Some(n) = health
            .stages()
            .iter()
            .map(|s| s.note())
            .find(|n| !n.is_empty())
        {
            status.push_str(&format!(", {n}"));
        }
        if status != last_status && now - last_status_t >= 1.0 {
            notify(&[sd_notify::NotifyState::Status(&status)]);
            last_status_t = now;
            last_status = status;
        }
    }

    // ---- stop ----
    let t_stop = Instant::now();
    notify(&[sd_notify::NotifyState::Stopping]);
    log::log(Level::Info, "stopping");
    shared.stop.store(true, Ordering::Relaxed);
    let _ = capture.join();
    let _ = pipeline.join();
    if let Some(w) = worker {
        match Arc::try_unwrap(w) {
            Ok(w) => {
                if !w.shutdown(Duration::from_millis(400)) {
                    log::log(Level::Warning, "the camera did not confirm the stop");
                }
            }
            Err(_) => log::log(Level::Warning, "PTZ worker still shared at stop"),
        }
    }
    let _ = output.join();
    drop(status_server);
    drop(emulator);
    let summary = RunSummary {
        ready_after_s,
        first_frame_after_s: *shared
            .first_frame_s
            .lock()
            .unwrap_or_else(|e| e.into_inner()),
        frames: shared.frames.load(Ordering::Relaxed),
        estimates: shared.estimates.load(Ordering::Relaxed),
        log_lines: shared.log_lines.load(Ordering::Relaxed),
        stop_took_s: t_stop.elapsed().as_secs_f64(),
        peak_rss_mib: peak_rss_mib(),
    };
    log::log(
        Level::Info,
        &format!(
            "stopped in {:.2} s: {} frames, {} estimates, {} log lines, {} frames replaced before processing, peak RSS {}",
            summary.stop_took_s,
            summary.frames,
            summary.estimates,
            summary.log_lines,
            slot.dropped.load(Ordering::Relaxed),
            summary
                .peak_rss_mib
                .map(|m| format!("{m:.0} MiB"))
                .unwrap_or_else(|| "?".into())
        ),
    );
    Ok(summary)
}
