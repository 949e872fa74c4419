use crate::Validator;
use serde::{Deserialize, Serialize};

/// Kalman filter of the box center (paper 2.4.2: Q = q I4, R = r I2, P0 = diag(10,10,1000,1000)).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct KalmanConfig {
    /// Process noise per state component (paper Table 5: 0.01).
    pub q: f64,
    /// Measurement noise, px^2 (paper Table 6: 1).
    pub r: f64,
    pub p0_position: f64,
    pub p0_velocity: f64,
}

impl Default for KalmanConfig {
    fn default() -> Self {
        Self {
            q: 0.01,
            r: 1.0,
            p0_position: 10.0,
            p0_velocity: 1000.0,
        }
    }
}

/// Association and 3D filtering (paper 2.4, Algorithm 1). Defaults are the paper's values.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrackingConfig {
    /// Named preset the values were taken from ("paper" or "default"); informational.
    pub preset: String,
    /// Minimum IoU for a match (theta, paper Table 3).
    pub iou_gate: f64,
    /// Chi-square(2 dof, 99%) gate on the Mahalanobis distance (paper Eq. 5-6).
    pub mahalanobis_gate: f64,
    pub lambda_iou: f64,
    pub lambda_mahalanobis: f64,
    /// Associate by IoU alone (the paper's baseline in Table 4).
    pub iou_only: bool,
    pub kalman: KalmanConfig,
    /// Frames a track survives without a match.
    pub max_frames_missing: u32,
    /// Depth window (pixels per side) around the filtered center for the median depth.
    pub depth_window_px: u32,
    /// Length of the per-track 3D history queue (Algorithm 1 `window_len`).
    pub window_len: usize,
    /// Points needed before 3-sigma rejection runs (Algorithm 1 `N`).
    pub min_history: usize,
    /// Single exponential smoothing coefficient (paper Eq. 25).
    pub smoothing_alpha: f64,
    /// A track is stable when the std of its smoothed point is below this (paper: 5 mm).
    pub stable_std_mm: f64,
    /// Over how many consecutive smoothed points the stability std is taken (see docs).
    pub stable_frames: usize,
    /// Depth readings beyond this range are treated as invalid, in mm.
    pub min_depth_mm: f64,
    pub max_depth_mm: f64,
}

impl Default for TrackingConfig {
    fn default() -> Self {
        Self {
            preset: "paper".into(),
            iou_gate: 0.5,
            mahalanobis_gate: 9.210,
            lambda_iou: 0.7,
            lambda_mahalanobis: 0.3,
            iou_only: false,
            kalman: KalmanConfig::default(),
            max_frames_missing: 10,
            depth_window_px: 2,
            window_len: 10,
            min_history: 3,
            smoothing_alpha: 0.7,
            stable_std_mm: 5.0,
            stable_frames: 3,
            min_depth_mm: 150.0,
            max_depth_mm: 3000.0,
        }
    }
}

impl TrackingConfig {
    pub(crate) fn validate(&self, v: &mut Validator) {
        v.range_f64("tracking.iou_gate", self.iou_gate, 0.0, 1.0);
        v.range_f64_open_low("tracking.mahalanobis_gate", self.mahalanobis_gate, 0.0, 1e6);
        v.range_f64("tracking.lambda_iou", self.lambda_iou, 0.0, 1.0);
        v.range_f64("tracking.lambda_mahalanobis", self.lambda_mahalanobis, 0.0, 1.0);
        v.range_f64_open_low("tracking.kalman.q", self.kalman.q, 0.0, 1e6);
        v.range_f64_open_low("tracking.kalman.r", self.kalman.r, 0.0, 1e6);
        v.range_f64_open_low("tracking.kalman.p0_position", self.kalman.p0_position, 0.0, 1e9);
        v.range_f64_open_low("tracking.kalman.p0_velocity", self.kalman.p0_velocity, 0.0, 1e9);
        v.range_u32("tracking.max_frames_missing", self.max_frames_missing, 0, 10_000);
        v.range_u32("tracking.depth_window_px", self.depth_window_px, 0, 32);
        v.range_usize("tracking.window_len", self.window_len, 1, 1000);
        v.range_usize("tracking.min_history", self.min_history, 1, 1000);
        if self.min_history > self.window_len {
            v.fail(
                "tracking.min_history",
                &format!(
                    "must not exceed tracking.window_len ({}); got {}",
                    self.window_len, self.min_history
                ),
            );
        }
        v.range_f64_open_low("tracking.smoothing_alpha", self.smoothing_alpha, 0.0, 1.0);
        v.range_f64_open_low("tracking.stable_std_mm", self.stable_std_mm, 0.0, 1000.0);
        v.range_usize("tracking.stable_frames", self.stable_frames, 2, 1000);
        v.range_f64("tracking.min_depth_mm", self.min_depth_mm, 0.0, 100_000.0);
        v.range_f64("tracking.max_depth_mm", self.max_depth_mm, 0.0, 100_000.0);
        if self.min_depth_mm >= self.max_depth_mm {
            v.fail(
                "tracking.max_depth_mm",
                "must be greater than tracking.min_depth_mm",
            );
        }
    }
}
