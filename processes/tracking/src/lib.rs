//! Tracking stage: association, Kalman filter, 3D filtering (paper 2.4, Algorithm 1).
//!
//! Plain library code on slices and structs, no IPC.

pub mod assoc;
pub mod ids;
pub mod kalman;
