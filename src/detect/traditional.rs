//! Traditional detector.
