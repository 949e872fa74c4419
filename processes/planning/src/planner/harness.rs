//! Drives a planner with the arm at home, for the unit tests of the state machine and the
//! ordering rules.

use super::*;
use crate::testkit::*;
use pepper_shared_types::Track;

pub(super) const FRAME_NS: u64 = 33_000_000;

/// Drives a planner with the arm at home, one arm state before each frame.
pub(super) struct Harness {
    pub(super) planner: Planner,
    pub(super) now_ns: u64,
    sequence: u64,
}

impl Harness {
    pub(super) fn new(settings: PlannerSettings) -> Self {
        Self::with_memory(settings, PlannerMemory::default())
    }

    pub(super) fn with_memory(settings: PlannerSettings, memory: PlannerMemory) -> Self {
        let mut h = Self {
            planner: Planner::new(settings, memory, 3),
            now_ns: 1_000_000_000,
            sequence: 0,
        };
        h.planner.on_arm_state(&home_state(h.now_ns)).unwrap();
        h
    }

    pub(super) fn frame(&mut self, tracks: &[Track]) -> TrackReport {
        self.now_ns += FRAME_NS;
        self.sequence += 1;
        self.planner.on_arm_state(&home_state(self.now_ns)).unwrap();
        let list = track_list(self.sequence, self.now_ns, tracks);
        self.planner
            .on_track_list(&list, self.now_ns + 1_000_000)
            .unwrap()
    }

    pub(super) fn expect_pick(&mut self, tracks: &[Track]) -> PickPlan {
        match self.frame(tracks).verdict {
            TrackVerdict::Pick(p) => p,
            v => panic!("expected a pick, got {v:?}"),
        }
    }

    /// Moves the arm away and back, then answers the pick and commits.
    pub(super) fn finish(&mut self, plan: &PickPlan, outcome: PickOutcome) -> Settlement {
        for _ in 0..3 {
            self.now_ns += FRAME_NS;
            self.planner.on_arm_state(&moving_state(self.now_ns)).unwrap();
        }
        self.now_ns += FRAME_NS;
        self.planner.on_arm_state(&home_state(self.now_ns)).unwrap();
        let s = self
            .planner
            .on_pick_result(&pick_result(&plan.request, outcome, "test"), self.now_ns)
            .unwrap();
        self.planner.outcome_committed(s.request_id).unwrap();
        s
    }
}
