//! Control (§III-E).
