//! The wall clock every part stamps messages with: ns since the Unix epoch, the unit of every
//! `*_ns` field of the contract. (Timeouts and deadlines use monotonic clocks instead, where
//! they are kept.)

use std::time::{SystemTime, UNIX_EPOCH};

/// Nanoseconds since the Unix epoch, now (0 if the clock is before 1970, `u64::MAX` after
/// the year 2554).
pub fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_clock_reads_after_2025() {
        // 2025-01-01 in ns since the epoch.
        assert!(super::now_ns() > 1_735_689_600_000_000_000);
    }
}
