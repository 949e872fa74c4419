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

use crate::freeze::{FreezeReason, FrozenTarget};
use crate::planner::{PickOrder, PickPlan, PlannerMemory, Settlement};
use pepper_shared_types::{PickOutcome, PICK_PHASES_TIMED};
use rusqlite::{params, Connection, OpenFlags, OptionalExtension};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

/// The schema version this build writes.
pub const SCHEMA_VERSION: i64 = 1;

/// Migration `i` takes the schema from version `i` to `i + 1`.
const MIGRATIONS: [&str; SCHEMA_VERSION as usize] = [r#"
CREATE TABLE runs (
    run_id          INTEGER PRIMARY KEY AUTOINCREMENT,
    started_unix_ms INTEGER NOT NULL,
    ended_unix_ms   INTEGER,
    end_reason      TEXT,
    pick_order      TEXT NOT NULL,
    config_snapshot TEXT NOT NULL
);
CREATE TABLE planning_starts (
    epoch           INTEGER PRIMARY KEY AUTOINCREMENT,
    run_id          INTEGER NOT NULL REFERENCES runs(run_id),
    started_unix_ms INTEGER NOT NULL,
    resumed         INTEGER NOT NULL
);
CREATE TABLE attempts (
    attempt_id            INTEGER PRIMARY KEY AUTOINCREMENT,
    run_id                INTEGER NOT NULL REFERENCES runs(run_id),
    request_id            INTEGER NOT NULL UNIQUE,
    track_id              INTEGER NOT NULL,
    order_index           INTEGER NOT NULL,
    target_x_mm           REAL NOT NULL,
    target_y_mm           REAL NOT NULL,
    target_z_mm           REAL NOT NULL,
    camera_x_mm           REAL NOT NULL,
    camera_y_mm           REAL NOT NULL,
    camera_z_mm           REAL NOT NULL,
    candidate_count       INTEGER NOT NULL,
    earlier_interruptions INTEGER NOT NULL,
    requested_unix_ms     INTEGER NOT NULL,
    finished_unix_ms      INTEGER,
    outcome               TEXT CHECK (outcome IN ('success', 'failed', 'aborted', 'refused')),
    reason                TEXT,
    move_to_approach_ms   REAL,
    opening_ms            REAL,
    advance_ms            REAL,
    cut_and_grip_ms       REAL,
    retreat_ms            REAL,
    move_to_unload_ms     REAL,
    release_ms            REAL,
    return_home_ms        REAL
);
CREATE INDEX attempts_by_run ON attempts(run_id, order_index);
CREATE TABLE frozen_targets (
    frozen_id      INTEGER PRIMARY KEY AUTOINCREMENT,
    run_id         INTEGER NOT NULL REFERENCES runs(run_id),
    track_id       INTEGER NOT NULL,
    x_mm           REAL NOT NULL,
    y_mm           REAL NOT NULL,
    z_mm           REAL NOT NULL,
    reason         TEXT NOT NULL
                   CHECK (reason IN ('picked', 'failed', 'retries_exhausted', 'inherited')),
    attempt_id     INTEGER REFERENCES attempts(attempt_id),
    frozen_unix_ms INTEGER NOT NULL
);
CREATE INDEX frozen_by_run ON frozen_targets(run_id);
"#];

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

/// The reason written into attempts that a restart of planning interrupted.
pub const INTERRUPTED_BY_RESTART: &str = "planning restarted before the pick result arrived";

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
    #[error("{}: attempt with request id {request_id:#x} was never recorded", path.display())]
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
    /// Attempts left without outcome by the previous planning process, now closed as aborted.
    pub closed_unfinished: usize,
}

pub fn outcome_name(o: PickOutcome) -> &'static str {
    match o {
        PickOutcome::Success => "success",
        PickOutcome::Failed => "failed",
        PickOutcome::Aborted => "aborted",
        PickOutcome::Refused => "refused",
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
    fn sql(&self) -> impl Fn(rusqlite::Error) -> LogError + '_ {
        |source| LogError::Sqlite {
            path: self.path.clone(),
            source,
        }
    }

    /// Opens (creating owner-only if needed) and migrates the log for writing.
    pub fn open(path: &Path) -> Result<Self, LogError> {
        create_owner_only(path)?;
        let conn = Connection::open_with_flags(
            path,
            OpenFlags::SQLITE_OPEN_READ_WRITE | OpenFlags::SQLITE_OPEN_NO_MUTEX,
        )
        .map_err(|source| LogError::Sqlite {
            path: path.to_path_buf(),
            source,
        })?;
        let mut log = Self {
            conn,
            path: path.to_path_buf(),
        };
        log.configure()?;
        log.migrate()?;
        Ok(log)
    }

    /// Opens an existing log for reading (`pepper log`), while planning may be writing it.
    pub fn open_read_only(path: &Path) -> Result<Self, LogError> {
        if !path.exists() {
            return Err(LogError::Missing {
                path: path.to_path_buf(),
            });
        }
        let conn = Connection::open_with_flags(
            path,
            OpenFlags::SQLITE_OPEN_READ_ONLY | OpenFlags::SQLITE_OPEN_NO_MUTEX,
        )
        .map_err(|source| LogError::Sqlite {
            path: path.to_path_buf(),
            source,
        })?;
        let log = Self {
            conn,
            path: path.to_path_buf(),
        };
        log.conn.busy_timeout(Duration::from_secs(5)).map_err(log.sql())?;
        let found = log.user_version()?;
        if found > SCHEMA_VERSION {
            return Err(LogError::NewerSchema {
                path: log.path.clone(),
                found,
            });
        }
        if found < SCHEMA_VERSION {
            return Err(LogError::OlderSchema {
                path: log.path.clone(),
                found,
            });
        }
        Ok(log)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    fn configure(&self) -> Result<(), LogError> {
        let e = self.sql();
        self.conn.busy_timeout(Duration::from_secs(5)).map_err(&e)?;
        let mode: String = self
            .conn
            .pragma_update_and_check(None, "journal_mode", "WAL", |r| r.get(0))
            .map_err(&e)?;
        if !mode.eq_ignore_ascii_case("wal") {
            return Err(LogError::BadValue {
                path: self.path.clone(),
                column: "journal_mode",
                value: mode,
            });
        }
        self.conn.pragma_update(None, "synchronous", "FULL").map_err(&e)?;
        self.conn.pragma_update(None, "foreign_keys", true).map_err(&e)?;
        Ok(())
    }

    fn user_version(&self) -> Result<i64, LogError> {
        self.conn
            .pragma_query_value(None, "user_version", |r| r.get(0))
            .map_err(self.sql())
    }

    /// The schema version of the file.
    pub fn schema_version(&self) -> Result<i64, LogError> {
        self.user_version()
    }

    fn migrate(&mut self) -> Result<(), LogError> {
        let found = self.user_version()?;
        if found > SCHEMA_VERSION {
            return Err(LogError::NewerSchema {
                path: self.path.clone(),
                found,
            });
        }
        let path = self.path.clone();
        let e = |source| LogError::Sqlite {
            path: path.clone(),
            source,
        };
        for v in found..SCHEMA_VERSION {
            let tx = self.conn.transaction().map_err(e)?;
            tx.execute_batch(MIGRATIONS[v as usize]).map_err(e)?;
            tx.pragma_update(None, "user_version", v + 1).map_err(e)?;
            tx.commit().map_err(e)?;
        }
        Ok(())
    }

    /// `PRAGMA integrity_check`: "ok" or the problems found.
    pub fn integrity_check(&self) -> Result<String, LogError> {
        let mut stmt = self.conn.prepare("PRAGMA integrity_check").map_err(self.sql())?;
        let rows = stmt
            .query_map([], |r| r.get::<_, String>(0))
            .map_err(self.sql())?
            .collect::<Result<Vec<_>, _>>()
            .map_err(self.sql())?;
        Ok(rows.join("; "))
    }

    /// Starts or resumes a run for a starting planning process, in one transaction: closes
    /// attempts the previous process left open, hands out a new epoch, and loads the frozen
    /// targets and interrupted attempts of the run.
    pub fn start_session(
        &mut self,
        mode: RunMode,
        config_snapshot: &str,
        order: PickOrder,
    ) -> Result<Session, LogError> {
        let path = self.path.clone();
        let e = |source| LogError::Sqlite {
            path: path.clone(),
            source,
        };
        let now = unix_ms();
        let tx = self.conn.transaction().map_err(e)?;
        let latest: Option<(i64, Option<i64>)> = tx
            .query_row(
                "SELECT run_id, ended_unix_ms FROM runs ORDER BY run_id DESC LIMIT 1",
                [],
                |r| Ok((r.get(0)?, r.get(1)?)),
            )
            .optional()
            .map_err(e)?;
        let (run_id, resumed) = match (mode, latest) {
            (RunMode::ResumeLatest, Some((id, _))) => {
                // A resumed run is open again until it completes or is superseded.
                tx.execute(
                    "UPDATE runs SET ended_unix_ms = NULL, end_reason = NULL WHERE run_id = ?1",
                    [id],
                )
                .map_err(e)?;
                (id, true)
            }
            (_, latest) => {
                if let Some((id, None)) = latest {
                    tx.execute(
                        "UPDATE runs SET ended_unix_ms = ?1, end_reason = 'superseded' WHERE run_id = ?2",
                        params![now, id],
                    )
                    .map_err(e)?;
                }
                tx.execute(
                    "INSERT INTO runs (started_unix_ms, pick_order, config_snapshot) VALUES (?1, ?2, ?3)",
                    params![now, order.as_str(), config_snapshot],
                )
                .map_err(e)?;
                (tx.last_insert_rowid(), false)
            }
        };
        let closed_unfinished = tx
            .execute(
                "UPDATE attempts SET outcome = 'aborted', reason = ?1, finished_unix_ms = ?2
                 WHERE outcome IS NULL",
                params![INTERRUPTED_BY_RESTART, now],
            )
            .map_err(e)?;
        tx.execute(
            "INSERT INTO planning_starts (run_id, started_unix_ms, resumed) VALUES (?1, ?2, ?3)",
            params![run_id, now, resumed],
        )
        .map_err(e)?;
        let epoch_row = tx.last_insert_rowid();
        let epoch = u32::try_from(epoch_row).map_err(|_| LogError::BadValue {
            path: path.clone(),
            column: "planning_starts.epoch",
            value: epoch_row.to_string(),
        })?;
        tx.commit().map_err(e)?;
        let memory = self.load_memory(run_id)?;
        Ok(Session {
            run_id,
            resumed,
            epoch,
            memory,
            closed_unfinished,
        })
    }

    /// The frozen targets, interrupted attempts and attempt count of a run.
    pub fn load_memory(&self, run_id: i64) -> Result<PlannerMemory, LogError> {
        let frozen = self
            .frozen(run_id)?
            .into_iter()
            .map(|f| {
                let reason = FreezeReason::parse(&f.reason).ok_or_else(|| LogError::BadValue {
                    path: self.path.clone(),
                    column: "frozen_targets.reason",
                    value: f.reason.clone(),
                })?;
                Ok(FrozenTarget {
                    track_id: f.track_id,
                    position_base_mm: f.position_base_mm,
                    reason,
                })
            })
            .collect::<Result<Vec<_>, LogError>>()?;
        let mut stmt = self
            .conn
            .prepare(
                "SELECT track_id, target_x_mm, target_y_mm, target_z_mm FROM attempts
                 WHERE run_id = ?1 AND outcome IN ('aborted', 'refused') ORDER BY attempt_id",
            )
            .map_err(self.sql())?;
        let interrupted = stmt
            .query_map([run_id], |r| {
                Ok((id_from_sql(r.get(0)?), [r.get(1)?, r.get(2)?, r.get(3)?]))
            })
            .map_err(self.sql())?
            .collect::<Result<Vec<_>, _>>()
            .map_err(self.sql())?;
        let attempts: i64 = self
            .conn
            .query_row(
                "SELECT COALESCE(MAX(order_index), 0) FROM attempts WHERE run_id = ?1",
                [run_id],
                |r| r.get(0),
            )
            .map_err(self.sql())?;
        Ok(PlannerMemory {
            frozen,
            interrupted,
            attempts: u32::try_from(attempts).unwrap_or(u32::MAX),
        })
    }

    /// Records a pick before its request is sent.
    pub fn record_request(&mut self, run_id: i64, plan: &PickPlan) -> Result<(), LogError> {
        let t = plan.request.target_base_mm;
        let c = plan.camera_point_mm;
        self.conn
            .execute(
                "INSERT INTO attempts (run_id, request_id, track_id, order_index,
                    target_x_mm, target_y_mm, target_z_mm, camera_x_mm, camera_y_mm, camera_z_mm,
                    candidate_count, earlier_interruptions, requested_unix_ms)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13)",
                params![
                    run_id,
                    id_to_sql(plan.request.request_id),
                    id_to_sql(plan.request.track_id),
                    plan.order_index,
                    t[0],
                    t[1],
                    t[2],
                    c[0],
                    c[1],
                    c[2],
                    plan.candidate_count,
                    plan.earlier_interruptions,
                    unix_ms()
                ],
            )
            .map_err(self.sql())?;
        Ok(())
    }

    /// Commits a pick's outcome and the freeze it causes, in one transaction. Returns after
    /// the commit is durable; only then may the next pick start.
    pub fn record_outcome(&mut self, run_id: i64, s: &Settlement) -> Result<(), LogError> {
        let path = self.path.clone();
        let e = |source| LogError::Sqlite {
            path: path.clone(),
            source,
        };
        let now = unix_ms();
        let ms = s.phase_duration_ns.map(|ns| ns as f64 / 1e6);
        let tx = self.conn.transaction().map_err(e)?;
        let attempt_id: Option<i64> = tx
            .query_row(
                "SELECT attempt_id FROM attempts WHERE request_id = ?1 AND run_id = ?2",
                params![id_to_sql(s.request_id), run_id],
                |r| r.get(0),
            )
            .optional()
            .map_err(e)?;
        let Some(attempt_id) = attempt_id else {
            return Err(LogError::UnknownAttempt {
                path: path.clone(),
                request_id: s.request_id,
            });
        };
        tx.execute(
            "UPDATE attempts SET outcome = ?1, reason = ?2, finished_unix_ms = ?3,
                move_to_approach_ms = ?4, opening_ms = ?5, advance_ms = ?6, cut_and_grip_ms = ?7,
                retreat_ms = ?8, move_to_unload_ms = ?9, release_ms = ?10, return_home_ms = ?11
             WHERE attempt_id = ?12",
            params![
                outcome_name(s.outcome),
                s.reason,
                now,
                ms[0],
                ms[1],
                ms[2],
                ms[3],
                ms[4],
                ms[5],
                ms[6],
                ms[7],
                attempt_id
            ],
        )
        .map_err(e)?;
        if let Some(f) = &s.freeze {
            insert_frozen(&tx, run_id, f, Some(attempt_id), now).map_err(e)?;
        }
        tx.commit().map_err(e)?;
        Ok(())
    }

    /// Records freezes not caused by an outcome (inherited, or retries used up by restarts).
    pub fn record_freezes(&mut self, run_id: i64, freezes: &[FrozenTarget]) -> Result<(), LogError> {
        if freezes.is_empty() {
            return Ok(());
        }
        let path = self.path.clone();
        let e = |source| LogError::Sqlite {
            path: path.clone(),
            source,
        };
        let now = unix_ms();
        let tx = self.conn.transaction().map_err(e)?;
        for f in freezes {
            insert_frozen(&tx, run_id, f, None, now).map_err(e)?;
        }
        tx.commit().map_err(e)?;
        Ok(())
    }

    /// Ends a run ("complete" when the planner says so).
    pub fn end_run(&mut self, run_id: i64, reason: &str) -> Result<(), LogError> {
        let n = self
            .conn
            .execute(
                "UPDATE runs SET ended_unix_ms = ?1, end_reason = ?2 WHERE run_id = ?3",
                params![unix_ms(), reason, run_id],
            )
            .map_err(self.sql())?;
        if n == 0 {
            return Err(LogError::NoSuchRun {
                path: self.path.clone(),
                run_id,
            });
        }
        Ok(())
    }

    fn run_from_row(r: &rusqlite::Row<'_>) -> rusqlite::Result<RunInfo> {
        Ok(RunInfo {
            run_id: r.get(0)?,
            started_unix_ms: r.get(1)?,
            ended_unix_ms: r.get(2)?,
            end_reason: r.get(3)?,
            pick_order: r.get(4)?,
            config_snapshot: r.get(5)?,
            planning_starts: r.get(6)?,
        })
    }

    const RUN_COLUMNS: &'static str = "run_id, started_unix_ms, ended_unix_ms, end_reason, pick_order,
        config_snapshot, (SELECT COUNT(*) FROM planning_starts p WHERE p.run_id = runs.run_id)";

    /// Every run, oldest first.
    pub fn runs(&self) -> Result<Vec<RunInfo>, LogError> {
        let sql = format!("SELECT {} FROM runs ORDER BY run_id", Self::RUN_COLUMNS);
        let mut stmt = self.conn.prepare(&sql).map_err(self.sql())?;
        let rows = stmt
            .query_map([], Self::run_from_row)
            .map_err(self.sql())?
            .collect::<Result<Vec<_>, _>>()
            .map_err(self.sql())?;
        Ok(rows)
    }

    pub fn run(&self, run_id: i64) -> Result<RunInfo, LogError> {
        let sql = format!("SELECT {} FROM runs WHERE run_id = ?1", Self::RUN_COLUMNS);
        self.conn
            .query_row(&sql, [run_id], Self::run_from_row)
            .optional()
            .map_err(self.sql())?
            .ok_or_else(|| LogError::NoSuchRun {
                path: self.path.clone(),
                run_id,
            })
    }

    pub fn latest_run(&self) -> Result<RunInfo, LogError> {
        let sql = format!(
            "SELECT {} FROM runs ORDER BY run_id DESC LIMIT 1",
            Self::RUN_COLUMNS
        );
        self.conn
            .query_row(&sql, [], Self::run_from_row)
            .optional()
            .map_err(self.sql())?
            .ok_or_else(|| LogError::NoRuns {
                path: self.path.clone(),
            })
    }

    /// The attempts of a run in order.
    pub fn attempts(&self, run_id: i64) -> Result<Vec<AttemptRecord>, LogError> {
        let sql = format!(
            "SELECT attempt_id, run_id, request_id, track_id, order_index,
                target_x_mm, target_y_mm, target_z_mm, camera_x_mm, camera_y_mm, camera_z_mm,
                candidate_count, earlier_interruptions, requested_unix_ms, finished_unix_ms,
                outcome, reason, {}
             FROM attempts WHERE run_id = ?1 ORDER BY order_index, attempt_id",
            PHASE_COLUMNS.join(", ")
        );
        let mut stmt = self.conn.prepare(&sql).map_err(self.sql())?;
        let rows = stmt
            .query_map([run_id], |r| {
                let mut phase_ms = [None; PICK_PHASES_TIMED];
                for (i, p) in phase_ms.iter_mut().enumerate() {
                    *p = r.get(17 + i)?;
                }
                Ok(AttemptRecord {
                    attempt_id: r.get(0)?,
                    run_id: r.get(1)?,
                    request_id: id_from_sql(r.get(2)?),
                    track_id: id_from_sql(r.get(3)?),
                    order_index: r.get(4)?,
                    target_base_mm: [r.get(5)?, r.get(6)?, r.get(7)?],
                    camera_point_mm: [r.get(8)?, r.get(9)?, r.get(10)?],
                    candidate_count: r.get(11)?,
                    earlier_interruptions: r.get(12)?,
                    requested_unix_ms: r.get(13)?,
                    finished_unix_ms: r.get(14)?,
                    outcome: r.get(15)?,
                    reason: r.get(16)?,
                    phase_ms,
                })
            })
            .map_err(self.sql())?
            .collect::<Result<Vec<_>, _>>()
            .map_err(self.sql())?;
        Ok(rows)
    }

    /// The frozen targets of a run in the order they were frozen.
    pub fn frozen(&self, run_id: i64) -> Result<Vec<FrozenRecord>, LogError> {
        let mut stmt = self
            .conn
            .prepare(
                "SELECT frozen_id, run_id, track_id, x_mm, y_mm, z_mm, reason, attempt_id, frozen_unix_ms
                 FROM frozen_targets WHERE run_id = ?1 ORDER BY frozen_id",
            )
            .map_err(self.sql())?;
        let rows = stmt
            .query_map([run_id], |r| {
                Ok(FrozenRecord {
                    frozen_id: r.get(0)?,
                    run_id: r.get(1)?,
                    track_id: id_from_sql(r.get(2)?),
                    position_base_mm: [r.get(3)?, r.get(4)?, r.get(5)?],
                    reason: r.get(6)?,
                    attempt_id: r.get(7)?,
                    frozen_unix_ms: r.get(8)?,
                })
            })
            .map_err(self.sql())?
            .collect::<Result<Vec<_>, _>>()
            .map_err(self.sql())?;
        Ok(rows)
    }
}

fn insert_frozen(
    tx: &rusqlite::Transaction<'_>,
    run_id: i64,
    f: &FrozenTarget,
    attempt_id: Option<i64>,
    now: i64,
) -> rusqlite::Result<usize> {
    tx.execute(
        "INSERT INTO frozen_targets (run_id, track_id, x_mm, y_mm, z_mm, reason, attempt_id, frozen_unix_ms)
         VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)",
        params![
            run_id,
            id_to_sql(f.track_id),
            f.position_base_mm[0],
            f.position_base_mm[1],
            f.position_base_mm[2],
            f.reason.as_str(),
            attempt_id,
            now
        ],
    )
}

/// Creates the file (and missing parent directories) owner-only if it does not exist yet.
fn create_owner_only(path: &Path) -> Result<(), LogError> {
    use std::os::unix::fs::{DirBuilderExt, OpenOptionsExt};
    let io = |what, source| LogError::Io {
        path: path.to_path_buf(),
        what,
        source,
    };
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        if !parent.exists() {
            std::fs::DirBuilder::new()
                .recursive(true)
                .mode(0o700)
                .create(parent)
                .map_err(|e| io("cannot create its directory", e))?;
        }
    }
    match std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(path)
    {
        Ok(_) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => Ok(()),
        Err(e) => Err(io("cannot create", e)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pepper_shared_types::{PickRequest, FORMAT_VERSION};
    use std::io::{BufRead, BufReader};
    use std::os::unix::fs::PermissionsExt;

    fn plan(request_id: u64, track_id: u64, target: [f64; 3], order_index: u32) -> PickPlan {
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

    fn settlement(p: &PickPlan, outcome: PickOutcome, freeze: Option<FreezeReason>) -> Settlement {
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

    fn mode_of(p: &Path) -> u32 {
        std::fs::metadata(p).unwrap().permissions().mode() & 0o777
    }

    #[test]
    fn creates_an_owner_only_wal_database_at_the_current_schema() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("sub/dir/harvest.sqlite");
        let mut log = HarvestLog::open(&path).unwrap();
        log.start_session(RunMode::New, "cfg", PickOrder::DepthFirst)
            .unwrap();
        assert_eq!(mode_of(&path), 0o600);
        assert_eq!(mode_of(path.parent().unwrap()), 0o700);
        for suffix in ["-wal", "-shm"] {
            let p = PathBuf::from(format!("{}{suffix}", path.display()));
            assert_eq!(mode_of(&p), 0o600, "{suffix}");
        }
        let mode: String = log
            .conn
            .pragma_query_value(None, "journal_mode", |r| r.get(0))
            .unwrap();
        assert_eq!(mode, "wal");
        let sync: i64 = log
            .conn
            .pragma_query_value(None, "synchronous", |r| r.get(0))
            .unwrap();
        assert_eq!(sync, 2, "FULL");
        assert_eq!(log.schema_version().unwrap(), SCHEMA_VERSION);
        assert_eq!(log.integrity_check().unwrap(), "ok");
        drop(log);
        // Reopening applies nothing twice.
        let log = HarvestLog::open(&path).unwrap();
        assert_eq!(log.runs().unwrap().len(), 1);
    }

    #[test]
    fn a_newer_schema_is_refused_and_an_older_one_migrated() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("h.sqlite");
        {
            let c = Connection::open(&path).unwrap();
            c.pragma_update(None, "user_version", 99).unwrap();
        }
        let e = HarvestLog::open(&path).unwrap_err();
        assert!(matches!(e, LogError::NewerSchema { found: 99, .. }), "{e}");
        assert!(e.to_string().contains("newer"), "{e}");
        assert!(matches!(
            HarvestLog::open_read_only(&path),
            Err(LogError::NewerSchema { .. })
        ));

        // Version 0 (an empty file): read-only refuses, read-write migrates.
        let path = dir.path().join("old.sqlite");
        Connection::open(&path)
            .unwrap()
            .execute_batch("CREATE TABLE unrelated (x)")
            .unwrap();
        assert!(matches!(
            HarvestLog::open_read_only(&path),
            Err(LogError::OlderSchema { found: 0, .. })
        ));
        let log = HarvestLog::open(&path).unwrap();
        assert_eq!(log.schema_version().unwrap(), SCHEMA_VERSION);
        assert!(matches!(
            HarvestLog::open_read_only(&dir.path().join("none.sqlite")),
            Err(LogError::Missing { .. })
        ));
    }

    #[test]
    fn freezes_and_retry_counts_survive_a_restart_and_open_attempts_are_closed() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("h.sqlite");
        let mut log = HarvestLog::open(&path).unwrap();
        let s1 = log
            .start_session(RunMode::ResumeLatest, "cfg-a", PickOrder::DepthFirst)
            .unwrap();
        assert!(!s1.resumed);
        let epoch = u64::from(s1.epoch) << 32;
        let a = plan(epoch | 1, 10, [100.0, 700.0, 500.0], 1);
        log.record_request(s1.run_id, &a).unwrap();
        log.record_outcome(
            s1.run_id,
            &settlement(&a, PickOutcome::Success, Some(FreezeReason::Picked)),
        )
        .unwrap();
        let b = plan(epoch | 2, 11, [150.0, 700.0, 500.0], 2);
        log.record_request(s1.run_id, &b).unwrap();
        log.record_outcome(s1.run_id, &settlement(&b, PickOutcome::Aborted, None))
            .unwrap();
        log.record_freezes(
            s1.run_id,
            &[FrozenTarget {
                track_id: 99,
                position_base_mm: [101.0, 700.0, 500.0],
                reason: FreezeReason::Inherited,
            }],
        )
        .unwrap();
        // Planning dies with a pick in flight.
        let c = plan(epoch | 3, 12, [200.0, 700.0, 500.0], 3);
        log.record_request(s1.run_id, &c).unwrap();
        drop(log);

        let mut log = HarvestLog::open(&path).unwrap();
        let s2 = log
            .start_session(RunMode::ResumeLatest, "cfg-a", PickOrder::DepthFirst)
            .unwrap();
        assert!(s2.resumed);
        assert_eq!(s2.run_id, s1.run_id);
        assert!(s2.epoch > s1.epoch);
        assert_eq!(s2.closed_unfinished, 1);
        assert_eq!(s2.memory.attempts, 3);
        let ids: Vec<u64> = s2.memory.frozen.iter().map(|f| f.track_id).collect();
        assert_eq!(ids, vec![10, 99]);
        assert_eq!(
            s2.memory.interrupted.len(),
            2,
            "the aborted and the interrupted one"
        );
        let attempts = log.attempts(s2.run_id).unwrap();
        assert_eq!(attempts[2].outcome.as_deref(), Some("aborted"));
        assert_eq!(attempts[2].reason.as_deref(), Some(INTERRUPTED_BY_RESTART));
        assert_eq!(attempts[0].phase_ms, [Some(1.5); PICK_PHASES_TIMED]);
        assert_eq!(attempts[0].request_id, epoch | 1);
        assert_eq!(log.run(s2.run_id).unwrap().planning_starts, 2);

        // A new run starts empty and supersedes the open one.
        let s3 = log
            .start_session(RunMode::New, "cfg-b", PickOrder::DetectionOrder)
            .unwrap();
        assert_ne!(s3.run_id, s1.run_id);
        assert!(s3.memory.frozen.is_empty() && s3.memory.interrupted.is_empty());
        let old = log.run(s1.run_id).unwrap();
        assert_eq!(old.end_reason.as_deref(), Some("superseded"));
        assert_eq!(log.latest_run().unwrap().pick_order, "detection_order");
        log.end_run(s3.run_id, "complete").unwrap();
        assert!(matches!(log.end_run(12345, "x"), Err(LogError::NoSuchRun { .. })));
        let missing = plan(7, 1, [0.0; 3], 1);
        assert!(matches!(
            log.record_outcome(s3.run_id, &settlement(&missing, PickOutcome::Success, None)),
            Err(LogError::UnknownAttempt { .. })
        ));
    }

    #[test]
    fn a_reader_sees_what_an_open_writer_committed() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("h.sqlite");
        let mut log = HarvestLog::open(&path).unwrap();
        let s = log
            .start_session(RunMode::New, "cfg", PickOrder::DepthFirst)
            .unwrap();
        let a = plan(1, 1, [0.0, 0.0, 0.0], 1);
        log.record_request(s.run_id, &a).unwrap();
        let reader = HarvestLog::open_read_only(&path).unwrap();
        assert_eq!(reader.attempts(s.run_id).unwrap()[0].outcome, None);
        log.record_outcome(
            s.run_id,
            &settlement(&a, PickOutcome::Failed, Some(FreezeReason::Failed)),
        )
        .unwrap();
        assert_eq!(
            reader.attempts(s.run_id).unwrap()[0].outcome.as_deref(),
            Some("failed")
        );
        drop(log);
        drop(reader);
        // And after the writer closed (the WAL is checkpointed and removed).
        let reader = HarvestLog::open_read_only(&path).unwrap();
        assert_eq!(reader.frozen(s.run_id).unwrap().len(), 1);
    }

    const CHILD_ENV: &str = "PEPPER_HARVEST_LOG_CRASH_CHILD_DB";

    /// Not a test on its own: the writer that `a_killed_writer_loses_no_committed_outcome`
    /// starts as a child process and kills.
    #[test]
    #[ignore = "child process of a_killed_writer_loses_no_committed_outcome"]
    fn crash_child_writer() {
        let Some(path) = std::env::var_os(CHILD_ENV) else {
            panic!("run only as a child of a_killed_writer_loses_no_committed_outcome");
        };
        let mut log = HarvestLog::open(Path::new(&path)).unwrap();
        let s = log
            .start_session(RunMode::ResumeLatest, "crash test", PickOrder::DepthFirst)
            .unwrap();
        let epoch = u64::from(s.epoch) << 32;
        let filler = "x".repeat(3000);
        let mut out = std::io::stdout().lock();
        for i in 1..u64::MAX {
            let p = plan(
                epoch | i,
                epoch | i,
                [i as f64, 2.0, 3.0],
                s.memory.attempts + i as u32,
            );
            log.record_request(s.run_id, &p).unwrap();
            let mut st = settlement(&p, PickOutcome::Failed, Some(FreezeReason::Failed));
            st.reason = filler.clone();
            log.record_outcome(s.run_id, &st).unwrap();
            use std::io::Write;
            writeln!(out, "committed {}", epoch | i).unwrap();
            out.flush().unwrap();
        }
    }

    #[test]
    fn a_killed_writer_loses_no_committed_outcome() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("crash.sqlite");
        let exe = std::env::current_exe().unwrap();
        let mut committed: Vec<u64> = Vec::new();
        // Kill after different numbers of commits, including before the first (mid-migration
        // or mid-session-start on the first round).
        for (round, kill_after) in [0usize, 1, 7, 40, 3, 120].into_iter().enumerate() {
            let mut child = std::process::Command::new(&exe)
                .args([
                    "--exact",
                    "harvest_log::tests::crash_child_writer",
                    "--ignored",
                    "--nocapture",
                    "--test-threads=1",
                ])
                .env(CHILD_ENV, &path)
                .stdout(std::process::Stdio::piped())
                .stderr(std::process::Stdio::null())
                .spawn()
                .unwrap();
            let stdout = child.stdout.take().unwrap();
            let mut lines = BufReader::new(stdout).lines();
            let mut seen = 0;
            while seen < kill_after {
                let Some(Ok(line)) = lines.next() else { break };
                if let Some(id) = line.strip_prefix("committed ") {
                    committed.push(id.trim().parse().unwrap());
                    seen += 1;
                }
            }
            if kill_after == 0 {
                // Give it a moment to be inside open/migrate/start_session.
                std::thread::sleep(Duration::from_millis(5 * round as u64 + 2));
            }
            child.kill().unwrap(); // SIGKILL
            child.wait().unwrap();
            // Lines printed before the kill landed: each was committed first.
            for line in lines.map_while(Result::ok) {
                if let Some(id) = line.strip_prefix("committed ") {
                    committed.push(id.trim().parse().unwrap());
                }
            }
            assert!(
                seen == kill_after,
                "round {round}: child stopped early after {seen} commits"
            );
        }
        assert!(committed.len() >= 171, "{} commits seen", committed.len());
        let log = HarvestLog::open(&path).unwrap();
        assert_eq!(log.integrity_check().unwrap(), "ok");
        let mut have = std::collections::HashMap::new();
        for r in log.runs().unwrap() {
            for a in log.attempts(r.run_id).unwrap() {
                have.insert(a.request_id, a.outcome.clone());
            }
        }
        for id in &committed {
            assert_eq!(
                have.get(id),
                Some(&Some("failed".to_string())),
                "request {id:#x} lost"
            );
        }
        let frozen: usize = log
            .runs()
            .unwrap()
            .iter()
            .map(|r| log.frozen(r.run_id).unwrap().len())
            .sum();
        assert!(frozen >= committed.len());
    }
}
