// Size: the renderer's tests, one per property of the picture (geometry, light, blur, the lens), beside its timing cases.
use super::*;
use crate::geometry::{self, direction_to_az_el};

fn aimed_view(target: Vec3, hfov_deg: f64, w: u32, h: u32) -> CameraView {
    let (az, el) = direction_to_az_el(geometry::normalize(target));
    CameraView {
        pan: az,
        tilt: el,
        hfov: hfov_deg.to_radians(),
        width: w as f64,
        height: h as f64,
    }
}

/// A clean configuration (no noise, no JPEG, no distractors) at a reduced size for fast tests.
fn clean(backdrop: Backdrop, lighting: Lighting, w: u32, h: u32) -> SceneConfig {
    SceneConfig {
        width: w,
        height: h,
        noise_sigma: 0.0,
        jpeg_quality: 0,
        distractors: false,
        ..SceneConfig::for_scene(backdrop, lighting)
    }
}

/// Pixels whose green channel saturates: the LED cores and the brightest glow.
fn saturated_green(img: &RgbImage) -> Vec<(f64, f64)> {
    img.enumerate_pixels()
        .filter(|(_, _, p)| p[1] >= 250)
        .map(|(x, y, _)| (x as f64 + 0.5, y as f64 + 0.5))
        .collect()
}

fn mean_level(img: &RgbImage) -> f64 {
    img.as_raw().iter().map(|&b| b as f64).sum::<f64>() / img.as_raw().len() as f64
}

fn render_still(r: &Renderer, index: u64, view: &CameraView, pose: &RobotPose) -> RgbImage {
    r.render(index, view, view, pose, pose)
}

#[test]
fn same_inputs_give_identical_bytes_and_seed_changes_them() {
    let mut cfg = SceneConfig::for_scene(Backdrop::Building, Lighting::Day);
    cfg.width = 320;
    cfg.height = 184;
    let pose = RobotPose::level([9.0, 1.0, 5.0]);
    let view = aimed_view(pose.position, 30.0, cfg.width, cfg.height);
    let a = Renderer::new(cfg.clone(), 7);
    let b = Renderer::new(cfg.clone(), 7);
    let c = Renderer::new(cfg, 8);
    let fa = render_still(&a, 3, &view, &pose);
    let fb = render_still(&b, 3, &view, &pose);
    let fc = render_still(&c, 3, &view, &pose);
    assert!(fa.as_raw() == fb.as_raw(), "same seed and inputs differ");
    let differing = fa
        .as_raw()
        .iter()
        .zip(fc.as_raw())
        .filter(|(x, y)| x != y)
        .count();
    // Noise alone changes most bytes; require at least a tenth.
    assert!(
        differing > fa.as_raw().len() / 10,
        "only {differing} bytes differ between seeds"
    );
    // The frame index selects the noise stream.
    let fd = render_still(&a, 4, &view, &pose);
    assert!(
        fa.as_raw() != fd.as_raw(),
        "frame index does not change noise"
    );
}

#[test]
fn ring_centroid_matches_projection_seen_from_below() {
    let (w, h) = (960, 540);
    let r = Renderer::new(clean(Backdrop::Building, Lighting::Day, w, h), 1);
    // High elevation (≈ 81°): every bead faces the camera about equally and none is hidden, so
    // the light is symmetric about the ring centre.
    let pose = RobotPose {
        yaw: 0.4,
        ..RobotPose::level([1.2, 0.4, 8.0])
    };
    assert_eq!(r.visible_led_count(&pose), r.config().led_count);
    let view = aimed_view(pose.position, 18.11, w, h);
    let img = render_still(&r, 0, &view, &pose);
    let px = saturated_green(&img);
    assert!(px.len() > 100, "only {} saturated pixels", px.len());
    let n = px.len() as f64;
    let cu = px.iter().map(|p| p.0).sum::<f64>() / n;
    let cv = px.iter().map(|p| p.1).sum::<f64>() / n;
    let (u, v, _) = view.project(pose.position).unwrap();
    let err = (cu - u).hypot(cv - v);
    assert!(
        err < 2.0,
        "centroid ({cu:.2}, {cv:.2}) vs projection ({u:.2}, {v:.2}): {err:.2} px"
    );
}

#[test]
fn ring_extent_matches_projected_diameter_on_the_s_path() {
    let (w, h) = (960, 540);
    let r = Renderer::new(clean(Backdrop::Building, Lighting::Day, w, h), 2);
    let pose = RobotPose {
        roll: 0.05,
        pitch: -0.08,
        yaw: 1.0,
        position: [9.5, -2.0, 7.0],
    };
    for hfov in [12.99, 30.67] {
        let view = aimed_view(pose.position, hfov, w, h);
        let img = render_still(&r, 0, &view, &pose);
        let px = saturated_green(&img);
        let (umin, umax) = px
            .iter()
            .fold((f64::MAX, f64::MIN), |a, p| (a.0.min(p.0), a.1.max(p.0)));
        let (vmin, vmax) = px
            .iter()
            .fold((f64::MAX, f64::MIN), |a, p| (a.0.min(p.1), a.1.max(p.1)));
        let rho = geometry::norm(pose.position);
        let expect = r.config().ring_diameter_m * view.focal() / rho;
        // The major axis of the ellipse is horizontal for a near-level ring (DESIGN.md, §III-F).
        let got = umax - umin;
        let rel = (got - expect).abs() / expect;
        assert!(
            rel < 0.15,
            "hfov {hfov}: extent {got:.1} px vs D·f/ρ = {expect:.1} px ({:.0} %)",
            rel * 100.0
        );
        // The box centre sits on the projected ring centre (bead brightness does not bias it).
        let (u, v, _) = view.project(pose.position).unwrap();
        let du = (umin + umax) / 2.0 - u;
        let dv = (vmin + vmax) / 2.0 - v;
        assert!(
            du.abs() < 2.0 && dv.abs() < 2.0,
            "hfov {hfov}: box centre off by ({du:.2}, {dv:.2}) px"
        );
    }
}

#[test]
fn fewer_leds_visible_from_the_side_than_from_below() {
    let r = Renderer::new(clean(Backdrop::Outdoor, Lighting::Day, 64, 64), 0);
    let n = r.config().led_count;
    let below = r.visible_led_count(&RobotPose::level([0.3, 0.2, 8.0]));
    let side = r.visible_led_count(&RobotPose::level([8.0, 0.0, 0.5]));
    let above = r.visible_led_count(&RobotPose::level([6.0, 0.0, -1.0]));
    assert_eq!(below, n, "from straight below all {n} beads should show");
    // Legs and the slung battery hide at least four beads from 3.6° elevation.
    assert!(side + 4 <= below, "side {side} vs below {below}");
    assert_eq!(
        above, 0,
        "seen from above the ring plane no bead emits towards the camera"
    );
}

#[test]
fn dark_scene_is_far_darker_than_day() {
    let (w, h) = (480, 270);
    let pose = RobotPose::level([3.0, 0.5, 1.8]);
    let view = aimed_view(pose.position, 54.0, w, h);
    let mean_of = |lighting| {
        let mut cfg = SceneConfig::for_scene(Backdrop::Indoor, lighting);
        cfg.width = w;
        cfg.height = h;
        mean_level(&render_still(&Renderer::new(cfg, 5), 0, &view, &pose))
    };
    let dark = mean_of(Lighting::Dark);
    let mixed = mean_of(Lighting::IndoorMixed);
    let mut day_cfg = SceneConfig::for_scene(Backdrop::Building, Lighting::Day);
    day_cfg.width = w;
    day_cfg.height = h;
    let bpose = RobotPose::level([9.0, 0.0, 6.0]);
    let bview = aimed_view(bpose.position, 54.0, w, h);
    let day = mean_level(&render_still(&Renderer::new(day_cfg, 5), 0, &bview, &bpose));
    assert!(
        dark < 0.25 * mixed,
        "dark {dark:.1} vs indoor mixed {mixed:.1}"
    );
    assert!(dark < 0.25 * day, "dark {dark:.1} vs building day {day:.1}");
    // Low camera brightness (§III-E): the day frame is not washed out.
    assert!(day > 40.0 && day < 130.0, "day mean {day:.1}");
}

#[test]
fn motion_blur_moves_the_light_centroid_by_half_the_travel_and_stretches_it() {
    let (w, h) = (960, 540);
    let r = Renderer::new(clean(Backdrop::Building, Lighting::Day, w, h), 3);
    // 0.06 m in one 20 ms exposure (3 m/s) across the view.
    let p0 = RobotPose::level([9.0, 0.0, 6.0]);
    let p1 = RobotPose::level([9.0, -0.06, 6.0]);
    let view = aimed_view(p0.position, 18.11, w, h);
    // Green light: weight = green excess over the other channels; extent = clearly green pixels.
    let measure = |img: &RgbImage| {
        let (mut sw, mut su) = (0.0, 0.0);
        let (mut lo, mut hi) = (f64::MAX, f64::MIN);
        for (x, _, p) in img.enumerate_pixels() {
            let (g, other) = (p[1] as f64, p[0].max(p[2]) as f64);
            let u = x as f64 + 0.5;
            if g - other > 0.0 {
                sw += g - other;
                su += (g - other) * u;
            }
            if g >= 50.0 && g >= 1.35 * other {
                lo = lo.min(u);
                hi = hi.max(u);
            }
        }
        (su / sw, hi - lo)
    };
    let (c_still, e_still) = measure(&r.render(0, &view, &view, &p0, &p0));
    let (c_move, e_move) = measure(&r.render(0, &view, &view, &p0, &p1));
    let travel = view.project(p1.position).unwrap().0 - view.project(p0.position).unwrap().0;
    let shift = c_move - c_still;
    assert!(
        (shift - travel / 2.0).abs() < 1.0,
        "centroid moved {shift:.2} px for a travel of {travel:.1} px"
    );
    // The streak's dim ends fall under the colour threshold: require most of the travel.
    let grown = e_move - e_still;
    assert!(
        grown > 0.7 * travel && grown < 1.1 * travel,
        "extent grew {grown:.1} px for a travel of {travel:.1} px"
    );
}

#[test]
fn invalid_configuration_is_rejected_with_the_value() {
    let base = SceneConfig::for_scene(Backdrop::Outdoor, Lighting::Day);
    let bad = SceneConfig {
        led_count: 0,
        ..base.clone()
    };
    let e = Renderer::try_new(bad, 0).unwrap_err();
    assert_eq!(e, RenderError::LedCount(0));
    assert!(e.to_string().contains("led_count 0"));
    let bad = SceneConfig {
        jpeg_quality: 101,
        ..base.clone()
    };
    assert!(Renderer::try_new(bad, 0)
        .unwrap_err()
        .to_string()
        .contains("101"));
    let bad = SceneConfig {
        exposure_s: f64::NAN,
        ..base
    };
    assert!(matches!(
        Renderer::try_new(bad, 0),
        Err(RenderError::Exposure(_))
    ));
}

/// Process CPU time (user + system) in seconds from /proc (Linux), for timings that a busy shared
/// machine disturbs less than wall-clock time; None elsewhere.
fn cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    let after = stat.rsplit_once(')')?.1;
    let f: Vec<&str> = after.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}

/// Writes example frames to /tmp/render-examples/ and prints per-frame timings.
/// `cargo test --release --lib sim::render::tests::examples_and_timing -- --ignored --nocapture`
#[test]
#[ignore]
fn examples_and_timing() {
    use std::time::Instant;
    let dir = std::path::PathBuf::from(
        std::env::var("RENDER_EXAMPLES").unwrap_or_else(|_| "/tmp/render-examples".into()),
    );
    std::fs::create_dir_all(&dir).unwrap();
    let cases: Vec<(&str, Backdrop, Lighting, RobotPose, f64, f64)> = vec![
        (
            "spath_zoom0",
            Backdrop::Building,
            Lighting::Day,
            RobotPose {
                roll: 0.04,
                pitch: -0.06,
                yaw: 0.3,
                position: [9.5, 2.0, 6.0],
            },
            54.0,
            0.0,
        ),
        (
            "spath_zoom7",
            Backdrop::Building,
            Lighting::Day,
            RobotPose {
                roll: 0.04,
                pitch: -0.06,
                yaw: 0.3,
                position: [9.5, 2.0, 6.0],
            },
            8.59,
            0.0,
        ),
        (
            "spath_zoom5_high",
            Backdrop::Building,
            Lighting::Day,
            RobotPose::level([10.0, -3.0, 11.5]),
            18.11,
            0.0,
        ),
        (
            "spath_zoom3_panning",
            Backdrop::Building,
            Lighting::Day,
            RobotPose::level([9.0, 0.0, 4.0]),
            30.67,
            0.6,
        ),
        (
            "indoor_mixed",
            Backdrop::Indoor,
            Lighting::IndoorMixed,
            RobotPose::level([3.0, 1.0, 1.8]),
            54.0,
            0.0,
        ),
        (
            "indoor_mixed_zoom4",
            Backdrop::Indoor,
            Lighting::IndoorMixed,
            RobotPose::level([3.5, -1.0, 1.2]),
            24.21,
            0.0,
        ),
        (
            "indoor_dark",
            Backdrop::Indoor,
            Lighting::Dark,
            RobotPose::level([3.0, 1.0, 1.8]),
            54.0,
            0.0,
        ),
        (
            "outdoor",
            Backdrop::Outdoor,
            Lighting::Day,
            RobotPose::level([20.0, -6.0, 8.8]),
            30.67,
            0.0,
        ),
        (
            "outdoor_zoom0",
            Backdrop::Outdoor,
            Lighting::Day,
            RobotPose::level([25.0, 8.0, 8.8]),
            54.0,
            0.0,
        ),
    ];
    for (name, backdrop, lighting, pose, hfov, pan_rate) in cases {
        let cfg = SceneConfig::for_scene(backdrop, lighting);
        let r = Renderer::new(cfg.clone(), 42);
        let view = aimed_view(pose.position, hfov, cfg.width, cfg.height);
        // A camera slewing at `pan_rate` rad/s over the exposure.
        let view1 = CameraView {
            pan: view.pan + pan_rate * cfg.exposure_s,
            ..view
        };
        let _ = r.render(0, &view, &view1, &pose, &pose); // warm-up
        let n = 10;
        let t = Instant::now();
        let cpu0 = cpu_seconds();
        let mut img = None;
        for i in 0..n {
            img = Some(r.render(i, &view, &view1, &pose, &pose));
        }
        let ms = t.elapsed().as_secs_f64() * 1000.0 / n as f64;
        let cpu_ms = match (cpu0, cpu_seconds()) {
            (Some(a), Some(b)) => (b - a) * 1000.0 / n as f64,
            _ => f64::NAN,
        };
        let img = img.unwrap();
        println!(
            "{name:22} {:.1} ms/frame wall, {cpu_ms:.1} ms CPU ({} threads), mean level {:.1}, visible LEDs {}",
            ms,
            rayon::current_num_threads(),
            mean_level(&img),
            r.visible_led_count(&pose)
        );
        img.save(dir.join(format!("{name}.png"))).unwrap();
    }
}

/// CPU time of this process in nanoseconds, summed over its threads (Linux schedstat), so that
/// timings on a busy shared machine count only the work done; None elsewhere.
fn cpu_ns() -> Option<u64> {
    let mut total = 0u64;
    for e in std::fs::read_dir("/proc/self/task").ok()? {
        let s = std::fs::read_to_string(e.ok()?.path().join("schedstat")).ok()?;
        total += s.split_whitespace().next()?.parse::<u64>().ok()?;
    }
    Some(total)
}

/// Cases for the stage timings: (name, backdrop, lighting, robot at exposure start and end,
/// hfov in degrees, pan rate in rad/s).
fn timing_cases() -> Vec<(
    &'static str,
    Backdrop,
    Lighting,
    RobotPose,
    RobotPose,
    f64,
    f64,
)> {
    let tilted = RobotPose {
        roll: 0.04,
        pitch: -0.06,
        yaw: 0.3,
        position: [9.5, 2.0, 6.0],
    };
    // 3 m/s sideways over a 20 ms exposure.
    let moved = |p: RobotPose, dy: f64| RobotPose {
        position: [p.position[0], p.position[1] + dy, p.position[2]],
        ..p
    };
    let indoor = RobotPose::level([3.0, 1.0, 1.8]);
    vec![
        (
            "spath_zoom0",
            Backdrop::Building,
            Lighting::Day,
            tilted,
            tilted,
            54.0,
            0.0,
        ),
        (
            "spath_zoom7",
            Backdrop::Building,
            Lighting::Day,
            tilted,
            tilted,
            8.59,
            0.0,
        ),
        (
            "spath_zoom7_moving",
            Backdrop::Building,
            Lighting::Day,
            tilted,
            moved(tilted, 0.06),
            8.59,
            0.0,
        ),
        (
            "spath_zoom3_panning",
            Backdrop::Building,
            Lighting::Day,
            tilted,
            moved(tilted, 0.06),
            30.67,
            0.6,
        ),
        (
            "indoor_mixed",
            Backdrop::Indoor,
            Lighting::IndoorMixed,
            indoor,
            indoor,
            54.0,
            0.0,
        ),
        (
            "indoor_dark_moving",
            Backdrop::Indoor,
            Lighting::Dark,
            indoor,
            moved(indoor, 0.12),
            24.21,
            0.2,
        ),
        (
            "outdoor",
            Backdrop::Outdoor,
            Lighting::Day,
            RobotPose::level([20.0, -6.0, 8.8]),
            RobotPose::level([20.0, -6.0, 8.8]),
            30.67,
            0.0,
        ),
    ]
}

/// Per-stage CPU milliseconds per frame (all threads), averaged over repeated frames.
/// `cargo test --release --lib sim::render::tests::stage_timing -- --ignored --nocapture`
#[test]
#[ignore]
fn stage_timing() {
    let reps = 16u64;
    // The lower quartile of per-frame CPU times: other jobs on a shared machine inflate some frames.
    let ms = |f: &mut dyn FnMut()| {
        f();
        let mut t: Vec<f64> = (0..reps)
            .map(|_| {
                let c0 = cpu_ns().unwrap_or(0);
                f();
                (cpu_ns().unwrap_or(0) - c0) as f64 / 1e6
            })
            .collect();
        t.sort_by(f64::total_cmp);
        t[t.len() / 4]
    };
    println!(
        "lower-quartile CPU ms/frame of {reps} frames, {} threads",
        rayon::current_num_threads()
    );
    for (name, b, l, p0, p1, hfov, pan_rate) in timing_cases() {
        let cfg = SceneConfig::for_scene(b, l);
        let r = Renderer::new(cfg.clone(), 42);
        let v0 = aimed_view(p0.position, hfov, cfg.width, cfg.height);
        let v1 = CameraView {
            pan: v0.pan + pan_rate * cfg.exposure_s,
            ..v0
        };
        let (w, h) = (cfg.width as usize, cfg.height as usize);
        let (cols, rows) = (w.div_ceil(BG_STEP), h.div_ceil(BG_STEP));
        let mid = lerp_view(&v0, &v1, 0.5);
        let mut buf = vec![0.0f32; cols * rows * 3];
        let bg = ms(&mut || r.world.render(&mid, &mut buf, cols, rows, BG_STEP));
        let centre_ray = v1.to_base([v1.focal(), 0.0, 0.0]);
        let (u, v, _) = v0.project(centre_ray).unwrap();
        let (du, dv) = ((u - w as f64 / 2.0) / 2.0, (v - h as f64 / 2.0) / 2.0);
        let clean = buf.clone();
        let smear = ms(&mut || {
            buf.copy_from_slice(&clean);
            post::motion_blur(&mut buf, cols, rows, du, dv)
        });
        let copy = ms(&mut || buf.copy_from_slice(&clean));
        let smear = smear - copy;
        let mut layer = None;
        let robot = ms(&mut || layer = r.robot_layer(&v0, &v1, &p0, &p1, Vec::new(), 1.0));
        let mut out = vec![0u8; w * h * 3];
        let finish = ms(&mut || {
            let up = post::Upsampler::new(&buf, cols, rows, BG_STEP, w);
            post::finish(
                &mut out,
                w,
                cfg.noise_sigma,
                [1; 32],
                &up,
                layer.as_ref(),
                1.0,
                None,
            );
        });
        let frame = out.clone();
        let jpeg = ms(&mut || {
            out.copy_from_slice(&frame);
            jpeg::round_trip(&mut out, w, h, cfg.jpeg_quality);
        });
        let mut k = 0;
        let total = ms(&mut || {
            k += 1;
            let _ = r.render(k, &v0, &v1, &p0, &p1);
        });
        println!(
            "{name:20} total {total:6.1} | bg {bg:5.1} smear({:4.1} px) {smear:5.1} robot {robot:5.1} upsample+layer+noise {finish:5.1} jpeg {jpeg:5.1}",
            du.hypot(dv) * 2.0
        );
    }
}

/// Mean green excess G − max(R, B) at the frame positions `at` (nearest pixel).
fn green_excess_at(img: &RgbImage, at: &[(f64, f64)]) -> f64 {
    let vals: Vec<f64> = at
        .iter()
        .map(|&(u, v)| {
            let p = img.get_pixel(u as u32, v as u32);
            p[1] as f64 - p[0].max(p[2]) as f64
        })
        .collect();
    vals.iter().sum::<f64>() / vals.len().max(1) as f64
}

#[test]
fn dark_room_window_mirrors_the_ring_and_the_day_facade_does_not() {
    // Ring near the far wall: its image in the ribbon window (x = 5.5) lies just below it.
    let pose = RobotPose::level([5.0, -1.0, 1.85]);
    let (w, h) = (640, 360);
    let view = aimed_view([5.5, -1.0, 1.75], 24.21, w, h);
    let rr = 0.15;
    let real = view.project(pose.position).unwrap();
    let real_r = view.focal() * rr / real.2;
    // Mirrored bead positions that lie clear of the real ring's glow.
    let mirrored: Vec<(f64, f64)> = (0..56)
        .filter_map(|i| {
            let a = std::f64::consts::TAU * (i as f64 + 0.5) / 56.0;
            let p = [
                11.0 - (pose.position[0] + rr * a.cos()),
                pose.position[1] + rr * a.sin(),
                pose.position[2],
            ];
            let (u, v, _) = view.project(p)?;
            let clear = (u - real.0).hypot(v - real.1) > real_r + 12.0;
            let inside = u >= 0.0 && v >= 0.0 && u < w as f64 && v < h as f64;
            (clear && inside).then_some((u, v))
        })
        .collect();
    assert!(
        mirrored.len() >= 20,
        "only {} mirrored beads clear",
        mirrored.len()
    );
    let dark = Renderer::new(clean(Backdrop::Indoor, Lighting::Dark, w, h), 3);
    let img = render_still(&dark, 0, &view, &pose);
    let g_dark = green_excess_at(&img, &mirrored);
    let day = Renderer::new(clean(Backdrop::Building, Lighting::Day, w, h), 3);
    let g_day = green_excess_at(&render_still(&day, 0, &view, &pose), &mirrored);
    // A bead's image through ~8 % glass still carries ~100 levels of green at its core; the day
    // facade is grey there.
    assert!(
        g_dark >= 40.0,
        "green excess at the mirror image {g_dark:.1} in the dark room"
    );
    assert!(
        g_day <= 15.0,
        "green excess {g_day:.1} at the same pixels by day outdoors"
    );
}

/// 72 points on a circle `gap_px` outside the 0.3-m ring's image (10 px: several glow σ, about
/// one bloom σ).
fn around_the_ring(view: &CameraView, pose: &RobotPose, gap_px: f64) -> Vec<(f64, f64)> {
    let (u, v, depth) = view.project(pose.position).unwrap();
    let r_px = view.focal() * 0.15 / depth;
    (0..72)
        .map(|i| {
            let a = std::f64::consts::TAU * i as f64 / 72.0;
            (u + (r_px + gap_px) * a.cos(), v + (r_px + gap_px) * a.sin())
        })
        .collect()
}

#[test]
fn night_bloom_widens_the_ring_beyond_its_glow() {
    // Far from the ring line the dark frame holds LED-coloured glare; by day it does not.
    let pose = RobotPose::level([3.0, 0.5, 1.8]);
    let (w, h) = (640, 360);
    let view = aimed_view(pose.position, 24.21, w, h);
    let ring = around_the_ring(&view, &pose, 10.0);
    let dark = Renderer::new(clean(Backdrop::Indoor, Lighting::Dark, w, h), 3);
    let g_dark = green_excess_at(&render_still(&dark, 0, &view, &pose), &ring);
    let mixed = Renderer::new(clean(Backdrop::Indoor, Lighting::IndoorMixed, w, h), 3);
    let g_mixed = green_excess_at(&render_still(&mixed, 0, &view, &pose), &ring);
    assert!(
        g_dark >= 8.0,
        "glare {g_dark:.1} levels outside the ring at night"
    );
    assert!(
        g_dark > g_mixed + 5.0,
        "night {g_dark:.1} vs day {g_mixed:.1}"
    );
}

#[test]
fn a_wider_iris_brightens_the_scene_and_lets_the_leds_bloom_by_day() {
    // The same day frame at the default set-up's exposure and at an automatic iris (half open:
    // 2^(5.5·0.25) = 2.6× the light): the background brightens in proportion until it clips, and
    // LED-coloured glare appears outside the ring where the default frame has none.
    let pose = RobotPose::level([3.0, 0.5, 1.8]);
    let (w, h) = (640, 360);
    let view = aimed_view(pose.position, 24.21, w, h);
    let ring = around_the_ring(&view, &pose, 10.0);
    let r = Renderer::new(clean(Backdrop::Indoor, Lighting::IndoorMixed, w, h), 3);
    let gain = crate::ptz::setup::LensState::factory().exposure_gain();
    let set_up = render_still(&r, 0, &view, &pose);
    let auto = r.render_exposed(0, &view, &view, &pose, &pose, gain);
    let (m1, m2) = (mean_level(&set_up), mean_level(&auto));
    assert!(
        m2 > 1.8 * m1,
        "mean level {m1:.1} → {m2:.1} at {gain:.2}× the light"
    );
    let (g1, g2) = (
        green_excess_at(&set_up, &ring),
        green_excess_at(&auto, &ring),
    );
    assert!(g2 > g1 + 5.0, "glare outside the ring {g1:.1} → {g2:.1}");
    assert!(saturated_green(&auto).len() > saturated_green(&set_up).len());
    // Gain 1 is the frame `render` gives.
    assert!(
        r.render_exposed(0, &view, &view, &pose, &pose, 1.0)
            .as_raw()
            == set_up.as_raw()
    );
}

#[test]
fn a_lens_moves_the_ring_where_its_model_says() {
    // A ring off the centre of a wide view: through a shifted, barrel-distorted lens the light's
    // centroid lands where the lens maps the ideal projection (within 1.5 px), tens of pixels from
    // where the ideal camera shows it.
    let (w, h) = (960, 540);
    let r = Renderer::new(clean(Backdrop::Building, Lighting::Day, w, h), 1);
    let pose = RobotPose::level([1.2, 0.4, 8.0]);
    let mut view = aimed_view(pose.position, 54.0, w, h);
    view.pan += 0.35;
    view.tilt -= 0.2;
    let lens = crate::lens::LensAt {
        offset_px: [10.0, -6.0],
        k1: -0.1,
        k2: 0.0,
    };
    let centroid = |img: &RgbImage| {
        let px = saturated_green(img);
        assert!(px.len() > 10, "only {} saturated pixels", px.len());
        let n = px.len() as f64;
        (
            px.iter().map(|p| p.0).sum::<f64>() / n,
            px.iter().map(|p| p.1).sum::<f64>() / n,
        )
    };
    let plain = centroid(&render_still(&r, 0, &view, &pose));
    let through = centroid(&r.render_through(0, &view, &view, &pose, &pose, 1.0, &lens));
    let (iu, iv, _) = view.project(pose.position).unwrap();
    let (ou, ov) = lens.to_observed_px(iu, iv, view.focal(), w as f64, h as f64);
    let moved = (through.0 - plain.0 - (ou - iu)).hypot(through.1 - plain.1 - (ov - iv));
    assert!(
        moved < 1.5,
        "{plain:?} -> {through:?}, the model says ({ou:.1}, {ov:.1}) from ({iu:.1}, {iv:.1})"
    );
    assert!((ou - iu).hypot(ov - iv) > 10.0);
}
