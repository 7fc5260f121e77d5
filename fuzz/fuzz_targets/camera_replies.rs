//! What a camera (or whoever answers in its place) sends back: Panasonic AW replies and VISCA
//! packets. A value or a short error, never a panic.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    use ptzloc::ptz::{panasonic, visca};
    if let Ok(s) = std::str::from_utf8(data) {
        for r in [
            panasonic::parse_reply(s).map(|_| ()),
            panasonic::parse_apc(s).map(|_| ()),
            panasonic::parse_zoom(s).map(|_| ()),
        ] {
            if let Err(e) = r {
                assert!(e.to_string().len() < 400);
            }
        }
    }
    match visca::parse_ip_packet(data) {
        Ok((_, _, payload)) => assert!(payload.len() <= data.len()),
        Err(e) => assert!(e.to_string().len() < 400),
    }
    if let Err(e) = visca::parse_reply(data) {
        assert!(e.to_string().len() < 400);
    }
});
