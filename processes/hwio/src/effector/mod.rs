//! The STM32 end-effector link (docs/hwio.md).

pub mod link;
pub mod protocol;

pub use link::{CloseReport, EffectorError, EffectorLink, EffectorStatus, LinkStats, LinkTimeouts};
pub use protocol::{BoardState, Command, NakReason, Reply, Verb};
