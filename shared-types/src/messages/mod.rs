//! Fixed-capacity messages: detections, tracks, arm state, pick request/result, safety
//! commands, heartbeats and per-stage statistics.

mod perception;
mod pick;
mod sim_world;
mod supervision;
#[cfg(test)]
mod tests;

pub use perception::*;
pub use pick::*;
pub use sim_world::*;
pub use supervision::*;
