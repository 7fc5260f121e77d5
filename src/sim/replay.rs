//! The simulator's replay path (`ptzloc sim --replay DIR`): a recording (`ptzloc run --record`, or
//! frames with a `frames.jsonl`) through the same [`Pipeline`] `ptzloc run` builds, on the
//! recording's own times and poses, as fast as the machine goes. No camera is driven and nothing
//! is paced, so the estimates are those `ptzloc run` gives replaying the folder (`[source] kind =
//! "files"`), frame by frame; a test holds the two to 1e-9.

use crate::capture::files::FilesSource;
use crate::capture::{CaptureError, FrameSource};
use crate::config::Config;
use crate::output::{Record, RecordInput};
use crate::pipeline::{Pipeline, PipelineError, PipelineSummary};
use std::path::Path;
use std::time::Duration;

/// Errors of a replay.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error("{0}")]
    Capture(#[from] CaptureError),
    #[error("{0}")]
    Pipeline(#[from] PipelineError),
    #[error("{path}: {what}")]
    Frame { path: String, what: String },
}

/// What a replay gave.
#[derive(Debug, Clone)]
pub struct Replay {
    pub pipeline: PipelineSummary,
    /// Frames read from the recording.
    pub frames: u64,
    /// Frames without a recorded pose (skipped, as the service skips them).
    pub without_pose: u64,
    /// Frames that could not be read (skipped, as the service's capture skips them).
    pub unreadable: u64,
    /// One record per estimate, as the trajectory log writes it (UTC counts from the UNIX epoch:
    /// a recording's monotonic times have no calendar).
    pub records: Vec<Record>,
}

/// Replays `dir` through the pipeline `cfg` describes (`fps`: the recording's nominal rate, as
/// `[source] fps` gives it to the service); `progress(done, total)` after each frame.
pub fn replay(
    dir: &Path,
    cfg: &Config,
    fps: f64,
    mut progress: impl FnMut(u64, u64),
) -> Result<Replay, ReplayError> {
    let mut source = FilesSource::open(dir, fps)?;
    let total = source.entries().len() as u64;
    let first = source.entries()[0].path.clone();
    let (w, h) = image::image_dimensions(&first).map_err(|e| ReplayError::Frame {
        path: first.display().to_string(),
        what: e.to_string(),
    })?;
    let mut pipeline = Pipeline::from_config(cfg, w, h, fps, 1)?;
    let mut out = Replay {
        pipeline: pipeline.summary(),
        frames: 0,
        without_pose: 0,
        unreadable: 0,
        records: Vec::new(),
    };
    loop {
        let frame = match source.next_frame(Duration::ZERO) {
            Ok(Some(f)) => f,
            Ok(None) => continue,
            Err(CaptureError::Ended(_)) => break,
            Err(_) => {
                out.unreadable += 1;
                continue;
            }
        };
        out.frames += 1;
        progress(out.frames, total);
        // As the service: a frame of another size is dropped, one without a pose waits.
        if frame.image.dimensions() != (w, h) {
            continue;
        }
        let Some(pose) = source.pose() else {
            out.without_pose += 1;
            continue;
        };
        let step = pipeline.step(&frame, &pose);
        if let Some(e) = &step.estimate {
            out.records.push(Record::new(
                &cfg.site,
                RecordInput {
                    estimate: e,
                    pose: &pose,
                    frame_index: frame.index,
                    mode: step.mode,
                    wall: crate::output::epoch_wall(e.t_s),
                    reset_counter: step.reset_counter,
                },
            ));
        }
    }
    Ok(out)
}
