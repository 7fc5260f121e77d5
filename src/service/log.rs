//! Human-readable log lines on stderr, for journald: a syslog level prefix (`<3>` … `<7>`) when
//! stderr is the journal (`$JOURNAL_STREAM` set), a plain `level: ` prefix otherwise. Repeats of
//! one message key within a window are counted instead of printed, and the count is reported with
//! the next line of that key. The newest lines are kept for the status page.
//!
//! Hand-written: a logging facade plus a journald backend plus rate limiting would be three
//! crates for forty lines.

use std::collections::{HashMap, VecDeque};
use std::io::Write;
use std::sync::{Mutex, OnceLock};
use std::time::Instant;

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Level {
    Error = 3,
    Warning = 4,
    Notice = 5,
    Info = 6,
    Debug = 7,
}

impl Level {
    fn name(self) -> &'static str {
        match self {
            Level::Error => "error",
            Level::Warning => "warning",
            Level::Notice => "notice",
            Level::Info => "info",
            Level::Debug => "debug",
        }
    }
}

struct Limit {
    last: Instant,
    suppressed: u64,
}

struct State {
    journal: bool,
    window_s: f64,
    keys: HashMap<String, Limit>,
    recent: VecDeque<String>,
}

fn state() -> &'static Mutex<State> {
    static S: OnceLock<Mutex<State>> = OnceLock::new();
    S.get_or_init(|| {
        Mutex::new(State {
            journal: std::env::var_os("JOURNAL_STREAM").is_some(),
            window_s: 10.0,
            keys: HashMap::new(),
            recent: VecDeque::new(),
        })
    })
}

/// Formats one line as it goes to stderr.
pub fn format_line(journal: bool, level: Level, msg: &str) -> String {
    if journal {
        format!("<{}>{msg}", level as u8)
    } else {
        format!("ptzloc: {}: {msg}", level.name())
    }
}

/// Logs `msg`; `key` groups repeats (messages with the same key within the window are counted).
pub fn log_keyed(level: Level, key: &str, msg: &str) {
    let mut s = state().lock().unwrap_or_else(|e| e.into_inner());
    let now = Instant::now();
    let window = s.window_s;
    let mut text = msg.to_string();
    if let Some(l) = s.keys.get_mut(key) {
        if now.duration_since(l.last).as_secs_f64() < window {
            l.suppressed += 1;
            return;
        }
        if l.suppressed > 0 {
            text = format!("{msg} ({} similar messages suppressed)", l.suppressed);
        }
        l.last = now;
        l.suppressed = 0;
    } else {
        s.keys.insert(
            key.to_string(),
            Limit {
                last: now,
                suppressed: 0,
            },
        );
    }
    let line = format_line(s.journal, level, &text);
    let _ = writeln!(std::io::stderr().lock(), "{line}");
    s.recent.push_back(format!("{}: {text}", level.name()));
    while s.recent.len() > 20 {
        s.recent.pop_front();
    }
}

/// Logs without rate limiting (start, stop, state changes).
pub fn log(level: Level, msg: &str) {
    let s = state().lock().unwrap_or_else(|e| e.into_inner());
    let line = format_line(s.journal, level, msg);
    let _ = writeln!(std::io::stderr().lock(), "{line}");
    drop(s);
    let mut s = state().lock().unwrap_or_else(|e| e.into_inner());
    s.recent.push_back(format!("{}: {msg}", level.name()));
    while s.recent.len() > 20 {
        s.recent.pop_front();
    }
}

/// The newest lines, oldest first.
pub fn recent() -> Vec<String> {
    state()
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .recent
        .iter()
        .cloned()
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn journal_lines_carry_the_syslog_level() {
        assert_eq!(format_line(true, Level::Warning, "x"), "<4>x");
        assert_eq!(format_line(false, Level::Error, "x"), "ptzloc: error: x");
    }

    #[test]
    fn repeats_within_the_window_are_counted_not_printed() {
        let key = "test-repeat-key";
        for _ in 0..5 {
            log_keyed(Level::Warning, key, "camera timeout");
        }
        let n = recent()
            .iter()
            .filter(|l| l.contains("camera timeout"))
            .count();
        assert_eq!(n, 1, "{:?}", recent());
        let s = state().lock().unwrap();
        assert_eq!(s.keys[key].suppressed, 4);
    }
}
