//! The harvest log: one SQLite file that records every run, every pick attempt and every frozen
//! target, durably, so that the ID freeze survives a restart of planning.
//!
//! - WAL journal with `synchronous = FULL`: a commit returns only after the WAL is on disk, so
//!   an outcome survives a power cut too, not only a crash of the process (with NORMAL, the
//!   last commits before a power cut may roll back, and a lost "failed" would be attempted
//!   again). The cost, one fsync per pick (about one every 10 s), does not matter.
//! - Each pick is written twice: when it is requested (outcome NULL) and when it ends. A
//!   request without an outcome after a restart was interrupted by the restart and is closed
//!   as aborted.
//! - The schema is versioned with `PRAGMA user_version`; each migration runs in its own
//!   transaction together with the version bump, so a crash mid-migration leaves the old
//!   version.
//! - The file is created owner-only (0600); SQLite gives the `-wal` and `-shm` files the same
//!   mode.

mod query;
mod record;
mod schema;

pub use schema::SCHEMA_VERSION;

use crate::freeze::{FreezeReason, FrozenTarget};
use crate::planner::{PickOrder, PickPlan, PlannerMemory, Settlement};
use pepper_shared_types::{PickOutcome, PICK_PHASES_TIMED};
use rusqlite::{params, Connection, OpenFlags, OptionalExtension};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

/// Column names of the phase durations, indexed like `PickResult::phase_duration_ns`.
pub const PHASE_COLUMNS: [&str; PICK_PHASES_TIMED] = [
    "move_to_approach_ms",
    "opening_ms",
    "advance_ms",
    "cut_and_grip_ms",
    "retreat_ms",
    "move_to_unload_ms",
    "release_ms",
    "return_home_ms",
];

/// Why the harvest log cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum LogError {
    #[error("{}: {source}", path.display())]
    Sqlite {
        path: PathBuf,
        #[source]
        source: rusqlite::Error,
    },
    #[error("{}: {what}: {source}", path.display())]
    Io {
        path: PathBuf,
        what: &'static str,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: no such harvest log", path.display())]
    Missing { path: PathBuf },
    #[error("{}: schema version {found} is newer than this build's {SCHEMA_VERSION}; use a newer pepper", path.display())]
    NewerSchema { path: PathBuf, found: i64 },
    #[error("{}: schema version {found} is older than {SCHEMA_VERSION}; start planning once to migrate it", path.display())]
    OlderSchema { path: PathBuf, found: i64 },
    #[error("{}: run {run_id} does not exist", path.display())]
    NoSuchRun { path: PathBuf, run_id: i64 },
    #[error("{}: the log holds no runs", path.display())]
    NoRuns { path: PathBuf },
    #[error("{}: attempt with request id {} was never recorded", path.display(), pepper_shared_types::PickId(*request_id))]
    UnknownAttempt { path: PathBuf, request_id: u64 },
    #[error("{}: {column} holds an unknown value {value:?}", path.display())]
    BadValue {
        path: PathBuf,
        column: &'static str,
        value: String,
    },
}

/// Whether planning continues the latest run or starts a new one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunMode {
    /// Continue the latest run (a restart of planning); a new one if there is none.
    ResumeLatest,
    /// Start a new run; the latest one, if still open, is ended as superseded.
    New,
}

/// One run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunInfo {
    pub run_id: i64,
    pub started_unix_ms: i64,
    pub ended_unix_ms: Option<i64>,
    pub end_reason: Option<String>,
    pub pick_order: String,
    pub planning_starts: i64,
    pub config_snapshot: String,
}

/// One pick attempt.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AttemptRecord {
    pub attempt_id: i64,
    pub run_id: i64,
    pub request_id: u64,
    pub track_id: u64,
    pub order_index: u32,
    pub target_base_mm: [f64; 3],
    pub camera_point_mm: [f64; 3],
    pub candidate_count: u32,
    pub earlier_interruptions: u32,
    pub requested_unix_ms: i64,
    pub finished_unix_ms: Option<i64>,
    /// None while the pick is in progress.
    pub outcome: Option<String>,
    pub reason: Option<String>,
    /// Per phase, named like [`PHASE_COLUMNS`]; None while in progress.
    pub phase_ms: [Option<f64>; PICK_PHASES_TIMED],
}

/// One frozen target.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FrozenRecord {
    pub frozen_id: i64,
    pub run_id: i64,
    pub track_id: u64,
    pub position_base_mm: [f64; 3],
    pub reason: String,
    pub attempt_id: Option<i64>,
    pub frozen_unix_ms: i64,
}

/// What planning gets when it starts.
#[derive(Debug, Clone)]
pub struct Session {
    pub run_id: i64,
    pub resumed: bool,
    /// For the high 32 bits of request ids; unique across the whole log.
    pub epoch: u32,
    pub memory: PlannerMemory,
    /// Attempts without a known outcome (in flight when the previous planning process died,
    /// or `unknown`): settled from hwio's pick journal before anything else.
    pub unsettled: Vec<AttemptRecord>,
}

pub fn outcome_name(o: PickOutcome) -> &'static str {
    match o {
        PickOutcome::Success => "success",
        PickOutcome::Failed => "failed",
        PickOutcome::Aborted => "aborted",
        PickOutcome::Refused => "refused",
        PickOutcome::Unknown => "unknown",
    }
}

fn unix_ms() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as i64)
}

/// SQLite integers are signed 64-bit; ids are stored as their bit pattern.
fn id_to_sql(id: u64) -> i64 {
    id as i64
}

fn id_from_sql(v: i64) -> u64 {
    v as u64
}

/// Wraps SQLite errors with the file they came from. A free function, so that a method holding
/// `self.conn` mutably (a transaction) can still borrow `self.path` for it.
fn sql_error(path: &Path) -> impl Fn(rusqlite::Error) -> LogError + Copy + '_ {
    |source| LogError::Sqlite {
        path: path.to_path_buf(),
        source,
    }
}

/// The harvest log.
pub struct HarvestLog {
    conn: Connection,
    path: PathBuf,
}

impl std::fmt::Debug for HarvestLog {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("HarvestLog").field("path", &self.path).finish()
    }
}

impl HarvestLog {
    fn sql(&self) -> impl Fn(rusqlite::Error) -> LogError + Copy + '_ {
        sql_error(&self.path)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }
}

#[cfg(test)]
mod test_plans {
    use super::*;
    use pepper_shared_types::{PickRequest, FORMAT_VERSION};

    pub(super) fn plan(request_id: u64, track_id: u64, target: [f64; 3], order_index: u32) -> PickPlan {
        PickPlan {
            request: PickRequest {
                format_version: FORMAT_VERSION,
                _pad: 0,
                request_id,
                track_id,
                target_base_mm: target,
                requested_time_ns: 5,
            },
            order_index,
            camera_point_mm: [1.0, 2.0, 300.0 + order_index as f64],
            candidate_count: 3,
            earlier_interruptions: 0,
        }
    }

    pub(super) fn settlement(p: &PickPlan, outcome: PickOutcome, freeze: Option<FreezeReason>) -> Settlement {
        Settlement {
            request_id: p.request.request_id,
            track_id: p.request.track_id,
            outcome,
            reason: format!("{} for test", outcome_name(outcome)),
            phase_duration_ns: [1_500_000; PICK_PHASES_TIMED],
            freeze: freeze.map(|reason| FrozenTarget {
                track_id: p.request.track_id,
                position_base_mm: p.request.target_base_mm,
                reason,
            }),
            interruptions: 0,
        }
    }
}
