//! The supervisor: starts the process graph, watches every stage, restarts the ones that die
//! or stop beating, and stops everything cleanly.

pub mod chaos;
pub mod child;
pub mod detect;
pub mod eval_harvest;
pub mod figures;
pub mod observe;
pub mod operator;
pub mod safety;
pub mod sched;
pub mod supervise;
pub mod systemd;
