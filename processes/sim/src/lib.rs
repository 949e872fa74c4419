//! The simulated world: potted pepper plants seen by a modelled RealSense D435i, with ground
//! truth for evaluation and datasets for the detector.
//!
//! - [`world`]: the field and the world state shared by the camera and the emulators.
//! - [`render`]: the software rasterizer (color, aligned depth, part ids).
//! - [`noise`]: the D435i depth noise model.
//! - [`truth`]: per-frame ground truth (junction boxes, 3D points, occlusion).
//! - [`cli`]: `pepper sim dataset | sequence | snapshot`.
//! - [`envelope`]: the FR5's picking envelope (kinematics with the tool), for the field layout.
//! - [`emulators`]: the FR5 controller, the STM32 effector board and harvest physics.

pub mod camera;
pub mod cli;
pub mod contact;
pub mod emulators;
pub mod envelope;
mod gen;
pub mod light;
pub mod live;
pub mod math;
pub mod noise;
pub mod render;
pub mod scene;
pub mod texture;
pub mod truth;
pub mod wind;
pub mod world;

pub use camera::CameraModel;
pub use math::Pose;
pub use world::{JunctionInfo, OcclusionLevel, World, WorldError, WorldSpec, WorldState, WorldUpdate};
