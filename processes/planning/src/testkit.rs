//! Builders for tests: arm states, track lists and a tiny world of fruits seen from the
//! initial pose.

use crate::planner::PlannerSettings;
use crate::pose;
use nalgebra::Isometry3;
use pepper_shared_types::*;

pub fn config() -> pepper_config::Config {
    pepper_config::Config::default()
}

pub fn settings() -> PlannerSettings {
    PlannerSettings::from_config(&config()).expect("default config is valid")
}

pub fn home_base_T_tool() -> Isometry3<f64> {
    pose::fr5_pose_to_isometry(&config().arm.initial_pose).expect("valid pose")
}

/// The camera pose at the initial pose with the default hand-eye transform.
pub fn home_base_T_camera() -> Isometry3<f64> {
    let s = settings();
    pose::base_T_camera(&s.home_base_T_tool, &s.tool_T_camera)
}

pub const READY: u32 = pepper_test_fixture::READY_ARM_FLAGS;

pub fn arm_state(time_ns: u64, base_T_tool: &Isometry3<f64>, flags: u32, phase: PickPhase) -> ArmState {
    pepper_test_fixture::arm_state(
        time_ns,
        pose::isometry_to_row_major(base_T_tool),
        pose::isometry_to_fr5_pose(base_T_tool),
        flags,
        phase,
    )
}

pub fn home_state(time_ns: u64) -> ArmState {
    arm_state(time_ns, &home_base_T_tool(), READY, PickPhase::Idle)
}

pub fn moving_state(time_ns: u64) -> ArmState {
    let away = home_base_T_tool() * Isometry3::translation(0.0, 0.0, 80.0);
    arm_state(
        time_ns,
        &away,
        READY | ARM_FLAG_MOVING | ARM_FLAG_PICK_IN_PROGRESS,
        PickPhase::MoveToApproach,
    )
}

/// A track 10 frames old at `camera_mm`, stable or not yet.
pub fn track(track_id: u64, camera_mm: [f64; 3], stable: bool) -> Track {
    let mut t = pepper_test_fixture::stable_track(track_id, camera_mm);
    if !stable {
        t.flags &= !TRACK_FLAG_STABLE;
    }
    t.age_frames = 10;
    t
}

pub fn track_list(sequence: u64, capture_ns: u64, tracks: &[Track]) -> TrackList {
    let mut l = TrackList {
        base_T_camera: IDENTITY_TRANSFORM,
        ..pepper_test_fixture::empty_track_list(sequence, capture_ns, capture_ns + 1_000_000)
    };
    for t in tracks {
        assert!(l.push(*t), "too many tracks for one list");
    }
    l
}

pub fn pick_result(request: &PickRequest, outcome: PickOutcome, reason: &str) -> PickResult {
    let mut r = PickResult {
        format_version: FORMAT_VERSION,
        outcome: outcome as u32,
        request_id: request.request_id,
        track_id: request.track_id,
        phase_duration_ns: [1_000_000_000; PICK_PHASES_TIMED],
        reason: [0; REASON_LEN],
    };
    r.set_reason(reason);
    r
}

/// Base-frame point of a camera-frame point seen from the initial pose.
pub fn base_point_of(camera_mm: &[f64; 3]) -> [f64; 3] {
    pose::transform_point(&home_base_T_camera(), camera_mm)
}
