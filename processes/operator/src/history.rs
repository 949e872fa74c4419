//! The last minutes of each stage's rate and p99 latency, for the page's sparklines.
//!
//! Statistics arrive once a second per stage; one sample is kept every
//! [`HISTORY_PERIOD`] (the newest of that interval), [`HISTORY_SAMPLES`] of them, so the page
//! shows the last five minutes without the JSON growing with the run.

use serde_json::{json, Value};
use std::collections::{BTreeMap, VecDeque};
use std::time::Duration;

/// One kept sample per this interval.
pub const HISTORY_PERIOD: Duration = Duration::from_secs(2);
/// Samples kept per stage: five minutes.
pub const HISTORY_SAMPLES: usize = 150;

/// One stage's series.
#[derive(Debug, Default, Clone)]
struct Series {
    /// (seconds since the page started, rate in Hz, p99 latency in microseconds).
    samples: VecDeque<(f64, f64, f64)>,
}

/// Every stage's series.
#[derive(Debug, Default, Clone)]
pub struct History {
    stages: BTreeMap<String, Series>,
}

impl History {
    /// Records a statistics sample of `stage` at `t_s`; a sample within [`HISTORY_PERIOD`] of
    /// the previous kept one replaces it (the newest of an interval wins).
    pub fn record(&mut self, stage: &str, t_s: f64, rate_hz: f64, p99_us: f64) {
        let s = self.stages.entry(stage.to_string()).or_default();
        let clean = |v: f64| if v.is_finite() { v.max(0.0) } else { 0.0 };
        let sample = (t_s, clean(rate_hz), clean(p99_us));
        let period = HISTORY_PERIOD.as_secs_f64();
        let bucket = |t: f64| (t / period).floor() as i64;
        match s.samples.back_mut() {
            Some(last) if bucket(last.0) == bucket(t_s) => *last = sample,
            _ => s.samples.push_back(sample),
        }
        while s.samples.len() > HISTORY_SAMPLES {
            s.samples.pop_front();
        }
    }

    /// `{stage: {"t_s": [..], "rate_hz": [..], "p99_us": [..]}}`, oldest first.
    pub fn json(&self) -> Value {
        let mut m = serde_json::Map::new();
        for (name, s) in &self.stages {
            let col = |f: fn(&(f64, f64, f64)) -> f64| s.samples.iter().map(f).collect::<Vec<f64>>();
            m.insert(
                name.clone(),
                json!({
                    "t_s": col(|x| (x.0 * 10.0).round() / 10.0),
                    "rate_hz": col(|x| (x.1 * 10.0).round() / 10.0),
                    "p99_us": col(|x| x.2.round()),
                }),
            );
        }
        Value::Object(m)
    }

    pub fn len(&self, stage: &str) -> usize {
        self.stages.get(stage).map(|s| s.samples.len()).unwrap_or(0)
    }

    pub fn is_empty(&self) -> bool {
        self.stages.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_sample_per_period_newest_wins_and_the_window_slides() {
        let mut h = History::default();
        for i in 0..10 {
            // Once a second: every second sample starts a new interval.
            h.record("capture", i as f64, 30.0 + i as f64, 100.0);
        }
        let v = h.json();
        let t: Vec<f64> = v["capture"]["t_s"]
            .as_array()
            .expect("t")
            .iter()
            .filter_map(|x| x.as_f64())
            .collect();
        assert_eq!(
            t,
            vec![1.0, 3.0, 5.0, 7.0, 9.0],
            "the newest of each 2 s interval"
        );
        assert_eq!(
            v["capture"]["rate_hz"]
                .as_array()
                .and_then(|a| a.last())
                .and_then(|x| x.as_f64()),
            Some(39.0)
        );
        for i in 0..1000 {
            h.record("capture", 10.0 + 2.0 * i as f64, f64::NAN, -5.0);
        }
        assert_eq!(h.len("capture"), HISTORY_SAMPLES);
        assert_eq!(
            h.json()["capture"]["rate_hz"][0],
            json!(0.0),
            "non-finite and negative become 0"
        );
        assert_eq!(h.len("tracking"), 0);
    }
}
