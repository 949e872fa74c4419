//! Tracking stage: association, Kalman filter, 3D filtering (paper 2.4, Algorithm 1).
//!
//! Plain library code on slices and structs, no IPC: the `pepper-tracking` process feeds it
//! detection lists and depth planes, the offline tracker feeds it MOTChallenge files.
//!
//! - [`kalman`]: the constant-velocity filter of a box center.
//! - [`assoc`]: IoU, the cost matrix and the global assignment.
//! - [`tracker`]: Algorithm 1, the track lifecycle and the wire form of tracks.
//! - [`camera`], [`depth`], [`point`]: back-projection, median depth, the 3D filter chain.
//! - [`view`]: the camera pose and projection of a frame (the base state frame).
//! - [`ids`]: track ids unique across restarts.
//! - [`mot`], [`offline`], [`cli`]: MOTChallenge files and `pepper track` ([`cli::TrackArgs`],
//!   [`cli::run_track`]).
//! - [`synth`], [`eval`]: synthetic sequences with ground truth and their scores.

pub mod assoc;
pub mod camera;
pub mod cli;
pub mod depth;
pub mod eval;
pub mod ids;
pub mod kalman;
pub mod mot;
pub mod offline;
pub mod point;
pub mod report;
pub mod sequence;
pub mod stage;
pub mod synth;
pub mod synth3d;
pub mod tracker;
pub mod view;

pub use cli::{run_track, TrackArgs};
pub use report::{run_eval_tracking, EvalTrackingArgs};
pub use tracker::{StepStats, TrackEntry, Tracker, TrackerError};
