//! Pixel formats a capture device delivers, converted to RGB: YUYV and UYVY (4:2:2 packed), NV12
//! (4:2:0, Y plane then interleaved CbCr), MJPEG, and RGB24 (RGB3, e.g. TC358743 bridges).
//! YCbCr uses limited range (16–235 / 16–240) with the BT.601 or BT.709 matrix, chroma taken from
//! the nearest sample; integer arithmetic with 14-bit coefficients, rounded.

use super::CaptureError;
use crate::types::{RgbImage, Roi};

/// A pixel format by its V4L2 fourcc.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PixelFormat {
    Yuyv,
    Uyvy,
    Nv12,
    Mjpeg,
    Rgb24,
}

impl PixelFormat {
    pub fn fourcc(&self) -> [u8; 4] {
        match self {
            PixelFormat::Yuyv => *b"YUYV",
            PixelFormat::Uyvy => *b"UYVY",
            PixelFormat::Nv12 => *b"NV12",
            PixelFormat::Mjpeg => *b"MJPG",
            PixelFormat::Rgb24 => *b"RGB3",
        }
    }

    pub fn from_fourcc(f: [u8; 4]) -> Option<Self> {
        Some(match &f {
            b"YUYV" => PixelFormat::Yuyv,
            b"UYVY" => PixelFormat::Uyvy,
            b"NV12" => PixelFormat::Nv12,
            b"MJPG" | b"JPEG" => PixelFormat::Mjpeg,
            b"RGB3" => PixelFormat::Rgb24,
            _ => return None,
        })
    }

    pub fn parse(s: &str) -> Option<Self> {
        let mut b = [b' '; 4];
        for (i, c) in s.bytes().take(4).enumerate() {
            b[i] = c.to_ascii_uppercase();
        }
        Self::from_fourcc(b)
    }

    /// The smallest row length in bytes.
    pub fn min_stride(&self, width: u32) -> usize {
        match self {
            PixelFormat::Yuyv | PixelFormat::Uyvy => 2 * width as usize,
            PixelFormat::Nv12 => width as usize,
            PixelFormat::Rgb24 => 3 * width as usize,
            PixelFormat::Mjpeg => 0,
        }
    }
}

/// The YCbCr → RGB matrix.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum YuvMatrix {
    Bt601,
    Bt709,
}

/// Fixed-point coefficients (×2^14) of limited-range YCbCr → RGB.
struct Coeffs {
    y: i32,
    rv: i32,
    gu: i32,
    gv: i32,
    bu: i32,
}

impl YuvMatrix {
    fn coeffs(&self) -> Coeffs {
        // R = Y' + 2(1−Kr)·V', B = Y' + 2(1−Kb)·U', G from the luma equation; Y' = (Y−16)·255/219,
        // U', V' = (C−128)·255/224.
        let (kr, kb) = match self {
            YuvMatrix::Bt601 => (0.299, 0.114),
            YuvMatrix::Bt709 => (0.2126, 0.0722),
        };
        let kg = 1.0 - kr - kb;
        let ys = 255.0 / 219.0;
        let cs = 255.0 / 224.0;
        let q = |x: f64| (x * 16384.0).round() as i32;
        Coeffs {
            y: q(ys),
            rv: q(2.0 * (1.0 - kr) * cs),
            gu: q(2.0 * (1.0 - kb) * kb / kg * cs),
            gv: q(2.0 * (1.0 - kr) * kr / kg * cs),
            bu: q(2.0 * (1.0 - kb) * cs),
        }
    }
}

#[inline]
fn clamp8(v: i32) -> u8 {
    v.clamp(0, 255) as u8
}

#[inline]
fn yuv_px(c: &Coeffs, y: u8, u: u8, v: u8) -> [u8; 3] {
    let yy = (y as i32 - 16) * c.y;
    let u = u as i32 - 128;
    let v = v as i32 - 128;
    let half = 1 << 13;
    [
        clamp8((yy + c.rv * v + half) >> 14),
        clamp8((yy - c.gu * u - c.gv * v + half) >> 14),
        clamp8((yy + c.bu * u + half) >> 14),
    ]
}

fn short(what: &str, need: usize, got: usize) -> CaptureError {
    CaptureError::Format {
        what: what.to_string(),
        message: format!("frame has {got} bytes, the format needs {need}"),
    }
}

/// Checks that `data` holds a whole frame of `fmt` at `width` × `height` with `stride` bytes a
/// row (0: the format's minimum); returns the stride. MJPEG is checked by decoding it.
fn validate(
    fmt: PixelFormat,
    width: u32,
    height: u32,
    stride: usize,
    data_len: usize,
) -> Result<usize, CaptureError> {
    let (w, h) = (width as usize, height as usize);
    if w == 0 || h == 0 {
        return Err(CaptureError::Format {
            what: format!("{fmt:?}"),
            message: format!("frame size {width}×{height}"),
        });
    }
    let stride = if stride == 0 {
        fmt.min_stride(width)
    } else {
        stride
    };
    let odd = |message: String| CaptureError::Format {
        what: format!("{fmt:?}"),
        message,
    };
    let (need, min_stride) = match fmt {
        PixelFormat::Yuyv | PixelFormat::Uyvy => {
            if w % 2 == 1 {
                return Err(odd(format!(
                    "width {width} is odd; 4:2:2 needs pairs of pixels"
                )));
            }
            (stride * (h - 1) + 2 * w, 2 * w)
        }
        PixelFormat::Nv12 => {
            if w % 2 == 1 || h % 2 == 1 {
                return Err(odd(format!(
                    "frame size {width}×{height} is odd; 4:2:0 needs even sizes"
                )));
            }
            (stride * h + stride * (h / 2 - 1) + w, w)
        }
        PixelFormat::Rgb24 => (stride * (h - 1) + 3 * w, 3 * w),
        PixelFormat::Mjpeg => return Ok(0),
    };
    let name = match fmt {
        PixelFormat::Rgb24 => "RGB3".to_string(),
        PixelFormat::Nv12 => "NV12".to_string(),
        f => format!("{f:?}"),
    };
    if data_len < need || stride < min_stride {
        return Err(short(&name, need, data_len));
    }
    Ok(stride)
}

/// Converts the `w` × `h` pixels from (`x0`, `y0`), every `sx`-th of every `sy`-th row, of
/// a frame [`validate`] passed (not MJPEG).
#[allow(clippy::too_many_arguments)]
fn convert_rect(
    fmt: PixelFormat,
    stride: usize,
    height: usize,
    c: &Coeffs,
    data: &[u8],
    (x0, y0, w, h): (usize, usize, usize, usize),
    (sx, sy): (usize, usize),
) -> RgbImage {
    let (ow, oh) = (w.div_ceil(sx), h.div_ceil(sy));
    let mut out = vec![0u8; ow * oh * 3];
    for (r, o) in out.chunks_exact_mut(3 * ow).enumerate() {
        let y = y0 + r * sy;
        match fmt {
            PixelFormat::Yuyv | PixelFormat::Uyvy => {
                let (iy0, iu, iy1, iv) = match fmt {
                    PixelFormat::Yuyv => (0, 1, 2, 3),
                    _ => (1, 0, 3, 2),
                };
                let line = &data[y * stride..];
                match sx {
                    // Whole pairs from an even column: two pixels per 4-byte group.
                    1 if x0 % 2 == 0 && w % 2 == 0 => {
                        let groups = &line[2 * x0..2 * (x0 + w)];
                        for (q, px) in groups.chunks_exact(4).zip(o.chunks_exact_mut(6)) {
                            let (u, v) = (q[iu], q[iv]);
                            px[..3].copy_from_slice(&yuv_px(c, q[iy0], u, v));
                            px[3..].copy_from_slice(&yuv_px(c, q[iy1], u, v));
                        }
                    }
                    // An even step from an even column: the first pixel of every (sx/2)-th group.
                    _ if sx % 2 == 0 && x0 % 2 == 0 => {
                        let groups = &line[2 * x0..2 * (x0 + w).next_multiple_of(2)];
                        let picked = groups.chunks_exact(4).step_by(sx / 2);
                        for (q, px) in picked.zip(o.chunks_exact_mut(3)) {
                            px.copy_from_slice(&yuv_px(c, q[iy0], q[iu], q[iv]));
                        }
                    }
                    _ => {
                        for (i, px) in o.chunks_exact_mut(3).enumerate() {
                            let x = x0 + i * sx;
                            let q = &line[2 * (x & !1)..2 * (x & !1) + 4];
                            let luma = if x & 1 == 0 { q[iy0] } else { q[iy1] };
                            px.copy_from_slice(&yuv_px(c, luma, q[iu], q[iv]));
                        }
                    }
                }
            }
            PixelFormat::Nv12 => {
                let (yp, uvp) = data.split_at(stride * height);
                let yl = &yp[y * stride..];
                let cl = &uvp[(y / 2) * stride..];
                for (i, px) in o.chunks_exact_mut(3).enumerate() {
                    let x = x0 + i * sx;
                    let ci = x & !1;
                    px.copy_from_slice(&yuv_px(c, yl[x], cl[ci], cl[ci + 1]));
                }
            }
            PixelFormat::Rgb24 => {
                let line = &data[y * stride..];
                for (i, px) in o.chunks_exact_mut(3).enumerate() {
                    let x = x0 + i * sx;
                    px.copy_from_slice(&line[3 * x..3 * x + 3]);
                }
            }
            PixelFormat::Mjpeg => unreachable!("MJPEG frames are decoded whole"),
        }
    }
    RgbImage::from_raw(ow as u32, oh as u32, out).expect("buffer sized to the image")
}

/// Converts one frame. `stride` is the driver's bytes per line (0 = the format's minimum);
/// `data` is exactly the used part of the buffer (`bytesused`). The same checks and conversion
/// as [`Pixels::capture`] followed by [`Pixels::into_rgb`].
pub fn to_rgb(
    fmt: PixelFormat,
    width: u32,
    height: u32,
    stride: usize,
    matrix: YuvMatrix,
    data: &[u8],
) -> Result<RgbImage, CaptureError> {
    Pixels::capture(fmt, width, height, stride, matrix, data).map(Pixels::into_rgb)
}

fn decode_mjpeg(width: u32, height: u32, data: &[u8]) -> Result<RgbImage, CaptureError> {
    let img = image::load_from_memory_with_format(data, image::ImageFormat::Jpeg)
        .map_err(|e| CaptureError::Format {
            what: "MJPEG".into(),
            message: format!("frame does not decode: {e}"),
        })?
        .to_rgb8();
    if img.width() != width || img.height() != height {
        return Err(CaptureError::Format {
            what: "MJPEG".into(),
            message: format!(
                "frame is {}×{}, the format said {width}×{height}",
                img.width(),
                img.height()
            ),
        });
    }
    Ok(img)
}

/// Encodes an RGB image as YUYV (limited range, `matrix`; each pair's chroma from the pair's
/// mean), as a capture device would deliver it: for benchmarks and tests of the capture path.
pub fn rgb_to_yuyv(img: &RgbImage, matrix: YuvMatrix) -> Vec<u8> {
    let (kr, kb) = match matrix {
        YuvMatrix::Bt601 => (0.299, 0.114),
        YuvMatrix::Bt709 => (0.2126, 0.0722),
    };
    let luma = |p: &[u8]| kr * p[0] as f64 + (1.0 - kr - kb) * p[1] as f64 + kb * p[2] as f64;
    let q = |v: f64| v.round().clamp(0.0, 255.0) as u8;
    let w = img.width() as usize & !1;
    let mut out = Vec::with_capacity(2 * w * img.height() as usize);
    for row in img.as_raw().chunks_exact(3 * img.width() as usize) {
        for pair in row[..3 * w].chunks_exact(6) {
            let (a, b) = (&pair[..3], &pair[3..]);
            let (ya, yb) = (luma(a), luma(b));
            let y = (ya + yb) / 2.0;
            let (bm, rm) = (
                (a[2] as f64 + b[2] as f64) / 2.0,
                (a[0] as f64 + b[0] as f64) / 2.0,
            );
            let cb = 128.0 + 224.0 / 255.0 * (bm - y) / (2.0 * (1.0 - kb));
            let cr = 128.0 + 224.0 / 255.0 * (rm - y) / (2.0 * (1.0 - kr));
            out.extend_from_slice(&[
                q(16.0 + 219.0 / 255.0 * ya),
                q(cb),
                q(16.0 + 219.0 / 255.0 * yb),
                q(cr),
            ]);
        }
    }
    out
}

/// A frame kept in the format it was captured in (checked once, so that any part of it converts
/// without error): the pipeline converts only the ROIs it looks at and the quarter of the pixels
/// its search's colour pass samples, and the outputs that want the whole frame convert it on their
/// own thread. MJPEG frames are decoded whole instead ([`Pixels::capture`]).
#[derive(Debug, Clone)]
pub struct RawFrame {
    fmt: PixelFormat,
    width: u32,
    height: u32,
    stride: usize,
    matrix: YuvMatrix,
    data: Vec<u8>,
}

impl RawFrame {
    pub fn width(&self) -> u32 {
        self.width
    }
    pub fn height(&self) -> u32 {
        self.height
    }
    pub fn format(&self) -> PixelFormat {
        self.fmt
    }

    /// The pixels of `roi` (clipped to the frame) in RGB.
    pub fn region(&self, roi: &Roi) -> RgbImage {
        let x0 = roi.x.min(self.width);
        let y0 = roi.y.min(self.height);
        let w = roi.w.min(self.width - x0);
        let h = roi.h.min(self.height - y0);
        if w == 0 || h == 0 {
            return RgbImage::new(w, h);
        }
        convert_rect(
            self.fmt,
            self.stride,
            self.height as usize,
            &self.matrix.coeffs(),
            &self.data,
            (x0 as usize, y0 as usize, w as usize, h as usize),
            (1, 1),
        )
    }

    /// Every `sx`-th pixel of every `sy`-th row, in RGB.
    pub fn subsampled(&self, sx: u32, sy: u32) -> RgbImage {
        convert_rect(
            self.fmt,
            self.stride,
            self.height as usize,
            &self.matrix.coeffs(),
            &self.data,
            (0, 0, self.width as usize, self.height as usize),
            (sx.max(1) as usize, sy.max(1) as usize),
        )
    }

    /// The whole frame in RGB.
    pub fn to_rgb(&self) -> RgbImage {
        self.subsampled(1, 1)
    }
}

/// A frame's pixels: RGB, or as captured ([`RawFrame`]).
#[derive(Debug, Clone)]
pub enum Pixels {
    Rgb(RgbImage),
    Raw(std::sync::Arc<RawFrame>),
}

impl From<RgbImage> for Pixels {
    fn from(img: RgbImage) -> Self {
        Pixels::Rgb(img)
    }
}

impl Pixels {
    /// A captured buffer: kept as it is (checked), or decoded when MJPEG.
    pub fn capture(
        fmt: PixelFormat,
        width: u32,
        height: u32,
        stride: usize,
        matrix: YuvMatrix,
        data: &[u8],
    ) -> Result<Pixels, CaptureError> {
        let stride = validate(fmt, width, height, stride, data.len())?;
        if fmt == PixelFormat::Mjpeg {
            return decode_mjpeg(width, height, data).map(Pixels::Rgb);
        }
        Ok(Pixels::Raw(std::sync::Arc::new(RawFrame {
            fmt,
            width,
            height,
            stride,
            matrix,
            data: data.to_vec(),
        })))
    }

    pub fn width(&self) -> u32 {
        match self {
            Pixels::Rgb(i) => i.width(),
            Pixels::Raw(r) => r.width,
        }
    }
    pub fn height(&self) -> u32 {
        match self {
            Pixels::Rgb(i) => i.height(),
            Pixels::Raw(r) => r.height,
        }
    }
    pub fn dimensions(&self) -> (u32, u32) {
        (self.width(), self.height())
    }

    /// The pixels of `roi` (clipped to the frame) in RGB: only those are converted.
    pub fn crop(&self, roi: &Roi) -> RgbImage {
        match self {
            Pixels::Rgb(i) => {
                let x = roi.x.min(i.width());
                let y = roi.y.min(i.height());
                let w = roi.w.min(i.width() - x);
                let h = roi.h.min(i.height() - y);
                image::imageops::crop_imm(i, x, y, w, h).to_image()
            }
            Pixels::Raw(r) => r.region(roi),
        }
    }

    /// Every `sx`-th pixel of every `sy`-th row in RGB (the search's colour pass).
    pub fn subsampled(&self, sx: u32, sy: u32) -> RgbImage {
        let (sx, sy) = (sx.max(1), sy.max(1));
        match self {
            Pixels::Rgb(i) => {
                let (w, h) = (i.width().div_ceil(sx), i.height().div_ceil(sy));
                RgbImage::from_fn(w, h, |x, y| *i.get_pixel(x * sx, y * sy))
            }
            Pixels::Raw(r) => r.subsampled(sx, sy),
        }
    }

    /// The whole frame in RGB (borrowed when it is RGB already).
    pub fn rgb(&self) -> std::borrow::Cow<'_, RgbImage> {
        match self {
            Pixels::Rgb(i) => std::borrow::Cow::Borrowed(i),
            Pixels::Raw(r) => std::borrow::Cow::Owned(r.to_rgb()),
        }
    }

    /// The whole frame in RGB.
    pub fn into_rgb(self) -> RgbImage {
        match self {
            Pixels::Rgb(i) => i,
            Pixels::Raw(r) => r.to_rgb(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reference_colours_convert_exactly_enough() {
        // BT.601 limited range: black, white, and the 75 % colour bars' red (Y 81, Cb 90, Cr 240).
        let c = YuvMatrix::Bt601.coeffs();
        assert_eq!(yuv_px(&c, 16, 128, 128), [0, 0, 0]);
        assert_eq!(yuv_px(&c, 235, 128, 128), [255, 255, 255]);
        let red = yuv_px(&c, 81, 90, 240);
        assert!(red[0] >= 253 && red[1] <= 2 && red[2] <= 2, "{red:?}");
        let c = YuvMatrix::Bt709.coeffs();
        // BT.709 red: Y 63, Cb 102, Cr 240.
        let red = yuv_px(&c, 63, 102, 240);
        assert!(red[0] >= 253 && red[1] <= 3 && red[2] <= 3, "{red:?}");
    }

    #[test]
    fn short_frames_and_odd_sizes_are_errors() {
        assert!(to_rgb(PixelFormat::Yuyv, 4, 2, 0, YuvMatrix::Bt601, &[0; 15]).is_err());
        assert!(to_rgb(PixelFormat::Yuyv, 3, 2, 0, YuvMatrix::Bt601, &[0; 12]).is_err());
        assert!(to_rgb(PixelFormat::Nv12, 4, 2, 0, YuvMatrix::Bt601, &[0; 11]).is_err());
        assert!(to_rgb(PixelFormat::Nv12, 4, 2, 0, YuvMatrix::Bt601, &[16; 12]).is_ok());
        assert!(to_rgb(PixelFormat::Mjpeg, 4, 2, 0, YuvMatrix::Bt601, &[0; 40]).is_err());
        // A stride wider than the row is honoured.
        let mut d = vec![0u8; 2 * 10];
        d[..3].copy_from_slice(&[1, 2, 3]);
        d[10..13].copy_from_slice(&[4, 5, 6]);
        let img = to_rgb(PixelFormat::Rgb24, 1, 2, 10, YuvMatrix::Bt601, &d).unwrap();
        assert_eq!(img.as_raw(), &vec![1, 2, 3, 4, 5, 6]);
        assert_eq!(PixelFormat::parse("yuyv"), Some(PixelFormat::Yuyv));
        assert_eq!(PixelFormat::parse("rgb3"), Some(PixelFormat::Rgb24));
    }

    /// A frame of each raw format: a ROI converted alone is that ROI of the whole conversion,
    /// pixel for pixel, and so is the subsampled frame; a short buffer is refused at capture.
    #[test]
    fn a_region_converts_to_the_same_pixels_as_the_whole_frame() {
        let (w, h) = (64u32, 48u32);
        let stride = |f: PixelFormat| f.min_stride(w) + 8; // padded rows, as drivers do
        for fmt in [
            PixelFormat::Yuyv,
            PixelFormat::Uyvy,
            PixelFormat::Nv12,
            PixelFormat::Rgb24,
        ] {
            let rows = if fmt == PixelFormat::Nv12 {
                h + h / 2
            } else {
                h
            };
            let data: Vec<u8> = (0..stride(fmt) * rows as usize)
                .map(|i| (i * 7 % 251) as u8)
                .collect();
            let whole = to_rgb(fmt, w, h, stride(fmt), YuvMatrix::Bt709, &data).unwrap();
            let px = Pixels::capture(fmt, w, h, stride(fmt), YuvMatrix::Bt709, &data).unwrap();
            assert!(matches!(px, Pixels::Raw(_)));
            assert_eq!(px.rgb().as_ref(), &whole, "{fmt:?}");
            for roi in [
                Roi { x: 0, y: 0, w, h },
                Roi {
                    x: 5,
                    y: 3,
                    w: 20,
                    h: 17,
                },
                Roi {
                    x: 50,
                    y: 40,
                    w: 30,
                    h: 30,
                }, // clipped at the frame's edge
            ] {
                let want = Pixels::Rgb(whole.clone()).crop(&roi);
                assert_eq!(px.crop(&roi), want, "{fmt:?} {roi:?}");
            }
            let half = px.subsampled(2, 2);
            assert_eq!(half.dimensions(), (32, 24));
            assert_eq!(half, Pixels::Rgb(whole.clone()).subsampled(2, 2), "{fmt:?}");
            assert_eq!(half.get_pixel(3, 5), whole.get_pixel(6, 10));
            for (sx, sy) in [(4, 2), (3, 1), (1, 3)] {
                let sub = px.subsampled(sx, sy);
                assert_eq!(
                    sub,
                    Pixels::Rgb(whole.clone()).subsampled(sx, sy),
                    "{fmt:?}"
                );
            }
            assert!(
                Pixels::capture(fmt, w, h, stride(fmt), YuvMatrix::Bt709, &data[..100]).is_err()
            );
        }
    }

    /// The encoder's YUYV converts back to the image within the rounding of 8-bit YCbCr (grey
    /// exactly enough, colours within a few levels where a pair shares its colour).
    #[test]
    fn yuyv_encoded_converts_back() {
        let img = RgbImage::from_fn(16, 4, |x, _| {
            let c = [
                [30, 200, 40],
                [200, 30, 40],
                [128, 128, 128],
                [250, 250, 250],
            ];
            image::Rgb(c[(x / 2 % 4) as usize])
        });
        let yuyv = rgb_to_yuyv(&img, YuvMatrix::Bt709);
        let back = to_rgb(PixelFormat::Yuyv, 16, 4, 0, YuvMatrix::Bt709, &yuyv).unwrap();
        for (a, b) in img.pixels().zip(back.pixels()) {
            for k in 0..3 {
                assert!((a[k] as i32 - b[k] as i32).abs() <= 2, "{a:?} -> {b:?}");
            }
        }
    }
}
