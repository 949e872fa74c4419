//! What the planner takes from the configuration, what it reports as errors, and what the
//! harvest log hands it back after a restart.

use super::PickOrder;
use crate::freeze::FrozenTarget;
use crate::pose;
use crate::reach::ArmReach;
use nalgebra::Isometry3;
use pepper_shared_types::RejectReason;

/// What the planner needs from the configuration.
#[derive(Debug, Clone)]
pub struct PlannerSettings {
    pub order: PickOrder,
    pub freeze_radius_mm: f64,
    pub frames_without_targets_to_finish: u32,
    /// The hand-eye result (mm).
    pub tool_T_camera: Isometry3<f64>,
    /// `base_T_tool` at the initial (observation) pose.
    pub home_base_T_tool: Isometry3<f64>,
    pub home_tolerance_mm: f64,
    pub home_tolerance_deg: f64,
    pub pose_time_tolerance_ns: u64,
    pub aborted_retries: u32,
    pub pick_result_timeout_ns: u64,
    /// Targets outside this box (base frame, mm) are unreachable and never requested.
    pub workspace_min_mm: [f64; 3],
    pub workspace_max_mm: [f64; 3],
    /// The arm's kinematics with hwio's pick waypoints: no pick out of reach is requested.
    pub reach: ArmReach,
}

impl PlannerSettings {
    pub fn from_config(cfg: &pepper_config::Config) -> Result<Self, PlannerError> {
        let p = &cfg.planning;
        let order = PickOrder::parse(&p.order)
            .ok_or_else(|| PlannerError::Config(format!("planning.order: unknown order {:?}", p.order)))?;
        let tool_T_camera = pose::isometry_from_row_major(&p.tool_T_camera)
            .map_err(|e| PlannerError::Config(format!("planning.tool_T_camera: {e}")))?;
        let home_base_T_tool = pose::fr5_pose_to_isometry(&cfg.arm.initial_pose)
            .map_err(|e| PlannerError::Config(format!("arm.initial_pose: {e}")))?;
        Ok(Self {
            order,
            freeze_radius_mm: p.freeze_radius_mm,
            frames_without_targets_to_finish: p.frames_without_targets_to_finish,
            tool_T_camera,
            home_base_T_tool,
            home_tolerance_mm: p.home_tolerance_mm,
            home_tolerance_deg: p.home_tolerance_deg,
            pose_time_tolerance_ns: p.pose_time_tolerance_ms.saturating_mul(1_000_000),
            aborted_retries: p.aborted_retries,
            pick_result_timeout_ns: p.pick_result_timeout_ms.saturating_mul(1_000_000),
            workspace_min_mm: cfg.arm.workspace_min_mm,
            workspace_max_mm: cfg.arm.workspace_max_mm,
            reach: ArmReach::from_config(&cfg.arm).map_err(PlannerError::Config)?,
        })
    }

    pub(super) fn in_workspace(&self, p: &[f64; 3]) -> bool {
        (0..3).all(|i| p[i] >= self.workspace_min_mm[i] && p[i] <= self.workspace_max_mm[i])
    }
}

/// Errors the caller should count and log; none of them changes the planner's state.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlannerError {
    #[error("configuration: {0}")]
    Config(String),
    #[error("rejected {what}: {}", reason.as_str())]
    Rejected {
        what: &'static str,
        reason: RejectReason,
    },
    #[error("pick result for request {} does not match: {expected}", pepper_shared_types::PickId(*got))]
    UnexpectedResult { got: u64, expected: String },
    #[error("commit acknowledged for request {} does not match: {expected}", pepper_shared_types::PickId(*got))]
    UnexpectedCommit { got: u64, expected: String },
}

/// What the harvest log restores after a restart of planning.
#[derive(Debug, Clone, Default)]
pub struct PlannerMemory {
    /// Every frozen target of the run (including inherited ones).
    pub frozen: Vec<FrozenTarget>,
    /// Every aborted or refused attempt of the run: (track id, base-frame target).
    pub interrupted: Vec<(u64, [f64; 3])>,
    /// Attempts of the run so far; the next pick gets `attempts + 1` as its order index.
    pub attempts: u32,
}
