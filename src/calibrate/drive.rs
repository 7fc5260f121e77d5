//! `ptzloc calibrate`'s procedure: the camera driven through its own protocol client and the
//! frames taken through the service's own capture, state by state, then the video latency.

use super::{
    fit, fit_focal, image_pan_shift, latency_by_xcorr, CalibrateError, Intrinsics, PosedFrame,
};
use crate::capture::FrameSource;
use crate::clock::Clock;
use crate::lens::LensAt;
use crate::ptz::{PtzCamera, PtzCommand, PtzReport};
use crate::types::RgbImage;
use std::time::Duration;

/// What to measure.
#[derive(Debug, Clone)]
pub struct Plan {
    /// The configured HFOV of every zoom state, widest first (the start of each fit).
    pub hfov_rad: Vec<f64>,
    /// Where the camera looks while it measures (at texture: a facade, trees).
    pub home_pan_rad: f64,
    pub home_tilt_rad: f64,
    /// A frame counts once the head has been still this long (the video path's latency and the
    /// exposure, with room).
    pub settle_s: f64,
    /// The pan rate of the latency measurement (slow enough that consecutive frames overlap).
    pub latency_rate_rad_s: f64,
    /// Give up on a head that does not get where it was sent within this.
    pub move_timeout_s: f64,
}

impl Plan {
    pub fn new(hfov_rad: Vec<f64>, home_pan_rad: f64, home_tilt_rad: f64) -> Self {
        Plan {
            hfov_rad,
            home_pan_rad,
            home_tilt_rad,
            settle_s: 0.4,
            latency_rate_rad_s: 1f64.to_radians(),
            move_timeout_s: 30.0,
        }
    }
}

/// One zoom state's result.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StateResult {
    pub state: u8,
    /// The zoom position the camera reported once there (units of zoom states).
    pub zoom_pos: f64,
    pub hfov_rad: f64,
    pub fit: Intrinsics,
}

/// The whole calibration.
#[derive(Debug, Clone, PartialEq)]
pub struct Calibration {
    pub states: Vec<StateResult>,
    /// The lens, measured at the widest state and held for the others.
    pub lens: LensAt,
    pub video_latency_s: Option<f64>,
    /// Seconds of camera time the procedure took.
    pub camera_s: f64,
}

fn err(s: String) -> CalibrateError {
    CalibrateError::Camera(s)
}

/// Polls until the head stands still where it was sent (within 0.05° of `target`, at `zoom`'s
/// state within 0.02): every reply over at least 0.2 s within 0.001° of the first (a move's
/// creeping end would tilt the fit at a narrow state, where the moves are a degree).
fn wait_still(
    cam: &mut dyn PtzCamera,
    clock: &dyn Clock,
    target: Option<(f64, f64)>,
    zoom: Option<u8>,
    timeout_s: f64,
) -> Result<PtzReport, CalibrateError> {
    let deadline = clock.now() + timeout_s;
    let still = 0.001f64.to_radians();
    let near = 0.05f64.to_radians();
    let mut first: Option<PtzReport> = None;
    loop {
        let r = cam
            .query()
            .map_err(|e| err(format!("position query: {e}")))?;
        let there = target
            .is_none_or(|(p, t)| (r.pan_rad - p).abs() < near && (r.tilt_rad - t).abs() < near)
            && zoom.is_none_or(|z| (r.zoom_pos - z as f64).abs() < 0.02);
        let same = |a: &PtzReport| {
            (r.pan_rad - a.pan_rad).abs() < still
                && (r.tilt_rad - a.tilt_rad).abs() < still
                && (r.zoom_pos - a.zoom_pos).abs() < 1e-3
        };
        match first {
            Some(f) if there && same(&f) => {
                if r.t_s - f.t_s >= 0.2 {
                    return Ok(r);
                }
            }
            _ => first = there.then_some(r),
        }
        if clock.now() > deadline {
            return Err(err(format!(
                "the head did not settle within {timeout_s} s (last pan {:.3}°, tilt {:.3}°, zoom {:.2})",
                r.pan_rad.to_degrees(),
                r.tilt_rad.to_degrees(),
                r.zoom_pos
            )));
        }
        clock.sleep_until(clock.now() + cam.min_interval_s().max(0.02));
    }
}

/// The first frame that arrived at least `settle_s` after now.
fn frame_after(
    src: &mut dyn FrameSource,
    clock: &dyn Clock,
    settle_s: f64,
) -> Result<RgbImage, CalibrateError> {
    let after = clock.now() + settle_s;
    let deadline = after + 10.0;
    loop {
        match src.next_frame(Duration::from_millis(500)) {
            Ok(Some(f)) if f.t_s >= after => return Ok(f.image.into_rgb()),
            Ok(_) => {}
            Err(e) => return Err(err(format!("capture: {e}"))),
        }
        if clock.now() > deadline {
            return Err(err("no frame from the source within 10 s".into()));
        }
    }
}

/// Runs the calibration: for each zoom state, six small moves about the home pose (a tenth of
/// the view in pan, a seventh in tilt, and both), a frame before and after each; at the widest
/// state twelve (the other diagonals and longer moves too) and the focal length, principal point
/// and k1 fitted, at the others the focal length with that lens; then the video latency from a
/// slow pan's start and stop. `progress` gets a line per step.
pub fn run(
    src: &mut dyn FrameSource,
    cam: &mut dyn PtzCamera,
    clock: &dyn Clock,
    plan: &Plan,
    mut progress: impl FnMut(&str),
) -> Result<Calibration, CalibrateError> {
    let t_start = clock.now();
    let home = (plan.home_pan_rad, plan.home_tilt_rad);
    let mut lens: Option<LensAt> = None;
    let mut states = Vec::new();
    let n = plan.hfov_rad.len();
    for (k, &hfov) in plan.hfov_rad.iter().enumerate() {
        let left = if k == 0 {
            String::new()
        } else {
            let per = (clock.now() - t_start) / k as f64;
            format!(", about {:.0} s left", per * (n - k) as f64)
        };
        progress(&format!("zoom state {} of {n}{left}", k + 1));
        cam.command(PtzCommand::Zoom { state: k as u8 })
            .map_err(|e| err(format!("zoom: {e}")))?;
        cam.command(PtzCommand::PanTiltAbsolute {
            pan_rad: home.0,
            tilt_rad: home.1,
        })
        .map_err(|e| err(format!("move: {e}")))?;
        let at_home = wait_still(cam, clock, Some(home), Some(k as u8), plan.move_timeout_s)?;
        let a = frame_after(src, clock, plan.settle_s)?;
        let (d, e) = (hfov / 10.8, hfov / 6.75);
        // First a probe, a sixtieth of the view in pan: its shift stays within the matching's
        // search even where the configured HFOV is 15 % off, and it gives the fit its start.
        let mut moves = vec![
            (hfov / 60.0, 0.0),
            (d, 0.0),
            (-d, 0.0),
            (0.0, e),
            (0.0, -e),
            (d, e),
            (-d, -e),
        ];
        if k == 0 {
            // Where the principal point and k1 are fitted: six more, the other diagonals and
            // longer moves, whose larger rotations bend the image's shift field more (on the
            // rendered facade, a (−20, −19) px principal point came back within 0.7 px rather
            // than 1.5).
            moves.extend([
                (d, -e),
                (-d, e),
                (1.8 * d, 0.0),
                (-1.8 * d, 0.0),
                (0.0, 1.5 * e),
                (0.0, -1.5 * e),
            ]);
        }
        let mut shots = Vec::new();
        for (dp, dt) in moves {
            let target = (home.0 + dp, home.1 + dt);
            cam.command(PtzCommand::PanTiltAbsolute {
                pan_rad: target.0,
                tilt_rad: target.1,
            })
            .map_err(|e| err(format!("move: {e}")))?;
            let r = wait_still(cam, clock, Some(target), None, plan.move_timeout_s)?;
            shots.push((frame_after(src, clock, plan.settle_s)?, r));
        }
        let pose = |image, r: &PtzReport| PosedFrame {
            image,
            pan_rad: r.pan_rad,
            tilt_rad: r.tilt_rad,
        };
        let pairs: Vec<(PosedFrame, PosedFrame)> = shots
            .iter()
            .map(|(im, r)| (pose(&a, &at_home), pose(im, r)))
            .collect();
        let f0 = crate::geometry::focal_px(hfov, a.width() as f64);
        let (probe, pairs) = pairs.split_at(1);
        let start = fit_focal(probe, f0, &lens.unwrap_or_default())
            .map(|p| p.focal_px)
            .ok()
            .filter(|f| (0.7..1.4).contains(&(f / f0)))
            .unwrap_or(f0);
        let got = match &lens {
            None => fit(pairs, start)?,
            Some(l) => fit_focal(pairs, start, l)?,
        };
        lens.get_or_insert(got.lens);
        let r = StateResult {
            state: k as u8,
            zoom_pos: at_home.zoom_pos,
            hfov_rad: got.hfov_rad(a.width() as f64),
            fit: got,
        };
        progress(&format!(
            "  state {k}: HFOV {:.3}° (configured {:.3}°), {} patches, {:.2} px RMS",
            r.hfov_rad.to_degrees(),
            hfov.to_degrees(),
            got.matches,
            got.rms_px
        ));
        states.push(r);
    }
    // The latency, at the widest state: a slow pan started and stopped, the replies' pan against
    // the images'. Tried again where the frames did not overlap (a stalled capture, a busy box).
    let f_wide = states[0].fit.focal_px;
    let mut video_latency_s = None;
    for attempt in 1..=LATENCY_TRIES {
        progress(&format!(
            "video latency: a slow pan at the widest state (try {attempt} of {LATENCY_TRIES})"
        ));
        video_latency_s = latency_once(src, cam, clock, plan, f_wide)?;
        if video_latency_s.is_some() {
            break;
        }
    }
    Ok(Calibration {
        states,
        lens: lens.unwrap_or_default(),
        video_latency_s,
        camera_s: clock.now() - t_start,
    })
}

/// How often the latency's slow pan is tried before the fragment says it was not measured.
const LATENCY_TRIES: usize = 3;

/// One slow pan at the widest state from the home pose: its latency, or none where consecutive
/// frames did not overlap.
fn latency_once(
    src: &mut dyn FrameSource,
    cam: &mut dyn PtzCamera,
    clock: &dyn Clock,
    plan: &Plan,
    f_wide: f64,
) -> Result<Option<f64>, CalibrateError> {
    let home = (plan.home_pan_rad, plan.home_tilt_rad);
    // The slowest the camera turns at or above the plan's rate: a VISCA head's slowest code is
    // 2.5°/s, and 1°/s would be sent as a stop.
    let mut rate = plan.latency_rate_rad_s;
    for _ in 0..12 {
        let cmd = PtzCommand::PanTiltRate {
            pan_rad_s: rate,
            tilt_rad_s: 0.0,
        };
        match cam.motion_of(&cmd) {
            crate::ptz::Motion::Rate(p, _) if p.abs() > 1e-9 => break,
            _ => rate *= 1.5,
        }
    }
    cam.command(PtzCommand::Zoom { state: 0 })
        .map_err(|e| err(format!("zoom: {e}")))?;
    cam.command(PtzCommand::PanTiltAbsolute {
        pan_rad: home.0,
        tilt_rad: home.1,
    })
    .map_err(|e| err(format!("move: {e}")))?;
    wait_still(cam, clock, Some(home), Some(0), plan.move_timeout_s)?;
    // Frames kept 0.2 s apart at least (a slow pan moves the image a few pixels in that), their
    // shifts computed after the recording so that the matching does not hold up the capture.
    let mut replies: Vec<(f64, f64)> = Vec::new();
    let mut kept: Vec<(f64, RgbImage)> = Vec::new();
    let t0 = clock.now();
    let mut started = false;
    let mut stopped = false;
    while clock.now() < t0 + 4.0 {
        let now = clock.now() - t0;
        if !started && now >= 1.0 {
            cam.command(PtzCommand::PanTiltRate {
                pan_rad_s: rate,
                tilt_rad_s: 0.0,
            })
            .map_err(|e| err(format!("rate: {e}")))?;
            started = true;
        }
        if started && !stopped && now >= 2.5 {
            cam.command(PtzCommand::Stop)
                .map_err(|e| err(format!("stop: {e}")))?;
            stopped = true;
        }
        let r = cam
            .query()
            .map_err(|e| err(format!("position query: {e}")))?;
        // A Panasonic zoom reading carries the last pan, not a new one.
        if r.has_pan_tilt {
            replies.push((r.t_s, r.pan_rad));
        }
        if let Ok(Some(f)) = src.next_frame(Duration::from_millis(20)) {
            if kept.last().is_none_or(|(t, _)| f.t_s - t >= 0.2) && kept.len() < 40 {
                kept.push((f.t_s, f.image.into_rgb()));
            }
        }
    }
    replies.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut frames = Vec::new();
    let mut image_pan = 0.0;
    for (i, (t, im)) in kept.iter().enumerate() {
        if i > 0 {
            // The replies' pan over the interval, as the guess (the images lag it by the latency
            // sought, a fraction of a degree at this rate).
            let guess = pan_at(&replies, *t) - pan_at(&replies, kept[i - 1].0);
            match image_pan_shift(&kept[i - 1].1, im, f_wide, home.1, guess) {
                Some(s) => image_pan += s,
                None => {
                    frames.clear();
                    break;
                }
            }
        }
        frames.push((*t, image_pan));
    }
    if !stopped {
        let _ = cam.command(PtzCommand::Stop);
    }
    Ok(latency_by_xcorr(&replies, &frames, 0.5))
}

/// The optional check with the ring at a measured distance: at each zoom state, pointed at
/// `(pan_rad, tilt_rad)` where the ring is, one frame once the head stands still.
pub fn ring_frames(
    src: &mut dyn FrameSource,
    cam: &mut dyn PtzCamera,
    clock: &dyn Clock,
    plan: &Plan,
    pan_rad: f64,
    tilt_rad: f64,
    mut progress: impl FnMut(&str),
) -> Result<Vec<RgbImage>, CalibrateError> {
    let n = plan.hfov_rad.len();
    let mut out = Vec::with_capacity(n);
    for k in 0..n {
        progress(&format!("ring check: zoom state {} of {n}", k + 1));
        cam.command(PtzCommand::Zoom { state: k as u8 })
            .map_err(|e| err(format!("zoom: {e}")))?;
        cam.command(PtzCommand::PanTiltAbsolute { pan_rad, tilt_rad })
            .map_err(|e| err(format!("move: {e}")))?;
        wait_still(
            cam,
            clock,
            Some((pan_rad, tilt_rad)),
            Some(k as u8),
            plan.move_timeout_s,
        )?;
        out.push(frame_after(src, clock, plan.settle_s)?);
    }
    Ok(out)
}

/// The replies' pan at `t` ([`super::pan_between`]), held at the first or last reply beyond them.
fn pan_at(replies: &[(f64, f64)], t: f64) -> f64 {
    super::pan_between(replies, t).unwrap_or_else(|| match (replies.first(), replies.last()) {
        (Some(a), _) if t < a.0 => a.1,
        (_, Some(b)) => b.1,
        _ => 0.0,
    })
}
