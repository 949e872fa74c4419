//! Fixed-capacity messages: detections, tracks, arm state, pick request/result, safety
//! commands, heartbeats and per-stage statistics.

use crate::{all_finite, all_finite_f32, validate_transform, RejectReason, Transform4, FORMAT_VERSION};
use bytemuck::{Pod, Zeroable};
use iceoryx2::prelude::ZeroCopySend;

/// Most detections one frame may carry; a detector that finds more keeps the most confident.
pub const MAX_DETECTIONS: usize = 64;
/// Most tracks one list may carry.
pub const MAX_TRACKS: usize = 64;

/// Boxes may reach a little beyond the image (partly visible fruit), never far.
const BOX_MARGIN_PX: f32 = 4096.0;

/// An axis-aligned box in color-image pixels.
#[derive(Debug, Clone, Copy, PartialEq, Default, Pod, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct PixelBox {
    pub x_min_px: f32,
    pub y_min_px: f32,
    pub x_max_px: f32,
    pub y_max_px: f32,
}

impl PixelBox {
    /// The box of half sides `half_px` (x, y) around `center_px`.
    pub fn around(center_px: [f64; 2], half_px: [f64; 2]) -> Self {
        Self {
            x_min_px: (center_px[0] - half_px[0]) as f32,
            y_min_px: (center_px[1] - half_px[1]) as f32,
            x_max_px: (center_px[0] + half_px[0]) as f32,
            y_max_px: (center_px[1] + half_px[1]) as f32,
        }
    }

    pub fn width_px(&self) -> f32 {
        self.x_max_px - self.x_min_px
    }
    pub fn height_px(&self) -> f32 {
        self.y_max_px - self.y_min_px
    }
    pub fn center_px(&self) -> [f32; 2] {
        [
            (self.x_min_px + self.x_max_px) * 0.5,
            (self.y_min_px + self.y_max_px) * 0.5,
        ]
    }

    pub fn validate(&self) -> Result<(), RejectReason> {
        let v = [self.x_min_px, self.y_min_px, self.x_max_px, self.y_max_px];
        if !all_finite_f32(&v) {
            return Err(RejectReason::NonFinite);
        }
        if self.x_min_px > self.x_max_px || self.y_min_px > self.y_max_px {
            return Err(RejectReason::BadBox);
        }
        if v.iter().any(|c| c.abs() > BOX_MARGIN_PX) {
            return Err(RejectReason::BadBox);
        }
        Ok(())
    }
}

/// One detector output: a calyx-pericarp junction ("Stem") box.
#[derive(Debug, Clone, Copy, PartialEq, Default, Pod, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct Detection {
    pub bbox: PixelBox,
    /// 0..=1.
    pub confidence: f32,
    /// Index into the model's class names (0 = "Stem").
    pub class_id: u32,
}

/// The detections of one frame.
#[derive(Debug, Clone, Copy, Pod, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct DetectionList {
    pub format_version: u32,
    pub count: u32,
    /// The frame these detections were computed on.
    pub frame_sequence: u64,
    pub frame_capture_time_ns: u64,
    /// When inference finished, CLOCK_MONOTONIC.
    pub published_time_ns: u64,
    /// Flags copied from the frame header.
    pub frame_flags: u32,
    pub _pad: u32,
    pub detections: [Detection; MAX_DETECTIONS],
}

impl Default for DetectionList {
    fn default() -> Self {
        let mut d = Self::zeroed();
        d.format_version = FORMAT_VERSION;
        d
    }
}

impl DetectionList {
    /// The valid part of the list; call after [`DetectionList::validate`].
    pub fn as_slice(&self) -> &[Detection] {
        &self.detections[..(self.count as usize).min(MAX_DETECTIONS)]
    }

    /// Appends, returning false when full.
    pub fn push(&mut self, d: Detection) -> bool {
        if (self.count as usize) >= MAX_DETECTIONS {
            return false;
        }
        self.detections[self.count as usize] = d;
        self.count += 1;
        true
    }

    pub fn validate(&self) -> Result<(), RejectReason> {
        if self.format_version != FORMAT_VERSION {
            return Err(RejectReason::WrongFormatVersion);
        }
        if self.count as usize > MAX_DETECTIONS {
            return Err(RejectReason::CountOverCapacity);
        }
        for d in self.as_slice() {
            d.bbox.validate()?;
            if !d.confidence.is_finite() {
                return Err(RejectReason::NonFinite);
            }
            if !(0.0..=1.0).contains(&d.confidence) {
                return Err(RejectReason::OutOfRange);
            }
        }
        Ok(())
    }
}

/// Lifecycle of a track.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum TrackState {
    /// Matched in the current frame.
    Tracked = 0,
    /// Not matched in the current frame, still predicted.
    Missing = 1,
}

impl TrackState {
    pub fn from_u32(v: u32) -> Option<Self> {
        match v {
            0 => Some(Self::Tracked),
            1 => Some(Self::Missing),
            _ => None,
        }
    }
}

/// Track flag: the smoothed 3D point is stable (paper 2.4.3: std below 5 mm).
pub const TRACK_FLAG_STABLE: u32 = 1 << 0;
/// Track flag: `point_raw_camera_mm` holds this frame's back-projection.
pub const TRACK_FLAG_HAS_RAW_POINT: u32 = 1 << 1;
/// Track flag: `point_smoothed_camera_mm` holds a smoothed point.
pub const TRACK_FLAG_HAS_SMOOTHED_POINT: u32 = 1 << 2;
/// Track flag: `point_base_mm` holds the smoothed point in the robot base frame, kept by the
/// tracker across camera motion (the frames it came from had a valid camera pose).
pub const TRACK_FLAG_HAS_BASE_POINT: u32 = 1 << 3;
/// Track flag: this frame's depth was read behind a nearer surface (a leaf) that covers the
/// box center: the junction is occluded from this viewpoint.
pub const TRACK_FLAG_OCCLUDED: u32 = 1 << 4;
/// Track flag: confirmed (matched in enough frames to count as a target, not a one-off).
pub const TRACK_FLAG_CONFIRMED: u32 = 1 << 5;
const TRACK_FLAGS_KNOWN: u32 = TRACK_FLAG_STABLE
    | TRACK_FLAG_HAS_RAW_POINT
    | TRACK_FLAG_HAS_SMOOTHED_POINT
    | TRACK_FLAG_HAS_BASE_POINT
    | TRACK_FLAG_OCCLUDED
    | TRACK_FLAG_CONFIRMED;

/// One tracked junction.
#[derive(Debug, Clone, Copy, PartialEq, Default, Pod, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct Track {
    /// Unique for the life of a deployment: tracking epoch in the high 32 bits.
    pub track_id: u64,
    pub bbox: PixelBox,
    /// Kalman-filtered box center.
    pub center_filtered_px: [f32; 2],
    /// This frame's back-projected point in the camera frame.
    pub point_raw_camera_mm: [f32; 3],
    /// 3-sigma-filtered, exponentially smoothed point in the camera frame.
    pub point_smoothed_camera_mm: [f32; 3],
    /// The smoothed point in the robot base frame (`TRACK_FLAG_HAS_BASE_POINT`): the point
    /// planning aims at. With a moving camera it is the filtered state itself; the camera-frame
    /// point is this one seen from the list's `base_T_camera`.
    pub point_base_mm: [f32; 3],
    /// How far the picking point can be trusted, 0..=1 (0 without a point): the share of the
    /// box's lower half that showed the surface the depth was read from, smoothed over the
    /// frames with depth, halved while the point is not stable (docs/tracking.md).
    pub point_confidence: f32,
    /// The detector's confidence of the last matched detection.
    pub confidence: f32,
    /// A [`TrackState`] value.
    pub state: u32,
    /// `TRACK_FLAG_*` bits.
    pub flags: u32,
    pub age_frames: u32,
    pub frames_missing: u32,
    pub _pad: u32,
}

impl Track {
    pub fn is_stable(&self) -> bool {
        self.flags & TRACK_FLAG_STABLE != 0
    }
}

/// The tracks after one frame.
#[derive(Debug, Clone, Copy, Pod, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct TrackList {
    pub format_version: u32,
    pub count: u32,
    pub frame_sequence: u64,
    pub frame_capture_time_ns: u64,
    pub published_time_ns: u64,
    /// Camera pose at the frame's capture time, valid when the frame had it.
    pub base_T_camera: Transform4,
    /// Flags copied from the frame header (pose validity, arm in motion).
    pub frame_flags: u32,
    pub _pad: u32,
    pub tracks: [Track; MAX_TRACKS],
}

impl Default for TrackList {
    fn default() -> Self {
        let mut t = Self::zeroed();
        t.format_version = FORMAT_VERSION;
        t
    }
}

impl Track {
    /// What a track list's receiver checks of each entry (the publisher checks it too, so that
    /// one bad track never costs the whole list).
    pub fn validate(&self) -> Result<(), RejectReason> {
        self.bbox.validate()?;
        if TrackState::from_u32(self.state).is_none() || self.flags & !TRACK_FLAGS_KNOWN != 0 {
            return Err(RejectReason::UnknownEnumValue);
        }
        let mut v = vec![self.confidence];
        v.extend_from_slice(&self.center_filtered_px);
        v.extend_from_slice(&self.point_raw_camera_mm);
        v.extend_from_slice(&self.point_smoothed_camera_mm);
        v.extend_from_slice(&self.point_base_mm);
        v.push(self.point_confidence);
        if !all_finite_f32(&v) {
            return Err(RejectReason::NonFinite);
        }
        if !(0.0..=1.0).contains(&self.point_confidence) {
            return Err(RejectReason::OutOfRange);
        }
        Ok(())
    }
}

impl TrackList {
    pub fn as_slice(&self) -> &[Track] {
        &self.tracks[..(self.count as usize).min(MAX_TRACKS)]
    }

    pub fn push(&mut self, t: Track) -> bool {
        if (self.count as usize) >= MAX_TRACKS {
            return false;
        }
        self.tracks[self.count as usize] = t;
        self.count += 1;
        true
    }

    pub fn validate(&self) -> Result<(), RejectReason> {
        if self.format_version != FORMAT_VERSION {
            return Err(RejectReason::WrongFormatVersion);
        }
        if self.count as usize > MAX_TRACKS {
            return Err(RejectReason::CountOverCapacity);
        }
        if self.frame_flags & crate::FRAME_FLAG_POSE_VALID != 0 {
            validate_transform(&self.base_T_camera)?;
        }
        for t in self.as_slice() {
            t.validate()?;
        }
        Ok(())
    }
}

/// Where the pick cycle is (paper Figure 15, T0-T5).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum PickPhase {
    /// At the initial pose, waiting (T0).
    Idle = 0,
    /// Moving to the approach point P (T0 -> T1).
    MoveToApproach = 1,
    /// Opening the end-effector to the configured width at P.
    Opening = 2,
    /// Advancing along the approach axis to the gripping point (T1 -> T2).
    Advance = 3,
    /// Closing: cut and grip (T3).
    CutAndGrip = 4,
    /// Retreating with the fruit (T4).
    Retreat = 5,
    /// Moving to the unload point (T5).
    MoveToUnload = 6,
    /// Releasing into the basket.
    Release = 7,
    /// Returning to the initial pose.
    ReturnHome = 8,
    /// Stopped by a safety command or fault; waits for resume.
    SafeStop = 9,
}

impl PickPhase {
    pub fn from_u32(v: u32) -> Option<Self> {
        use PickPhase::*;
        [
            Idle,
            MoveToApproach,
            Opening,
            Advance,
            CutAndGrip,
            Retreat,
            MoveToUnload,
            Release,
            ReturnHome,
            SafeStop,
        ]
        .into_iter()
        .find(|p| *p as u32 == v)
    }
}

/// Arm-state flag: the arm is moving (vision is suspended).
pub const ARM_FLAG_MOVING: u32 = 1 << 0;
/// Arm-state flag: the controller reports a fault.
pub const ARM_FLAG_FAULTED: u32 = 1 << 1;
/// Arm-state flag: the command connection is up.
pub const ARM_FLAG_CONNECTED: u32 = 1 << 2;
/// Arm-state flag: the state stream delivered a valid frame recently.
pub const ARM_FLAG_STREAM_FRESH: u32 = 1 << 3;
/// Arm-state flag: the end-effector link is up.
pub const ARM_FLAG_EFFECTOR_OK: u32 = 1 << 4;
/// Arm-state flag: a pick is in progress.
pub const ARM_FLAG_PICK_IN_PROGRESS: u32 = 1 << 5;

/// What hwio publishes every cycle.
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct ArmState {
    pub format_version: u32,
    /// `ARM_FLAG_*` bits.
    pub flags: u32,
    pub time_ns: u64,
    /// The tool pose in the base frame.
    pub base_T_tool: Transform4,
    /// TCP as the controller reports it: x, y, z mm, rx, ry, rz deg.
    pub tcp_pose: [f64; 6],
    pub joints_deg: [f64; 6],
    /// The pick in progress (0 when idle).
    pub pick_request_id: u64,
    /// A [`PickPhase`] value.
    pub phase: u32,
    pub error_main: u32,
    pub error_sub: u32,
    pub _pad: u32,
}

impl ArmState {
    pub fn validate(&self) -> Result<(), RejectReason> {
        if self.format_version != FORMAT_VERSION {
            return Err(RejectReason::WrongFormatVersion);
        }
        if PickPhase::from_u32(self.phase).is_none() {
            return Err(RejectReason::UnknownEnumValue);
        }
        if !all_finite(&self.tcp_pose) || !all_finite(&self.joints_deg) {
            return Err(RejectReason::NonFinite);
        }
        validate_transform(&self.base_T_tool)
    }
}

/// Planning asks hwio to pick one target.
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct PickRequest {
    pub format_version: u32,
    pub _pad: u32,
    /// Unique per planning epoch (epoch in the high 32 bits).
    pub request_id: u64,
    pub track_id: u64,
    /// The picking point (the junction) in the robot base frame.
    pub target_base_mm: [f64; 3],
    pub requested_time_ns: u64,
}

impl PickRequest {
    pub fn validate(&self) -> Result<(), RejectReason> {
        if self.format_version != FORMAT_VERSION {
            return Err(RejectReason::WrongFormatVersion);
        }
        if !all_finite(&self.target_base_mm) {
            return Err(RejectReason::NonFinite);
        }
        Ok(())
    }
}

/// How a pick ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum PickOutcome {
    /// The fruit is in the basket.
    Success = 0,
    /// The cycle ran but the fruit was not harvested.
    Failed = 1,
    /// Interrupted by a fault or a safety stop.
    Aborted = 2,
    /// Refused before any motion (workspace, IK, controller fault).
    Refused = 3,
    /// Nobody knows how the pick ended (planning's verdict when neither a result nor hwio's
    /// pick journal tells): the fruit may be gone. hwio never sends it.
    Unknown = 4,
}

impl PickOutcome {
    pub fn from_u32(v: u32) -> Option<Self> {
        use PickOutcome::*;
        [Success, Failed, Aborted, Refused, Unknown]
            .into_iter()
            .find(|p| *p as u32 == v)
    }
}

/// Number of timed phases in a pick result (indexed like [`PickPhase`] 1..=8).
pub const PICK_PHASES_TIMED: usize = 8;
/// Longest reason text carried in a result.
pub const REASON_LEN: usize = 96;

/// hwio's answer to a [`PickRequest`].
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct PickResult {
    pub format_version: u32,
    /// A [`PickOutcome`] value.
    pub outcome: u32,
    pub request_id: u64,
    pub track_id: u64,
    /// Robot time spent in each phase (`PickPhase as usize - 1`), unscaled.
    pub phase_duration_ns: [u64; PICK_PHASES_TIMED],
    /// UTF-8, NUL-padded.
    pub reason: [u8; REASON_LEN],
}

impl PickResult {
    /// Stores a reason, truncated at a character boundary.
    pub fn set_reason(&mut self, text: &str) {
        write_text(&mut self.reason, text);
    }

    /// The reason text; lossy on invalid UTF-8.
    pub fn reason_text(&self) -> String {
        read_text(&self.reason)
    }

    pub fn validate(&self) -> Result<(), RejectReason> {
        if self.format_version != FORMAT_VERSION {
            return Err(RejectReason::WrongFormatVersion);
        }
        // hwio knows how its picks end: "unknown" is planning's word, never an answer.
        if PickOutcome::from_u32(self.outcome).is_none_or(|o| o == PickOutcome::Unknown) {
            return Err(RejectReason::UnknownEnumValue);
        }
        Ok(())
    }
}

/// What the supervisor (or an operator) tells hwio.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum SafetyCommandKind {
    /// StopMotion to the arm, stop (keep grip) to the end-effector; abort the pick.
    SafeStop = 0,
    /// Every stage is healthy again: return home at reduced speed, then accept picks.
    Resume = 1,
}

/// A safety command.
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct SafetyCommand {
    pub format_version: u32,
    /// A [`SafetyCommandKind`] value.
    pub kind: u32,
    pub sequence: u64,
    pub issued_time_ns: u64,
}

impl SafetyCommand {
    pub fn validate(&self) -> Result<(), RejectReason> {
        if self.format_version != FORMAT_VERSION {
            return Err(RejectReason::WrongFormatVersion);
        }
        match self.kind {
            0 | 1 => Ok(()),
            _ => Err(RejectReason::UnknownEnumValue),
        }
    }
}

/// The stages of the process graph.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum StageId {
    Capture = 1,
    Inference = 2,
    Tracking = 3,
    Planning = 4,
    Hwio = 5,
    Sim = 6,
    Probe = 7,
    /// The operator page (`pepper-operator`): supervised like the others, never critical.
    Operator = 8,
}

impl StageId {
    pub const ALL: [StageId; 8] = [
        StageId::Capture,
        StageId::Inference,
        StageId::Tracking,
        StageId::Planning,
        StageId::Hwio,
        StageId::Sim,
        StageId::Probe,
        StageId::Operator,
    ];

    pub fn from_u32(v: u32) -> Option<Self> {
        Self::ALL.into_iter().find(|s| *s as u32 == v)
    }

    /// The stage's short name, used in logs, service names and binary names (`pepper-<name>`).
    pub fn name(self) -> &'static str {
        match self {
            StageId::Capture => "capture",
            StageId::Inference => "inference",
            StageId::Tracking => "tracking",
            StageId::Planning => "planning",
            StageId::Hwio => "hwio",
            StageId::Sim => "sim",
            StageId::Probe => "probe",
            StageId::Operator => "operator",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|s| s.name() == name)
    }
}

/// Sent by every stage at a fixed period; the supervisor kills a stage that stops beating.
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct Heartbeat {
    pub format_version: u32,
    /// A [`StageId`] value.
    pub stage: u32,
    pub pid: u32,
    pub _pad: u32,
    pub sequence: u64,
    pub time_ns: u64,
}

impl Heartbeat {
    pub fn validate(&self) -> Result<(), RejectReason> {
        if self.format_version != FORMAT_VERSION {
            return Err(RejectReason::WrongFormatVersion);
        }
        if StageId::from_u32(self.stage).is_none() {
            return Err(RejectReason::UnknownEnumValue);
        }
        Ok(())
    }
}

/// Once a second from every stage: what `pepper top` shows.
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct StageStats {
    pub format_version: u32,
    /// A [`StageId`] value.
    pub stage: u32,
    pub pid: u32,
    pub restarts: u32,
    pub time_ns: u64,
    /// Samples handled in the last reporting period per second.
    pub loop_rate_hz: f64,
    pub latency_p50_us: f64,
    pub latency_p99_us: f64,
    pub latency_max_us: f64,
    pub samples_in: u64,
    pub samples_out: u64,
    /// Samples skipped on purpose (e.g. inference taking the newest frame).
    pub samples_dropped: u64,
    /// Samples dropped by validation.
    pub samples_rejected: u64,
    pub cpu_user_s: f64,
    pub cpu_sys_s: f64,
    pub rss_bytes: u64,
    /// Stage-specific counters (documented per stage in docs/architecture.md).
    pub custom: [u64; 4],
}

impl StageStats {
    pub fn validate(&self) -> Result<(), RejectReason> {
        if self.format_version != FORMAT_VERSION {
            return Err(RejectReason::WrongFormatVersion);
        }
        if StageId::from_u32(self.stage).is_none() {
            return Err(RejectReason::UnknownEnumValue);
        }
        let v = [
            self.loop_rate_hz,
            self.latency_p50_us,
            self.latency_p99_us,
            self.latency_max_us,
            self.cpu_user_s,
            self.cpu_sys_s,
        ];
        if !all_finite(&v) {
            return Err(RejectReason::NonFinite);
        }
        Ok(())
    }
}

/// Most stages one supervisor status can describe.
pub const MAX_SUPERVISED_STAGES: usize = 8;
/// Longest exit reason carried in a status.
pub const EXIT_REASON_LEN: usize = 80;

/// What the supervisor knows about one stage.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum StageState {
    /// Started, no heartbeat yet.
    Starting = 0,
    /// Beating.
    Healthy = 1,
    /// Died or hung; waiting out the restart backoff.
    Restarting = 2,
    /// Stopped by the supervisor.
    Stopped = 3,
}

impl StageState {
    pub fn from_u32(v: u32) -> Option<Self> {
        use StageState::*;
        [Starting, Healthy, Restarting, Stopped]
            .into_iter()
            .find(|s| *s as u32 == v)
    }
    pub fn name(self) -> &'static str {
        match self {
            StageState::Starting => "starting",
            StageState::Healthy => "healthy",
            StageState::Restarting => "restarting",
            StageState::Stopped => "stopped",
        }
    }
}

/// One row of the supervisor status.
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct StageStatus {
    /// A [`StageId`] value.
    pub stage: u32,
    /// A [`StageState`] value.
    pub state: u32,
    pub pid: u32,
    pub restarts: u32,
    /// How the last process of this stage ended (UTF-8, NUL-padded).
    pub last_exit: [u8; EXIT_REASON_LEN],
}

/// Published by the supervisor twice a second: what `pepper status` shows.
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct SupervisorStatus {
    pub format_version: u32,
    pub count: u32,
    pub supervisor_pid: u32,
    /// 1 when every stage is healthy.
    pub all_healthy: u32,
    /// What the operator holds: an [`crate::OperatorMode`] value.
    pub operator_mode: u32,
    pub _pad: u32,
    pub time_ns: u64,
    pub uptime_ns: u64,
    pub stages: [StageStatus; MAX_SUPERVISED_STAGES],
}

impl StageStatus {
    pub fn set_last_exit(&mut self, text: &str) {
        write_text(&mut self.last_exit, text);
    }
    pub fn last_exit_text(&self) -> String {
        read_text(&self.last_exit)
    }
}

impl SupervisorStatus {
    pub fn as_slice(&self) -> &[StageStatus] {
        &self.stages[..(self.count as usize).min(MAX_SUPERVISED_STAGES)]
    }

    pub fn validate(&self) -> Result<(), RejectReason> {
        if self.format_version != FORMAT_VERSION {
            return Err(RejectReason::WrongFormatVersion);
        }
        if self.count as usize > MAX_SUPERVISED_STAGES {
            return Err(RejectReason::CountOverCapacity);
        }
        if crate::OperatorMode::from_u32(self.operator_mode).is_none() {
            return Err(RejectReason::UnknownEnumValue);
        }
        for s in self.as_slice() {
            if StageId::from_u32(s.stage).is_none() || StageState::from_u32(s.state).is_none() {
                return Err(RejectReason::UnknownEnumValue);
            }
        }
        Ok(())
    }
}

/// Writes UTF-8 text into a NUL-padded buffer, truncated at a character boundary.
pub fn write_text(buf: &mut [u8], text: &str) {
    buf.fill(0);
    let mut end = text.len().min(buf.len());
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    buf[..end].copy_from_slice(&text.as_bytes()[..end]);
}

/// Reads NUL-padded UTF-8 text; invalid bytes become U+FFFD.
pub fn read_text(buf: &[u8]) -> String {
    let end = buf.iter().position(|b| *b == 0).unwrap_or(buf.len());
    String::from_utf8_lossy(&buf[..end]).into_owned()
}

/// Most fruit a simulated field may hold (the harvested bitmask and offsets are sized by it).
pub const MAX_SIM_FRUIT: usize = 256;
/// Most plants a simulated field may hold.
pub const MAX_SIM_PLANTS: usize = 64;

/// Sim-world flag: the arm is moving (the camera frame is taken in motion).
pub const SIM_FLAG_ARM_IN_MOTION: u32 = 1 << 0;

/// The simulated world's state, pepper-sim -> capture's `sim` backend only (never read by the
/// pipeline: it holds the TRUE arm pose and which fruit are gone). Fruit ids are 1-based.
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct SimWorldState {
    pub format_version: u32,
    /// `SIM_FLAG_*` bits.
    pub flags: u32,
    /// Counts up with every state pepper-sim publishes.
    pub sequence: u64,
    /// The world clock (wind phase) when this state was published, ns since the world was made.
    pub world_time_ns: u64,
    /// CLOCK_MONOTONIC when the world clock read 0: a renderer takes world time as
    /// `monotonic_ns - world_epoch_monotonic_ns`, so every process sees the same sway.
    pub world_epoch_monotonic_ns: u64,
    /// The seed the world was generated from; a renderer with another seed must not use this.
    pub world_seed: u64,
    /// Fruit and plants in the world (ids 1..=fruit_count).
    pub fruit_count: u32,
    pub plant_count: u32,
    /// The arm's true flange pose from the arm emulator, mm.
    pub base_T_tool: Transform4,
    /// Bit `id - 1` set: fruit `id` was harvested and is gone.
    pub harvested_mask: [u64; MAX_SIM_FRUIT / 64],
    /// Fruit pushed by a pick (stays moved), base frame mm, index `id - 1`.
    pub fruit_offset_mm: [[f32; 3]; MAX_SIM_FRUIT],
    /// Plants moved by touch, base frame mm, index = plant index.
    pub plant_offset_mm: [[f32; 3]; MAX_SIM_PLANTS],
}

impl SimWorldState {
    pub fn is_harvested(&self, fruit_id: u32) -> bool {
        let i = fruit_id as usize;
        (1..=MAX_SIM_FRUIT).contains(&i) && self.harvested_mask[(i - 1) / 64] & (1u64 << ((i - 1) % 64)) != 0
    }

    /// Marks a fruit harvested; false when the id is outside the capacity.
    pub fn set_harvested(&mut self, fruit_id: u32) -> bool {
        let i = fruit_id as usize;
        if !(1..=MAX_SIM_FRUIT).contains(&i) {
            return false;
        }
        self.harvested_mask[(i - 1) / 64] |= 1u64 << ((i - 1) % 64);
        true
    }

    pub fn validate(&self) -> Result<(), RejectReason> {
        if self.format_version != FORMAT_VERSION {
            return Err(RejectReason::WrongFormatVersion);
        }
        if self.fruit_count as usize > MAX_SIM_FRUIT || self.plant_count as usize > MAX_SIM_PLANTS {
            return Err(RejectReason::CountOverCapacity);
        }
        let offsets = self.fruit_offset_mm.iter().chain(self.plant_offset_mm.iter());
        for o in offsets {
            if !all_finite_f32(o) {
                return Err(RejectReason::NonFinite);
            }
        }
        validate_transform(&self.base_T_tool)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn det(x0: f32, y0: f32, x1: f32, y1: f32, c: f32) -> Detection {
        Detection {
            bbox: PixelBox {
                x_min_px: x0,
                y_min_px: y0,
                x_max_px: x1,
                y_max_px: y1,
            },
            confidence: c,
            class_id: 0,
        }
    }

    #[test]
    fn detection_list_push_and_validate() {
        let mut l = DetectionList::default();
        assert!(l.push(det(10.0, 10.0, 40.0, 40.0, 0.9)));
        assert_eq!(l.validate(), Ok(()));
        assert_eq!(l.as_slice().len(), 1);
        for _ in 0..MAX_DETECTIONS {
            l.push(det(1.0, 1.0, 2.0, 2.0, 0.5));
        }
        assert_eq!(l.count as usize, MAX_DETECTIONS);
        assert!(!l.push(det(1.0, 1.0, 2.0, 2.0, 0.5)));
    }

    #[test]
    fn hostile_detection_lists_are_rejected() {
        let l = DetectionList {
            count: 1_000_000,
            ..Default::default()
        };
        assert_eq!(l.validate(), Err(RejectReason::CountOverCapacity));
        assert_eq!(
            l.as_slice().len(),
            MAX_DETECTIONS,
            "as_slice never indexes past capacity"
        );

        let mut l = DetectionList::default();
        l.push(det(40.0, 10.0, 10.0, 40.0, 0.9));
        assert_eq!(l.validate(), Err(RejectReason::BadBox));

        let mut l = DetectionList::default();
        l.push(det(f32::NAN, 10.0, 10.0, 40.0, 0.9));
        assert_eq!(l.validate(), Err(RejectReason::NonFinite));

        let mut l = DetectionList::default();
        l.push(det(1.0, 1.0, 2.0, 2.0, 1.5));
        assert_eq!(l.validate(), Err(RejectReason::OutOfRange));

        let mut l = DetectionList::default();
        l.push(det(1.0, 1.0, 1e9, 2.0, 0.5));
        assert_eq!(l.validate(), Err(RejectReason::BadBox));

        let l = DetectionList {
            format_version: 0,
            ..Default::default()
        };
        assert_eq!(l.validate(), Err(RejectReason::WrongFormatVersion));
    }

    #[test]
    fn hostile_track_lists_are_rejected() {
        let mut l = TrackList::default();
        let mut t = Track {
            track_id: 1,
            ..Default::default()
        };
        t.bbox = PixelBox {
            x_min_px: 0.0,
            y_min_px: 0.0,
            x_max_px: 10.0,
            y_max_px: 10.0,
        };
        l.push(t);
        assert_eq!(l.validate(), Ok(()));
        l.tracks[0].state = 42;
        assert_eq!(l.validate(), Err(RejectReason::UnknownEnumValue));
        l.tracks[0].state = 0;
        l.tracks[0].point_smoothed_camera_mm[2] = f32::INFINITY;
        assert_eq!(l.validate(), Err(RejectReason::NonFinite));
        l.tracks[0].point_smoothed_camera_mm[2] = 500.0;
        l.tracks[0].point_base_mm[0] = f32::NAN;
        assert_eq!(l.validate(), Err(RejectReason::NonFinite));
        l.tracks[0].point_base_mm[0] = 100.0;
        l.tracks[0].point_confidence = 1.5;
        assert_eq!(l.validate(), Err(RejectReason::OutOfRange));
        l.tracks[0].point_confidence = 0.8;
        l.tracks[0].flags = TRACK_FLAG_HAS_BASE_POINT | TRACK_FLAG_OCCLUDED | TRACK_FLAG_CONFIRMED;
        assert_eq!(l.validate(), Ok(()));
        l.tracks[0].flags = 1 << 6;
        assert_eq!(l.validate(), Err(RejectReason::UnknownEnumValue));
        l.tracks[0].flags = 0;
        l.frame_flags = crate::FRAME_FLAG_POSE_VALID;
        l.base_T_camera = [0.0; 16];
        assert_eq!(l.validate(), Err(RejectReason::BadTransform));
        l.count = MAX_TRACKS as u32 + 1;
        assert_eq!(l.validate(), Err(RejectReason::CountOverCapacity));
    }

    #[test]
    fn pick_messages_validate() {
        let mut r = PickRequest {
            format_version: FORMAT_VERSION,
            _pad: 0,
            request_id: 1,
            track_id: 2,
            target_base_mm: [1.0, 2.0, 3.0],
            requested_time_ns: 0,
        };
        assert_eq!(r.validate(), Ok(()));
        r.target_base_mm[1] = f64::NAN;
        assert_eq!(r.validate(), Err(RejectReason::NonFinite));

        let mut res = PickResult::zeroed();
        res.format_version = FORMAT_VERSION;
        res.outcome = 9;
        assert_eq!(res.validate(), Err(RejectReason::UnknownEnumValue));
        res.outcome = PickOutcome::Unknown as u32;
        assert_eq!(
            res.validate(),
            Err(RejectReason::UnknownEnumValue),
            "never an answer"
        );
        res.outcome = PickOutcome::Aborted as u32;
        assert_eq!(res.validate(), Ok(()));
    }

    #[test]
    fn reason_text_round_trips_and_truncates_on_char_boundary() {
        let mut res = PickResult::zeroed();
        res.set_reason("workspace: z below floor");
        assert_eq!(res.reason_text(), "workspace: z below floor");
        let long = "é".repeat(100);
        res.set_reason(&long);
        let back = res.reason_text();
        assert!(back.len() <= REASON_LEN);
        assert!(back.chars().all(|c| c == 'é'));
    }

    #[test]
    fn enum_round_trips() {
        for s in StageId::ALL {
            assert_eq!(StageId::from_u32(s as u32), Some(s));
            assert_eq!(StageId::from_name(s.name()), Some(s));
        }
        assert_eq!(StageId::from_u32(0), None);
        for v in 0..10 {
            assert_eq!(PickPhase::from_u32(v).map(|p| p as u32), Some(v));
        }
        assert_eq!(PickPhase::from_u32(10), None);
    }

    proptest::proptest! {
        #[test]
        fn random_bytes_never_panic_validators(seed in proptest::collection::vec(proptest::num::u8::ANY, core::mem::size_of::<TrackList>())) {
            let t: TrackList = bytemuck::pod_read_unaligned(&seed);
            let _ = t.validate();
            let _ = t.as_slice();
            let d: DetectionList = bytemuck::pod_read_unaligned(&seed[..core::mem::size_of::<DetectionList>()]);
            let _ = d.validate();
            let _ = d.as_slice();
            let a: ArmState = bytemuck::pod_read_unaligned(&seed[..core::mem::size_of::<ArmState>()]);
            let _ = a.validate();
            let s: StageStats = bytemuck::pod_read_unaligned(&seed[..core::mem::size_of::<StageStats>()]);
            let _ = s.validate();
        }
    }

    #[test]
    fn sim_world_state_mask_and_validation() {
        let mut s = SimWorldState::zeroed();
        s.format_version = FORMAT_VERSION;
        s.base_T_tool = crate::IDENTITY_TRANSFORM;
        assert_eq!(s.validate(), Ok(()));
        assert!(s.set_harvested(1) && s.set_harvested(256));
        assert!(!s.set_harvested(0) && !s.set_harvested(257));
        assert!(s.is_harvested(1) && s.is_harvested(256) && !s.is_harvested(2));
        s.plant_offset_mm[3][1] = f32::NAN;
        assert_eq!(s.validate(), Err(RejectReason::NonFinite));
        s.plant_offset_mm[3][1] = 0.0;
        s.fruit_count = 257;
        assert_eq!(s.validate(), Err(RejectReason::CountOverCapacity));
        s.fruit_count = 3;
        s.format_version += 1;
        assert_eq!(s.validate(), Err(RejectReason::WrongFormatVersion));
    }
}
