//! The arm and the pick: arm state, pick request and result, safety commands.

use crate::{
    all_finite, read_text, validate_transform, write_text, RejectReason, Transform4, FORMAT_VERSION,
};
use bytemuck::{Pod, Zeroable};
use iceoryx2::prelude::ZeroCopySend;

/// Where the pick cycle is (paper Figure 15, T0-T5).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum PickPhase {
    /// At the initial pose, waiting (T0).
    Idle = 0,
    /// Moving to the approach point P (T0 -> T1).
    MoveToApproach = 1,
    /// Opening the end-effector to the configured width at P.
    Opening = 2,
    /// Advancing along the approach axis to the gripping point (T1 -> T2).
    Advance = 3,
    /// Closing: cut and grip (T3).
    CutAndGrip = 4,
    /// Retreating with the fruit (T4).
    Retreat = 5,
    /// Moving to the unload point (T5).
    MoveToUnload = 6,
    /// Releasing into the basket.
    Release = 7,
    /// Returning to the initial pose.
    ReturnHome = 8,
    /// Stopped by a safety command or fault; waits for resume.
    SafeStop = 9,
}

impl PickPhase {
    pub fn from_u32(v: u32) -> Option<Self> {
        use PickPhase::*;
        [
            Idle,
            MoveToApproach,
            Opening,
            Advance,
            CutAndGrip,
            Retreat,
            MoveToUnload,
            Release,
            ReturnHome,
            SafeStop,
        ]
        .into_iter()
        .find(|p| *p as u32 == v)
    }
}

/// Arm-state flag: the arm is moving (vision is suspended).
pub const ARM_FLAG_MOVING: u32 = 1 << 0;
/// Arm-state flag: the controller reports a fault.
pub const ARM_FLAG_FAULTED: u32 = 1 << 1;
/// Arm-state flag: the command connection is up.
pub const ARM_FLAG_CONNECTED: u32 = 1 << 2;
/// Arm-state flag: the state stream delivered a valid frame recently.
pub const ARM_FLAG_STREAM_FRESH: u32 = 1 << 3;
/// Arm-state flag: the end-effector link is up.
pub const ARM_FLAG_EFFECTOR_OK: u32 = 1 << 4;
/// Arm-state flag: a pick is in progress.
pub const ARM_FLAG_PICK_IN_PROGRESS: u32 = 1 << 5;

/// What hwio publishes every cycle.
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct ArmState {
    pub format_version: u32,
    /// `ARM_FLAG_*` bits.
    pub flags: u32,
    pub time_ns: u64,
    /// The tool pose in the base frame.
    pub base_T_tool: Transform4,
    /// TCP as the controller reports it: x, y, z mm, rx, ry, rz deg.
    pub tcp_pose: [f64; 6],
    pub joints_deg: [f64; 6],
    /// The pick in progress (0 when idle).
    pub pick_request_id: u64,
    /// A [`PickPhase`] value.
    pub phase: u32,
    pub error_main: u32,
    pub error_sub: u32,
    pub _pad: u32,
}

impl ArmState {
    pub fn validate(&self) -> Result<(), RejectReason> {
        if self.format_version != FORMAT_VERSION {
            return Err(RejectReason::WrongFormatVersion);
        }
        if PickPhase::from_u32(self.phase).is_none() {
            return Err(RejectReason::UnknownEnumValue);
        }
        if !all_finite(&self.tcp_pose) || !all_finite(&self.joints_deg) {
            return Err(RejectReason::NonFinite);
        }
        validate_transform(&self.base_T_tool)
    }
}

/// Planning asks hwio to pick one target.
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct PickRequest {
    pub format_version: u32,
    pub _pad: u32,
    /// Unique per planning epoch (epoch in the high 32 bits).
    pub request_id: u64,
    pub track_id: u64,
    /// The picking point (the junction) in the robot base frame.
    pub target_base_mm: [f64; 3],
    pub requested_time_ns: u64,
}

impl PickRequest {
    pub fn validate(&self) -> Result<(), RejectReason> {
        if self.format_version != FORMAT_VERSION {
            return Err(RejectReason::WrongFormatVersion);
        }
        if !all_finite(&self.target_base_mm) {
            return Err(RejectReason::NonFinite);
        }
        Ok(())
    }
}

/// How a pick ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum PickOutcome {
    /// The fruit is in the basket.
    Success = 0,
    /// The cycle ran but the fruit was not harvested.
    Failed = 1,
    /// Interrupted by a fault or a safety stop.
    Aborted = 2,
    /// Refused before any motion (workspace, IK, controller fault).
    Refused = 3,
    /// Nobody knows how the pick ended (planning's verdict when neither a result nor hwio's
    /// pick journal tells): the fruit may be gone. hwio never sends it.
    Unknown = 4,
}

impl PickOutcome {
    pub fn from_u32(v: u32) -> Option<Self> {
        use PickOutcome::*;
        [Success, Failed, Aborted, Refused, Unknown]
            .into_iter()
            .find(|p| *p as u32 == v)
    }
}

/// Number of timed phases in a pick result (indexed like [`PickPhase`] 1..=8).
pub const PICK_PHASES_TIMED: usize = 8;
/// Longest reason text carried in a result.
pub const REASON_LEN: usize = 96;

/// hwio's answer to a [`PickRequest`].
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct PickResult {
    pub format_version: u32,
    /// A [`PickOutcome`] value.
    pub outcome: u32,
    pub request_id: u64,
    pub track_id: u64,
    /// Robot time spent in each phase (`PickPhase as usize - 1`), unscaled.
    pub phase_duration_ns: [u64; PICK_PHASES_TIMED],
    /// UTF-8, NUL-padded.
    pub reason: [u8; REASON_LEN],
}

impl PickResult {
    /// Stores a reason, truncated at a character boundary.
    pub fn set_reason(&mut self, text: &str) {
        write_text(&mut self.reason, text);
    }

    /// The reason text; lossy on invalid UTF-8.
    pub fn reason_text(&self) -> String {
        read_text(&self.reason)
    }

    pub fn validate(&self) -> Result<(), RejectReason> {
        if self.format_version != FORMAT_VERSION {
            return Err(RejectReason::WrongFormatVersion);
        }
        // hwio knows how its picks end: "unknown" is planning's word, never an answer.
        if PickOutcome::from_u32(self.outcome).is_none_or(|o| o == PickOutcome::Unknown) {
            return Err(RejectReason::UnknownEnumValue);
        }
        Ok(())
    }
}

/// What the supervisor (or an operator) tells hwio.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum SafetyCommandKind {
    /// StopMotion to the arm, stop (keep grip) to the end-effector; abort the pick.
    SafeStop = 0,
    /// Every stage is healthy again: return home at reduced speed, then accept picks.
    Resume = 1,
}

/// A safety command.
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct SafetyCommand {
    pub format_version: u32,
    /// A [`SafetyCommandKind`] value.
    pub kind: u32,
    pub sequence: u64,
    pub issued_time_ns: u64,
}

impl SafetyCommand {
    pub fn validate(&self) -> Result<(), RejectReason> {
        if self.format_version != FORMAT_VERSION {
            return Err(RejectReason::WrongFormatVersion);
        }
        match self.kind {
            0 | 1 => Ok(()),
            _ => Err(RejectReason::UnknownEnumValue),
        }
    }
}
