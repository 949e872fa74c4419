//! A track's 3D picking point: back-projection, history, outlier rejection, exponential
//! smoothing and the stability test (paper 2.4.3, Eqs. 22-25, Algorithm 1 lines 18-29).
//!
//! Every frame with a valid median depth adds the back-projected point to a queue of the last
//! `window_len` points. Once the queue holds `min_history` points, outliers are removed per axis
//! (a point is dropped if any of its coordinates is out), the inliers are averaged (Eq. 24) and
//! the average is smoothed exponentially (Eq. 25). The track is stable while the per-axis
//! population standard deviation of its last `stable_frames` smoothed points is below
//! `stable_std_mm` on every axis.
//!
//! The paper's 3-sigma rule with population sigma cannot reject a single outlier among `n <= 10`
//! points: its z-score is at most `sqrt(n - 1)`, which is 3 at `n = 10` (Samuelson's
//! inequality), and the outlier inflates the sigma it is measured against. With the window of 10
//! the paper's rule therefore rejects no single outlier; the `default` preset uses the same
//! 3-sigma bound around the median, with sigma estimated from the median absolute deviation,
//! which a minority of outliers cannot inflate. Its cost: after a real jump of the point (a
//! moving plant) the new positions count as outliers until they are half the window.

use crate::camera::deproject_pixel_mm;
use crate::depth::{median, DepthInput, SurfaceRule, SurfaceScratch};
use crate::view::Pose;
use pepper_config::{JunctionDepth, OutlierRejection, TrackingConfig};
use pepper_shared_types::PixelBox;
use std::collections::VecDeque;

/// 1 / Phi^-1(3/4): the MAD of a normal distribution times this is its sigma.
pub const MAD_TO_SIGMA: f64 = 1.4826;

/// What one frame did to a track's point.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PointUpdate {
    /// Median depth in the window, mm.
    pub depth_mm: Option<f64>,
    /// This frame's back-projection, camera frame, mm.
    pub raw_mm: Option<[f64; 3]>,
    /// Mean of the inliers of the history (Eq. 24), before smoothing, in the frame the history
    /// is kept in (the base frame when the tracker has a camera pose, else the camera frame).
    pub filtered_mm: Option<[f64; 3]>,
    /// The share of the box's lower half on the surface the depth was read from.
    pub surface_share: f64,
    /// The depth was read behind a nearer surface covering the box center.
    pub behind_occluder: bool,
    /// History points kept by the outlier rule this frame.
    pub inliers: u32,
    /// History points rejected this frame.
    pub rejected: u32,
}

/// Per-track 3D state.
#[derive(Debug, Clone, Default)]
pub struct PointFilter {
    history: VecDeque<[f64; 3]>,
    smoothed: Option<[f64; 3]>,
    smoothed_history: VecDeque<[f64; 3]>,
    stable: bool,
    /// Exponentially smoothed surface share of the frames with depth.
    share: Option<f64>,
    scratch: Vec<f64>,
    surface: SurfaceScratch,
}

impl PointFilter {
    pub fn new(cfg: &TrackingConfig) -> Self {
        Self {
            history: VecDeque::with_capacity(cfg.window_len),
            smoothed_history: VecDeque::with_capacity(cfg.stable_frames),
            ..Default::default()
        }
    }

    pub fn smoothed_mm(&self) -> Option<[f64; 3]> {
        self.smoothed
    }

    pub fn is_stable(&self) -> bool {
        self.stable
    }

    /// How far the smoothed point can be trusted, 0..=1: the smoothed share of the box's
    /// lower half that showed the surface the depth was read from, halved while the point is
    /// not stable; 0 without a smoothed point. Unoccluded fruit read 0.6-0.95; a fruit whose
    /// junction hides behind a leaf, and whose depth comes from the sliver of pericarp beside
    /// it, reads below about 0.4 (docs/tracking.md).
    pub fn confidence(&self) -> f64 {
        match (self.smoothed, self.share) {
            (Some(_), Some(s)) => s.clamp(0.0, 1.0) * if self.stable { 1.0 } else { 0.5 },
            _ => 0.0,
        }
    }

    /// Forgets the history (the frame it was kept in changed).
    pub fn clear(&mut self) {
        self.history.clear();
        self.smoothed = None;
        self.smoothed_history.clear();
        self.stable = false;
        self.share = None;
    }

    pub fn history(&self) -> impl Iterator<Item = &[f64; 3]> {
        self.history.iter()
    }

    /// Samples the depth at the filtered center (and, with `junction_depth =
    /// "behind_occluder"`, in the box) and feeds the back-projected point, camera frame.
    pub fn observe(
        &mut self,
        depth: &DepthInput<'_>,
        center_px: [f64; 2],
        bbox: &PixelBox,
        cfg: &TrackingConfig,
    ) -> PointUpdate {
        self.observe_from(depth, center_px, bbox, &Pose::IDENTITY, cfg)
    }

    /// [`Self::observe`], with the history kept in the frame `frame_T_camera` maps into (the
    /// base frame: `base_T_camera`).
    pub fn observe_from(
        &mut self,
        depth: &DepthInput<'_>,
        center_px: [f64; 2],
        bbox: &PixelBox,
        frame_T_camera: &Pose,
        cfg: &TrackingConfig,
    ) -> PointUpdate {
        let range = [cfg.min_depth_mm, cfg.max_depth_mm];
        let reading = match cfg.junction_depth {
            JunctionDepth::CenterMedian => depth
                .median_depth_mm(
                    center_px,
                    cfg.depth_window_px,
                    range[0],
                    range[1],
                    &mut self.scratch,
                )
                .map(|d| (d, 1.0, false)),
            JunctionDepth::BehindOccluder => depth
                .junction_surface_mm(
                    center_px,
                    bbox,
                    &SurfaceRule {
                        window_px: cfg.depth_window_px,
                        range_mm: range,
                        gap_mm: cfg.surface_gap_mm,
                        min_share: cfg.surface_min_share,
                        max_behind_mm: cfg.occluder_max_gap_mm,
                    },
                    &mut self.surface,
                )
                .map(|r| (r.depth_mm, r.share, r.behind_occluder)),
        };
        let Some((surface_mm, share, behind_occluder)) = reading else {
            return PointUpdate::default();
        };
        let depth_mm = surface_mm + cfg.junction_behind_surface_mm;
        let Some(raw) = deproject_pixel_mm(&depth.intrinsics, center_px, depth_mm) else {
            return PointUpdate {
                depth_mm: Some(depth_mm),
                ..Default::default()
            };
        };
        let mut up = self.push_in(raw, frame_T_camera.apply(raw), cfg);
        up.depth_mm = Some(depth_mm);
        up.surface_share = share;
        up.behind_occluder = behind_occluder;
        if up.raw_mm.is_some() {
            let a = cfg.smoothing_alpha;
            self.share = Some(self.share.map_or(share, |s| a * share + (1.0 - a) * s));
        }
        up
    }

    /// Feeds one back-projected point (Algorithm 1 lines 21-26).
    pub fn push(&mut self, raw_mm: [f64; 3], cfg: &TrackingConfig) -> PointUpdate {
        self.push_in(raw_mm, raw_mm, cfg)
    }

    /// Feeds this frame's camera-frame point `raw_mm`, which is `point_mm` in the frame the
    /// history is kept in.
    fn push_in(&mut self, raw_mm: [f64; 3], point_mm: [f64; 3], cfg: &TrackingConfig) -> PointUpdate {
        let mut up = PointUpdate {
            raw_mm: Some(raw_mm),
            ..Default::default()
        };
        if raw_mm.iter().chain(&point_mm).any(|v| !v.is_finite()) {
            up.raw_mm = None;
            return up;
        }
        if self.history.len() == cfg.window_len {
            self.history.pop_front();
        }
        self.history.push_back(point_mm);
        if self.history.len() < cfg.min_history {
            return up;
        }
        let keep = inlier_mask(&self.history, cfg.outlier_rejection, &mut self.scratch);
        let mut sum = [0.0; 3];
        let mut n = 0u32;
        for (p, k) in self.history.iter().zip(&keep) {
            if *k {
                for a in 0..3 {
                    sum[a] += p[a];
                }
                n += 1;
            }
        }
        up.inliers = n;
        up.rejected = self.history.len() as u32 - n;
        if n == 0 {
            return up;
        }
        let filtered = sum.map(|s| s / n as f64);
        up.filtered_mm = Some(filtered);
        let alpha = cfg.smoothing_alpha;
        let smoothed = match self.smoothed {
            Some(prev) => [0, 1, 2].map(|a| alpha * filtered[a] + (1.0 - alpha) * prev[a]),
            None => filtered,
        };
        self.smoothed = Some(smoothed);
        if self.smoothed_history.len() == cfg.stable_frames {
            self.smoothed_history.pop_front();
        }
        self.smoothed_history.push_back(smoothed);
        self.stable = self.smoothed_history.len() == cfg.stable_frames
            && (0..3).all(|a| population_std(self.smoothed_history.iter().map(|p| p[a])) < cfg.stable_std_mm);
        up
    }
}

fn population_std(values: impl Iterator<Item = f64> + Clone) -> f64 {
    let (n, sum) = values.clone().fold((0usize, 0.0), |(n, s), v| (n + 1, s + v));
    if n == 0 {
        return 0.0;
    }
    let mean = sum / n as f64;
    (values.map(|v| (v - mean).powi(2)).sum::<f64>() / n as f64).sqrt()
}

/// Which points of `history` the rule keeps (Eqs. 22-23 per axis).
pub fn inlier_mask(
    history: &VecDeque<[f64; 3]>,
    rule: OutlierRejection,
    scratch: &mut Vec<f64>,
) -> Vec<bool> {
    let mut keep = vec![true; history.len()];
    for a in 0..3 {
        let (center, sigma) = match rule {
            OutlierRejection::ThreeSigma => {
                let it = history.iter().map(|p| p[a]);
                let n = history.len() as f64;
                let mean = it.clone().sum::<f64>() / n;
                (mean, population_std(it))
            }
            OutlierRejection::MedianAbsoluteDeviation => {
                scratch.clear();
                scratch.extend(history.iter().map(|p| p[a]));
                let med = median(scratch).unwrap_or(0.0);
                scratch.clear();
                scratch.extend(history.iter().map(|p| (p[a] - med).abs()));
                let mad = median(scratch).unwrap_or(0.0);
                (med, MAD_TO_SIGMA * mad)
            }
        };
        for (k, p) in keep.iter_mut().zip(history) {
            if (p[a] - center).abs() > 3.0 * sigma {
                *k = false;
            }
        }
    }
    keep
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::tests::d435i;
    use crate::depth::tests::plane_bytes;
    use crate::depth::DepthPlane;
    use pepper_config::TrackingPreset;
    use pepper_shared_types::DistortionModel;

    fn cfg(p: TrackingPreset) -> TrackingConfig {
        TrackingConfig::preset(p)
    }

    #[test]
    fn paper_three_sigma_cannot_reject_one_outlier_in_ten() {
        let mut h: VecDeque<[f64; 3]> = (0..9).map(|_| [0.0, 0.0, 500.0]).collect();
        h.push_back([0.0, 0.0, 900.0]);
        let keep = inlier_mask(&h, OutlierRejection::ThreeSigma, &mut Vec::new());
        assert!(keep.iter().all(|k| *k), "z = 3 exactly is not > 3");
        let keep = inlier_mask(&h, OutlierRejection::MedianAbsoluteDeviation, &mut Vec::new());
        assert_eq!(keep.iter().filter(|k| !**k).count(), 1);
        assert!(!keep[9]);
        // With more points the 3-sigma rule does reject it.
        let mut h: VecDeque<[f64; 3]> = (0..19).map(|i| [0.0, 0.0, 500.0 + (i % 3) as f64]).collect();
        h.push_back([0.0, 0.0, 900.0]);
        let keep = inlier_mask(&h, OutlierRejection::ThreeSigma, &mut Vec::new());
        assert!(!keep[19] && keep[..19].iter().all(|k| *k));
    }

    #[test]
    fn a_point_is_dropped_when_any_axis_is_out() {
        let mut h: VecDeque<[f64; 3]> = (0..9).map(|i| [i as f64 * 0.1, 0.0, 500.0]).collect();
        h.push_back([0.4, 80.0, 500.0]);
        let keep = inlier_mask(&h, OutlierRejection::MedianAbsoluteDeviation, &mut Vec::new());
        assert!(!keep[9] && keep[..9].iter().all(|k| *k));
    }

    #[test]
    fn smoothing_follows_eq_25() {
        let mut c = cfg(TrackingPreset::Paper);
        c.min_history = 1;
        c.window_len = 1;
        let mut f = PointFilter::new(&c);
        f.push([0.0, 0.0, 100.0], &c);
        assert_eq!(
            f.smoothed_mm(),
            Some([0.0, 0.0, 100.0]),
            "first: the filtered point"
        );
        f.push([10.0, 0.0, 200.0], &c);
        let s = f.smoothed_mm().expect("smoothed");
        assert!(
            (s[0] - 7.0).abs() < 1e-12 && (s[2] - 170.0).abs() < 1e-12,
            "{s:?}"
        );
    }

    #[test]
    fn nothing_is_smoothed_before_min_history() {
        let c = cfg(TrackingPreset::Default);
        let mut f = PointFilter::new(&c);
        for i in 0..c.min_history - 1 {
            let up = f.push([0.0, 0.0, 500.0], &c);
            assert!(up.filtered_mm.is_none() && f.smoothed_mm().is_none(), "{i}");
        }
        let up = f.push([0.0, 0.0, 500.0], &c);
        assert_eq!(up.filtered_mm, Some([0.0, 0.0, 500.0]));
        assert_eq!(up.inliers as usize, c.min_history);
    }

    #[test]
    fn history_is_bounded_and_non_finite_points_are_refused() {
        let c = cfg(TrackingPreset::Default);
        let mut f = PointFilter::new(&c);
        for i in 0..100 {
            f.push([i as f64, 0.0, 500.0], &c);
        }
        assert_eq!(f.history().count(), c.window_len);
        let up = f.push([f64::NAN, 0.0, 500.0], &c);
        assert!(up.raw_mm.is_none());
        assert_eq!(f.history().last(), Some(&[99.0, 0.0, 500.0]));
    }

    #[test]
    fn stability_needs_k_smoothed_points() {
        for p in TrackingPreset::ALL {
            let c = cfg(p);
            let mut f = PointFilter::new(&c);
            let mut first_stable = None;
            for i in 0..20 {
                f.push([10.0, -5.0, 500.0], &c);
                if f.is_stable() && first_stable.is_none() {
                    first_stable = Some(i);
                }
            }
            // The first smoothed point comes with the min_history-th point, stability K - 1
            // smoothed points later.
            assert_eq!(first_stable, Some(c.min_history - 1 + c.stable_frames - 1), "{p}");
        }
    }

    /// Depth spikes of the paper's Figure 12 (one every 13 frames) on a still target: the
    /// paper's rule lets them into the smoothed point, which then is 20 mm off for as long as a
    /// spike is in the window and loses stability as each enters and leaves; the Hampel rule of
    /// the default preset removes them.
    #[test]
    fn depth_spikes_pass_the_papers_rule_only() {
        let run = |rule: OutlierRejection| {
            let mut c = cfg(TrackingPreset::Default);
            c.outlier_rejection = rule;
            let mut f = PointFilter::new(&c);
            let (mut stable, mut worst) = (0, 0.0f64);
            for i in 0..200 {
                let z = if i % 13 == 12 {
                    700.0
                } else {
                    500.0 + (i % 3) as f64
                };
                f.push([0.0, 0.0, z], &c);
                if i >= 20 {
                    stable += f.is_stable() as u32;
                    worst = worst.max((f.smoothed_mm().expect("smoothed")[2] - 501.0).abs());
                }
            }
            (stable as f64 / 180.0, worst)
        };
        let (paper_stable, paper_err) = run(OutlierRejection::ThreeSigma);
        let (hampel_stable, hampel_err) = run(OutlierRejection::MedianAbsoluteDeviation);
        assert_eq!(hampel_stable, 1.0);
        assert!(hampel_err < 1.5, "{hampel_err}");
        assert!(paper_err > 15.0, "{paper_err}");
        assert!(paper_stable < 0.9, "paper rule stable {paper_stable}");
    }

    #[test]
    fn a_real_move_is_followed_within_the_window() {
        let c = cfg(TrackingPreset::Default);
        let mut f = PointFilter::new(&c);
        for _ in 0..20 {
            f.push([0.0, 0.0, 530.0], &c);
        }
        for _ in 0..c.window_len + c.stable_frames {
            f.push([0.0, 0.0, 500.0], &c);
        }
        let s = f.smoothed_mm().expect("smoothed");
        assert!((s[2] - 500.0).abs() < 0.5 && f.is_stable(), "{s:?}");
    }

    #[test]
    fn observe_back_projects_the_median_depth() {
        let c = cfg(TrackingPreset::Default);
        let bytes = plane_bytes(1280, 720, |x, _| if x % 7 == 0 { 0 } else { 600 });
        let k = d435i(DistortionModel::None, [0.0; 5]);
        let d = DepthInput::new(DepthPlane::new(1280, 720, &bytes).expect("size"), k, 0.001).expect("scale");
        let mut f = PointFilter::new(&c);
        let up = f.observe(
            &d,
            [631.4 + 91.86, 356.7],
            &PixelBox::around([631.4 + 91.86, 356.7], [10.0, 10.0]),
            &c,
        );
        assert_eq!(up.depth_mm, Some(600.0));
        let p = up.raw_mm.expect("point");
        assert!(
            (p[0] - 60.0).abs() < 1e-6 && p[1].abs() < 1e-6 && p[2] == 600.0,
            "{p:?}"
        );
        // Off the image: nothing.
        assert_eq!(
            f.observe(
                &d,
                [5000.0, 0.0],
                &PixelBox::around([5000.0, 0.0], [10.0, 10.0]),
                &c
            ),
            PointUpdate::default()
        );
    }

    /// A plate 60 mm in front of the fruit covers the box center and the left two thirds of
    /// the box: the center median reads the plate; the default preset's junction depth
    /// rejects it, reads the pericarp beside it, and the point lands on the junction.
    #[test]
    fn an_occluding_plate_in_front_of_the_junction_is_seen_past() {
        let k = pepper_shared_types::Intrinsics::pinhole([600.0, 600.0], [320.0, 240.0]);
        let junction = [20.0, -10.0, 520.0];
        let surface_mm = 506.0;
        let u = 320.0 + 600.0 * junction[0] / junction[2];
        let v = 240.0 + 600.0 * junction[1] / junction[2];
        let bbox = PixelBox::around([u, v], [18.0, 15.0]);
        let plate_right = bbox.x_min_px as f64 + 0.65 * 36.0;
        let bytes = plane_bytes(640, 480, |x, y| {
            let (x, y) = (x as f64 + 0.5, y as f64 + 0.5);
            let in_box = x >= bbox.x_min_px as f64 && x <= bbox.x_max_px as f64;
            let fruit = in_box && y >= v - 4.0 && y <= bbox.y_max_px as f64 + 20.0;
            if in_box && x < plate_right && y > bbox.y_min_px as f64 - 10.0 {
                460 // the plate
            } else if fruit || (in_box && (x - u).abs() < 3.0) {
                surface_mm as u16 // pericarp and, above it, the peduncle
            } else {
                800 // background
            }
        });
        let d = DepthInput::new(DepthPlane::new(640, 480, &bytes).expect("size"), k, 0.001).expect("scale");
        for (junction_depth, lands) in [
            (JunctionDepth::BehindOccluder, true),
            (JunctionDepth::CenterMedian, false),
        ] {
            let c = TrackingConfig {
                junction_depth,
                junction_behind_surface_mm: 14.0,
                ..cfg(TrackingPreset::Default)
            };
            let mut f = PointFilter::new(&c);
            let mut up = PointUpdate::default();
            for _ in 0..10 {
                up = f.observe(&d, [u, v], &bbox, &c);
            }
            let p = f.smoothed_mm().expect("smoothed");
            let err = ((0..3).map(|a| (p[a] - junction[a]).powi(2)).sum::<f64>()).sqrt();
            assert_eq!(err < 2.0, lands, "{junction_depth:?}: {p:?}, {err} mm off");
            assert_eq!(up.behind_occluder, lands, "{junction_depth:?}");
            if lands {
                // The pericarp showed in about a third of the lower half: a low confidence.
                assert!(
                    up.surface_share > 0.2 && up.surface_share < 0.5,
                    "{}",
                    up.surface_share
                );
                assert!(f.is_stable() && f.confidence() < 0.5, "{}", f.confidence());
            } else {
                assert!((p[2] - 474.0).abs() < 1.0, "the plate plus the offset: {p:?}");
            }
        }
    }

    #[test]
    fn an_unoccluded_junction_reads_its_own_surface_with_high_confidence() {
        let k = pepper_shared_types::Intrinsics::pinhole([600.0, 600.0], [320.0, 240.0]);
        let bbox = PixelBox::around([300.0, 200.0], [18.0, 15.0]);
        // The pericarp fills the lower half; background beside the peduncle above it.
        let bytes = plane_bytes(640, 480, |x, y| {
            if y >= 196 || (x as i32 - 300).abs() < 3 {
                506
            } else {
                800
            }
        });
        let d = DepthInput::new(DepthPlane::new(640, 480, &bytes).expect("size"), k, 0.001).expect("scale");
        let c = cfg(TrackingPreset::Default);
        let mut f = PointFilter::new(&c);
        let mut up = PointUpdate::default();
        for _ in 0..10 {
            up = f.observe(&d, [300.0, 200.0], &bbox, &c);
        }
        assert_eq!(up.depth_mm, Some(506.0));
        assert!(!up.behind_occluder && up.surface_share > 0.95);
        assert!(f.confidence() > 0.95, "{}", f.confidence());
    }

    #[test]
    fn the_junction_offset_moves_the_point_along_the_ray_behind_the_surface() {
        let c = TrackingConfig {
            junction_behind_surface_mm: 15.0,
            ..cfg(TrackingPreset::Default)
        };
        let bytes = plane_bytes(1280, 720, |_, _| 600);
        let k = d435i(DistortionModel::None, [0.0; 5]);
        let d = DepthInput::new(DepthPlane::new(1280, 720, &bytes).expect("size"), k, 0.001).expect("scale");
        let mut f = PointFilter::new(&c);
        let up = f.observe(
            &d,
            [631.4 + 91.86, 356.7],
            &PixelBox::around([631.4 + 91.86, 356.7], [10.0, 10.0]),
            &c,
        );
        let p = up.raw_mm.expect("point");
        // Same pixel, 15 mm deeper: x grows with z on the ray (60 mm at 600 mm -> 61.5 at 615).
        assert!((p[2] - 615.0).abs() < 1e-9 && (p[0] - 61.5).abs() < 1e-6, "{p:?}");
    }
}
