//! The multi-target tracker of Algorithm 1: association, Kalman filtering and the track
//! lifecycle, plus (with a depth plane) the 3D stage of [`crate::point`].
//!
//! With `state_frame = "base"` and frames that carry a camera pose ([`CameraView`]) each
//! track's junction is also a base-frame point: when the camera moves, every track's filtered
//! center and box are carried into the new view through that point (the Kalman state keeps
//! only the junction's own image motion, sway), a track whose point is outside the new view is
//! not associated, and a miss counts against a track only while the camera is near a pose the
//! track was seen from. So identities survive any camera motion, and a camera that stops
//! somewhere else (at the approach point, at the basket) ages nobody.

use crate::assoc::{iou, AssignError, Assigner, CostMatrix};
use crate::depth::DepthInput;
use crate::ids::TrackIdAllocator;
use crate::kalman::{mahalanobis_sq_with, CenterKalman};
use crate::point::{PointFilter, PointUpdate};
use crate::view::{CameraView, Pose};
use nalgebra::{Matrix2, Matrix4, Vector4};
use pepper_config::{
    AssociationOrder, IouBox, KalmanConfig, MahalanobisCost, NoiseModel, StateFrame, TrackingConfig,
};
use pepper_shared_types::{
    Detection, PixelBox, Track, TrackState, TRACK_FLAG_CONFIRMED, TRACK_FLAG_HAS_BASE_POINT,
    TRACK_FLAG_HAS_RAW_POINT, TRACK_FLAG_HAS_SMOOTHED_POINT, TRACK_FLAG_OCCLUDED, TRACK_FLAG_STABLE,
};

/// Box heights below this are treated as this in the box-height noise model, so that a
/// degenerate box never yields a zero measurement noise.
pub const MIN_NOISE_BOX_HEIGHT_PX: f64 = 1.0;

/// Why a tracker cannot run or could not take a frame.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TrackerError {
    #[error("invalid tracking configuration: {0}")]
    Config(String),
    #[error("frame interval must be a positive finite number of frames; got {0}")]
    BadInterval(f64),
    #[error(transparent)]
    Assign(#[from] AssignError),
}

/// Process and measurement noise of a track with box height `box_h_px`, for a step of `dt`
/// frames. `Q` grows linearly with `dt` (a random walk per frame), which is the paper's
/// `Q = q I4` at `dt = 1`.
pub fn noise_matrices(k: &KalmanConfig, box_h_px: f64, dt: f64) -> (Matrix4<f64>, Matrix2<f64>) {
    match k.noise_model {
        NoiseModel::Fixed => (Matrix4::identity() * (k.q * dt), Matrix2::identity() * k.r),
        NoiseModel::BoxHeight => {
            let h = box_h_px.max(MIN_NOISE_BOX_HEIGHT_PX);
            let sp = (k.position_std_per_height * h).powi(2);
            let sv = (k.velocity_std_per_height * h).powi(2);
            (
                Matrix4::from_diagonal(&Vector4::new(sp, sp, sv, sv)) * dt,
                Matrix2::identity() * sp,
            )
        }
    }
}

/// One live track.
#[derive(Debug, Clone)]
pub struct TrackEntry {
    pub id: u64,
    pub kf: CenterKalman,
    /// Width and height of the last matched detection.
    pub size_px: [f64; 2],
    pub confidence: f32,
    pub state: TrackState,
    /// Frames since birth, the birth frame counted as 1.
    pub age_frames: u32,
    pub frames_missing: u32,
    /// Frames with a matched detection, the birth frame included.
    pub hits: u32,
    /// Matched in `min_hits` frames: a target, not a one-off.
    pub confirmed: bool,
    /// This frame's matched detection (index into the step's input), if any.
    pub detection_index: Option<usize>,
    /// Inside this frame's view (always, without a camera pose or a base-frame point).
    pub in_view: bool,
    /// Camera poses the track was seen from: at birth and at its last match (`base` frame).
    pub seen_from: [Option<Pose>; 2],
    /// The box size at its last match and the camera-frame depth of the base point then: the
    /// box of any other view scales from it.
    pub size_at_depth: Option<([f64; 2], f64)>,
    /// The 3D history, kept in the base frame when the tracker knows the camera pose.
    pub points: PointFilter,
    /// This frame's 3D result.
    pub last_point: PointUpdate,
}

impl TrackEntry {
    /// The track's box: the filtered center with the last detection's size (Algorithm 1 line 11).
    pub fn bbox(&self) -> PixelBox {
        box_at(self.kf.center_px(), self.size_px)
    }

    /// The junction in the base frame: the smoothed point while the history is kept there.
    pub fn base_point_mm(&self) -> Option<[f64; 3]> {
        self.points.smoothed_mm()
    }

    /// The wire form, for a camera whose pose is `view` (`None`: the history is in the camera
    /// frame, and no base-frame point is known).
    fn message(&self, base_frame: Option<&CameraView>) -> Track {
        let c = self.kf.center_px();
        let mut flags = 0;
        let mut raw = [0.0f32; 3];
        if let Some(p) = self.last_point.raw_mm {
            raw = p.map(|v| v as f32);
            flags |= TRACK_FLAG_HAS_RAW_POINT;
        }
        let mut smoothed = [0.0f32; 3];
        let mut base = [0.0f32; 3];
        if let Some(p) = self.points.smoothed_mm() {
            let camera = base_frame.map_or(p, |v| v.camera_T_base.apply(p));
            smoothed = camera.map(|v| v as f32);
            flags |= TRACK_FLAG_HAS_SMOOTHED_POINT;
            if base_frame.is_some() {
                base = p.map(|v| v as f32);
                flags |= TRACK_FLAG_HAS_BASE_POINT;
            }
        }
        if self.points.is_stable() {
            flags |= TRACK_FLAG_STABLE;
        }
        if self.last_point.behind_occluder {
            flags |= TRACK_FLAG_OCCLUDED;
        }
        if self.confirmed {
            flags |= TRACK_FLAG_CONFIRMED;
        }
        Track {
            track_id: self.id,
            bbox: self.bbox(),
            center_filtered_px: [c[0] as f32, c[1] as f32],
            point_raw_camera_mm: raw,
            point_smoothed_camera_mm: smoothed,
            point_base_mm: base,
            point_confidence: self.points.confidence() as f32,
            confidence: self.confidence,
            state: self.state as u32,
            flags,
            age_frames: self.age_frames,
            frames_missing: self.frames_missing,
            _pad: 0,
        }
    }

    /// Whether the camera at `pose` is near a pose this track was seen from.
    fn seen_near(&self, pose: &Pose, cfg: &TrackingConfig) -> bool {
        self.seen_from
            .iter()
            .flatten()
            .any(|p| p.near(pose, cfg.same_view_mm, cfg.same_view_deg))
    }
}

fn box_at(center: [f64; 2], size: [f64; 2]) -> PixelBox {
    PixelBox::around(center, [size[0] * 0.5, size[1] * 0.5])
}

fn detection_center(d: &Detection) -> [f64; 2] {
    let c = d.bbox.center_px();
    [c[0] as f64, c[1] as f64]
}

/// What one step did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StepStats {
    /// Detections refused as malformed (non-finite or inverted box, confidence out of 0..=1).
    pub detections_rejected: u32,
    pub matched: u32,
    /// Of `matched`: taken by the IoU-only recovery after the fused assignment.
    pub recovered: u32,
    pub born: u32,
    pub dropped: u32,
    /// Births refused because the id epoch is exhausted (restart with a new epoch).
    pub births_refused: u32,
    /// Tracks that got a raw 3D point this frame.
    pub points_measured: u32,
    /// Tracks left alone this frame: outside the view, or not seen from near this camera pose.
    pub out_of_view: u32,
}

/// Per-track, per-frame association scratch.
#[derive(Debug, Default)]
struct Scratch {
    cost: CostMatrix,
    assigner: Assigner,
    matches: Vec<(usize, usize)>,
    valid: Vec<usize>,
    track_box: Vec<PixelBox>,
    s_inv: Vec<Option<Matrix2<f64>>>,
    r: Vec<Matrix2<f64>>,
    eligible: Vec<bool>,
    det_used: Vec<bool>,
    track_used: Vec<bool>,
    level_rows: Vec<usize>,
    level_cols: Vec<usize>,
    level_cost: CostMatrix,
    level_matches: Vec<(usize, usize)>,
}

/// The tracker.
#[derive(Debug)]
pub struct Tracker {
    cfg: TrackingConfig,
    ids: TrackIdAllocator,
    tracks: Vec<TrackEntry>,
    scratch: Scratch,
    frames: u64,
    /// `base` frame: the camera of the last frame with a pose (the history of every track is
    /// in the base frame from the first such frame on).
    view: Option<CameraView>,
}

impl Tracker {
    /// A tracker issuing ids of `epoch` (see [`crate::ids`]).
    pub fn new(cfg: &TrackingConfig, epoch: u32) -> Result<Self, TrackerError> {
        cfg.check().map_err(|errors| {
            TrackerError::Config(
                errors
                    .iter()
                    .map(|e| e.to_string())
                    .collect::<Vec<_>>()
                    .join("; "),
            )
        })?;
        Ok(Self {
            cfg: cfg.clone(),
            ids: TrackIdAllocator::new(epoch),
            tracks: Vec::new(),
            scratch: Scratch::default(),
            frames: 0,
            view: None,
        })
    }

    pub fn config(&self) -> &TrackingConfig {
        &self.cfg
    }

    /// Live tracks in order of birth.
    pub fn tracks(&self) -> &[TrackEntry] {
        &self.tracks
    }

    /// Frames stepped so far.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// The camera the base-frame points are seen from (the last frame with a pose).
    pub fn view(&self) -> Option<&CameraView> {
        self.view.as_ref()
    }

    /// One frame of Algorithm 1 in the image plane: `dt_frames` frames after the previous one
    /// (1 for consecutive frames), with the frame's depth when the 3D stage should run.
    pub fn step(
        &mut self,
        detections: &[Detection],
        dt_frames: f64,
        depth: Option<&DepthInput<'_>>,
    ) -> Result<StepStats, TrackerError> {
        self.step_in_view(detections, dt_frames, depth, None)
    }

    /// [`Self::step`] for a frame taken by the camera `view` (its pose valid), which the
    /// `base` state frame carries every track into. A frame without a view is taken to be
    /// seen from where the last one was.
    pub fn step_in_view(
        &mut self,
        detections: &[Detection],
        dt_frames: f64,
        depth: Option<&DepthInput<'_>>,
        view: Option<&CameraView>,
    ) -> Result<StepStats, TrackerError> {
        if !(dt_frames.is_finite() && dt_frames > 0.0) {
            return Err(TrackerError::BadInterval(dt_frames));
        }
        let mut stats = StepStats::default();
        let base = self.cfg.state_frame == StateFrame::Base;
        let view = if base { view } else { None };
        if let Some(v) = view {
            match self.view {
                // The histories were in the camera frame until now: start them again, seen
                // from here.
                None => {
                    for t in &mut self.tracks {
                        t.points.clear();
                        t.seen_from = [Some(v.base_T_camera); 2];
                    }
                }
                Some(prev) => carry_into_view(&mut self.tracks, &prev, v),
            }
            self.view = Some(*v);
        }
        let cfg = &self.cfg;
        let s = &mut self.scratch;
        let current = self.view;

        s.valid.clear();
        for (i, d) in detections.iter().enumerate() {
            if d.bbox.validate().is_ok() && d.confidence.is_finite() && (0.0..=1.0).contains(&d.confidence) {
                s.valid.push(i);
            } else {
                stats.detections_rejected += 1;
            }
        }

        // Predict every track; remember the box IoU is taken against and S^-1; decide which
        // tracks this frame can see.
        s.track_box.clear();
        s.s_inv.clear();
        s.r.clear();
        s.eligible.clear();
        for t in &mut self.tracks {
            let last_box = t.bbox();
            let (q, r) = noise_matrices(&cfg.kalman, t.size_px[1], dt_frames);
            t.kf.predict(dt_frames, &q);
            s.track_box.push(match cfg.iou_box {
                IouBox::Last => last_box,
                IouBox::Predicted => t.bbox(),
            });
            s.s_inv.push(t.kf.innovation_inverse(&r));
            s.r.push(r);
            t.detection_index = None;
            t.in_view = match (&current, t.base_point_mm()) {
                (Some(v), Some(p)) => {
                    let (c, px) = v.project(p);
                    c[2] >= cfg.min_depth_mm && px.is_some_and(|px| v.contains(px))
                }
                // Without a base-frame point the image-plane state holds only where it was
                // measured.
                (Some(v), None) => t.seen_near(&v.base_T_camera, cfg),
                (None, _) => true,
            };
            s.eligible.push(t.in_view);
            stats.out_of_view += u32::from(!t.in_view);
        }

        // Cost matrix: tracks x valid detections, gated pairs infeasible.
        s.cost.reset(self.tracks.len(), s.valid.len());
        for (ti, t) in self.tracks.iter().enumerate() {
            if !s.eligible[ti] {
                continue;
            }
            let pred = t.kf.center_px();
            for (j, &di) in s.valid.iter().enumerate() {
                let d = &detections[di];
                let overlap = iou(&s.track_box[ti], &d.bbox);
                if overlap < cfg.iou_gate {
                    continue;
                }
                if cfg.iou_only {
                    s.cost.set(ti, j, 1.0 - overlap);
                    continue;
                }
                let Some(s_inv) = &s.s_inv[ti] else { continue };
                let d2 = mahalanobis_sq_with(s_inv, pred, detection_center(d));
                // Also rejects NaN.
                if d2.is_nan() || d2 > cfg.mahalanobis_gate {
                    continue;
                }
                let ratio = d2 / cfg.mahalanobis_gate;
                let m = match cfg.mahalanobis_cost {
                    MahalanobisCost::Distance => ratio.sqrt(),
                    MahalanobisCost::Squared => ratio,
                }
                .min(1.0);
                s.cost.set(
                    ti,
                    j,
                    cfg.lambda_iou * (1.0 - overlap) + cfg.lambda_mahalanobis * m,
                );
            }
        }
        match cfg.association {
            AssociationOrder::Global => s.assigner.solve(&s.cost, &mut s.matches)?,
            AssociationOrder::Cascade => {
                s.matches.clear();
                s.det_used.clear();
                s.det_used.resize(s.valid.len(), false);
                let max_level = self.tracks.iter().map(|t| t.frames_missing).max().unwrap_or(0);
                for level in 0..=max_level {
                    s.level_rows.clear();
                    s.level_rows
                        .extend((0..self.tracks.len()).filter(|&i| self.tracks[i].frames_missing == level));
                    if s.level_rows.is_empty() {
                        continue;
                    }
                    s.level_cols.clear();
                    s.level_cols
                        .extend((0..s.valid.len()).filter(|&j| !s.det_used[j]));
                    if s.level_cols.is_empty() {
                        break;
                    }
                    solve_part(s, None)?;
                }
            }
        }

        // Recovery: what the motion gate left over, by IoU alone.
        if cfg.recover_by_iou && !cfg.iou_only {
            s.det_used.clear();
            s.det_used.resize(s.valid.len(), false);
            s.track_used.clear();
            s.track_used.resize(self.tracks.len(), false);
            for &(ti, j) in &s.matches {
                s.track_used[ti] = true;
                s.det_used[j] = true;
            }
            s.level_rows.clear();
            s.level_rows
                .extend((0..self.tracks.len()).filter(|&i| s.eligible[i] && !s.track_used[i]));
            s.level_cols.clear();
            s.level_cols
                .extend((0..s.valid.len()).filter(|&j| !s.det_used[j]));
            if !s.level_rows.is_empty() && !s.level_cols.is_empty() {
                let before = s.matches.len();
                solve_part(s, Some((detections, cfg.iou_gate)))?;
                stats.recovered = (s.matches.len() - before) as u32;
            }
        }

        // Matched tracks: update. Unmatched: predicted only.
        s.det_used.clear();
        s.det_used.resize(s.valid.len(), false);
        s.track_used.clear();
        s.track_used.resize(self.tracks.len(), false);
        for &(ti, j) in &s.matches {
            let di = s.valid[j];
            let d = &detections[di];
            let t = &mut self.tracks[ti];
            t.kf.update(detection_center(d), &s.r[ti]);
            t.size_px = [d.bbox.width_px() as f64, d.bbox.height_px() as f64];
            t.confidence = d.confidence;
            t.state = TrackState::Tracked;
            t.frames_missing = 0;
            t.hits += 1;
            t.confirmed |= t.hits >= cfg.min_hits;
            t.detection_index = Some(di);
            if let Some(v) = &current {
                t.seen_from[1] = Some(v.base_T_camera);
            }
            s.track_used[ti] = true;
            s.det_used[j] = true;
            stats.matched += 1;
        }
        for (ti, t) in self.tracks.iter_mut().enumerate() {
            t.age_frames = t.age_frames.saturating_add(1);
            if s.track_used[ti] {
                continue;
            }
            t.state = TrackState::Missing;
            // A miss is evidence only where the track could have been seen from.
            let counts = match &current {
                Some(v) => t.in_view && t.seen_near(&v.base_T_camera, cfg),
                None => true,
            };
            if counts {
                t.frames_missing = t.frames_missing.saturating_add(1);
            }
        }

        // Tracks past max_frames_missing are dropped (Algorithm 1 line 5, done at the end of the
        // frame so that no dead track is published), and so are unconfirmed tracks that missed.
        let before = self.tracks.len();
        let max_missing = cfg.max_frames_missing;
        self.tracks
            .retain(|t| t.frames_missing <= max_missing && (t.confirmed || t.frames_missing == 0));
        stats.dropped = (before - self.tracks.len()) as u32;

        // Unmatched detections start tracks.
        for (j, &di) in s.valid.iter().enumerate() {
            if s.det_used[j] {
                continue;
            }
            let Some(id) = self.ids.next_id() else {
                stats.births_refused += 1;
                continue;
            };
            let d = &detections[di];
            let seen = current.map(|v| v.base_T_camera);
            self.tracks.push(TrackEntry {
                id,
                kf: CenterKalman::new(
                    detection_center(d),
                    cfg.kalman.p0_position,
                    cfg.kalman.p0_velocity,
                ),
                size_px: [d.bbox.width_px() as f64, d.bbox.height_px() as f64],
                confidence: d.confidence,
                state: TrackState::Tracked,
                age_frames: 1,
                frames_missing: 0,
                hits: 1,
                confirmed: cfg.min_hits <= 1,
                detection_index: Some(di),
                in_view: true,
                seen_from: [seen, seen],
                size_at_depth: None,
                points: PointFilter::new(cfg),
                last_point: PointUpdate::default(),
            });
            stats.born += 1;
        }

        // The 3D stage (Algorithm 1 lines 18-29), in the base frame when the pose is known.
        let frame_T_camera = current.map_or(Pose::IDENTITY, |v| v.base_T_camera);
        for t in &mut self.tracks {
            t.last_point = PointUpdate::default();
            let Some(depth) = depth else { continue };
            if !t.in_view || (t.state == TrackState::Missing && !cfg.sample_missing_tracks) {
                continue;
            }
            let bbox = t.bbox();
            t.last_point = t
                .points
                .observe_from(depth, t.kf.center_px(), &bbox, &frame_T_camera, cfg);
            if t.last_point.raw_mm.is_some() {
                stats.points_measured += 1;
            }
        }
        if let Some(v) = &current {
            for t in &mut self.tracks {
                if let (Some(_), Some(p)) = (t.detection_index, t.base_point_mm()) {
                    let z = v.camera_T_base.apply(p)[2];
                    if z > 0.0 {
                        t.size_at_depth = Some((t.size_px, z));
                    }
                }
            }
        }

        self.frames += 1;
        Ok(stats)
    }

    /// The tracks as messages, in order of birth; their camera-frame points as seen from the
    /// last frame's camera.
    pub fn messages(&self) -> impl Iterator<Item = Track> + '_ {
        self.tracks.iter().map(|t| t.message(self.view.as_ref()))
    }
}

/// Points nearer the camera than this are not carried into a new view (mm).
const MIN_CARRY_DEPTH_MM: f64 = 100.0;

/// The camera moved from `prev` to `now`: moves every track with a base-frame point by the
/// image motion of that point (and scales its box and velocity by the change of its depth),
/// so the Kalman state keeps only the junction's own motion in the image.
fn carry_into_view(tracks: &mut [TrackEntry], prev: &CameraView, now: &CameraView) {
    if prev.base_T_camera == now.base_T_camera {
        return;
    }
    for t in tracks {
        let Some(p) = t.base_point_mm() else { continue };
        let (c_new, Some(px_new)) = now.project(p) else {
            continue;
        };
        // Nearer than any depth camera sees (the D435i from about 100 mm): the box would grow
        // without bound as the lens passes the junction; the track keeps what it had.
        if c_new[2] < MIN_CARRY_DEPTH_MM {
            continue;
        }
        let (c_old, px_old) = prev.project(p);
        // The track's offset from its point's projection (sway, detector bias) carries over
        // while the point was in front of the old camera.
        let offset = match px_old {
            Some(o) => {
                let c = t.kf.center_px();
                [c[0] - o[0], c[1] - o[1]]
            }
            None => [0.0, 0.0],
        };
        let scale = if px_old.is_some() && c_old[2] > 0.0 && c_new[2] > 0.0 {
            c_old[2] / c_new[2]
        } else {
            1.0
        };
        t.kf.x[0] = px_new[0] + offset[0] * scale;
        t.kf.x[1] = px_new[1] + offset[1] * scale;
        t.kf.x[2] *= scale;
        t.kf.x[3] *= scale;
        // The box from the size it had at its last match, so that it does not drift through
        // views where the point was behind the camera.
        t.size_px = match t.size_at_depth {
            Some((size, z)) if c_new[2] > 0.0 => size.map(|v| v * z / c_new[2]),
            _ => t.size_px.map(|v| v * scale),
        };
    }
}

/// Solves the sub-problem `s.level_rows` x `s.level_cols` and appends its pairs to
/// `s.matches`: on the full cost matrix's entries, or with `iou_only = Some((detections,
/// gate))` on `1 - IoU` of each track's association box, pairs below the gate infeasible.
fn solve_part(s: &mut Scratch, iou_only: Option<(&[Detection], f64)>) -> Result<(), TrackerError> {
    s.level_cost.reset(s.level_rows.len(), s.level_cols.len());
    for (r, &ti) in s.level_rows.iter().enumerate() {
        for (c, &j) in s.level_cols.iter().enumerate() {
            let x = match iou_only {
                Some((dets, gate)) => {
                    let o = iou(&s.track_box[ti], &dets[s.valid[j]].bbox);
                    (o >= gate).then_some(1.0 - o)
                }
                None => s.cost.get(ti, j),
            };
            if let Some(x) = x {
                s.level_cost.set(r, c, x);
            }
        }
    }
    s.assigner.solve(&s.level_cost, &mut s.level_matches)?;
    for &(r, c) in &s.level_matches {
        let (ti, j) = (s.level_rows[r], s.level_cols[c]);
        s.matches.push((ti, j));
        s.det_used[j] = true;
    }
    Ok(())
}

#[cfg(test)]
mod tests;
