// Size: the controller of §III-E (ROIs, search, pan/tilt, zoom, gates); 329 lines are its tests.
//! Active PTZ control (§III-E): where to look for the marker in the next frame (the ROI, or the
//! sliding-window search when it is lost), the zoom rule and the pan/tilt rule.

use crate::geometry::{az_el_to_direction, direction_to_az_el, wrap_pi, CameraView, Vec3};
use crate::ptz::{push_command, Commands, PtzCommand, ZoomTable};
use crate::types::{Detection, PtzPose, Roi};
use serde::{Deserialize, Serialize};

/// Errors in the controller's parameters.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ControlError {
    #[error("controller parameter {name} = {value} is out of range: {allowed}")]
    OutOfRange {
        name: &'static str,
        value: f64,
        allowed: &'static str,
    },
}

/// The controller's tunables, with the paper's values as defaults.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerParams {
    /// ROI side in full-frame pixels (§III-D.1: 448).
    pub roi_px: u32,
    /// Smallest ROI side while tracking. Below `roi_px` the ROI shrinks to 2a / zoom_in_fraction
    /// (the side at which the zoom rule would zoom in), so a small ring — the zoom is at its
    /// widest, or it is still catching up — fills the detector's input as a zoomed-in one does.
    /// `roi_px` keeps the paper's fixed ROI. 224 by default: measured on the S path, the CNN then
    /// finds every frame instead of 94 % (models/MODEL_CARD.md); the traditional detector is
    /// unchanged there (it works at full resolution whatever the ROI) but meets more of
    /// indoor-dark's reflections (README).
    pub roi_min_px: u32,
    /// Overlap between sliding windows when the marker is lost (§III-D.1: 50 px).
    pub window_overlap_px: u32,
    /// Zoom in when 2a < this fraction of the ROI width (§III-E.1: 1/4).
    pub zoom_in_fraction: f64,
    /// Zoom out when 2a > this fraction of the ROI width (§III-E.1: 7/12).
    pub zoom_out_fraction: f64,
    /// Interval between marker-size checks (§III-E.1: 1 s).
    pub zoom_interval_s: f64,
    /// Pan/tilt act only when |θ| exceeds this (Eq. (3): 1°).
    pub dead_band_deg: f64,
    /// Scaling factor s of Eq. (3): command θ/s per control step.
    pub gain_divisor: f64,
    /// After this long without a detection the marker counts as lost: stop, zoom out, search.
    pub lost_after_s: f64,
    /// While searching, zoom out one state per this interval.
    pub search_zoom_out_interval_s: f64,
    /// Do not zoom in unless the marker stays this far inside the frame at the new field of view
    /// (a fraction of the half-width); the paper has no such guard.
    pub zoom_in_margin: f64,
    /// Largest |tilt| at which pan is still commanded at full gain; above it pan is scaled down
    /// because near 90° pan is ill-conditioned (DESIGN: limit it).
    pub pan_tilt_limit_deg: f64,
    /// Add the marker's own angular velocity, measured from the last detections, to the rate of
    /// Eq. (3), so a moving marker is followed without the proportional rule's lag (the paper has
    /// no such term).
    pub feedforward: bool,
    /// Time constant of that velocity's smoothing.
    pub velocity_smoothing_s: f64,
    /// After a loss, steer towards where the marker's last motion carries it for this long
    /// (0: stop at once, as the paper does); the zoom still steps out meanwhile.
    pub search_follow_s: f64,
    /// While searching, take only a detection the LED pixels confirm (the CNN's refinement or its
    /// assist took); the CNN's own ellipse still keeps a track once it is locked. A lock on
    /// something ring-like (a curved edge of foliage) drives the camera away from the marker.
    pub acquire_needs_fit: bool,
    /// While tracking, drop a CNN answer no LED pixels confirm when its size 2a is more than this
    /// factor off the track's ([`Controller::expected_diameter`]): the marker's range cannot
    /// change that much between two frames, while the network's jump to a larger ring-like shape
    /// can. 0 turns the check off.
    pub track_size_jump: f64,
    /// Network runs per search frame with a costly detector (the CNN): the best of the LED-colour
    /// proposals (a cheap pass over the whole frame) and sliding windows in turn (one at least
    /// every other frame), at most this many in all. 0: every sliding window every frame (the
    /// paper's search, 15 runs on a 1080p frame), as the traditional detector always searches.
    pub search_budget: u32,
}

impl Default for ControllerParams {
    fn default() -> Self {
        ControllerParams {
            roi_px: 448,
            roi_min_px: 224,
            window_overlap_px: 50,
            zoom_in_fraction: 0.25,
            zoom_out_fraction: 7.0 / 12.0,
            zoom_interval_s: 1.0,
            dead_band_deg: 1.0,
            gain_divisor: 4.0,
            lost_after_s: 0.5,
            search_zoom_out_interval_s: 1.0,
            zoom_in_margin: 0.6,
            pan_tilt_limit_deg: 80.0,
            feedforward: true,
            velocity_smoothing_s: 0.3,
            search_follow_s: 3.0,
            acquire_needs_fit: true,
            track_size_jump: 1.6,
            search_budget: 2,
        }
    }
}

impl ControllerParams {
    pub fn validate(&self) -> Result<(), ControlError> {
        let check = |name, value: f64, ok: bool, allowed| {
            if ok && value.is_finite() {
                Ok(())
            } else {
                Err(ControlError::OutOfRange {
                    name,
                    value,
                    allowed,
                })
            }
        };
        check(
            "roi_px",
            self.roi_px as f64,
            (64..=1080).contains(&self.roi_px),
            "64 to 1080 pixels",
        )?;
        check(
            "track_size_jump",
            self.track_size_jump,
            self.track_size_jump == 0.0 || self.track_size_jump > 1.0,
            "0 (off) or above 1",
        )?;
        check(
            "roi_min_px",
            self.roi_min_px as f64,
            self.roi_min_px >= 64 && self.roi_min_px <= self.roi_px,
            "64 pixels to roi_px",
        )?;
        check(
            "window_overlap_px",
            self.window_overlap_px as f64,
            self.window_overlap_px < self.roi_px / 2,
            "0 to half of roi_px",
        )?;
        check(
            "zoom_in_fraction",
            self.zoom_in_fraction,
            self.zoom_in_fraction > 0.0 && self.zoom_in_fraction < self.zoom_out_fraction,
            "above 0 and below zoom_out_fraction",
        )?;
        check(
            "zoom_out_fraction",
            self.zoom_out_fraction,
            self.zoom_out_fraction <= 1.0,
            "at most 1",
        )?;
        check(
            "zoom_interval_s",
            self.zoom_interval_s,
            self.zoom_interval_s >= 0.0,
            "0 s or more",
        )?;
        check(
            "dead_band_deg",
            self.dead_band_deg,
            (0.0..=20.0).contains(&self.dead_band_deg),
            "0 to 20 degrees",
        )?;
        check(
            "gain_divisor",
            self.gain_divisor,
            self.gain_divisor >= 1.0,
            "1 or more",
        )?;
        check(
            "lost_after_s",
            self.lost_after_s,
            self.lost_after_s >= 0.0,
            "0 s or more",
        )?;
        check(
            "velocity_smoothing_s",
            self.velocity_smoothing_s,
            self.velocity_smoothing_s > 0.0 && self.velocity_smoothing_s <= 10.0,
            "above 0 and at most 10 s",
        )?;
        check(
            "search_follow_s",
            self.search_follow_s,
            (0.0..=30.0).contains(&self.search_follow_s),
            "0 to 30 s",
        )?;
        check(
            "search_budget",
            self.search_budget as f64,
            self.search_budget <= 64,
            "0 (every window) to 64 network runs",
        )?;
        Ok(())
    }
}

/// Tracking (one ROI around the marker) or searching (sliding windows over the whole frame).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    Search,
    Track,
}

/// The sliding windows over a frame: `side`-pixel squares overlapping by `overlap` pixels, the
/// last row and column pushed back inside the frame (§III-D.1).
pub fn sliding_windows(width: u32, height: u32, side: u32, overlap: u32) -> Vec<Roi> {
    let starts = |len: u32| -> Vec<u32> {
        if len <= side {
            return vec![0];
        }
        let stride = side - overlap;
        let mut v = Vec::new();
        let mut x = 0;
        while x + side < len {
            v.push(x);
            x += stride;
        }
        v.push(len - side);
        v
    };
    let (xs, ys) = (starts(width), starts(height));
    let (w, h) = (side.min(width), side.min(height));
    ys.iter()
        .flat_map(|&y| xs.iter().map(move |&x| Roi { x, y, w, h }))
        .collect()
}

/// A square ROI of `side` pixels centred as near (u, v) as the frame allows.
pub fn roi_around(u: f64, v: f64, width: u32, height: u32, side: u32) -> Roi {
    let (w, h) = (side.min(width), side.min(height));
    let x = (u - w as f64 / 2.0).round().clamp(0.0, (width - w) as f64) as u32;
    let y = (v - h as f64 / 2.0).round().clamp(0.0, (height - h) as f64) as u32;
    Roi { x, y, w, h }
}

/// The decision of the zoom rule of §III-E.1 for an observed diameter 2a (pixels) and ROI width.
pub fn zoom_step(diameter_px: f64, roi_px: f64, p: &ControllerParams) -> i32 {
    if diameter_px < p.zoom_in_fraction * roi_px {
        1
    } else if diameter_px > p.zoom_out_fraction * roi_px {
        -1
    } else {
        0
    }
}

/// The pan/tilt rule of Eq. (3) for angular offsets (θp, θt): θ/s per control step, sent as a
/// rate (θ/s per frame period); zero inside the dead band.
pub fn pan_tilt_rates(
    theta_p: f64,
    theta_t: f64,
    frame_period_s: f64,
    p: &ControllerParams,
) -> (f64, f64) {
    let db = p.dead_band_deg.to_radians();
    let rate = |theta: f64| {
        if theta.abs() > db {
            theta / p.gain_divisor / frame_period_s
        } else {
            0.0
        }
    };
    (rate(theta_p), rate(theta_t))
}

/// How far an answer no LED pixels confirm moves the tracked size towards its own, in log size
/// (a confirmed answer moves it all the way). The network's own ellipse is right on most frames
/// of a track, but when it jumps to a ring-like shape 1.8x the size (seen in the simulator's
/// indoor square), taking that as the track's size made the size check
/// ([`ControllerParams::track_size_jump`]) drop the right answers after it and lose the track;
/// at a quarter, one wrong answer moves the expected size 16 % and a run of right ones brings it
/// back, while a ring that truly grows or shrinks with no confirmation is still followed (a
/// quarter of the way per frame, well over any range change at 12.5 fps).
const UNCONFIRMED_SIZE_WEIGHT: f64 = 0.25;

/// The controller's state across frames.
pub struct Controller {
    params: ControllerParams,
    zoom_table: ZoomTable,
    width: u32,
    height: u32,
    mode: Mode,
    /// Base-frame direction of the last detection and its time.
    last_seen: Option<(Vec3, f64)>,
    /// The marker's smoothed angular velocity (azimuth, elevation rates, rad/s) while tracked: an
    /// exponential average of successive sightings, so no history is kept.
    velocity: Option<(f64, f64)>,
    /// The tracked diameter 2a (pixels) and the horizontal field of view it was seen at: a
    /// confirmed answer's own, moved only part of the way by an answer no LED pixels confirm
    /// ([`UNCONFIRMED_SIZE_WEIGHT`]).
    last_size: Option<(f64, f64)>,
    /// Shortest time between two motion commands reaching the camera (0: every frame).
    command_period_s: f64,
    last_zoom_check: f64,
    zoom_state: u8,
    last_rates: Option<(f64, f64)>,
    started: bool,
}

impl Controller {
    pub fn new(
        params: ControllerParams,
        zoom_table: ZoomTable,
        width: u32,
        height: u32,
    ) -> Result<Self, ControlError> {
        params.validate()?;
        Ok(Controller {
            params,
            zoom_table,
            width,
            height,
            mode: Mode::Search,
            last_seen: None,
            velocity: None,
            last_size: None,
            command_period_s: 0.0,
            last_zoom_check: f64::NEG_INFINITY,
            zoom_state: 0,
            last_rates: None,
            started: false,
        })
    }

    /// Tells the controller how often a motion command can reach the camera (the PTZ worker's
    /// [`command_period_s`](crate::ptz::worker::command_period_s)): a rate runs until the next
    /// one lands, so Eq. (3)'s step is the longer of the frame period and this.
    pub fn set_command_period(&mut self, seconds: f64) {
        self.command_period_s = if seconds.is_finite() {
            seconds.max(0.0)
        } else {
            0.0
        };
    }

    pub fn mode(&self) -> Mode {
        self.mode
    }

    pub fn params(&self) -> &ControllerParams {
        &self.params
    }

    fn view(&self, pose: &PtzPose) -> CameraView {
        CameraView {
            pan: pose.pan_rad,
            tilt: pose.tilt_rad,
            hfov: self.zoom_table.hfov_at(pose.zoom_pos),
            width: self.width as f64,
            height: self.height as f64,
        }
    }

    /// The marker's direction at time `t`: the last detection's, carried on by its measured
    /// angular velocity for at most `horizon_s`.
    fn predicted_direction(&self, t: f64, horizon_s: f64) -> Option<Vec3> {
        let (dir, ts) = self.last_seen?;
        let Some((w_az, w_el)) = self.velocity.filter(|_| self.params.feedforward) else {
            return Some(dir);
        };
        let dt = (t - ts).clamp(0.0, horizon_s);
        let (az, el) = direction_to_az_el(dir);
        let el = (el + w_el * dt).clamp(-1.5, 1.5);
        Some(az_el_to_direction(az + w_az * dt, el))
    }

    /// While tracking, the diameter 2a the marker should show at `pose`: the tracked size (the
    /// last confirmed answer's, moved partly by unconfirmed ones since), scaled by the zoom since
    /// (the range changes little between frames).
    pub fn expected_diameter(&self, pose: &PtzPose) -> Option<f64> {
        if self.mode != Mode::Track {
            return None;
        }
        let now = self.view(pose).hfov;
        self.last_size
            .map(|(d, hfov)| d * (0.5 * hfov).tan() / (0.5 * now).tan())
            .filter(|d| d.is_finite() && *d > 0.0)
    }

    /// Whether a detection of diameter `d` that no LED pixels confirm is kept while tracking
    /// (see [`ControllerParams::track_size_jump`]).
    pub fn size_plausible(&self, d: f64, pose: &PtzPose) -> bool {
        let k = self.params.track_size_jump;
        match self.expected_diameter(pose) {
            Some(e) if k > 0.0 => d <= k * e && d * k >= e,
            _ => true,
        }
    }

    /// Where to run the detector on a frame exposed at `t` at `pose`: one ROI around where the
    /// marker's direction falls now (so the ROI follows the camera's motion and the marker's),
    /// or every sliding window while searching.
    pub fn plan(&self, t: f64, pose: &PtzPose) -> Vec<Roi> {
        let p = &self.params;
        if self.mode == Mode::Track {
            if let Some(dir) = self.predicted_direction(t, p.lost_after_s) {
                if let Some((u, v, _)) = self.view(pose).project(dir) {
                    if u.is_finite() && v.is_finite() {
                        let u = u.clamp(0.0, self.width as f64);
                        let v = v.clamp(0.0, self.height as f64);
                        let side = self.last_size.map_or(p.roi_px, |(d, _)| {
                            (d / p.zoom_in_fraction)
                                .round()
                                .clamp(p.roi_min_px as f64, p.roi_px as f64)
                                as u32
                        });
                        return vec![roi_around(u, v, self.width, self.height, side)];
                    }
                }
            }
        }
        sliding_windows(self.width, self.height, p.roi_px, p.window_overlap_px)
    }

    /// The ROI for a second look at a detection found in the search's windows: centred on it,
    /// with the side the tracking ROI will have for its size (2a / zoom_in_fraction, clamped to
    /// [roi_min_px, roi_px]), when that is under two thirds of the window's. A far ring is a few
    /// pixels of the network's input in a full window, and its size is then coarse; the first
    /// estimate should not be.
    pub fn second_look(&self, d: &Detection, rois: &[Roi]) -> Option<Roi> {
        let window = rois.iter().map(|r| r.w.max(r.h)).max()?;
        if rois.len() < 2 {
            return None;
        }
        self.look_at(d).filter(|r| 3 * r.w.max(r.h) < 2 * window)
    }

    /// The ROI the tracking would give a ring seen as `d`: centred on it, 2a / zoom_in_fraction
    /// on a side, clamped to [roi_min_px, roi_px] (None for a non-finite centre).
    pub fn look_at(&self, d: &Detection) -> Option<Roi> {
        self.look_around(d.ellipse.u, d.ellipse.v, d.ellipse.a)
    }

    /// [`Controller::look_at`] for a ring of semi-major axis `a` px centred at (`u`, `v`).
    pub fn look_around(&self, u: f64, v: f64, a: f64) -> Option<Roi> {
        let p = &self.params;
        if !(u.is_finite() && v.is_finite() && a.is_finite()) {
            return None;
        }
        let side = (2.0 * a / p.zoom_in_fraction)
            .round()
            .clamp(p.roi_min_px as f64, p.roi_px as f64) as u32;
        Some(roi_around(u, v, self.width, self.height, side))
    }

    /// Commands to send first thing at start: a crashed process may have left the camera moving.
    pub fn start(&mut self) -> Commands {
        self.started = true;
        self.zoom_state = 0;
        self.last_rates = Some((0.0, 0.0));
        Commands::from_slice(&[PtzCommand::Stop, PtzCommand::Zoom { state: 0 }])
            .expect("two commands fit")
    }

    /// Commands to send on exit: never leave a rate running.
    pub fn stop(&mut self) -> Commands {
        self.last_rates = Some((0.0, 0.0));
        Commands::from_slice(&[PtzCommand::Stop]).expect("one command fits")
    }

    /// Updates the smoothed angular velocity with a detection's direction at `t`.
    fn track_velocity(&mut self, dir: Vec3, t: f64) {
        let Some((prev, tp)) = self.last_seen else {
            return;
        };
        let dt = t - tp;
        if dt.is_nan()
            || dt <= 1e-6
            || dt > self.params.lost_after_s.max(0.2)
            || self.mode != Mode::Track
        {
            // A first sighting or one after a gap: no rate from it; start again from rest.
            self.velocity = Some((0.0, 0.0));
            return;
        }
        let (az0, el0) = direction_to_az_el(prev);
        let (az1, el1) = direction_to_az_el(dir);
        let w = (wrap_pi(az1 - az0) / dt, (el1 - el0) / dt);
        let k = 1.0 - (-dt / self.params.velocity_smoothing_s).exp();
        let (va, ve) = self.velocity.unwrap_or((0.0, 0.0));
        self.velocity = Some((va + k * (w.0 - va), ve + k * (w.1 - ve)));
    }

    /// The feed-forward rates (the marker's own angular motion), zero when switched off.
    fn feedforward(&self) -> (f64, f64) {
        match self.velocity {
            Some(v) if self.params.feedforward => v,
            _ => (0.0, 0.0),
        }
    }

    /// Near the zenith a small offset asks for a large pan: damp it.
    fn damp_pan(&self, pan_rate: f64, pose: &PtzPose) -> f64 {
        let lim = self.params.pan_tilt_limit_deg.to_radians();
        if pose.tilt_rad.abs() > lim {
            pan_rate * pose.tilt_rad.cos() / lim.cos()
        } else {
            pan_rate
        }
    }

    /// Queues a rate command unless it equals the last one.
    fn set_rates(&mut self, cmds: &mut Commands, pan_rate: f64, tilt_rate: f64) {
        if self.last_rates != Some((pan_rate, tilt_rate)) {
            push_command(
                cmds,
                if pan_rate == 0.0 && tilt_rate == 0.0 {
                    PtzCommand::Stop
                } else {
                    PtzCommand::PanTiltRate {
                        pan_rad_s: pan_rate,
                        tilt_rad_s: tilt_rate,
                    }
                },
            );
            self.last_rates = Some((pan_rate, tilt_rate));
        }
    }

    /// Updates with a frame's outcome (detection in full-frame pixels, the frame's pose and time)
    /// and returns the commands to send.
    pub fn update(
        &mut self,
        t: f64,
        detection: Option<&Detection>,
        pose: &PtzPose,
        frame_period_s: f64,
    ) -> Commands {
        let mut cmds = Commands::new();
        if !self.started {
            cmds = self.start();
        }
        let p = self.params;
        let view = self.view(pose);
        // A rate runs until the next one reaches the camera.
        let step_s = frame_period_s.max(self.command_period_s);
        match detection {
            Some(det) => {
                let e = det.ellipse;
                let dir = view.pixel_ray(e.u, e.v);
                let size = match self.expected_diameter(pose) {
                    Some(now) if !det.confirmed() => {
                        now * (e.diameter() / now).powf(UNCONFIRMED_SIZE_WEIGHT)
                    }
                    _ => e.diameter(),
                };
                self.last_size = Some((size, view.hfov));
                self.track_velocity(dir, t);
                self.last_seen = Some((dir, t));
                if self.mode == Mode::Search {
                    // Reacquired: size checks restart from now so the zoom does not jump at once.
                    self.last_zoom_check = t;
                }
                self.mode = Mode::Track;
                let (tp, tt) = view.offset_angles(e.u, e.v);
                let (pan_rate, tilt_rate) = pan_tilt_rates(tp, tt, step_s, &p);
                let (fa, fe) = self.feedforward();
                let pan_rate = self.damp_pan(pan_rate + fa, pose);
                self.set_rates(&mut cmds, pan_rate, tilt_rate + fe);
                // One state at a time, and the next only once the camera reports the last: a
                // camera that is not answering (or slow to zoom) would otherwise be sent several
                // states in at once when it comes back, and lose the marker.
                let arrived = (pose.zoom_pos - self.zoom_state as f64).abs() < 0.5;
                if arrived && t - self.last_zoom_check >= p.zoom_interval_s {
                    self.last_zoom_check = t;
                    let step = zoom_step(e.diameter(), p.roi_px as f64, &p);
                    let next = (self.zoom_state as i32 + step)
                        .clamp(0, self.zoom_table.max_state() as i32)
                        as u8;
                    let keeps_in_view = step <= 0 || {
                        // The marker's offset grows by the ratio of tan(HFOV/2) when zooming in.
                        let k = (self.zoom_table.hfov(self.zoom_state) / 2.0).tan()
                            / (self.zoom_table.hfov(next) / 2.0).tan();
                        let du = (e.u - self.width as f64 / 2.0).abs() * k + e.a * k;
                        let dv = (e.v - self.height as f64 / 2.0).abs() * k + e.a * k;
                        du < p.zoom_in_margin * self.width as f64 / 2.0
                            && dv < p.zoom_in_margin * self.height as f64 / 2.0
                    };
                    if next != self.zoom_state && keeps_in_view {
                        self.zoom_state = next;
                        push_command(&mut cmds, PtzCommand::Zoom { state: next });
                    }
                }
            }
            None => {
                let since = self
                    .last_seen
                    .map(|(_, ts)| t - ts)
                    .unwrap_or(f64::INFINITY);
                if self.mode == Mode::Track && since > p.lost_after_s {
                    self.mode = Mode::Search;
                    self.last_zoom_check = t;
                }
                if self.mode == Mode::Search || since > p.lost_after_s {
                    // Lost: follow where the marker's last motion carries it for a while, else
                    // stop; zoom out a state at a time meanwhile.
                    let (pan_rate, tilt_rate) = match self.predicted_direction(t, p.search_follow_s)
                    {
                        Some(dir) if p.feedforward && since <= p.search_follow_s => {
                            let (az, el) = direction_to_az_el(dir);
                            let (fa, fe) = self.feedforward();
                            let off_p = wrap_pi(az - pose.pan_rad);
                            let off_t = el - pose.tilt_rad;
                            let (rp, rt) = pan_tilt_rates(off_p, off_t, step_s, &p);
                            (self.damp_pan(rp + fa, pose), rt + fe)
                        }
                        _ => (0.0, 0.0),
                    };
                    self.set_rates(&mut cmds, pan_rate, tilt_rate);
                    if self.zoom_state > 0
                        && t - self.last_zoom_check >= p.search_zoom_out_interval_s
                    {
                        self.last_zoom_check = t;
                        self.zoom_state -= 1;
                        push_command(
                            &mut cmds,
                            PtzCommand::Zoom {
                                state: self.zoom_state,
                            },
                        );
                    }
                } else {
                    // A missed frame while tracking: do not keep turning on an old error, but
                    // keep up with the marker's own motion.
                    let (fa, fe) = self.feedforward();
                    let pan_rate = self.damp_pan(fa, pose);
                    self.set_rates(&mut cmds, pan_rate, fe);
                }
            }
        }
        cmds
    }

    /// The zoom state the controller last commanded.
    pub fn zoom_state(&self) -> u8 {
        self.zoom_state
    }
}

/// Where the last detection was seen (for tests).
impl Controller {
    pub fn last_seen_direction(&self) -> Option<Vec3> {
        self.last_seen.map(|(d, _)| d)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::types::{Ellipse, Provenance};

    fn det(u: f64, v: f64, a: f64) -> Detection {
        Detection::fitted(
            Ellipse {
                u,
                v,
                a,
                b: a * 0.8,
                phi: 0.0,
            },
            1.0,
        )
    }

    fn pose(z: u8) -> PtzPose {
        PtzPose {
            pan_rad: 0.0,
            tilt_rad: 0.3,
            zoom_state: z,
            zoom_pos: z as f64,
        }
    }

    fn ctl() -> Controller {
        Controller::new(ControllerParams::default(), ZoomTable::paper(), 1920, 1080).unwrap()
    }

    #[test]
    fn sliding_windows_cover_the_frame_with_overlap() {
        let w = sliding_windows(1920, 1080, 448, 50);
        assert_eq!(w.len(), 5 * 3);
        assert_eq!(w.last().unwrap().x + 448, 1920);
        assert_eq!(w.last().unwrap().y + 448, 1080);
        // Neighbours overlap by at least 50 px.
        assert_eq!(w[1].x - w[0].x, 398);
        for px in (0..1920).step_by(37) {
            for py in (0..1080).step_by(41) {
                assert!(w
                    .iter()
                    .any(|r| px >= r.x && px < r.x + r.w && py >= r.y && py < r.y + r.h));
            }
        }
    }

    #[test]
    fn zoom_thresholds_are_a_quarter_and_seven_twelfths() {
        let p = ControllerParams::default();
        assert_eq!(zoom_step(111.9, 448.0, &p), 1);
        assert_eq!(zoom_step(112.1, 448.0, &p), 0);
        assert_eq!(zoom_step(261.3, 448.0, &p), 0);
        assert_eq!(zoom_step(261.4, 448.0, &p), -1);
    }

    #[test]
    fn dead_band_and_scale() {
        let p = ControllerParams::default();
        let (a, b) = pan_tilt_rates(0.9f64.to_radians(), -0.99f64.to_radians(), 0.08, &p);
        assert_eq!((a, b), (0.0, 0.0));
        let (a, b) = pan_tilt_rates(2f64.to_radians(), -4f64.to_radians(), 0.08, &p);
        assert!((a - 2f64.to_radians() / 4.0 / 0.08).abs() < 1e-12);
        assert!((b + 4f64.to_radians() / 4.0 / 0.08).abs() < 1e-12);
    }

    #[test]
    fn zoom_changes_at_most_once_a_second() {
        let mut c = ctl();
        let mut zooms = Vec::new();
        for k in 0..50 {
            let t = k as f64 * 0.08;
            let cmds = c.update(
                t,
                Some(&det(960.0, 540.0, 20.0)),
                &pose(c.zoom_state()),
                0.08,
            );
            for cmd in cmds {
                if let PtzCommand::Zoom { state } = cmd {
                    if state > 0 {
                        zooms.push((t, state));
                    }
                }
            }
        }
        assert!(zooms.len() >= 3, "{zooms:?}");
        for w in zooms.windows(2) {
            assert!(w[1].0 - w[0].0 >= 1.0 - 1e-9, "{zooms:?}");
            assert_eq!(w[1].1, w[0].1 + 1);
        }
    }

    /// A camera that does not follow (silent, or slow to zoom) is not sent further states in:
    /// the next step waits until the reported zoom is within half a state of the last one sent.
    #[test]
    fn the_next_zoom_step_waits_for_the_camera_to_get_there() {
        let mut c = ctl();
        let mut sent = Vec::new();
        for k in 0..60 {
            let t = k as f64 * 0.08;
            // The camera stays at state 0 for 3 s, then reports what was asked.
            let reported = if t < 3.0 { 0 } else { c.zoom_state() };
            for cmd in c.update(t, Some(&det(960.0, 540.0, 20.0)), &pose(reported), 0.08) {
                match cmd {
                    // The start's zoom-out is not a step in.
                    PtzCommand::Zoom { state } if state > 0 => sent.push((t, state)),
                    _ => {}
                }
            }
        }
        let before: Vec<_> = sent.iter().filter(|(t, _)| *t < 3.0).collect();
        assert_eq!(
            before.len(),
            1,
            "one state in while the camera lags: {sent:?}"
        );
        assert!(
            sent.iter().any(|(t, s)| *t >= 3.0 && *s == 2),
            "then on: {sent:?}"
        );
    }

    #[test]
    fn no_zoom_in_when_marker_near_edge() {
        let mut c = ctl();
        c.update(0.0, Some(&det(960.0, 540.0, 20.0)), &pose(0), 0.08);
        let cmds = c.update(1.5, Some(&det(1800.0, 540.0, 20.0)), &pose(0), 0.08);
        assert!(
            !cmds.iter().any(|c| matches!(c, PtzCommand::Zoom { .. })),
            "{cmds:?}"
        );
    }

    #[test]
    fn loss_follows_the_last_motion_then_stops_and_zooms_out() {
        let mut c = ctl();
        let mut t = 0.0;
        // The marker drifts left across the image at 40 px per frame, the camera holding still.
        let mut u = 1400.0;
        for _ in 0..40 {
            c.update(t, Some(&det(u, 540.0, 20.0)), &pose(c.zoom_state()), 0.08);
            t += 0.08;
            u -= 40.0 * 0.25;
        }
        assert_eq!(c.mode(), Mode::Track);
        assert!(c.zoom_state() > 0);
        assert_eq!(c.plan(t, &pose(c.zoom_state())).len(), 1);
        let z0 = c.zoom_state();
        let t_lost = t;
        let (mut left_while_following, mut stopped_at) = (false, None);
        for _ in 0..60 {
            for cmd in c.update(t, None, &pose(c.zoom_state()), 0.08) {
                match cmd {
                    // Leftward image motion is a positive pan (our signs).
                    PtzCommand::PanTiltRate { pan_rad_s, .. } if t - t_lost < 2.5 => {
                        left_while_following |= pan_rad_s > 0.0
                    }
                    PtzCommand::Stop => stopped_at = stopped_at.or(Some(t - t_lost)),
                    _ => {}
                }
            }
            t += 0.08;
        }
        assert!(
            left_while_following,
            "the search follows the marker's motion"
        );
        let stopped = stopped_at.expect("the search stops after search_follow_s");
        let follow = ControllerParams::default().search_follow_s;
        assert!(
            stopped > follow - 0.2 && stopped < follow + 0.6,
            "stopped after {stopped} s"
        );
        assert_eq!(c.mode(), Mode::Search);
        assert!(c.zoom_state() < z0);
        assert_eq!(c.plan(t, &pose(c.zoom_state())).len(), 15);
    }

    #[test]
    fn without_feedforward_a_loss_stops_at_once() {
        let p = ControllerParams {
            feedforward: false,
            ..ControllerParams::default()
        };
        let mut c = Controller::new(p, ZoomTable::paper(), 1920, 1080).unwrap();
        let mut t = 0.0;
        for k in 0..20 {
            c.update(
                t,
                Some(&det(1400.0 - 10.0 * k as f64, 540.0, 20.0)),
                &pose(0),
                0.08,
            );
            t += 0.08;
        }
        let mut first = None;
        for _ in 0..10 {
            let cmds = c.update(t, None, &pose(0), 0.08);
            if first.is_none() && !cmds.is_empty() {
                first = Some(cmds);
            }
            t += 0.08;
        }
        assert_eq!(first.as_deref(), Some(&[PtzCommand::Stop][..]));
    }

    #[test]
    fn feedforward_removes_the_proportional_lag() {
        // A marker moving at a constant angular rate, followed by an ideal head that turns at the
        // commanded rate: the steady-state offset is ω·s·T without feedforward, near 0 with it.
        let lag = |feedforward: bool| {
            let p = ControllerParams {
                feedforward,
                dead_band_deg: 0.0,
                ..ControllerParams::default()
            };
            let mut c = Controller::new(p, ZoomTable::paper(), 1920, 1080).unwrap();
            let (w, dt) = (0.1_f64, 0.08);
            let (mut pan, mut rate, mut off) = (0.0_f64, 0.0_f64, 0.0);
            for k in 0..150 {
                let t = k as f64 * dt;
                let pz = PtzPose {
                    pan_rad: pan,
                    tilt_rad: 0.0,
                    zoom_state: 0,
                    zoom_pos: 0.0,
                };
                off = w * t - pan;
                let view = c.view(&pz);
                let (u, v, _) = view.project(az_el_to_direction(w * t, 0.0)).unwrap();
                for cmd in c.update(t, Some(&det(u, v, 20.0)), &pz, dt) {
                    match cmd {
                        PtzCommand::PanTiltRate { pan_rad_s, .. } => rate = pan_rad_s,
                        PtzCommand::Stop => rate = 0.0,
                        _ => {}
                    }
                }
                pan += rate * dt;
            }
            off
        };
        let (without, with) = (lag(false), lag(true));
        let expect = 0.1 * 4.0 * 0.08;
        assert!((without - expect).abs() < 0.2 * expect, "P only: {without}");
        assert!(with.abs() < 0.15 * expect, "with feedforward: {with}");
    }

    #[test]
    fn the_command_period_lengthens_the_step() {
        let mut a = ctl();
        let mut b = ctl();
        b.set_command_period(0.26);
        let rate = |c: &mut Controller| {
            c.update(0.0, Some(&det(1500.0, 540.0, 20.0)), &pose(0), 0.08)
                .into_iter()
                .find_map(|c| match c {
                    PtzCommand::PanTiltRate { pan_rad_s, .. } => Some(pan_rad_s),
                    _ => None,
                })
                .unwrap()
        };
        let (ra, rb) = (rate(&mut a), rate(&mut b));
        assert!((ra / rb - 0.26 / 0.08).abs() < 1e-9, "{ra} {rb}");
    }

    #[test]
    fn roi_follows_the_camera_motion() {
        let mut c = ctl();
        let p0 = pose(0);
        c.update(0.0, Some(&det(960.0, 540.0, 30.0)), &p0, 0.08);
        // The camera panned left by 5°: the marker now appears right of centre.
        let p1 = PtzPose {
            pan_rad: 5f64.to_radians(),
            ..p0
        };
        let roi = c.plan(0.0, &p1)[0];
        let cx = roi.x as f64 + roi.w as f64 / 2.0;
        let f = crate::geometry::focal_px(54f64.to_radians(), 1920.0);
        assert!(
            cx > 960.0 + 0.8 * f * 5f64.to_radians().tan(),
            "roi centre {cx}"
        );
    }

    #[test]
    fn a_small_ring_gets_a_smaller_roi() {
        let mut c = ctl();
        // 2a = 50 px: the ROI shrinks to 2a / zoom_in_fraction = 200 px, floored at roi_min_px.
        c.update(0.0, Some(&det(960.0, 540.0, 25.0)), &pose(0), 0.08);
        let r = c.plan(0.08, &pose(0))[0];
        assert_eq!((r.w, r.h), (224, 224));
        // 2a = 90 px: 360 px; a ring at the zoom-in threshold or larger gets the full 448.
        c.update(0.08, Some(&det(960.0, 540.0, 45.0)), &pose(0), 0.08);
        assert_eq!(c.plan(0.16, &pose(0))[0].w, 360);
        c.update(0.16, Some(&det(960.0, 540.0, 80.0)), &pose(0), 0.08);
        assert_eq!(c.plan(0.24, &pose(0))[0].w, 448);
        // roi_min_px = roi_px is the paper's fixed ROI.
        let p = ControllerParams {
            roi_min_px: 448,
            ..ControllerParams::default()
        };
        let mut c = Controller::new(p, ZoomTable::paper(), 1920, 1080).unwrap();
        c.update(0.0, Some(&det(960.0, 540.0, 25.0)), &pose(0), 0.08);
        assert_eq!(c.plan(0.08, &pose(0))[0].w, 448);
    }

    /// A ring found in the search's windows gets a second look in the ROI its size asks for,
    /// centred on it; a large one, or one found in the single tracking ROI, does not.
    #[test]
    fn a_small_ring_found_by_the_search_gets_a_second_look() {
        let c = ctl();
        let windows = c.plan(0.0, &pose(0));
        assert!(windows.len() > 1, "searching at start");
        let r = c
            .second_look(&det(1500.3, 300.7, 16.0), &windows)
            .expect("a second look");
        assert_eq!((r.w, r.h), (224, 224));
        assert!(
            (r.x as f64 + 112.0 - 1500.3).abs() <= 1.0 && (r.y as f64 + 112.0 - 300.7).abs() <= 1.0
        );
        // 2a = 90 px asks for 360 px: under 2/3 of 448 it is not, so no second look.
        assert!(c.second_look(&det(960.0, 540.0, 45.0), &windows).is_none());
        assert!(c
            .second_look(&det(960.0, 540.0, 16.0), &windows[..1])
            .is_none());
    }

    /// The tracked size follows a confirmed answer at once and an unconfirmed one only partly: one
    /// wrong network answer 1.5x the size does not make the size check drop the right ones after
    /// it, while a run of them at a steady new size is followed.
    #[test]
    fn an_unconfirmed_answer_moves_the_tracked_size_only_partly() {
        let unconfirmed = |a| Detection {
            provenance: Provenance::Network,
            ..det(960.0, 540.0, a)
        };
        let z = pose(0);
        let mut c = ctl();
        c.update(0.0, Some(&det(960.0, 540.0, 30.0)), &z, 0.08);
        assert!((c.expected_diameter(&z).unwrap() - 60.0).abs() < 1e-9);
        c.update(0.08, Some(&unconfirmed(45.0)), &z, 0.08);
        let e = c.expected_diameter(&z).unwrap();
        let want = 60.0 * 1.5f64.powf(UNCONFIRMED_SIZE_WEIGHT);
        assert!((e - want).abs() < 1e-9, "expected {e}, want {want}");
        // The right size again (range a little longer): within track_size_jump of the track's,
        // which it would not be of the wrong answer's 90 px.
        assert!(54.0 * c.params().track_size_jump < 90.0);
        assert!(c.size_plausible(54.0, &z));
        // Ten unconfirmed answers of 90 px: the track follows to within 5 %.
        for i in 0..10 {
            c.update(0.16 + 0.08 * i as f64, Some(&unconfirmed(45.0)), &z, 0.08);
        }
        let e = c.expected_diameter(&z).unwrap();
        assert!((e / 90.0 - 1.0).abs() < 0.05, "expected {e}");
        // A confirmed answer sets it outright.
        c.update(1.0, Some(&det(960.0, 540.0, 25.0)), &z, 0.08);
        assert!((c.expected_diameter(&z).unwrap() - 50.0).abs() < 1e-9);
    }
}
