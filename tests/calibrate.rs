//! `ptzloc calibrate`'s procedure against the simulator's live source and head: a camera whose
//! HFOV, lens and video latency are not the configured ones (`[sim.camera_truth]`), measured
//! through the service's own capture and PTZ code in real time.

use ptzloc::calibrate::drive::{self, Plan};
use ptzloc::clock::{Clock, MonotonicClock};
use std::path::Path;
use std::sync::Arc;

/// Three zoom states, the true HFOV 3 %, 2.5 % and 2.4 % off the configured, the principal point
/// (6, −4) px, k1 −0.06, the video latency 120 ms against the configured 60: the bounds are issue
/// 22's (HFOV within 0.5 %, principal point within 3 px, k1 within 0.02, latency within 15 ms).
/// Measured: HFOV within 0.02 %, principal point (4.5, −3.7), k1 −0.057, latency 116 ms, in
/// 59 s of camera time (in-process head, frames rendered in real time at 960×540).
#[test]
fn the_procedure_recovers_a_camera_that_is_not_the_configured_one() {
    let text = "[source]\nkind = \"sim\"\nwidth = 960\nheight = 540\nfps = 25\n\
                [camera]\nurl = \"sim\"\n\
                [zoom]\nhfov_deg = [54.0, 30.67, 12.99]\n\
                [sim.camera_truth]\nhfov_deg = [55.6, 29.9, 13.3]\nprincipal_offset_px = [6.0, -4.0]\n\
                k1 = -0.06\nvideo_latency_s = 0.12\n";
    let cfg = ptzloc::config::parse(text, Path::new("cal.toml")).unwrap();
    let clock: Arc<dyn Clock> = Arc::new(MonotonicClock::new());
    let built = ptzloc::service::source::build_source(&cfg, clock.clone()).unwrap();
    let (mut src, mut cam) = (built.source, built.camera.unwrap());
    let plan = Plan::new(cfg.zoom.hfov_rad.clone(), 0.0, 0.12);
    let got = drive::run(src.as_mut(), cam.as_mut(), clock.as_ref(), &plan, |l| {
        eprintln!("{l}")
    })
    .unwrap();
    eprintln!("{got:?}");
    for (s, want) in got.states.iter().zip([55.6f64, 29.9, 13.3]) {
        let rel = s.hfov_rad.to_degrees() / want - 1.0;
        assert!(
            rel.abs() < 0.005,
            "state {}: {:.3}° vs {want}°",
            s.state,
            s.hfov_rad.to_degrees()
        );
        assert!((s.zoom_pos - s.state as f64).abs() < 0.02, "{s:?}");
    }
    let dp = (got.lens.offset_px[0] - 6.0).hypot(got.lens.offset_px[1] + 4.0);
    assert!(dp < 3.0, "{:?}", got.lens);
    assert!((got.lens.k1 + 0.06).abs() < 0.02, "{:?}", got.lens);
    let lat = got.video_latency_s.expect("a latency");
    assert!((lat - 0.12).abs() < 0.015, "{lat}");
}
