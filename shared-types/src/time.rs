//! The one clock every stage stamps messages with: CLOCK_MONOTONIC in nanoseconds, which is
//! shared by all processes on the machine and never jumps with NTP.

use nix::time::{clock_gettime, ClockId};

/// Nanoseconds on CLOCK_MONOTONIC.
pub fn monotonic_ns() -> u64 {
    // CLOCK_MONOTONIC cannot fail on Linux; a zero would only make latencies look large.
    match clock_gettime(ClockId::CLOCK_MONOTONIC) {
        Ok(ts) => (ts.tv_sec() as u64) * 1_000_000_000 + ts.tv_nsec() as u64,
        Err(_) => 0,
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn monotonic_clock_does_not_go_backwards() {
        let a = super::monotonic_ns();
        let b = super::monotonic_ns();
        assert!(a > 0);
        assert!(b >= a);
    }
}
