//! The simulator as a live frame source for `ptzloc run` (`[source] kind = "sim"`): frames are
//! rendered in real time on the service's clock from the virtual PTZ head's true state, which the
//! service steers through its PTZ worker like a real camera (in-process, or over a protocol
//! through the emulator). Always the newest frame: when rendering falls behind, frames are skipped
//! as a capture card's ring buffer would. The pipeline reads only the pixels; the truth stays here.
//!
//! Fault injection ([`SimFaults`]): a stall delivers no frames for a while, a silent window makes
//! the head answer nothing, listed frames arrive corrupt.

use super::render::{Renderer, RobotPose, SceneConfig};
use super::scenario::Scenario;
use crate::capture::{CaptureError, FrameSource};
use crate::clock::Clock;
use crate::config::SimFaults;
use crate::geometry::CameraView;
use crate::ptz::virtual_ptz::{PtzFaults, VirtualPtz, VirtualPtzParams};
use crate::ptz::ZoomTable;
use crate::types::Frame;
use std::sync::Arc;
use std::time::Duration;

/// Time from exposure to the frame reaching the box (HDMI capture), unless the camera's truth
/// says otherwise.
const VIDEO_LATENCY_S: f64 = 0.06;

pub struct LiveSim {
    scenario: Scenario,
    renderer: Renderer,
    head: VirtualPtz,
    clock: Arc<dyn Clock>,
    period: f64,
    t0: f64,
    next_k: u64,
    width: u32,
    height: u32,
    repeat: bool,
    faults: SimFaults,
    delivered: u64,
    skipped: u64,
    stalled: bool,
    /// The true camera's video latency, lens and mount (`[sim.camera_truth]`).
    video_latency_s: f64,
    lens: crate::lens::LensAt,
    mount: crate::lens::Mount,
}

impl LiveSim {
    /// Starts the simulated world at the clock's now. The head starts aimed a few degrees off the
    /// take-off point, zoomed out, as an installer would leave it.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        scenario: Scenario,
        seed: u64,
        fps: f64,
        width: u32,
        height: u32,
        repeat: bool,
        faults: SimFaults,
        zoom: ZoomTable,
        clock: Arc<dyn Clock>,
    ) -> Self {
        let (initial_pan_rad, initial_tilt_rad) = scenario.installer_aim();
        let params = VirtualPtzParams {
            initial_pan_rad,
            initial_tilt_rad,
            zoom_table: zoom,
            ..VirtualPtzParams::default()
        };
        let head = VirtualPtz::new(params, clock.clone());
        let mut scene = SceneConfig::for_scene(scenario.backdrop, scenario.lighting);
        scene.width = width;
        scene.height = height;
        let renderer = Renderer::new(scene, seed);
        let t0 = clock.now();
        LiveSim {
            scenario,
            renderer,
            head,
            clock,
            period: 1.0 / fps,
            t0,
            next_k: 0,
            width,
            height,
            repeat,
            faults,
            delivered: 0,
            skipped: 0,
            stalled: false,
            video_latency_s: VIDEO_LATENCY_S,
            lens: crate::lens::LensAt::default(),
            mount: crate::lens::Mount::default(),
        }
    }

    /// The simulated camera as `truth` describes it rather than as configured: the head's HFOV
    /// per state, the lens the frames are rendered through, the mount, the video latency. Before
    /// the head is handed out ([`head`](Self::head)).
    pub fn with_camera_truth(mut self, truth: &super::truth::CameraTruth) -> Self {
        let mut p = self.head.params();
        p.zoom_table = ZoomTable {
            hfov_rad: truth.hfov_deg.iter().map(|d| d.to_radians()).collect(),
        };
        self.head = VirtualPtz::new(p, self.clock.clone());
        self.video_latency_s = truth.video_latency_s;
        self.lens = truth.lens;
        self.mount = truth.mount;
        self
    }

    /// The simulated head, for the service to drive (in-process or behind the emulator).
    pub fn head(&self) -> VirtualPtz {
        self.head.clone()
    }

    fn in_window(w: Option<(f64, f64)>, t: f64) -> bool {
        w.is_some_and(|(a, d)| t >= a && t < a + d)
    }

    fn robot(&self, t: f64) -> RobotPose {
        let tr = &self.scenario.trajectory;
        let [roll, pitch, yaw] = tr.attitude(t);
        RobotPose {
            position: tr.position(t),
            roll,
            pitch,
            yaw,
        }
    }
}

impl FrameSource for LiveSim {
    fn next_frame(&mut self, timeout: Duration) -> Result<Option<Frame>, CaptureError> {
        let deadline = self.clock.now() + timeout.as_secs_f64();
        loop {
            let now = self.clock.now();
            // The camera answers nothing during its silent window.
            let silent = Self::in_window(self.faults.camera_silent_s, now);
            if self.head.faults().silent != silent {
                self.head.set_faults(PtzFaults {
                    silent,
                    ..self.head.faults()
                });
            }
            // Newest frame that has arrived by now; skip the ones rendering fell behind on.
            let arrived = ((now - self.t0 - self.video_latency_s) / self.period).floor();
            let first_candidate = self.next_k;
            if arrived >= 0.0 && arrived as u64 > self.next_k {
                self.skipped += arrived as u64 - self.next_k;
                self.next_k = arrived as u64;
            }
            let k = self.next_k;
            let t_exp = self.t0 + k as f64 * self.period;
            let arrive = t_exp + self.video_latency_s;
            if arrive > now {
                if arrive > deadline {
                    self.clock.sleep_until(deadline);
                    return Ok(None);
                }
                self.clock.sleep_until(arrive);
                continue;
            }
            self.next_k = k + 1;
            let since_start = t_exp - self.t0;
            self.stalled = Self::in_window(self.faults.source_stall_s, since_start);
            if self.stalled {
                if self.clock.now() >= deadline {
                    return Ok(None);
                }
                continue;
            }
            // A corrupt frame is reported even when rendering skipped past it.
            let before = self.faults.corrupt_frames.len();
            self.faults
                .corrupt_frames
                .retain(|c| !(first_candidate..=k).contains(c));
            if self.faults.corrupt_frames.len() != before {
                return Err(CaptureError::Format {
                    what: format!("simulated frame {k}"),
                    message: "corrupt frame (fault injection): dropped".into(),
                });
            }
            let tr = &self.scenario.trajectory;
            let dur = tr.duration_s().max(self.period);
            let mut tt = since_start;
            if tt > dur {
                if !self.repeat {
                    return Err(CaptureError::Ended(format!(
                        "simulated {} after {dur:.1} s",
                        self.scenario.name
                    )));
                }
                tt %= dur;
            }
            let tt = tr.start_s() + tt;
            let exposure = self.renderer.config().exposure_s;
            let view = |t: f64| {
                let h = self.head.true_state_at(t);
                CameraView {
                    pan: h.pan_rad,
                    tilt: h.tilt_rad,
                    hfov: h.hfov_rad,
                    width: self.width as f64,
                    height: self.height as f64,
                }
            };
            let v0 = view(t_exp - exposure / 2.0);
            let v1 = view(t_exp + exposure / 2.0);
            let mut r0 = self.robot(tt - exposure / 2.0);
            let mut r1 = self.robot(tt + exposure / 2.0);
            r0.position = self.mount.level_to_head(r0.position);
            r1.position = self.mount.level_to_head(r1.position);
            if Self::in_window(self.faults.marker_hidden_s, since_start) {
                // Out of sight: behind the camera, in no view.
                r0.position = [-1000.0, 0.0, 0.0];
                r1.position = r0.position;
            }
            let gain = self.head.lens().exposure_gain();
            let image = self
                .renderer
                .render_through(k, &v0, &v1, &r0, &r1, gain, &self.lens);
            self.delivered += 1;
            // Stamped on arrival, as a capture device stamps its buffers.
            return Ok(Some(Frame {
                index: k,
                t_s: arrive,
                image: image.into(),
            }));
        }
    }

    fn status(&self) -> String {
        format!(
            "simulator {} {}x{}: {} frames delivered, {} skipped{}",
            self.scenario.name,
            self.width,
            self.height,
            self.delivered,
            self.skipped,
            if self.stalled {
                ", stalled (fault injection)"
            } else {
                ""
            }
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::ManualClock;

    #[test]
    fn delivers_the_newest_frame_and_injects_faults() {
        let clock = ManualClock::new(0.0);
        let faults = SimFaults {
            source_stall_s: Some((1.0, 1.0)),
            corrupt_frames: vec![3],
            ..Default::default()
        };
        let s = Scenario::builtin("s-path", 1).unwrap();
        let mut src = LiveSim::new(
            s,
            1,
            10.0,
            320,
            180,
            true,
            faults,
            ZoomTable::paper(),
            Arc::new(clock.clone()),
        );
        // Before the first frame's arrival (60 ms latency): nothing within the timeout.
        assert!(src.next_frame(Duration::ZERO).unwrap().is_none());
        clock.set(0.07);
        let f = src.next_frame(Duration::ZERO).unwrap().unwrap();
        // Stamped on arrival: exposed at 0, in the buffer 60 ms later.
        assert_eq!(f.index, 0);
        assert!((f.t_s - VIDEO_LATENCY_S).abs() < 1e-12, "{}", f.t_s);
        assert_eq!((f.image.width(), f.image.height()), (320, 180));
        // Rendering fell behind by two frames: the newest comes next.
        clock.set(0.27);
        let f = src.next_frame(Duration::ZERO).unwrap().unwrap();
        assert_eq!(f.index, 2);
        clock.set(0.37);
        assert!(matches!(
            src.next_frame(Duration::ZERO),
            Err(CaptureError::Format { .. })
        ));
        // The stall window [1, 2) s of exposure time delivers nothing.
        clock.set(1.5);
        assert!(src.next_frame(Duration::ZERO).unwrap().is_none());
        assert!(src.status().contains("stalled"));
        clock.set(2.07);
        let f = src.next_frame(Duration::ZERO).unwrap().unwrap();
        assert_eq!(f.index, 20);
    }

    #[test]
    fn a_camera_truth_sets_the_latency_and_the_heads_zoom_table() {
        let clock = ManualClock::new(0.0);
        let s = Scenario::builtin("s-path", 1).unwrap();
        let cfg = crate::config::Config::default();
        let spec = crate::config::CameraTruthSpec {
            video_latency_s: Some(0.15),
            hfov_deg: Some(vec![56.0, 46.0, 38.0, 31.0, 24.0, 18.0, 13.0, 8.5]),
            k1: Some(-0.05),
            ..Default::default()
        };
        let truth = crate::sim::truth::CameraTruth::from_spec(&cfg, &spec);
        let mut src = LiveSim::new(
            s,
            1,
            10.0,
            320,
            180,
            true,
            SimFaults::default(),
            ZoomTable::paper(),
            Arc::new(clock.clone()),
        )
        .with_camera_truth(&truth);
        assert!((src.head().params().zoom_table.hfov(0) - 56f64.to_radians()).abs() < 1e-12);
        clock.set(0.1);
        assert!(src.next_frame(Duration::ZERO).unwrap().is_none());
        clock.set(0.16);
        let f = src.next_frame(Duration::ZERO).unwrap().unwrap();
        assert!((f.t_s - 0.15).abs() < 1e-12, "{}", f.t_s);
    }
}
