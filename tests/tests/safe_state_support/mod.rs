//! Shared by the safe-state and chaos tests: latency figures. (The controller emulator and the
//! bin directory with fake stages are in the fixture crate, tests/fixture.)

#![allow(dead_code)]

use std::time::Duration;

/// p50, p99, max in milliseconds (nearest rank, `pepper_shared_types::stats`); NaN without samples.
pub fn percentiles_ms(samples: &[Duration]) -> (f64, f64, f64) {
    pepper_shared_types::stats::p50_p99_max_ms(samples).unwrap_or((f64::NAN, f64::NAN, f64::NAN))
}
