//! `ptzloc calibrate`'s procedure against the simulator's live source and head: a camera whose
//! HFOV, lens and video latency are not the configured ones (`[sim.camera_truth]`), measured
//! through the service's own capture and PTZ code in real time.

use ptzloc::calibrate::drive::{self, Plan};
use ptzloc::clock::{Clock, MonotonicClock};
use std::sync::Arc;

/// Two zoom states (54° and 12.99° configured) of the camera `[sim.camera_truth] seed = 1` draws
/// for them, at 1920×1080: the narrow state's true HFOV is 24 % off the configured (its position
/// 0.15 of a state off, over a state that spans 54° to 13°), principal point (6.7, 16.7) px, k1
/// 0.095, video latency 114 ms against the configured 60. Driven over the Panasonic protocol
/// through its emulator with its 130 ms pacing. The bounds are issue 22's: HFOV within 0.5 %,
/// principal point within 3 px, k1 within 0.02, latency within 15 ms, every state's position.
/// Measured: HFOV within 0.07 %, principal point 0.56 px, k1 within 0.0001, latency within
/// 0.1 ms, 59 s of camera time. Then the ring check, the ring hovering 10.07 m away where the
/// camera looks: the calibrated camera's range within 0.5 % at each state (measured −0.18 and
/// −0.11 %). Only the test reads the true camera, to compare.
#[test]
fn the_procedure_recovers_a_camera_that_is_not_the_configured_one() {
    // The ring held still 10 m ahead and 1.2 m up, facing the camera.
    let dir = std::env::temp_dir().join(format!("ptzloc-calibrate-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (x, z) = (10.0f64, 1.2f64);
    let pitch = x.atan2(z);
    std::fs::write(
        dir.join("ring.csv"),
        format!("t_s,x_m,y_m,z_m,roll_rad,pitch_rad,yaw_rad\n0,{x},0,{z},0,{pitch},0\n3600,{x},0,{z},0,{pitch},0\n"),
    )
    .unwrap();
    let text = "[source]\nkind = \"sim\"\ntrajectory = \"ring.csv\"\nwidth = 1920\nheight = 1080\nfps = 12.5\n\
                [camera]\nurl = \"emulated:panasonic\"\n\
                [zoom]\nhfov_deg = [54.0, 12.99]\n\
                [sim.camera_truth]\nseed = 1\n";
    let cfg = ptzloc::config::parse(text, &dir.join("cal.toml")).unwrap();
    let truth = ptzloc::sim::truth::CameraTruth::draw(&cfg, 1);
    let clock: Arc<dyn Clock> = Arc::new(MonotonicClock::new());
    let built = ptzloc::service::source::build_source(&cfg, clock.clone()).unwrap();
    let (mut src, mut cam) = (built.source, built.camera.unwrap());
    let plan = Plan::new(cfg.zoom.hfov_rad.clone(), 0.0, 0.12);
    let got = drive::run(src.as_mut(), cam.as_mut(), clock.as_ref(), &plan, |l| {
        eprintln!("{l}")
    })
    .unwrap();
    eprintln!("{got:?}\ntrue: {truth:?}");
    for (s, want) in got.states.iter().zip(&truth.hfov_deg) {
        let rel = s.hfov_rad.to_degrees() / want - 1.0;
        assert!(
            rel.abs() < 0.005,
            "state {}: {:.3}° vs {want:.3}°",
            s.state,
            s.hfov_rad.to_degrees()
        );
        assert!((s.zoom_pos - s.state as f64).abs() < 0.02, "{s:?}");
    }
    let [u, v] = truth.lens.offset_px;
    let dp = (got.lens.offset_px[0] - u).hypot(got.lens.offset_px[1] - v);
    assert!(dp < 3.0, "{:?} vs {:?}", got.lens, truth.lens);
    assert!((got.lens.k1 - truth.lens.k1).abs() < 0.02, "{:?}", got.lens);
    let lat = got.video_latency_s.expect("a latency");
    assert!(
        (lat - truth.video_latency_s).abs() < 0.015,
        "{lat} vs {}",
        truth.video_latency_s
    );

    let (tilt, dist) = (z.atan2(x), x.hypot(z));
    let frames = drive::ring_frames(
        src.as_mut(),
        cam.as_mut(),
        clock.as_ref(),
        &plan,
        0.0,
        tilt,
        |_| {},
    )
    .unwrap();
    let mut det = ptzloc::detect::build(cfg.detect.detector, &cfg.detect).unwrap();
    for (k, img) in frames.into_iter().enumerate() {
        let (w, h) = (img.width() as f64, img.height() as f64);
        let px = ptzloc::capture::convert::Pixels::from(img);
        let d = ptzloc::pipeline::search::search_image(
            det.as_mut(),
            &px,
            &cfg.controller,
            &ptzloc::pipeline::proposals::ProposalParams::of(&cfg),
        )
        .unwrap()
        .unwrap_or_else(|| panic!("state {k}: no ring"));
        let r = ptzloc::calibrate::ring_range(
            &d.ellipse,
            w,
            h,
            got.states[k].hfov_rad,
            &got.lens,
            cfg.marker_diameter_m,
        );
        eprintln!("ring check, state {k}: {r:.3} m for {dist:.3} m");
        assert!(
            (r / dist - 1.0).abs() < 0.005,
            "state {k}: {r} m for {dist} m"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}
