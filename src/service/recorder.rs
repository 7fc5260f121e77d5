//! `ptzloc run --record DIR`: the frames as JPEG and their times and poses, as a sink.
//!
//! A recording is never overwritten: when DIR already holds one, the run records into the next
//! free `DIR/recording-NNN`. The log has priority over the recorder on a shared disk: below
//! `[service] record_min_free_mb` of free space the recorder stops (and says so) before the disk
//! fills.

use super::log::{self, Level};
use super::ServiceError;
use crate::output::{FrameOutput, OutputError, Sink};
use std::path::{Path, PathBuf};

/// Writes `--record DIR`: frames as JPEG and one `frames.jsonl` line per frame (time and pose),
/// the format [`crate::capture::files`] replays.
pub struct Recorder {
    dir: PathBuf,
    index: std::fs::File,
    min_free_bytes: u64,
    /// When the free space was last looked at (every second at most), and whether it ran out.
    checked_at: Option<std::time::Instant>,
    stopped: bool,
}

/// Where a recording asked for in `dir` goes: `dir` itself when it holds none, else the first
/// `dir/recording-NNN` that does not exist.
pub fn recording_dir(dir: &Path) -> PathBuf {
    if !dir.join("frames.jsonl").exists() {
        return dir.to_path_buf();
    }
    (2..)
        .map(|n| dir.join(format!("recording-{n:03}")))
        .find(|d| !d.exists())
        .expect("an unused name")
}

/// Free bytes for an unprivileged writer on the file system of `dir` (statvfs).
fn free_bytes(dir: &Path) -> Option<u64> {
    use std::os::unix::ffi::OsStrExt;
    let c = std::ffi::CString::new(dir.as_os_str().as_bytes()).ok()?;
    let mut st: libc::statvfs = unsafe { std::mem::zeroed() };
    // SAFETY: `c` is a NUL-terminated path and `st` a statvfs the call fills in.
    let r = unsafe { libc::statvfs(c.as_ptr(), &mut st) };
    (r == 0).then(|| st.f_bavail as u64 * st.f_frsize as u64)
}

impl Recorder {
    pub fn open(asked: &Path, min_free_mb: u64) -> Result<Self, ServiceError> {
        let dir = recording_dir(asked);
        std::fs::create_dir_all(dir.join("frames"))
            .map_err(|e| ServiceError::Start(format!("--record {}: {e}", dir.display())))?;
        let index = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(dir.join("frames.jsonl"))
            .map_err(|e| ServiceError::Start(format!("--record {}: {e}", dir.display())))?;
        if dir != asked {
            log::log(
                Level::Notice,
                &format!(
                    "{} already holds a recording: recording into {}",
                    asked.display(),
                    dir.display()
                ),
            );
        }
        Ok(Recorder {
            dir,
            index,
            min_free_bytes: min_free_mb << 20,
            checked_at: None,
            stopped: false,
        })
    }

    /// The folder this run records into.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// False once the free space fell below the floor (checked at most once a second).
    fn room(&mut self) -> bool {
        if self.stopped {
            return false;
        }
        if self
            .checked_at
            .is_some_and(|t| t.elapsed().as_secs_f64() < 1.0)
        {
            return true;
        }
        self.checked_at = Some(std::time::Instant::now());
        match free_bytes(&self.dir) {
            Some(free) if free < self.min_free_bytes => {
                self.stopped = true;
                log::log(
                    Level::Warning,
                    &format!(
                        "recorder stopped: {} MiB free on the disk of {}, below record_min_free_mb \
                         = {} (the trajectory log keeps the space it needs)",
                        free >> 20,
                        self.dir.display(),
                        self.min_free_bytes >> 20
                    ),
                );
                false
            }
            _ => true,
        }
    }

    fn write(&mut self, p: &FrameOutput) -> std::io::Result<()> {
        use std::io::Write;
        let name = format!("frames/{:06}.jpg", p.index);
        let f = std::fs::File::create(self.dir.join(&name))?;
        let mut w = std::io::BufWriter::new(f);
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut w, 90)
            .encode_image(p.image.rgb().as_ref())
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
        if !self.room() {
            return Ok(());
        }
        self.write(f)
            .map_err(|e| OutputError::io(format!("--record {}", self.dir.display()), e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_recording_is_never_overwritten() {
        let d = std::env::temp_dir().join(format!("ptzloc-recorder-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        assert_eq!(recording_dir(&d), d, "an empty folder is the recording");
        std::fs::create_dir_all(&d).unwrap();
        std::fs::write(d.join("frames.jsonl"), "").unwrap();
        assert_eq!(recording_dir(&d), d.join("recording-002"));
        std::fs::create_dir_all(d.join("recording-002")).unwrap();
        assert_eq!(recording_dir(&d), d.join("recording-003"));
        // A floor above the disk's free space stops the recorder before it writes anything.
        let mut r = Recorder::open(&d, u64::MAX >> 21).unwrap();
        assert!(!r.room());
        assert!(free_bytes(&d).is_some_and(|b| b > 0));
        let _ = std::fs::remove_dir_all(&d);
    }
}
