//! What the supervisor and the stages tell each other: stage ids, heartbeats, statistics
//! and the supervisor's status; text fields in fixed buffers.

use crate::{all_finite, RejectReason, FORMAT_VERSION};
use bytemuck::{Pod, Zeroable};
use iceoryx2::prelude::ZeroCopySend;

/// The stages of the process graph.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum StageId {
    Capture = 1,
    Inference = 2,
    Tracking = 3,
    Planning = 4,
    Hwio = 5,
    Sim = 6,
    Probe = 7,
    /// The operator page (`pepper-operator`): supervised like the others, never critical.
    Operator = 8,
}

impl StageId {
    pub const ALL: [StageId; 8] = [
        StageId::Capture,
        StageId::Inference,
        StageId::Tracking,
        StageId::Planning,
        StageId::Hwio,
        StageId::Sim,
        StageId::Probe,
        StageId::Operator,
    ];

    pub fn from_u32(v: u32) -> Option<Self> {
        Self::ALL.into_iter().find(|s| *s as u32 == v)
    }

    /// The stage's short name, used in logs, service names and binary names (`pepper-<name>`).
    pub fn name(self) -> &'static str {
        match self {
            StageId::Capture => "capture",
            StageId::Inference => "inference",
            StageId::Tracking => "tracking",
            StageId::Planning => "planning",
            StageId::Hwio => "hwio",
            StageId::Sim => "sim",
            StageId::Probe => "probe",
            StageId::Operator => "operator",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|s| s.name() == name)
    }
}

/// Sent by every stage at a fixed period; the supervisor kills a stage that stops beating.
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct Heartbeat {
    pub format_version: u32,
    /// A [`StageId`] value.
    pub stage: u32,
    pub pid: u32,
    pub _pad: u32,
    pub sequence: u64,
    pub time_ns: u64,
}

impl Heartbeat {
    pub fn validate(&self) -> Result<(), RejectReason> {
        if self.format_version != FORMAT_VERSION {
            return Err(RejectReason::WrongFormatVersion);
        }
        if StageId::from_u32(self.stage).is_none() {
            return Err(RejectReason::UnknownEnumValue);
        }
        Ok(())
    }
}

/// Once a second from every stage: what `pepper top` shows.
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct StageStats {
    pub format_version: u32,
    /// A [`StageId`] value.
    pub stage: u32,
    pub pid: u32,
    pub restarts: u32,
    pub time_ns: u64,
    /// Samples handled in the last reporting period per second.
    pub loop_rate_hz: f64,
    pub latency_p50_us: f64,
    pub latency_p99_us: f64,
    pub latency_max_us: f64,
    pub samples_in: u64,
    pub samples_out: u64,
    /// Samples skipped on purpose (e.g. inference taking the newest frame).
    pub samples_dropped: u64,
    /// Samples dropped by validation.
    pub samples_rejected: u64,
    pub cpu_user_s: f64,
    pub cpu_sys_s: f64,
    pub rss_bytes: u64,
    /// Stage-specific counters (documented per stage in docs/architecture.md).
    pub custom: [u64; 4],
}

impl StageStats {
    pub fn validate(&self) -> Result<(), RejectReason> {
        if self.format_version != FORMAT_VERSION {
            return Err(RejectReason::WrongFormatVersion);
        }
        if StageId::from_u32(self.stage).is_none() {
            return Err(RejectReason::UnknownEnumValue);
        }
        let v = [
            self.loop_rate_hz,
            self.latency_p50_us,
            self.latency_p99_us,
            self.latency_max_us,
            self.cpu_user_s,
            self.cpu_sys_s,
        ];
        if !all_finite(&v) {
            return Err(RejectReason::NonFinite);
        }
        Ok(())
    }
}

/// Most stages one supervisor status can describe.
pub const MAX_SUPERVISED_STAGES: usize = 8;
/// Longest exit reason carried in a status.
pub const EXIT_REASON_LEN: usize = 80;

/// What the supervisor knows about one stage.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum StageState {
    /// Started, no heartbeat yet.
    Starting = 0,
    /// Beating.
    Healthy = 1,
    /// Died or hung; waiting out the restart backoff.
    Restarting = 2,
    /// Stopped by the supervisor.
    Stopped = 3,
}

impl StageState {
    pub fn from_u32(v: u32) -> Option<Self> {
        use StageState::*;
        [Starting, Healthy, Restarting, Stopped]
            .into_iter()
            .find(|s| *s as u32 == v)
    }
    pub fn name(self) -> &'static str {
        match self {
            StageState::Starting => "starting",
            StageState::Healthy => "healthy",
            StageState::Restarting => "restarting",
            StageState::Stopped => "stopped",
        }
    }
}

/// One row of the supervisor status.
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct StageStatus {
    /// A [`StageId`] value.
    pub stage: u32,
    /// A [`StageState`] value.
    pub state: u32,
    pub pid: u32,
    pub restarts: u32,
    /// How the last process of this stage ended (UTF-8, NUL-padded).
    pub last_exit: [u8; EXIT_REASON_LEN],
}

/// Published by the supervisor twice a second: what `pepper status` shows.
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct SupervisorStatus {
    pub format_version: u32,
    pub count: u32,
    pub supervisor_pid: u32,
    /// 1 when every stage is healthy.
    pub all_healthy: u32,
    /// What the operator holds: an [`crate::OperatorMode`] value.
    pub operator_mode: u32,
    pub _pad: u32,
    pub time_ns: u64,
    pub uptime_ns: u64,
    pub stages: [StageStatus; MAX_SUPERVISED_STAGES],
}

impl StageStatus {
    pub fn set_last_exit(&mut self, text: &str) {
        write_text(&mut self.last_exit, text);
    }
    pub fn last_exit_text(&self) -> String {
        read_text(&self.last_exit)
    }
}

impl SupervisorStatus {
    pub fn as_slice(&self) -> &[StageStatus] {
        &self.stages[..(self.count as usize).min(MAX_SUPERVISED_STAGES)]
    }

    pub fn validate(&self) -> Result<(), RejectReason> {
        if self.format_version != FORMAT_VERSION {
            return Err(RejectReason::WrongFormatVersion);
        }
        if self.count as usize > MAX_SUPERVISED_STAGES {
            return Err(RejectReason::CountOverCapacity);
        }
        if crate::OperatorMode::from_u32(self.operator_mode).is_none() {
            return Err(RejectReason::UnknownEnumValue);
        }
        for s in self.as_slice() {
            if StageId::from_u32(s.stage).is_none() || StageState::from_u32(s.state).is_none() {
                return Err(RejectReason::UnknownEnumValue);
            }
        }
        Ok(())
    }
}

/// Writes UTF-8 text into a NUL-padded buffer, truncated at a character boundary.
pub fn write_text(buf: &mut [u8], text: &str) {
    buf.fill(0);
    let mut end = text.len().min(buf.len());
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    buf[..end].copy_from_slice(&text.as_bytes()[..end]);
}

/// Reads NUL-padded UTF-8 text; invalid bytes become U+FFFD.
pub fn read_text(buf: &[u8]) -> String {
    let end = buf.iter().position(|b| *b == 0).unwrap_or(buf.len());
    String::from_utf8_lossy(&buf[..end]).into_owned()
}
