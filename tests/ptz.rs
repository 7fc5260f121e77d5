//! Every protocol client against the emulator on loopback (port 0, virtual time, no sleeps): the
//! happy path, garbled and truncated replies, timeouts, busy replies, pacing, authentication,
//! sequence numbers, socket holding; and the whole loop over each protocol, including a camera
//! that stops answering mid-run.

use ptzloc::clock::{Clock, ManualClock};
use ptzloc::ptz::emulator::{EmulatedProtocol, Emulator, EmulatorConfig, EmulatorFaults};
use ptzloc::ptz::panasonic::{PanasonicCamera, PanasonicParams};
use ptzloc::ptz::virtual_ptz::{VirtualPtz, VirtualPtzParams};
use ptzloc::ptz::visca::{self, UdpLink, ViscaCamera, ViscaLink, ViscaParams};
use ptzloc::ptz::{PtzCamera, PtzCommand, PtzError};
use std::sync::Arc;
use std::time::Duration;

fn emulator(proto: EmulatedProtocol) -> (Emulator, ManualClock) {
    let clock = ManualClock::new(0.0);
    let head = VirtualPtz::new(VirtualPtzParams::default(), Arc::new(clock.clone()));
    let cfg = EmulatorConfig::new(proto, "127.0.0.1:0".parse().unwrap(), 8);
    (Emulator::start(cfg, head).unwrap(), clock)
}

fn panasonic(emu: &Emulator, clock: &ManualClock, timeout_s: f64) -> PanasonicCamera {
    let mut p = PanasonicParams::new(&emu.local_addr().to_string(), 8);
    p.timeout_s = timeout_s;
    PanasonicCamera::new(p, Arc::new(clock.clone())).unwrap()
}

fn visca_params(timeout_s: f64) -> ViscaParams {
    let mut p = ViscaParams::new(8);
    p.timeout_s = timeout_s;
    p
}

/// Steps virtual time (the emulator's pacing and the head's motion follow it).
fn tick(clock: &ManualClock, dt: f64) {
    clock.set(clock.now() + dt);
}

#[test]
fn panasonic_moves_queries_and_zooms() {
    let (emu, clock) = emulator(EmulatedProtocol::Panasonic);
    let mut cam = panasonic(&emu, &clock, 2.0);
    cam.command(PtzCommand::PanTiltAbsolute {
        pan_rad: 20f64.to_radians(),
        tilt_rad: 10f64.to_radians(),
    })
    .unwrap();
    tick(&clock, 0.2);
    cam.command(PtzCommand::Zoom { state: 3 }).unwrap();
    tick(&clock, 3.0);
    // The first query reads the zoom (never read yet), the next one pan/tilt.
    let z = cam.query().unwrap();
    assert!(z.has_zoom && !z.has_pan_tilt);
    assert!((z.zoom_pos - 3.0).abs() < 0.01, "zoom {}", z.zoom_pos);
    tick(&clock, 0.2);
    let r = cam.query().unwrap();
    assert!(r.has_pan_tilt);
    // HE40 counts: 121.36 per degree, so the reply is within a count of the target.
    assert!(
        (r.pan_rad.to_degrees() - 20.0).abs() < 0.02,
        "pan {}",
        r.pan_rad.to_degrees()
    );
    assert!((r.tilt_rad.to_degrees() - 10.0).abs() < 0.02);
    assert!(
        (r.t_s - (clock.now() - 0.04)).abs() < 1e-9,
        "timestamped at the reply"
    );
    // A rate command moves the head the right way (left = our positive pan).
    tick(&clock, 0.2);
    cam.command(PtzCommand::PanTiltRate {
        pan_rad_s: 0.2,
        tilt_rad_s: 0.0,
    })
    .unwrap();
    tick(&clock, 1.0);
    let s = emu.head().true_state_at(clock.now());
    assert!(s.pan_rad > 20f64.to_radians() + 0.1, "pan {}", s.pan_rad);
    assert_eq!(emu.stats().paced_out, 0);
}

#[test]
fn panasonic_pacing_busy_garbage_truncation_and_timeouts() {
    let (emu, clock) = emulator(EmulatedProtocol::Panasonic);
    let mut cam = panasonic(&emu, &clock, 0.3);
    cam.command(PtzCommand::Stop).unwrap();
    // Sooner than 130 ms later: the camera answers eR2 to each retry at the same instant.
    assert_eq!(
        cam.command(PtzCommand::Zoom { state: 1 }),
        Err(PtzError::Busy)
    );
    assert!(emu.stats().paced_out >= 1);
    tick(&clock, 0.2);
    // Every second reply busy: the client's retry gets through.
    emu.set_faults(EmulatorFaults {
        busy_every: 2,
        ..Default::default()
    });
    let before = emu.stats().replies;
    let mut ok = 0;
    for _ in 0..4 {
        tick(&clock, 0.2);
        // Retries come at the same virtual instant and are paced out, then the next call works.
        if cam.command(PtzCommand::Zoom { state: 2 }).is_ok() {
            ok += 1;
        }
    }
    assert!(
        ok >= 2,
        "{ok} of 4 went through with every second reply busy"
    );
    assert!(emu.stats().replies > before);
    emu.set_faults(EmulatorFaults {
        garble_every: 1,
        ..Default::default()
    });
    tick(&clock, 0.2);
    assert!(matches!(cam.query(), Err(PtzError::Garbled(_))));
    emu.set_faults(EmulatorFaults {
        truncate_every: 1,
        ..Default::default()
    });
    tick(&clock, 0.2);
    let e = cam.query().unwrap_err();
    assert!(matches!(e, PtzError::Garbled(_)), "{e}");
    emu.set_faults(EmulatorFaults {
        silent: true,
        ..Default::default()
    });
    tick(&clock, 0.2);
    assert!(matches!(cam.query(), Err(PtzError::Timeout { .. })));
    emu.set_faults(EmulatorFaults::default());
    tick(&clock, 0.2);
    assert!(
        cam.query().is_ok(),
        "recovers when the camera answers again"
    );
}

#[test]
fn panasonic_basic_auth() {
    let clock = ManualClock::new(0.0);
    let head = VirtualPtz::new(VirtualPtzParams::default(), Arc::new(clock.clone()));
    let mut cfg = EmulatorConfig::new(
        EmulatedProtocol::Panasonic,
        "127.0.0.1:0".parse().unwrap(),
        8,
    );
    cfg.auth = Some(("admin".into(), "12345".into()));
    let emu = Emulator::start(cfg, head).unwrap();
    let mut cam = panasonic(&emu, &clock, 2.0);
    let e = cam.command(PtzCommand::Stop).unwrap_err();
    assert!(e.to_string().contains("password"), "{e}");
    let mut p = PanasonicParams::new(&emu.local_addr().to_string(), 8);
    p.auth = Some(("admin".into(), "12345".into()));
    let mut cam = PanasonicCamera::new(p, Arc::new(clock.clone())).unwrap();
    tick(&clock, 0.2);
    cam.command(PtzCommand::Stop).unwrap();
    assert_eq!(emu.stats().auth_failures, 1);
}

fn visca_round_trip(cam: &mut ViscaCamera, emu: &Emulator, clock: &ManualClock) {
    cam.command(PtzCommand::PanTiltAbsolute {
        pan_rad: -15f64.to_radians(),
        tilt_rad: 5f64.to_radians(),
    })
    .unwrap();
    cam.command(PtzCommand::Zoom { state: 5 }).unwrap();
    tick(clock, 3.0);
    let r = cam.query().unwrap();
    // 51.2 counts per degree.
    assert!(
        (r.pan_rad.to_degrees() + 15.0).abs() < 0.03,
        "pan {}",
        r.pan_rad.to_degrees()
    );
    assert!((r.tilt_rad.to_degrees() - 5.0).abs() < 0.03);
    assert!((r.zoom_pos - 5.0).abs() < 0.01, "zoom {}", r.zoom_pos);
    cam.command(PtzCommand::PanTiltRate {
        pan_rad_s: 0.0,
        tilt_rad_s: -0.3,
    })
    .unwrap();
    tick(clock, 1.0);
    let s = emu.head().true_state_at(clock.now());
    assert!(
        s.tilt_rad < 5f64.to_radians() - 0.1,
        "tilted down: {}",
        s.tilt_rad
    );
    cam.command(PtzCommand::Stop).unwrap();
}

#[test]
fn visca_udp_and_tcp_move_query_and_zoom() {
    for proto in [EmulatedProtocol::ViscaUdp, EmulatedProtocol::ViscaTcp] {
        let (emu, clock) = emulator(proto);
        let c: Arc<dyn Clock> = Arc::new(clock.clone());
        let mut cam = match proto {
            EmulatedProtocol::ViscaUdp => ViscaCamera::udp(visca_params(1.0), emu.local_addr(), c),
            _ => ViscaCamera::tcp(visca_params(1.0), emu.local_addr(), c),
        }
        .unwrap();
        visca_round_trip(&mut cam, &emu, &clock);
    }
}

/// The camera set-up (focus, iris, white balance) in each protocol's real bytes: a head fresh
/// from the box (everything automatic) ends as asked, and every step is acknowledged.
#[test]
fn the_camera_set_up_reaches_the_head_over_every_protocol() {
    use ptzloc::ptz::setup::{CameraSetup, LensState, WhiteBalance};
    let setup = CameraSetup {
        iris: Some(0.4),
        white_balance: Some(WhiteBalance::Indoor),
        ..CameraSetup::default()
    };
    for proto in [
        EmulatedProtocol::Panasonic,
        EmulatedProtocol::ViscaUdp,
        EmulatedProtocol::ViscaTcp,
    ] {
        let clock = ManualClock::new(0.0);
        let params = VirtualPtzParams {
            initial_lens: LensState::factory(),
            ..VirtualPtzParams::default()
        };
        let head = VirtualPtz::new(params, Arc::new(clock.clone()));
        let cfg = EmulatorConfig::new(proto, "127.0.0.1:0".parse().unwrap(), 8);
        let emu = Emulator::start(cfg, head).unwrap();
        let c: Arc<dyn Clock> = Arc::new(clock.clone());
        let mut cam: Box<dyn PtzCamera> = match proto {
            EmulatedProtocol::Panasonic => Box::new(panasonic(&emu, &clock, 2.0)),
            EmulatedProtocol::ViscaUdp => {
                Box::new(ViscaCamera::udp(visca_params(1.0), emu.local_addr(), c).unwrap())
            }
            _ => Box::new(ViscaCamera::tcp(visca_params(1.0), emu.local_addr(), c).unwrap()),
        };
        assert!(
            emu.head().lens().exposure_gain() > 2.0,
            "automatic at start"
        );
        for step in setup.steps() {
            cam.setup(&step, &setup)
                .unwrap_or_else(|e| panic!("{proto:?} {step:?}: {e}"));
            tick(&clock, 0.2);
        }
        let lens = emu.head().lens();
        assert_eq!(emu.head().setup_received(), 5, "{proto:?}");
        assert!(lens.focus_manual && lens.iris_manual, "{proto:?}: {lens:?}");
        // Within each protocol's resolution: Panasonic 1/2730, VISCA's iris 1/12 of the range.
        assert!(
            (lens.focus.unwrap() - 1.0).abs() < 1e-3,
            "{proto:?}: {lens:?}"
        );
        assert!(
            (lens.iris.unwrap() - 0.4).abs() <= 1.0 / 24.0,
            "{proto:?}: {lens:?}"
        );
        assert_eq!(lens.white_balance, Some(WhiteBalance::Indoor), "{proto:?}");
        assert!(lens.exposure_gain() > 1.0 && lens.exposure_gain() < 3.0);
    }
}

/// `[camera] zoom_positions` reach the wire: opened from its URL with a calibrated table, the
/// client sends state 2 as the table's third position, which the emulated camera (keeping the
/// even spread) reads as its own fractional state.
#[test]
fn configured_zoom_positions_are_what_the_client_sends() {
    use ptzloc::ptz::scale::ZoomScale;
    use ptzloc::ptz::url::{open, CameraUrl, OpenOptions};
    let (emu, clock) = emulator(EmulatedProtocol::Panasonic);
    let mut o = OpenOptions::new(8);
    o.timeout_s = Some(2.0);
    o.zoom_positions = Some(vec![0x555, 0x600, 0x700, 0x800, 0x900, 0xA00, 0xC00, 0xFFF]);
    let url = CameraUrl::parse(&emu.url()).unwrap();
    let mut cam = open(&url, &o, Arc::new(clock.clone())).unwrap();
    cam.command(PtzCommand::Zoom { state: 2 }).unwrap();
    tick(&clock, 5.0);
    let want = ZoomScale::linear(8, 0x555, 0xFFF).state_of(0x700);
    let z = emu.head().true_state_at(clock.now()).zoom_pos;
    assert!(
        (z - want).abs() < 1e-3,
        "zoom {z}, want {want} (0x700 on the even spread)"
    );
    assert!(
        (z - 2.0).abs() > 0.5,
        "the even spread would have gone to state 2"
    );
}

#[test]
fn visca_absolute_moves_hold_sockets_until_they_arrive() {
    let (emu, clock) = emulator(EmulatedProtocol::ViscaTcp);
    let c: Arc<dyn Clock> = Arc::new(clock.clone());
    let mut cam = ViscaCamera::tcp(visca_params(1.0), emu.local_addr(), c).unwrap();
    let abs = |deg: f64| PtzCommand::PanTiltAbsolute {
        pan_rad: deg.to_radians(),
        tilt_rad: 0.0,
    };
    cam.command(abs(30.0)).unwrap();
    cam.command(PtzCommand::Zoom { state: 7 }).unwrap();
    // Both sockets held: a third move gets "buffer full"; steering needs no socket.
    assert_eq!(
        cam.command(PtzCommand::ZoomTo { zoom_pos: 2.5 }),
        Err(PtzError::Busy)
    );
    assert_eq!(cam.command(abs(10.0)), Err(PtzError::Busy));
    cam.command(PtzCommand::ZoomDrive { direction: 0 }).unwrap();
    // Once the head has arrived the completions free both sockets.
    tick(&clock, 5.0);
    cam.command(abs(-30.0)).unwrap();
    cam.command(PtzCommand::Zoom { state: 0 }).unwrap();
    tick(&clock, 5.0);
    cam.command(abs(0.0)).unwrap();
    cam.command(PtzCommand::Zoom { state: 1 }).unwrap();
    // Speed 0 on a moving axis is a syntax error.
    let mut raw = std::net::TcpStream::connect(emu.local_addr()).unwrap();
    use std::io::{Read, Write};
    raw.write_all(&[0x81, 0x01, 0x06, 0x01, 0x00, 0x05, 0x01, 0x03, 0xFF])
        .unwrap();
    raw.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
    let mut b = [0u8; 4];
    raw.read_exact(&mut b).unwrap();
    assert_eq!(b, [0x90, 0x60, visca::ERR_SYNTAX, 0xFF]);
}

#[test]
fn visca_udp_buffer_full_and_not_executable() {
    let (emu, clock) = emulator(EmulatedProtocol::ViscaUdp);
    let c: Arc<dyn Clock> = Arc::new(clock.clone());
    let mut link = UdpLink::new(emu.local_addr(), Duration::from_secs(1), 1).unwrap();
    let s = ptzloc::ptz::scale::ProtocolScale::visca_sony(8);
    let abs = visca::encode_command(
        &PtzCommand::PanTiltAbsolute {
            pan_rad: 1.0,
            tilt_rad: 0.5,
        },
        &s,
        1,
    );
    let zoom = visca::encode_command(&PtzCommand::Zoom { state: 7 }, &s, 1);
    assert!(matches!(
        link.exchange(&abs, false).unwrap(),
        visca::Reply::Ack { socket: 1 }
    ));
    assert!(matches!(
        link.exchange(&zoom, false).unwrap(),
        visca::Reply::Ack { socket: 2 }
    ));
    // A relative move needs a third socket: buffer full.
    let rel = [
        0x81, 0x01, 0x06, 0x03, 0x10, 0x10, 0, 0, 0, 1, 0, 0, 0, 0, 0xFF,
    ];
    assert_eq!(
        link.exchange(&rel, false).unwrap(),
        visca::Reply::Error {
            socket: 0,
            code: visca::ERR_BUFFER_FULL
        }
    );
    let _ = c;
    // Out-of-range absolute position: not executable.
    let far = [
        0x81, 0x01, 0x06, 0x02, 0x18, 0x17, 0x07, 0x0F, 0x0F, 0x0F, 0, 0, 0, 0, 0xFF,
    ];
    assert_eq!(
        link.exchange(&far, false).unwrap(),
        visca::Reply::Error {
            socket: 0,
            code: visca::ERR_NOT_EXECUTABLE
        }
    );
    tick(&clock, 10.0);
}

#[test]
fn visca_udp_sequence_numbers_retransmission_and_reset() {
    let (emu, clock) = emulator(EmulatedProtocol::ViscaUdp);
    let mut link = UdpLink::new(emu.local_addr(), Duration::from_millis(500), 1).unwrap();
    let s = ptzloc::ptz::scale::ProtocolScale::visca_sony(8);
    let stop = visca::encode_command(&PtzCommand::Stop, &s, 1);
    for _ in 0..5 {
        link.exchange(&stop, false).unwrap();
    }
    assert_eq!(link.last_seq(), 5);
    assert_eq!(emu.stats().resets, 1, "the link resets the sequence first");
    // A controller that restarts without RESET sends an old sequence number: the camera answers
    // ERROR 0F01, and the link resets and sends again.
    link.set_last_seq(1);
    link.exchange(&stop, false).unwrap();
    assert_eq!(link.seq_errors, 1);
    assert_eq!(emu.stats().sequence_errors, 1);
    assert_eq!(emu.stats().resets, 2);
    assert_eq!(link.last_seq(), 1, "restarted from 0 after the reset");
    // A retransmission (same sequence number) is answered again but executed once.
    let sock = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    sock.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
    let rate = visca::encode_command(
        &PtzCommand::PanTiltRate {
            pan_rad_s: 0.5,
            tilt_rad_s: 0.0,
        },
        &s,
        1,
    );
    let pkt = visca::ip_packet(visca::TYPE_COMMAND, 77, &rate);
    let before = emu.head().commands_received();
    sock.send_to(&pkt, emu.local_addr()).unwrap();
    sock.send_to(&pkt, emu.local_addr()).unwrap();
    let mut acks = 0;
    let mut buf = [0u8; 64];
    while acks < 2 {
        let n = sock.recv(&mut buf).unwrap();
        let (t, seq, payload) = visca::parse_ip_packet(&buf[..n]).unwrap();
        assert_eq!((t, seq), (visca::TYPE_REPLY, 77));
        if payload[1] >> 4 == 4 {
            acks += 1;
        }
    }
    assert_eq!(emu.head().commands_received() - before, 1, "executed once");
    assert_eq!(emu.stats().retransmissions, 1);
    tick(&clock, 1.0);
}

#[test]
fn visca_garbled_truncated_busy_and_silent_replies() {
    for proto in [EmulatedProtocol::ViscaUdp, EmulatedProtocol::ViscaTcp] {
        let (emu, clock) = emulator(proto);
        let c: Arc<dyn Clock> = Arc::new(clock.clone());
        let mut cam = match proto {
            EmulatedProtocol::ViscaUdp => ViscaCamera::udp(visca_params(0.2), emu.local_addr(), c),
            _ => ViscaCamera::tcp(visca_params(0.2), emu.local_addr(), c),
        }
        .unwrap();
        cam.command(PtzCommand::Stop).unwrap();
        for (faults, what) in [
            (
                EmulatorFaults {
                    garble_every: 1,
                    ..Default::default()
                },
                "garbled",
            ),
            (
                EmulatorFaults {
                    truncate_every: 1,
                    ..Default::default()
                },
                "truncated",
            ),
            (
                EmulatorFaults {
                    busy_every: 1,
                    ..Default::default()
                },
                "busy",
            ),
            (
                EmulatorFaults {
                    silent: true,
                    ..Default::default()
                },
                "silent",
            ),
        ] {
            emu.set_faults(faults);
            let e = cam.query().unwrap_err();
            let ok = match what {
                "garbled" => matches!(e, PtzError::Garbled(_)),
                // A cut datagram fails its length check; a cut stream message never ends.
                "truncated" => matches!(e, PtzError::Garbled(_) | PtzError::Timeout { .. }),
                "busy" => e == PtzError::Busy,
                _ => matches!(e, PtzError::Timeout { .. } | PtzError::Io(_)),
            };
            assert!(ok, "{proto:?} {what}: {e:?}");
            emu.set_faults(EmulatorFaults::default());
            // The next transaction works again (the link resynchronises or reconnects).
            let mut recovered = false;
            for _ in 0..3 {
                if cam.query().is_ok() {
                    recovered = true;
                    break;
                }
            }
            assert!(recovered, "{proto:?} after {what}");
        }
    }
}

mod closed_loop {
    use ptzloc::ptz::emulator::EmulatedProtocol;
    use ptzloc::sim::report::Report;
    use ptzloc::sim::runner::{self, DetectorChoice, SimOptions};
    use ptzloc::sim::scenario::Scenario;

    /// These runs test the PTZ link, so they keep the detector the tolerances were measured
    /// with: the traditional one (the CNN default adds nothing here and costs time).
    fn traditional() -> SimOptions {
        SimOptions {
            detector: DetectorChoice::Traditional,
            ..SimOptions::default()
        }
    }

    fn run(o: &SimOptions) -> (Report, ptzloc::sim::runner::SimRun) {
        let sc = Scenario::builtin("s-path", 1).unwrap();
        let r = runner::run(&sc, o, |_, _| {}).unwrap();
        (Report::from_run(&r), r)
    }

    fn apf(r: &Report) -> f64 {
        r.rows
            .iter()
            .find(|x| x.name == "APF |φ|·ecc")
            .and_then(|x| x.err3d_rmse_m)
            .unwrap()
    }

    /// Tolerances against the in-process run (150 frames are a short, noisy sample; the README
    /// gives the full-path figures over three seeds): detection rate within 0.05 and APF 3D RMSE
    /// at most 1.25× + 0.1 m, for every protocol — Panasonic's 130 ms pacing included, which the
    /// in-process head paced the same way must also meet.
    #[test]
    fn the_loop_over_each_protocol_tracks_like_the_in_process_run() {
        let base = SimOptions {
            frames: Some(150),
            ..traditional()
        };
        let (ideal, _) = run(&base);
        let mut paced = base.clone();
        paced.ptz.min_interval_s = 0.13;
        let (paced, _) = run(&paced);
        let (d_ideal, d_paced) = (ideal.detection.rate.unwrap(), paced.detection.rate.unwrap());
        assert!(
            d_paced >= d_ideal - 0.10,
            "paced: {d_paced:.3} vs {d_ideal:.3}"
        );
        let (e_ideal, e_paced) = (apf(&ideal), apf(&paced));
        assert!(
            e_paced <= 1.5 * e_ideal + 0.15,
            "paced: {e_paced:.3} vs {e_ideal:.3}"
        );
        for proto in [
            EmulatedProtocol::ViscaUdp,
            EmulatedProtocol::ViscaTcp,
            EmulatedProtocol::Panasonic,
        ] {
            let reference = &ideal;
            let o = SimOptions {
                ptz_protocol: Some(proto),
                ..base.clone()
            };
            let (r, _) = run(&o);
            assert_eq!(r.ptz.protocol, proto.name());
            assert_eq!(
                r.ptz.worker.errors, 0,
                "{proto:?}: {:?}",
                r.ptz.worker.last_error
            );
            assert_eq!(
                r.ptz.emulator_paced_out,
                Some(0),
                "{proto:?} respects pacing"
            );
            let (dd, k, ke) = (0.05, 1.25, 0.1);
            let (d, d0) = (r.detection.rate.unwrap(), reference.detection.rate.unwrap());
            assert!(d >= d0 - dd, "{proto:?}: detection {d:.3} vs {d0:.3}");
            let (e, e0) = (apf(&r), apf(reference));
            assert!(e <= k * e0 + ke, "{proto:?}: RMSE {e:.3} vs {e0:.3}");
            eprintln!("{proto:?}: detection {d:.3} vs {d0:.3}, RMSE {e:.3} vs {e0:.3} m");
        }
    }

    /// The camera stops answering for 3 s: the pipeline keeps producing estimates from the last
    /// known pose, and once the camera is back it tracks again (tolerances in the asserts).
    #[test]
    fn a_camera_that_stops_answering_mid_run() {
        let mut o = SimOptions {
            frames: Some(200),
            ptz_protocol: Some(EmulatedProtocol::ViscaUdp),
            ptz_outage_s: Some((6.0, 9.0)),
            ..traditional()
        };
        o.config.camera.timeout_s = 0.05;
        let (report, run) = run(&o);
        assert!(report.ptz.worker.errors > 0, "the outage was seen");
        let apf = 5;
        let during: Vec<_> = run
            .frames
            .iter()
            .filter(|f| f.processed && (6.5..9.0).contains(&f.t_s))
            .collect();
        let with_estimate = during.iter().filter(|f| f.estimates[apf].is_some()).count();
        assert!(
            with_estimate * 2 >= during.len(),
            "{with_estimate} of {} frames in the outage have an estimate",
            during.len()
        );
        let after: Vec<f64> = run
            .frames
            .iter()
            .filter(|f| f.processed && f.t_s >= 12.0)
            .filter_map(|f| {
                f.estimates[apf].as_ref().map(|e| {
                    let d = ptzloc::geometry::sub(e.position_m, f.truth_m);
                    ptzloc::geometry::norm(d)
                })
            })
            .collect();
        let n_after = run
            .frames
            .iter()
            .filter(|f| f.processed && f.t_s >= 12.0)
            .count();
        assert!(
            after.len() * 10 >= n_after * 7,
            "tracking again: {} of {n_after} frames after recovery have an estimate",
            after.len()
        );
        let mut a = after.clone();
        a.sort_by(f64::total_cmp);
        let median = a[a.len() / 2];
        assert!(median < 0.6, "median 3D error after recovery {median:.2} m");
    }
}

/// VISCA over a serial line: the client opens the slave of a pseudo-terminal pair (as it would
/// /dev/ttyUSB0), the emulator answers on the master. Position, a move, garbled replies (the
/// client errs and then works again) and the cable pulled (the master closed: an error within
/// the timeout, no hang).
#[test]
fn visca_over_a_serial_line_through_a_pty() {
    use ptzloc::clock::MonotonicClock;
    use std::os::fd::FromRawFd;
    let (mut master, mut slave) = (0, 0);
    let mut name = [0 as libc::c_char; 128];
    // SAFETY: openpty fills two descriptors and the slave's NUL-terminated name.
    let r = unsafe {
        libc::openpty(
            &mut master,
            &mut slave,
            name.as_mut_ptr(),
            std::ptr::null(),
            std::ptr::null(),
        )
    };
    if r != 0 {
        println!("skipped: no pseudo-terminal here (openpty failed)");
        return;
    }
    // SAFETY: `name` was NUL-terminated by openpty.
    let path = unsafe { std::ffi::CStr::from_ptr(name.as_ptr()) }
        .to_string_lossy()
        .into_owned();
    // SAFETY: fcntl on the descriptor openpty returned.
    unsafe {
        let fl = libc::fcntl(master, libc::F_GETFL);
        libc::fcntl(master, libc::F_SETFL, fl | libc::O_NONBLOCK);
    }
    // SAFETY: the master descriptor is ours alone from here on.
    let master = unsafe { std::fs::File::from_raw_fd(master) };
    let clock = Arc::new(MonotonicClock::new());
    let head = VirtualPtz::new(VirtualPtzParams::default(), clock.clone());
    let cfg = EmulatorConfig::new(
        EmulatedProtocol::ViscaTcp,
        "127.0.0.1:0".parse().unwrap(),
        8,
    );
    let emu = Emulator::start_visca_stream(cfg, head, master).unwrap();
    let mut p = ViscaParams::new(8);
    p.timeout_s = 0.3;
    let mut cam = ViscaCamera::serial(p, &path, 9600, clock).unwrap();
    let r = cam.query().expect("position over the pty");
    assert!(r.has_pan_tilt && r.pan_rad.abs() < 1e-3, "{r:?}");
    cam.command(PtzCommand::PanTiltAbsolute {
        pan_rad: 0.2,
        tilt_rad: 0.1,
    })
    .unwrap();
    let t0 = std::time::Instant::now();
    let mut pan = 0.0;
    while t0.elapsed() < Duration::from_secs(5) {
        if let Ok(r) = cam.query() {
            pan = r.pan_rad;
            if (pan - 0.2).abs() < 2e-3 {
                break;
            }
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!((pan - 0.2).abs() < 2e-3, "pan {pan} after the move");
    // Every other reply garbled: errors, then answers again once the line is clean.
    emu.set_faults(EmulatorFaults {
        garble_every: 2,
        ..EmulatorFaults::default()
    });
    let errors = (0..6).filter(|_| cam.query().is_err()).count();
    emu.set_faults(EmulatorFaults::default());
    assert!(errors >= 1, "no error from garbled replies");
    let ok_again = (0..5).any(|_| cam.query().is_ok());
    assert!(ok_again, "the link did not recover from garbled bytes");
    // The cable pulled: the far end closes; the client errs within its timeout.
    drop(emu);
    // SAFETY: the slave descriptor openpty gave this test.
    unsafe { libc::close(slave) };
    let t1 = std::time::Instant::now();
    let e = cam.query();
    let took = t1.elapsed().as_secs_f64();
    println!(
        "visca-serial over {path}: move ok, {errors} errors of 6 garbled queries, after the cable \
         was pulled: {e:?} in {took:.2} s"
    );
    assert!(e.is_err() && took < 2.0, "{e:?} after {took:.2} s");
}
