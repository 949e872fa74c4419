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
    /// Every stage beats at this period.
    pub heartbeat_period_ms: u64,
    /// A stage that has not beaten for this long is killed and restarted.
    pub heartbeat_deadline_ms: u64,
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
