//! The picking order: which candidates there are and which one goes first.

use super::Planner;
use crate::freeze::{FreezeMatch, FreezeReason, FrozenTarget};
use crate::pose;
use nalgebra::Isometry3;
use pepper_shared_types::{Track, TrackState, TRACK_FLAG_HAS_SMOOTHED_POINT};
use std::cmp::Ordering;

/// In which order candidates are picked.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PickOrder {
    /// Nearest camera depth first (the paper's strategy).
    DepthFirst,
    /// The order tracks were first detected in (ascending track id): the ablation baseline.
    DetectionOrder,
}

impl PickOrder {
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "depth_first" => Some(Self::DepthFirst),
            "detection_order" => Some(Self::DetectionOrder),
            _ => None,
        }
    }

    pub fn as_str(self) -> &'static str {
        match self {
            Self::DepthFirst => "depth_first",
            Self::DetectionOrder => "detection_order",
        }
    }
}

/// A stable, unfrozen, reachable track that could be picked now.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Candidate {
    pub track_id: u64,
    /// The smoothed junction point in the camera frame, mm.
    pub camera_mm: [f64; 3],
    /// The same point in the base frame, mm.
    pub base_mm: [f64; 3],
}

/// The picking order as a total order: depth first is camera Z ascending, then lateral distance
/// from the optical axis ascending, then track id ascending; detection order is track id
/// ascending. `total_cmp` keeps it total even for values a validator let through.
pub fn compare_candidates(order: PickOrder, a: &Candidate, b: &Candidate) -> Ordering {
    match order {
        PickOrder::DepthFirst => {
            let lateral = |c: &Candidate| c.camera_mm[0].hypot(c.camera_mm[1]);
            a.camera_mm[2]
                .total_cmp(&b.camera_mm[2])
                .then_with(|| lateral(a).total_cmp(&lateral(b)))
                .then_with(|| a.track_id.cmp(&b.track_id))
        }
        PickOrder::DetectionOrder => a.track_id.cmp(&b.track_id),
    }
}

/// The tracks of one list sorted by the freeze and candidate rules.
pub(super) struct Tracks {
    /// Stable, unfrozen, reachable tracks.
    pub(super) candidates: Vec<Candidate>,
    /// Freezes this list caused: inherited by position, or retries used up by restarts.
    pub(super) new_freezes: Vec<FrozenTarget>,
    /// Stable, unfrozen tracks outside the workspace box.
    pub(super) unreachable: u32,
    /// Unfrozen tracks not stable yet.
    pub(super) confirming: u32,
}

impl Planner {
    /// Applies the freeze and candidate rules to the valid tracks of a list seen from
    /// `base_T_camera`; freezes what they freeze.
    pub(super) fn sort_tracks(&mut self, tracks: &[&Track], base_T_camera: &Isometry3<f64>) -> Tracks {
        let mut new_freezes = Vec::new();
        let mut candidates = Vec::new();
        let mut unreachable = 0u32;
        let mut confirming = 0u32;
        for t in tracks {
            if t.flags & TRACK_FLAG_HAS_SMOOTHED_POINT == 0 || t.state != TrackState::Tracked as u32 {
                continue;
            }
            let camera_mm = t.point_smoothed_camera_mm.map(f64::from);
            let base_mm = pose::transform_point(base_T_camera, &camera_mm);
            match self.frozen.lookup(t.track_id, &base_mm) {
                FreezeMatch::ById => continue,
                FreezeMatch::ByPosition(_) => {
                    let f = FrozenTarget {
                        track_id: t.track_id,
                        position_base_mm: base_mm,
                        reason: FreezeReason::Inherited,
                    };
                    self.frozen.freeze(f);
                    self.counters.inherited_freezes += 1;
                    new_freezes.push(f);
                    continue;
                }
                FreezeMatch::NotFrozen => {}
            }
            // Attempts a restart of planning closed as aborted count too, but nobody froze the
            // target when the budget ran out that way: do it now.
            if self.retries.interrupted(t.track_id, &base_mm) > self.settings.aborted_retries {
                let f = FrozenTarget {
                    track_id: t.track_id,
                    position_base_mm: base_mm,
                    reason: FreezeReason::RetriesExhausted,
                };
                self.frozen.freeze(f);
                new_freezes.push(f);
                continue;
            }
            if !t.is_stable() {
                // A target is being confirmed: the field is not done yet.
                confirming += 1;
                continue;
            }
            if !self.settings.in_workspace(&base_mm) {
                unreachable += 1;
                continue;
            }
            candidates.push(Candidate {
                track_id: t.track_id,
                camera_mm,
                base_mm,
            });
        }
        Tracks {
            candidates,
            new_freezes,
            unreachable,
            confirming,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::harness::*;
    use super::super::*;
    use super::*;
    use crate::testkit::*;
    use pepper_shared_types::Track;

    #[test]
    fn depth_first_with_documented_tie_breaks() {
        let mut h = Harness::new(settings());
        let tracks = [
            track(1, [0.0, 0.0, 450.0], true),
            track(2, [50.0, 0.0, 400.0], true),
            track(3, [-20.0, 0.0, 400.0], true),
            track(4, [20.0, 0.0, 400.0], true),
            track(5, [0.0, 0.0, 350.0], false),
        ];
        // 5 is nearest but not stable; 2, 3, 4 tie on depth; 3 and 4 tie on lateral distance.
        let p = h.expect_pick(&tracks);
        assert_eq!(p.request.track_id, 3);
        assert_eq!(p.candidate_count, 4);
        assert_eq!(p.order_index, 1);
        assert_eq!(p.request.request_id >> 32, 3, "epoch in the high bits");
        h.finish(&p, PickOutcome::Success);
        let order: Vec<u64> = (0..3)
            .map(|_| {
                let p = h.expect_pick(&tracks);
                h.finish(&p, PickOutcome::Success);
                p.request.track_id
            })
            .collect();
        assert_eq!(order, vec![4, 2, 1]);
    }

    #[test]
    fn detection_order_ablation_picks_oldest_track_first() {
        let mut s = settings();
        s.order = PickOrder::DetectionOrder;
        let mut h = Harness::new(s);
        let p = h.expect_pick(&[
            track(9, [0.0, 0.0, 300.0], true),
            track(4, [0.0, 0.0, 500.0], true),
        ]);
        assert_eq!(p.request.track_id, 4);
    }

    #[test]
    fn picked_and_failed_targets_are_frozen_by_id_and_position() {
        let mut h = Harness::new(settings());
        let a = [0.0, 0.0, 400.0];
        let b = [100.0, 0.0, 450.0];
        let p = h.expect_pick(&[track(1, a, true), track(2, b, true)]);
        let s = h.finish(&p, PickOutcome::Failed);
        assert_eq!(s.freeze.map(|f| f.reason), Some(FreezeReason::Failed));
        // The failed fruit is still there, tracked under its old id: never again.
        let p = h.expect_pick(&[track(1, a, true), track(2, b, true)]);
        assert_eq!(p.request.track_id, 2);
        h.finish(&p, PickOutcome::Success);
        // Tracking restarted: new ids at nearly the same places inherit the freezes.
        let moved_a = [a[0] + 4.0, a[1] - 3.0, a[2] + 5.0];
        let r = h.frame(&[track(1 << 32 | 1, moved_a, true), track(1 << 32 | 2, b, true)]);
        assert_eq!(r.new_freezes.len(), 2);
        assert!(r.new_freezes.iter().all(|f| f.reason == FreezeReason::Inherited));
        assert!(matches!(r.verdict, TrackVerdict::NoCandidate { .. }));
        // An inherited id stays frozen even after drifting out of the radius.
        let far = [a[0] + 60.0, a[1], a[2]];
        let r = h.frame(&[track(1 << 32 | 1, far, true)]);
        assert!(r.new_freezes.is_empty());
        assert!(matches!(r.verdict, TrackVerdict::NoCandidate { .. }));
        // A genuinely new fruit outside the radius is a candidate.
        let p = h.expect_pick(&[track(1 << 32 | 3, [0.0, 100.0, 400.0], true)]);
        assert_eq!(p.request.track_id, 1 << 32 | 3);
    }

    #[test]
    fn aborted_targets_are_retried_once_then_frozen() {
        let mut h = Harness::new(settings());
        let t = [track(1, [0.0, 0.0, 400.0], true)];
        let p = h.expect_pick(&t);
        let s = h.finish(&p, PickOutcome::Aborted);
        assert_eq!((s.freeze, s.interruptions), (None, 1));
        let p = h.expect_pick(&t);
        assert_eq!(p.earlier_interruptions, 1);
        let s = h.finish(&p, PickOutcome::Refused);
        assert_eq!(s.freeze.map(|f| f.reason), Some(FreezeReason::RetriesExhausted));
        assert!(matches!(h.frame(&t).verdict, TrackVerdict::NoCandidate { .. }));

        let mut s = settings();
        s.aborted_retries = 0;
        let mut h = Harness::new(s);
        let p = h.expect_pick(&t);
        let s = h.finish(&p, PickOutcome::Aborted);
        assert_eq!(s.freeze.map(|f| f.reason), Some(FreezeReason::RetriesExhausted));
    }

    #[test]
    fn the_retry_budget_survives_a_restart_from_memory() {
        let cam = [0.0, 0.0, 400.0];
        let memory = PlannerMemory {
            frozen: vec![],
            interrupted: vec![(77, base_point_of(&cam))],
            attempts: 5,
        };
        let mut h = Harness::with_memory(settings(), memory);
        // Renumbered track at the aborted target: one retry left, and it is this one.
        let p = h.expect_pick(&[track(1 << 33 | 1, cam, true)]);
        assert_eq!((p.earlier_interruptions, p.order_index), (1, 6));
        let s = h.finish(&p, PickOutcome::Aborted);
        assert_eq!(s.freeze.map(|f| f.reason), Some(FreezeReason::RetriesExhausted));
    }

    #[test]
    fn a_budget_used_up_by_restarts_freezes_the_target() {
        // Two attempts closed as aborted by planning restarts; nobody froze the target.
        let cam = [0.0, 0.0, 400.0];
        let memory = PlannerMemory {
            frozen: vec![],
            interrupted: vec![(77, base_point_of(&cam)), (78, base_point_of(&cam))],
            attempts: 2,
        };
        let mut h = Harness::with_memory(settings(), memory);
        let r = h.frame(&[track(1 << 33 | 1, cam, true)]);
        assert!(matches!(r.verdict, TrackVerdict::NoCandidate { .. }), "{r:?}");
        assert_eq!(r.new_freezes.len(), 1);
        assert_eq!(r.new_freezes[0].reason, FreezeReason::RetriesExhausted);
        assert!(
            h.frame(&[track(1 << 33 | 1, cam, true)]).new_freezes.is_empty(),
            "once"
        );
    }

    #[test]
    fn unreachable_targets_are_never_requested() {
        let mut h = Harness::new(settings());
        // 900 mm deep from the initial pose is y = 1240 in the base frame, beyond the box.
        let r = h.frame(&[track(1, [0.0, 0.0, 900.0], true)]);
        assert_eq!(
            r.verdict,
            TrackVerdict::NoCandidate {
                frames_without_target: 1,
                unreachable: 1
            }
        );
    }

    fn arb_track() -> impl proptest::strategy::Strategy<Value = (Track, bool)> {
        use proptest::prelude::*;
        // Depths from a small set so that ties happen; lateral positions likewise.
        (
            prop::sample::select(vec![300.0, 350.0, 350.0, 400.0, 420.0, 500.0, 580.0]),
            prop::sample::select(vec![-120.0, -40.0, 0.0, 40.0, 120.0]),
            prop::sample::select(vec![-100.0, 0.0, 100.0]),
            any::<bool>(),
            prop::bool::weighted(0.85),
            prop::bool::weighted(0.15),
        )
            .prop_map(|(z, x, y, stable, tracked, frozen)| {
                let mut t = track(0, [x, y, z], stable);
                if !tracked {
                    t.state = TrackState::Missing as u32;
                }
                (t, frozen)
            })
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(256))]

        /// Every pick is the depth-first minimum of the stable, tracked, unfrozen candidates
        /// of its frame, and a static scene is harvested in non-decreasing depth, each
        /// candidate once.
        #[test]
        fn order_is_depth_first_among_stable_candidates(
            tracks in proptest::collection::vec(arb_track(), 0..12),
        ) {
            let mut list: Vec<Track> = Vec::new();
            let mut memory = PlannerMemory::default();
            for (i, (mut t, frozen)) in tracks.into_iter().enumerate() {
                t.track_id = 100 + i as u64;
                if frozen {
                    memory.frozen.push(FrozenTarget {
                        track_id: t.track_id,
                        // Far away, so that only the id matches.
                        position_base_mm: [5000.0, 5000.0, 5000.0],
                        reason: FreezeReason::Failed,
                    });
                }
                list.push(t);
            }
            let frozen_ids: Vec<u64> = memory.frozen.iter().map(|f| f.track_id).collect();
            let mut eligible: Vec<Candidate> = list
                .iter()
                .filter(|t| t.is_stable() && t.state == TrackState::Tracked as u32)
                .filter(|t| !frozen_ids.contains(&t.track_id))
                .map(|t| {
                    let camera_mm = t.point_smoothed_camera_mm.map(f64::from);
                    Candidate { track_id: t.track_id, camera_mm, base_mm: base_point_of(&camera_mm) }
                })
                .filter(|c| settings().in_workspace(&c.base_mm))
                .filter(|c| settings().reach.check_target(&c.base_mm).is_ok())
                .collect();
            // Two tracks at one spot: the second inherits the first's freeze once it is picked.
            let mut h = Harness::with_memory(settings(), memory);
            let mut picked_depths = Vec::new();
            let budget = settings().frames_without_targets_to_finish * CONFIRMING_BUDGET_FACTOR;
            for _ in 0..(eligible.len() + budget as usize + 5) {
                let r = h.frame(&list);
                // A reachable one within the freeze radius of one out of reach inherits its freeze.
                eligible.retain(|c| !r.new_freezes.iter().any(|f| f.track_id == c.track_id));
                match r.verdict {
                    TrackVerdict::Pick(p) => {
                        let min_z = eligible.iter().map(|c| c.camera_mm[2]).fold(f64::INFINITY, f64::min);
                        proptest::prop_assert!((p.camera_point_mm[2] - min_z).abs() < 1e-9,
                            "picked z {} but {} was available", p.camera_point_mm[2], min_z);
                        let best = eligible.iter().min_by(|a, b| compare_candidates(PickOrder::DepthFirst, a, b)).unwrap();
                        proptest::prop_assert_eq!(p.request.track_id, best.track_id);
                        picked_depths.push(p.camera_point_mm[2]);
                        let s = h.finish(&p, PickOutcome::Success);
                        // Drop the picked one and every candidate that inherits its freeze.
                        let at = s.freeze.unwrap().position_base_mm;
                        eligible.retain(|c| c.track_id != p.request.track_id
                            && crate::freeze::distance_mm(&c.base_mm, &at) > h.planner.settings().freeze_radius_mm);
                    }
                    // Three out of reach in one list hold the reachable ones back by a list.
                    TrackVerdict::NoCandidate { .. } => proptest::prop_assert!(eligible.is_empty() || !r.unreachable.is_empty()),
                    TrackVerdict::Complete { .. } => break,
                    TrackVerdict::Ignored(why) => proptest::prop_assert!(false, "ignored: {:?}", why),
                }
            }
            proptest::prop_assert!(h.planner.is_complete());
            proptest::prop_assert!(eligible.is_empty());
            proptest::prop_assert!(picked_depths.windows(2).all(|w| w[0] <= w[1]), "{:?}", picked_depths);
        }
    }
}
