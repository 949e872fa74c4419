//! The multi-target tracker of Algorithm 1: association, Kalman filtering and the track
//! lifecycle, plus (with a depth plane) the 3D stage of [`crate::point`].

use crate::assoc::{iou, AssignError, Assigner, CostMatrix};
use crate::depth::DepthInput;
use crate::ids::TrackIdAllocator;
use crate::kalman::{mahalanobis_sq_with, CenterKalman};
use crate::point::{PointFilter, PointUpdate};
use nalgebra::{Matrix2, Matrix4, Vector4};
use pepper_config::{AssociationOrder, IouBox, KalmanConfig, MahalanobisCost, NoiseModel, TrackingConfig};
use pepper_shared_types::{
    Detection, PixelBox, Track, TrackState, TRACK_FLAG_HAS_RAW_POINT, TRACK_FLAG_HAS_SMOOTHED_POINT,
    TRACK_FLAG_STABLE,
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
    /// This frame's matched detection (index into the step's input), if any.
    pub detection_index: Option<usize>,
    pub points: PointFilter,
    /// This frame's 3D result.
    pub last_point: PointUpdate,
}

impl TrackEntry {
    /// The track's box: the filtered center with the last detection's size (Algorithm 1 line 11).
    pub fn bbox(&self) -> PixelBox {
        box_at(self.kf.center_px(), self.size_px)
    }

    /// The wire form.
    pub fn to_message(&self) -> Track {
        let c = self.kf.center_px();
        let mut flags = 0;
        let mut raw = [0.0f32; 3];
        if let Some(p) = self.last_point.raw_mm {
            raw = p.map(|v| v as f32);
            flags |= TRACK_FLAG_HAS_RAW_POINT;
        }
        let mut smoothed = [0.0f32; 3];
        if let Some(p) = self.points.smoothed_mm() {
            smoothed = p.map(|v| v as f32);
            flags |= TRACK_FLAG_HAS_SMOOTHED_POINT;
        }
        if self.points.is_stable() {
            flags |= TRACK_FLAG_STABLE;
        }
        Track {
            track_id: self.id,
            bbox: self.bbox(),
            center_filtered_px: [c[0] as f32, c[1] as f32],
            point_raw_camera_mm: raw,
            point_smoothed_camera_mm: smoothed,
            confidence: self.confidence,
            state: self.state as u32,
            flags,
            age_frames: self.age_frames,
            frames_missing: self.frames_missing,
            _pad: 0,
        }
    }
}

fn box_at(center: [f64; 2], size: [f64; 2]) -> PixelBox {
    PixelBox {
        x_min_px: (center[0] - size[0] * 0.5) as f32,
        y_min_px: (center[1] - size[1] * 0.5) as f32,
        x_max_px: (center[0] + size[0] * 0.5) as f32,
        y_max_px: (center[1] + size[1] * 0.5) as f32,
    }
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
    pub born: u32,
    pub dropped: u32,
    /// Births refused because the id epoch is exhausted (restart with a new epoch).
    pub births_refused: u32,
    /// Tracks that got a raw 3D point this frame.
    pub points_measured: u32,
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
    det_used: Vec<bool>,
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

    /// One frame of Algorithm 1: `dt_frames` frames after the previous one (1 for consecutive
    /// frames), with the frame's depth when the 3D stage should run.
    pub fn step(
        &mut self,
        detections: &[Detection],
        dt_frames: f64,
        depth: Option<&DepthInput<'_>>,
    ) -> Result<StepStats, TrackerError> {
        if !(dt_frames.is_finite() && dt_frames > 0.0) {
            return Err(TrackerError::BadInterval(dt_frames));
        }
        let mut stats = StepStats::default();
        let cfg = &self.cfg;
        let s = &mut self.scratch;

        s.valid.clear();
        for (i, d) in detections.iter().enumerate() {
            if d.bbox.validate().is_ok() && d.confidence.is_finite() && (0.0..=1.0).contains(&d.confidence) {
                s.valid.push(i);
            } else {
                stats.detections_rejected += 1;
            }
        }

        // Predict every track; remember the box IoU is taken against and S^-1.
        s.track_box.clear();
        s.s_inv.clear();
        s.r.clear();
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
        }

        // Cost matrix: tracks x valid detections, gated pairs infeasible.
        s.cost.reset(self.tracks.len(), s.valid.len());
        for (ti, t) in self.tracks.iter().enumerate() {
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
                    s.level_cost.reset(s.level_rows.len(), s.level_cols.len());
                    for (r, &ti) in s.level_rows.iter().enumerate() {
                        for (c, &j) in s.level_cols.iter().enumerate() {
                            if let Some(x) = s.cost.get(ti, j) {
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
                }
            }
        }

        // Matched tracks: update. Unmatched: predicted only.
        s.det_used.clear();
        s.det_used.resize(s.valid.len(), false);
        let mut matched_track = vec![false; self.tracks.len()];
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
            t.detection_index = Some(di);
            matched_track[ti] = true;
            s.det_used[j] = true;
            stats.matched += 1;
        }
        for (t, matched) in self.tracks.iter_mut().zip(&matched_track) {
            t.age_frames = t.age_frames.saturating_add(1);
            if !matched {
                t.state = TrackState::Missing;
                t.frames_missing = t.frames_missing.saturating_add(1);
            }
        }

        // Tracks past max_frames_missing are dropped (Algorithm 1 line 5, done at the end of the
        // frame so that no dead track is published).
        let before = self.tracks.len();
        let max_missing = cfg.max_frames_missing;
        self.tracks.retain(|t| t.frames_missing <= max_missing);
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
                detection_index: Some(di),
                points: PointFilter::new(cfg),
                last_point: PointUpdate::default(),
            });
            stats.born += 1;
        }

        // The 3D stage (Algorithm 1 lines 18-29).
        for t in &mut self.tracks {
            t.last_point = PointUpdate::default();
            let Some(depth) = depth else { continue };
            if t.state == TrackState::Missing && !cfg.sample_missing_tracks {
                continue;
            }
            t.last_point = t.points.observe(depth, t.kf.center_px(), cfg);
            if t.last_point.raw_mm.is_some() {
                stats.points_measured += 1;
            }
        }

        self.frames += 1;
        Ok(stats)
    }

    /// The tracks as messages, in order of birth.
    pub fn messages(&self) -> impl Iterator<Item = Track> + '_ {
        self.tracks.iter().map(TrackEntry::to_message)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pepper_config::TrackingPreset;

    pub(crate) fn det(cx: f32, cy: f32, w: f32, h: f32) -> Detection {
        Detection {
            bbox: PixelBox {
                x_min_px: cx - w / 2.0,
                y_min_px: cy - h / 2.0,
                x_max_px: cx + w / 2.0,
                y_max_px: cy + h / 2.0,
            },
            confidence: 0.9,
            class_id: 0,
        }
    }

    /// Two 40 px boxes 200 px apart.
    fn two_boxes() -> [Detection; 2] {
        [det(100.0, 100.0, 40.0, 40.0), det(300.0, 100.0, 40.0, 40.0)]
    }

    fn tracker(preset: TrackingPreset) -> Tracker {
        Tracker::new(&TrackingConfig::preset(preset), 3).expect("valid")
    }

    #[test]
    fn detections_start_tracks_with_epoch_ids() {
        let mut t = tracker(TrackingPreset::Paper);
        let st = t.step(&two_boxes(), 1.0, None).expect("step");
        assert_eq!(st.born, 2);
        let ids: Vec<u64> = t.tracks().iter().map(|x| x.id).collect();
        assert_eq!(ids, vec![(3u64 << 32) | 1, (3u64 << 32) | 2]);
        assert!(t
            .tracks()
            .iter()
            .all(|x| x.state == TrackState::Tracked && x.age_frames == 1));
    }

    #[test]
    fn static_targets_keep_their_ids() {
        for preset in TrackingPreset::ALL {
            let mut t = tracker(preset);
            for _ in 0..50 {
                let st = t.step(&two_boxes(), 1.0, None).expect("step");
                assert_eq!(st.born + st.matched, 2);
            }
            assert_eq!(t.tracks().len(), 2, "{preset}");
            assert!(t.tracks().iter().all(|x| x.hits == 50 && x.age_frames == 50));
        }
    }

    #[test]
    fn unmatched_tracks_coast_then_drop() {
        let mut cfg = TrackingConfig::preset(TrackingPreset::Paper);
        cfg.max_frames_missing = 3;
        let mut t = Tracker::new(&cfg, 0).expect("valid");
        // Constant velocity of 2 px per frame, then the detection disappears.
        for k in 0..20 {
            t.step(&[det(100.0 + 2.0 * k as f32, 100.0, 40.0, 40.0)], 1.0, None)
                .expect("step");
        }
        let x_before = t.tracks()[0].kf.center_px()[0];
        for missing in 1..=3 {
            let st = t.step(&[], 1.0, None).expect("step");
            assert_eq!(st.dropped, 0);
            let tr = &t.tracks()[0];
            assert_eq!(tr.state, TrackState::Missing);
            assert_eq!(tr.frames_missing, missing);
            // Predict only: it keeps moving with its velocity.
            let x = tr.kf.center_px()[0];
            assert!(
                (x - x_before - 2.0 * missing as f64).abs() < 0.5,
                "{x} vs {x_before}"
            );
        }
        let st = t.step(&[], 1.0, None).expect("step");
        assert_eq!(st.dropped, 1);
        assert!(t.tracks().is_empty());
    }

    #[test]
    fn a_coasting_track_is_recovered_by_its_prediction() {
        let mut t = tracker(TrackingPreset::Default);
        for k in 0..20 {
            t.step(&[det(100.0 + 3.0 * k as f32, 100.0, 40.0, 40.0)], 1.0, None)
                .expect("step");
        }
        for _ in 0..3 {
            t.step(&[], 1.0, None).expect("step");
        }
        let st = t
            .step(&[det(100.0 + 3.0 * 23.0, 100.0, 40.0, 40.0)], 1.0, None)
            .expect("step");
        assert_eq!((st.matched, st.born), (1, 0));
        assert_eq!(t.tracks()[0].id, (3u64 << 32) | 1);
    }

    #[test]
    fn gates_make_pairs_infeasible() {
        // A jump that keeps IoU >= 0.5 but is far outside the paper's R = 1 px^2 gate.
        let mut t = tracker(TrackingPreset::Paper);
        for _ in 0..30 {
            t.step(&[det(100.0, 100.0, 40.0, 40.0)], 1.0, None).expect("step");
        }
        let st = t.step(&[det(106.0, 100.0, 40.0, 40.0)], 1.0, None).expect("step");
        assert_eq!((st.matched, st.born), (0, 1), "Mahalanobis gate");
        // The same jump is accepted by IoU alone ...
        let mut cfg = TrackingConfig::preset(TrackingPreset::Paper);
        cfg.iou_only = true;
        let mut t = Tracker::new(&cfg, 0).expect("valid");
        for _ in 0..30 {
            t.step(&[det(100.0, 100.0, 40.0, 40.0)], 1.0, None).expect("step");
        }
        let st = t.step(&[det(106.0, 100.0, 40.0, 40.0)], 1.0, None).expect("step");
        assert_eq!((st.matched, st.born), (1, 0));
        // ... and by the default preset, whose noise scales with the 40 px box.
        let mut t = tracker(TrackingPreset::Default);
        for _ in 0..30 {
            t.step(&[det(100.0, 100.0, 40.0, 40.0)], 1.0, None).expect("step");
        }
        let st = t.step(&[det(106.0, 100.0, 40.0, 40.0)], 1.0, None).expect("step");
        assert_eq!((st.matched, st.born), (1, 0));
        // IoU below the gate is infeasible in every mode: 40 px box moved by 20 px, IoU 1/3.
        let st = t.step(&[det(126.0, 100.0, 40.0, 40.0)], 1.0, None).expect("step");
        assert_eq!((st.matched, st.born), (0, 1));
    }

    #[test]
    fn fused_cost_prefers_the_detection_the_motion_predicts() {
        // Two candidate detections with equal IoU against the last box; the track moves right,
        // so the fused cost must take the one ahead of it.
        let mut cfg = TrackingConfig::preset(TrackingPreset::Default);
        cfg.iou_box = IouBox::Last;
        let mut t = Tracker::new(&cfg, 0).expect("valid");
        for k in 0..30 {
            t.step(&[det(100.0 + 2.0 * k as f32, 100.0, 40.0, 40.0)], 1.0, None)
                .expect("step");
        }
        let x = t.tracks()[0].bbox().center_px()[0];
        let ahead = det(x + 4.0, 100.0, 40.0, 40.0);
        let behind = det(x - 4.0, 100.0, 40.0, 40.0);
        t.step(&[behind, ahead], 1.0, None).expect("step");
        assert_eq!(t.tracks()[0].detection_index, Some(1));
    }

    #[test]
    fn malformed_detections_are_counted_and_skipped() {
        let mut t = tracker(TrackingPreset::Default);
        let mut bad = det(100.0, 100.0, 40.0, 40.0);
        bad.bbox.x_min_px = f32::NAN;
        let mut inverted = det(100.0, 100.0, 40.0, 40.0);
        std::mem::swap(&mut inverted.bbox.x_min_px, &mut inverted.bbox.x_max_px);
        let mut conf = det(10.0, 10.0, 4.0, 4.0);
        conf.confidence = 2.0;
        let st = t
            .step(&[bad, inverted, conf, det(5.0, 5.0, 4.0, 4.0)], 1.0, None)
            .expect("step");
        assert_eq!((st.detections_rejected, st.born), (3, 1));
        assert_eq!(t.tracks()[0].detection_index, Some(3));
        assert!(matches!(
            t.step(&[], 0.0, None),
            Err(TrackerError::BadInterval(_))
        ));
        assert!(matches!(
            t.step(&[], f64::NAN, None),
            Err(TrackerError::BadInterval(_))
        ));
    }

    #[test]
    fn bad_config_is_refused() {
        let cfg = TrackingConfig {
            smoothing_alpha: 2.0,
            ..Default::default()
        };
        let e = Tracker::new(&cfg, 0).expect_err("invalid");
        assert!(e.to_string().contains("tracking.smoothing_alpha"), "{e}");
    }

    #[test]
    fn messages_validate_as_a_track_list() {
        let mut t = tracker(TrackingPreset::Default);
        t.step(&[det(100.0, 100.0, 40.0, 40.0)], 1.0, None).expect("step");
        t.step(&[], 1.0, None).expect("step");
        let mut list = pepper_shared_types::TrackList::default();
        for m in t.messages() {
            assert!(list.push(m));
        }
        assert_eq!(list.validate(), Ok(()));
        let m = list.as_slice()[0];
        assert_eq!(m.state, TrackState::Missing as u32);
        assert_eq!((m.age_frames, m.frames_missing, m.flags), (2, 1, 0));
    }

    #[test]
    fn three_d_point_converges_to_the_truth_and_becomes_stable() {
        use crate::camera::{project_point_px, tests::d435i};
        use crate::depth::{tests::plane_bytes, DepthInput, DepthPlane};
        use pepper_shared_types::DistortionModel;
        use rand::{Rng, SeedableRng};
        let k = d435i(DistortionModel::BrownConrady, [0.1, -0.2, 0.001, -0.001, 0.05]);
        let truth_mm = [80.0, -40.0, 520.0];
        let px = project_point_px(&k, truth_mm).expect("in front");
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        for preset in TrackingPreset::ALL {
            let mut t = tracker(preset);
            let mut stable_at = None;
            for frame in 0..30 {
                // Depth noise of +-2 mm and holes; a 300 mm spike at frame 12.
                let spike = frame == 12;
                let near = |x: u32, y: u32| (x as f64 - px[0]).abs() < 8.0 && (y as f64 - px[1]).abs() < 8.0;
                let bytes = plane_bytes(1280, 720, |x, y| {
                    if !near(x, y) {
                        520
                    } else if (x + y + frame) % 5 == 0 {
                        0
                    } else if spike {
                        820
                    } else {
                        (520.0 + rng.random_range(-2.0..2.0f64)).round() as u16
                    }
                });
                let d = DepthInput::new(DepthPlane::new(1280, 720, &bytes).expect("size"), k, 0.001)
                    .expect("scale");
                let jitter = [rng.random_range(-0.5..0.5f32), rng.random_range(-0.5..0.5f32)];
                let dets = [det(
                    px[0] as f32 + jitter[0],
                    px[1] as f32 + jitter[1],
                    30.0,
                    30.0,
                )];
                let st = t.step(&dets, 1.0, Some(&d)).expect("step");
                assert_eq!(st.points_measured, 1);
                if t.tracks()[0].points.is_stable() && stable_at.is_none() {
                    stable_at = Some(frame);
                }
            }
            assert_eq!(t.tracks().len(), 1, "{preset}");
            let m = t.messages().next().expect("track");
            assert!(m.flags & TRACK_FLAG_HAS_RAW_POINT != 0 && m.flags & TRACK_FLAG_HAS_SMOOTHED_POINT != 0);
            assert!(m.is_stable(), "{preset}");
            let s = m.point_smoothed_camera_mm;
            for a in 0..3 {
                assert!(
                    (s[a] as f64 - truth_mm[a]).abs() < 3.0,
                    "{preset}: {s:?} vs {truth_mm:?}"
                );
            }
            let at = stable_at.expect("stable");
            assert!(at <= 10, "{preset}: stable only at frame {at}");
        }
    }
}
