//! The operator page's buttons, as requests to the supervisor (service
//! [`crate::operator_control`], request-response): the page (`pepper-operator`, the process
//! that faces the network) asks, the supervisor decides and publishes the safety commands.

use crate::{read_text, write_text, RejectReason, FORMAT_VERSION};
use bytemuck::{Pod, Zeroable};
use iceoryx2::prelude::ZeroCopySend;

/// A button of the page.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum OperatorAction {
    /// `Resume`: harvest (refused while a stage is not healthy).
    Start = 1,
    /// Let the pick in progress finish, then hold the arm stopped at home.
    Pause = 2,
    /// `SafeStop` at once.
    Stop = 3,
}

impl OperatorAction {
    pub fn from_u32(v: u32) -> Option<Self> {
        [Self::Start, Self::Pause, Self::Stop]
            .into_iter()
            .find(|a| *a as u32 == v)
    }
    pub fn from_name(name: &str) -> Option<Self> {
        [Self::Start, Self::Pause, Self::Stop]
            .into_iter()
            .find(|a| a.name() == name)
    }
    pub fn name(self) -> &'static str {
        match self {
            Self::Start => "start",
            Self::Pause => "pause",
            Self::Stop => "stop",
        }
    }
}

/// What the operator holds (published in [`crate::SupervisorStatus::operator_mode`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum OperatorMode {
    /// Harvesting (or waiting for fruit); the operator holds nothing.
    Running = 0,
    /// Pause asked; waiting for the pick in progress to end.
    Pausing = 1,
    /// Paused between picks (the arm is in safe stop at home).
    Paused = 2,
    /// Stopped by the operator (safe stop, wherever the arm was).
    Stopped = 3,
}

impl OperatorMode {
    pub fn from_u32(v: u32) -> Option<Self> {
        [Self::Running, Self::Pausing, Self::Paused, Self::Stopped]
            .into_iter()
            .find(|m| *m as u32 == v)
    }
    pub fn name(self) -> &'static str {
        match self {
            Self::Running => "running",
            Self::Pausing => "pausing",
            Self::Paused => "paused",
            Self::Stopped => "stopped",
        }
    }
    /// Whether the operator holds the arm stopped (a supervisor resume must not release it).
    pub fn holds(self) -> bool {
        matches!(self, Self::Paused | Self::Stopped)
    }
}

/// One button press, sent by the page after it checked the token.
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct OperatorRequest {
    pub format_version: u32,
    /// An [`OperatorAction`] value.
    pub action: u32,
    /// Chosen by the page; echoed in the reply.
    pub request_id: u64,
    pub issued_time_ns: u64,
}

impl OperatorRequest {
    pub fn new(action: OperatorAction, request_id: u64, issued_time_ns: u64) -> Self {
        Self {
            format_version: FORMAT_VERSION,
            action: action as u32,
            request_id,
            issued_time_ns,
        }
    }

    pub fn validate(&self) -> Result<OperatorAction, RejectReason> {
        if self.format_version != FORMAT_VERSION {
            return Err(RejectReason::WrongFormatVersion);
        }
        OperatorAction::from_u32(self.action).ok_or(RejectReason::UnknownEnumValue)
    }
}

/// Longest refusal reason in a reply.
pub const OPERATOR_REASON_LEN: usize = 120;

/// The supervisor's answer.
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct OperatorReply {
    pub format_version: u32,
    /// 1: done; 0: refused (`reason` says why; HTTP 409 on the page).
    pub accepted: u32,
    /// The [`OperatorMode`] after the request.
    pub mode: u32,
    pub _pad: u32,
    pub request_id: u64,
    /// UTF-8, NUL-padded.
    pub reason: [u8; OPERATOR_REASON_LEN],
}

impl OperatorReply {
    pub fn new(request_id: u64, result: Result<(), &str>, mode: OperatorMode) -> Self {
        let mut r = Self {
            format_version: FORMAT_VERSION,
            accepted: result.is_ok() as u32,
            mode: mode as u32,
            _pad: 0,
            request_id,
            reason: [0; OPERATOR_REASON_LEN],
        };
        if let Err(why) = result {
            write_text(&mut r.reason, why);
        }
        r
    }

    pub fn reason_text(&self) -> String {
        read_text(&self.reason)
    }

    pub fn validate(&self) -> Result<OperatorMode, RejectReason> {
        if self.format_version != FORMAT_VERSION {
            return Err(RejectReason::WrongFormatVersion);
        }
        if self.accepted > 1 {
            return Err(RejectReason::UnknownEnumValue);
        }
        OperatorMode::from_u32(self.mode).ok_or(RejectReason::UnknownEnumValue)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn requests_and_replies_validate_and_carry_their_text() {
        let r = OperatorRequest::new(OperatorAction::Pause, 7, 99);
        assert_eq!(r.validate(), Ok(OperatorAction::Pause));
        let mut bad = r;
        bad.action = 42;
        assert_eq!(bad.validate(), Err(RejectReason::UnknownEnumValue));
        bad = r;
        bad.format_version += 1;
        assert_eq!(bad.validate(), Err(RejectReason::WrongFormatVersion));
        let no = OperatorReply::new(7, Err("not every stage is healthy"), OperatorMode::Stopped);
        assert_eq!(no.validate(), Ok(OperatorMode::Stopped));
        assert_eq!((no.accepted, no.request_id), (0, 7));
        assert_eq!(no.reason_text(), "not every stage is healthy");
        let yes = OperatorReply::new(8, Ok(()), OperatorMode::Running);
        assert_eq!((yes.accepted, yes.reason_text().as_str()), (1, ""));
        for a in ["start", "pause", "stop"] {
            assert_eq!(OperatorAction::from_name(a).map(OperatorAction::name), Some(a));
        }
        assert!(OperatorMode::Paused.holds() && !OperatorMode::Pausing.holds());
    }
}
