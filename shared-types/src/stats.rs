//! The one percentile definition of every report (chaos, eval harvest, the safe-state and
//! hwio figures, the benches): nearest rank.
//!
//! The p-th percentile of n samples is the ceil(p/100 * n)-th smallest (1-based; p = 0 gives the
//! smallest). It is always one of the samples, it is what hdrhistogram's `value_at_quantile`
//! (the stages' own p50/p99 in `StageStats`) reports, and what most readers expect "p99 of 100
//! samples" to be: the 99th smallest. No interpolation between samples.

use std::time::Duration;

/// Nearest-rank percentile of `sorted` (ascending), `p` in percent (clamped to 0..=100);
/// `None` without samples.
pub fn percentile_sorted(sorted: &[f64], p: f64) -> Option<f64> {
    let n = sorted.len();
    if n == 0 {
        return None;
    }
    // p * n / 100 rather than p / 100 * n: exact for whole percents and counts.
    let rank = (p.clamp(0.0, 100.0) * n as f64 / 100.0).ceil();
    let rank = if rank.is_finite() { rank as usize } else { n };
    sorted.get(rank.clamp(1, n) - 1).copied()
}

/// Nearest-rank percentile of unsorted values, `p` in percent; `None` without samples.
pub fn percentile(values: &[f64], p: f64) -> Option<f64> {
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    percentile_sorted(&sorted, p)
}

/// p50, p99 and max of durations, in milliseconds (`None` without samples).
pub fn p50_p99_max_ms(samples: &[Duration]) -> Option<(f64, f64, f64)> {
    let mut ms: Vec<f64> = samples.iter().map(|d| d.as_secs_f64() * 1e3).collect();
    ms.sort_by(f64::total_cmp);
    Some((
        percentile_sorted(&ms, 50.0)?,
        percentile_sorted(&ms, 99.0)?,
        *ms.last()?,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank_by_hand() {
        // n = 5: rank ceil(p * 5 / 100).
        let v = [50.0, 15.0, 40.0, 20.0, 35.0];
        for (p, want) in [
            (0.0, 15.0),
            (5.0, 15.0),
            (20.0, 15.0),
            (30.0, 20.0),
            (40.0, 20.0),
            (50.0, 35.0),
            (80.0, 40.0),
            (81.0, 50.0),
            (100.0, 50.0),
        ] {
            assert_eq!(percentile(&v, p), Some(want), "p{p}");
        }
        // n = 10, an even count: p50 is the 5th smallest (the lower middle), not a mean.
        let v = [3.0, 6.0, 7.0, 8.0, 8.0, 10.0, 13.0, 15.0, 16.0, 20.0];
        assert_eq!(percentile(&v, 25.0), Some(7.0));
        assert_eq!(percentile(&v, 50.0), Some(8.0));
        assert_eq!(percentile(&v, 75.0), Some(15.0));
        assert_eq!(percentile(&v, 95.0), Some(20.0));
    }

    #[test]
    fn p99_of_one_to_hundred_is_ninety_nine() {
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(percentile_sorted(&v, 50.0), Some(50.0));
        assert_eq!(percentile_sorted(&v, 95.0), Some(95.0));
        assert_eq!(percentile_sorted(&v, 99.0), Some(99.0));
        assert_eq!(percentile_sorted(&v, 99.5), Some(100.0));
        // 60 samples: rank ceil(59.4) = 60, the largest.
        assert_eq!(percentile_sorted(&v[..60], 99.0), Some(60.0));
    }

    #[test]
    fn edges() {
        assert_eq!(percentile(&[], 50.0), None);
        assert_eq!(percentile(&[4.0], 0.0), Some(4.0));
        assert_eq!(percentile(&[4.0], 99.0), Some(4.0));
        // Out-of-range p is clamped, a NaN p gives the largest rather than a panic.
        assert_eq!(percentile(&[1.0, 2.0], -5.0), Some(1.0));
        assert_eq!(percentile(&[1.0, 2.0], 250.0), Some(2.0));
        assert_eq!(percentile(&[1.0, 2.0], f64::NAN), Some(2.0));
    }

    #[test]
    fn durations_in_milliseconds() {
        let v: Vec<Duration> = (1..=100).rev().map(Duration::from_millis).collect();
        assert_eq!(p50_p99_max_ms(&v), Some((50.0, 99.0, 100.0)));
        let two = [Duration::from_millis(30), Duration::from_millis(10)];
        assert_eq!(p50_p99_max_ms(&two), Some((10.0, 30.0, 30.0)));
        assert_eq!(p50_p99_max_ms(&[]), None);
    }
}
