//! `ptzloc run --record DIR`: the frames as JPEG and their times and poses, as a sink.

use super::ServiceError;
use crate::output::{FrameOutput, OutputError, Sink};
use std::path::PathBuf;

/// Writes `--record DIR`: frames as JPEG and one `frames.jsonl` line per frame (time and pose),
/// the format [`crate::capture::files`] replays.
pub struct Recorder {
    dir: PathBuf,
    index: std::fs::File,
}

impl Recorder {
    pub fn open(dir: &std::path::Path) -> Result<Self, ServiceError> {
        std::fs::create_dir_all(dir.join("frames"))
            .map_err(|e| ServiceError::Start(format!("--record {}: {e}", dir.display())))?;
        let index = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(dir.join("frames.jsonl"))
            .map_err(|e| ServiceError::Start(format!("--record {}: {e}", dir.display())))?;
        Ok(Recorder {
            dir: dir.to_path_buf(),
            index,
        })
    }
    fn write(&mut self, p: &FrameOutput) -> std::io::Result<()> {
        use std::io::Write;
        let name = format!("frames/{:06}.jpg", p.index);
        let f = std::fs::File::create(self.dir.join(&name))?;
        let mut w = std::io::BufWriter::new(f);
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut w, 90)
            .encode_image(p.image.as_ref())
            .map_err(std::io::Error::other)?;
        w.flush()?;
        let line = serde_json::json!({
            "file": name, "t_mono_s": p.t_s, "index": p.index,
            "pan_rad": p.pose.pan_rad, "tilt_rad": p.pose.tilt_rad, "zoom_pos": p.pose.zoom_pos,
        });
        // The image first, then its index line: a cut never indexes a missing frame.
        writeln!(self.index, "{line}")
    }
}

impl Sink for Recorder {
    fn name(&self) -> &'static str {
        "recorder"
    }
    fn record(&mut self, f: &FrameOutput, _now_s: f64) -> Result<(), OutputError> {
        self.write(f)
            .map_err(|e| OutputError::io(format!("--record {}", self.dir.display()), e))
    }
}
