//! Stage heartbeats. A stage beats each time its loop turns (also when it turned without work, as
//! a capture loop waiting for an unplugged device does); it is healthy while its last beat is
//! younger than the stall timeout. A loop stuck inside one iteration stops beating, and then the
//! watchdog pings stop.

use crate::clock::Clock;
use crate::types::StageId;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

pub struct Stage {
    pub id: StageId,
    last_beat: AtomicU64,
    note: Mutex<String>,
}

impl Stage {
    pub fn beat(&self, now_s: f64) {
        self.last_beat.store(now_s.to_bits(), Ordering::Relaxed);
    }
    pub fn last_beat(&self) -> f64 {
        f64::from_bits(self.last_beat.load(Ordering::Relaxed))
    }
    /// What the stage says about itself (for STATUS= and the page).
    pub fn set_note(&self, s: impl Into<String>) {
        *self.note.lock().unwrap_or_else(|e| e.into_inner()) = s.into();
    }
    pub fn note(&self) -> String {
        self.note.lock().unwrap_or_else(|e| e.into_inner()).clone()
    }
}

/// Every stage's heartbeat.
#[derive(Clone)]
pub struct Health {
    stages: Arc<Vec<Stage>>,
    clock: Arc<dyn Clock>,
    pub stall_timeout_s: f64,
}

impl Health {
    pub fn new(ids: &[StageId], clock: Arc<dyn Clock>, stall_timeout_s: f64) -> Self {
        let now = clock.now();
        Health {
            stages: Arc::new(
                ids.iter()
                    .map(|&id| Stage {
                        id,
                        last_beat: AtomicU64::new(now.to_bits()),
                        note: Mutex::new(String::new()),
                    })
                    .collect(),
            ),
            clock,
            stall_timeout_s,
        }
    }

    /// The stage `id`; one that was not given to [`Health::new`] is a programming error.
    pub fn stage(&self, id: StageId) -> &Stage {
        self.stages
            .iter()
            .find(|s| s.id == id)
            .unwrap_or_else(|| panic!("no stage {id}"))
    }

    pub fn beat(&self, id: StageId) {
        self.stage(id).beat(self.clock.now());
    }

    /// (name, seconds since the last beat, healthy) for every stage.
    pub fn report(&self) -> Vec<(&'static str, f64, bool)> {
        let now = self.clock.now();
        self.stages
            .iter()
            .map(|s| {
                let idle = (now - s.last_beat()).max(0.0);
                (s.id.name(), idle, idle < self.stall_timeout_s)
            })
            .collect()
    }

    pub fn all_healthy(&self) -> bool {
        self.report().iter().all(|r| r.2)
    }

    pub fn stages(&self) -> &[Stage] {
        &self.stages
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::ManualClock;

    #[test]
    fn a_stage_that_stops_beating_turns_unhealthy_after_the_timeout() {
        let c = ManualClock::new(0.0);
        let h = Health::new(
            &[StageId::Capture, StageId::Detect],
            Arc::new(c.clone()),
            2.0,
        );
        c.set(1.5);
        h.beat(StageId::Capture);
        assert!(h.all_healthy());
        c.set(2.5);
        let r = h.report();
        assert!(r[0].2 && !r[1].2, "{r:?}");
        h.beat(StageId::Detect);
        assert!(h.all_healthy());
    }
}
