use crate::Validator;
use serde::{Deserialize, Serialize};

/// Stage names `pepper run` may start.
pub const KNOWN_STAGES: [&str; 8] = [
    "sim",
    "capture",
    "inference",
    "tracking",
    "planning",
    "hwio",
    "probe",
    "operator",
];

/// Restart policy and liveness of the supervised stages.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SupervisorConfig {
    /// The stages of the process graph, in start order.
    pub stages: Vec<String>,
    /// Every stage beats at this period (but those of `motion_stages`).
    pub heartbeat_period_ms: u64,
    /// A stage that has not beaten for this long is killed and restarted.
    pub heartbeat_deadline_ms: u64,
    /// The stages that command the arm (hwio drives it, planning tells it where): they beat at
    /// `motion_heartbeat_period_ms` and count as hung after `motion_heartbeat_deadline_ms`, so
    /// that a hang of theirs stops the arm within 100 ms (docs/deploy.md, "Hangs").
    pub motion_stages: Vec<String>,
    pub motion_heartbeat_period_ms: u64,
    /// The silence after which a motion stage is hung: killed, and the arm stopped.
    pub motion_heartbeat_deadline_ms: u64,
    /// A motion stage silent past its deadline while the kernel shows it waiting for a CPU or
    /// the disk (a loaded machine, not a hang) gets up to this much longer; a stopped (SIGSTOP),
    /// asleep (a deadlock) or spinning one gets none. 0: none ever.
    pub motion_starved_grace_ms: u64,
    /// A started stage must beat within this time.
    pub startup_timeout_ms: u64,
    pub restart_backoff_initial_ms: u64,
    pub restart_backoff_max_ms: u64,
    /// More than this many restarts of one stage within the window escalates (safe stop, end run).
    pub max_restarts: u32,
    pub restart_window_s: u64,
    /// SIGTERM to SIGKILL grace at shutdown.
    pub stop_grace_ms: u64,
    /// After a safe stop, every stage must stay healthy this long before the run resumes.
    pub resume_settle_ms: u64,
}

impl Default for SupervisorConfig {
    fn default() -> Self {
        Self {
            stages: vec!["capture".into(), "probe".into()],
            heartbeat_period_ms: 100,
            heartbeat_deadline_ms: 1000,
            motion_stages: vec!["hwio".into(), "planning".into()],
            // 5 periods: a stage a loaded machine delays by up to 40 ms still counts as alive,
            // and SIGSTOP -> StopMotion stays under 100 ms (docs/results.md).
            motion_heartbeat_period_ms: 10,
            motion_heartbeat_deadline_ms: 50,
            motion_starved_grace_ms: 100,
            startup_timeout_ms: 15_000,
            restart_backoff_initial_ms: 100,
            restart_backoff_max_ms: 5_000,
            max_restarts: 10,
            restart_window_s: 60,
            stop_grace_ms: 3_000,
            resume_settle_ms: 500,
        }
    }
}

impl SupervisorConfig {
    /// Whether `stage` beats at the motion stages' period and deadline.
    pub fn is_motion_stage(&self, stage: &str) -> bool {
        self.motion_stages.iter().any(|s| s == stage)
    }

    /// The heartbeat period of `stage` (a stage name as in `stages`), in ms.
    pub fn heartbeat_period_ms_of(&self, stage: &str) -> u64 {
        if self.is_motion_stage(stage) {
            self.motion_heartbeat_period_ms
        } else {
            self.heartbeat_period_ms
        }
    }

    /// How long `stage` may stay silent before it counts as hung, in ms.
    pub fn heartbeat_deadline_ms_of(&self, stage: &str) -> u64 {
        if self.is_motion_stage(stage) {
            self.motion_heartbeat_deadline_ms
        } else {
            self.heartbeat_deadline_ms
        }
    }

    pub(crate) fn validate(&self, v: &mut Validator) {
        if self.stages.is_empty() {
            v.fail("supervisor.stages", "must name at least one stage");
        }
        for s in &self.stages {
            v.one_of("supervisor.stages", s, &KNOWN_STAGES);
        }
        let mut sorted = self.stages.clone();
        sorted.sort();
        sorted.dedup();
        if sorted.len() != self.stages.len() {
            v.fail("supervisor.stages", "must not name a stage twice");
        }
        v.range_u64(
            "supervisor.heartbeat_period_ms",
            self.heartbeat_period_ms,
            10,
            10_000,
        );
        v.range_u64(
            "supervisor.heartbeat_deadline_ms",
            self.heartbeat_deadline_ms,
            20,
            60_000,
        );
        if self.heartbeat_deadline_ms < 2 * self.heartbeat_period_ms {
            v.fail(
                "supervisor.heartbeat_deadline_ms",
                "must be at least twice supervisor.heartbeat_period_ms",
            );
        }
        for s in &self.motion_stages {
            v.one_of("supervisor.motion_stages", s, &["hwio", "planning"]);
        }
        v.range_u64(
            "supervisor.motion_heartbeat_period_ms",
            self.motion_heartbeat_period_ms,
            5,
            10_000,
        );
        v.range_u64(
            "supervisor.motion_heartbeat_deadline_ms",
            self.motion_heartbeat_deadline_ms,
            20,
            60_000,
        );
        v.range_u64(
            "supervisor.motion_starved_grace_ms",
            self.motion_starved_grace_ms,
            0,
            60_000,
        );
        if self.motion_heartbeat_deadline_ms < 2 * self.motion_heartbeat_period_ms {
            v.fail(
                "supervisor.motion_heartbeat_deadline_ms",
                "must be at least twice supervisor.motion_heartbeat_period_ms",
            );
        }
        v.range_u64(
            "supervisor.startup_timeout_ms",
            self.startup_timeout_ms,
            100,
            600_000,
        );
        v.range_u64(
            "supervisor.restart_backoff_initial_ms",
            self.restart_backoff_initial_ms,
            1,
            60_000,
        );
        v.range_u64(
            "supervisor.restart_backoff_max_ms",
            self.restart_backoff_max_ms,
            1,
            600_000,
        );
        v.range_u32("supervisor.max_restarts", self.max_restarts, 0, 10_000);
        v.range_u64("supervisor.restart_window_s", self.restart_window_s, 1, 86_400);
        v.range_u64("supervisor.stop_grace_ms", self.stop_grace_ms, 10, 60_000);
        v.range_u64("supervisor.resume_settle_ms", self.resume_settle_ms, 0, 600_000);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn motion_stages_get_their_own_period_and_deadline() {
        let c = SupervisorConfig::default();
        for s in ["hwio", "planning"] {
            assert_eq!(c.heartbeat_period_ms_of(s), 10, "{s}");
            assert_eq!(c.heartbeat_deadline_ms_of(s), 50, "{s}");
        }
        for s in ["sim", "capture", "probe", "operator"] {
            assert_eq!(c.heartbeat_period_ms_of(s), 100, "{s}");
            assert_eq!(c.heartbeat_deadline_ms_of(s), 1000, "{s}");
        }
        let loose = SupervisorConfig {
            motion_stages: vec!["hwio".into()],
            ..Default::default()
        };
        assert_eq!(loose.heartbeat_deadline_ms_of("planning"), 1000);
    }

    #[test]
    fn motion_keys_are_checked() {
        let bad = |c: SupervisorConfig| {
            let mut v = Validator::default();
            c.validate(&mut v);
            v.finish().err().unwrap_or_default()
        };
        let errs = bad(SupervisorConfig {
            motion_stages: vec!["capture".into()],
            motion_heartbeat_period_ms: 40,
            motion_heartbeat_deadline_ms: 50,
            ..Default::default()
        });
        let keys: Vec<&str> = errs.iter().map(|e| e.key.as_str()).collect();
        assert_eq!(
            keys,
            [
                "supervisor.motion_stages",
                "supervisor.motion_heartbeat_deadline_ms"
            ],
            "{errs:?}"
        );
        assert!(bad(SupervisorConfig::default()).is_empty());
    }
}
