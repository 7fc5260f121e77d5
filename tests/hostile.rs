//! Property tests of everything a stranger can hand ptzloc: configuration text, camera replies
//! (Panasonic text, VISCA packets), recorded indexes and logs, image bytes. Each must end in a
//! value or a clear error: no panic, no unbounded allocation, an error message of bounded size.

use proptest::prelude::*;
use std::path::Path;

mod util;

/// Mutations of a valid text: bytes replaced, inserted, removed, lines duplicated.
fn mutated(base: &'static str) -> impl Strategy<Value = Vec<u8>> {
    let len = base.len();
    proptest::collection::vec((0..len, any::<u8>(), 0u8..4), 0..12).prop_map(move |edits| {
        let mut b = base.as_bytes().to_vec();
        for (at, byte, op) in edits {
            let at = at.min(b.len());
            match op {
                0 if at < b.len() => b[at] = byte,
                1 => b.insert(at, byte),
                2 if at < b.len() => {
                    b.remove(at);
                }
                _ => {
                    // Duplicate the line at `at`.
                    let start = b[..at]
                        .iter()
                        .rposition(|&c| c == b'\n')
                        .map_or(0, |i| i + 1);
                    let end = b[at..]
                        .iter()
                        .position(|&c| c == b'\n')
                        .map_or(b.len(), |i| at + i);
                    let line = b[start..end].to_vec();
                    b.splice(start..start, line.into_iter().chain([b'\n']));
                }
            }
        }
        b
    })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    /// The commented default, mutated: parses or says where and why, in a bounded message.
    #[test]
    fn configuration_text(bytes in mutated(ptzloc::config::DEFAULT_CONFIG)) {
        let text = String::from_utf8_lossy(&bytes);
        match ptzloc::config::parse(&text, Path::new("m.toml")) {
            Ok(cfg) => {
                // What parses prints back as input that parses to the same.
                let printed = ptzloc::config::to_input_toml(&cfg).unwrap();
                prop_assert!(ptzloc::config::parse(&printed, Path::new("m.toml")).is_ok());
            }
            Err(e) => {
                let e = e.to_string();
                prop_assert!(e.starts_with("m.toml:"), "{}", e);
                prop_assert!(e.len() < 2000, "{} bytes", e.len());
            }
        }
    }

    /// Any text as a Panasonic reply body, and as the data of #APC / #GZ replies (multi-byte
    /// characters among the digits: the fuzzer's `aPC80B\u{d690}…` cut a character in two).
    #[test]
    fn panasonic_replies(s in ".{0,64}", hex in "[0-9A-Fa-fxZÖé€]{0,12}") {
        use ptzloc::ptz::panasonic::{parse_apc, parse_reply, parse_zoom};
        let _ = parse_reply(&s);
        for r in [format!("aPC{hex}"), format!("gz{hex}"), s.clone()] {
            if let Err(e) = parse_apc(&r) {
                prop_assert!(e.to_string().len() < 400);
            }
            if let Err(e) = parse_zoom(&r) {
                prop_assert!(e.to_string().len() < 400);
            }
        }
    }

    /// Any bytes as a VISCA message and as a VISCA-over-IP datagram; a well-formed header with
    /// any payload length field.
    #[test]
    fn visca_packets(
        b in proptest::collection::vec(any::<u8>(), 0..40),
        ptype in any::<u16>(),
        seq in any::<u32>(),
        claimed in any::<u16>(),
    ) {
        use ptzloc::ptz::visca::{parse_ip_packet, parse_reply};
        if let Err(e) = parse_reply(&b) {
            prop_assert!(e.to_string().len() < 400);
        }
        let _ = parse_ip_packet(&b);
        let mut d = ptype.to_be_bytes().to_vec();
        d.extend(claimed.to_be_bytes());
        d.extend(seq.to_be_bytes());
        d.extend(&b);
        if let Ok((_, _, payload)) = parse_ip_packet(&d) {
            prop_assert_eq!(payload.len(), claimed as usize);
        }
    }

    /// Any bytes as an image file: decoded within the pixel bound, or refused.
    #[test]
    fn image_bytes(b in proptest::collection::vec(any::<u8>(), 0..256), png in any::<bool>()) {
        use ptzloc::capture::image_file::{decode_rgb, MAX_PIXELS};
        let mut bytes = if png {
            b"\x89PNG\r\n\x1a\n".to_vec()
        } else {
            vec![0xFF, 0xD8, 0xFF, 0xE0]
        };
        bytes.extend(&b);
        match decode_rgb(&bytes) {
            Ok(img) => prop_assert!((img.width() as u64) * (img.height() as u64) <= MAX_PIXELS),
            Err(e) => prop_assert!(e.to_string().len() < 400),
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    /// A recording's index and a trajectory log with random lines, torn ends and junk: read, or
    /// an error naming the line; never a panic.
    #[test]
    fn recorded_indexes_and_logs(
        lines in proptest::collection::vec(
            prop_oneof![
                Just("{\"file\":\"a.png\",\"t_mono_s\":1.0}".to_string()),
                Just("{\"file\":\"a.png\",\"t_mono_s\":1e308,\"pan_rad\":0.1}".to_string()),
                ".{0,40}",
            ],
            0..8,
        ),
        torn in ".{0,20}",
    ) {
        let dir = util::TempDir::new(&format!("hostile-{}", std::process::id()));
        let mut text = lines.join("\n");
        text.push('\n');
        text.push_str(&torn);
        std::fs::write(dir.path().join("frames.jsonl"), &text).unwrap();
        image::RgbImage::new(8, 8).save(dir.path().join("a.png")).unwrap();
        if let Err(e) = ptzloc::capture::files::FilesSource::open(dir.path(), 10.0) {
            prop_assert!(e.to_string().len() < 1000);
        }
        std::fs::write(dir.path().join("trajectory.jsonl"), &text).unwrap();
        if let Err(e) = ptzloc::output::trajlog::read_records(&dir.path().join("trajectory.jsonl")) {
            prop_assert!(e.len() < 1000, "{} bytes", e.len());
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 128, ..ProptestConfig::default() })]

    /// Our MAVLink output, read back by the mavlink crate's parser: any record (positions and
    /// covariances of any size, any quality and reset counter) makes one ODOMETRY that parses and
    /// carries the record's values (to f32); quality never exceeds MAVLink's 100.
    #[test]
    fn mavlink_odometry_round_trips(
        n in -1e5f64..1e5, e in -1e5f64..1e5, d in -1e5f64..1e5,
        var in 0f64..1e6,
        quality in any::<u8>(),
        reset in any::<u8>(),
        usec in any::<u64>(),
    ) {
        use mavlink::dialects::common::MavMessage;
        let mut r: ptzloc::output::Record =
            serde_json::from_str(include_str!("fixtures/record.json")).unwrap();
        (r.local.n_m, r.local.e_m, r.local.d_m) = (n, e, d);
        r.local.covariance_m2 = [[var, 0.0, 0.0], [0.0, var, 0.0], [0.0, 0.0, var]];
        (r.quality, r.reset_counter, r.time_usec) = (quality, reset, usec);
        let mut buf = Vec::new();
        let header = mavlink::MavHeader { system_id: 1, component_id: 197, sequence: 0 };
        mavlink::write_versioned_msg(
            &mut buf,
            mavlink::MavlinkVersion::V2,
            header,
            &MavMessage::ODOMETRY(ptzloc::output::mavlink::odometry(&r)),
        )
        .unwrap();
        let mut reader = mavlink::MavlinkReader::new(&buf[..]);
        let (_, m) = reader.read_message::<MavMessage>(mavlink::MavlinkVersion::V2).unwrap();
        let MavMessage::ODOMETRY(o) = m else {
            return Err(TestCaseError::fail("not an ODOMETRY"));
        };
        prop_assert_eq!(o.time_usec, usec);
        prop_assert_eq!(o.reset_counter, reset);
        prop_assert!(o.quality >= 0 && o.quality <= 100 && o.quality as u8 == quality.min(100));
        for (got, want) in [(o.x, n), (o.y, e), (o.z, d), (o.pose_covariance[0], var)] {
            prop_assert!((got as f64 - want).abs() <= 1e-6 * want.abs().max(1.0), "{} vs {}", got, want);
        }
    }
}
