//! The wall clock every part stamps messages with: ns since the Unix epoch, the unit of every
//! `*_ns` field of the contract; and the process's monotonic clock, for timeouts and
//! deadlines.

use std::sync::OnceLock;
use std::time::{Instant, SystemTime, UNIX_EPOCH};

/// Nanoseconds since the Unix epoch, now (0 if the clock is before 1970, `u64::MAX` after
/// the year 2554).
pub fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

/// Nanoseconds on the monotonic clock since this process first asked: the time of watchdogs
/// and deadlines, which a step of the system clock cannot stretch. Every caller in a process
/// shares the one origin, so stamps taken on any thread compare.
pub fn monotonic_ns() -> u64 {
    static ORIGIN: OnceLock<Instant> = OnceLock::new();
    let origin = *ORIGIN.get_or_init(Instant::now);
    u64::try_from(origin.elapsed().as_nanos()).unwrap_or(u64::MAX)
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_clock_reads_after_2025() {
        // 2025-01-01 in ns since the epoch.
        assert!(super::now_ns() > 1_735_689_600_000_000_000);
    }

    #[test]
    fn the_monotonic_clock_never_goes_back_across_threads() {
        let before = super::monotonic_ns();
        let other = std::thread::spawn(super::monotonic_ns)
            .join()
            .expect("thread");
        assert!(other >= before);
        assert!(super::monotonic_ns() >= other);
    }
}
