//! What the operator's start / pause / stop buttons do, as a small state machine over the arm
//! state and the supervisor's health. The supervisor answers the page's requests with it and
//! publishes the safety commands it returns (docs/operator.md).
//!
//! - stop: `SafeStop` at once (hwio sends StopMotion, stops the end-effector keeping its grip,
//!   aborts the pick in progress).
//! - pause: the pick in progress finishes; `SafeStop` goes out once the arm is idle at home, so
//!   no new pick starts (planning only asks an idle arm, and hwio refuses picks while stopped).
//! - start: `Resume` (hwio returns home at reduced speed, then accepts picks); refused while a
//!   stage is not healthy, since then the supervisor's own safe stop must hold.
//!
//! The operator's hold outlasts the supervisor's: while the operator holds the arm stopped or
//! paused, the supervisor does not resume after a stage recovered ([`Control::holds`]).

use pepper_shared_types::{ArmState, OperatorAction, OperatorMode, PickPhase, SafetyCommandKind};

/// Why an action was refused (HTTP 409 on the page).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Conflict(pub String);

#[derive(Debug, Clone)]
pub struct Control {
    mode: OperatorMode,
}

impl Default for Control {
    fn default() -> Self {
        Self {
            mode: OperatorMode::Running,
        }
    }
}

/// Whether the arm is between picks, so a pause can take hold without cutting a cycle short.
pub fn arm_idle(arm: Option<&ArmState>) -> bool {
    match arm {
        // No arm in this graph (or none heard yet): nothing to wait for.
        None => true,
        Some(a) => {
            !crate::safety::pick_in_progress(a) || PickPhase::from_u32(a.phase) == Some(PickPhase::SafeStop)
        }
    }
}

impl Control {
    pub fn mode(&self) -> OperatorMode {
        self.mode
    }

    /// Whether the operator holds the arm stopped (the supervisor must not resume it).
    pub fn holds(&self) -> bool {
        self.mode.holds()
    }

    /// Applies a button press; returns the commands to publish.
    pub fn act(
        &mut self,
        action: OperatorAction,
        arm: Option<&ArmState>,
        all_healthy: bool,
    ) -> Result<Vec<SafetyCommandKind>, Conflict> {
        match action {
            OperatorAction::Stop => {
                self.mode = OperatorMode::Stopped;
                Ok(vec![SafetyCommandKind::SafeStop])
            }
            OperatorAction::Pause => match self.mode {
                OperatorMode::Stopped => Err(Conflict("the arm is stopped: start first".into())),
                OperatorMode::Paused | OperatorMode::Pausing => Ok(vec![]),
                OperatorMode::Running => {
                    self.mode = OperatorMode::Pausing;
                    Ok(self.on_arm_state(arm))
                }
            },
            OperatorAction::Start => {
                if !all_healthy {
                    return Err(Conflict(
                        "not every stage is healthy: the supervisor holds the safe state".into(),
                    ));
                }
                self.mode = OperatorMode::Running;
                Ok(vec![SafetyCommandKind::Resume])
            }
        }
    }

    /// Call with every new arm state: a pending pause takes hold once the arm is idle.
    pub fn on_arm_state(&mut self, arm: Option<&ArmState>) -> Vec<SafetyCommandKind> {
        if self.mode == OperatorMode::Pausing && arm_idle(arm) {
            self.mode = OperatorMode::Paused;
            return vec![SafetyCommandKind::SafeStop];
        }
        vec![]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bytemuck::Zeroable;
    use pepper_shared_types::{ARM_FLAG_PICK_IN_PROGRESS, FORMAT_VERSION};

    fn arm(phase: PickPhase, picking: bool) -> ArmState {
        let mut a = ArmState::zeroed();
        a.format_version = FORMAT_VERSION;
        a.phase = phase as u32;
        if picking {
            a.flags = ARM_FLAG_PICK_IN_PROGRESS;
            a.pick_request_id = 5;
        }
        a
    }

    #[test]
    fn stop_is_immediate_and_start_resumes() {
        let mut c = Control::default();
        let busy = arm(PickPhase::Advance, true);
        assert_eq!(
            c.act(OperatorAction::Stop, Some(&busy), true),
            Ok(vec![SafetyCommandKind::SafeStop])
        );
        assert_eq!(c.mode(), OperatorMode::Stopped);
        assert!(c.holds(), "the operator's stop outlasts a supervisor resume");
        assert!(c.act(OperatorAction::Pause, Some(&busy), true).is_err());
        assert!(
            c.act(OperatorAction::Start, None, false).is_err(),
            "no resume over the supervisor's own stop"
        );
        assert_eq!(c.mode(), OperatorMode::Stopped);
        assert_eq!(
            c.act(OperatorAction::Start, None, true),
            Ok(vec![SafetyCommandKind::Resume])
        );
        assert_eq!(c.mode(), OperatorMode::Running);
        assert!(!c.holds());
    }

    #[test]
    fn pause_waits_for_the_pick_to_end() {
        let mut c = Control::default();
        let busy = arm(PickPhase::CutAndGrip, true);
        assert_eq!(c.act(OperatorAction::Pause, Some(&busy), true), Ok(vec![]));
        assert_eq!(c.mode(), OperatorMode::Pausing);
        assert!(!c.holds(), "a pending pause lets the pick finish");
        assert_eq!(c.on_arm_state(Some(&arm(PickPhase::ReturnHome, true))), vec![]);
        assert_eq!(
            c.on_arm_state(Some(&arm(PickPhase::Idle, false))),
            vec![SafetyCommandKind::SafeStop]
        );
        assert_eq!(c.mode(), OperatorMode::Paused);
        assert_eq!(
            c.on_arm_state(Some(&arm(PickPhase::Idle, false))),
            vec![],
            "sent once"
        );
        assert_eq!(
            c.act(OperatorAction::Pause, None, true),
            Ok(vec![]),
            "pausing again is a no-op"
        );
    }

    #[test]
    fn pause_of_an_idle_arm_takes_hold_at_once() {
        let mut c = Control::default();
        assert_eq!(
            c.act(OperatorAction::Pause, Some(&arm(PickPhase::Idle, false)), true),
            Ok(vec![SafetyCommandKind::SafeStop])
        );
        assert_eq!(c.mode(), OperatorMode::Paused);
    }
}
