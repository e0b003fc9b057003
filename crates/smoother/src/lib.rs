//! Square-root sliding-window smoother (seed 001).
