//! Recording: the start of a planning session, each pick before and after it runs, freezes
//! and the end of a run, each in its own durable transaction.

use super::*;

impl HarvestLog {
    /// Starts or resumes a run for a starting planning process, in one transaction: hands out a
    /// new epoch, and loads the frozen targets and interrupted attempts of the run, and the
    /// attempts left without a known outcome (the caller settles them from hwio's pick journal
    /// before anything else).
    pub fn start_session(
        &mut self,
        mode: RunMode,
        config_snapshot: &str,
        order: PickOrder,
    ) -> Result<Session, LogError> {
        let path = &self.path;
        let e = sql_error(path);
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
        let unsettled = self.unsettled_attempts()?;
        Ok(Session {
            run_id,
            resumed,
            epoch,
            memory,
            unsettled,
        })
    }

    /// Attempts of any run whose outcome is not known: in flight when the last planning process
    /// died (NULL), or settled as `unknown`.
    pub fn unsettled_attempts(&self) -> Result<Vec<AttemptRecord>, LogError> {
        let mut out = Vec::new();
        for r in self.runs()? {
            out.extend(
                self.attempts(r.run_id)?
                    .into_iter()
                    .filter(|a| a.outcome.is_none() || a.outcome.as_deref() == Some("unknown")),
            );
        }
        Ok(out)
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
        let path = &self.path;
        let e = sql_error(path);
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
        let path = &self.path;
        let e = sql_error(path);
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

#[cfg(test)]
mod tests {
    use super::super::test_plans::*;
    use super::*;
    use std::io::{BufRead, BufReader};

    #[test]
    fn freezes_and_retry_counts_survive_a_restart_and_open_attempts_are_handed_back() {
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
        // The pick in flight is not guessed at: it is handed back, open, to be settled from
        // hwio's journal.
        let open: Vec<u64> = s2.unsettled.iter().map(|a| a.request_id).collect();
        assert_eq!(open, vec![epoch | 3]);
        assert_eq!(s2.memory.attempts, 3);
        let ids: Vec<u64> = s2.memory.frozen.iter().map(|f| f.track_id).collect();
        assert_eq!(ids, vec![10, 99]);
        assert_eq!(s2.memory.interrupted.len(), 1, "the aborted one");
        let attempts = log.attempts(s2.run_id).unwrap();
        assert_eq!(attempts[2].outcome, None);
        // Settled as unknown it stays unsettled (a later journal read may still tell), frozen.
        log.record_outcome(
            s2.run_id,
            &settlement(&c, PickOutcome::Unknown, Some(FreezeReason::PossiblyPicked)),
        )
        .unwrap();
        assert_eq!(log.unsettled_attempts().unwrap().len(), 1);
        assert_eq!(
            log.frozen(s2.run_id).unwrap().last().map(|f| f.reason.as_str()),
            Some("possibly_picked")
        );
        log.record_outcome(
            s2.run_id,
            &settlement(&c, PickOutcome::Success, Some(FreezeReason::Picked)),
        )
        .unwrap();
        assert!(log.unsettled_attempts().unwrap().is_empty());
        assert_eq!(
            log.attempts(s2.run_id).unwrap()[2].outcome.as_deref(),
            Some("success")
        );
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
                    "harvest_log::record::tests::crash_child_writer",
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
                "request {} lost",
                pepper_shared_types::PickId(*id)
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
