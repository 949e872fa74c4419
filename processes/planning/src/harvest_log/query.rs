//! Reading the log back: runs, attempts and frozen targets, for `pepper log` and the reports.

use super::*;

impl HarvestLog {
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

#[cfg(test)]
mod tests {
    use super::super::test_plans::*;
    use super::*;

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
}
