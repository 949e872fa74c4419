//! What perception publishes: detections in pixels, and tracks with their picking points.

use crate::{all_finite_f32, validate_transform, RejectReason, Transform4, FORMAT_VERSION};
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

    /// The list and every entry.
    pub fn validate(&self) -> Result<(), RejectReason> {
        self.validate_header()?;
        for t in self.as_slice() {
            t.validate()?;
        }
        Ok(())
    }

    /// The list without its entries (format, count, camera pose): a receiver that can use the
    /// good entries of a list checks each entry itself ([`Track::validate`]).
    pub fn validate_header(&self) -> Result<(), RejectReason> {
        if self.format_version != FORMAT_VERSION {
            return Err(RejectReason::WrongFormatVersion);
        }
        if self.count as usize > MAX_TRACKS {
            return Err(RejectReason::CountOverCapacity);
        }
        if self.frame_flags & crate::FRAME_FLAG_POSE_VALID != 0 {
            validate_transform(&self.base_T_camera)?;
        }
        Ok(())
    }
}
