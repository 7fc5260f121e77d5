//! Image bytes as `detect` and the frame replay read them: an image within the pixel limit, or
//! an error.
#![no_main]
use libfuzzer_sys::fuzz_target;
use ptzloc::capture::image_file::{decode_rgb, MAX_PIXELS};

fuzz_target!(|data: &[u8]| {
    match decode_rgb(data) {
        Ok(img) => assert!(img.width() as u64 * img.height() as u64 <= MAX_PIXELS),
        Err(e) => assert!(e.to_string().len() < 400),
    }
});
