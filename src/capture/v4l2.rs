//! Live capture from a V4L2 device (USB UVC HDMI dongles, the TC358743 HDMI→CSI bridge, SDI cards)
//! with the v4l crate: open by path, negotiate the pixel format and frame rate and read back what
//! the driver chose, stream through mmap buffers, use only `bytesused` of each buffer, and survive
//! stalls (a timeout returns no frame and leaves the stream as it was) and unplugging (the device
//! is closed, reported, and reopened with backoff from 0.5 s doubling to 8 s).
//!
//! The crate's `next()` re-queues the previous buffer before it waits, so a timeout inside it would
//! leave that buffer queued twice; we wait with `poll` first and call `next()` only when a buffer is
//! ready.

use super::convert::{PixelFormat, Pixels, YuvMatrix};
use super::{CaptureError, FrameSource};
use crate::clock::Clock;
use crate::types::Frame;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;
use v4l::buffer::Type;
use v4l::io::mmap::Stream as MmapStream;
use v4l::io::traits::CaptureStream;
use v4l::video::Capture;
use v4l::{Device, FourCC};

/// What to ask the device for.
#[derive(Debug, Clone)]
pub struct V4l2Params {
    pub path: PathBuf,
    pub width: u32,
    pub height: u32,
    /// `None`: the first the device offers of YUYV, UYVY, NV12, RGB3, MJPEG.
    pub format: Option<PixelFormat>,
    pub fps: u32,
    pub buffers: u32,
    /// Overrides the matrix the driver's colorspace implies.
    pub matrix: Option<YuvMatrix>,
    pub backoff_min_s: f64,
    pub backoff_max_s: f64,
}

impl V4l2Params {
    pub fn new(path: impl Into<PathBuf>) -> Self {
        V4l2Params {
            path: path.into(),
            width: 1920,
            height: 1080,
            format: None,
            fps: 30,
            buffers: 4,
            matrix: None,
            backoff_min_s: 0.5,
            backoff_max_s: 8.0,
        }
    }
}

/// What the driver agreed to.
#[derive(Debug, Clone, PartialEq)]
pub struct Negotiated {
    pub format: PixelFormat,
    pub width: u32,
    pub height: u32,
    pub stride: u32,
    pub fps: f64,
    pub matrix: YuvMatrix,
}

struct Open {
    // The stream keeps its own handle on the device; `dev` stays for `poll` and controls.
    stream: MmapStream<'static>,
    dev: Device,
    neg: Negotiated,
    started: bool,
}

enum State {
    Closed { retry_at: f64, backoff_s: f64 },
    Open(Box<Open>),
}

/// The V4L2 frame source.
pub struct V4l2Source {
    p: V4l2Params,
    clock: Arc<dyn Clock>,
    state: State,
    last_error: Option<String>,
    pub frames: u64,
    pub reopens: u64,
    pub timeouts: u64,
}

const PREFERENCE: [PixelFormat; 5] = [
    PixelFormat::Yuyv,
    PixelFormat::Uyvy,
    PixelFormat::Nv12,
    PixelFormat::Rgb24,
    PixelFormat::Mjpeg,
];

fn kernel_monotonic_s() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes one timespec through a valid pointer.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

impl V4l2Source {
    /// Opens the device now; if that fails the source still exists and keeps retrying (the
    /// appliance starts before the HDMI source is plugged in). The error is in `status()`.
    pub fn new(p: V4l2Params, clock: Arc<dyn Clock>) -> Self {
        let mut s = V4l2Source {
            state: State::Closed {
                retry_at: f64::NEG_INFINITY,
                backoff_s: p.backoff_min_s,
            },
            p,
            clock,
            last_error: None,
            frames: 0,
            reopens: 0,
            timeouts: 0,
        };
        s.try_open();
        s
    }

    /// Opens and negotiates, or fails with a message naming the device.
    pub fn open_device(
        p: &V4l2Params,
    ) -> Result<(Device, MmapStream<'static>, Negotiated), CaptureError> {
        let e = |what: &str, err: std::io::Error| CaptureError::Io {
            path: p.path.clone(),
            message: format!("{what}: {err}"),
        };
        let dev = Device::with_path(&p.path).map_err(|x| e("open", x))?;
        let caps = dev.query_caps().map_err(|x| e("VIDIOC_QUERYCAP", x))?;
        let offered: Vec<PixelFormat> = dev
            .enum_formats()
            .map_err(|x| e("VIDIOC_ENUM_FMT", x))?
            .iter()
            .filter_map(|d| PixelFormat::from_fourcc(d.fourcc.repr))
            .collect();
        let want = match p.format {
            Some(f) if offered.contains(&f) => f,
            Some(f) => {
                return Err(CaptureError::Format {
                    what: p.path.display().to_string(),
                    message: format!(
                        "{} ({}) does not offer {:?}; it offers {offered:?}",
                        caps.card, caps.driver, f
                    ),
                })
            }
            None => *PREFERENCE
                .iter()
                .find(|f| offered.contains(f))
                .ok_or_else(|| CaptureError::Format {
                    what: p.path.display().to_string(),
                    message: format!("{} offers none of YUYV, UYVY, NV12, RGB3, MJPEG", caps.card),
                })?,
        };
        let mut fmt = dev.format().map_err(|x| e("VIDIOC_G_FMT", x))?;
        fmt.width = p.width;
        fmt.height = p.height;
        fmt.fourcc = FourCC::new(&want.fourcc());
        let got = dev.set_format(&fmt).map_err(|x| e("VIDIOC_S_FMT", x))?;
        let format =
            PixelFormat::from_fourcc(got.fourcc.repr).ok_or_else(|| CaptureError::Format {
                what: p.path.display().to_string(),
                message: format!(
                    "driver switched to unsupported format {:?}",
                    got.fourcc.str()
                ),
            })?;
        // Bridges whose rate is fixed by the HDMI source (the TC358743) have no S_PARM: take
        // the source's rate then (ENOTTY/EINVAL), and fail only on other errors.
        let fps = match dev.set_params(&v4l::video::capture::Parameters::with_fps(p.fps.max(1))) {
            Ok(params) if params.interval.numerator > 0 => {
                params.interval.denominator as f64 / params.interval.numerator as f64
            }
            Ok(_) => p.fps as f64,
            Err(x) if matches!(x.raw_os_error(), Some(libc::ENOTTY) | Some(libc::EINVAL)) => {
                p.fps as f64
            }
            Err(x) => return Err(e("VIDIOC_S_PARM", x)),
        };
        let matrix = p.matrix.unwrap_or(match got.colorspace {
            v4l::format::Colorspace::Rec709 => YuvMatrix::Bt709,
            _ => YuvMatrix::Bt601,
        });
        let stream = MmapStream::with_buffers(&dev, Type::VideoCapture, p.buffers.max(2))
            .map_err(|x| e("VIDIOC_REQBUFS/mmap", x))?;
        Ok((
            dev,
            stream,
            Negotiated {
                format,
                width: got.width,
                height: got.height,
                stride: got.stride,
                fps,
                matrix,
            },
        ))
    }

    fn try_open(&mut self) {
        let backoff = match self.state {
            State::Closed { backoff_s, .. } => backoff_s,
            State::Open(_) => return,
        };
        match Self::open_device(&self.p) {
            Ok((dev, stream, neg)) => {
                self.state = State::Open(Box::new(Open {
                    stream,
                    dev,
                    neg,
                    started: false,
                }));
                self.last_error = None;
            }
            Err(e) => {
                self.last_error = Some(e.to_string());
                self.state = State::Closed {
                    retry_at: self.clock.now() + backoff,
                    backoff_s: (backoff * 2.0).min(self.p.backoff_max_s),
                };
            }
        }
    }

    fn close(&mut self, why: String) {
        self.last_error = Some(why);
        self.reopens += 1;
        self.state = State::Closed {
            retry_at: self.clock.now() + self.p.backoff_min_s,
            backoff_s: self.p.backoff_min_s,
        };
    }

    pub fn negotiated(&self) -> Option<&Negotiated> {
        match &self.state {
            State::Open(o) => Some(&o.neg),
            State::Closed { .. } => None,
        }
    }

    pub fn last_error(&self) -> Option<&str> {
        self.last_error.as_deref()
    }
}

impl FrameSource for V4l2Source {
    fn next_frame(&mut self, timeout: Duration) -> Result<Option<Frame>, CaptureError> {
        if let State::Closed { retry_at, .. } = self.state {
            let now = self.clock.now();
            if now < retry_at {
                std::thread::sleep(timeout.min(Duration::from_secs_f64(retry_at - now)));
                return Ok(None);
            }
            self.try_open();
            if matches!(self.state, State::Closed { .. }) {
                return Ok(None);
            }
        }
        let State::Open(o) = &mut self.state else {
            return Ok(None);
        };
        if o.started {
            let ms = timeout.as_millis().min(i32::MAX as u128) as i32;
            match o.dev.handle().poll(libc::POLLIN, ms) {
                Ok(0) => {
                    self.timeouts += 1;
                    return Ok(None);
                }
                Ok(_) => {}
                Err(e) => {
                    self.close(format!("poll: {e}"));
                    return Ok(None);
                }
            }
        } else {
            o.stream.set_timeout(timeout.max(Duration::from_millis(1)));
        }
        let neg = o.neg.clone();
        let result = o.stream.next();
        o.started = true;
        let (buf, meta) = match result {
            Ok(x) => x,
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {
                self.timeouts += 1;
                return Ok(None);
            }
            Err(e) => {
                // ENODEV after an unplug, EIO from a confused bridge: close and reopen later.
                self.close(format!("VIDIOC_DQBUF: {e}"));
                return Ok(None);
            }
        };
        if meta.flags.contains(v4l::buffer::Flags::ERROR) {
            return Ok(None);
        }
        let used = (meta.bytesused as usize).min(buf.len());
        let data = if used == 0 { buf } else { &buf[..used] };
        // Kept as captured: the pipeline converts only what it looks at.
        let image = Pixels::capture(
            neg.format,
            neg.width,
            neg.height,
            neg.stride as usize,
            neg.matrix,
            data,
        )?;
        let ts = meta.timestamp.sec as f64 + meta.timestamp.usec as f64 * 1e-6;
        let age = if ts > 0.0 {
            (kernel_monotonic_s() - ts).clamp(0.0, 5.0)
        } else {
            0.0
        };
        self.frames += 1;
        Ok(Some(Frame {
            index: meta.sequence as u64,
            t_s: self.clock.now() - age,
            image,
        }))
    }

    fn status(&self) -> String {
        let path = self.p.path.display();
        match &self.state {
            State::Open(o) => format!(
                "{path}: {:?} {}×{} at {:.1} fps, {} frames, {} timeouts, {} reopens",
                o.neg.format,
                o.neg.width,
                o.neg.height,
                o.neg.fps,
                self.frames,
                self.timeouts,
                self.reopens
            ),
            State::Closed { retry_at, .. } => format!(
                "{path}: waiting for the device (retry in {:.1} s): {}",
                (retry_at - self.clock.now()).max(0.0),
                self.last_error.as_deref().unwrap_or("not opened yet")
            ),
        }
    }
}
