//! The planner state machine (paper 2.6): stable tracks in, one pick request at a time out.
//!
//! Pure: it is fed track lists, arm states, pick results and the harvest log's commit
//! acknowledgements, with the current time, and answers with what to do. It never blocks, never
//! does I/O and never panics on bad input (samples are validated here as well as by the
//! receiver). See `docs/planning.md` for the rules and why.

#[cfg(test)]
mod harness;
mod order;
mod settings;

use order::Tracks;
pub use order::{compare_candidates, Candidate, PickOrder};
pub use settings::{PlannerError, PlannerMemory, PlannerSettings};

use crate::freeze::{FreezeReason, FreezeSet, FrozenTarget, RetryLedger};
use crate::pose;
use crate::reach::Unreachable;
use nalgebra::Isometry3;
use pepper_shared_types::{
    ArmState, PickOutcome, PickPhase, PickRequest, PickResult, RejectReason, TrackList, ARM_FLAG_CONNECTED,
    ARM_FLAG_EFFECTOR_OK, ARM_FLAG_FAULTED, ARM_FLAG_MOVING, ARM_FLAG_PICK_IN_PROGRESS,
    ARM_FLAG_STREAM_FRESH, FORMAT_VERSION, FRAME_FLAG_ARM_IN_MOTION, FRAME_FLAG_POSE_VALID,
    PICK_PHASES_TIMED,
};
use std::collections::VecDeque;

/// While some track is still being confirmed, the field ends only after this many times
/// `frames_without_targets_to_finish` frames without a candidate.
pub const CONFIRMING_BUDGET_FACTOR: u32 = 10;
/// Arm states older than this (relative to the newest) are dropped from the pose history.
const ARM_HISTORY_NS: u64 = 2_000_000_000;
/// Upper bound on the pose history (the FR5 streams at 125 Hz; 2 s is 250 samples).
const ARM_HISTORY_MAX: usize = 1024;
/// Candidates whose reach is checked per track list at most: an unreachable one costs IK with
/// every seed, and the loop must keep beating.
const REACH_CHECKS_PER_LIST: usize = 3;

/// Arm-state flags that must all be set before planning issues a pick.
const ARM_READY_FLAGS: u32 = ARM_FLAG_CONNECTED | ARM_FLAG_STREAM_FRESH | ARM_FLAG_EFFECTOR_OK;
/// Arm-state flags of which none may be set.
const ARM_BUSY_FLAGS: u32 = ARM_FLAG_FAULTED | ARM_FLAG_MOVING | ARM_FLAG_PICK_IN_PROGRESS;

/// A pick the planner wants made. Record it in the harvest log, then send `request`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PickPlan {
    pub request: PickRequest,
    /// 1-based position of this attempt in the run.
    pub order_index: u32,
    pub camera_point_mm: [f64; 3],
    /// Candidates this pick was chosen from.
    pub candidate_count: u32,
    /// Aborted or refused attempts at this target before this one.
    pub earlier_interruptions: u32,
}

/// Why a track list was not used.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IgnoreReason {
    /// The task is complete.
    Complete,
    /// Vision is suspended while a pick is in progress.
    PickOutstanding,
    /// The last outcome is not yet committed to the harvest log.
    AwaitingCommit,
    /// The arm is not idle at the initial pose, or not healthy.
    ArmNotReady,
    /// The frame was taken while the arm moved.
    ArmInMotion,
    /// The frame was taken before the arm settled at the initial pose (or before the last
    /// pick's outcome).
    CapturedBeforeSettled,
    /// No camera pose for the frame: no valid pose in it and no arm state near its time.
    NoPose,
}

impl IgnoreReason {
    pub const ALL: [IgnoreReason; 7] = [
        IgnoreReason::Complete,
        IgnoreReason::PickOutstanding,
        IgnoreReason::AwaitingCommit,
        IgnoreReason::ArmNotReady,
        IgnoreReason::ArmInMotion,
        IgnoreReason::CapturedBeforeSettled,
        IgnoreReason::NoPose,
    ];
}

/// The planner's answer to a track list.
#[derive(Debug, Clone, PartialEq)]
pub enum TrackVerdict {
    Ignored(IgnoreReason),
    /// An evaluated frame without a candidate.
    NoCandidate {
        frames_without_target: u32,
        /// Stable, unfrozen tracks outside the workspace box.
        unreachable: u32,
    },
    Pick(PickPlan),
    /// This frame completed the task: end the run.
    Complete {
        frames_without_target: u32,
    },
}

/// A verdict plus the freezes this list caused (persist them): new tracks that inherited a
/// freeze, and targets whose retry budget a restart of planning used up.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackReport {
    pub verdict: TrackVerdict,
    pub new_freezes: Vec<FrozenTarget>,
    /// Targets found out of the arm's reach by this list (also in `new_freezes`, as
    /// `FreezeReason::Unreachable`): never requested.
    pub unreachable: Vec<UnreachableTarget>,
}

/// A target no pick can reach, and why.
#[derive(Debug, Clone, PartialEq)]
pub struct UnreachableTarget {
    pub track_id: u64,
    pub target_base_mm: [f64; 3],
    pub why: Unreachable,
}

/// How a pick ended, to be committed to the harvest log before the next pick.
#[derive(Debug, Clone, PartialEq)]
pub struct Settlement {
    pub request_id: u64,
    pub track_id: u64,
    pub outcome: PickOutcome,
    pub reason: String,
    pub phase_duration_ns: [u64; PICK_PHASES_TIMED],
    /// The freeze this outcome causes, if any.
    pub freeze: Option<FrozenTarget>,
    /// Aborted or refused attempts at this target so far, this one included.
    pub interruptions: u32,
}

/// Where the planner is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PlannerState {
    /// No pick outstanding; picks when the arm is ready and a candidate is seen.
    Idle,
    PickOutstanding {
        request: PickRequest,
        sent_ns: u64,
    },
    AwaitingCommit {
        request_id: u64,
    },
    Complete,
}

/// Counters for the stage statistics.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PlannerCounters {
    pub lists_evaluated: u64,
    /// Indexed like [`IgnoreReason::ALL`].
    pub lists_ignored: [u64; 7],
    pub rejected: u64,
    /// Entries of otherwise valid track lists that failed [`pepper_shared_types::Track::validate`]
    /// (skipped; the rest of the list was used).
    pub tracks_rejected: u64,
    pub picks_requested: u64,
    pub inherited_freezes: u64,
    /// Targets frozen as out of the arm's reach.
    pub unreachable: u64,
    pub unexpected_results: u64,
    pub timeouts: u64,
}

#[derive(Debug, Clone)]
struct ArmSample {
    time_ns: u64,
    base_T_tool: Isometry3<f64>,
    still: bool,
}

/// The planner.
#[derive(Debug, Clone)]
pub struct Planner {
    settings: PlannerSettings,
    epoch: u32,
    next_sequence: u32,
    attempts: u32,
    frozen: FreezeSet,
    retries: RetryLedger,
    state: PlannerState,
    frames_without_target: u32,
    arm_history: VecDeque<ArmSample>,
    /// Time of the first arm state of the current streak of "ready at home" states.
    ready_since_ns: Option<u64>,
    /// Frames captured before this are not used (set when an outcome is committed).
    frames_after_ns: u64,
    counters: PlannerCounters,
    /// Why each entry rejected since the last [`Planner::take_rejected_tracks`] was.
    rejected_tracks: Vec<RejectReason>,
}

impl Planner {
    /// A planner for one run. `epoch` goes into the high 32 bits of every request id and must
    /// differ between planning restarts (the harvest log hands them out).
    pub fn new(settings: PlannerSettings, memory: PlannerMemory, epoch: u32) -> Self {
        let mut frozen = FreezeSet::new(settings.freeze_radius_mm);
        for f in memory.frozen {
            frozen.freeze(f);
        }
        let mut retries = RetryLedger::new(settings.freeze_radius_mm);
        for (id, p) in &memory.interrupted {
            retries.record(*id, p);
        }
        Self {
            settings,
            epoch,
            next_sequence: 1,
            attempts: memory.attempts,
            frozen,
            retries,
            state: PlannerState::Idle,
            frames_without_target: 0,
            arm_history: VecDeque::new(),
            ready_since_ns: None,
            frames_after_ns: 0,
            counters: PlannerCounters::default(),
            rejected_tracks: Vec::new(),
        }
    }

    /// The reasons of the track entries rejected since the last call (for the stage's reject
    /// counters).
    pub fn take_rejected_tracks(&mut self) -> Vec<RejectReason> {
        std::mem::take(&mut self.rejected_tracks)
    }

    pub fn state(&self) -> PlannerState {
        self.state
    }

    pub fn settings(&self) -> &PlannerSettings {
        &self.settings
    }

    pub fn counters(&self) -> &PlannerCounters {
        &self.counters
    }

    pub fn frozen(&self) -> &FreezeSet {
        &self.frozen
    }

    pub fn frames_without_target(&self) -> u32 {
        self.frames_without_target
    }

    pub fn is_complete(&self) -> bool {
        self.state == PlannerState::Complete
    }

    /// Whether the last arm state said idle, healthy and at the initial pose.
    pub fn arm_ready(&self) -> bool {
        self.ready_since_ns.is_some()
    }

    fn at_home(&self, base_T_tool: &Isometry3<f64>) -> bool {
        let home = &self.settings.home_base_T_tool;
        let d = (base_T_tool.translation.vector - home.translation.vector).norm();
        let a = pose::rotation_angle_between_deg(&base_T_tool.rotation, &home.rotation);
        d <= self.settings.home_tolerance_mm && a <= self.settings.home_tolerance_deg
    }

    /// Feeds one arm state.
    pub fn on_arm_state(&mut self, s: &ArmState) -> Result<(), PlannerError> {
        if let Err(reason) = s.validate() {
            self.counters.rejected += 1;
            return Err(PlannerError::Rejected {
                what: "arm state",
                reason,
            });
        }
        let base_T_tool = match pose::isometry_from_row_major(&s.base_T_tool) {
            Ok(t) => t,
            Err(_) => {
                self.counters.rejected += 1;
                return Err(PlannerError::Rejected {
                    what: "arm state",
                    reason: RejectReason::BadTransform,
                });
            }
        };
        let still = s.flags & ARM_FLAG_MOVING == 0;
        let ready = still
            && s.flags & ARM_READY_FLAGS == ARM_READY_FLAGS
            && s.flags & ARM_BUSY_FLAGS == 0
            && s.phase == PickPhase::Idle as u32
            && self.at_home(&base_T_tool);
        if ready {
            self.ready_since_ns.get_or_insert(s.time_ns);
        } else {
            self.ready_since_ns = None;
        }
        self.arm_history.push_back(ArmSample {
            time_ns: s.time_ns,
            base_T_tool,
            still,
        });
        while self.arm_history.len() > ARM_HISTORY_MAX
            || self
                .arm_history
                .front()
                .is_some_and(|f| s.time_ns.saturating_sub(f.time_ns) > ARM_HISTORY_NS)
        {
            self.arm_history.pop_front();
        }
        Ok(())
    }

    /// The camera pose for a frame: the frame's own pose when valid, else the arm state nearest
    /// the capture time times the hand-eye transform.
    fn camera_pose_for(&self, list: &TrackList) -> Result<Isometry3<f64>, IgnoreReason> {
        if list.frame_flags & FRAME_FLAG_POSE_VALID != 0 {
            return pose::isometry_from_row_major(&list.base_T_camera).map_err(|_| IgnoreReason::NoPose);
        }
        let t = list.frame_capture_time_ns;
        let nearest = self
            .arm_history
            .iter()
            .min_by_key(|s| s.time_ns.abs_diff(t))
            .filter(|s| s.time_ns.abs_diff(t) <= self.settings.pose_time_tolerance_ns)
            .ok_or(IgnoreReason::NoPose)?;
        if !nearest.still {
            return Err(IgnoreReason::ArmInMotion);
        }
        Ok(pose::base_T_camera(
            &nearest.base_T_tool,
            &self.settings.tool_T_camera,
        ))
    }

    fn ignore(&mut self, why: IgnoreReason) -> TrackReport {
        if let Some(i) = IgnoreReason::ALL.iter().position(|r| *r == why) {
            self.counters.lists_ignored[i] += 1;
        }
        TrackReport {
            verdict: TrackVerdict::Ignored(why),
            new_freezes: Vec::new(),
            unreachable: Vec::new(),
        }
    }

    /// Feeds one track list; `now_ns` is CLOCK_MONOTONIC.
    pub fn on_track_list(&mut self, list: &TrackList, now_ns: u64) -> Result<TrackReport, PlannerError> {
        if let Err(reason) = list.validate_header() {
            self.counters.rejected += 1;
            return Err(PlannerError::Rejected {
                what: "track list",
                reason,
            });
        }
        // A bad entry costs itself only: the other fruit of the list are still picked (a list
        // refused whole for one entry that stays bad would stall the harvest).
        let mut valid = Vec::with_capacity(list.as_slice().len());
        for t in list.as_slice() {
            match t.validate() {
                Ok(()) => valid.push(t),
                Err(reason) => {
                    self.counters.tracks_rejected += 1;
                    self.rejected_tracks.push(reason);
                }
            }
        }
        match self.state {
            PlannerState::Complete => return Ok(self.ignore(IgnoreReason::Complete)),
            PlannerState::PickOutstanding { .. } => return Ok(self.ignore(IgnoreReason::PickOutstanding)),
            PlannerState::AwaitingCommit { .. } => return Ok(self.ignore(IgnoreReason::AwaitingCommit)),
            PlannerState::Idle => {}
        }
        let Some(ready_since) = self.ready_since_ns else {
            return Ok(self.ignore(IgnoreReason::ArmNotReady));
        };
        if list.frame_flags & FRAME_FLAG_ARM_IN_MOTION != 0 {
            return Ok(self.ignore(IgnoreReason::ArmInMotion));
        }
        if list.frame_capture_time_ns < ready_since.max(self.frames_after_ns) {
            return Ok(self.ignore(IgnoreReason::CapturedBeforeSettled));
        }
        let base_T_camera = match self.camera_pose_for(list) {
            Ok(p) => p,
            Err(why) => return Ok(self.ignore(why)),
        };
        self.counters.lists_evaluated += 1;

        let Tracks {
            candidates,
            mut new_freezes,
            unreachable,
            confirming,
        } = self.sort_tracks(&valid, &base_T_camera);

        // The first candidates in picking order whose pick the arm can make; the ones it cannot
        // are frozen as unreachable (logged once, never requested).
        let mut ordered = candidates.clone();
        let order = self.settings.order;
        ordered.sort_by(|a, b| compare_candidates(order, a, b));
        let mut out_of_reach = Vec::new();
        let mut chosen = None;
        for c in ordered.iter().take(REACH_CHECKS_PER_LIST) {
            match self.settings.reach.check_target(&c.base_mm) {
                Ok(_) => {
                    chosen = Some(*c);
                    break;
                }
                Err(why) => {
                    let f = FrozenTarget {
                        track_id: c.track_id,
                        position_base_mm: c.base_mm,
                        reason: FreezeReason::Unreachable,
                    };
                    self.frozen.freeze(f);
                    self.counters.unreachable += 1;
                    new_freezes.push(f);
                    out_of_reach.push(UnreachableTarget {
                        track_id: c.track_id,
                        target_base_mm: c.base_mm,
                        why,
                    });
                }
            }
        }
        let Some(chosen) = chosen else {
            if !out_of_reach.is_empty() {
                // Not "no target" yet: the next list may hold a reachable one behind these.
                return Ok(TrackReport {
                    verdict: TrackVerdict::NoCandidate {
                        frames_without_target: self.frames_without_target,
                        unreachable: unreachable + out_of_reach.len() as u32,
                    },
                    new_freezes,
                    unreachable: out_of_reach,
                });
            }
            self.frames_without_target = self.frames_without_target.saturating_add(1);
            // While a track is still being confirmed the field is not done: right after a start
            // the tracker needs some frames before anything is stable. A track that never
            // settles must not hold the robot forever, though: ten times the budget ends it.
            let limit = self.settings.frames_without_targets_to_finish;
            let done = if confirming == 0 {
                self.frames_without_target >= limit
            } else {
                self.frames_without_target >= limit.saturating_mul(CONFIRMING_BUDGET_FACTOR)
            };
            let verdict = if done {
                self.state = PlannerState::Complete;
                TrackVerdict::Complete {
                    frames_without_target: self.frames_without_target,
                }
            } else {
                TrackVerdict::NoCandidate {
                    frames_without_target: self.frames_without_target,
                    unreachable,
                }
            };
            return Ok(TrackReport {
                verdict,
                new_freezes,
                unreachable: out_of_reach,
            });
        };

        self.frames_without_target = 0;
        let request_id = (u64::from(self.epoch) << 32) | u64::from(self.next_sequence);
        self.next_sequence = self.next_sequence.wrapping_add(1).max(1);
        self.attempts = self.attempts.saturating_add(1);
        let request = PickRequest {
            format_version: FORMAT_VERSION,
            _pad: 0,
            request_id,
            track_id: chosen.track_id,
            target_base_mm: chosen.base_mm,
            requested_time_ns: now_ns,
        };
        self.state = PlannerState::PickOutstanding {
            request,
            sent_ns: now_ns,
        };
        self.counters.picks_requested += 1;
        let plan = PickPlan {
            request,
            order_index: self.attempts,
            camera_point_mm: chosen.camera_mm,
            candidate_count: candidates.len() as u32,
            earlier_interruptions: self.retries.interrupted(chosen.track_id, &chosen.base_mm),
        };
        Ok(TrackReport {
            verdict: TrackVerdict::Pick(plan),
            new_freezes,
            unreachable: out_of_reach,
        })
    }

    /// Feeds hwio's answer to the outstanding request.
    pub fn on_pick_result(&mut self, r: &PickResult, now_ns: u64) -> Result<Settlement, PlannerError> {
        if let Err(reason) = r.validate() {
            self.counters.rejected += 1;
            return Err(PlannerError::Rejected {
                what: "pick result",
                reason,
            });
        }
        let PlannerState::PickOutstanding { request, .. } = self.state else {
            self.counters.unexpected_results += 1;
            return Err(PlannerError::UnexpectedResult {
                got: r.request_id,
                expected: format!("no request outstanding ({:?})", self.state),
            });
        };
        if r.request_id != request.request_id {
            self.counters.unexpected_results += 1;
            return Err(PlannerError::UnexpectedResult {
                got: r.request_id,
                expected: format!(
                    "request {} is outstanding",
                    pepper_shared_types::PickId(request.request_id)
                ),
            });
        }
        // `validate` checked the value; Aborted is the conservative reading if it ever did not.
        let outcome = PickOutcome::from_u32(r.outcome).unwrap_or(PickOutcome::Aborted);
        Ok(self.settle(request, outcome, r.reason_text(), r.phase_duration_ns, now_ns))
    }

    /// Checks the outstanding pick against its deadline; a pick without a result in time is
    /// settled as `unknown` (the driver looks in hwio's pick journal first: this is for a pick
    /// nobody can tell about), and its spot is frozen as possibly picked.
    pub fn on_tick(&mut self, now_ns: u64) -> Option<Settlement> {
        let PlannerState::PickOutstanding { request, sent_ns } = self.state else {
            return None;
        };
        if now_ns.saturating_sub(sent_ns) < self.settings.pick_result_timeout_ns {
            return None;
        }
        self.counters.timeouts += 1;
        let reason = format!(
            "no pick result within {} ms",
            self.settings.pick_result_timeout_ns / 1_000_000
        );
        Some(self.settle(
            request,
            PickOutcome::Unknown,
            reason,
            [0; PICK_PHASES_TIMED],
            now_ns,
        ))
    }

    fn settle(
        &mut self,
        request: PickRequest,
        outcome: PickOutcome,
        reason: String,
        phase_duration_ns: [u64; PICK_PHASES_TIMED],
        now_ns: u64,
    ) -> Settlement {
        let s = self.settlement(
            request.request_id,
            request.track_id,
            request.target_base_mm,
            outcome,
            reason,
            phase_duration_ns,
        );
        self.state = PlannerState::AwaitingCommit {
            request_id: request.request_id,
        };
        self.frames_after_ns = self.frames_after_ns.max(now_ns);
        s
    }

    /// Settles an attempt an earlier planning process left open (its end read from hwio's
    /// pick journal): the same freeze and retry rules as a result, without touching the pick
    /// state (this planner never sent it). Its frames rule: nothing captured before `now_ns`
    /// is used, as after any outcome.
    pub fn settle_earlier(
        &mut self,
        attempt: &crate::harvest_log::AttemptRecord,
        outcome: PickOutcome,
        reason: String,
        phase_duration_ns: [u64; PICK_PHASES_TIMED],
        now_ns: u64,
    ) -> Settlement {
        self.frames_after_ns = self.frames_after_ns.max(now_ns);
        self.settlement(
            attempt.request_id,
            attempt.track_id,
            attempt.target_base_mm,
            outcome,
            reason,
            phase_duration_ns,
        )
    }

    fn settlement(
        &mut self,
        request_id: u64,
        track_id: u64,
        target_mm: [f64; 3],
        outcome: PickOutcome,
        reason: String,
        phase_duration_ns: [u64; PICK_PHASES_TIMED],
    ) -> Settlement {
        let mut interruptions = self.retries.interrupted(track_id, &target_mm);
        let freeze_reason = match outcome {
            PickOutcome::Success => Some(FreezeReason::Picked),
            PickOutcome::Failed => Some(FreezeReason::Failed),
            // The fruit may be gone: never reached for again.
            PickOutcome::Unknown => Some(FreezeReason::PossiblyPicked),
            PickOutcome::Aborted | PickOutcome::Refused => {
                interruptions = self.retries.record(track_id, &target_mm);
                (interruptions > self.settings.aborted_retries).then_some(FreezeReason::RetriesExhausted)
            }
        };
        let freeze = freeze_reason.map(|reason| FrozenTarget {
            track_id,
            position_base_mm: target_mm,
            reason,
        });
        if let Some(f) = freeze {
            self.frozen.freeze(f);
        }
        Settlement {
            request_id,
            track_id,
            outcome,
            reason,
            phase_duration_ns,
            freeze,
            interruptions,
        }
    }

    /// The harvest log has committed the outcome of `request_id`; planning may go on.
    pub fn outcome_committed(&mut self, request_id: u64) -> Result<(), PlannerError> {
        match self.state {
            PlannerState::AwaitingCommit { request_id: r } if r == request_id => {
                self.state = PlannerState::Idle;
                self.frames_without_target = 0;
                Ok(())
            }
            other => Err(PlannerError::UnexpectedCommit {
                got: request_id,
                expected: format!("{other:?}"),
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::harness::*;
    use super::*;
    use crate::testkit::*;

    #[test]
    fn target_is_camera_point_through_arm_pose_and_hand_eye() {
        let mut h = Harness::new(settings());
        let cam = [30.0, -40.0, 420.0];
        let p = h.expect_pick(&[track(1, cam, true)]);
        let expect = base_point_of(&cam);
        for (got, want) in p.request.target_base_mm.iter().zip(expect) {
            assert!((got - want).abs() < 1e-3);
        }
        // Home (200,300,450), rx = -90: the camera looks along base +Y from (200, 340, 510).
        assert!((expect[0] - 230.0).abs() < 1e-9 && (expect[1] - 760.0).abs() < 1e-9);
        assert!((expect[2] - 550.0).abs() < 1e-9, "{expect:?}");
    }

    #[test]
    fn a_target_out_of_reach_is_frozen_once_and_never_requested() {
        let mut h = Harness::new(settings());
        // Base (650, 700, 870) mm: inside the workspace box, beyond the FR5's reach.
        let far = track(1, [450.0, -360.0, 360.0], true);
        let near = track(2, [30.0, -40.0, 420.0], true);
        assert!(h
            .planner
            .settings
            .in_workspace(&base_point_of(&far.point_smoothed_camera_mm.map(f64::from))));
        let r = h.frame(&[far, near]);
        let TrackVerdict::Pick(p) = r.verdict else {
            panic!("the reachable target is picked: {:?}", r.verdict)
        };
        assert_eq!(
            p.request.track_id, 2,
            "depth first would pick track 1; it is out of reach"
        );
        assert_eq!(r.unreachable.len(), 1);
        assert_eq!(r.unreachable[0].track_id, 1);
        assert!(r
            .new_freezes
            .iter()
            .any(|f| f.track_id == 1 && f.reason == FreezeReason::Unreachable));
        h.finish(&p, PickOutcome::Success);
        // From now on it is frozen: not checked again, never requested.
        for _ in 0..20 {
            let r = h.frame(&[far]);
            assert!(r.unreachable.is_empty() && r.new_freezes.is_empty(), "{r:?}");
            assert!(!matches!(r.verdict, TrackVerdict::Pick(_)), "{:?}", r.verdict);
        }
        assert_eq!(h.planner.counters().unreachable, 1);
        assert_eq!(h.planner.counters().picks_requested, 1);
    }

    #[test]
    fn frame_pose_is_used_when_valid() {
        let mut h = Harness::new(settings());
        h.now_ns += FRAME_NS;
        h.planner.on_arm_state(&home_state(h.now_ns)).unwrap();
        let mut l = track_list(1, h.now_ns, &[track(1, [0.0, 0.0, 400.0], true)]);
        let bTc = Isometry3::translation(100.0, 500.0, 300.0);
        l.base_T_camera = pose::isometry_to_row_major(&bTc);
        l.frame_flags |= FRAME_FLAG_POSE_VALID;
        match h.planner.on_track_list(&l, h.now_ns).unwrap().verdict {
            TrackVerdict::Pick(p) => assert_eq!(p.request.target_base_mm, [100.0, 500.0, 700.0]),
            v => panic!("{v:?}"),
        }
    }

    #[test]
    fn vision_is_suspended_during_a_pick_and_until_the_arm_is_home() {
        let mut h = Harness::new(settings());
        let tracks = [
            track(1, [0.0, 0.0, 400.0], true),
            track(2, [0.0, 0.0, 500.0], true),
        ];
        let p = h.expect_pick(&tracks);
        // Lists while the pick is outstanding are ignored, whatever they hold.
        assert_eq!(
            h.frame(&tracks).verdict,
            TrackVerdict::Ignored(IgnoreReason::PickOutstanding)
        );
        // The result arrives while the arm is still moving; commit; the arm is not home yet.
        h.now_ns += FRAME_NS;
        h.planner.on_arm_state(&moving_state(h.now_ns)).unwrap();
        let s = h
            .planner
            .on_pick_result(&pick_result(&p.request, PickOutcome::Success, ""), h.now_ns)
            .unwrap();
        let l = track_list(90, h.now_ns, &tracks);
        assert_eq!(
            h.planner.on_track_list(&l, h.now_ns).unwrap().verdict,
            TrackVerdict::Ignored(IgnoreReason::AwaitingCommit),
            "no pick before the outcome is committed"
        );
        h.planner.outcome_committed(s.request_id).unwrap();
        assert_eq!(
            h.planner.on_track_list(&l, h.now_ns).unwrap().verdict,
            TrackVerdict::Ignored(IgnoreReason::ArmNotReady)
        );
        // Home again, but a frame captured before the arm settled is not used.
        let captured_moving = h.now_ns;
        h.now_ns += FRAME_NS;
        h.planner.on_arm_state(&home_state(h.now_ns)).unwrap();
        let old = track_list(91, captured_moving, &tracks);
        assert_eq!(
            h.planner.on_track_list(&old, h.now_ns).unwrap().verdict,
            TrackVerdict::Ignored(IgnoreReason::CapturedBeforeSettled)
        );
        let mut flagged = track_list(92, h.now_ns + 1, &tracks);
        flagged.frame_flags |= FRAME_FLAG_ARM_IN_MOTION;
        assert_eq!(
            h.planner.on_track_list(&flagged, h.now_ns).unwrap().verdict,
            TrackVerdict::Ignored(IgnoreReason::ArmInMotion)
        );
        // A fresh frame at home: planning goes on with the next target.
        let p2 = h.expect_pick(&tracks);
        assert_eq!(p2.request.track_id, 2);
        assert_eq!(p2.order_index, 2);
    }

    #[test]
    fn an_unhealthy_arm_blocks_planning() {
        let mut h = Harness::new(settings());
        h.now_ns += FRAME_NS;
        let faulted = arm_state(
            h.now_ns,
            &home_base_T_tool(),
            READY | ARM_FLAG_FAULTED,
            PickPhase::Idle,
        );
        h.planner.on_arm_state(&faulted).unwrap();
        let l = track_list(1, h.now_ns, &[track(1, [0.0, 0.0, 400.0], true)]);
        assert_eq!(
            h.planner.on_track_list(&l, h.now_ns).unwrap().verdict,
            TrackVerdict::Ignored(IgnoreReason::ArmNotReady)
        );
        let no_effector = arm_state(
            h.now_ns,
            &home_base_T_tool(),
            READY & !ARM_FLAG_EFFECTOR_OK,
            PickPhase::Idle,
        );
        h.planner.on_arm_state(&no_effector).unwrap();
        assert!(!h.planner.arm_ready());
        // Idle and healthy but 10 mm from the initial pose.
        let off = home_base_T_tool() * Isometry3::translation(10.0, 0.0, 0.0);
        h.planner
            .on_arm_state(&arm_state(h.now_ns, &off, READY, PickPhase::Idle))
            .unwrap();
        assert!(!h.planner.arm_ready());
    }

    #[test]
    fn no_pose_near_the_capture_time_means_no_use() {
        let mut h = Harness::new(settings());
        // The only arm state is from 1 s before the frame.
        let l = track_list(1, h.now_ns + 1_000_000_000, &[track(1, [0.0, 0.0, 400.0], true)]);
        assert_eq!(
            h.planner.on_track_list(&l, h.now_ns).unwrap().verdict,
            TrackVerdict::Ignored(IgnoreReason::NoPose)
        );
    }

    #[test]
    fn complete_after_twenty_frames_without_a_candidate() {
        let mut h = Harness::new(settings());
        // A track being confirmed (not stable yet) holds the end off for ten times longer...
        let unstable = [track(1, [0.0, 0.0, 400.0], false)];
        for i in 1..100 {
            assert_eq!(
                h.frame(&unstable).verdict,
                TrackVerdict::NoCandidate {
                    frames_without_target: i,
                    unreachable: 0
                }
            );
        }
        // ... a frame with nothing being confirmed ends it at the budget.
        assert_eq!(
            h.frame(&[]).verdict,
            TrackVerdict::Complete {
                frames_without_target: 100
            }
        );
        let mut h = Harness::new(settings());
        for i in 1..20 {
            assert_eq!(
                h.frame(&[]).verdict,
                TrackVerdict::NoCandidate {
                    frames_without_target: i,
                    unreachable: 0
                }
            );
        }
        // A candidate resets the count...
        let p = h.expect_pick(&[track(2, [0.0, 0.0, 400.0], true)]);
        h.finish(&p, PickOutcome::Success);
        // ... ignored lists do not count ...
        h.planner.on_arm_state(&moving_state(h.now_ns + 1)).unwrap();
        let l = track_list(500, h.now_ns + 2, &[]);
        assert!(matches!(
            h.planner.on_track_list(&l, h.now_ns).unwrap().verdict,
            TrackVerdict::Ignored(_)
        ));
        for _ in 1..20 {
            assert!(matches!(h.frame(&[]).verdict, TrackVerdict::NoCandidate { .. }));
        }
        assert_eq!(
            h.frame(&[]).verdict,
            TrackVerdict::Complete {
                frames_without_target: 20
            }
        );
        assert!(h.planner.is_complete());
        assert_eq!(
            h.frame(&[track(3, [0.0, 0.0, 400.0], true)]).verdict,
            TrackVerdict::Ignored(IgnoreReason::Complete)
        );
    }

    #[test]
    fn mismatched_results_and_commits_are_errors_without_effect() {
        let mut h = Harness::new(settings());
        let p = h.expect_pick(&[track(1, [0.0, 0.0, 400.0], true)]);
        let mut other = p.request;
        other.request_id += 1;
        let e = h
            .planner
            .on_pick_result(&pick_result(&other, PickOutcome::Success, ""), h.now_ns)
            .unwrap_err();
        assert!(matches!(e, PlannerError::UnexpectedResult { .. }));
        assert!(matches!(h.planner.state(), PlannerState::PickOutstanding { .. }));
        assert!(h.planner.outcome_committed(p.request.request_id).is_err());
        let mut bad = pick_result(&p.request, PickOutcome::Success, "");
        bad.outcome = 42;
        assert!(matches!(
            h.planner.on_pick_result(&bad, h.now_ns),
            Err(PlannerError::Rejected { .. })
        ));
        let s = h
            .planner
            .on_pick_result(&pick_result(&p.request, PickOutcome::Success, ""), h.now_ns)
            .unwrap();
        assert!(h.planner.outcome_committed(s.request_id + 1).is_err());
        h.planner.outcome_committed(s.request_id).unwrap();
        assert_eq!(h.planner.state(), PlannerState::Idle);
    }

    #[test]
    fn a_pick_without_result_times_out_as_unknown_and_its_spot_is_frozen() {
        let mut h = Harness::new(settings());
        let p = h.expect_pick(&[track(1, [0.0, 0.0, 400.0], true)]);
        assert_eq!(h.planner.on_tick(h.now_ns + 1_000_000_000), None);
        let s = h.planner.on_tick(h.now_ns + 121_000_000_000).expect("timed out");
        assert_eq!(s.outcome, PickOutcome::Unknown);
        assert_eq!(s.freeze.map(|f| f.reason), Some(FreezeReason::PossiblyPicked));
        assert_eq!(s.request_id, p.request.request_id);
        assert!(s.reason.contains("120000 ms"), "{}", s.reason);
        // A late result is refused: the attempt is already settled.
        assert!(h
            .planner
            .on_pick_result(&pick_result(&p.request, PickOutcome::Success, ""), h.now_ns)
            .is_err());
    }

    #[test]
    fn a_bad_entry_costs_itself_only_and_the_good_fruit_is_still_picked() {
        let mut h = Harness::new(settings());
        // Nearer than the good one: depth first would pick it if it counted.
        let mut bad = track(2, [30.0, -40.0, 300.0], true);
        bad.point_smoothed_camera_mm[0] = f32::NAN;
        let r = h.frame(&[bad, track(1, [30.0, -40.0, 420.0], true)]);
        match r.verdict {
            TrackVerdict::Pick(plan) => assert_eq!(plan.request.track_id, 1, "the good entry"),
            v => panic!("no pick of the good entry: {v:?}"),
        }
        assert_eq!(h.planner.counters().tracks_rejected, 1);
        assert_eq!(h.planner.counters().rejected, 0, "the list itself was fine");
        assert_eq!(h.planner.take_rejected_tracks(), vec![RejectReason::NonFinite]);
        assert!(h.planner.take_rejected_tracks().is_empty());
    }

    #[test]
    fn hostile_samples_are_rejected() {
        let mut h = Harness::new(settings());
        let mut a = home_state(h.now_ns);
        a.base_T_tool[0] = f64::NAN;
        assert!(h.planner.on_arm_state(&a).is_err());
        let mut l = track_list(1, h.now_ns, &[track(1, [0.0, 0.0, 400.0], true)]);
        l.count = 1000;
        assert!(h.planner.on_track_list(&l, h.now_ns).is_err());
        assert_eq!(h.planner.counters().rejected, 2);
    }
}
