//! Recovery: bringing the arm home from wherever a safe stop, a fault or a restart left it,
//! finishing the pick it interrupted (docs/hwio.md, "Recovery").
//!
//! On every Resume (and so on every start that found the arm away from home, a fruit in the
//! jaws or a pick open in the journal), at the recovery speed:
//!
//! 1. a close that was cut short is finished (the peduncle may be half cut);
//! 2. a tool inside the canopy (stopped during the advance, the close or the retreat) first
//!    backs out along the approach axis to the pick's approach point P, the way it came in;
//! 3. a fruit in the jaws is deposited: MoveJ to the unload point, release;
//! 4. MoveJ to the initial pose.
//!
//! The interrupted pick then ends as `Success` when its fruit reached the basket (now or
//! before the stop) and `Aborted` otherwise. Every motion is checked against the workspace box
//! and the controller's IK first, like the cycle's; a stop during the recovery leaves the pick
//! open for the next Resume, which starts again from wherever the arm stands.

use crate::effector::BoardState;
use crate::fr5::{MotionEnd, Pose6};
use crate::pick::{dist, ArmPort, CycleStep, GripperPort, PickGeometry};
use pepper_shared_types::{PickOutcome, PickPhase};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// A pick a stop or a death interrupted: from the worker's memory or from the journal.
#[derive(Debug, Clone, PartialEq)]
pub struct Interrupted {
    pub request_id: u64,
    pub target_mm: [f64; 3],
    /// The last phase that began.
    pub last_phase: Option<PickPhase>,
    /// A close gripped; and the fruit was released after it.
    pub gripped: bool,
    pub released: bool,
    /// Why the cycle stopped (kept in the outcome's reason).
    pub why: String,
}

/// Speed and limits of the recovery motions.
#[derive(Debug, Clone)]
pub struct RecoverySettings {
    pub speed_percent: f64,
    /// For one motion, already divided by the emulator's time scale.
    pub motion_timeout: Duration,
    pub arrival_tolerance_mm: f64,
}

/// What the recovery did.
#[derive(Debug, Clone, PartialEq)]
pub struct Recovered {
    /// The interrupted pick's end (None: there was none).
    pub outcome: Option<(PickOutcome, String)>,
    /// A fruit went from the jaws into the basket.
    pub deposited: bool,
}

/// Where the arm and the jaws were found (for the log).
#[derive(Debug, Clone, PartialEq)]
pub struct Found {
    pub pose: Pose6,
    pub from_home_mm: f64,
    pub board: BoardState,
    pub width_mm: f64,
}

impl Found {
    pub fn describe(&self) -> String {
        format!(
            "the arm at ({:.0}, {:.0}, {:.0}) mm, {:.0} mm from the initial pose; the jaws {} at {:.1} mm",
            self.pose[0],
            self.pose[1],
            self.pose[2],
            self.from_home_mm,
            self.board.as_str(),
            self.width_mm
        )
    }
}

/// The tool is on the approach line (and so among the leaves) within this much of it, mm.
const BACK_OUT_MAX_OFF_LINE_MM: f64 = 40.0;

/// Distance of `p` from the segment `a`-`b` (positions only), mm.
fn dist_to_segment(p: &Pose6, a: &Pose6, b: &Pose6) -> f64 {
    let d = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
    let w = [p[0] - a[0], p[1] - a[1], p[2] - a[2]];
    let len2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
    let t = if len2 > 0.0 {
        ((w[0] * d[0] + w[1] * d[1] + w[2] * d[2]) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    // The nearest point of the segment; `dist` reads positions only.
    let q = [a[0] + t * d[0], a[1] + t * d[1], a[2] + t * d[2], 0.0, 0.0, 0.0];
    dist(p, &q)
}

/// Phases in which the tool is among the leaves: the way out is back along the approach axis.
pub fn phase_in_canopy(p: Option<PickPhase>) -> bool {
    matches!(
        p,
        Some(PickPhase::Advance | PickPhase::CutAndGrip | PickPhase::Retreat)
    )
}

/// Looks at the arm and the board without moving anything.
pub fn look(
    geometry: &PickGeometry,
    arm: &mut dyn ArmPort,
    gripper: &mut dyn GripperPort,
) -> Result<Found, String> {
    let pose = arm.tcp_pose().map_err(|e| format!("arm pose: {e}"))?;
    let board = gripper
        .status()
        .map_err(|e| format!("end-effector status: {e}"))?;
    Ok(Found {
        pose,
        from_home_mm: dist(&pose, &geometry.initial_pose),
        board: board.state,
        width_mm: board.width_mm,
    })
}

/// One checked motion at the recovery speed.
fn go(
    geometry: &PickGeometry,
    s: &RecoverySettings,
    arm: &mut dyn ArmPort,
    linear: bool,
    pose: &Pose6,
    which: &str,
    abort: &AtomicBool,
) -> Result<(), String> {
    if abort.load(Ordering::SeqCst) {
        return Err(format!("safety stop before the move {which}"));
    }
    if !geometry.inside(&pose[..3]) {
        return Err(format!("{which} lies outside the workspace box"));
    }
    let joints = arm.inverse_kin(pose).map_err(|e| format!("{which}: IK: {e}"))?;
    let sent = if linear {
        arm.move_l(&joints, pose, 0.0)
    } else {
        arm.move_j(&joints, pose)
    };
    sent.map_err(|e| format!("{which}: {e}"))?;
    match arm.wait_done(s.motion_timeout, abort) {
        Ok(MotionEnd::Done) => {}
        Ok(MotionEnd::Aborted) => return Err(format!("safety stop during the move {which}")),
        Err(e) => {
            let _ = arm.stop();
            return Err(format!("{which}: {e}"));
        }
    }
    let at = arm.tcp_pose().map_err(|e| format!("{which}: {e}"))?;
    let off = dist(&at, pose);
    if off > s.arrival_tolerance_mm {
        return Err(format!("{which}: stopped {off:.1} mm from the target"));
    }
    Ok(())
}

/// Brings the arm home, finishing `interrupted` (see the module comment). `on_step` hears each
/// phase and jaw change before it happens (hwio journals them).
pub fn recover(
    geometry: &PickGeometry,
    s: &RecoverySettings,
    arm: &mut dyn ArmPort,
    gripper: &mut dyn GripperPort,
    interrupted: Option<&Interrupted>,
    abort: &AtomicBool,
    on_step: &mut dyn FnMut(CycleStep),
) -> Result<Recovered, String> {
    arm.check_ready().map_err(|e| format!("arm not ready: {e}"))?;
    let found = look(geometry, arm, gripper)?;
    let phase = interrupted.and_then(|i| i.last_phase);
    match interrupted {
        Some(i) => log::info!(
            "recovery of pick {} (interrupted in {}: {}): {}",
            pepper_shared_types::PickId(i.request_id),
            phase.map_or("no phase", |p| crate::journal::phase_word(p)),
            i.why,
            found.describe()
        ),
        None => log::info!("recovery: {}", found.describe()),
    }
    arm.prepare(s.speed_percent)
        .map_err(|e| format!("arm not ready: {e}"))?;
    let plan = interrupted.and_then(|i| geometry.plan(i.target_mm).ok());
    let mut holding = found.board == BoardState::Holding;
    let board_held = holding;
    let eff = |e: crate::effector::EffectorError| format!("end-effector: {e}");
    // A close cut short, with the jaws still at the junction: finish the cut.
    if phase == Some(PickPhase::CutAndGrip)
        && matches!(found.board, BoardState::Stopped | BoardState::Closing)
        && plan.is_some_and(|p| dist(&found.pose, &p.grip) <= 10.0)
    {
        log::info!("recovery: the close was cut short at the junction: closing again");
        on_step(CycleStep::Phase(PickPhase::CutAndGrip));
        if gripper.close(abort).map_err(eff)?.gripped {
            holding = true;
            on_step(CycleStep::Jaws { holding: true });
        }
    }
    if phase_in_canopy(phase) {
        // Only where the arm still stands on the approach line: the retreat blends into the move
        // to the basket, so a pick stopped "in retreat" may have its tool well past P already,
        // where a straight line back to P runs through the arm's inner limit.
        if let Some(p) =
            plan.filter(|p| dist_to_segment(&found.pose, &p.approach, &p.grip) <= BACK_OUT_MAX_OFF_LINE_MM)
        {
            log::info!("recovery: backing out along the approach axis to P");
            on_step(CycleStep::Phase(PickPhase::Retreat));
            go(geometry, s, arm, true, &p.approach, "back to P", abort)?;
        }
    }
    let mut deposited = false;
    if holding {
        log::info!("recovery: a fruit is in the jaws: depositing it in the basket");
        on_step(CycleStep::Phase(PickPhase::MoveToUnload));
        go(
            geometry,
            s,
            arm,
            false,
            &geometry.unload_pose(),
            "to the unload point",
            abort,
        )?;
        on_step(CycleStep::Phase(PickPhase::Release));
        gripper.release(abort).map_err(eff)?;
        deposited = true;
        on_step(CycleStep::Jaws { holding: false });
    }
    log::info!(
        "recovery: returning to the initial pose at {:.0} %",
        s.speed_percent
    );
    on_step(CycleStep::Phase(PickPhase::ReturnHome));
    go(geometry, s, arm, false, &geometry.initial_pose, "home", abort)?;
    let outcome = interrupted.map(|i| {
        // Released before the stop (at the unload point: the release began there), or now.
        let released_before = i.gripped
            && !board_held
            && (i.released || matches!(phase, Some(PickPhase::Release | PickPhase::ReturnHome)));
        if deposited || released_before {
            (
                PickOutcome::Success,
                format!("in the basket (recovered after: {})", i.why),
            )
        } else {
            (
                PickOutcome::Aborted,
                format!("{}; recovered with nothing in the jaws", i.why),
            )
        }
    });
    Ok(Recovered { outcome, deposited })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::effector::{CloseReport, EffectorError, EffectorStatus};
    use crate::fr5::{Fr5Error, Joints6};

    /// An arm that goes wherever it is sent at once and records the moves.
    struct Arm {
        at: Pose6,
        moves: Vec<(bool, Pose6)>,
        prepared: Vec<f64>,
    }

    impl ArmPort for Arm {
        fn prepare(&mut self, speed: f64) -> Result<(), Fr5Error> {
            self.prepared.push(speed);
            Ok(())
        }
        fn check_ready(&mut self) -> Result<(), Fr5Error> {
            Ok(())
        }
        fn inverse_kin(&mut self, _: &Pose6) -> Result<Joints6, Fr5Error> {
            Ok([0.0; 6])
        }
        fn move_j(&mut self, _: &Joints6, p: &Pose6) -> Result<(), Fr5Error> {
            self.moves.push((false, *p));
            self.at = *p;
            Ok(())
        }
        fn move_l(&mut self, _: &Joints6, p: &Pose6, _: f64) -> Result<(), Fr5Error> {
            self.moves.push((true, *p));
            self.at = *p;
            Ok(())
        }
        fn wait_done(&mut self, _: Duration, _: &AtomicBool) -> Result<MotionEnd, Fr5Error> {
            Ok(MotionEnd::Done)
        }
        fn tcp_pose(&mut self) -> Result<Pose6, Fr5Error> {
            Ok(self.at)
        }
        fn stop(&mut self) -> Result<(), Fr5Error> {
            Ok(())
        }
    }

    struct Jaws {
        state: BoardState,
        /// A close grips.
        fruit_there: bool,
        log: Vec<&'static str>,
    }

    impl GripperPort for Jaws {
        fn open(&mut self, _: f64, _: &AtomicBool) -> Result<f64, EffectorError> {
            self.log.push("open");
            Ok(25.0)
        }
        fn close(&mut self, _: &AtomicBool) -> Result<CloseReport, EffectorError> {
            self.log.push("close");
            self.state = if self.fruit_there {
                BoardState::Holding
            } else {
                BoardState::Closed
            };
            Ok(CloseReport {
                width_mm: 6.0,
                gripped: self.fruit_there,
            })
        }
        fn release(&mut self, _: &AtomicBool) -> Result<f64, EffectorError> {
            self.log.push("release");
            self.state = BoardState::Open;
            Ok(40.0)
        }
        fn stop(&mut self) -> Result<f64, EffectorError> {
            Ok(6.0)
        }
        fn status(&mut self) -> Result<EffectorStatus, EffectorError> {
            Ok(EffectorStatus {
                width_mm: 6.0,
                state: self.state,
                fault: 0,
            })
        }
    }

    fn settings() -> RecoverySettings {
        RecoverySettings {
            speed_percent: 15.0,
            motion_timeout: Duration::from_secs(1),
            arrival_tolerance_mm: 3.0,
        }
    }

    fn geometry() -> PickGeometry {
        PickGeometry::from_config(&pepper_config::ArmConfig::default())
    }

    const TARGET: [f64; 3] = [150.0, 600.0, 400.0];

    fn interrupted(phase: PickPhase, gripped: bool, released: bool) -> Interrupted {
        Interrupted {
            request_id: 9,
            target_mm: TARGET,
            last_phase: Some(phase),
            gripped,
            released,
            why: "safety stop".into(),
        }
    }

    fn run(
        at: Pose6,
        board: BoardState,
        fruit_there: bool,
        i: Option<&Interrupted>,
    ) -> (Result<Recovered, String>, Arm, Jaws, Vec<CycleStep>) {
        let g = geometry();
        let mut arm = Arm {
            at,
            moves: Vec::new(),
            prepared: Vec::new(),
        };
        let mut jaws = Jaws {
            state: board,
            fruit_there,
            log: Vec::new(),
        };
        let mut steps = Vec::new();
        let r = recover(
            &g,
            &settings(),
            &mut arm,
            &mut jaws,
            i,
            &AtomicBool::new(false),
            &mut |s| steps.push(s),
        );
        (r, arm, jaws, steps)
    }

    #[test]
    fn a_fruit_held_in_the_canopy_is_backed_out_deposited_and_counted() {
        let g = geometry();
        let plan = g.plan(TARGET).unwrap();
        // Stopped during the retreat, halfway between the junction and P, holding the fruit.
        let mut at = plan.grip;
        at[1] -= 50.0;
        let i = interrupted(PickPhase::Retreat, true, false);
        let (r, arm, jaws, steps) = run(at, BoardState::Holding, true, Some(&i));
        let r = r.unwrap();
        assert!(r.deposited);
        assert_eq!(r.outcome.as_ref().map(|o| o.0), Some(PickOutcome::Success));
        let kinds: Vec<(bool, [f64; 3])> = arm.moves.iter().map(|(l, p)| (*l, [p[0], p[1], p[2]])).collect();
        assert_eq!(
            kinds,
            vec![
                (true, [plan.approach[0], plan.approach[1], plan.approach[2]]),
                // Above the basket centre: the cycle's release point depends on P (issue 16).
                (
                    false,
                    [g.unload_pose()[0], g.unload_pose()[1], g.unload_pose()[2]]
                ),
                (false, [plan.home[0], plan.home[1], plan.home[2]]),
            ],
            "linear back to P, then the unload point, then home"
        );
        assert_eq!(arm.prepared, vec![15.0], "the recovery speed");
        assert_eq!(jaws.log, vec!["release"]);
        assert!(steps.contains(&CycleStep::Jaws { holding: false }));
    }

    #[test]
    fn a_pick_stopped_in_a_blended_retreat_past_p_goes_to_the_basket_without_backing_out() {
        let g = geometry();
        let plan = g.plan(TARGET).unwrap();
        // The retreat handed over to the move to the basket: the tool is near the basket,
        // the journal still says retreat.
        let mut at = g.unload_pose();
        at[0] += 40.0;
        at[1] += 15.0;
        let i = interrupted(PickPhase::Retreat, true, false);
        let (r, arm, _, _) = run(at, BoardState::Holding, true, Some(&i));
        assert!(r.unwrap().deposited);
        assert!(
            arm.moves.iter().all(|(linear, _)| !linear),
            "no straight back-out: {:?}",
            arm.moves
        );
        assert_eq!(arm.moves.len(), 2, "the unload point, then home");
        assert!(dist(&arm.moves[1].1, &plan.home) < 1e-9);
    }

    #[test]
    fn a_close_cut_short_is_finished_then_deposited() {
        let plan = geometry().plan(TARGET).unwrap();
        let i = interrupted(PickPhase::CutAndGrip, false, false);
        let (r, _, jaws, _) = run(plan.grip, BoardState::Stopped, true, Some(&i));
        let r = r.unwrap();
        assert_eq!(jaws.log, vec!["close", "release"]);
        assert_eq!(r.outcome.map(|o| o.0), Some(PickOutcome::Success));
    }

    #[test]
    fn empty_jaws_go_home_and_the_pick_is_aborted() {
        let plan = geometry().plan(TARGET).unwrap();
        let mut at = plan.approach;
        at[1] += 40.0;
        let i = interrupted(PickPhase::Advance, false, false);
        let (r, arm, jaws, _) = run(at, BoardState::Open, false, Some(&i));
        let r = r.unwrap();
        assert!(!r.deposited && jaws.log.is_empty());
        let (o, why) = r.outcome.unwrap();
        assert_eq!(o, PickOutcome::Aborted);
        assert!(why.contains("nothing in the jaws"), "{why}");
        assert_eq!(arm.moves.len(), 2, "back to P, then home");
        assert!(arm.moves[0].0, "the way back from the canopy is linear");
    }

    #[test]
    fn a_fruit_released_before_the_stop_counts_and_no_pick_just_goes_home() {
        let g = geometry();
        let i = interrupted(PickPhase::ReturnHome, true, true);
        let (r, arm, _, _) = run(g.unload_pose(), BoardState::Open, false, Some(&i));
        assert_eq!(r.unwrap().outcome.map(|o| o.0), Some(PickOutcome::Success));
        assert_eq!(arm.moves.len(), 1);
        // No pick on record and nothing held: straight home.
        let (r, arm, _, _) = run(g.unload_pose(), BoardState::Open, false, None);
        assert_eq!(
            r.unwrap(),
            Recovered {
                outcome: None,
                deposited: false
            }
        );
        assert_eq!(arm.moves.len(), 1);
        // No pick on record but a fruit in the jaws: deposited all the same.
        let (r, arm, _, _) = run(g.unload_pose(), BoardState::Holding, true, None);
        assert!(r.unwrap().deposited);
        assert_eq!(arm.moves.len(), 2);
    }

    #[test]
    fn a_stop_during_the_recovery_leaves_it_unfinished() {
        let g = geometry();
        let mut arm = Arm {
            at: g.unload_pose(),
            moves: Vec::new(),
            prepared: Vec::new(),
        };
        let mut jaws = Jaws {
            state: BoardState::Holding,
            fruit_there: true,
            log: Vec::new(),
        };
        let r = recover(
            &g,
            &settings(),
            &mut arm,
            &mut jaws,
            None,
            &AtomicBool::new(true),
            &mut |_| {},
        );
        assert!(r.unwrap_err().contains("safety stop"));
        assert!(arm.moves.is_empty());
    }
}
