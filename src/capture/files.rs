//! Replays a folder of frames through the [`FrameSource`] trait, so recorded footage can be run
//! through the whole pipeline again.
//!
//! With an index `frames.jsonl` in the folder (what `ptzloc run --record DIR` writes), each line
//! names a frame and its capture time, and may carry the PTZ pose of that moment:
//! `{"file": "frames/000001.jpg", "t_mono_s": 12.345, "pan_rad": 0.1, "tilt_rad": 0.2,
//! "zoom_pos": 1.0}` (`file` relative to the folder). Without one, every PNG/JPEG in the folder is
//! a frame, in name order, `1/fps` apart.
//!
//! With `repeat` the folder plays again from its start at its end, its times and frame numbers
//! continuing (a lap lasts the recording's span plus one mean frame interval).

use super::{CaptureError, FrameSource};
use crate::types::{Frame, PtzPose};
use serde::Deserialize;
use std::path::{Path, PathBuf};
use std::time::Duration;

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct IndexLine {
    file: PathBuf,
    t_mono_s: f64,
    #[serde(default)]
    index: Option<u64>,
    #[serde(default)]
    pan_rad: Option<f64>,
    #[serde(default)]
    tilt_rad: Option<f64>,
    #[serde(default)]
    zoom_pos: Option<f64>,
}

/// One frame to replay.
#[derive(Debug, Clone)]
pub struct Entry {
    pub path: PathBuf,
    pub index: u64,
    pub t_s: f64,
    pub pose: Option<PtzPose>,
}

/// The folder source.
pub struct FilesSource {
    dir: PathBuf,
    entries: Vec<Entry>,
    next: usize,
    /// Recorded pose of the frame last returned.
    last_pose: Option<PtzPose>,
    repeat: bool,
    /// Laps completed (with `repeat`).
    lap: u64,
}

fn io_err(path: &Path, e: impl std::fmt::Display) -> CaptureError {
    CaptureError::Io {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

impl FilesSource {
    /// Opens `dir`; `fps` sets the times when there is no index.
    pub fn open(dir: &Path, fps: f64) -> Result<Self, CaptureError> {
        if !(fps.is_finite() && fps > 0.0) {
            return Err(CaptureError::Format {
                what: "fps".into(),
                message: format!("{fps}: must be above 0"),
            });
        }
        let index = dir.join("frames.jsonl");
        let entries = if index.is_file() {
            Self::read_index(dir, &index)?
        } else {
            let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
                .map_err(|e| io_err(dir, e))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| {
                    p.extension().and_then(|x| x.to_str()).is_some_and(|x| {
                        matches!(x.to_ascii_lowercase().as_str(), "png" | "jpg" | "jpeg")
                    })
                })
                .collect();
            files.sort();
            files
                .into_iter()
                .enumerate()
                .map(|(i, path)| Entry {
                    path,
                    index: i as u64,
                    t_s: i as f64 / fps,
                    pose: None,
                })
                .collect()
        };
        if entries.is_empty() {
            return Err(io_err(
                dir,
                "no frames: expected frames.jsonl or PNG/JPEG files in the folder",
            ));
        }
        Ok(FilesSource {
            dir: dir.to_path_buf(),
            entries,
            next: 0,
            last_pose: None,
            repeat: false,
            lap: 0,
        })
    }

    /// Plays the folder again from its start at its end, times and frame numbers continuing.
    pub fn repeating(mut self, repeat: bool) -> Self {
        self.repeat = repeat;
        self
    }

    /// (seconds, frame numbers) one lap adds to the times and indexes.
    fn lap_shift(&self) -> (f64, u64) {
        let (first, last) = (&self.entries[0], &self.entries[self.entries.len() - 1]);
        let n = self.entries.len() as f64;
        let span = last.t_s - first.t_s;
        let period = if n > 1.0 && span > 0.0 {
            span / (n - 1.0)
        } else {
            0.08
        };
        let last_index = self.entries.iter().map(|e| e.index).max().unwrap_or(0);
        (span + period, last_index.saturating_sub(first.index) + 1)
    }

    fn read_index(dir: &Path, index: &Path) -> Result<Vec<Entry>, CaptureError> {
        let text = std::fs::read_to_string(index).map_err(|e| io_err(index, e))?;
        let mut out: Vec<Entry> = Vec::new();
        let lines: Vec<&str> = text.lines().collect();
        for (i, line) in lines.iter().enumerate() {
            if line.trim().is_empty() {
                continue;
            }
            let bad = |message: String| CaptureError::Index {
                path: index.to_path_buf(),
                line: i + 1,
                message,
            };
            let l: IndexLine = match serde_json::from_str(line) {
                Ok(l) => l,
                // A power cut can leave the last line half written: skip only that one.
                Err(_) if i + 1 == lines.len() && !text.ends_with('\n') => break,
                Err(e) => return Err(bad(e.to_string())),
            };
            if !l.t_mono_s.is_finite() {
                return Err(bad("t_mono_s must be a number of seconds".into()));
            }
            if out.last().is_some_and(|p| l.t_mono_s < p.t_s) {
                return Err(bad(format!(
                    "t_mono_s {} goes backwards (previous {})",
                    l.t_mono_s,
                    out.last().map(|p| p.t_s).unwrap_or(0.0)
                )));
            }
            let pose = match (l.pan_rad, l.tilt_rad) {
                (Some(p), Some(t)) => {
                    let z = l.zoom_pos.unwrap_or(0.0);
                    Some(PtzPose {
                        pan_rad: p,
                        tilt_rad: t,
                        zoom_state: z.round().clamp(0.0, 255.0) as u8,
                        zoom_pos: z,
                    })
                }
                (None, None) => None,
                _ => return Err(bad("pan_rad and tilt_rad come together".into())),
            };
            out.push(Entry {
                path: dir.join(&l.file),
                index: l.index.unwrap_or(out.len() as u64),
                t_s: l.t_mono_s,
                pose,
            });
        }
        Ok(out)
    }

    pub fn entries(&self) -> &[Entry] {
        &self.entries
    }

    /// The recorded PTZ pose of the frame last returned, when the recording has one.
    pub fn last_pose(&self) -> Option<PtzPose> {
        self.last_pose
    }
}

impl FrameSource for FilesSource {
    fn next_frame(&mut self, _timeout: Duration) -> Result<Option<Frame>, CaptureError> {
        if self.next == self.entries.len() && self.repeat {
            self.next = 0;
            self.lap += 1;
        }
        let Some(e) = self.entries.get(self.next) else {
            return Err(CaptureError::Ended(self.dir.display().to_string()));
        };
        self.next += 1;
        let image = super::image_file::read_rgb(&e.path)
            .map_err(|err| io_err(&e.path, format!("cannot read the frame: {err}")))?;
        self.last_pose = e.pose;
        let (dt, di) = self.lap_shift();
        Ok(Some(Frame {
            index: e.index + self.lap * di,
            t_s: e.t_s + self.lap as f64 * dt,
            image: image.into(),
        }))
    }

    fn pose(&self) -> Option<PtzPose> {
        self.last_pose
    }

    fn status(&self) -> String {
        format!(
            "replaying {}: frame {} of {}",
            self.dir.display(),
            self.next,
            self.entries.len()
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("ptzloc-files-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(d.join("frames")).unwrap();
        d
    }

    fn write_png(p: &Path, v: u8) {
        image::RgbImage::from_pixel(8, 6, image::Rgb([v, 0, 0]))
            .save(p)
            .unwrap();
    }

    /// `repeat`: the second lap continues the first's times and frame numbers.
    #[test]
    fn a_repeated_folder_continues_its_times_and_numbers() {
        let d = tmp("repeat");
        for (i, v) in [10u8, 20, 30].iter().enumerate() {
            write_png(&d.join(format!("frames/{i}.png")), *v);
        }
        let mut s = FilesSource::open(&d.join("frames"), 10.0)
            .unwrap()
            .repeating(true);
        let got: Vec<(u64, f64, u8)> = (0..7)
            .map(|_| {
                let f = s.next_frame(Duration::ZERO).unwrap().unwrap();
                (f.index, f.t_s, f.image.rgb().get_pixel(0, 0)[0])
            })
            .collect();
        for (k, (i, t, v)) in got.iter().enumerate() {
            assert_eq!(*i, k as u64, "{got:?}");
            assert!((t - k as f64 * 0.1).abs() < 1e-9, "{got:?}");
            assert_eq!(*v, [10, 20, 30][k % 3], "{got:?}");
        }
    }

    #[test]
    fn replays_an_index_with_times_and_poses() {
        let d = tmp("index");
        write_png(&d.join("frames/a.png"), 10);
        write_png(&d.join("frames/b.png"), 20);
        std::fs::write(
            d.join("frames.jsonl"),
            "{\"file\":\"frames/a.png\",\"t_mono_s\":1.5,\"pan_rad\":0.1,\"tilt_rad\":0.2,\"zoom_pos\":2.0}\n\
             {\"file\":\"frames/b.png\",\"t_mono_s\":1.6}\n{\"file\":\"frames/c.p",
        )
        .unwrap();
        let mut s = FilesSource::open(&d, 25.0).unwrap();
        assert_eq!(s.entries().len(), 2, "the torn last line is skipped");
        let f = s.next_frame(Duration::ZERO).unwrap().unwrap();
        assert_eq!(
            (f.index, f.t_s, f.image.rgb().get_pixel(0, 0)[0]),
            (0, 1.5, 10)
        );
        assert_eq!(s.last_pose().unwrap().zoom_state, 2);
        let f = s.next_frame(Duration::ZERO).unwrap().unwrap();
        assert_eq!((f.index, f.t_s), (1, 1.6));
        assert!(s.last_pose().is_none());
        assert!(matches!(
            s.next_frame(Duration::ZERO),
            Err(CaptureError::Ended(_))
        ));
        std::fs::write(
            d.join("frames.jsonl"),
            "{\"file\":\"frames/a.png\",\"t_mono_s\":1.5}\n{\"file\":\"frames/b.png\",\"t_mono_s\":1.0}\n",
        )
        .unwrap();
        let e = FilesSource::open(&d, 25.0).err().unwrap().to_string();
        assert!(e.contains("line 2") && e.contains("backwards"), "{e}");
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn a_plain_folder_plays_in_name_order_at_the_frame_rate() {
        let d = tmp("plain");
        write_png(&d.join("frames/x.png"), 1);
        write_png(&d.join("002.png"), 2);
        write_png(&d.join("001.png"), 1);
        std::fs::write(d.join("notes.txt"), "not a frame").unwrap();
        let mut s = FilesSource::open(&d, 10.0).unwrap();
        let a = s.next_frame(Duration::ZERO).unwrap().unwrap();
        let b = s.next_frame(Duration::ZERO).unwrap().unwrap();
        assert_eq!(a.image.rgb().get_pixel(0, 0)[0], 1);
        assert!((b.t_s - 0.1).abs() < 1e-12 && b.image.rgb().get_pixel(0, 0)[0] == 2);
        assert!(FilesSource::open(&d.join("frames/none"), 10.0).is_err());
        let _ = std::fs::remove_dir_all(&d);
    }
}
