//! Frame sources: the trait the pipeline reads frames through, pixel-format conversion to RGB,
//! replay of a recorded folder, (cargo feature `v4l2`) live V4L2 capture, and `capture-check`.

pub mod check;
pub mod convert;
pub mod files;
pub mod image_file;
#[cfg(feature = "v4l2")]
pub mod v4l2;

use crate::types::Frame;
use std::path::PathBuf;
use std::time::Duration;

/// Errors of a frame source; each names the device or file and what to do.
#[derive(Debug, thiserror::Error)]
pub enum CaptureError {
    #[error("{path}: {message}")]
    Io { path: PathBuf, message: String },
    #[error("{what}: {message}")]
    Format { what: String, message: String },
    #[error("{path}: line {line}: {message}")]
    Index {
        path: PathBuf,
        line: usize,
        message: String,
    },
    #[error("{0}: no more frames")]
    Ended(String),
}

/// Where frames come from (a capture device, a recording, the simulator).
pub trait FrameSource: Send {
    /// The next frame, or `Ok(None)` when none came within `timeout` (the source keeps going; a
    /// device that vanished is being reopened). `Err(Ended)` once a finite source is exhausted.
    fn next_frame(&mut self, timeout: Duration) -> Result<Option<Frame>, CaptureError>;
    /// One line for logs and `STATUS=`: what is open and how it is doing.
    fn status(&self) -> String;
    /// The PTZ pose recorded with the frame last returned (replays); live sources have none.
    fn pose(&self) -> Option<crate::types::PtzPose> {
        None
    }
}
