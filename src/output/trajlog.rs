//! The trajectory log: `DIR/trajectory.jsonl`, one [`Record`] per line, rotated by size into
//! `trajectory.1.jsonl` (newest) … `trajectory.K.jsonl`.
//!
//! Durability: lines are buffered and written with `fdatasync` at least every `flush_interval_s`
//! (and at rotation and stop), so a power cut loses at most that much. A cut in the middle of a
//! write can leave a torn last line; opening the log cuts the file back to its last complete line,
//! and [`read_records`] ignores an unterminated last line, so a reader never meets a corrupt one.

use super::{OutputError, Record};
use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

pub const FILE_NAME: &str = "trajectory.jsonl";

/// The rotated file of generation `k` (1 = newest).
pub fn rotated_path(dir: &Path, k: usize) -> PathBuf {
    dir.join(format!("trajectory.{k}.jsonl"))
}

pub struct TrajectoryLog {
    dir: PathBuf,
    path: PathBuf,
    max_bytes: u64,
    keep: usize,
    flush_interval_s: f64,
    file: File,
    buf: Vec<u8>,
    /// Bytes in the file plus the buffer.
    size: u64,
    /// Bytes of whole lines known to be in the file: a failed write is cut back to it.
    committed: u64,
    /// Records dropped by failed writes since the last successful one.
    lost: u64,
    lines_in_buf: u64,
    notice: Option<String>,
    last_sync_s: f64,
    lines: u64,
    /// Bytes cut from a torn last line when the log was opened.
    pub recovered_bytes: u64,
}

/// Cuts `file` back to just after its last newline; returns the bytes removed.
fn cut_torn_tail(file: &mut File) -> std::io::Result<u64> {
    let len = file.metadata()?.len();
    if len == 0 {
        return Ok(0);
    }
    // Search backwards in blocks for the last '\n'.
    let mut end = len;
    let mut block = vec![0u8; 4096];
    loop {
        let start = end.saturating_sub(block.len() as u64);
        let n = (end - start) as usize;
        file.seek(SeekFrom::Start(start))?;
        file.read_exact(&mut block[..n])?;
        if let Some(i) = block[..n].iter().rposition(|&b| b == b'\n') {
            let keep = start + i as u64 + 1;
            if keep < len {
                file.set_len(keep)?;
                file.sync_all()?;
            }
            return Ok(len - keep);
        }
        if start == 0 {
            file.set_len(0)?;
            file.sync_all()?;
            return Ok(len);
        }
        end = start;
    }
}

fn sync_dir(dir: &Path) {
    // Makes renames durable; a failure here (some file systems refuse) costs only durability.
    if let Ok(d) = File::open(dir) {
        let _ = d.sync_all();
    }
}

impl TrajectoryLog {
    /// Opens (or creates) the log in `dir`, repairing a torn last line. `now_s` starts the flush clock.
    pub fn open(
        dir: &Path,
        max_bytes: u64,
        keep: usize,
        flush_interval_s: f64,
        now_s: f64,
    ) -> Result<Self, OutputError> {
        std::fs::create_dir_all(dir).map_err(|e| OutputError::io(dir.display(), e))?;
        let path = dir.join(FILE_NAME);
        let mut file = OpenOptions::new()
            .read(true)
            .append(true)
            .create(true)
            .open(&path)
            .map_err(|e| OutputError::io(path.display(), e))?;
        let recovered_bytes =
            cut_torn_tail(&mut file).map_err(|e| OutputError::io(path.display(), e))?;
        let size = file
            .metadata()
            .map_err(|e| OutputError::io(path.display(), e))?
            .len();
        Ok(TrajectoryLog {
            dir: dir.to_path_buf(),
            path,
            max_bytes,
            keep,
            flush_interval_s,
            file,
            buf: Vec::with_capacity(64 << 10),
            size,
            committed: size,
            lost: 0,
            lines_in_buf: 0,
            notice: None,
            last_sync_s: now_s,
            lines: 0,
            recovered_bytes,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Lines written since opening.
    pub fn lines(&self) -> u64 {
        self.lines
    }

    /// Appends one record; rotates first when it would not fit; syncs when the interval is due.
    pub fn write(&mut self, r: &Record, now_s: f64) -> Result<(), OutputError> {
        let mut line = serde_json::to_vec(r).expect("records serialise");
        line.push(b'\n');
        if self.size > 0 && self.size + line.len() as u64 > self.max_bytes {
            self.rotate()?;
        }
        self.size += line.len() as u64;
        self.buf.extend_from_slice(&line);
        self.lines += 1;
        self.lines_in_buf += 1;
        self.tick(now_s)
    }

    /// Syncs when the flush interval has passed; call it regularly even without records.
    pub fn tick(&mut self, now_s: f64) -> Result<(), OutputError> {
        if now_s - self.last_sync_s >= self.flush_interval_s {
            self.sync()?;
            self.last_sync_s = now_s;
        }
        Ok(())
    }

    /// Writes the buffer and waits for the disk. A write that fails (a full disk) may have put
    /// part of the buffer in the file: the file is cut back to its last whole line, the buffer's
    /// records are dropped and counted, and the log goes on with the next ones, so no line is
    /// ever torn or written twice. The first write that succeeds again leaves a notice with the
    /// count.
    pub fn sync(&mut self) -> Result<(), OutputError> {
        if !self.buf.is_empty() {
            if let Err(e) = self.file.write_all(&self.buf) {
                let cut = self.file.set_len(self.committed);
                self.lost += self.lines_in_buf;
                self.lines -= self.lines_in_buf;
                self.buf.clear();
                self.lines_in_buf = 0;
                self.size = self.committed;
                let mut msg = format!("{e}; {} record(s) lost so far", self.lost);
                if let Err(c) = cut {
                    msg.push_str(&format!(" (and the partial line could not be cut: {c})"));
                }
                return Err(OutputError::io(
                    self.path.display(),
                    std::io::Error::other(msg),
                ));
            }
            self.committed += self.buf.len() as u64;
            self.buf.clear();
            self.lines_in_buf = 0;
            if self.lost > 0 {
                self.notice = Some(format!(
                    "{}: writing again; {} record(s) were lost while writes failed",
                    self.path.display(),
                    self.lost
                ));
                self.lost = 0;
            }
        }
        self.file
            .sync_data()
            .map_err(|e| OutputError::io(self.path.display(), e))
    }

    fn rotate(&mut self) -> Result<(), OutputError> {
        self.sync()?;
        let err = |p: &Path, e| OutputError::io(p.display(), e);
        let oldest = rotated_path(&self.dir, self.keep);
        if oldest.exists() {
            std::fs::remove_file(&oldest).map_err(|e| err(&oldest, e))?;
        }
        for k in (1..self.keep).rev() {
            let from = rotated_path(&self.dir, k);
            if from.exists() {
                let to = rotated_path(&self.dir, k + 1);
                std::fs::rename(&from, &to).map_err(|e| err(&from, e))?;
            }
        }
        let first = rotated_path(&self.dir, 1);
        std::fs::rename(&self.path, &first).map_err(|e| err(&self.path, e))?;
        self.file = OpenOptions::new()
            .read(true)
            .append(true)
            .create(true)
            .open(&self.path)
            .map_err(|e| err(&self.path, e))?;
        sync_dir(&self.dir);
        self.size = 0;
        self.committed = 0;
        Ok(())
    }
}

impl super::Sink for TrajectoryLog {
    fn name(&self) -> &'static str {
        "trajectory log"
    }
    fn record(&mut self, f: &super::FrameOutput, now_s: f64) -> Result<(), OutputError> {
        match &f.record {
            Some(r) => self.write(r, now_s),
            None => Ok(()),
        }
    }
    fn tick(&mut self, now_s: f64) -> Result<(), OutputError> {
        TrajectoryLog::tick(self, now_s)
    }
    fn close(&mut self) -> Result<(), OutputError> {
        self.sync()
    }
    fn take_notice(&mut self) -> Option<String> {
        self.notice.take()
    }
    fn lines_logged(&self) -> Option<u64> {
        Some(self.lines())
    }
}

impl Drop for TrajectoryLog {
    fn drop(&mut self) {
        let _ = self.sync();
    }
}

/// Reads a log file: every complete line as a record. An unterminated last line (a write cut
/// by a power loss) is skipped; a complete line that does not parse is an error naming it.
pub fn read_records(path: &Path) -> Result<Vec<Record>, String> {
    let f = File::open(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut out = Vec::new();
    let mut r = BufReader::new(f);
    let mut line = String::new();
    let mut n = 0;
    loop {
        line.clear();
        let got = r
            .read_line(&mut line)
            .map_err(|e| format!("{}: {e}", path.display()))?;
        if got == 0 {
            break;
        }
        n += 1;
        if !line.ends_with('\n') {
            break;
        }
        let rec: Record = serde_json::from_str(line.trim_end())
            .map_err(|e| format!("{}: line {n}: {e}", path.display()))?;
        out.push(rec);
    }
    Ok(out)
}

/// Every record of the log folder, oldest first (rotated generations, then the current file).
pub fn read_all(dir: &Path) -> Result<Vec<Record>, String> {
    let mut out = Vec::new();
    let mut gens: Vec<usize> = (1..=1000)
        .take_while(|k| rotated_path(dir, *k).exists())
        .collect();
    gens.reverse();
    for k in gens {
        out.extend(read_records(&rotated_path(dir, k))?);
    }
    let cur = dir.join(FILE_NAME);
    if cur.exists() {
        out.extend(read_records(&cur)?);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rec(i: u64) -> Record {
        crate::output::sample_record(i)
    }

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("ptzloc-trajlog-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn rotates_by_size_and_keeps_every_line_in_order() {
        let dir = tmp("rotate");
        let line_len = serde_json::to_vec(&rec(0)).unwrap().len() as u64 + 1;
        let mut log = TrajectoryLog::open(&dir, line_len * 10 + 5, 3, 1.0, 0.0).unwrap();
        for i in 0..35 {
            log.write(&rec(i), i as f64 * 0.08).unwrap();
        }
        drop(log);
        // 35 lines at 10 per file: current holds 5, .1–.3 hold 10 each.
        assert!(rotated_path(&dir, 3).exists() && !rotated_path(&dir, 4).exists());
        for k in 1..=3 {
            let n = read_records(&rotated_path(&dir, k)).unwrap().len();
            assert_eq!(n, 10, "generation {k}");
            assert!(std::fs::metadata(rotated_path(&dir, k)).unwrap().len() <= line_len * 10 + 5);
        }
        let all = read_all(&dir).unwrap();
        let idx: Vec<u64> = all.iter().map(|r| r.frame_index).collect();
        assert_eq!(idx, (100..135).collect::<Vec<_>>());
        // One more rotation drops the oldest generation (frames 0–9).
        let mut log = TrajectoryLog::open(&dir, line_len * 10 + 5, 3, 1.0, 0.0).unwrap();
        for i in 35..41 {
            log.write(&rec(i), 0.0).unwrap();
        }
        drop(log);
        let all = read_all(&dir).unwrap();
        assert_eq!(all.first().unwrap().frame_index, 110);
        assert_eq!(all.last().unwrap().frame_index, 140);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_torn_last_line_is_cut_on_open_and_skipped_by_readers() {
        let dir = tmp("torn");
        let mut log = TrajectoryLog::open(&dir, 1 << 20, 2, 1.0, 0.0).unwrap();
        for i in 0..4 {
            log.write(&rec(i), 0.0).unwrap();
        }
        drop(log);
        // A power cut in the middle of the fifth line.
        let path = dir.join(FILE_NAME);
        let half = serde_json::to_string(&rec(4)).unwrap();
        let mut f = OpenOptions::new().append(true).open(&path).unwrap();
        f.write_all(&half.as_bytes()[..half.len() / 2]).unwrap();
        drop(f);
        assert_eq!(
            read_records(&path).unwrap().len(),
            4,
            "reader skips the torn line"
        );
        let mut log = TrajectoryLog::open(&dir, 1 << 20, 2, 1.0, 0.0).unwrap();
        assert_eq!(log.recovered_bytes, (half.len() / 2) as u64);
        log.write(&rec(5), 0.0).unwrap();
        drop(log);
        let idx: Vec<u64> = read_records(&path)
            .unwrap()
            .iter()
            .map(|r| r.frame_index)
            .collect();
        assert_eq!(idx, vec![100, 101, 102, 103, 105]);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn lines_reach_the_file_within_the_flush_interval() {
        let dir = tmp("flush");
        let mut log = TrajectoryLog::open(&dir, 1 << 20, 2, 1.0, 0.0).unwrap();
        log.write(&rec(0), 0.1).unwrap();
        let path = dir.join(FILE_NAME);
        assert_eq!(std::fs::metadata(&path).unwrap().len(), 0, "buffered");
        log.tick(1.2).unwrap();
        assert_eq!(read_records(&path).unwrap().len(), 1, "synced after 1 s");
        drop(log);
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// A full disk (a 64 KiB tmpfs, where this user may mount one): writes fail, the file keeps
    /// only whole lines, and once space returns the log goes on and says how many were lost.
    #[test]
    fn a_full_disk_loses_records_but_never_tears_a_line() {
        let dir = tmp("full-disk");
        std::fs::create_dir_all(&dir).unwrap();
        let mounted = std::process::Command::new("mount")
            .args(["-t", "tmpfs", "-o", "size=64k", "tmpfs"])
            .arg(&dir)
            .stderr(std::process::Stdio::null())
            .status()
            .is_ok_and(|s| s.success());
        if !mounted {
            println!("skipped: cannot mount a tmpfs here (not root, or no CAP_SYS_ADMIN)");
            return;
        }
        let unmount = || {
            let _ = std::process::Command::new("umount").arg(&dir).status();
        };
        // A filler takes half the space; the log fills the rest.
        let filler = dir.join("filler");
        std::fs::write(&filler, vec![0u8; 32 << 10]).unwrap();
        let logdir = dir.join("log");
        let mut log = TrajectoryLog::open(&logdir, 1 << 30, 2, 0.05, 0.0).unwrap();
        let (mut written, mut failures) = (0u64, 0u64);
        for i in 0..400u64 {
            let t = i as f64 * 0.1;
            if log.write(&rec(i), t).is_err() {
                failures += 1;
            }
            written += 1;
            if failures >= 3 {
                break;
            }
        }
        assert!(failures >= 3, "the disk never filled");
        let torn = |p: &Path| {
            let text = std::fs::read_to_string(p).unwrap();
            assert!(text.is_empty() || text.ends_with('\n'), "a torn last line");
            let mut n = 0u64;
            for l in text.lines() {
                serde_json::from_str::<Record>(l).unwrap_or_else(|e| panic!("{e}: {l}"));
                n += 1;
            }
            n
        };
        let path = log.path().to_path_buf();
        let while_full = torn(&path);
        // Space returns: the next records are written whole, and the log says what it lost.
        std::fs::remove_file(&filler).unwrap();
        for i in 400..420u64 {
            log.write(&rec(i), 100.0 + i as f64).unwrap();
            written += 1;
        }
        log.sync().unwrap();
        let notice = crate::output::Sink::take_notice(&mut log);
        let lines = torn(&path);
        unmount();
        let _ = std::fs::remove_dir_all(&dir);
        let lost = written - lines;
        println!("full disk: {written} records, {lines} in the file, {lost} lost; {while_full} before space returned");
        assert!(lines >= while_full + 20, "{lines} lines");
        let notice = notice.expect("a notice once writing works again");
        assert!(
            notice.contains(&format!("{lost} record(s) were lost")),
            "{notice} ({lost} lost)"
        );
    }
}
