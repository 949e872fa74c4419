use crate::Validator;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// Time of day of the simulated light (paper 2.2: morning, noon, afternoon).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Lighting {
    Morning,
    Noon,
    Afternoon,
}

/// Where the pots stand (docs/sim.md, "Field layout").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FieldLayout {
    /// As a field operator sets the pots for a harvest: each plant stands where its whole
    /// fruiting zone lies inside the arm's picking envelope (the FR5's kinematics with the
    /// real tool length, `arm.workspace_*`), at the `min_distance_m`..`max_distance_m` band
    /// when the envelope allows and nearer the camera when it does not.
    Envelope,
    /// Pots at `min_distance_m`..`max_distance_m` from the camera whatever the arm reaches
    /// (data collection, reach tests).
    Free,
}

/// Contact physics of a pick (processes/sim/src/emulators/harvest/): the end-effector's
/// dimensions and the plant's physical tolerances. The same for every occlusion level: what a
/// pick does to the plant follows from where the solids go (docs/sim.md, "Contact physics").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ContactConfig {
    /// Each blade along the approach axis, its height (across, tool Y) and thickness.
    pub jaw_length_mm: f64,
    /// The fingers carrying the blades reach this far behind the jaw line, where the housing
    /// begins.
    pub finger_length_mm: f64,
    pub jaw_height_mm: f64,
    pub jaw_thickness_mm: f64,
    /// The gripper housing between the flange and the jaws (a cylinder this wide).
    pub body_width_mm: f64,
    /// The camera housing, x y z (D435i: 90 x 25 x 25 mm), centred where the true hand-eye
    /// (`sim.tool_T_camera_true`) puts the camera.
    pub camera_housing_mm: [f64; 3],
    /// The FR5's last link behind the flange.
    pub wrist_diameter_mm: f64,
    pub wrist_length_mm: f64,
    /// A stem, branch or peduncle yields this much to a rigid part before it breaks or tears.
    pub strike_tolerance_mm: f64,
    /// A fruit swings this far on its peduncle when pushed; beyond it the peduncle tears.
    pub fruit_swing_limit_mm: f64,
    /// The peduncle's diameter where the jaws grip it.
    pub peduncle_width_mm: f64,
    /// Along the approach axis, how far the junction may sit from the jaw line and be gripped.
    pub capture_depth_mm: f64,
    /// A junction this close to the capture box's edge is held by a blade's edge only: it is
    /// cut but slips out (a drop).
    pub partial_grip_margin_mm: f64,
    /// The swept path is tested at most this far apart.
    pub sweep_step_mm: f64,
}

impl Default for ContactConfig {
    fn default() -> Self {
        Self {
            jaw_length_mm: 25.0,
            finger_length_mm: 60.0,
            jaw_height_mm: 16.0,
            jaw_thickness_mm: 5.0,
            body_width_mm: 60.0,
            camera_housing_mm: [90.0, 25.0, 25.0],
            wrist_diameter_mm: 90.0,
            wrist_length_mm: 100.0,
            strike_tolerance_mm: 3.0,
            fruit_swing_limit_mm: 40.0,
            peduncle_width_mm: 6.0,
            capture_depth_mm: 10.0,
            partial_grip_margin_mm: 1.5,
            sweep_step_mm: 2.0,
        }
    }
}

impl ContactConfig {
    fn validate(&self, v: &mut Validator) {
        for (k, x, hi) in [
            ("sim.contact.jaw_length_mm", self.jaw_length_mm, 200.0),
            ("sim.contact.finger_length_mm", self.finger_length_mm, 300.0),
            ("sim.contact.jaw_height_mm", self.jaw_height_mm, 200.0),
            ("sim.contact.jaw_thickness_mm", self.jaw_thickness_mm, 50.0),
            ("sim.contact.body_width_mm", self.body_width_mm, 300.0),
            ("sim.contact.wrist_diameter_mm", self.wrist_diameter_mm, 300.0),
            ("sim.contact.wrist_length_mm", self.wrist_length_mm, 500.0),
            ("sim.contact.peduncle_width_mm", self.peduncle_width_mm, 50.0),
            ("sim.contact.capture_depth_mm", self.capture_depth_mm, 100.0),
            ("sim.contact.sweep_step_mm", self.sweep_step_mm, 50.0),
        ] {
            v.range_f64_open_low(k, x, 0.0, hi);
        }
        for c in self.camera_housing_mm {
            v.range_f64_open_low("sim.contact.camera_housing_mm", c, 0.0, 500.0);
        }
        v.range_f64(
            "sim.contact.strike_tolerance_mm",
            self.strike_tolerance_mm,
            0.0,
            100.0,
        );
        v.range_f64(
            "sim.contact.fruit_swing_limit_mm",
            self.fruit_swing_limit_mm,
            0.0,
            500.0,
        );
        v.range_f64(
            "sim.contact.partial_grip_margin_mm",
            self.partial_grip_margin_mm,
            0.0,
            50.0,
        );
    }
}

/// The D435i noise model (depth RMS = Z^2 * subpixel / (f * B)).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DepthNoiseConfig {
    pub enabled: bool,
    /// Stereo baseline (D435i: 50 mm).
    pub baseline_mm: f64,
    /// Subpixel disparity accuracy (D435i: about 0.08).
    pub subpixel: f64,
    /// Focal length of the depth imager in pixels.
    pub depth_focal_px: f64,
    /// Probability that a pixel at an occlusion edge has no depth.
    pub edge_hole_rate: f64,
    /// Probability that a specular pixel on a fruit has no depth.
    pub specular_hole_rate: f64,
    /// Probability per pixel of a flying pixel at a depth edge (depth between both sides).
    pub flying_pixel_rate: f64,
    /// Probability per pixel of a gross outlier.
    pub outlier_rate: f64,
    /// Pixels this close (px) to a depth discontinuity count as occlusion-edge pixels.
    pub edge_band_px: u32,
    /// A neighbour step larger than this (mm) is a depth discontinuity.
    pub edge_step_mm: f64,
    /// Outliers come in square patches of this side (a wrong stereo match covers a block).
    pub outlier_patch_px: u32,
    /// Closer than this the D435i reports no depth (min-Z).
    pub min_depth_m: f64,
    /// Farther than this the D435i reports no depth.
    pub max_depth_m: f64,
}

impl Default for DepthNoiseConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            baseline_mm: 50.0,
            subpixel: 0.08,
            depth_focal_px: 400.0,
            edge_hole_rate: 0.5,
            specular_hole_rate: 0.8,
            flying_pixel_rate: 0.1,
            outlier_rate: 0.001,
            edge_band_px: 1,
            edge_step_mm: 25.0,
            outlier_patch_px: 3,
            min_depth_m: 0.2,
            max_depth_m: 6.0,
        }
    }
}

/// The simulated field (processes/sim).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    pub seed: u64,
    /// Potted plants in the field, placed in rows of `plants_per_row`.
    pub plants: u32,
    pub plants_per_row: u32,
    /// Pot centre to pot centre along a row.
    pub plant_spacing_m: f64,
    /// Each further row stands this much farther from the camera.
    pub row_spacing_m: f64,
    pub min_fruit_per_plant: u32,
    pub max_fruit_per_plant: u32,
    pub layout: FieldLayout,
    /// Plants stand this far from the camera at the initial pose (paper: 0.5-0.8 m).
    pub min_distance_m: f64,
    pub max_distance_m: f64,
    pub lighting: Lighting,
    /// Amplitude of the breeze sway of leaves and fruit.
    pub wind_amplitude_mm: f64,
    pub gusts: bool,
    /// Relative weights of the requested occlusion levels none, light, moderate, heavy
    /// (paper Table 7 has them about equal).
    pub occlusion_weights: [f64; 4],
    /// The true camera pose in the tool frame (row-major 4x4, mm). The robot only knows its
    /// calibrated estimate, `planning.tool_T_camera`; the default differs from it by a few mm
    /// and 0.4 deg, as a hand-eye calibration would.
    pub tool_T_camera_true: [f64; 16],
    /// Brown-Conrady coefficients k1, k2, p1, p2, k3 of the modelled color lens (forward model:
    /// ideal normalised coordinates to observed ones, as OpenCV).
    pub distortion_coeffs: [f64; 5],
    /// Standard deviation of the color sensor noise, in 8-bit levels.
    pub color_noise_std: f64,
    /// Write per-frame ground truth (JSON lines) here from the capture `sim` backend; off when
    /// unset. The pipeline never reads it.
    pub ground_truth_path: Option<PathBuf>,
    pub depth_noise: DepthNoiseConfig,
    /// Emulated arm motion durations are divided by this (camera and pipeline are unchanged).
    pub time_scale: f64,
    pub contact: ContactConfig,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            seed: 1,
            plants: 3,
            plants_per_row: 3,
            plant_spacing_m: 0.35,
            row_spacing_m: 0.6,
            min_fruit_per_plant: 1,
            max_fruit_per_plant: 8,
            layout: FieldLayout::Envelope,
            min_distance_m: 0.5,
            max_distance_m: 0.8,
            lighting: Lighting::Noon,
            wind_amplitude_mm: 3.0,
            gusts: false,
            occlusion_weights: [1.0; 4],
            tool_T_camera_true: [
                1.0,
                0.0,
                0.0,
                1.2, //
                0.0,
                0.9999756307053947,
                -0.0069812602979615525,
                -61.5, //
                0.0,
                0.0069812602979615525,
                0.9999756307053947,
                42.0, //
                0.0,
                0.0,
                0.0,
                1.0,
            ],
            distortion_coeffs: [-0.055, 0.065, 0.0008, -0.0005, -0.021],
            color_noise_std: 2.0,
            ground_truth_path: None,
            depth_noise: DepthNoiseConfig::default(),
            time_scale: 1.0,
            contact: ContactConfig::default(),
        }
    }
}

impl SimConfig {
    pub(crate) fn validate(&self, v: &mut Validator) {
        v.range_u32("sim.plants", self.plants, 1, 1000);
        v.range_u32("sim.min_fruit_per_plant", self.min_fruit_per_plant, 1, 8);
        v.range_u32("sim.max_fruit_per_plant", self.max_fruit_per_plant, 1, 8);
        if self.min_fruit_per_plant > self.max_fruit_per_plant {
            v.fail(
                "sim.max_fruit_per_plant",
                "must be at least sim.min_fruit_per_plant",
            );
        }
        v.range_f64("sim.min_distance_m", self.min_distance_m, 0.2, 3.0);
        v.range_f64("sim.max_distance_m", self.max_distance_m, 0.2, 3.0);
        if self.min_distance_m > self.max_distance_m {
            v.fail("sim.max_distance_m", "must be at least sim.min_distance_m");
        }
        v.range_u32("sim.plants_per_row", self.plants_per_row, 1, 100);
        v.range_f64("sim.plant_spacing_m", self.plant_spacing_m, 0.1, 5.0);
        v.range_f64("sim.row_spacing_m", self.row_spacing_m, 0.1, 10.0);
        v.range_f64("sim.wind_amplitude_mm", self.wind_amplitude_mm, 0.0, 200.0);
        for w in self.occlusion_weights {
            v.range_f64("sim.occlusion_weights", w, 0.0, 1000.0);
        }
        if self.occlusion_weights.iter().sum::<f64>() <= 0.0 {
            v.fail("sim.occlusion_weights", "at least one weight must be positive");
        }
        validate_rigid("sim.tool_T_camera_true", &self.tool_T_camera_true, v);
        self.contact.validate(v);
        for c in self.distortion_coeffs {
            v.range_f64("sim.distortion_coeffs", c, -1.0, 1.0);
        }
        v.range_f64("sim.color_noise_std", self.color_noise_std, 0.0, 50.0);
        let n = &self.depth_noise;
        v.range_f64_open_low("sim.depth_noise.baseline_mm", n.baseline_mm, 0.0, 1000.0);
        v.range_f64("sim.depth_noise.subpixel", n.subpixel, 0.0, 10.0);
        v.range_f64_open_low("sim.depth_noise.depth_focal_px", n.depth_focal_px, 0.0, 10_000.0);
        for (k, x) in [
            ("sim.depth_noise.edge_hole_rate", n.edge_hole_rate),
            ("sim.depth_noise.specular_hole_rate", n.specular_hole_rate),
            ("sim.depth_noise.flying_pixel_rate", n.flying_pixel_rate),
            ("sim.depth_noise.outlier_rate", n.outlier_rate),
        ] {
            v.range_f64(k, x, 0.0, 1.0);
        }
        v.range_u32("sim.depth_noise.edge_band_px", n.edge_band_px, 0, 16);
        v.range_f64_open_low("sim.depth_noise.edge_step_mm", n.edge_step_mm, 0.0, 10_000.0);
        v.range_u32("sim.depth_noise.outlier_patch_px", n.outlier_patch_px, 1, 32);
        v.range_f64("sim.depth_noise.min_depth_m", n.min_depth_m, 0.0, 10.0);
        v.range_f64("sim.depth_noise.max_depth_m", n.max_depth_m, 0.1, 65.0);
        if n.min_depth_m >= n.max_depth_m {
            v.fail(
                "sim.depth_noise.max_depth_m",
                "must exceed sim.depth_noise.min_depth_m",
            );
        }
        v.range_f64_open_low("sim.time_scale", self.time_scale, 0.0, 1000.0);
    }
}

/// A row-major 4x4 must be a rigid transform: finite, last row [0 0 0 1], orthonormal rotation.
fn validate_rigid(key: &str, t: &[f64; 16], v: &mut Validator) {
    v.finite(key, t);
    if t[12] != 0.0 || t[13] != 0.0 || t[14] != 0.0 || t[15] != 1.0 {
        v.fail(key, "last row must be [0, 0, 0, 1]");
    }
    for i in 0..3 {
        for j in 0..3 {
            let dot: f64 = (0..3).map(|k| t[4 * k + i] * t[4 * k + j]).sum();
            let expect = if i == j { 1.0 } else { 0.0 };
            // Written so that NaN fails too.
            let orthonormal = (dot - expect).abs() <= 1e-6;
            if !orthonormal {
                v.fail(key, "rotation part must be orthonormal");
                return;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use crate::Config;
    use std::path::Path;

    #[test]
    fn sim_defaults_are_valid_and_true_hand_eye_differs_from_estimate() {
        let c = Config::from_toml_str("", Path::new("t.toml")).expect("defaults");
        assert_ne!(c.sim.tool_T_camera_true, c.planning.tool_T_camera);
        assert_eq!(c.sim.depth_noise.baseline_mm, 50.0);
        assert!(c.sim.ground_truth_path.is_none());
    }

    #[test]
    fn bad_sim_values_name_their_keys() {
        let text = "[sim]\ntool_T_camera_true = [2.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]\nocclusion_weights = [0.0, 0.0, 0.0, 0.0]\n[sim.depth_noise]\nmin_depth_m = 7.0\n";
        let e = Config::from_toml_str(text, Path::new("t.toml")).expect_err("invalid");
        let s = e.to_string();
        assert!(s.contains("sim.tool_T_camera_true"), "{s}");
        assert!(s.contains("sim.occlusion_weights"), "{s}");
        assert!(s.contains("sim.depth_noise.max_depth_m"), "{s}");
    }
}
