//! Tracking stage: association, Kalman filter, 3D filtering (paper 2.4, Algorithm 1).
//!
//! Plain library code on slices and structs, no IPC: the `pepper-tracking` process feeds it
//! detection lists and depth planes, the offline tracker feeds it MOTChallenge files.

pub mod kalman;
