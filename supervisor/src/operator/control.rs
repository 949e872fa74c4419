//! What the operator's start / pause / stop buttons do, as a small state machine over the arm
//! state and the supervisor status. The caller publishes the safety commands it returns.
//!
//! - stop: `SafeStop` at once (hwio sends StopMotion, stops the end-effector keeping its grip,
//!   aborts the pick in progress).
//! - pause: the pick in progress finishes; `SafeStop` goes out once the arm is idle at home, so
//!   no new pick starts (planning only asks an idle arm, and hwio refuses picks while stopped).
//! - start: `Resume` (hwio returns home at reduced speed, then accepts picks); refused while a
//!   stage is not healthy, since then the supervisor's own safe stop must hold.
//!
//! The operator's hold outlasts the supervisor's: if the supervisor resumes after a stage
//! recovered while the operator has the arm stopped or paused, the stop is sent again.

use pepper_shared_types::{ArmState, PickPhase, SafetyCommandKind};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Action {
    Start,
    Pause,
    Stop,
}

impl Action {
    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "start" => Some(Action::Start),
            "pause" => Some(Action::Pause),
            "stop" => Some(Action::Stop),
            _ => None,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Harvesting (or waiting for fruit); the operator holds nothing.
    Running,
    /// Pause asked; waiting for the pick in progress to end.
    PausePending,
    /// Paused between picks (the arm is in safe stop at home).
    Paused,
    /// Stopped by the operator (safe stop, wherever the arm was).
    Stopped,
}

impl Mode {
    pub fn name(self) -> &'static str {
        match self {
            Mode::Running => "running",
            Mode::PausePending => "pausing",
            Mode::Paused => "paused",
            Mode::Stopped => "stopped",
        }
    }
    fn holds(self) -> bool {
        matches!(self, Mode::Paused | Mode::Stopped)
    }
}

/// Why an action was refused (HTTP 409).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Conflict(pub String);

#[derive(Debug, Clone)]
pub struct Control {
    mode: Mode,
}

impl Default for Control {
    fn default() -> Self {
        Self { mode: Mode::Running }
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
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// Applies a button press; returns the commands to publish.
    pub fn act(
        &mut self,
        action: Action,
        arm: Option<&ArmState>,
        all_healthy: bool,
    ) -> Result<Vec<SafetyCommandKind>, Conflict> {
        match action {
            Action::Stop => {
                self.mode = Mode::Stopped;
                Ok(vec![SafetyCommandKind::SafeStop])
            }
            Action::Pause => match self.mode {
                Mode::Stopped => Err(Conflict("the arm is stopped: start first".into())),
                Mode::Paused | Mode::PausePending => Ok(vec![]),
                Mode::Running => {
                    self.mode = Mode::PausePending;
                    Ok(self.on_arm_state(arm))
                }
            },
            Action::Start => {
                if !all_healthy {
                    return Err(Conflict(
                        "not every stage is healthy: the supervisor holds the safe state".into(),
                    ));
                }
                self.mode = Mode::Running;
                Ok(vec![SafetyCommandKind::Resume])
            }
        }
    }

    /// Call with every new arm state: a pending pause takes hold once the arm is idle.
    pub fn on_arm_state(&mut self, arm: Option<&ArmState>) -> Vec<SafetyCommandKind> {
        if self.mode == Mode::PausePending && arm_idle(arm) {
            self.mode = Mode::Paused;
            return vec![SafetyCommandKind::SafeStop];
        }
        vec![]
    }

    /// Call with every safety command someone else (the supervisor) published.
    pub fn on_foreign_command(&mut self, kind: SafetyCommandKind) -> Vec<SafetyCommandKind> {
        if kind == SafetyCommandKind::Resume && self.mode.holds() {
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
            c.act(Action::Stop, Some(&busy), true),
            Ok(vec![SafetyCommandKind::SafeStop])
        );
        assert_eq!(c.mode(), Mode::Stopped);
        assert!(c.act(Action::Pause, Some(&busy), true).is_err());
        assert!(
            c.act(Action::Start, None, false).is_err(),
            "no resume over the supervisor's own stop"
        );
        assert_eq!(c.mode(), Mode::Stopped);
        assert_eq!(
            c.act(Action::Start, None, true),
            Ok(vec![SafetyCommandKind::Resume])
        );
        assert_eq!(c.mode(), Mode::Running);
    }

    #[test]
    fn pause_waits_for_the_pick_to_end() {
        let mut c = Control::default();
        let busy = arm(PickPhase::CutAndGrip, true);
        assert_eq!(c.act(Action::Pause, Some(&busy), true), Ok(vec![]));
        assert_eq!(c.mode(), Mode::PausePending);
        assert_eq!(c.on_arm_state(Some(&arm(PickPhase::ReturnHome, true))), vec![]);
        assert_eq!(
            c.on_arm_state(Some(&arm(PickPhase::Idle, false))),
            vec![SafetyCommandKind::SafeStop]
        );
        assert_eq!(c.mode(), Mode::Paused);
        assert_eq!(
            c.on_arm_state(Some(&arm(PickPhase::Idle, false))),
            vec![],
            "sent once"
        );
        assert_eq!(
            c.act(Action::Pause, None, true),
            Ok(vec![]),
            "pausing again is a no-op"
        );
    }

    #[test]
    fn pause_of_an_idle_arm_takes_hold_at_once() {
        let mut c = Control::default();
        assert_eq!(
            c.act(Action::Pause, Some(&arm(PickPhase::Idle, false)), true),
            Ok(vec![SafetyCommandKind::SafeStop])
        );
        assert_eq!(c.mode(), Mode::Paused);
    }

    #[test]
    fn the_operator_hold_outlasts_a_supervisor_resume() {
        let mut c = Control::default();
        assert_eq!(c.on_foreign_command(SafetyCommandKind::Resume), vec![]);
        c.act(Action::Stop, None, true).expect("stop");
        assert_eq!(
            c.on_foreign_command(SafetyCommandKind::Resume),
            vec![SafetyCommandKind::SafeStop]
        );
        assert_eq!(c.on_foreign_command(SafetyCommandKind::SafeStop), vec![]);
    }

    #[test]
    fn action_names() {
        assert_eq!(Action::from_name("stop"), Some(Action::Stop));
        assert_eq!(Action::from_name("STOP"), None);
        assert_eq!(Action::from_name("reboot"), None);
    }
}
