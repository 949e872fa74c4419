use crate::Validator;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// Where frames come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CameraBackend {
    /// A moving test pattern with planar depth; needs nothing.
    Synthetic,
    /// Rendered by the simulated world (processes/sim) from the emulated arm's pose.
    Sim,
    /// A RealSense D435i through librealsense (cargo feature `realsense`).
    Realsense,
    /// A RealSense `.bag` recording played through the realsense path.
    Bag,
}

/// The RGB-D camera (paper Table 1: D435i, 1280x720 @ 30 FPS).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraConfig {
    pub backend: CameraBackend,
    pub width: u32,
    pub height: u32,
    pub fps: u32,
    /// Recording to play with the `bag` backend.
    pub bag_path: Option<PathBuf>,
    /// Play a bag as fast as the pipeline takes it instead of in real time.
    pub bag_as_fast_as_possible: bool,
    /// Serial number of the camera to open (`None`: the only one attached).
    pub serial: Option<String>,
    /// Stop after this many frames (0 = run until stopped); for tests and benchmarks.
    pub max_frames: u64,
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self {
            backend: CameraBackend::Sim,
            width: 1280,
            height: 720,
            fps: 30,
            bag_path: None,
            bag_as_fast_as_possible: false,
            serial: None,
            max_frames: 0,
        }
    }
}

impl CameraConfig {
    pub(crate) fn validate(&self, v: &mut Validator) {
        v.range_u32("camera.width", self.width, 16, 4096);
        v.range_u32("camera.height", self.height, 16, 4096);
        v.range_u32("camera.fps", self.fps, 1, 90);
        if self.backend == CameraBackend::Bag && self.bag_path.is_none() {
            v.fail("camera.bag_path", "is required when camera.backend = \"bag\"");
        }
    }
}
