//! The clock every phil timestamp is on: `CLOCK_MONOTONIC`, in µs (feature `std`).
//!
//! The robot program stamps its samples with it (`Clock::Robot`), and every process of the
//! co-processor service stamps with it (`Clock::Coproc`): one definition, so both sides read the
//! same clock the same way. It is system-wide (all processes of a machine, and a restarted one,
//! agree on it), never steps when NTP adjusts the wall clock, and is read through the vDSO, so
//! normally without a syscall.

/// Now on this machine's monotonic clock (`CLOCK_MONOTONIC`), µs: the clock every phil
/// timestamp is on.
#[cfg(unix)]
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
        .saturating_add(ts.tv_nsec as u64 / 1_000)
}

/// Now on a monotonic clock, µs (non-Unix fallback: µs since the first call, still monotonic).
#[cfg(not(unix))]
pub fn monotonic_us() -> u64 {
    use std::sync::OnceLock;
    use std::time::Instant;
    static EPOCH: OnceLock<Instant> = OnceLock::new();
    EPOCH.get_or_init(Instant::now).elapsed().as_micros() as u64
}

#[cfg(test)]
mod tests {
    #[test]
    fn monotonic_and_plausible() {
        let a = super::monotonic_us();
        std::thread::sleep(std::time::Duration::from_millis(2));
        let b = super::monotonic_us();
        assert!(b >= a + 2_000 && b < a + 1_000_000, "{a} {b}");
    }
}
