//! The planner bound to the harvest log: what the `pepper-planning` process runs between its
//! subscribers and its pick client. It keeps the ordering that makes the freeze durable:
//! a pick is recorded before it is sent, and its outcome (with its freeze) is committed before
//! the planner may choose the next one.

use crate::freeze::{FreezeReason, FrozenTarget};
use crate::harvest_log::{AttemptRecord, HarvestLog, LogError, RunMode, Session};
use crate::planner::{Planner, PlannerError, PlannerSettings, Settlement, TrackVerdict, UnreachableTarget};
use pepper_shared_types::{ArmState, PickOutcome, PickRequest, PickResult, TrackList, PICK_PHASES_TIMED};

/// Errors of a session. `Input` errors are counted and the sample dropped; `Log` errors are
/// fatal: without a working log the freeze cannot be kept, so planning must stop (and be
/// restarted by the supervisor) rather than pick on.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    #[error(transparent)]
    Input(#[from] PlannerError),
    #[error("harvest log: {0}")]
    Log(#[from] LogError),
}

/// What the caller has to do after a track list.
#[derive(Debug, Clone, PartialEq)]
pub enum SessionStep {
    /// Nothing to send.
    Wait(TrackVerdict),
    /// Send this request to hwio (it is already in the log).
    SendPick(PickRequest),
    /// The task is complete; the run is ended in the log.
    Completed,
}

/// Planner + harvest log for one planning process.
#[derive(Debug)]
pub struct PlanningSession {
    planner: Planner,
    log: HarvestLog,
    info: Session,
    /// Targets the last track lists found out of reach, until the caller takes them.
    unreachable: Vec<UnreachableTarget>,
}

impl PlanningSession {
    /// Starts (or resumes) a run and restores the run's freezes into a new planner.
    pub fn start(
        mut log: HarvestLog,
        settings: PlannerSettings,
        mode: RunMode,
        config_snapshot: &str,
    ) -> Result<Self, SessionError> {
        let info = log.start_session(mode, config_snapshot, settings.order)?;
        let planner = Planner::new(settings, info.memory.clone(), info.epoch);
        Ok(Self {
            planner,
            log,
            info,
            unreachable: Vec::new(),
        })
    }

    pub fn planner(&self) -> &Planner {
        &self.planner
    }

    pub fn log(&self) -> &HarvestLog {
        &self.log
    }

    /// The run, epoch and what was restored.
    pub fn info(&self) -> &Session {
        &self.info
    }

    pub fn run_id(&self) -> i64 {
        self.info.run_id
    }

    pub fn on_arm_state(&mut self, s: &ArmState) -> Result<(), SessionError> {
        Ok(self.planner.on_arm_state(s)?)
    }

    pub fn on_track_list(&mut self, list: &TrackList, now_ns: u64) -> Result<SessionStep, SessionError> {
        let report = self.planner.on_track_list(list, now_ns)?;
        self.log.record_freezes(self.info.run_id, &report.new_freezes)?;
        self.unreachable.extend(report.unreachable);
        match report.verdict {
            TrackVerdict::Pick(plan) => {
                self.log.record_request(self.info.run_id, &plan)?;
                Ok(SessionStep::SendPick(plan.request))
            }
            TrackVerdict::Complete { .. } => {
                self.log.end_run(self.info.run_id, "complete")?;
                Ok(SessionStep::Completed)
            }
            v => Ok(SessionStep::Wait(v)),
        }
    }

    /// Why each track entry rejected since the last call was.
    pub fn take_rejected_tracks(&mut self) -> Vec<pepper_shared_types::RejectReason> {
        self.planner.take_rejected_tracks()
    }

    /// Targets found out of reach since the last call (each is frozen in the log already).
    pub fn take_unreachable(&mut self) -> Vec<UnreachableTarget> {
        std::mem::take(&mut self.unreachable)
    }

    fn commit(&mut self, s: Settlement) -> Result<Settlement, SessionError> {
        self.log.record_outcome(self.info.run_id, &s)?;
        self.planner.outcome_committed(s.request_id)?;
        Ok(s)
    }

    /// hwio's answer: settled, committed, and planning may go on.
    pub fn on_pick_result(&mut self, r: &PickResult, now_ns: u64) -> Result<Settlement, SessionError> {
        let s = self.planner.on_pick_result(r, now_ns)?;
        self.commit(s)
    }

    /// Commits the end of an attempt an earlier planning process left open (read from hwio's
    /// pick journal, or `unknown`), with the freeze it causes: in this run through the planner,
    /// in an older run (superseded meanwhile) straight to the log.
    pub fn settle_earlier(
        &mut self,
        a: &AttemptRecord,
        outcome: PickOutcome,
        reason: String,
        phase_duration_ns: [u64; PICK_PHASES_TIMED],
        now_ns: u64,
    ) -> Result<Settlement, SessionError> {
        let s = if a.run_id == self.info.run_id {
            self.planner
                .settle_earlier(a, outcome, reason, phase_duration_ns, now_ns)
        } else {
            let freeze = match outcome {
                PickOutcome::Success => Some(FreezeReason::Picked),
                PickOutcome::Failed => Some(FreezeReason::Failed),
                PickOutcome::Unknown => Some(FreezeReason::PossiblyPicked),
                PickOutcome::Aborted | PickOutcome::Refused => None,
            };
            Settlement {
                request_id: a.request_id,
                track_id: a.track_id,
                outcome,
                reason,
                phase_duration_ns,
                freeze: freeze.map(|reason| FrozenTarget {
                    track_id: a.track_id,
                    position_base_mm: a.target_base_mm,
                    reason,
                }),
                interruptions: 0,
            }
        };
        self.log.record_outcome(a.run_id, &s)?;
        Ok(s)
    }

    /// Times out a pick without result (recorded as `unknown`).
    pub fn on_tick(&mut self, now_ns: u64) -> Result<Option<Settlement>, SessionError> {
        match self.planner.on_tick(now_ns) {
            Some(s) => Ok(Some(self.commit(s)?)),
            None => Ok(None),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::freeze::distance_mm;
    use crate::testkit::*;
    use pepper_shared_types::{PickOutcome, TrackList, FRAME_FLAG_ARM_IN_MOTION};
    use proptest::prelude::*;
    use std::path::Path;

    const FRAME_NS: u64 = 33_000_000;
    /// Frames the emulated arm needs for one pick.
    const PICK_FRAMES: u32 = 3;

    #[derive(Debug, Clone, Copy)]
    enum Event {
        Frame,
        /// Tracking restarts: every track gets a new id (new epoch) and must become stable again.
        RestartTracking,
        /// Planning is killed (possibly with a pick in flight) and started again from the log.
        RestartPlanning,
    }

    #[derive(Debug, Clone)]
    struct Fruit {
        camera_mm: [f64; 3],
        base_mm: [f64; 3],
        /// Outcome of the k-th attempt (the last repeats).
        fates: Vec<PickOutcome>,
        attempts: usize,
        on_plant: bool,
    }

    #[derive(Debug)]
    struct World {
        fruits: Vec<Fruit>,
        tracking_epoch: u64,
        frames_since_tracking_start: u32,
        stable_after: u32,
        jitter_step: u64,
    }

    impl World {
        fn list(&mut self, sequence: u64, capture_ns: u64, in_motion: bool) -> TrackList {
            self.frames_since_tracking_start += 1;
            self.jitter_step += 1;
            let stable = self.frames_since_tracking_start >= self.stable_after;
            let mut tracks = Vec::new();
            for (i, f) in self.fruits.iter().enumerate().filter(|(_, f)| f.on_plant) {
                // Deterministic jitter of a few mm, well inside the 5 mm stability and the
                // 15 mm freeze radius.
                let j = ((self.jitter_step * 7 + i as u64 * 13) % 7) as f64 - 3.0;
                let p = [
                    f.camera_mm[0] + j,
                    f.camera_mm[1] - j * 0.5,
                    f.camera_mm[2] + j * 0.7,
                ];
                tracks.push(track((self.tracking_epoch << 32) | (i as u64 + 1), p, stable));
            }
            let mut l = track_list(sequence, capture_ns, &tracks);
            if in_motion {
                l.frame_flags |= FRAME_FLAG_ARM_IN_MOTION;
            }
            l
        }

        fn fruit_of(&self, target: &[f64; 3]) -> usize {
            let (d, i) = self
                .fruits
                .iter()
                .enumerate()
                .map(|(i, f)| (distance_mm(&f.base_mm, target), i))
                .min_by(|a, b| a.0.total_cmp(&b.0))
                .expect("fruits");
            assert!(d < 10.0, "request {target:?} is {d} mm from the nearest fruit");
            i
        }

        /// The emulated hwio finishes a pick: the fruit's fate decides.
        fn execute(&mut self, i: usize) -> PickOutcome {
            let f = &mut self.fruits[i];
            let outcome = f.fates[f.attempts.min(f.fates.len() - 1)];
            f.attempts += 1;
            if outcome == PickOutcome::Success {
                f.on_plant = false;
            }
            outcome
        }
    }

    fn start(path: &Path, mode: RunMode, retries: u32) -> PlanningSession {
        let mut s = settings();
        s.aborted_retries = retries;
        PlanningSession::start(HarvestLog::open(path).unwrap(), s, mode, "proptest").unwrap()
    }

    /// Runs a scripted harvest; returns the world and the request ids sent per fruit.
    fn harvest(
        path: &Path,
        mut world: World,
        events: &[Event],
        retries: u32,
    ) -> (World, Vec<Vec<u64>>, PlanningSession) {
        let mut session = start(path, RunMode::New, retries);
        let mut now = 1_000_000_000u64;
        let mut sequence = 0u64;
        let mut sent: Vec<Vec<u64>> = vec![Vec::new(); world.fruits.len()];
        // (request, fruit, frames left)
        let mut outstanding: Option<(PickRequest, usize, u32)> = None;
        // hwio's pick journal: the end of every pick it ran.
        let mut journal = std::collections::HashMap::new();
        let tail = std::iter::repeat_n(Event::Frame, 400);
        for ev in events.iter().copied().chain(tail) {
            if session.planner().is_complete() && outstanding.is_none() {
                break;
            }
            match ev {
                Event::RestartTracking => {
                    world.tracking_epoch += 1;
                    world.frames_since_tracking_start = 0;
                }
                Event::RestartPlanning => {
                    // hwio carries on with a pick in flight; its result is lost with planning
                    // and kept in hwio's journal.
                    if let Some((req, fruit, _)) = outstanding.take() {
                        journal.insert(req.request_id, world.execute(fruit));
                    }
                    drop(session);
                    session = start(path, RunMode::ResumeLatest, retries);
                    // What the driver does before anything else: settle from the journal.
                    for a in session.info().unsettled.clone() {
                        let outcome = journal[&a.request_id];
                        session
                            .settle_earlier(
                                &a,
                                outcome,
                                "from the journal".into(),
                                [0; PICK_PHASES_TIMED],
                                now,
                            )
                            .unwrap();
                    }
                }
                Event::Frame => {
                    now += FRAME_NS;
                    sequence += 1;
                    if let Some((req, fruit, left)) = outstanding.as_mut() {
                        *left -= 1;
                        if *left > 0 {
                            session.on_arm_state(&moving_state(now)).unwrap();
                            let l = world.list(sequence, now, true);
                            session.on_track_list(&l, now).unwrap();
                            continue;
                        }
                        session.on_arm_state(&home_state(now)).unwrap();
                        let outcome = world.execute(*fruit);
                        let r = pick_result(req, outcome, "emulated");
                        session.on_pick_result(&r, now).unwrap();
                        outstanding = None;
                        continue;
                    }
                    session.on_arm_state(&home_state(now)).unwrap();
                    let l = world.list(sequence, now, false);
                    if let SessionStep::SendPick(req) = session.on_track_list(&l, now + 1_000).unwrap() {
                        let fruit = world.fruit_of(&req.target_base_mm);
                        sent[fruit].push(req.request_id);
                        outstanding = Some((req, fruit, PICK_FRAMES));
                    }
                }
            }
        }
        (world, sent, session)
    }

    fn arb_world() -> impl Strategy<Value = World> {
        let spots: Vec<(f64, f64)> = [-150.0, -75.0, 0.0, 75.0, 150.0]
            .into_iter()
            .flat_map(|x| [-100.0, 0.0, 100.0].into_iter().map(move |y| (x, y)))
            .collect();
        let fate = prop_oneof![
            4 => Just(PickOutcome::Success),
            2 => Just(PickOutcome::Failed),
            2 => Just(PickOutcome::Aborted),
            1 => Just(PickOutcome::Refused),
        ];
        (
            prop::sample::subsequence(spots, 1..8),
            prop::collection::vec((320.0..540.0f64, prop::collection::vec(fate, 1..4)), 8),
            1u32..6,
        )
            .prop_map(|(spots, zs, stable_after)| World {
                fruits: spots
                    .iter()
                    .zip(zs)
                    .map(|(&(x, y), (z, fates))| {
                        let camera_mm = [x, y, z];
                        Fruit {
                            camera_mm,
                            base_mm: base_point_of(&camera_mm),
                            fates,
                            attempts: 0,
                            on_plant: true,
                        }
                    })
                    .collect(),
                tracking_epoch: 1,
                frames_since_tracking_start: 0,
                stable_after,
                jitter_step: 0,
            })
    }

    fn arb_events() -> impl Strategy<Value = Vec<Event>> {
        prop::collection::vec(
            prop_oneof![
                12 => Just(Event::Frame),
                1 => Just(Event::RestartTracking),
                1 => Just(Event::RestartPlanning),
            ],
            0..160,
        )
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]

        /// No fruit is attempted again after a success or a failure; an aborted or refused
        /// fruit at most `aborted_retries` more times; a pick interrupted by a planning restart
        /// is settled from hwio's journal with its true outcome; this holds
        /// across tracking restarts (renumbered ids) and planning restarts (state from the
        /// harvest log), and the task still completes with every fruit settled.
        #[test]
        fn no_target_is_attempted_twice_across_restarts(
            world in arb_world(),
            events in arb_events(),
            retries in 0u32..3,
        ) {
            let dir = tempfile::tempdir().unwrap();
            let path = dir.path().join("h.sqlite");
            let (world, sent, session) = harvest(&path, world, &events, retries);
            prop_assert!(session.planner().is_complete(), "did not complete: {:?}", session.planner().state());
            let log = session.log();
            let mut outcome_of = std::collections::HashMap::new();
            let run = log.latest_run().unwrap();
            prop_assert_eq!(run.end_reason.as_deref(), Some("complete"));
            let all: Vec<_> = log.runs().unwrap().iter().flat_map(|r| log.attempts(r.run_id).unwrap()).collect();
            for a in &all {
                outcome_of.insert(a.request_id, (a.outcome.clone().unwrap_or_default(), a.reason.clone().unwrap_or_default()));
            }
            let total_sent: usize = sent.iter().map(Vec::len).sum();
            prop_assert_eq!(all.len(), total_sent, "every request is in the log, nothing else");
            for (i, ids) in sent.iter().enumerate() {
                let outcomes: Vec<&str> = ids.iter().map(|id| outcome_of[id].0.as_str()).collect();
                prop_assert!(ids.len() as u32 <= 1 + retries, "fruit {i}: {outcomes:?}");
                for o in &outcomes[..outcomes.len().saturating_sub(1)] {
                    prop_assert!(*o == "aborted" || *o == "refused", "fruit {i} attempted after {o}: {outcomes:?}");
                }
                let f = &world.fruits[i];
                prop_assert_eq!(f.attempts, ids.len(), "the emulated arm ran every request once");
                let last = ids.last().map(|id| &outcome_of[id]);
                if !f.on_plant {
                    // Picked: the log says so, even when planning died before the result came
                    // (settled from hwio's journal).
                    let (o, why) = last.expect("picked without a request");
                    prop_assert!(o == "success", "{o} {why}");
                } else {
                    // Still on the plant: failed, or out of retries, or out of the arm's reach
                    // (frozen so, never requested); never left untried.
                    let out_of_reach = ids.is_empty()
                        && log.runs().unwrap().iter().flat_map(|r| log.frozen(r.run_id).unwrap()).any(|z| {
                            z.reason == "unreachable" && distance_mm(&z.position_base_mm, &f.base_mm) < 15.0
                        });
                    let settled = matches!(last, Some((o, _)) if o == "failed")
                        || ids.len() as u32 == 1 + retries
                        || out_of_reach;
                    prop_assert!(settled, "fruit {i} left unsettled: {outcomes:?}");
                }
            }
            // Depth order within a stretch without restarts is covered by the planner's own
            // property; here the log must at least agree with what was sent.
            prop_assert_eq!(log.integrity_check().unwrap(), "ok");
        }
    }
}
