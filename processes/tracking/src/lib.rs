//! Tracking stage: association, Kalman filter, 3D filtering.
