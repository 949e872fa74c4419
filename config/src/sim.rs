use crate::Validator;
use serde::{Deserialize, Serialize};

/// Time of day of the simulated light (paper 2.2: morning, noon, afternoon).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Lighting {
    Morning,
    Noon,
    Afternoon,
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
        }
    }
}

/// The simulated field (processes/sim).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    pub seed: u64,
    pub plants: u32,
    pub min_fruit_per_plant: u32,
    pub max_fruit_per_plant: u32,
    /// Plants stand this far from the camera at the initial pose (paper: 0.5-0.8 m).
    pub min_distance_m: f64,
    pub max_distance_m: f64,
    pub lighting: Lighting,
    /// Amplitude of the breeze sway of leaves and fruit.
    pub wind_amplitude_mm: f64,
    pub gusts: bool,
    pub depth_noise: DepthNoiseConfig,
    /// Emulated arm motion durations are divided by this (camera and pipeline are unchanged).
    pub time_scale: f64,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            seed: 1,
            plants: 1,
            min_fruit_per_plant: 1,
            max_fruit_per_plant: 8,
            min_distance_m: 0.5,
            max_distance_m: 0.8,
            lighting: Lighting::Noon,
            wind_amplitude_mm: 3.0,
            gusts: false,
            depth_noise: DepthNoiseConfig::default(),
            time_scale: 1.0,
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
        v.range_f64("sim.wind_amplitude_mm", self.wind_amplitude_mm, 0.0, 200.0);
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
        v.range_f64_open_low("sim.time_scale", self.time_scale, 0.0, 1000.0);
    }
}
