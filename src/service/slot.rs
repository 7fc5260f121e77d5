//! The one-frame slot between the capture and the pipeline threads: the newest frame wins (a
//! frame the pipeline has not taken when a newer one arrives is dropped and counted).

use crate::types::{Frame, PtzPose};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Condvar, Mutex};
use std::time::Duration;

/// A frame and the pose recorded with it (replays carry their own).
#[derive(Default)]
pub struct Slot {
    frame: Mutex<Option<(Frame, Option<PtzPose>)>>,
    ready: Condvar,
    dropped: AtomicU64,
}

impl Slot {
    /// Puts the newest frame in, replacing (and counting) one the pipeline has not taken.
    pub fn put(&self, f: Frame, pose: Option<PtzPose>) {
        let mut g = self.frame.lock().unwrap_or_else(|e| e.into_inner());
        if g.replace((f, pose)).is_some() {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
        self.ready.notify_one();
    }
    pub fn is_full(&self) -> bool {
        self.frame
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .is_some()
    }
    /// The frame, waiting at most `timeout` for one.
    pub fn take(&self, timeout: Duration) -> Option<(Frame, Option<PtzPose>)> {
        let g = self.frame.lock().unwrap_or_else(|e| e.into_inner());
        let (mut g, _) = self
            .ready
            .wait_timeout_while(g, timeout, |f| f.is_none())
            .unwrap_or_else(|e| e.into_inner());
        g.take()
    }

    /// Frames replaced before the pipeline took them.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}
