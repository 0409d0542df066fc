//! The co-processor clock: `CLOCK_MONOTONIC` in microseconds.
//!
//! Every `Clock::Coproc` stamp is on this clock. It is system-wide, so all processes of the service
//! (and a restarted gateway) agree on it, and it never jumps when NTP adjusts the wall clock.

/// Now on the co-processor clock, µs.
pub fn monotonic_us() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    if rc != 0 {
        return 0;
    }
    (ts.tv_sec as u64)
        .saturating_mul(1_000_000)
        .saturating_add(ts.tv_nsec as u64 / 1000)
}

#[cfg(test)]
mod tests {
    #[test]
    fn monotonic_and_plausible() {
        let a = super::monotonic_us();
        std::thread::sleep(std::time::Duration::from_millis(2));
        let b = super::monotonic_us();
        assert!(b >= a + 2000, "{a} {b}");
    }
}
