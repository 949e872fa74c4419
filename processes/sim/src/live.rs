//! The live world of the `pepper-sim` process: one [`World`] shared by the harvest physics
//! (through [`FieldModel`]) and the state published to capture's `sim` backend.
//!
//! World time is one clock for every process: `CLOCK_MONOTONIC - epoch`, so the sway the
//! renderer draws is the sway the harvest physics grips.

use crate::contact::PlantSolid;
use crate::emulators::harvest::{FieldModel, Junction, PhysicsEvent};
use crate::world::World;
use pepper_shared_types::{
    SimWorldState, FORMAT_VERSION, MAX_SIM_FRUIT, MAX_SIM_PLANTS, SIM_FLAG_ARM_IN_MOTION,
};
use std::sync::{Arc, Mutex, MutexGuard};

/// What happened to the field, for the ground-truth event log (one JSON object a line, tagged
/// by `event`): the harvest physics' events, with what hit what.
pub type FieldEvent = PhysicsEvent;

/// A world shared between threads, with its clock.
#[derive(Clone)]
pub struct LiveWorld {
    world: Arc<Mutex<World>>,
    events: Arc<Mutex<Vec<FieldEvent>>>,
    epoch_monotonic_ns: u64,
    clock: Arc<dyn Fn() -> u64 + Send + Sync>,
}

impl LiveWorld {
    /// Refuses worlds the sim-world message cannot describe.
    pub fn new(
        world: World,
        epoch_monotonic_ns: u64,
        clock: impl Fn() -> u64 + Send + Sync + 'static,
    ) -> Result<Self, String> {
        if world.fruits.len() > MAX_SIM_FRUIT {
            return Err(format!(
                "the field has {} fruit; at most {MAX_SIM_FRUIT} are supported (fewer sim.plants)",
                world.fruits.len()
            ));
        }
        if world.plants.len() > MAX_SIM_PLANTS {
            return Err(format!(
                "the field has {} plants; at most {MAX_SIM_PLANTS} are supported",
                world.plants.len()
            ));
        }
        if world
            .fruits
            .iter()
            .enumerate()
            .any(|(i, f)| f.id as usize != i + 1)
        {
            return Err("fruit ids must be 1..=n in order".into());
        }
        Ok(Self {
            world: Arc::new(Mutex::new(world)),
            events: Arc::new(Mutex::new(Vec::new())),
            epoch_monotonic_ns,
            clock: Arc::new(clock),
        })
    }

    pub fn lock(&self) -> MutexGuard<'_, World> {
        self.world.lock().unwrap_or_else(|p| p.into_inner())
    }

    pub fn epoch_monotonic_ns(&self) -> u64 {
        self.epoch_monotonic_ns
    }

    /// World time now, seconds.
    pub fn time_s(&self) -> f64 {
        (self.clock)().saturating_sub(self.epoch_monotonic_ns) as f64 * 1e-9
    }

    /// Events since the last call.
    pub fn take_events(&self) -> Vec<FieldEvent> {
        std::mem::take(&mut *self.events.lock().unwrap_or_else(|p| p.into_inner()))
    }

    fn push_event(&self, e: FieldEvent) {
        self.events.lock().unwrap_or_else(|p| p.into_inner()).push(e);
    }

    /// The state capture's renderer needs: true flange pose, time, what is gone or moved.
    pub fn state_message(&self, base_T_tool: [f64; 16], arm_in_motion: bool, sequence: u64) -> SimWorldState {
        let now_ns = (self.clock)();
        let w = self.lock();
        let mut s = SimWorldState::zeroed();
        s.format_version = FORMAT_VERSION;
        s.flags = if arm_in_motion { SIM_FLAG_ARM_IN_MOTION } else { 0 };
        s.sequence = sequence;
        s.world_time_ns = now_ns.saturating_sub(self.epoch_monotonic_ns);
        s.world_epoch_monotonic_ns = self.epoch_monotonic_ns;
        s.world_seed = w.spec.sim.seed;
        s.fruit_count = w.fruits.len() as u32;
        s.plant_count = w.plants.len() as u32;
        s.base_T_tool = base_T_tool;
        for f in &w.fruits {
            if f.harvested {
                s.set_harvested(f.id);
            }
            if let Some(o) = s.fruit_offset_mm.get_mut(f.id as usize - 1) {
                *o = f.displaced_mm.map(|x| x as f32);
            }
        }
        for (o, p) in s.plant_offset_mm.iter_mut().zip(&w.plants) {
            *o = p.offset_mm.map(|x| x as f32);
        }
        s
    }

    /// The harvest physics' view of this world.
    pub fn field(&self) -> SimField {
        SimField { live: self.clone() }
    }
}

use bytemuck::Zeroable;

/// [`FieldModel`] over the live world: a cut fruit disappears from the next render.
pub struct SimField {
    live: LiveWorld,
}

impl FieldModel for SimField {
    fn junctions(&self) -> Vec<Junction> {
        let t = self.live.time_s();
        let mut w = self.live.lock();
        w.state.time_s = t;
        w.junctions()
            .into_iter()
            .map(|j| Junction {
                fruit_id: u64::from(j.fruit_id),
                position_base_mm: j.position_base_mm,
                occlusion: j.occlusion_level,
                harvested: j.harvested,
            })
            .collect()
    }

    fn solids(&self) -> Vec<PlantSolid> {
        let t = self.live.time_s();
        self.live.lock().solids_now(t)
    }

    fn mark_harvested(&mut self, fruit_id: u64) {
        let Ok(id) = u32::try_from(fruit_id) else { return };
        match self.live.lock().mark_harvested(id) {
            Ok(()) => log::info!("fruit {id} cut"),
            Err(e) => log::warn!("harvest of fruit {id} ignored: {e}"),
        }
    }

    fn displace(&mut self, fruit_id: u64, delta_base_mm: [f64; 3]) {
        let Ok(id) = u32::try_from(fruit_id) else { return };
        if let Err(e) = self.live.lock().displace(id, delta_base_mm) {
            log::warn!("push of fruit {id} ignored: {e}");
        }
    }

    fn now_s(&self) -> f64 {
        self.live.time_s()
    }

    fn record(&mut self, event: &PhysicsEvent) {
        if let PhysicsEvent::Damaged {
            target_fruit_id: Some(id),
            ..
        } = event
        {
            if let Ok(id) = u32::try_from(*id) {
                let _ = self.live.lock().mark_damaged(id);
            }
        }
        self.live.push_event(event.clone());
    }
}

/// Makes `link` (the configured `effector.device`) point at the emulator's pty, so hwio opens
/// the path its config names. Replaces only a stale symlink, never a real file or device.
pub fn link_serial_device(link: &std::path::Path, target: &std::path::Path) -> Result<(), String> {
    match std::fs::symlink_metadata(link) {
        Ok(m) if m.file_type().is_symlink() => std::fs::remove_file(link)
            .map_err(|e| format!("removing the old link {}: {e}", link.display()))?,
        Ok(_) => {
            return Err(format!(
                "{} exists and is not a symlink: refusing to replace it (set effector.device to a free path)",
                link.display()
            ))
        }
        Err(_) => {}
    }
    if let Some(dir) = link.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| format!("creating {}: {e}", dir.display()))?;
    }
    std::os::unix::fs::symlink(target, link)
        .map_err(|e| format!("linking {} -> {}: {e}", link.display(), target.display()))
}

/// Removes the link made by [`link_serial_device`] if it still points at `target`.
pub fn unlink_serial_device(link: &std::path::Path, target: &std::path::Path) {
    if std::fs::read_link(link).is_ok_and(|t| t == target) {
        let _ = std::fs::remove_file(link);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small_world() -> World {
        let mut cfg = pepper_config::Config::default();
        cfg.camera.width = 320;
        cfg.camera.height = 180;
        cfg.sim.plants = 2;
        cfg.sim.plants_per_row = 2;
        cfg.sim.seed = 7;
        World::from_config(&cfg).expect("world")
    }

    #[test]
    fn harvest_through_the_field_model_reaches_the_published_state() {
        let world = small_world();
        let n = world.fruits.len();
        assert!(n >= 2);
        let live = LiveWorld::new(world, 0, || 2_000_000_000).expect("live");
        let mut field = live.field();
        let js = field.junctions();
        assert_eq!(js.len(), n);
        assert!(js.iter().all(|j| !j.harvested));
        field.mark_harvested(js[1].fruit_id);
        field.displace(js[0].fruit_id, [0.0, 0.0, 20.0]);
        field.mark_harvested(9999); // unknown: ignored, no panic
        let s = live.state_message([0.0; 16], true, 5);
        assert_eq!(s.fruit_count as usize, n);
        assert!(s.is_harvested(js[1].fruit_id as u32));
        assert!(!s.is_harvested(js[0].fruit_id as u32));
        assert_eq!(s.fruit_offset_mm[js[0].fruit_id as usize - 1], [0.0, 0.0, 20.0]);
        assert_eq!(s.world_time_ns, 2_000_000_000);
        assert_eq!(s.flags & SIM_FLAG_ARM_IN_MOTION, SIM_FLAG_ARM_IN_MOTION);
        // Events are the physics' to say: changing the world records none by itself.
        assert!(live.take_events().is_empty());
        field.record(&PhysicsEvent::Harvested {
            fruit_id: js[1].fruit_id,
            world_time_s: field.now_s(),
        });
        let ev = live.take_events();
        assert_eq!(ev.len(), 1);
        assert!(
            matches!(ev[0], PhysicsEvent::Harvested { world_time_s, .. } if (world_time_s - 2.0).abs() < 1e-9)
        );
        assert!(field.junctions()[1].harvested);
        // The displaced junction moved by the push (sway is the same at the same time).
        let moved = field.junctions()[0].position_base_mm[2] - js[0].position_base_mm[2];
        assert!((moved - 20.0).abs() < 1e-6, "{moved}");
    }

    /// The renderer's pose convention (x, y, z, rx, ry, rz) and the FR5 emulator's kinematics
    /// agree: when pepper-sim starts publishing, the view must not jump.
    #[test]
    fn the_arm_emulator_starts_where_the_renderer_assumes() {
        use crate::emulators::{Fr5Emulator, Fr5EmulatorConfig};
        let cfg = pepper_config::Config::default();
        let fr5 = Fr5Emulator::start(Fr5EmulatorConfig {
            initial_pose: cfg.arm.initial_pose,
            ..Fr5EmulatorConfig::default()
        })
        .expect("emulator on free ports");
        let emulated = fr5.pose_handle().base_T_tool_row_major();
        let assumed = crate::Pose::from_xyz_rxryrz_deg(cfg.arm.initial_pose).to_matrix();
        for (a, b) in emulated.iter().zip(&assumed) {
            assert!((a - b).abs() < 1e-3, "emulator {emulated:?} renderer {assumed:?}");
        }
    }

    #[test]
    fn serial_link_replaces_only_symlinks() {
        let dir = std::env::temp_dir().join(format!("pepper-sim-link-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let link = dir.join("sub").join("stm32");
        let a = std::path::Path::new("/dev/null");
        link_serial_device(&link, a).expect("fresh link");
        link_serial_device(&link, std::path::Path::new("/dev/zero")).expect("stale link replaced");
        assert_eq!(
            std::fs::read_link(&link).ok().as_deref(),
            Some(std::path::Path::new("/dev/zero"))
        );
        unlink_serial_device(&link, a); // points elsewhere: kept
        assert!(std::fs::symlink_metadata(&link).is_ok());
        unlink_serial_device(&link, std::path::Path::new("/dev/zero"));
        assert!(std::fs::symlink_metadata(&link).is_err());
        let file = dir.join("plain");
        std::fs::write(&file, b"x").expect("write");
        assert!(link_serial_device(&file, a).is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
