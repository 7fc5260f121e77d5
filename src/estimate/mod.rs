//! Estimation (§III-F).
