//! Planning stage: picking order, ID freeze, harvest log, hand-eye calibration.
//!
//! Everything here is plain library code without IPC; `main.rs` wires it to the services.

pub mod driver;
pub mod freeze;
pub mod hand_eye;
pub mod hand_eye_collect;
pub mod hand_eye_sim;
pub mod harvest_log;
pub mod log_cli;
pub mod planner;
pub mod pose;
pub mod reach;
pub mod session;
pub mod settle;

#[cfg(test)]
pub(crate) mod testkit;
