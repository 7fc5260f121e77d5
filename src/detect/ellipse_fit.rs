//! Halíř–Flusser.
