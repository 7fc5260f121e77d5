//! Frame rendering for the simulator: the camera pose and the robot pose in, a full RGB frame out
//! (DESIGN.md "The simulator": detectors see only these pixels).
//!
//! Scenes follow §IV: the building-inspection S path outdoors in a netted arena, the indoor room
//! with a glass ceiling (daylight and lamps, or dark), and the outdoor 20×20 m field. The camera's
//! brightness is low (§III-E), so day backgrounds are moderately dark and the LEDs saturate.
//!
//! Pixel convention: pixel (x, y) is sampled at (x + ½, y + ½) in the continuous image coordinates
//! of [`CameraView::project`] (origin at the top-left corner of the frame), so a detector that
//! averages pixel indices should add ½ to compare with the projection.

mod jpeg;
mod post;
mod robot;
mod scene;
mod tex;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::geometry::{wrap_pi, CameraView, Vec3};
use crate::types::RgbImage;

/// What stands behind the robot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backdrop {
    /// Building facade 14 m ahead in a netted arena (§IV, S path).
    Building,
    /// A 6 × 6 × 4.1 m room with a glass ceiling (§IV-D a, b).
    Indoor,
    /// A grass field with a far tree line (§IV-D c).
    Outdoor,
}

/// How the scene is lit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Lighting {
    Day,
    /// Daylight through the glass ceiling plus lamps.
    IndoorMixed,
    /// No external light: only small emitters (EXIT sign, standby LEDs, a screen) and the ring.
    Dark,
}

/// Errors in a renderer configuration.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RenderError {
    #[error("image size {width}×{height} is not allowed: both sides must be 16..=8192 pixels")]
    ImageSize { width: u32, height: u32 },
    #[error("ring diameter {0} m is not allowed: it must be finite and in (0, 5] m")]
    RingDiameter(f64),
    #[error("led_count {0} is not allowed: it must be 1..=4096")]
    LedCount(usize),
    #[error("exposure {0} s is not allowed: it must be finite and in [0, 1] s")]
    Exposure(f64),
    #[error("noise sigma {0} is not allowed: it must be finite and in [0, 100] 8-bit levels")]
    NoiseSigma(f64),
    #[error("jpeg_quality {0} is not allowed: 0 (off) or 1..=100")]
    JpegQuality(u8),
}

/// Everything the renderer needs to know about the scene and the sensor.
#[derive(Debug, Clone)]
pub struct SceneConfig {
    pub backdrop: Backdrop,
    pub lighting: Lighting,
    pub width: u32,
    pub height: u32,
    pub ring_diameter_m: f64,
    /// LED beads evenly spaced on the ring.
    pub led_count: usize,
    pub led_rgb: [u8; 3],
    /// Exposure time; motion blur integrates over it and the LED glow grows with it.
    pub exposure_s: f64,
    /// Read noise σ in 8-bit levels (shot noise is added in proportion); 0 turns all noise off.
    pub noise_sigma: f64,
    /// JPEG quality of the round trip, 0 = no compression.
    pub jpeg_quality: u8,
    /// Green clutter in the scene (signs, plants' colours, an EXIT sign, green standby LEDs).
    pub distractors: bool,
}

impl SceneConfig {
    /// Defaults for a scene: 1920×1080, D = 0.30 m (§IV), 56 green beads; darker scenes expose
    /// longer and are noisier.
    pub fn for_scene(backdrop: Backdrop, lighting: Lighting) -> Self {
        let (exposure_s, noise_sigma) = match lighting {
            Lighting::Day => (0.02, 2.0),
            Lighting::IndoorMixed => (0.02, 3.0),
            Lighting::Dark => (0.04, 6.0),
        };
        SceneConfig {
            backdrop,
            lighting,
            width: 1920,
            height: 1080,
            ring_diameter_m: 0.30,
            led_count: 56,
            led_rgb: [40, 255, 60],
            exposure_s,
            noise_sigma,
            jpeg_quality: 85,
            distractors: true,
        }
    }

    /// Checks every field against its allowed range.
    pub fn validate(&self) -> Result<(), RenderError> {
        let side = 16..=8192;
        if !side.contains(&self.width) || !side.contains(&self.height) {
            return Err(RenderError::ImageSize {
                width: self.width,
                height: self.height,
            });
        }
        if !(self.ring_diameter_m.is_finite()
            && self.ring_diameter_m > 0.0
            && self.ring_diameter_m <= 5.0)
        {
            return Err(RenderError::RingDiameter(self.ring_diameter_m));
        }
        if !(1..=4096).contains(&self.led_count) {
            return Err(RenderError::LedCount(self.led_count));
        }
        if !(self.exposure_s.is_finite() && (0.0..=1.0).contains(&self.exposure_s)) {
            return Err(RenderError::Exposure(self.exposure_s));
        }
        if !(self.noise_sigma.is_finite() && (0.0..=100.0).contains(&self.noise_sigma)) {
            return Err(RenderError::NoiseSigma(self.noise_sigma));
        }
        if self.jpeg_quality > 100 {
            return Err(RenderError::JpegQuality(self.jpeg_quality));
        }
        Ok(())
    }
}

/// The robot's pose: ring centre in the camera base frame (metres) and attitude (radians);
/// body → base rotation R_z(yaw)·R_y(pitch)·R_x(roll).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotPose {
    pub position: Vec3,
    pub roll: f64,
    pub pitch: f64,
    pub yaw: f64,
}

impl RobotPose {
    /// A level robot at `position` facing +x.
    pub fn level(position: Vec3) -> Self {
        RobotPose {
            position,
            roll: 0.0,
            pitch: 0.0,
            yaw: 0.0,
        }
    }

    fn lerp(&self, other: &RobotPose, t: f64) -> RobotPose {
        let l = |a: f64, b: f64| a + (b - a) * t;
        let la = |a: f64, b: f64| a + wrap_pi(b - a) * t;
        RobotPose {
            position: [
                l(self.position[0], other.position[0]),
                l(self.position[1], other.position[1]),
                l(self.position[2], other.position[2]),
            ],
            roll: la(self.roll, other.roll),
            pitch: la(self.pitch, other.pitch),
            yaw: la(self.yaw, other.yaw),
        }
    }
}

fn lerp_view(a: &CameraView, b: &CameraView, t: f64) -> CameraView {
    CameraView {
        pan: a.pan + wrap_pi(b.pan - a.pan) * t,
        tilt: a.tilt + (b.tilt - a.tilt) * t,
        hfov: a.hfov + (b.hfov - a.hfov) * t,
        width: a.width,
        height: a.height,
    }
}

/// The background is shaded once per BG_STEP × BG_STEP pixels and interpolated.
const BG_STEP: usize = 2;
/// Most exposure instants sampled for the LEDs' motion blur.
const MAX_LED_SAMPLES: usize = 48;
/// Veiling glare at night per unit of a bead's core light above saturation, as a fraction of
/// the LED colour at the halo's peak.
const BLOOM_GAIN: f32 = 0.06;
/// Most instants for the airframe (its edges matter less than the LEDs').
const MAX_BODY_SAMPLES: usize = 4;

thread_local! {
    static BG_SCRATCH: std::cell::Cell<Vec<f32>> = const { std::cell::Cell::new(Vec::new()) };
    static CANVAS_SCRATCH: std::cell::Cell<Vec<f32>> = const { std::cell::Cell::new(Vec::new()) };
}

fn take_scratch(key: &'static std::thread::LocalKey<std::cell::Cell<Vec<f32>>>) -> Vec<f32> {
    key.with(|c| c.take())
}

fn put_scratch(key: &'static std::thread::LocalKey<std::cell::Cell<Vec<f32>>>, v: Vec<f32>) {
    key.with(|c| c.set(v));
}

/// Renders frames of one scene; the world (placement of buildings, clutter, distractors) is
/// drawn once from the seed.
#[derive(Debug, Clone)]
pub struct Renderer {
    cfg: SceneConfig,
    seed: u64,
    world: scene::World,
    robot: robot::Robot,
}

impl Renderer {
    /// Builds the world once. Panics with the [`RenderError`] message if `cfg` is invalid; use
    /// [`Renderer::try_new`] to handle that.
    pub fn new(cfg: SceneConfig, seed: u64) -> Self {
        match Self::try_new(cfg, seed) {
            Ok(r) => r,
            Err(e) => panic!("invalid scene configuration: {e}"),
        }
    }

    pub fn try_new(cfg: SceneConfig, seed: u64) -> Result<Self, RenderError> {
        cfg.validate()?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let world = scene::World::new(&cfg, &mut rng);
        let robot = robot::Robot::new(cfg.ring_diameter_m, cfg.led_count);
        Ok(Renderer {
            cfg,
            seed,
            world,
            robot,
        })
    }

    pub fn config(&self) -> &SceneConfig {
        &self.cfg
    }

    /// How many LEDs of the ring emit towards the camera (not hidden by the airframe, not seen
    /// from above the ring plane) for this pose. The camera sits at the base origin.
    pub fn visible_led_count(&self, robot: &RobotPose) -> usize {
        self.robot
            .led_weights(robot)
            .iter()
            .filter(|&&w| w > 0.02)
            .count()
    }

    /// Frame `index`; camera views and robot poses at the start and end of the exposure (for
    /// motion blur). The views' `width`/`height` are replaced by the configured image size.
    pub fn render(
        &self,
        index: u64,
        view0: &CameraView,
        view1: &CameraView,
        robot0: &RobotPose,
        robot1: &RobotPose,
    ) -> RgbImage {
        self.render_exposed(index, view0, view1, robot0, robot1, 1.0)
    }

    /// [`render`](Self::render) with `gain` times the light on the sensor (the head's iris against
    /// the default set-up's, [`crate::ptz::setup::LensState::exposure_gain`]): the scene is
    /// brighter and the LEDs' glare spreads (by day too, once the gain is above 1).
    pub fn render_exposed(
        &self,
        index: u64,
        view0: &CameraView,
        view1: &CameraView,
        robot0: &RobotPose,
        robot1: &RobotPose,
        gain: f64,
    ) -> RgbImage {
        let ideal = crate::lens::LensAt::default();
        self.render_through(index, view0, view1, robot0, robot1, gain, &ideal)
    }

    /// [`render_exposed`](Self::render_exposed) through a lens: the ideal pinhole frame remapped
    /// so that it shows what a camera with this principal point and distortion shows (pixels the
    /// ideal frame does not cover repeat its edge).
    #[allow(clippy::too_many_arguments)]
    pub fn render_through(
        &self,
        index: u64,
        view0: &CameraView,
        view1: &CameraView,
        robot0: &RobotPose,
        robot1: &RobotPose,
        gain: f64,
        lens: &crate::lens::LensAt,
    ) -> RgbImage {
        let gain = if gain.is_finite() {
            gain.clamp(0.01, 100.0)
        } else {
            1.0
        } as f32;
        let (w, h) = (self.cfg.width as usize, self.cfg.height as usize);
        let (v0, v1) = (self.fit(view0), self.fit(view1));
        // Scratch buffers are kept per thread between frames (a re-entrant call on the same
        // thread simply finds none and allocates).
        let mut bg = take_scratch(&BG_SCRATCH);
        let (cols, rows) = self.background(&v0, &v1, &mut bg);
        let canvas = self.robot_layer(
            &v0,
            &v1,
            robot0,
            robot1,
            take_scratch(&CANVAS_SCRATCH),
            gain,
        );
        let up = post::Upsampler::new(&bg, cols, rows, BG_STEP, w);
        let mut out = vec![0u8; w * h * 3];
        let warp = (!lens.is_ideal()).then(|| {
            let f = lerp_view(&v0, &v1, 0.5).focal();
            post::Warp::new(w, h, |x, y| lens.to_ideal_px(x, y, f, w as f64, h as f64))
        });
        post::finish(
            &mut out,
            w,
            self.cfg.noise_sigma,
            post::frame_key(self.seed, index, 1),
            &up,
            canvas.as_ref(),
            gain,
            warp.as_ref(),
        );
        if self.cfg.jpeg_quality > 0 {
            jpeg::round_trip(&mut out, w, h, self.cfg.jpeg_quality);
        }
        put_scratch(&BG_SCRATCH, bg);
        if let Some(c) = canvas {
            put_scratch(&CANVAS_SCRATCH, c.buf);
        }
        RgbImage::from_raw(w as u32, h as u32, out).expect("buffer has w·h·3 bytes")
    }

    fn fit(&self, v: &CameraView) -> CameraView {
        CameraView {
            width: self.cfg.width as f64,
            height: self.cfg.height as f64,
            ..*v
        }
    }

    /// The background at mid-exposure on a BG_STEP-coarse grid (the expensive procedural
    /// shading) into `buf`, smeared by how far the image centre moved (a pan/tilt smear; zoom
    /// changes during the exposure are not smeared). Returns the grid size.
    fn background(&self, v0: &CameraView, v1: &CameraView, buf: &mut Vec<f32>) -> (usize, usize) {
        let (w, h) = (self.cfg.width as usize, self.cfg.height as usize);
        let mid = lerp_view(v0, v1, 0.5);
        let (cols, rows) = (w.div_ceil(BG_STEP), h.div_ceil(BG_STEP));
        buf.clear();
        buf.resize(cols * rows * 3, 0.0);
        self.world.render(&mid, buf, cols, rows, BG_STEP);
        let centre_ray = v1.to_base([v1.focal(), 0.0, 0.0]);
        if let Some((u, v, _)) = v0.project(centre_ray) {
            let s = BG_STEP as f64;
            post::motion_blur(
                buf,
                cols,
                rows,
                (u - w as f64 / 2.0) / s,
                (v - h as f64 / 2.0) / s,
            );
        }
        (cols, rows)
    }

    /// The robot drawn exactly, per pixel, as a full-resolution layer over its footprint; None
    /// when it is out of view.
    fn robot_layer(
        &self,
        v0: &CameraView,
        v1: &CameraView,
        robot0: &RobotPose,
        robot1: &RobotPose,
        buf: Vec<f32>,
        gain: f32,
    ) -> Option<robot::Canvas> {
        // Sub-exposure instants: enough that consecutive LED images overlap (≤ ~1 px apart).
        let travel = self.led_travel_px(v0, v1, robot0, robot1);
        let k_led = ((travel / 0.75).ceil() as usize + 1).clamp(1, MAX_LED_SAMPLES);
        let instants = |k: usize| -> Vec<(CameraView, RobotPose)> {
            (0..k)
                .map(|i| {
                    let t = if k == 1 {
                        0.5
                    } else {
                        i as f64 / (k - 1) as f64
                    };
                    (lerp_view(v0, v1, t), robot0.lerp(robot1, t))
                })
                .collect()
        };
        let samples = instants(k_led);
        let body_samples = instants(k_led.min(MAX_BODY_SAMPLES));
        let mirrors = self.mirrors();
        let night = self.world.is_night();
        let rect = self
            .robot
            .footprint(&samples, self.cfg.exposure_s, &mirrors, night)?;
        let mut c = robot::Canvas::new(rect, buf);
        let led = self.cfg.led_rgb.map(|c| c as f32);
        let e = (self.cfg.exposure_s / 0.02) as f32;
        // The ring lights the airframe's underside; it shows most when nothing else does.
        let under_k = if self.world.is_night() { 0.03 } else { 0.02 } * e;
        let under = [led[0] * under_k, led[1] * under_k, led[2] * under_k];
        self.robot
            .draw_body(&mut c, &body_samples, self.world.ambient(), under);
        self.robot.draw_leds(
            &mut c,
            &samples,
            self.cfg.led_rgb,
            self.cfg.exposure_s,
            &mirrors,
            if night {
                BLOOM_GAIN * gain
            } else {
                BLOOM_GAIN * (gain - 1.0).max(0.0)
            },
        );
        Some(c)
    }

    /// The reflectors indoors: the glossy floor, the glass ceiling (z = 3.8) and the wall
    /// glazing. The beads face outwards and down, so the ceiling mirrors them only when its
    /// mirrored eye is below the ring plane (never in the room's flight area); the walls'
    /// windows do, close to the real ring.
    fn mirrors(&self) -> Vec<robot::Mirror> {
        use robot::{Mirror, MirrorKind};
        if self.cfg.backdrop != Backdrop::Indoor {
            return Vec::new();
        }
        let floor_gain = if self.world.is_night() { 0.10 } else { 0.04 };
        let (x0, x1) = (scene::ROOM_X.0 as f64, scene::ROOM_X.1 as f64);
        let ry = scene::ROOM_Y as f64;
        let mut m = vec![
            Mirror {
                axis: 2,
                at: scene::ROOM_Z.0 as f64,
                rect: None,
                kind: MirrorKind::Glossy { gain: floor_gain },
            },
            Mirror {
                axis: 2,
                at: scene::ROOM_Z.1 as f64,
                rect: Some([x0, x1, -ry, ry]),
                kind: MirrorKind::Glass,
            },
        ];
        m.extend(scene::WINDOWS.iter().map(|&(axis, at, r)| Mirror {
            axis,
            at: at as f64,
            rect: Some(r.map(|v| v as f64)),
            kind: MirrorKind::Glass,
        }));
        m
    }

    /// How far (pixels) the ring's centre and rim move over the exposure.
    fn led_travel_px(
        &self,
        v0: &CameraView,
        v1: &CameraView,
        r0: &RobotPose,
        r1: &RobotPose,
    ) -> f64 {
        let rr = self.cfg.ring_diameter_m / 2.0;
        let mut worst: f64 = 0.0;
        for p in [[0.0, 0.0, 0.0], [rr, 0.0, 0.0], [0.0, rr, 0.0]] {
            let at = |v: &CameraView, r: &RobotPose| {
                let rot = robot::rotation(r);
                let b = [
                    r.position[0] + crate::geometry::dot(rot[0], p),
                    r.position[1] + crate::geometry::dot(rot[1], p),
                    r.position[2] + crate::geometry::dot(rot[2], p),
                ];
                v.project(b)
            };
            match (at(v0, r0), at(v1, r1)) {
                (Some(a), Some(b)) => worst = worst.max((a.0 - b.0).hypot(a.1 - b.1)),
                (None, None) => {}
                _ => worst = worst.max(MAX_LED_SAMPLES as f64),
            }
        }
        worst
    }
}

#[cfg(test)]
mod tests;
