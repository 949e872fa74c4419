//! Opening the file: owner-only creation, the journal and sync settings, and the versioned
//! schema with its migrations.

use super::*;

/// The schema version this build writes.
pub const SCHEMA_VERSION: i64 = 3;

/// Migration `i` takes the schema from version `i` to `i + 1`.
const MIGRATIONS: [&str; SCHEMA_VERSION as usize] = [
    r#"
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
"#,
    // Version 2: the outcome `unknown` (nobody knows how the pick ended) and its freeze reason
    // `possibly_picked`. SQLite cannot change a CHECK constraint: both tables are rebuilt (foreign
    // keys are off around migrations, see `migrate`).
    r#"
CREATE TABLE attempts_v2 (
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
    outcome               TEXT CHECK (outcome IN ('success', 'failed', 'aborted', 'refused', 'unknown')),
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
INSERT INTO attempts_v2 SELECT * FROM attempts;
DROP TABLE attempts;
ALTER TABLE attempts_v2 RENAME TO attempts;
CREATE INDEX attempts_by_run ON attempts(run_id, order_index);
CREATE TABLE frozen_targets_v2 (
    frozen_id      INTEGER PRIMARY KEY AUTOINCREMENT,
    run_id         INTEGER NOT NULL REFERENCES runs(run_id),
    track_id       INTEGER NOT NULL,
    x_mm           REAL NOT NULL,
    y_mm           REAL NOT NULL,
    z_mm           REAL NOT NULL,
    reason         TEXT NOT NULL
                   CHECK (reason IN ('picked', 'failed', 'retries_exhausted', 'inherited', 'possibly_picked')),
    attempt_id     INTEGER REFERENCES attempts(attempt_id),
    frozen_unix_ms INTEGER NOT NULL
);
INSERT INTO frozen_targets_v2 SELECT * FROM frozen_targets;
DROP TABLE frozen_targets;
ALTER TABLE frozen_targets_v2 RENAME TO frozen_targets;
CREATE INDEX frozen_by_run ON frozen_targets(run_id);
"#,
    // Version 3: targets out of the arm's reach are frozen (never requested) as `unreachable`.
    r#"
CREATE TABLE frozen_targets_v3 (
    frozen_id      INTEGER PRIMARY KEY AUTOINCREMENT,
    run_id         INTEGER NOT NULL REFERENCES runs(run_id),
    track_id       INTEGER NOT NULL,
    x_mm           REAL NOT NULL,
    y_mm           REAL NOT NULL,
    z_mm           REAL NOT NULL,
    reason         TEXT NOT NULL
                   CHECK (reason IN ('picked', 'failed', 'retries_exhausted', 'inherited', 'possibly_picked', 'unreachable')),
    attempt_id     INTEGER REFERENCES attempts(attempt_id),
    frozen_unix_ms INTEGER NOT NULL
);
INSERT INTO frozen_targets_v3 SELECT * FROM frozen_targets;
DROP TABLE frozen_targets;
ALTER TABLE frozen_targets_v3 RENAME TO frozen_targets;
CREATE INDEX frozen_by_run ON frozen_targets(run_id);
"#,
];

impl HarvestLog {
    /// Opens (creating owner-only if needed) and migrates the log for writing.
    pub fn open(path: &Path) -> Result<Self, LogError> {
        create_owner_only(path)?;
        let conn = Connection::open_with_flags(
            path,
            OpenFlags::SQLITE_OPEN_READ_WRITE | OpenFlags::SQLITE_OPEN_NO_MUTEX,
        )
        .map_err(sql_error(path))?;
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
        .map_err(sql_error(path))?;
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
        let path = &self.path;
        let e = sql_error(path);
        if found == SCHEMA_VERSION {
            return Ok(());
        }
        // A table rebuild drops a table other tables reference: foreign keys are off meanwhile
        // (the pragma is a no-op inside a transaction) and checked afterwards.
        self.conn.pragma_update(None, "foreign_keys", false).map_err(e)?;
        for v in found..SCHEMA_VERSION {
            let tx = self.conn.transaction().map_err(e)?;
            tx.execute_batch(MIGRATIONS[v as usize]).map_err(e)?;
            tx.pragma_update(None, "user_version", v + 1).map_err(e)?;
            tx.commit().map_err(e)?;
        }
        self.conn.pragma_update(None, "foreign_keys", true).map_err(e)?;
        let broken: i64 = self
            .conn
            .query_row("SELECT COUNT(*) FROM pragma_foreign_key_check", [], |r| r.get(0))
            .map_err(e)?;
        if broken > 0 {
            return Err(LogError::BadValue {
                path: path.clone(),
                column: "foreign keys after migration",
                value: format!("{broken} broken reference(s)"),
            });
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
    use std::os::unix::fs::PermissionsExt;

    fn mode_of(p: &Path) -> u32 {
        std::fs::metadata(p).unwrap().permissions().mode() & 0o777
    }

    #[test]
    fn a_version_1_log_keeps_its_freezes_and_then_takes_unreachable_ones() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("harvest.sqlite");
        {
            let conn = Connection::open(&path).unwrap();
            conn.execute_batch(MIGRATIONS[0]).unwrap();
            conn.pragma_update(None, "user_version", 1).unwrap();
            conn.execute_batch(
                "INSERT INTO runs (started_unix_ms, pick_order, config_snapshot) VALUES (1, 'depth_first', '');
                 INSERT INTO frozen_targets (run_id, track_id, x_mm, y_mm, z_mm, reason, frozen_unix_ms)
                 VALUES (1, 7, 1.0, 2.0, 3.0, 'picked', 5);",
            )
            .unwrap();
        }
        let mut log = HarvestLog::open(&path).unwrap();
        assert_eq!(log.schema_version().unwrap(), SCHEMA_VERSION);
        let before = log.frozen(1).unwrap();
        assert_eq!(before.len(), 1);
        assert_eq!((before[0].track_id, before[0].reason.as_str()), (7, "picked"));
        let f = FrozenTarget {
            track_id: 8,
            position_base_mm: [650.0, 700.0, 870.0],
            reason: FreezeReason::Unreachable,
        };
        log.record_freezes(1, &[f]).unwrap();
        let after = log.frozen(1).unwrap();
        assert_eq!(after.len(), 2);
        assert_eq!(after[1].reason, "unreachable");
        assert_eq!(log.load_memory(1).unwrap().frozen.last(), Some(&f));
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
}
