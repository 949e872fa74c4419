//! The tracking stage without its IPC: pairs each detection list with the depth of the frame it
//! was computed on, runs the tracker, and builds the track list to publish.
//!
//! The process (`src/main.rs`) holds received frame samples in shared memory (zero-copy) and
//! looks the detections' frame up there first. Inference lags capture by a frame or more and a
//! subscriber may hold only [`pepper_shared_types::ipc::FRAME_MAX_BORROWED`] samples, so a held
//! frame that must be released before its detections arrive is copied into a [`DepthRing`]:
//! only its depth plane and header, into buffers allocated once.

use crate::depth::{DepthError, DepthInput, DepthPlane};
use crate::tracker::{StepStats, Tracker, TrackerError};
use crate::view::CameraView;
use pepper_config::TrackingConfig;
use pepper_shared_types::{
    DetectionList, FrameHeader, RejectReason, TrackList, FRAME_FLAG_ARM_IN_MOTION, FRAME_FLAG_DEPTH_ALIGNED,
    FRAME_FLAG_POSE_VALID, IDENTITY_TRANSFORM, MAX_TRACKS,
};

/// Frames (depth planes) kept after their samples were released: 8 frames is 270 ms at 30 FPS,
/// more than inference should ever lag.
pub const DEPTH_RING_FRAMES: usize = 8;

/// A frame interval longer than this many frames (a stalled detector) is treated as this long,
/// so that one late list does not throw every track far along its velocity.
pub const MAX_STEP_FRAMES: f64 = 30.0;

#[derive(Debug, Default)]
struct DepthCopy {
    header: FrameHeader,
    depth_z16: Vec<u8>,
    used: bool,
}

/// Copies of recent depth planes, by frame sequence.
#[derive(Debug)]
pub struct DepthRing {
    slots: Vec<DepthCopy>,
    next: usize,
}

impl Default for DepthRing {
    fn default() -> Self {
        Self::new(DEPTH_RING_FRAMES)
    }
}

impl DepthRing {
    pub fn new(frames: usize) -> Self {
        Self {
            slots: (0..frames.max(1)).map(|_| DepthCopy::default()).collect(),
            next: 0,
        }
    }

    /// Copies the depth plane of a validated frame, overwriting the oldest copy. The buffers
    /// grow to the largest plane seen and are reused after that.
    pub fn store(&mut self, header: &FrameHeader, depth_z16: &[u8]) {
        let n = self.slots.len();
        let slot = &mut self.slots[self.next];
        self.next = (self.next + 1) % n;
        slot.header = *header;
        slot.depth_z16.clear();
        slot.depth_z16.extend_from_slice(depth_z16);
        slot.used = true;
    }

    /// The copy of frame `sequence`, if still held.
    pub fn get(&self, sequence: u64) -> Option<(&FrameHeader, &[u8])> {
        self.slots
            .iter()
            .find(|s| s.used && s.header.sequence == sequence)
            .map(|s| (&s.header, s.depth_z16.as_slice()))
    }

    /// Whether frame `sequence` is held.
    pub fn contains(&self, sequence: u64) -> bool {
        self.get(sequence).is_some()
    }
}

/// The depth input of a frame whose header was validated against its payload.
pub fn depth_input<'a>(header: &FrameHeader, depth_z16: &'a [u8]) -> Result<DepthInput<'a>, DepthError> {
    if !header.has_flag(FRAME_FLAG_DEPTH_ALIGNED) {
        return Err(DepthError::NotAligned);
    }
    let plane = DepthPlane::new(header.depth_width, header.depth_height, depth_z16)?;
    DepthInput::new(plane, header.color_intrinsics, header.depth_scale_m)
}

/// What the stage did with one detection list.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Outcome {
    /// The tracker stepped; publish the list.
    Tracked(StepStats),
    /// The frame was taken while the arm moved (paper 2.6): the tracker did not step, so the
    /// tracks neither age nor drift, and they match again once the arm stands still. The list
    /// holds the tracks as they were, flagged with the frame's flags; publish it.
    Suspended,
}

/// Why a detection list was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StageError {
    #[error("rejected detection list: {0}")]
    Rejected(RejectReason),
    #[error(transparent)]
    Tracker(#[from] TrackerError),
}

/// Counters for the stage statistics.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StageCounters {
    pub lists_tracked: u64,
    pub lists_suspended: u64,
    /// Lists tracked without depth (frame not received, released, or unusable).
    pub lists_without_depth: u64,
    /// Tracks left out of a list because it was full.
    pub tracks_truncated: u64,
    /// Tracks left out because they would not validate (a box far outside the image, say):
    /// every receiver would drop them.
    pub tracks_invalid: u64,
}

/// The tracker with the bookkeeping of a stream of detection lists.
#[derive(Debug)]
pub struct TrackingStage {
    tracker: Tracker,
    last_sequence: Option<u64>,
    last_tracked: Option<u64>,
    /// A suspended list came after the last tracked one.
    suspended: bool,
    pub counters: StageCounters,
}

impl TrackingStage {
    pub fn new(cfg: &TrackingConfig, epoch: u32) -> Result<Self, TrackerError> {
        Ok(Self {
            tracker: Tracker::new(cfg, epoch)?,
            last_sequence: None,
            last_tracked: None,
            suspended: false,
            counters: StageCounters::default(),
        })
    }

    pub fn tracker(&self) -> &Tracker {
        &self.tracker
    }

    /// The frame sequence of the last list taken.
    pub fn last_sequence(&self) -> Option<u64> {
        self.last_sequence
    }

    /// Takes one detection list, with the depth and header of its frame when they are at hand,
    /// and fills `out` (stamped `published_time_ns = now_ns`).
    pub fn process(
        &mut self,
        list: &DetectionList,
        frame: Option<(&FrameHeader, DepthInput<'_>)>,
        now_ns: u64,
        out: &mut TrackList,
    ) -> Result<Outcome, StageError> {
        list.validate().map_err(StageError::Rejected)?;
        if self.last_sequence.is_some_and(|s| list.frame_sequence <= s) {
            return Err(StageError::Rejected(RejectReason::StaleSequence));
        }
        // Trust the frame's own flags over the copy in the list when we have the frame.
        let header = frame.as_ref().map(|(h, _)| *h);
        let flags = header.map_or(list.frame_flags, |h| h.flags);
        let outcome = if flags & FRAME_FLAG_ARM_IN_MOTION != 0 {
            self.counters.lists_suspended += 1;
            Outcome::Suspended
        } else {
            // Inference may skip frames: the step spans the frames since the last tracked list.
            // A pause for arm motion is not time the targets moved in, so it counts as one frame.
            let dt = match self.last_tracked {
                Some(s) if !self.suspended => ((list.frame_sequence - s) as f64).min(MAX_STEP_FRAMES),
                _ => 1.0,
            };
            let depth = frame.as_ref().map(|(_, d)| d);
            if depth.is_none() {
                self.counters.lists_without_depth += 1;
            }
            let view = header.and_then(CameraView::from_header);
            let stats = self
                .tracker
                .step_in_view(list.as_slice(), dt, depth, view.as_ref())?;
            self.counters.lists_tracked += 1;
            self.last_tracked = Some(list.frame_sequence);
            self.suspended = false;
            Outcome::Tracked(stats)
        };
        if outcome == Outcome::Suspended {
            self.suspended = true;
        }
        self.last_sequence = Some(list.frame_sequence);

        *out = TrackList::default();
        out.frame_sequence = list.frame_sequence;
        out.frame_capture_time_ns = header.map_or(list.frame_capture_time_ns, |h| h.capture_time_ns);
        out.published_time_ns = now_ns;
        out.frame_flags = flags;
        match header {
            Some(h) if h.has_flag(FRAME_FLAG_POSE_VALID) => out.base_T_camera = h.base_T_camera,
            _ => {
                // Without the frame's header the pose in the list's flags cannot be passed on.
                out.frame_flags &= !FRAME_FLAG_POSE_VALID;
                out.base_T_camera = IDENTITY_TRANSFORM;
            }
        }
        for t in self.tracker.messages() {
            if t.validate().is_err() {
                self.counters.tracks_invalid += 1;
                continue;
            }
            if !out.push(t) {
                self.counters.tracks_truncated += (self.tracker.tracks().len() - MAX_TRACKS) as u64;
                break;
            }
        }
        Ok(outcome)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::tests::d435i;
    use crate::depth::tests::plane_bytes;
    use pepper_config::TrackingPreset;
    use pepper_shared_types::{Detection, DistortionModel, PixelBox, TrackState};

    const W: u32 = 64;
    const H: u32 = 48;

    fn header(sequence: u64, flags: u32) -> FrameHeader {
        let mut h = FrameHeader {
            flags: FRAME_FLAG_DEPTH_ALIGNED | flags,
            sequence,
            capture_time_ns: 1000 + sequence,
            color_width: W,
            color_height: H,
            depth_width: W,
            depth_height: H,
            color_intrinsics: d435i(DistortionModel::None, [0.0; 5]),
            depth_scale_m: 0.001,
            base_T_camera: IDENTITY_TRANSFORM,
            ..Default::default()
        };
        h.color_intrinsics.cx_px = 32.0;
        h.color_intrinsics.cy_px = 24.0;
        h.color_intrinsics.fx_px = 50.0;
        h.color_intrinsics.fy_px = 50.0;
        h
    }

    fn list(sequence: u64, centers: &[[f32; 2]], flags: u32) -> DetectionList {
        let mut l = DetectionList {
            frame_sequence: sequence,
            frame_capture_time_ns: 1000 + sequence,
            frame_flags: flags,
            ..Default::default()
        };
        for c in centers {
            l.push(Detection {
                bbox: PixelBox {
                    x_min_px: c[0] - 4.0,
                    y_min_px: c[1] - 4.0,
                    x_max_px: c[0] + 4.0,
                    y_max_px: c[1] + 4.0,
                },
                confidence: 0.9,
                class_id: 0,
            });
        }
        l
    }

    fn stage() -> TrackingStage {
        TrackingStage::new(&TrackingConfig::preset(TrackingPreset::Default), 9).expect("valid")
    }

    #[test]
    fn ring_keeps_the_newest_frames_by_sequence() {
        let mut r = DepthRing::new(2);
        let d = plane_bytes(W, H, |_, _| 600);
        for s in 1..=3 {
            r.store(&header(s, 0), &d);
        }
        assert!(!r.contains(1));
        assert!(r.contains(2) && r.contains(3));
        let (h, bytes) = r.get(3).expect("held");
        assert_eq!(h.sequence, 3);
        assert_eq!(bytes.len(), (W * H * 2) as usize);
        assert!(depth_input(h, bytes).is_ok());
        assert!(matches!(
            depth_input(&header(3, 0), &bytes[1..]),
            Err(DepthError::SizeMismatch { .. })
        ));
        let mut h = header(3, 0);
        h.flags = 0;
        assert_eq!(depth_input(&h, bytes).err(), Some(DepthError::NotAligned));
    }

    #[test]
    fn tracks_keep_their_ids_and_points_are_back_projected() {
        let mut st = stage();
        let mut out = TrackList::default();
        // 600 mm everywhere except a hole around the second target.
        let d = plane_bytes(W, H, |x, y| {
            if (44..=52).contains(&x) && (20..=28).contains(&y) {
                0
            } else {
                600
            }
        });
        let mut ids = None;
        for s in 10..40u64 {
            let h = header(s, FRAME_FLAG_POSE_VALID);
            let input = depth_input(&h, &d).expect("depth");
            let o = st
                .process(
                    &list(s, &[[32.0, 24.0], [48.0, 24.0]], 0),
                    Some((&h, input)),
                    5,
                    &mut out,
                )
                .expect("tracked");
            assert!(matches!(o, Outcome::Tracked(_)));
            assert_eq!(out.validate(), Ok(()));
            assert_eq!(
                (out.frame_sequence, out.frame_capture_time_ns, out.count),
                (s, 1000 + s, 2)
            );
            let now: Vec<u64> = out.as_slice().iter().map(|t| t.track_id).collect();
            assert!(now.iter().all(|id| crate::ids::epoch_of(*id) == 9));
            assert_eq!(*ids.get_or_insert(now.clone()), now, "ids stable");
        }
        let a = out.as_slice()[0];
        // The principal point at 600 mm is (0, 0, 600).
        for p in [a.point_raw_camera_mm, a.point_smoothed_camera_mm] {
            assert!(
                p[0].abs() < 1e-3 && p[1].abs() < 1e-3 && (p[2] - 600.0).abs() < 1e-3,
                "{p:?}"
            );
        }
        assert!(a.is_stable());
        // The target in the depth hole has no point, and that is no error.
        let b = out.as_slice()[1];
        assert_eq!(b.flags & pepper_shared_types::TRACK_FLAG_HAS_RAW_POINT, 0);
        assert_eq!(out.frame_flags & FRAME_FLAG_POSE_VALID, FRAME_FLAG_POSE_VALID);
        assert_eq!(st.counters.lists_tracked, 30);
    }

    #[test]
    fn bad_and_stale_lists_are_rejected_and_missing_depth_is_counted() {
        let mut st = stage();
        let mut out = TrackList::default();
        let mut bad = list(5, &[[10.0, 10.0]], 0);
        bad.count = 1000;
        assert_eq!(
            st.process(&bad, None, 0, &mut out),
            Err(StageError::Rejected(RejectReason::CountOverCapacity))
        );
        let mut nan = list(5, &[[10.0, 10.0]], 0);
        nan.detections[0].confidence = f32::NAN;
        assert!(matches!(
            st.process(&nan, None, 0, &mut out),
            Err(StageError::Rejected(_))
        ));
        // Without the frame, tracking goes on in the image plane; a pose claimed only by the
        // list's flags is not passed on.
        st.process(
            &list(5, &[[10.0, 10.0]], FRAME_FLAG_POSE_VALID),
            None,
            0,
            &mut out,
        )
        .expect("tracked");
        assert_eq!(out.count, 1);
        assert_eq!(out.frame_flags & FRAME_FLAG_POSE_VALID, 0);
        assert_eq!(st.counters.lists_without_depth, 1);
        for s in [5, 4] {
            assert_eq!(
                st.process(&list(s, &[], 0), None, 0, &mut out),
                Err(StageError::Rejected(RejectReason::StaleSequence))
            );
        }
    }

    #[test]
    fn arm_motion_suspends_tracking_and_tracks_match_afterwards() {
        let mut st = stage();
        let mut out = TrackList::default();
        for s in 1..=5 {
            st.process(&list(s, &[[20.0, 20.0]], 0), None, 0, &mut out)
                .expect("tracked");
        }
        let id = out.as_slice()[0].track_id;
        // 60 frames of arm motion with no (or wild) detections: nothing ages or moves.
        for s in 6..66 {
            let o = st
                .process(
                    &list(s, &[[50.0, 40.0]], FRAME_FLAG_ARM_IN_MOTION),
                    None,
                    0,
                    &mut out,
                )
                .expect("suspended");
            assert_eq!(o, Outcome::Suspended);
            assert_eq!(
                out.frame_flags & FRAME_FLAG_ARM_IN_MOTION,
                FRAME_FLAG_ARM_IN_MOTION
            );
            assert_eq!(out.count, 1);
            assert_eq!(out.as_slice()[0].frames_missing, 0);
        }
        // The frame header's flag wins over the list's copy.
        let h = header(66, FRAME_FLAG_ARM_IN_MOTION);
        let d = plane_bytes(W, H, |_, _| 600);
        let o = st
            .process(
                &list(66, &[[20.0, 20.0]], 0),
                Some((&h, depth_input(&h, &d).expect("d"))),
                0,
                &mut out,
            )
            .expect("suspended");
        assert_eq!(o, Outcome::Suspended);
        st.process(&list(67, &[[20.5, 20.0]], 0), None, 0, &mut out)
            .expect("tracked");
        assert_eq!(out.count, 1);
        let t = out.as_slice()[0];
        assert_eq!((t.track_id, t.state), (id, TrackState::Tracked as u32));
        assert_eq!(st.counters.lists_suspended, 61);
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(256))]
        /// Whatever arrives on the wire, the stage answers with a list or a rejection, never a
        /// panic, and a list it publishes validates.
        #[test]
        fn random_lists_and_headers_never_panic_the_stage(
            list_bytes in proptest::collection::vec(proptest::num::u8::ANY, core::mem::size_of::<DetectionList>()),
            header_bytes in proptest::collection::vec(proptest::num::u8::ANY, core::mem::size_of::<FrameHeader>()),
            count in 0u32..70,
        ) {
            let mut st = stage();
            let mut out = TrackList::default();
            let mut list: DetectionList = bytemuck::pod_read_unaligned(&list_bytes);
            let raw = list;
            let _ = st.process(&raw, None, 0, &mut out);
            // The same garbage with a valid version and count reaches the tracker.
            list.format_version = pepper_shared_types::FORMAT_VERSION;
            list.count = count;
            list.frame_sequence = u64::MAX - 1;
            let h: FrameHeader = bytemuck::pod_read_unaligned(&header_bytes);
            let d = plane_bytes(W, H, |x, y| (x * y) as u16);
            let frame = depth_input(&h, &d).ok().map(|input| (&h, input));
            if st.process(&list, frame, 0, &mut out).is_ok() {
                proptest::prop_assert_eq!(out.validate(), Ok(()));
            }
        }
    }
}
