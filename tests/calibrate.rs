//! `ptzloc calibrate`'s procedure against the simulator's live source and head: a camera whose
//! HFOV, lens and video latency are not the configured ones (`[sim.camera_truth]`), measured
//! through the service's own capture and PTZ code in real time.

use ptzloc::calibrate::drive::{self, Plan};
use ptzloc::clock::{Clock, MonotonicClock};
use std::path::Path;
use std::sync::Arc;

/// Three zoom states of the camera `sim --camera-error 1` draws (`[sim.camera_truth] seed = 1`:
/// HFOV per state off the configured by up to 4 % and the states' positions off the even spread,
/// principal point and k1 drawn, video latency 155 ms against the configured 60), driven over the
/// Panasonic protocol through its emulator with its 130 ms pacing: the bounds are issue 22's (HFOV
/// within 0.5 %, principal point within 3 px, k1 within 0.02, latency within 15 ms, every state's
/// position). Only the test reads the true camera, to compare.
#[test]
fn the_procedure_recovers_a_camera_that_is_not_the_configured_one() {
    let text = "[source]\nkind = \"sim\"\nwidth = 960\nheight = 540\nfps = 25\n\
                [camera]\nurl = \"emulated:panasonic\"\n\
                [zoom]\nhfov_deg = [54.0, 30.67, 12.99]\n\
                [sim.camera_truth]\nseed = 1\n";
    let cfg = ptzloc::config::parse(text, Path::new("cal.toml")).unwrap();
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
}
