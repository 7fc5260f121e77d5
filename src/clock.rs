//! Time sources. The pipeline reads time through [`Clock`] so the simulator can run on virtual time
//! (deterministic for a seed, the same on every machine) and the appliance on the monotonic clock.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Instant;

/// Seconds on a monotonic time line shared by frames, PTZ replies and estimates.
pub trait Clock: Send + Sync {
    fn now(&self) -> f64;
    /// Waits until `now() >= t`. Virtual clocks return at once: their owner moves time.
    fn sleep_until(&self, t: f64) {
        let _ = t;
    }
}

/// The process's monotonic clock, counted from its creation.
#[derive(Debug, Clone)]
pub struct MonotonicClock {
    origin: Instant,
}

impl MonotonicClock {
    pub fn new() -> Self {
        MonotonicClock {
            origin: Instant::now(),
        }
    }
}

impl Default for MonotonicClock {
    fn default() -> Self {
        Self::new()
    }
}

impl Clock for MonotonicClock {
    fn now(&self) -> f64 {
        self.origin.elapsed().as_secs_f64()
    }
    fn sleep_until(&self, t: f64) {
        let dt = t - self.now();
        if dt > 0.0 {
            std::thread::sleep(std::time::Duration::from_secs_f64(dt));
        }
    }
}

/// Virtual time that only moves when told to; clones share the same time line.
#[derive(Debug, Clone, Default)]
pub struct ManualClock {
    bits: Arc<AtomicU64>,
}

impl ManualClock {
    pub fn new(t: f64) -> Self {
        let c = ManualClock::default();
        c.set(t);
        c
    }

    pub fn set(&self, t: f64) {
        self.bits.store(t.to_bits(), Ordering::SeqCst);
    }
}

impl Clock for ManualClock {
    fn now(&self) -> f64 {
        f64::from_bits(self.bits.load(Ordering::SeqCst))
    }
}
