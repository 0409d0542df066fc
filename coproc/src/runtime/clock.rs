//! The co-processor clock: `CLOCK_MONOTONIC` in microseconds.
//!
//! Every `Clock::Coproc` stamp is on this clock. It is system-wide, so all processes of the service
//! (and a restarted gateway) agree on it, and it never jumps when NTP adjusts the wall clock.

/// Now on the co-processor clock, µs: the one definition in [`phil_wire::clock`], which the
/// robot side reads too.
pub use phil_wire::clock::monotonic_us;
