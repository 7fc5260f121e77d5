//! Reading an image file that a stranger may have made: PNG or JPEG told by its bytes (not its
//! name), the size checked from the header before any pixel is decoded, the decoder's memory
//! bounded, and a JPEG cut short refused instead of decoded into grey.

use image::{ImageFormat, RgbImage};
use std::io::Read;
use std::path::Path;

/// The most pixels of an image read (8192 × 8192, the largest frame the configuration allows).
pub const MAX_PIXELS: u64 = 8192 * 8192;
/// The largest image file read.
pub const MAX_FILE_BYTES: u64 = 256 << 20;
/// The decoder's allocation limit: an RGBA image of [`MAX_PIXELS`] and no more.
const MAX_DECODE_BYTES: u64 = MAX_PIXELS * 4;

/// Why an image file was not read; the message says what was wrong and what is accepted.
#[derive(Debug, thiserror::Error)]
pub enum ImageFileError {
    #[error("{0}")]
    Io(std::io::Error),
    #[error("not a PNG or JPEG image (it starts with {0})")]
    NotAnImage(String),
    #[error("{width} × {height} pixels: at most {MAX_PIXELS} pixels are read")]
    TooLarge { width: u32, height: u32 },
    #[error("{0} bytes: an image file is at most {MAX_FILE_BYTES} bytes")]
    FileTooLarge(u64),
    #[error("the JPEG is cut short (no end-of-image marker)")]
    TruncatedJpeg,
    #[error("cannot decode the {format}: {message}")]
    Decode {
        format: &'static str,
        message: String,
    },
}

/// Reads the PNG or JPEG at `path` as 8-bit RGB.
pub fn read_rgb(path: &Path) -> Result<RgbImage, ImageFileError> {
    decode_rgb(&read_bounded(path)?)
}

/// The width and height of the PNG or JPEG at `path`, from its header.
pub fn dimensions(path: &Path) -> Result<(u32, u32), ImageFileError> {
    let bytes = read_bounded(path)?;
    let format = image_format(&bytes)?;
    image::ImageReader::with_format(std::io::Cursor::new(&bytes), format.0)
        .into_dimensions()
        .map_err(|e| ImageFileError::Decode {
            format: format.1,
            message: e.to_string(),
        })
}

/// The PNG or JPEG format of `bytes`, and its name.
fn image_format(bytes: &[u8]) -> Result<(ImageFormat, &'static str), ImageFileError> {
    match image::guess_format(bytes) {
        Ok(ImageFormat::Png) => Ok((ImageFormat::Png, "PNG")),
        Ok(ImageFormat::Jpeg) => Ok((ImageFormat::Jpeg, "JPEG")),
        _ => Err(ImageFileError::NotAnImage(first_bytes(bytes))),
    }
}

/// A regular file's bytes, at most [`MAX_FILE_BYTES`].
fn read_bounded(path: &Path) -> Result<Vec<u8>, ImageFileError> {
    let meta = std::fs::metadata(path).map_err(ImageFileError::Io)?;
    if !meta.is_file() {
        return Err(ImageFileError::Io(std::io::Error::other(
            "not a regular file",
        )));
    }
    let mut bytes = Vec::new();
    std::fs::File::open(path)
        .map_err(ImageFileError::Io)?
        .take(MAX_FILE_BYTES + 1)
        .read_to_end(&mut bytes)
        .map_err(ImageFileError::Io)?;
    if bytes.len() as u64 > MAX_FILE_BYTES {
        return Err(ImageFileError::FileTooLarge(meta.len()));
    }
    Ok(bytes)
}

/// Decodes PNG or JPEG bytes as 8-bit RGB, with the checks of [`read_rgb`].
pub fn decode_rgb(bytes: &[u8]) -> Result<RgbImage, ImageFileError> {
    let (format, name) = image_format(bytes)?;
    let decode_err = |e: image::ImageError| ImageFileError::Decode {
        format: name,
        message: e.to_string(),
    };
    if format == ImageFormat::Jpeg && !ends_with_eoi(bytes) {
        return Err(ImageFileError::TruncatedJpeg);
    }
    let reader = || image::ImageReader::with_format(std::io::Cursor::new(bytes), format);
    let (width, height) = reader().into_dimensions().map_err(decode_err)?;
    if width as u64 * height as u64 > MAX_PIXELS {
        return Err(ImageFileError::TooLarge { width, height });
    }
    let mut r = reader();
    let mut limits = image::Limits::default();
    limits.max_alloc = Some(MAX_DECODE_BYTES);
    r.limits(limits);
    let img = r.decode().map_err(decode_err)?;
    Ok(match img {
        image::DynamicImage::ImageRgb8(rgb) => rgb,
        other => other.to_rgb8(),
    })
}

/// A whole JPEG ends with the EOI marker FF D9 (some writers pad a few bytes after it). Inside
/// the entropy-coded data an FF is always followed by 00 or a restart marker, so a file cut there
/// has no FF D9 at its end.
fn ends_with_eoi(bytes: &[u8]) -> bool {
    let tail = &bytes[bytes.len().saturating_sub(32)..];
    tail.windows(2).any(|w| w == [0xFF, 0xD9])
}

fn first_bytes(bytes: &[u8]) -> String {
    if bytes.is_empty() {
        return "nothing: the file is empty".into();
    }
    let head = &bytes[..bytes.len().min(8)];
    let text: String = head
        .iter()
        .map(|&b| {
            if b.is_ascii_graphic() || b == b' ' {
                b as char
            } else {
                '.'
            }
        })
        .collect();
    let hex: Vec<String> = head.iter().map(|b| format!("{b:02X}")).collect();
    format!("{} \"{text}\"", hex.join(" "))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn encoded(format: ImageFormat, w: u32, h: u32) -> Vec<u8> {
        let img = RgbImage::from_fn(w, h, |x, y| image::Rgb([(x * 7) as u8, (y * 5) as u8, 90]));
        let mut out = std::io::Cursor::new(Vec::new());
        img.write_to(&mut out, format).unwrap();
        out.into_inner()
    }

    #[test]
    fn the_bytes_decide_the_format() {
        for f in [ImageFormat::Png, ImageFormat::Jpeg] {
            let img = decode_rgb(&encoded(f, 40, 30)).unwrap();
            assert_eq!(img.dimensions(), (40, 30));
        }
        let e = decode_rgb(b"# README\nthis is markdown")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("not a PNG or JPEG") && e.contains("\"# README\""),
            "{e}"
        );
        assert!(decode_rgb(b"").unwrap_err().to_string().contains("empty"));
    }

    #[test]
    fn a_cut_jpeg_is_refused() {
        let jpeg = encoded(ImageFormat::Jpeg, 200, 100);
        assert!(decode_rgb(&jpeg).is_ok());
        for keep in [jpeg.len() / 2, jpeg.len() - 2] {
            let e = decode_rgb(&jpeg[..keep]).unwrap_err();
            assert!(matches!(e, ImageFileError::TruncatedJpeg), "{keep}: {e}");
        }
        let png = encoded(ImageFormat::Png, 200, 100);
        assert!(decode_rgb(&png[..png.len() / 2]).is_err());
    }

    /// A PNG whose header says 12000 × 12000 (a decompression bomb is a few hundred kilobytes of
    /// zeros behind such a header): refused from the header, before any pixel is decoded.
    #[test]
    fn a_decompression_bomb_is_refused_from_its_header() {
        fn crc32(data: &[u8]) -> u32 {
            let mut c = 0xFFFF_FFFFu32;
            for &b in data {
                c ^= b as u32;
                for _ in 0..8 {
                    c = if c & 1 != 0 {
                        0xEDB8_8320 ^ (c >> 1)
                    } else {
                        c >> 1
                    };
                }
            }
            !c
        }
        fn chunk(out: &mut Vec<u8>, kind: &[u8; 4], data: &[u8]) {
            out.extend((data.len() as u32).to_be_bytes());
            let mut body = kind.to_vec();
            body.extend_from_slice(data);
            out.extend_from_slice(&body);
            out.extend(crc32(&body).to_be_bytes());
        }
        let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
        let mut ihdr = Vec::new();
        ihdr.extend(12_000u32.to_be_bytes());
        ihdr.extend(12_000u32.to_be_bytes());
        ihdr.extend([8, 0, 0, 0, 0]); // 8-bit greyscale, deflate, no filter, no interlace
        chunk(&mut png, b"IHDR", &ihdr);
        chunk(&mut png, b"IDAT", &[0x78, 0x9C, 0x03, 0x00]);
        chunk(&mut png, b"IEND", &[]);
        let e = decode_rgb(&png).unwrap_err();
        assert!(
            matches!(
                e,
                ImageFileError::TooLarge {
                    width: 12_000,
                    height: 12_000
                }
            ),
            "{e}"
        );
    }
}
