//! The frame source and the camera that the configuration names, and the paced replay of a
//! recording.

use super::ServiceError;
use crate::capture::{CaptureError, FrameSource};
use crate::clock::Clock;
use crate::config::{Config, SourceConfig};
use crate::ptz::emulator::Emulator;
use crate::ptz::limiter::Limits;
use crate::ptz::PtzCamera;
use crate::types::{Frame, PtzPose};
use std::sync::Arc;
use std::time::Duration;

/// What the configuration's `[source]` and `[camera]` open.
pub struct Built {
    pub source: Box<dyn FrameSource>,
    /// None for a replay: its poses are recorded and no camera is driven.
    pub camera: Option<Box<dyn PtzCamera>>,
    /// The protocol emulator in front of the simulated head (`emulated:…`), kept alive.
    pub emulator: Option<Emulator>,
    pub width: u32,
    pub height: u32,
    pub fps: f64,
    pub limits: Limits,
    /// The camera, in words, for the log and the status page.
    pub camera_name: String,
}

/// `[camera] pan_limits_deg` / `tilt_limits_deg` within what the head itself allows.
fn configured_limits(cfg: &Config, head: Limits) -> Limits {
    head.narrowed(cfg.camera.pan_limits_rad, cfg.camera.tilt_limits_rad)
}

/// The frame source and the camera the configuration names.
pub fn build_source(cfg: &Config, clock: Arc<dyn Clock>) -> Result<Built, ServiceError> {
    let zoom_states = cfg.zoom.hfov_rad.len();
    let open_url = |url: &str| -> Result<Box<dyn PtzCamera>, ServiceError> {
        let u = crate::ptz::url::CameraUrl::parse(url)
            .map_err(|e| ServiceError::Config(format!("[camera] url = {url}: {e}")))?;
        let mut o = crate::ptz::url::OpenOptions::new(zoom_states);
        o.timeout_s = Some(cfg.camera.timeout_s);
        o.position_age_s = Some(cfg.camera.position_age_s);
        o.zoom_positions = cfg.camera.zoom_positions.clone();
        o.scale_keys = cfg.camera.protocol.clone();
        crate::ptz::url::open(&u, &o, clock.clone())
            .map_err(|e| ServiceError::Start(format!("camera {url}: {e}")))
    };
    match &cfg.source {
        SourceConfig::Sim {
            scenario,
            trajectory,
            seed,
            fps,
            width,
            height,
            repeat,
            faults,
        } => {
            let sc = match trajectory {
                Some(p) => crate::sim::scenario::Scenario::from_csv(p),
                None => crate::sim::scenario::Scenario::builtin(scenario, *seed),
            }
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
            // `[sim.camera_truth]`: the simulated camera is not the configured one.
            let live = match &cfg.sim_camera_truth {
                Some(spec) => {
                    live.with_camera_truth(&crate::sim::truth::CameraTruth::from_spec(cfg, spec))
                }
                None => live,
            };
            let head = live.head();
            let hp = head.params();
            let limits = configured_limits(
                cfg,
                Limits {
                    pan_rad: hp.pan_limits_rad,
                    tilt_rad: hp.tilt_limits_rad,
                    max_rate_rad_s: hp.max_rate_rad_s,
                    ..Limits::default()
                },
            );
            let (camera, emulator, name): (Box<dyn PtzCamera>, _, String) =
                match cfg.camera.url.strip_prefix("emulated:") {
                    None => (Box::new(head), None, "simulated head (in-process)".into()),
                    Some(p) => {
                        use crate::ptz::emulator::{EmulatedProtocol as P, EmulatorConfig};
                        let proto = P::parse(p).ok_or_else(|| {
                            ServiceError::Config(format!(
                                "[camera] url = emulated:{p}: allowed emulated:panasonic, \
                             emulated:visca-udp, emulated:visca-tcp"
                            ))
                        })?;
                        let listen = "127.0.0.1:0".parse().expect("literal address");
                        let emu =
                            Emulator::start(EmulatorConfig::new(proto, listen, zoom_states), head)
                                .map_err(|e| {
                                    ServiceError::Start(format!("camera emulator: {e}"))
                                })?;
                        let url = emu.url();
                        (
                            open_url(&url)?,
                            Some(emu),
                            format!("simulated head behind {url}"),
                        )
                    }
                };
            Ok(Built {
                source: Box::new(live),
                camera: Some(camera),
                emulator,
                width: *width,
                height: *height,
                fps: *fps,
                limits,
                camera_name: name,
            })
        }
        SourceConfig::Files { path, fps, repeat } => {
            let files = crate::capture::files::FilesSource::open(path, *fps)
                .map_err(|e| ServiceError::Config(format!("[source] path: {e}")))?
                .repeating(*repeat);
            let first = files.entries()[0].path.clone();
            let (w, h) = crate::capture::image_file::dimensions(&first)
                .map_err(|e| ServiceError::Config(format!("{}: {e}", first.display())))?;
            let src = Paced {
                inner: files,
                clock,
                offset: None,
                pending: None,
            };
            // A replay carries its own poses; the camera is not driven.
            Ok(Built {
                source: Box::new(src),
                camera: None,
                emulator: None,
                width: w,
                height: h,
                fps: *fps,
                limits: Limits::default(),
                camera_name: "none (replaying recorded poses)".into(),
            })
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
            Ok(Built {
                source: Box::new(src),
                camera: Some(open_url(&url)?),
                emulator: None,
                width: *width,
                height: *height,
                fps: *fps as f64,
                limits: configured_limits(cfg, Limits::default()),
                camera_name: url,
            })
        }
        #[cfg(not(feature = "v4l2"))]
        SourceConfig::V4l2 { device, .. } => Err(ServiceError::Config(format!(
            "[source] kind = \"v4l2\" ({}): this ptzloc was built without V4L2 support \
             (cargo feature `v4l2`; the Debian package has it); use kind = \"files\" or \"sim\"",
            device.display()
        ))),
    }
}

/// Replays a recording at its own pace, re-timed onto this process's clock.
pub struct Paced {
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
