//! Shared by the safe-state and chaos tests: latency figures. (The controller emulator and the
//! bin directory with fake stages are in the fixture crate, tests/fixture.)

#![allow(dead_code)]

use std::time::Duration;

/// p50, p99, max in milliseconds.
pub fn percentiles_ms(samples: &[Duration]) -> (f64, f64, f64) {
    if samples.is_empty() {
        return (f64::NAN, f64::NAN, f64::NAN);
    }
    let mut v: Vec<f64> = samples.iter().map(|d| d.as_secs_f64() * 1e3).collect();
    v.sort_by(f64::total_cmp);
    let at = |q: f64| v[((q * (v.len() - 1) as f64).round() as usize).min(v.len() - 1)];
    (at(0.5), at(0.99), v[v.len() - 1])
}
