// Size: the lens from patch matches between frames (the matcher, the rotation model, its solve and the latency fit); 270 lines of tests.
//! The lens from the scene's own texture (issue 22 item 3, its measurement): frames taken before
//! and after small known pan/tilt moves of a head that turns about its own centre. A pure
//! rotation moves every pixel by a map that depends only on the focal length, the principal point
//! and the distortion, so patches matched between the frames (normalised cross-correlation with a
//! sub-pixel peak) fix those by least squares. No target is needed.

pub mod drive;

use crate::geometry::CameraView;
use crate::lens::LensAt;
use crate::types::RgbImage;

/// A frame and the head's pose when it was exposed (the position reply's pan and tilt).
pub struct PosedFrame<'a> {
    pub image: &'a RgbImage,
    pub pan_rad: f64,
    pub tilt_rad: f64,
}

/// The lens terms and focal length the fit gives.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    pub focal_px: f64,
    pub lens: LensAt,
    /// Patches matched, and the RMS of their residuals (px).
    pub matches: usize,
    pub rms_px: f64,
}

impl Intrinsics {
    /// The horizontal field of view of the fitted focal length.
    pub fn hfov_rad(&self, width: f64) -> f64 {
        2.0 * ((width / 2.0) / self.focal_px).atan()
    }
}

/// Errors of a calibration.
#[derive(Debug, thiserror::Error)]
pub enum CalibrateError {
    #[error("{0} patches matched between the frames (at least 12 needed): point the camera at texture (a facade, trees), not sky, and move less")]
    TooFewMatches(usize),
    #[error("frames of different sizes")]
    Size,
    #[error("{0}")]
    Camera(String),
}

fn gray(img: &RgbImage) -> Vec<f32> {
    img.as_raw()
        .chunks_exact(3)
        .map(|p| 0.299 * p[0] as f32 + 0.587 * p[1] as f32 + 0.114 * p[2] as f32)
        .collect()
}

/// Half the side of a matched patch, and of the search around the predicted place.
const HALF: i64 = 20;
const SEARCH: i64 = 14;
/// A match counts when its correlation peak is at least this.
const MIN_NCC: f32 = 0.85;

/// Normalised cross-correlation of A's patch at (ax, ay) with B's at (bx, by).
fn ncc(a: &[f32], b: &[f32], w: usize, ax: i64, ay: i64, bx: i64, by: i64) -> f32 {
    let n = ((2 * HALF + 1) * (2 * HALF + 1)) as f32;
    let (mut sa, mut sb, mut saa, mut sbb, mut sab) = (0.0f32, 0.0, 0.0, 0.0, 0.0);
    for dy in -HALF..=HALF {
        let ra = ((ay + dy) as usize) * w;
        let rb = ((by + dy) as usize) * w;
        for dx in -HALF..=HALF {
            let va = a[ra + (ax + dx) as usize];
            let vb = b[rb + (bx + dx) as usize];
            sa += va;
            sb += vb;
            saa += va * va;
            sbb += vb * vb;
            sab += va * vb;
        }
    }
    let cov = sab - sa * sb / n;
    let var = ((saa - sa * sa / n) * (sbb - sb * sb / n)).max(1e-6);
    cov / var.sqrt()
}

/// Where A's pixel lands in B for a camera with focal length `f` and lens `l`, rotating from A's
/// pose to B's.
fn predict(
    p: (f64, f64),
    f: f64,
    l: &LensAt,
    va: &CameraView,
    vb: &CameraView,
) -> Option<(f64, f64)> {
    let (w, h) = (va.width, va.height);
    let (iu, iv) = l.to_ideal_px(p.0, p.1, f, w, h);
    let ray = va.to_base([f, -(iu - w / 2.0), -(iv - h / 2.0)]);
    let c = vb.to_camera(ray);
    if c[0] <= 1e-9 {
        return None;
    }
    let (u, v) = (w / 2.0 - f * c[1] / c[0], h / 2.0 - f * c[2] / c[0]);
    Some(l.to_observed_px(u, v, f, w, h))
}

fn view(p: &PosedFrame, f: f64) -> CameraView {
    let (w, h) = (p.image.width() as f64, p.image.height() as f64);
    CameraView {
        pan: p.pan_rad,
        tilt: p.tilt_rad,
        hfov: 2.0 * ((w / 2.0) / f).atan(),
        width: w,
        height: h,
    }
}

/// One matched patch: its centre in A and where it was found in B.
type Match = ((f64, f64), (f64, f64));

/// Patches on a grid over A, found in B around where (f, l) predicts them.
fn match_pair(a: &PosedFrame, b: &PosedFrame, f: f64, l: &LensAt) -> Vec<Match> {
    let (w, h) = (a.image.width() as i64, a.image.height() as i64);
    let (ga, gb) = (gray(a.image), gray(b.image));
    let (va, vb) = (view(a, f), view(b, f));
    let margin = HALF + SEARCH + 2;
    let (cols, rows) = (16, 9);
    let mut out = Vec::new();
    for r in 0..rows {
        for c in 0..cols {
            let ax = margin + (w - 2 * margin) * c / (cols - 1);
            let ay = margin + (h - 2 * margin) * r / (rows - 1);
            let Some((px, py)) = predict((ax as f64 + 0.5, ay as f64 + 0.5), f, l, &va, &vb) else {
                continue;
            };
            let (cx, cy) = ((px - 0.5).round() as i64, (py - 0.5).round() as i64);
            if cx - SEARCH - HALF - 1 < 0
                || cy - SEARCH - HALF - 1 < 0
                || cx + SEARCH + HALF + 1 >= w
                || cy + SEARCH + HALF + 1 >= h
            {
                continue;
            }
            let mut best = (f32::MIN, 0, 0);
            let mut scores = vec![f32::MIN; ((2 * SEARCH + 1) * (2 * SEARCH + 1)) as usize];
            for dy in -SEARCH..=SEARCH {
                for dx in -SEARCH..=SEARCH {
                    let s = ncc(&ga, &gb, w as usize, ax, ay, cx + dx, cy + dy);
                    scores[((dy + SEARCH) * (2 * SEARCH + 1) + dx + SEARCH) as usize] = s;
                    if s > best.0 {
                        best = (s, dx, dy);
                    }
                }
            }
            let (s, dx, dy) = best;
            if s < MIN_NCC || dx.abs() == SEARCH || dy.abs() == SEARCH {
                continue;
            }
            let at = |x: i64, y: i64| {
                scores[((y + SEARCH) * (2 * SEARCH + 1) + x + SEARCH) as usize] as f64
            };
            let peak = |m: f64, z: f64, p: f64| {
                let d = m - 2.0 * z + p;
                if d.abs() < 1e-9 {
                    0.0
                } else {
                    (0.5 * (m - p) / d).clamp(-0.5, 0.5)
                }
            };
            let sx = peak(at(dx - 1, dy), at(dx, dy), at(dx + 1, dy));
            let sy = peak(at(dx, dy - 1), at(dx, dy), at(dx, dy + 1));
            out.push((
                (ax as f64 + 0.5, ay as f64 + 0.5),
                ((cx + dx) as f64 + 0.5 + sx, (cy + dy) as f64 + 0.5 + sy),
            ));
        }
    }
    out
}

/// How far the head turned in pan between two frames, from the image: each patch matched between
/// them around where a pan of `guess_rad` puts it (the shift beyond that must stay within the
/// search, 14 px), what is beyond divided by how far a pan moves that pixel (the rotation model at
/// the head's tilt, so off-centre patches count right), the median of those. For the latency
/// measurement, where the head pans slowly and the replies give the guess.
pub fn image_pan_shift(
    a: &RgbImage,
    b: &RgbImage,
    focal_px: f64,
    tilt_rad: f64,
    guess_rad: f64,
) -> Option<f64> {
    let posed = |image, pan_rad| PosedFrame {
        image,
        pan_rad,
        tilt_rad,
    };
    let (pa, pb) = (posed(a, 0.0), posed(b, guess_rad));
    let ms = match_pair(&pa, &pb, focal_px, &LensAt::default());
    if ms.len() < 8 {
        return None;
    }
    let eps = 1e-4;
    let va = view(&pa, focal_px);
    let vg = view(&pb, focal_px);
    let mut per: Vec<f64> = ms
        .iter()
        .filter_map(|(p, q)| {
            let guessed = predict(*p, focal_px, &LensAt::default(), &va, &vg)?;
            let vm = CameraView {
                pan: guess_rad + eps,
                ..vg
            };
            let moved = predict(*p, focal_px, &LensAt::default(), &va, &vm)?;
            let du_per_rad = (moved.0 - guessed.0) / eps;
            (du_per_rad.abs() > 1.0).then(|| guess_rad + (q.0 - guessed.0) / du_per_rad)
        })
        .collect();
    if per.len() < 8 {
        return None;
    }
    per.sort_by(f64::total_cmp);
    Some(per[per.len() / 2])
}

/// The ring check's range: Eq. (4) from the detected ellipse's major axis once the lens is taken
/// out of it (as the localiser does), in a frame `width`×`height` at `hfov_rad`.
pub fn ring_range(
    e: &crate::types::Ellipse,
    width: f64,
    height: f64,
    hfov_rad: f64,
    lens: &LensAt,
    diameter_m: f64,
) -> f64 {
    let f = crate::geometry::focal_px(hfov_rad, width);
    let ideal = lens.ellipse_to_ideal(e, f, width, height);
    crate::estimate::range::range_from_size(diameter_m, width, 2.0 * ideal.a, hfov_rad)
}

/// The replies' pan at `t` (time-sorted (time, pan)), linear between the two around it; `None`
/// outside them.
pub(crate) fn pan_between(replies: &[(f64, f64)], t: f64) -> Option<f64> {
    let i = replies.partition_point(|r| r.0 <= t);
    if i == 0 || i >= replies.len() {
        return None;
    }
    let (a, b) = (replies[i - 1], replies[i]);
    Some(a.1 + (b.1 - a.1) * (t - a.0) / (b.0 - a.0))
}

/// The video latency: the lag at which the pan angle the images show (`frames`: arrival time,
/// cumulative pan from [`image_pan_shift`]) best matches the pan the position replies report
/// (`replies`: time, pan), searched from 0 to `max_lag_s` by least squares over the lag with a
/// free offset, refined to a fraction of a millisecond by a parabola through the best three.
/// The head must move during the recording (a commanded start and stop); `None` when it did not.
pub fn latency_by_xcorr(
    replies: &[(f64, f64)],
    frames: &[(f64, f64)],
    max_lag_s: f64,
) -> Option<f64> {
    if replies.len() < 4 || frames.len() < 4 {
        return None;
    }
    let pan_at = |t: f64| pan_between(replies, t);
    let cost = |lag: f64| -> Option<f64> {
        let d: Vec<f64> = frames
            .iter()
            .filter_map(|&(t, img)| pan_at(t - lag).map(|p| img - p))
            .collect();
        if d.len() < frames.len() / 2 {
            return None;
        }
        let m = d.iter().sum::<f64>() / d.len() as f64;
        Some(d.iter().map(|x| (x - m).powi(2)).sum::<f64>() / d.len() as f64)
    };
    let step = 0.001;
    let costs: Vec<(f64, f64)> = (0..=(max_lag_s / step) as usize)
        .filter_map(|k| cost(k as f64 * step).map(|c| (k as f64 * step, c)))
        .collect();
    let (i, _) = costs
        .iter()
        .enumerate()
        .min_by(|a, b| a.1 .1.total_cmp(&b.1 .1))?;
    // Flat: the head did not move.
    let spread = costs.iter().map(|c| c.1).fold(f64::MIN, f64::max) - costs[i].1;
    if spread <= 1e-12 {
        return None;
    }
    let lag = costs[i].0;
    if i == 0 || i + 1 >= costs.len() {
        return Some(lag);
    }
    let (m, z, p) = (costs[i - 1].1, costs[i].1, costs[i + 1].1);
    let d = m - 2.0 * z + p;
    Some(if d > 0.0 {
        lag + 0.5 * step * (m - p) / d
    } else {
        lag
    })
}

/// [f, principal offset u, v, k1].
type P = [f64; 4];

fn unpack(x: &P) -> (f64, LensAt) {
    (
        x[0],
        LensAt {
            offset_px: [x[1], x[2]],
            k1: x[3],
            k2: 0.0,
        },
    )
}

fn residuals(pairs: &[(&PosedFrame, &PosedFrame, Vec<Match>)], x: &P) -> Vec<f64> {
    let (f, l) = unpack(x);
    let mut r = Vec::new();
    for (a, b, ms) in pairs {
        let (va, vb) = (view(a, f), view(b, f));
        for (pa, pb) in ms {
            match predict(*pa, f, &l, &va, &vb) {
                Some(q) => {
                    r.push(q.0 - pb.0);
                    r.push(q.1 - pb.1);
                }
                None => {
                    r.push(1e3);
                    r.push(1e3);
                }
            }
        }
    }
    r
}

/// Fits the focal length, principal point and k1 to frame pairs taken at one zoom state (each
/// pair: before and after a small known move), starting from the focal length `f0` (the
/// configured HFOV's). Matches twice: once on the start's prediction, again on the fit's.
pub fn fit(pairs: &[(PosedFrame, PosedFrame)], f0: f64) -> Result<Intrinsics, CalibrateError> {
    fit_inner(pairs, [f0, 0.0, 0.0, 0.0], [true; 4])
}

/// The focal length alone, the lens held at `lens` (measured at a wider state): at a narrow state
/// the principal point and the distortion barely move the pixels a small rotation moves, while
/// the focal length sets the whole shift.
pub fn fit_focal(
    pairs: &[(PosedFrame, PosedFrame)],
    f0: f64,
    lens: &LensAt,
) -> Result<Intrinsics, CalibrateError> {
    fit_inner(
        pairs,
        [f0, lens.offset_px[0], lens.offset_px[1], lens.k1],
        [true, false, false, false],
    )
}

fn fit_inner(
    pairs: &[(PosedFrame, PosedFrame)],
    x0: P,
    free: [bool; 4],
) -> Result<Intrinsics, CalibrateError> {
    for (a, b) in pairs {
        if a.image.dimensions() != b.image.dimensions() {
            return Err(CalibrateError::Size);
        }
    }
    let mut x: P = x0;
    let mut last = (0, 0.0);
    for _round in 0..2 {
        let (f, l) = unpack(&x);
        let matched: Vec<(&PosedFrame, &PosedFrame, Vec<Match>)> = pairs
            .iter()
            .map(|(a, b)| (a, b, match_pair(a, b, f, &l)))
            .collect();
        let n: usize = matched.iter().map(|m| m.2.len()).sum();
        if n < 12 {
            return Err(CalibrateError::TooFewMatches(n));
        }
        x = solve(&matched, x, free);
        // One pass of outlier rejection: residuals beyond 3× the median go.
        let r = residuals(&matched, &x);
        let mut mags: Vec<f64> = r.chunks(2).map(|c| c[0].hypot(c[1])).collect();
        let mut sorted = mags.clone();
        sorted.sort_by(f64::total_cmp);
        let cut = 3.0 * sorted[sorted.len() / 2].max(0.05);
        let mut k = 0;
        let kept: Vec<(&PosedFrame, &PosedFrame, Vec<Match>)> = matched
            .into_iter()
            .map(|(a, b, ms)| {
                let ms: Vec<Match> = ms
                    .into_iter()
                    .filter(|_| {
                        let keep = mags[k] <= cut;
                        k += 1;
                        keep
                    })
                    .collect();
                (a, b, ms)
            })
            .collect();
        x = solve(&kept, x, free);
        mags = residuals(&kept, &x)
            .chunks(2)
            .map(|c| c[0].hypot(c[1]))
            .collect();
        let rms = (mags.iter().map(|m| m * m).sum::<f64>() / mags.len().max(1) as f64).sqrt();
        last = (mags.len(), rms);
    }
    let (f, lens) = unpack(&x);
    Ok(Intrinsics {
        focal_px: f,
        lens,
        matches: last.0,
        rms_px: last.1,
    })
}

/// Levenberg–Marquardt on the four parameters.
fn solve(matched: &[(&PosedFrame, &PosedFrame, Vec<Match>)], x: P, free: [bool; 4]) -> P {
    let mut lm = crate::lsq::Lm::<4>::new(50);
    lm.free = free;
    lm.minimise(
        x,
        |x| residuals(matched, x),
        |x| [1e-3 * x[0].abs().max(1.0), 1e-2, 1e-2, 1e-5],
        |_| false,
    )
    .0
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::render::{Backdrop, Lighting, Renderer, RobotPose, SceneConfig};

    /// The S path's facade through a lens with a shifted principal point and barrel (or
    /// pincushion) distortion, at the widest state, moved 5° either way in pan, 8° in tilt and
    /// diagonally: the fit gives the focal length within 0.5 %, the principal point within 3 px
    /// and k1 within 0.02 (issue 22's bounds), from a start 4 % off. Measured: f within 0.03 %,
    /// the principal point within 2.1 px, k1 within 0.005 (smaller tilt moves left the principal
    /// point's v 5 px off: its signal grows with the move).
    #[test]
    fn the_lens_comes_back_from_small_moves() {
        for (seed, truth) in [
            (
                3,
                LensAt {
                    offset_px: [9.0, -6.0],
                    k1: -0.07,
                    k2: 0.0,
                },
            ),
            (
                4,
                LensAt {
                    offset_px: [-15.0, 12.0],
                    k1: 0.05,
                    k2: 0.0,
                },
            ),
        ] {
            lens_case(seed, truth);
        }
    }

    /// The S path's facade, rendered at 1280×720 with the robot far behind the camera (the frames
    /// show the scene only), through `lens`, at a pan and tilt.
    struct Facade {
        r: Renderer,
        hfov: f64,
    }

    impl Facade {
        const W: u32 = 1280;

        fn new(seed: u64, hfov_deg: f64) -> Self {
            let scene = SceneConfig {
                width: Self::W,
                height: 720,
                ..SceneConfig::for_scene(Backdrop::Building, Lighting::Day)
            };
            Facade {
                r: Renderer::new(scene, seed),
                hfov: hfov_deg.to_radians(),
            }
        }

        fn shot(&self, k: u64, pan: f64, tilt: f64, lens: &LensAt) -> RgbImage {
            let v = CameraView {
                pan,
                tilt,
                hfov: self.hfov,
                width: Self::W as f64,
                height: 720.0,
            };
            let robot = RobotPose::level([-500.0, 0.0, 0.0]);
            self.r.render_through(k, &v, &v, &robot, &robot, 1.0, lens)
        }
    }

    /// At the narrowest state (8.59°) with the moves scaled to its view (0.8° in pan, 1.3° in
    /// tilt), the lens held at the wide state's (2 px off, as measured there): the focal length
    /// within 0.5 % from a start 4 % off (measured: 0.02 %).
    #[test]
    fn the_focal_length_of_a_narrow_state_comes_back() {
        let facade = Facade::new(5, 8.59);
        let (w, hfov) = (Facade::W, facade.hfov);
        let truth = LensAt {
            offset_px: [9.0, -6.0],
            k1: -0.07,
            k2: 0.0,
        };
        let shot = |k: u64, pan: f64, tilt: f64| facade.shot(k, pan, tilt, &truth);
        let (p0, t0) = (0.02, 0.1);
        let (d, e) = (hfov / 10.0, hfov / 6.5);
        let moves = [(d, 0.0), (-d, 0.0), (0.0, e), (0.0, -e)];
        let i0 = shot(0, p0, t0);
        let shots: Vec<RgbImage> = moves
            .iter()
            .enumerate()
            .map(|(k, (dp, dt))| shot(k as u64 + 1, p0 + dp, t0 + dt))
            .collect();
        let pose = |image, pan_rad, tilt_rad| PosedFrame {
            image,
            pan_rad,
            tilt_rad,
        };
        let pairs: Vec<(PosedFrame, PosedFrame)> = moves
            .iter()
            .zip(&shots)
            .map(|((dp, dt), im)| (pose(&i0, p0, t0), pose(im, p0 + dp, t0 + dt)))
            .collect();
        let f_true = crate::geometry::focal_px(hfov, w as f64);
        // The wide state's measurement is about 2 px off in the principal point.
        let held = LensAt {
            offset_px: [7.0, -5.6],
            ..truth
        };
        let got = fit_focal(&pairs, f_true * 0.96, &held).unwrap();
        eprintln!("{got:?}, true f {f_true:.2}");
        assert!(
            (got.focal_px / f_true - 1.0).abs() < 0.005,
            "{got:?} vs {f_true}"
        );
        assert_eq!(got.lens, held);
    }

    /// A head that starts panning at 6°/s and stops (accelerating at 150°/s²), its position
    /// replies every 40 ms with 0.01° of noise, frames every 40 ms arriving 137 ms after their
    /// exposure with the image's pan 0.005° noisy: the latency comes back within 15 ms (issue 22's
    /// bound; measured within 1 ms). A still head gives none.
    #[test]
    fn the_video_latency_comes_back_from_a_start_and_a_stop() {
        use rand::SeedableRng;
        use rand_distr::{Distribution, Normal};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let g = Normal::new(0.0, 1.0).unwrap();
        let (v, acc) = (6f64.to_radians(), 150f64.to_radians());
        let speed = |t: f64| {
            if t < 1.0 {
                0.0
            } else if t < 3.0 {
                ((t - 1.0) * acc).min(v)
            } else {
                (v - (t - 3.0) * acc).max(0.0)
            }
        };
        // Integrate the pan on a fine grid.
        let dt = 1e-4;
        let pan: Vec<f64> = (0..50_000)
            .scan(0.0, |p, k| {
                *p += speed(k as f64 * dt) * dt;
                Some(*p)
            })
            .collect();
        let pan_at = |t: f64| pan[((t / dt) as usize).min(pan.len() - 1)];
        let replies: Vec<(f64, f64)> = (0..110)
            .map(|k| {
                let t = 0.013 + 0.04 * k as f64;
                (t, pan_at(t) + 0.01f64.to_radians() * g.sample(&mut rng))
            })
            .collect();
        let latency = 0.137;
        let frames: Vec<(f64, f64)> = (0..100)
            .map(|k| {
                let t = 0.2 + 0.04 * k as f64;
                (
                    t + latency,
                    pan_at(t) + 0.005f64.to_radians() * g.sample(&mut rng),
                )
            })
            .collect();
        let got = latency_by_xcorr(&replies, &frames, 0.3).unwrap();
        eprintln!("latency {got:.4} s, true {latency}");
        assert!((got - latency).abs() < 0.015, "{got}");
        let still: Vec<(f64, f64)> = replies.iter().map(|r| (r.0, 0.0)).collect();
        let still_frames: Vec<(f64, f64)> = frames.iter().map(|f| (f.0, 0.0)).collect();
        assert_eq!(latency_by_xcorr(&still, &still_frames, 0.3), None);
    }

    /// The image's pan between two renders of the facade 0.3° apart, at the widest state: within
    /// 0.01° (measured: 0.0003°, a fifth of a pixel's worth).
    #[test]
    fn the_image_shows_how_far_the_head_panned() {
        let facade = Facade::new(6, 54.0);
        let (w, hfov) = (Facade::W, facade.hfov);
        let shot = |k: u64, pan: f64| facade.shot(k, pan, 0.1, &LensAt::default());
        let d = 0.3f64.to_radians();
        let f = crate::geometry::focal_px(hfov, w as f64);
        let got = image_pan_shift(&shot(0, 0.0), &shot(1, d), f, 0.1, 0.0).unwrap();
        // A pan of 1.5° (52 px here, beyond the search) is found around a guess 0.2° off.
        let far = 1.5f64.to_radians();
        let got_far = image_pan_shift(
            &shot(0, 0.0),
            &shot(2, far),
            f,
            0.1,
            far - 0.2f64.to_radians(),
        )
        .unwrap();
        assert!(
            (got_far - far).abs() < 0.01f64.to_radians(),
            "{}",
            got_far.to_degrees()
        );
        eprintln!("image pan {:.4}° for 0.3°", got.to_degrees());
        assert!(
            (got - d).abs() < 0.01f64.to_radians(),
            "{}",
            got.to_degrees()
        );
    }

    /// A ring 10 m away seen by an ideal 54° camera at 1920 px comes back at 10 m (to 1e-9); a
    /// barrel lens (k1 −0.1) shrinks a ring near the frame's edge, and taking it out changes the
    /// range by more than 1 %.
    #[test]
    fn the_ring_checks_range_takes_the_lens_out() {
        let (w, h, hfov) = (1920.0, 1080.0, 54f64.to_radians());
        let f = crate::geometry::focal_px(hfov, w);
        let e = crate::types::Ellipse {
            u: 960.0,
            v: 540.0,
            a: f * 0.15 / 10.0,
            b: f * 0.15 / 10.0,
            phi: 0.0,
        };
        let r = ring_range(&e, w, h, hfov, &LensAt::default(), 0.3);
        assert!((r - 10.0).abs() < 1e-9, "{r}");
        let barrel = LensAt {
            k1: -0.1,
            ..LensAt::default()
        };
        let edge = crate::types::Ellipse { u: 1800.0, ..e };
        let (plain, fixed) = (
            ring_range(&edge, w, h, hfov, &LensAt::default(), 0.3),
            ring_range(&edge, w, h, hfov, &barrel, 0.3),
        );
        assert!((fixed / plain - 1.0).abs() > 0.01, "{plain} {fixed}");
    }

    fn lens_case(seed: u64, truth: LensAt) {
        let facade = Facade::new(seed, 54.0);
        let (w, hfov) = (Facade::W, facade.hfov);
        let shot = |k: u64, pan: f64, tilt: f64| facade.shot(k, pan, tilt, &truth);
        let (p0, t0) = (0.0, 0.12);
        let d = 5f64.to_radians();
        let e = 8f64.to_radians();
        let moves = [(d, 0.0), (-d, 0.0), (0.0, e), (0.0, -e), (d, e), (-d, -e)];
        let i0 = shot(0, p0, t0);
        let shots: Vec<RgbImage> = moves
            .iter()
            .enumerate()
            .map(|(k, (dp, dt))| shot(k as u64 + 1, p0 + dp, t0 + dt))
            .collect();
        let pose = |image, pan_rad, tilt_rad| PosedFrame {
            image,
            pan_rad,
            tilt_rad,
        };
        let pairs: Vec<(PosedFrame, PosedFrame)> = moves
            .iter()
            .zip(&shots)
            .map(|((dp, dt), im)| (pose(&i0, p0, t0), pose(im, p0 + dp, t0 + dt)))
            .collect();
        // Start from a focal length 4 % off, as an uncalibrated table is.
        let f_true = crate::geometry::focal_px(hfov, w as f64);
        let got = fit(&pairs, f_true * 1.04).unwrap();
        eprintln!("{got:?}, true f {f_true:.2}");
        assert!(
            (got.focal_px / f_true - 1.0).abs() < 0.005,
            "{got:?} vs {f_true}"
        );
        let dp = (got.lens.offset_px[0] - truth.offset_px[0])
            .hypot(got.lens.offset_px[1] - truth.offset_px[1]);
        assert!(dp < 3.0, "{got:?} vs {truth:?}");
        assert!(
            (got.lens.k1 - truth.k1).abs() < 0.02,
            "{got:?} vs {truth:?}"
        );
    }
}
