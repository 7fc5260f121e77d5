//! butterworth
