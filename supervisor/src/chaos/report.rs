//! The figures of a chaos run: times to restart and to arm stop, the harvest-log audit
//! (duplicate picks, lost records), as JSON and as the text `pepper chaos` prints.

use super::{Blow, Round};
use crate::safety::StopPath;
use pepper_config::Config;
use pepper_planning::freeze::distance_mm;
use pepper_shared_types::stats::p50_p99_max_ms;
use pepper_shared_types::StageId;
use std::collections::{BTreeMap, HashMap};
use std::time::Duration;

/// The figures.
#[derive(Debug, Clone, Default)]
pub struct ChaosReport {
    pub seed: u64,
    pub rounds: Vec<Round>,
    pub restarts: u32,
    pub safe_stops: u32,
    /// Attempts on a fruit that an earlier attempt of the same run had already harvested.
    pub duplicate_picks: Option<u64>,
    /// Committed attempt records that later vanished or changed, plus attempts left open.
    pub lost_records: Option<u64>,
    pub log_integrity: Option<String>,
    pub attempts_seen: u64,
    pub stages: Vec<String>,
    /// Planning ended the field after the blows (`None`: not waited for, or no planning).
    pub harvest_completed: Option<bool>,
}

/// Committed harvest-log records seen so far: (attempt id) -> (outcome, request id).
#[derive(Default)]
pub(super) struct LogSnapshot {
    committed: BTreeMap<i64, (String, u64)>,
    lost: u64,
    available: bool,
}

impl LogSnapshot {
    fn read(config: &Config) -> Option<Vec<pepper_planning::harvest_log::AttemptRecord>> {
        let log = pepper_planning::harvest_log::HarvestLog::open_read_only(&config.planning.harvest_log_path)
            .ok()?;
        let mut all = Vec::new();
        for r in log.runs().ok()? {
            all.extend(log.attempts(r.run_id).ok()?);
        }
        Some(all)
    }

    pub(super) fn update(&mut self, config: &Config) {
        if !config.supervisor.stages.iter().any(|s| s == "planning") {
            return;
        }
        let Some(attempts) = Self::read(config) else {
            return;
        };
        self.available = true;
        let now: HashMap<i64, (Option<String>, u64)> = attempts
            .iter()
            .map(|a| (a.attempt_id, (a.outcome.clone(), a.request_id)))
            .collect();
        for (id, (outcome, request)) in &self.committed {
            match now.get(id) {
                Some((Some(o), r)) if o == outcome && r == request => {}
                // `unknown` is replaced once hwio's journal has the end (docs/planning.md).
                Some((Some(_), r)) if outcome == "unknown" && r == request => {}
                _ => {
                    log::error!("harvest log: committed attempt {id} ({outcome}) vanished or changed");
                    self.lost += 1;
                }
            }
        }
        self.committed.retain(|id, _| now.contains_key(id));
        for a in attempts {
            if let Some(o) = a.outcome {
                let e = self
                    .committed
                    .entry(a.attempt_id)
                    .or_insert((o.clone(), a.request_id));
                if e.0 == "unknown" {
                    e.0 = o;
                }
            }
        }
    }

    pub(super) fn finish(&self, config: &Config, report: &mut ChaosReport) {
        if !self.available {
            return;
        }
        let Some(attempts) = Self::read(config) else {
            return;
        };
        let integrity =
            pepper_planning::harvest_log::HarvestLog::open_read_only(&config.planning.harvest_log_path)
                .and_then(|l| l.integrity_check())
                .unwrap_or_else(|e| e.to_string());
        // The same fruit: a target within the freeze radius of an earlier successful one.
        let radius = config.planning.freeze_radius_mm;
        let mut duplicates = 0u64;
        let mut open = 0u64;
        for (i, a) in attempts.iter().enumerate() {
            if a.outcome.is_none() {
                open += 1;
            }
            let again = attempts[..i].iter().any(|b| {
                b.run_id == a.run_id
                    && b.outcome.as_deref() == Some("success")
                    && distance_mm(&b.target_base_mm, &a.target_base_mm) < radius
            });
            if again {
                duplicates += 1;
            }
        }
        report.attempts_seen = attempts.len() as u64;
        report.duplicate_picks = Some(duplicates);
        report.lost_records = Some(self.lost + open);
        report.log_integrity = Some(integrity);
    }
}

impl ChaosReport {
    pub fn restart_times(&self) -> Vec<Duration> {
        self.rounds.iter().filter_map(|r| r.restart).collect()
    }
    /// Kill to arm stop, without the rounds that killed the simulated world: its controller
    /// went with it, there is no arm left to stop.
    pub fn stop_times(&self) -> Vec<Duration> {
        self.rounds
            .iter()
            .filter(|r| r.stage != StageId::Sim)
            .filter_map(|r| r.arm_stop)
            .filter(|(_, p)| *p != StopPath::NoArm)
            .map(|(d, _)| d)
            .collect()
    }
    pub fn not_recovered(&self) -> usize {
        self.rounds.iter().filter(|r| r.restart.is_none()).count()
    }

    pub fn json(&self) -> serde_json::Value {
        let pct = |v: Option<(f64, f64, f64)>| match v {
            Some((p50, p99, max)) => serde_json::json!({"p50_ms": p50, "p99_ms": p99, "max_ms": max}),
            None => serde_json::Value::Null,
        };
        let rounds: Vec<_> = self
            .rounds
            .iter()
            .map(|r| {
                serde_json::json!({
                    "stage": r.stage.name(),
                    "signal": match r.blow { Blow::Kill => "SIGKILL", Blow::Stop => "SIGSTOP" },
                    "mid_pick": r.mid_pick,
                    "restart_ms": r.restart.map(|d| d.as_secs_f64() * 1e3),
                    "stop_issued": r.stop_issued,
                    "arm_stop_ms": r.arm_stop.map(|(d, _)| d.as_secs_f64() * 1e3),
                    "arm_stop_path": r.arm_stop.map(|(_, p)| format!("{p:?}")),
                })
            })
            .collect();
        serde_json::json!({
            "seed": self.seed,
            "stages": self.stages,
            "kills": self.rounds.iter().filter(|r| r.blow == Blow::Kill).count(),
            "sigstops": self.rounds.iter().filter(|r| r.blow == Blow::Stop).count(),
            "mid_pick": self.rounds.iter().filter(|r| r.mid_pick).count(),
            "restarts": self.restarts,
            "not_recovered": self.not_recovered(),
            "safe_stops": self.safe_stops,
            "time_to_restart": pct(p50_p99_max_ms(&self.restart_times())),
            "time_to_arm_stop": pct(p50_p99_max_ms(&self.stop_times())),
            "duplicate_picks": self.duplicate_picks,
            "lost_records": self.lost_records,
            "harvest_log_integrity": self.log_integrity,
            "attempts_seen": self.attempts_seen,
            "harvest_completed": self.harvest_completed,
            "rounds": rounds,
        })
    }

    pub fn print(&self) {
        let kills = self.rounds.iter().filter(|r| r.blow == Blow::Kill).count();
        let stops = self.rounds.len() - kills;
        let sim = self.rounds.iter().filter(|r| r.stage == StageId::Sim).count();
        let mid = self.rounds.iter().filter(|r| r.mid_pick).count();
        println!("chaos seed {}  stages {}", self.seed, self.stages.join(","));
        println!(
            "kills {kills} (SIGSTOP {stops}, sim world {sim}, during a pick {mid})  restarts {}  not recovered {}",
            self.restarts,
            self.not_recovered()
        );
        let fmt = |v: Option<(f64, f64, f64)>, n: usize| match v {
            Some((p50, p99, max)) => format!("p50 {p50:.1} ms  p99 {p99:.1} ms  max {max:.1} ms  (n {n})"),
            None => "n/a".into(),
        };
        let rt = self.restart_times();
        let st = self.stop_times();
        println!("time to restart   {}", fmt(p50_p99_max_ms(&rt), rt.len()));
        println!(
            "time to arm stop  {}  safe stops {}",
            fmt(p50_p99_max_ms(&st), st.len()),
            self.safe_stops
        );
        let opt = |v: Option<u64>| {
            v.map(|n| n.to_string())
                .unwrap_or_else(|| "n/a (no planning)".into())
        };
        println!(
            "duplicate picks {}  lost records {}  harvest log {}  attempts {}",
            opt(self.duplicate_picks),
            opt(self.lost_records),
            self.log_integrity.as_deref().unwrap_or("n/a"),
            self.attempts_seen
        );
        match self.harvest_completed {
            Some(true) => println!("harvest completed after the blows"),
            Some(false) => println!("harvest NOT completed within the finish timeout"),
            None => {}
        }
    }
}
