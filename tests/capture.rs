//! Pixel-format conversion against ffmpeg's (fixtures and the script that made them in
//! tests/fixtures/capture/), and the file source replaying a recording.

use ptzloc::capture::convert::{to_rgb, PixelFormat, YuvMatrix};
use std::path::Path;

fn fixture(name: &str) -> Vec<u8> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/capture")
        .join(name);
    std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// (max, mean) absolute difference per channel value.
fn diff(a: &[u8], b: &[u8]) -> (u8, f64) {
    assert_eq!(a.len(), b.len());
    let mut max = 0u8;
    let mut sum = 0u64;
    for (x, y) in a.iter().zip(b) {
        let d = x.abs_diff(*y);
        max = max.max(d);
        sum += d as u64;
    }
    (max, sum as f64 / a.len() as f64)
}

/// YCbCr formats: within 1 level of ffmpeg's accurate-rounding conversion (BT.601, limited range).
#[test]
fn yuv_formats_match_ffmpeg() {
    for (fmt, raw, rgb) in [
        (PixelFormat::Yuyv, "yuyv422.raw", "yuyv422.rgb"),
        (PixelFormat::Uyvy, "uyvy422.raw", "uyvy422.rgb"),
        (PixelFormat::Nv12, "nv12.raw", "nv12.rgb"),
    ] {
        let img = to_rgb(fmt, 64, 32, 0, YuvMatrix::Bt601, &fixture(raw)).unwrap();
        let (max, mean) = diff(img.as_raw(), &fixture(rgb));
        assert!(max <= 1 && mean < 0.2, "{fmt:?}: max {max}, mean {mean:.3}");
    }
}

/// RGB3 is copied; a 4:4:4 MJPEG frame decodes within 4 levels (mean 0.25) of ffmpeg's decoder
/// (measured: max 3, mean 0.06; IDCTs round differently).
#[test]
fn rgb24_and_mjpeg_match_ffmpeg() {
    let raw = fixture("rgb24.raw");
    let img = to_rgb(PixelFormat::Rgb24, 64, 32, 0, YuvMatrix::Bt601, &raw).unwrap();
    assert_eq!(img.as_raw(), &raw);
    let img = to_rgb(
        PixelFormat::Mjpeg,
        64,
        32,
        0,
        YuvMatrix::Bt601,
        &fixture("mjpeg.raw"),
    )
    .unwrap();
    let (max, mean) = diff(img.as_raw(), &fixture("mjpeg.rgb"));
    assert!(max <= 4 && mean < 0.25, "MJPEG: max {max}, mean {mean:.3}");
}

/// A driver's buffer is larger than the frame and rows may be padded: only `bytesused` and the
/// stride count.
#[test]
fn padded_rows_convert_like_packed_ones() {
    let raw = fixture("yuyv422.raw");
    let stride = 64 * 2 + 32;
    let mut padded = vec![0xAAu8; stride * 32];
    for row in 0..32 {
        padded[row * stride..row * stride + 128].copy_from_slice(&raw[row * 128..row * 128 + 128]);
    }
    let a = to_rgb(PixelFormat::Yuyv, 64, 32, 0, YuvMatrix::Bt601, &raw).unwrap();
    let b = to_rgb(PixelFormat::Yuyv, 64, 32, stride, YuvMatrix::Bt601, &padded).unwrap();
    assert_eq!(a, b);
}
