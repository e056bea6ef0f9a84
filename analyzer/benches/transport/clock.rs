//! The clock both benchmark processes read: `CLOCK_MONOTONIC`.
//!
//! `std::time::Instant` is `CLOCK_MONOTONIC` on Linux but opaque, so it cannot
//! be carried from one process to another. The benchmark reads the same
//! clock through `clock_gettime(CLOCK_MONOTONIC)` (iceoryx2's POSIX layer):
//! a timestamp taken in the sender and one taken in the receiver are on one
//! time line with nanosecond resolution, unaffected by wall-clock steps.

use iceoryx2_bb_posix::clock::{ClockType, Time};

/// Seconds of `CLOCK_MONOTONIC` (time since boot, nanosecond resolution;
/// an `f64` keeps sub-nanosecond resolution for uptimes below 10⁶ s).
pub fn now_s() -> f64 {
    Time::now_with_clock(ClockType::Monotonic)
        .map(|t| t.as_duration().as_secs_f64())
        .unwrap_or(f64::NAN)
}
