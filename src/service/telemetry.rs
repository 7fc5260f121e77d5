//! What the service's threads tell each other: the stop and end flags, the counters, and the
//! latest gauges (one lock for all of them).

use crate::control::Mode;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Mutex;

/// The latest values the supervisor shows in `STATUS=` and on the status page.
#[derive(Debug, Clone, Default)]
pub struct Gauges {
    /// Seconds from the process start to the first processed frame.
    pub first_frame_s: Option<f64>,
    /// Processed frames per second (smoothed).
    pub fps: f64,
    pub mode: Option<Mode>,
    pub zoom_state: Option<u8>,
    /// What the frame source says about itself.
    pub source_status: String,
    /// Outputs whose last write failed: "name: error".
    pub output_faults: Vec<String>,
}

/// Shared by every thread of one run.
#[derive(Default)]
pub struct Telemetry {
    /// Set by the supervisor on SIGTERM/SIGINT: every loop ends.
    pub stop: AtomicBool,
    /// Set by the capture thread when a finite source has no more frames.
    pub source_ended: AtomicBool,
    pub frames: AtomicU64,
    /// Frames the source delivered that were not processed (gaps in the frame indices, frames
    /// without a size or pose to process them with); replays count none.
    pub skipped: AtomicU64,
    pub estimates: AtomicU64,
    /// Processed frames whose outputs were dropped because the output stage's queue was full.
    pub output_dropped: AtomicU64,
    pub log_lines: AtomicU64,
    gauges: Mutex<Gauges>,
}

impl Telemetry {
    pub fn stopping(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }

    pub fn gauges(&self) -> Gauges {
        self.gauges
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }

    pub fn update(&self, f: impl FnOnce(&mut Gauges)) {
        f(&mut self.gauges.lock().unwrap_or_else(|e| e.into_inner()));
    }

    pub fn count(counter: &AtomicU64) -> u64 {
        counter.load(Ordering::Relaxed)
    }
}
