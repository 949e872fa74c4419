//! The `sim` backend: renders the simulated field (processes/sim) as the D435i would see it.
//!
//! The world is generated here from the same config and seed as pepper-sim's, so both hold
//! the same plants. pepper-sim owns what changes (the arm emulator's true flange pose, which
//! fruit were cut, what was pushed) and publishes it on the sim-only `sim_world` service; this
//! source applies the newest state before every frame and renders from the TRUE camera pose
//! `base_T_tool x tool_T_camera_true`. Until a state arrives (pepper-sim not started, or a
//! bare capture test) the arm stays at `arm.initial_pose`.
//!
//! The frame header carries what the robot itself would know: the controller's pose times the
//! calibrated hand-eye (`planning.tool_T_camera`), never the true one. Ground truth goes to
//! `sim.ground_truth_path` (JSON lines), never into pipeline messages.

use crate::{CaptureError, FrameClock, FrameMeta, FrameSource, StreamProfile};
use iceoryx2::prelude::ipc;
use iceoryx2::prelude::Node;
use pepper_config::Config;
use pepper_shared_types::ipc::{create_named_node, MessageSubscriber};
use pepper_shared_types::time::monotonic_ns;
use pepper_shared_types::{
    services, DistortionModel, Intrinsics, SimWorldState, Transform4, FRAME_FLAG_ARM_IN_MOTION,
    FRAME_FLAG_DEPTH_ALIGNED, FRAME_FLAG_POSE_VALID, IDENTITY_TRANSFORM, SIM_FLAG_ARM_IN_MOTION,
};
use pepper_sim::cli::SimCamera;
use pepper_sim::math::Pose;
use pepper_sim::world::{World, WorldSpec};
use std::io::Write;
use std::time::Duration;

/// What applying one world state did (for logs and tests).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Applied {
    pub newly_harvested: u32,
    pub plants_moved: u32,
}

/// Applies a published world state to a local copy of the same world. The state must be
/// validated first; fruit and plant counts must match this world (same config and seed).
pub fn apply_state(world: &mut World, s: &SimWorldState) -> Result<Applied, String> {
    if s.world_seed != world.spec.sim.seed {
        return Err(format!(
            "pepper-sim's world has seed {}, this renderer's has {}",
            s.world_seed, world.spec.sim.seed
        ));
    }
    if s.fruit_count as usize != world.fruits.len() || s.plant_count as usize != world.plants.len() {
        return Err(format!(
            "pepper-sim's world has {} fruit on {} plants, this one {} on {} (different config?)",
            s.fruit_count,
            s.plant_count,
            world.fruits.len(),
            world.plants.len()
        ));
    }
    world.state.base_T_tool = Pose::from_matrix(&s.base_T_tool).map_err(|e| e.to_string())?;
    world.state.arm_in_motion = s.flags & SIM_FLAG_ARM_IN_MOTION != 0;
    let mut applied = Applied::default();
    for f in &mut world.fruits {
        if s.is_harvested(f.id) && !f.harvested {
            f.harvested = true;
            applied.newly_harvested += 1;
        }
        if let Some(o) = s.fruit_offset_mm.get(f.id as usize - 1) {
            f.displaced_mm = o.map(f64::from);
        }
    }
    for i in 0..world.plants.len() {
        let want = s.plant_offset_mm[i].map(f64::from);
        let have = world.plants[i].offset_mm;
        let delta = [want[0] - have[0], want[1] - have[1], want[2] - have[2]];
        if delta.iter().any(|d| d.abs() > 1e-3) {
            world.displace_plant(i as u32, delta).map_err(|e| e.to_string())?;
            applied.plants_moved += 1;
        }
    }
    Ok(applied)
}

pub struct SimSource {
    profile: StreamProfile,
    world: World,
    camera: SimCamera,
    /// The robot's own hand-eye estimate, for the header's camera pose.
    tool_T_camera_calibrated: Pose,
    // The subscriber borrows nothing from the node, but the node must outlive it.
    subscriber: Option<MessageSubscriber<SimWorldState>>,
    _node: Option<Node<ipc::Service>>,
    have_state: bool,
    last_state_sequence: u64,
    /// CLOCK_MONOTONIC at world time 0 (pepper-sim's once it has spoken).
    epoch_ns: u64,
    rejected_states: u64,
    sequence: u64,
    clock: FrameClock,
    truth: Option<std::io::BufWriter<std::fs::File>>,
}

impl SimSource {
    /// Builds the world from the config and, unless `standalone`, subscribes to pepper-sim's
    /// world state.
    pub fn new(config: &Config, standalone: bool) -> Result<Self, CaptureError> {
        let spec =
            WorldSpec::from_config(config).map_err(|e| CaptureError::Device(format!("sim world: {e}")))?;
        let world =
            World::generate(spec.clone()).map_err(|e| CaptureError::Device(format!("sim world: {e}")))?;
        let camera = SimCamera::new(spec.camera, &config.sim);
        let c = spec.camera;
        let profile = StreamProfile {
            width: c.width,
            height: c.height,
            fps: config.camera.fps,
            intrinsics: Intrinsics {
                fx_px: c.fx,
                fy_px: c.fy,
                cx_px: c.cx,
                cy_px: c.cy,
                coeffs: c.coeffs,
                model: if c.has_distortion() {
                    DistortionModel::BrownConrady as u32
                } else {
                    DistortionModel::None as u32
                },
                _pad: 0,
            },
            depth_scale_m: 0.001,
        };
        let tool_T_camera_calibrated = Pose::from_matrix(&config.planning.tool_T_camera)
            .map_err(|e| CaptureError::Device(format!("planning.tool_T_camera: {e}")))?;
        let (node, subscriber) = if standalone {
            (None, None)
        } else {
            let ns = &config.ipc.namespace;
            let node = create_named_node("capture-sim")
                .map_err(|e| CaptureError::Device(format!("sim world subscriber: {e}")))?;
            let sub = MessageSubscriber::new(&node, &services::sim_world(ns))
                .map_err(|e| CaptureError::Device(format!("sim world subscriber: {e}")))?;
            (Some(node), Some(sub))
        };
        let truth = match &config.sim.ground_truth_path {
            Some(p) => {
                if let Some(dir) = p.parent().filter(|d| !d.as_os_str().is_empty()) {
                    std::fs::create_dir_all(dir)
                        .map_err(|e| CaptureError::Device(format!("creating {}: {e}", dir.display())))?;
                }
                let f = std::fs::File::create(p)
                    .map_err(|e| CaptureError::Device(format!("creating {}: {e}", p.display())))?;
                Some(std::io::BufWriter::new(f))
            }
            None => None,
        };
        Ok(Self {
            profile,
            world,
            camera,
            tool_T_camera_calibrated,
            subscriber,
            _node: node,
            have_state: false,
            last_state_sequence: 0,
            epoch_ns: monotonic_ns(),
            rejected_states: 0,
            sequence: 0,
            clock: FrameClock::new(
                Duration::from_secs_f64(1.0 / f64::from(config.camera.fps.max(1))),
                config.camera.max_frames,
            ),
            truth,
        })
    }

    pub fn world(&self) -> &World {
        &self.world
    }

    /// World states refused (bad values, another world).
    pub fn rejected_states(&self) -> u64 {
        self.rejected_states
    }

    pub fn has_world_state(&self) -> bool {
        self.have_state
    }

    /// Takes the newest published state, if any.
    fn poll_state(&mut self) {
        let Some(sub) = &self.subscriber else { return };
        let mut newest = None;
        loop {
            match sub.receive() {
                Ok(Some(s)) => newest = Some(s),
                Ok(None) => break,
                Err(e) => {
                    log::warn!("sim world state: {e}");
                    break;
                }
            }
        }
        let Some(s) = newest else { return };
        if let Err(why) = s.validate() {
            self.rejected_states += 1;
            log::warn!("sim world state rejected: {why:?}");
            return;
        }
        if self.have_state && s.sequence <= self.last_state_sequence {
            return;
        }
        match apply_state(&mut self.world, &s) {
            Ok(a) => {
                if a.newly_harvested > 0 {
                    log::info!("{} fruit harvested, no longer rendered", a.newly_harvested);
                }
                self.have_state = true;
                self.last_state_sequence = s.sequence;
                self.epoch_ns = s.world_epoch_monotonic_ns;
            }
            Err(why) => {
                self.rejected_states += 1;
                log::warn!("sim world state not applied: {why}");
            }
        }
    }

    fn write_truth(&mut self, device_time_ns: u64) -> Result<(), CaptureError> {
        if self.truth.is_none() {
            return Ok(());
        }
        let t = self.camera.truth(&self.world, self.sequence);
        let line = serde_json::json!({
            "sequence": self.sequence,
            "device_time_ns": device_time_ns,
            // False while the arm pose is still the assumed initial one (no pepper-sim yet).
            "world_state": self.have_state,
            "truth": t,
        });
        if let Some(w) = &mut self.truth {
            writeln!(w, "{line}")
                .and_then(|_| w.flush())
                .map_err(|e| CaptureError::Device(format!("writing ground truth: {e}")))?;
        }
        Ok(())
    }
}

fn to_transform(p: &Pose) -> Transform4 {
    p.to_matrix()
}

impl FrameSource for SimSource {
    fn profile(&self) -> StreamProfile {
        self.profile
    }

    fn next_frame(&mut self, color_rgb8: &mut [u8], depth_z16: &mut [u8]) -> Result<FrameMeta, CaptureError> {
        // A camera delivers on its own clock; a slow render drops to its own rate instead.
        self.clock
            .begin_frame(self.sequence, &self.profile, color_rgb8, depth_z16)?;
        self.poll_state();
        let capture_time_ns = monotonic_ns();
        let device_time_ns = capture_time_ns.saturating_sub(self.epoch_ns);
        self.world.state.time_s = device_time_ns as f64 * 1e-9;
        self.camera.render_into(&self.world, color_rgb8, depth_z16);
        self.write_truth(device_time_ns)?;
        let mut flags = FRAME_FLAG_DEPTH_ALIGNED;
        let mut base_T_camera = IDENTITY_TRANSFORM;
        if self.have_state {
            flags |= FRAME_FLAG_POSE_VALID;
            base_T_camera = to_transform(
                &self
                    .world
                    .state
                    .base_T_tool
                    .compose(&self.tool_T_camera_calibrated),
            );
            if self.world.state.arm_in_motion {
                flags |= FRAME_FLAG_ARM_IN_MOTION;
            }
        }
        self.sequence += 1;
        Ok(FrameMeta {
            device_time_ns,
            capture_time_ns,
            flags,
            base_T_camera,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bytemuck::Zeroable;
    use pepper_shared_types::FORMAT_VERSION;

    fn config() -> Config {
        let mut c = Config::default();
        c.camera.backend = pepper_config::CameraBackend::Sim;
        c.camera.width = 320;
        c.camera.height = 180;
        c.camera.fps = 60;
        c.sim.seed = 3;
        c
    }

    fn state_of(world: &World) -> SimWorldState {
        let mut s = SimWorldState::zeroed();
        s.format_version = FORMAT_VERSION;
        s.world_seed = world.spec.sim.seed;
        s.fruit_count = world.fruits.len() as u32;
        s.plant_count = world.plants.len() as u32;
        s.base_T_tool = world.state.base_T_tool.to_matrix();
        s
    }

    fn frame(src: &mut SimSource) -> (Vec<u8>, Vec<u8>, FrameMeta) {
        let p = src.profile();
        let (mut c, mut d) = (vec![0u8; p.color_bytes()], vec![0u8; p.depth_bytes()]);
        let meta = src.next_frame(&mut c, &mut d).expect("frame");
        (c, d, meta)
    }

    fn fruit_pixels(src: &SimSource, fruit_id: u32) -> usize {
        let w = src.world();
        let ids: Vec<u16> = w.fruits[fruit_id as usize - 1]
            .parts
            .iter()
            .map(|p| w.scene.parts[*p].pixel_id)
            .collect();
        src.camera.renderer.ids.iter().filter(|i| ids.contains(i)).count()
    }

    #[test]
    fn frames_render_the_field_and_a_harvested_fruit_disappears() {
        let mut src = SimSource::new(&config(), true).expect("sim source");
        let (_, depth, meta) = frame(&mut src);
        assert_eq!(meta.flags & FRAME_FLAG_DEPTH_ALIGNED, FRAME_FLAG_DEPTH_ALIGNED);
        assert_eq!(
            meta.flags & FRAME_FLAG_POSE_VALID,
            0,
            "no pose before pepper-sim speaks"
        );
        let valid = depth.chunks_exact(2).filter(|c| c != &[0, 0]).count();
        assert!(valid > depth.len() / 4, "most pixels have depth: {valid}");
        let truth = src.camera.truth(src.world(), 0);
        let target = truth
            .fruits
            .iter()
            .filter(|f| f.in_image_fraction > 0.99)
            .map(|f| f.fruit_id)
            .max_by_key(|id| fruit_pixels(&src, *id))
            .expect("a fruit in view");
        assert!(fruit_pixels(&src, target) > 50);

        let mut s = state_of(src.world());
        s.sequence = 1;
        assert!(s.set_harvested(target));
        assert_eq!(
            apply_state(&mut src.world, &s),
            Ok(Applied {
                newly_harvested: 1,
                plants_moved: 0
            })
        );
        let (_, _, meta) = frame(&mut src);
        assert_eq!(
            fruit_pixels(&src, target),
            0,
            "the cut fruit is gone from the render"
        );
        let truth = src.camera.truth(src.world(), 1);
        assert!(truth.fruits.iter().all(|f| f.fruit_id != target));
        assert_eq!(meta.flags & FRAME_FLAG_POSE_VALID, 0);
    }

    #[test]
    fn the_view_follows_the_true_arm_pose() {
        let mut src = SimSource::new(&config(), true).expect("sim source");
        frame(&mut src);
        let before = src.camera.truth(src.world(), 0);
        let mut s = state_of(src.world());
        // The flange 40 mm further along the camera's x axis: every junction moves left.
        let cam_x = src.world().state.base_T_camera().rotate([1.0, 0.0, 0.0]);
        for (k, x) in cam_x.iter().enumerate() {
            s.base_T_tool[k * 4 + 3] += 40.0 * x;
        }
        apply_state(&mut src.world, &s).expect("apply");
        frame(&mut src);
        let after = src.camera.truth(src.world(), 1);
        let mut shifts = Vec::new();
        for a in &after.fruits {
            if let Some(b) = before.fruits.iter().find(|b| b.fruit_id == a.fruit_id) {
                shifts.push(a.junction_camera_mm[0] - b.junction_camera_mm[0]);
            }
        }
        assert!(!shifts.is_empty());
        for d in shifts {
            assert!(
                (d + 40.0).abs() < 8.0,
                "junction moved {d} mm in camera x (sway included)"
            );
        }
    }

    #[test]
    fn states_of_another_world_are_refused() {
        let mut src = SimSource::new(&config(), true).expect("sim source");
        let mut s = state_of(src.world());
        s.world_seed += 1;
        assert!(apply_state(&mut src.world, &s).is_err());
        let mut s = state_of(src.world());
        s.fruit_count += 1;
        assert!(apply_state(&mut src.world, &s).is_err());
        let mut s = state_of(src.world());
        s.base_T_tool[0] = 2.0; // not a rotation
        assert!(apply_state(&mut src.world, &s).is_err());
    }
}
