use crate::Validator;
use serde::{Deserialize, Serialize};

/// The STM32-driven cutting-gripping end-effector (paper Table 1: stroke 40 mm, 50 mm max width).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EffectorConfig {
    /// Serial device of the board.
    pub device: String,
    pub baud: u32,
    /// Opening width at the approach point (paper: 25 mm).
    pub open_width_mm: f64,
    /// Mechanical maximum of the head.
    pub max_width_mm: f64,
    /// A command without its reply within this time is a fault.
    pub reply_timeout_ms: u64,
    /// An actuation (open, close, release) without its DONE within this time is a fault
    /// (the 40 mm stroke takes about a second).
    pub actuation_timeout_ms: u64,
    /// Heartbeat period of the link.
    pub heartbeat_ms: u64,
}

impl Default for EffectorConfig {
    fn default() -> Self {
        Self {
            device: "/dev/ttyACM0".into(),
            baud: 115_200,
            open_width_mm: 25.0,
            max_width_mm: 50.0,
            reply_timeout_ms: 3000,
            actuation_timeout_ms: 4000,
            heartbeat_ms: 250,
        }
    }
}

impl EffectorConfig {
    pub(crate) fn validate(&self, v: &mut Validator) {
        if self.device.trim().is_empty() {
            v.fail("effector.device", "must not be empty");
        }
        v.range_u32("effector.baud", self.baud, 1200, 4_000_000);
        v.range_f64_open_low("effector.max_width_mm", self.max_width_mm, 0.0, 200.0);
        v.range_f64_open_low(
            "effector.open_width_mm",
            self.open_width_mm,
            0.0,
            self.max_width_mm.max(0.0),
        );
        v.range_u64("effector.reply_timeout_ms", self.reply_timeout_ms, 10, 60_000);
        v.range_u64(
            "effector.actuation_timeout_ms",
            self.actuation_timeout_ms,
            100,
            60_000,
        );
        v.range_u64("effector.heartbeat_ms", self.heartbeat_ms, 10, 10_000);
    }
}
