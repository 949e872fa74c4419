use crate::Validator;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// Picking order and ID freeze (paper 2.6).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlanningConfig {
    /// The task is complete when no new target appeared for this many frames (paper: 20).
    pub frames_without_targets_to_finish: u32,
    /// A new track within this radius of a frozen target inherits its freeze, in mm.
    pub freeze_radius_mm: f64,
    /// The harvest log (SQLite), relative to the working directory unless absolute.
    pub harvest_log_path: PathBuf,
    /// Camera pose in the tool frame (hand-eye result), row-major 4x4, mm.
    pub tool_T_camera: [f64; 16],
    /// Picking order: "depth_first" (paper) or "detection_order" (ablation).
    pub order: String,
}

impl Default for PlanningConfig {
    fn default() -> Self {
        Self {
            frames_without_targets_to_finish: 20,
            freeze_radius_mm: 15.0,
            harvest_log_path: PathBuf::from("var/harvest.sqlite"),
            tool_T_camera: [
                1.0, 0.0, 0.0, 0.0, //
                0.0, 1.0, 0.0, -60.0, //
                0.0, 0.0, 1.0, 40.0, //
                0.0, 0.0, 0.0, 1.0,
            ],
            order: "depth_first".into(),
        }
    }
}

impl PlanningConfig {
    pub(crate) fn validate(&self, v: &mut Validator) {
        v.range_u32(
            "planning.frames_without_targets_to_finish",
            self.frames_without_targets_to_finish,
            1,
            100_000,
        );
        v.range_f64("planning.freeze_radius_mm", self.freeze_radius_mm, 0.0, 500.0);
        v.finite("planning.tool_T_camera", &self.tool_T_camera);
        let t = &self.tool_T_camera;
        if t[12] != 0.0 || t[13] != 0.0 || t[14] != 0.0 || t[15] != 1.0 {
            v.fail("planning.tool_T_camera", "last row must be [0, 0, 0, 1]");
        }
        for i in 0..3 {
            for j in 0..3 {
                let dot: f64 = (0..3).map(|k| t[4 * k + i] * t[4 * k + j]).sum();
                let expect = if i == j { 1.0 } else { 0.0 };
                // NaN fails this comparison too.
                if (dot - expect).abs().partial_cmp(&1e-6) != Some(std::cmp::Ordering::Less) {
                    v.fail("planning.tool_T_camera", "rotation part must be orthonormal");
                    return;
                }
            }
        }
        v.one_of("planning.order", &self.order, &["depth_first", "detection_order"]);
    }
}
