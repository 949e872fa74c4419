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

pub const READY: u32 = ARM_FLAG_CONNECTED | ARM_FLAG_STREAM_FRESH | ARM_FLAG_EFFECTOR_OK;

pub fn arm_state(time_ns: u64, base_T_tool: &Isometry3<f64>, flags: u32, phase: PickPhase) -> ArmState {
    ArmState {
        format_version: FORMAT_VERSION,
        flags,
        time_ns,
        base_T_tool: pose::isometry_to_row_major(base_T_tool),
        tcp_pose: pose::isometry_to_fr5_pose(base_T_tool),
        joints_deg: [0.0; 6],
        pick_request_id: 0,
        phase: phase as u32,
        error_main: 0,
        error_sub: 0,
        _pad: 0,
    }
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

pub fn track(track_id: u64, camera_mm: [f64; 3], stable: bool) -> Track {
    let mut flags = TRACK_FLAG_HAS_SMOOTHED_POINT | TRACK_FLAG_HAS_RAW_POINT;
    if stable {
        flags |= TRACK_FLAG_STABLE;
    }
    let p = camera_mm.map(|v| v as f32);
    Track {
        track_id,
        bbox: PixelBox {
            x_min_px: 100.0,
            y_min_px: 100.0,
            x_max_px: 140.0,
            y_max_px: 140.0,
        },
        center_filtered_px: [120.0, 120.0],
        point_raw_camera_mm: p,
        point_smoothed_camera_mm: p,
        point_base_mm: [0.0; 3],
        point_confidence: 0.0,
        confidence: 0.9,
        state: TrackState::Tracked as u32,
        flags,
        age_frames: 10,
        frames_missing: 0,
        _pad: 0,
    }
}

pub fn track_list(sequence: u64, capture_ns: u64, tracks: &[Track]) -> TrackList {
    let mut l = TrackList {
        frame_sequence: sequence,
        frame_capture_time_ns: capture_ns,
        published_time_ns: capture_ns + 1_000_000,
        base_T_camera: IDENTITY_TRANSFORM,
        frame_flags: FRAME_FLAG_DEPTH_ALIGNED,
        ..Default::default()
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
