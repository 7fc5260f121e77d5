//! Pixel formats a capture device delivers, converted to RGB: YUYV and UYVY (4:2:2 packed), NV12
//! (4:2:0, Y plane then interleaved CbCr), MJPEG, and RGB24 (RGB3, e.g. TC358743 bridges).
//! YCbCr uses limited range (16–235 / 16–240) with the BT.601 or BT.709 matrix, chroma taken from
//! the nearest sample; integer arithmetic with 14-bit coefficients, rounded.

use super::CaptureError;
use crate::types::RgbImage;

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

/// Converts one frame. `stride` is the driver's bytes per line (0 = the format's minimum);
/// `data` is exactly the used part of the buffer (`bytesused`).
pub fn to_rgb(
    fmt: PixelFormat,
    width: u32,
    height: u32,
    stride: usize,
    matrix: YuvMatrix,
    data: &[u8],
) -> Result<RgbImage, CaptureError> {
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
    let mut out = vec![0u8; w * h * 3];
    let c = matrix.coeffs();
    match fmt {
        PixelFormat::Yuyv | PixelFormat::Uyvy => {
            if w % 2 == 1 {
                return Err(CaptureError::Format {
                    what: format!("{fmt:?}"),
                    message: format!("width {width} is odd; 4:2:2 needs pairs of pixels"),
                });
            }
            let need = stride * (h - 1) + 2 * w;
            if data.len() < need || stride < 2 * w {
                return Err(short(&format!("{fmt:?}"), need, data.len()));
            }
            let (iy0, iu, iy1, iv) = match fmt {
                PixelFormat::Yuyv => (0, 1, 2, 3),
                _ => (1, 0, 3, 2),
            };
            for (row, o) in out.chunks_exact_mut(3 * w).enumerate() {
                let line = &data[row * stride..row * stride + 2 * w];
                for (q, px) in line.chunks_exact(4).zip(o.chunks_exact_mut(6)) {
                    let (u, v) = (q[iu], q[iv]);
                    px[..3].copy_from_slice(&yuv_px(&c, q[iy0], u, v));
                    px[3..].copy_from_slice(&yuv_px(&c, q[iy1], u, v));
                }
            }
        }
        PixelFormat::Nv12 => {
            if w % 2 == 1 || h % 2 == 1 {
                return Err(CaptureError::Format {
                    what: "NV12".into(),
                    message: format!("frame size {width}×{height} is odd; 4:2:0 needs even sizes"),
                });
            }
            let need = stride * h + stride * (h / 2 - 1) + w;
            if data.len() < need || stride < w {
                return Err(short("NV12", need, data.len()));
            }
            let (yp, uvp) = data.split_at(stride * h);
            for (row, o) in out.chunks_exact_mut(3 * w).enumerate() {
                let yl = &yp[row * stride..row * stride + w];
                let cl = &uvp[(row / 2) * stride..(row / 2) * stride + w];
                for (x, px) in o.chunks_exact_mut(3).enumerate() {
                    let ci = x & !1;
                    px.copy_from_slice(&yuv_px(&c, yl[x], cl[ci], cl[ci + 1]));
                }
            }
        }
        PixelFormat::Rgb24 => {
            let need = stride * (h - 1) + 3 * w;
            if data.len() < need || stride < 3 * w {
                return Err(short("RGB3", need, data.len()));
            }
            for (row, o) in out.chunks_exact_mut(3 * w).enumerate() {
                o.copy_from_slice(&data[row * stride..row * stride + 3 * w]);
            }
        }
        PixelFormat::Mjpeg => {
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
            return Ok(img);
        }
    }
    Ok(RgbImage::from_raw(width, height, out).expect("buffer sized to the image"))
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
}
