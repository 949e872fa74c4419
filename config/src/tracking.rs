//! Tracking stage: association, Kalman filter, 3D filtering.
//!
//! Values come from a named preset (`tracking.preset`), and any key written in the file
//! overrides the preset's value for that key:
//!
//! - `default`: the paper's algorithm with a noise model that scales with the box, IoU against
//!   the predicted box with a gate of 0.3, one global assignment then a recovery by IoU,
//!   confirmation after 2 matches, tracks kept in the robot base frame, a junction depth that
//!   looks past an occluding leaf, the Hampel outlier rule and stability over 5 frames (see
//!   `docs/tracking.md`, "Beyond the paper").
//! - `paper`: the paper's exact setting (section 2.4, Algorithm 1): fixed `Q = 0.01 I4`,
//!   `R = I2`, IoU against the previous box, image-plane tracks, the median depth at the box
//!   center, 3-sigma rejection, stability over two frames.
//!
//! The serialised form (`pepper config show`) lists every effective value, so it parses back to
//! the same configuration.
use crate::Validator;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// A named set of tracking values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum TrackingPreset {
    /// Box-size-scaled noise, predicted IoU box, IoU gate 0.3, cascade, Hampel rule, K = 5.
    #[default]
    Default,
    /// The paper's exact values.
    Paper,
}

impl TrackingPreset {
    pub const ALL: [TrackingPreset; 2] = [TrackingPreset::Default, TrackingPreset::Paper];

    pub fn name(self) -> &'static str {
        match self {
            TrackingPreset::Default => "default",
            TrackingPreset::Paper => "paper",
        }
    }
}

impl fmt::Display for TrackingPreset {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for TrackingPreset {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        TrackingPreset::ALL
            .into_iter()
            .find(|p| p.name() == s)
            .ok_or_else(|| format!("unknown tracking preset {s:?}; known: \"default\", \"paper\""))
    }
}

/// How Q and R are chosen for a track.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NoiseModel {
    /// `Q = q I4`, `R = r I2` for every track (paper Eqs. 20-21).
    Fixed,
    /// Standard deviations proportional to the track's box height h (SORT family):
    /// `R = (sigma_p h)^2 I2`, `Q = diag((sigma_p h)^2 I2, (sigma_v h)^2 I2) * dt`.
    BoxHeight,
}

/// Which form of the Mahalanobis distance enters the fused cost (paper Eq. 6).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MahalanobisCost {
    /// `min(sqrt(D^2 / theta_M), 1)`: the distance, scaled so the term reaches 1 at the gate.
    Distance,
    /// `min(D^2 / theta_M, 1)`: the chi-square statistic itself.
    Squared,
}

/// Which box of a track the IoU is taken against.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum IouBox {
    /// The track's box of the previous frame (Algorithm 1, `prev_boxes`).
    Last,
    /// The previous box moved to the Kalman-predicted center.
    Predicted,
}

/// In what order tracks compete for detections.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AssociationOrder {
    /// One assignment over all tracks (Algorithm 1 line 10).
    Global,
    /// One assignment per number of frames missing, most recently seen tracks first (the
    /// matching cascade of DeepSORT): a coasting track's grown covariance shrinks its
    /// Mahalanobis distance, so in one global assignment it can take the detection of a track
    /// seen a frame ago.
    Cascade,
}

/// Where a track's junction is kept between frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StateFrame {
    /// The image plane only (the paper): a camera motion moves every track off its target.
    Image,
    /// The robot base frame, for frames with a valid camera pose: each track's junction is a
    /// base-frame point carried into every new view through `base_T_camera` (predicted box,
    /// Mahalanobis gate in the new view); a track out of the view, or not seen from near the
    /// camera's current position, is not aged. Without a pose it behaves as `image`.
    Base,
}

/// How a track's junction depth is read from the depth inside its box.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum JunctionDepth {
    /// The median depth in a window around the filtered center (Algorithm 1 line 19).
    CenterMedian,
    /// The center median, unless a nearer surface (a leaf) covers the center: then the
    /// farthest surface of the box's lower half, where the pericarp the junction sits on hangs
    /// (docs/tracking.md, "A picking point that sees past the leaf").
    BehindOccluder,
}

/// How outliers are removed from a track's 3D history (paper Eqs. 22-24).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OutlierRejection {
    /// `|P_i - mean| > 3 sigma` per axis, population sigma (the paper's rule).
    ThreeSigma,
    /// `|P_i - median| > 3 * 1.4826 * MAD` per axis: the same 3-sigma bound with a median and a
    /// scale that one outlier cannot inflate.
    MedianAbsoluteDeviation,
}

/// Kalman filter of the box center (paper 2.4.2: Q = q I4, R = r I2, P0 = diag(10,10,1000,1000)).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct KalmanConfig {
    pub noise_model: NoiseModel,
    /// Process noise per state component, `fixed` model (paper Table 5: 0.01).
    pub q: f64,
    /// Measurement noise, px^2, `fixed` model (paper Table 6: 1).
    pub r: f64,
    /// Measurement and position process noise std per pixel of box height, `box_height` model.
    pub position_std_per_height: f64,
    /// Velocity process noise std (px per frame) per pixel of box height, `box_height` model.
    pub velocity_std_per_height: f64,
    pub p0_position: f64,
    pub p0_velocity: f64,
}

/// Association and 3D filtering (paper 2.4, Algorithm 1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(from = "TrackingConfigFile")]
pub struct TrackingConfig {
    /// The preset the values not written in the file come from.
    pub preset: TrackingPreset,
    /// Minimum IoU for a match (theta, paper Table 3).
    pub iou_gate: f64,
    /// Chi-square(2 dof, 99%) gate on the squared Mahalanobis distance D^2 (paper Eq. 5-6).
    pub mahalanobis_gate: f64,
    pub lambda_iou: f64,
    pub lambda_mahalanobis: f64,
    pub mahalanobis_cost: MahalanobisCost,
    pub iou_box: IouBox,
    pub association: AssociationOrder,
    /// Associate by IoU alone (the paper's baseline in Table 4).
    pub iou_only: bool,
    /// After the fused assignment, offer the detections left over to the tracks left over by
    /// IoU alone (against the predicted box, same gate): a detection that the motion gate
    /// refused re-acquires its coasting track instead of starting a duplicate.
    pub recover_by_iou: bool,
    pub kalman: KalmanConfig,
    /// Frames a track survives without a match.
    pub max_frames_missing: u32,
    /// Matches before a track is confirmed; a track not yet confirmed is dropped at its first
    /// miss, and the offline tracker writes confirmed tracks only (1: every track at birth).
    pub min_hits: u32,
    /// Where the junction is kept between frames.
    pub state_frame: StateFrame,
    /// `base` frame: a miss counts against a track only while the camera is within this
    /// distance (mm) and angle (degrees) of a camera pose the track was seen from.
    pub same_view_mm: f64,
    pub same_view_deg: f64,
    /// Depth window (pixels per side) around the filtered center for the median depth.
    pub depth_window_px: u32,
    /// How the junction depth is read.
    pub junction_depth: JunctionDepth,
    /// `behind_occluder`: depths at least this far apart with nothing between are two
    /// surfaces (mm), and a surface needs this share of the lower half's valid pixels.
    pub surface_gap_mm: f64,
    pub surface_min_share: f64,
    /// `behind_occluder`: a surface more than this (mm) behind the center reading is the
    /// background beside the fruit, not the fruit behind a leaf of its own plant.
    pub occluder_max_gap_mm: f64,
    /// Length of the per-track 3D history queue (Algorithm 1 `window_len`).
    pub window_len: usize,
    /// Points needed before outlier rejection runs (Algorithm 1 `N`).
    pub min_history: usize,
    pub outlier_rejection: OutlierRejection,
    /// Also sample depth at the predicted center of unmatched tracks (Algorithm 1 lines 18-29
    /// loop over every current box, matched or not).
    pub sample_missing_tracks: bool,
    /// Single exponential smoothing coefficient (paper Eq. 25).
    pub smoothing_alpha: f64,
    /// A track is stable when the std of its smoothed point is below this on every axis (5 mm).
    pub stable_std_mm: f64,
    /// Over how many consecutive smoothed points the stability std is taken (K; paper: 2).
    pub stable_frames: usize,
    /// Depth readings outside this range are treated as invalid, in mm.
    pub min_depth_mm: f64,
    pub max_depth_mm: f64,
    /// Added to the depth read at the box center before back-projection. The camera sees the
    /// front surface of the calyx, the jaws must close on the peduncle's axis behind it; 0 is
    /// the paper's Eq. (1)-(3). Measure it for a crop and camera (docs/tracking.md).
    pub junction_behind_surface_mm: f64,
}

impl TrackingConfig {
    /// Every value of a preset.
    pub fn preset(preset: TrackingPreset) -> Self {
        let paper = Self {
            preset: TrackingPreset::Paper,
            iou_gate: 0.5,
            mahalanobis_gate: 9.210,
            lambda_iou: 0.7,
            lambda_mahalanobis: 0.3,
            mahalanobis_cost: MahalanobisCost::Distance,
            iou_box: IouBox::Last,
            association: AssociationOrder::Global,
            iou_only: false,
            recover_by_iou: false,
            kalman: KalmanConfig {
                noise_model: NoiseModel::Fixed,
                q: 0.01,
                r: 1.0,
                position_std_per_height: 1.0 / 20.0,
                velocity_std_per_height: 1.0 / 160.0,
                p0_position: 10.0,
                p0_velocity: 1000.0,
            },
            max_frames_missing: 10,
            min_hits: 1,
            state_frame: StateFrame::Image,
            same_view_mm: 50.0,
            same_view_deg: 10.0,
            depth_window_px: 2,
            junction_depth: JunctionDepth::CenterMedian,
            surface_gap_mm: 10.0,
            surface_min_share: 0.05,
            occluder_max_gap_mm: 100.0,
            window_len: 10,
            min_history: 3,
            outlier_rejection: OutlierRejection::ThreeSigma,
            sample_missing_tracks: true,
            smoothing_alpha: 0.7,
            stable_std_mm: 5.0,
            stable_frames: 2,
            min_depth_mm: 150.0,
            max_depth_mm: 3000.0,
            junction_behind_surface_mm: 0.0,
        };
        match preset {
            TrackingPreset::Paper => paper,
            TrackingPreset::Default => Self {
                preset: TrackingPreset::Default,
                // The Mahalanobis gate guards against the false matches a low IoU gate lets
                // through (paper Table 3); 0.5 loses tracks whenever boxes jitter by a few
                // percent of their size (docs/tracking.md, "Beyond the paper").
                iou_gate: 0.3,
                iou_box: IouBox::Predicted,
                // One global assignment: on pedestrian sequences the cascade gave a coasting
                // track's detection to a neighbour seen a frame ago (docs/tracking.md).
                association: AssociationOrder::Global,
                recover_by_iou: true,
                min_hits: 2,
                state_frame: StateFrame::Base,
                junction_depth: JunctionDepth::BehindOccluder,
                kalman: KalmanConfig {
                    noise_model: NoiseModel::BoxHeight,
                    ..paper.kalman
                },
                outlier_rejection: OutlierRejection::MedianAbsoluteDeviation,
                sample_missing_tracks: false,
                stable_frames: 5,
                ..paper
            },
        }
    }

    pub(crate) fn validate(&self, v: &mut Validator) {
        v.range_f64("tracking.iou_gate", self.iou_gate, 0.0, 1.0);
        v.range_f64_open_low("tracking.mahalanobis_gate", self.mahalanobis_gate, 0.0, 1e6);
        v.range_f64("tracking.lambda_iou", self.lambda_iou, 0.0, 1.0);
        v.range_f64("tracking.lambda_mahalanobis", self.lambda_mahalanobis, 0.0, 1.0);
        let k = &self.kalman;
        v.range_f64_open_low("tracking.kalman.q", k.q, 0.0, 1e6);
        v.range_f64_open_low("tracking.kalman.r", k.r, 0.0, 1e6);
        v.range_f64_open_low(
            "tracking.kalman.position_std_per_height",
            k.position_std_per_height,
            0.0,
            10.0,
        );
        v.range_f64_open_low(
            "tracking.kalman.velocity_std_per_height",
            k.velocity_std_per_height,
            0.0,
            10.0,
        );
        v.range_f64_open_low("tracking.kalman.p0_position", k.p0_position, 0.0, 1e9);
        v.range_f64_open_low("tracking.kalman.p0_velocity", k.p0_velocity, 0.0, 1e9);
        v.range_u32("tracking.max_frames_missing", self.max_frames_missing, 0, 10_000);
        v.range_u32("tracking.min_hits", self.min_hits, 1, 1000);
        v.range_f64_open_low("tracking.same_view_mm", self.same_view_mm, 0.0, 10_000.0);
        v.range_f64_open_low("tracking.same_view_deg", self.same_view_deg, 0.0, 180.0);
        v.range_u32("tracking.depth_window_px", self.depth_window_px, 0, 32);
        v.range_f64_open_low("tracking.surface_gap_mm", self.surface_gap_mm, 0.0, 1000.0);
        v.range_f64("tracking.surface_min_share", self.surface_min_share, 0.0, 1.0);
        v.range_f64_open_low(
            "tracking.occluder_max_gap_mm",
            self.occluder_max_gap_mm,
            0.0,
            10_000.0,
        );
        v.range_usize("tracking.window_len", self.window_len, 1, 1000);
        v.range_usize("tracking.min_history", self.min_history, 1, 1000);
        if self.min_history > self.window_len {
            v.fail(
                "tracking.min_history",
                &format!(
                    "must not exceed tracking.window_len ({}); got {}",
                    self.window_len, self.min_history
                ),
            );
        }
        v.range_f64_open_low("tracking.smoothing_alpha", self.smoothing_alpha, 0.0, 1.0);
        v.range_f64_open_low("tracking.stable_std_mm", self.stable_std_mm, 0.0, 1000.0);
        v.range_usize("tracking.stable_frames", self.stable_frames, 2, 1000);
        v.range_f64("tracking.min_depth_mm", self.min_depth_mm, 0.0, 100_000.0);
        v.range_f64("tracking.max_depth_mm", self.max_depth_mm, 0.0, 100_000.0);
        if self.min_depth_mm >= self.max_depth_mm {
            v.fail(
                "tracking.max_depth_mm",
                "must be greater than tracking.min_depth_mm",
            );
        }
        v.range_f64(
            "tracking.junction_behind_surface_mm",
            self.junction_behind_surface_mm,
            -50.0,
            100.0,
        );
    }

    /// Checks this section alone (for tools that build a tracking config without a file).
    pub fn check(&self) -> Result<(), Vec<crate::FieldError>> {
        let mut v = Validator::default();
        self.validate(&mut v);
        v.finish()
    }
}

impl Default for TrackingConfig {
    fn default() -> Self {
        Self::preset(TrackingPreset::default())
    }
}

/// The `[tracking]` section as written: every key optional, filled from the preset.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct TrackingConfigFile {
    preset: Option<TrackingPreset>,
    iou_gate: Option<f64>,
    mahalanobis_gate: Option<f64>,
    lambda_iou: Option<f64>,
    lambda_mahalanobis: Option<f64>,
    mahalanobis_cost: Option<MahalanobisCost>,
    iou_box: Option<IouBox>,
    association: Option<AssociationOrder>,
    iou_only: Option<bool>,
    recover_by_iou: Option<bool>,
    #[serde(default)]
    kalman: KalmanConfigFile,
    max_frames_missing: Option<u32>,
    min_hits: Option<u32>,
    state_frame: Option<StateFrame>,
    same_view_mm: Option<f64>,
    same_view_deg: Option<f64>,
    depth_window_px: Option<u32>,
    junction_depth: Option<JunctionDepth>,
    surface_gap_mm: Option<f64>,
    surface_min_share: Option<f64>,
    occluder_max_gap_mm: Option<f64>,
    window_len: Option<usize>,
    min_history: Option<usize>,
    outlier_rejection: Option<OutlierRejection>,
    sample_missing_tracks: Option<bool>,
    smoothing_alpha: Option<f64>,
    stable_std_mm: Option<f64>,
    stable_frames: Option<usize>,
    min_depth_mm: Option<f64>,
    max_depth_mm: Option<f64>,
    junction_behind_surface_mm: Option<f64>,
}

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct KalmanConfigFile {
    noise_model: Option<NoiseModel>,
    q: Option<f64>,
    r: Option<f64>,
    position_std_per_height: Option<f64>,
    velocity_std_per_height: Option<f64>,
    p0_position: Option<f64>,
    p0_velocity: Option<f64>,
}

impl From<TrackingConfigFile> for TrackingConfig {
    fn from(f: TrackingConfigFile) -> Self {
        let base = TrackingConfig::preset(f.preset.unwrap_or_default());
        let k = f.kalman;
        let bk = base.kalman.clone();
        TrackingConfig {
            preset: base.preset,
            iou_gate: f.iou_gate.unwrap_or(base.iou_gate),
            mahalanobis_gate: f.mahalanobis_gate.unwrap_or(base.mahalanobis_gate),
            lambda_iou: f.lambda_iou.unwrap_or(base.lambda_iou),
            lambda_mahalanobis: f.lambda_mahalanobis.unwrap_or(base.lambda_mahalanobis),
            mahalanobis_cost: f.mahalanobis_cost.unwrap_or(base.mahalanobis_cost),
            iou_box: f.iou_box.unwrap_or(base.iou_box),
            association: f.association.unwrap_or(base.association),
            iou_only: f.iou_only.unwrap_or(base.iou_only),
            recover_by_iou: f.recover_by_iou.unwrap_or(base.recover_by_iou),
            kalman: KalmanConfig {
                noise_model: k.noise_model.unwrap_or(bk.noise_model),
                q: k.q.unwrap_or(bk.q),
                r: k.r.unwrap_or(bk.r),
                position_std_per_height: k.position_std_per_height.unwrap_or(bk.position_std_per_height),
                velocity_std_per_height: k.velocity_std_per_height.unwrap_or(bk.velocity_std_per_height),
                p0_position: k.p0_position.unwrap_or(bk.p0_position),
                p0_velocity: k.p0_velocity.unwrap_or(bk.p0_velocity),
            },
            max_frames_missing: f.max_frames_missing.unwrap_or(base.max_frames_missing),
            min_hits: f.min_hits.unwrap_or(base.min_hits),
            state_frame: f.state_frame.unwrap_or(base.state_frame),
            same_view_mm: f.same_view_mm.unwrap_or(base.same_view_mm),
            same_view_deg: f.same_view_deg.unwrap_or(base.same_view_deg),
            depth_window_px: f.depth_window_px.unwrap_or(base.depth_window_px),
            junction_depth: f.junction_depth.unwrap_or(base.junction_depth),
            surface_gap_mm: f.surface_gap_mm.unwrap_or(base.surface_gap_mm),
            surface_min_share: f.surface_min_share.unwrap_or(base.surface_min_share),
            occluder_max_gap_mm: f.occluder_max_gap_mm.unwrap_or(base.occluder_max_gap_mm),
            window_len: f.window_len.unwrap_or(base.window_len),
            min_history: f.min_history.unwrap_or(base.min_history),
            outlier_rejection: f.outlier_rejection.unwrap_or(base.outlier_rejection),
            sample_missing_tracks: f.sample_missing_tracks.unwrap_or(base.sample_missing_tracks),
            smoothing_alpha: f.smoothing_alpha.unwrap_or(base.smoothing_alpha),
            stable_std_mm: f.stable_std_mm.unwrap_or(base.stable_std_mm),
            stable_frames: f.stable_frames.unwrap_or(base.stable_frames),
            min_depth_mm: f.min_depth_mm.unwrap_or(base.min_depth_mm),
            max_depth_mm: f.max_depth_mm.unwrap_or(base.max_depth_mm),
            junction_behind_surface_mm: f
                .junction_behind_surface_mm
                .unwrap_or(base.junction_behind_surface_mm),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Config;
    use std::path::Path;

    fn parse(text: &str) -> Config {
        Config::from_toml_str(text, Path::new("t.toml")).unwrap_or_else(|e| panic!("{e}"))
    }

    #[test]
    fn paper_preset_is_the_papers_setting() {
        let c = parse("[tracking]\npreset = \"paper\"\n").tracking;
        assert_eq!(c, TrackingConfig::preset(TrackingPreset::Paper));
        assert_eq!(c.preset, TrackingPreset::Paper);
        assert_eq!(c.kalman.noise_model, NoiseModel::Fixed);
        assert_eq!((c.kalman.q, c.kalman.r), (0.01, 1.0));
        assert_eq!((c.kalman.p0_position, c.kalman.p0_velocity), (10.0, 1000.0));
        assert_eq!((c.iou_gate, c.mahalanobis_gate), (0.5, 9.210));
        assert_eq!((c.lambda_iou, c.lambda_mahalanobis), (0.7, 0.3));
        assert_eq!(c.iou_box, IouBox::Last);
        assert_eq!(c.association, AssociationOrder::Global);
        assert_eq!(c.outlier_rejection, OutlierRejection::ThreeSigma);
        assert!(c.sample_missing_tracks);
        assert!(!c.recover_by_iou);
        assert_eq!((c.min_hits, c.state_frame), (1, StateFrame::Image));
        assert_eq!(c.junction_depth, JunctionDepth::CenterMedian);
        assert_eq!(
            (c.smoothing_alpha, c.stable_std_mm, c.stable_frames),
            (0.7, 5.0, 2)
        );
    }

    #[test]
    fn empty_file_gives_default_preset() {
        let c = parse("").tracking;
        assert_eq!(c, TrackingConfig::preset(TrackingPreset::Default));
        assert_eq!(c.kalman.noise_model, NoiseModel::BoxHeight);
        assert_eq!(c.iou_box, IouBox::Predicted);
        assert_eq!(c.association, AssociationOrder::Global);
        assert!(c.recover_by_iou);
        assert_eq!((c.min_hits, c.state_frame), (2, StateFrame::Base));
        assert_eq!(c.junction_depth, JunctionDepth::BehindOccluder);
        assert_eq!(c.iou_gate, 0.3);
        // The paper's other association constants are shared by both presets.
        assert_eq!(c.mahalanobis_gate, 9.210);
        assert_eq!((c.lambda_iou, c.lambda_mahalanobis), (0.7, 0.3));
    }

    #[test]
    fn written_keys_override_the_preset() {
        let c =
            parse("[tracking]\npreset = \"paper\"\nstable_frames = 4\n[tracking.kalman]\nq = 0.1\n").tracking;
        assert_eq!(c.preset, TrackingPreset::Paper);
        assert_eq!(c.stable_frames, 4);
        assert_eq!(c.kalman.q, 0.1);
        assert_eq!(c.kalman.r, 1.0);
        assert_eq!(c.kalman.noise_model, NoiseModel::Fixed);
    }

    #[test]
    fn effective_config_round_trips_for_each_preset() {
        for p in TrackingPreset::ALL {
            let mut c = Config {
                tracking: TrackingConfig::preset(p),
                ..Default::default()
            };
            c.tracking.kalman.r = 4.0;
            assert_eq!(parse(&c.to_toml()), c, "{p}");
        }
    }

    #[test]
    fn unknown_preset_and_keys_are_errors() {
        for text in [
            "[tracking]\npreset = \"fast\"\n",
            "[tracking.kalman]\nqq = 1\n",
            "[tracking]\nnoise_model = \"fixed\"\n",
        ] {
            assert!(
                Config::from_toml_str(text, Path::new("t.toml")).is_err(),
                "{text}"
            );
        }
        assert_eq!("paper".parse::<TrackingPreset>(), Ok(TrackingPreset::Paper));
        assert!("Paper".parse::<TrackingPreset>().is_err());
    }

    #[test]
    fn out_of_range_new_keys_are_named() {
        let e = Config::from_toml_str(
            "[tracking.kalman]\nposition_std_per_height = 0\n",
            Path::new("t.toml"),
        )
        .expect_err("range");
        assert!(
            e.to_string().contains("tracking.kalman.position_std_per_height"),
            "{e}"
        );
    }
}
