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

    /// A push is a state of the world, not a note: the harvest physics' tool, swept sideways
    /// into an unoccluded fruit's flank, moves it in the live world by exactly the pushes it
    /// reports, and the renderer draws the fruit where it went (its pixels move as its
    /// projected junction does).
    #[test]
    fn a_pushed_fruit_is_drawn_where_it_went() {
        use crate::contact::PlantElement;
        use crate::emulators::harvest::{HarvestPhysics, HarvestPhysicsConfig};
        use crate::render::{Renderer, Window};
        use nalgebra::{Isometry3, Translation3, UnitQuaternion};
        let mut cfg = pepper_config::Config::default();
        cfg.camera.width = 640;
        cfg.camera.height = 360;
        cfg.sim.seed = 7;
        let world = World::from_config(&cfg).expect("world");
        let cam = world.spec.design_base_T_camera();
        let camera_T_base = cam.inverse();
        let mut r = Renderer::new(world.spec.camera);
        let full = Window::full(r.width(), r.height());
        // The fruit's own pixels (body, calyx, peduncle) and their centroid.
        let centroid = |r: &Renderer, own: &[u16]| -> (usize, [f64; 2]) {
            let (mut n, mut su, mut sv) = (0usize, 0.0, 0.0);
            for (i, id) in r.ids.iter().enumerate() {
                if own.contains(id) {
                    n += 1;
                    su += (i % r.width()) as f64;
                    sv += (i / r.width()) as f64;
                }
            }
            (n, [su / n.max(1) as f64, sv / n.max(1) as f64])
        };
        r.render_ids(&world, &cam, 0.0, full);
        // The most visible unoccluded fruit.
        let (fi, own, before) = (0..world.fruits.len())
            .filter(|i| world.fruits[*i].design_level.index() == 0)
            .map(|i| {
                let own: Vec<u16> = crate::truth::self_ids(&world, i)
                    .into_iter()
                    .filter(|id| {
                        world.fruits[i]
                            .twig_part
                            .is_none_or(|t| world.scene.parts[t].pixel_id != *id)
                    })
                    .collect();
                let c = centroid(&r, &own);
                (i, own, c)
            })
            .max_by_key(|(_, _, (n, _))| *n)
            .expect("an unoccluded fruit on this field");
        assert!(before.0 > 200, "visible: {before:?}");
        let id = world.fruits[fi].id;
        let junction0 = world.fruits[fi].junction_mm;
        let camera = world.spec.camera;
        let project = |p: [f64; 3]| camera.project(camera_T_base.apply(p)).expect("in front");
        let live = LiveWorld::new(world, 0, || 0).expect("live");
        let field = live.field();
        let body = field
            .solids()
            .into_iter()
            .filter(|s| s.element == PlantElement::Fruit && s.fruit_id == Some(id))
            .max_by(|a, b| a.capsule.radius_mm.total_cmp(&b.capsule.radius_mm))
            .expect("the fruit's body solid");
        let m: Vec<f64> = (0..3)
            .map(|k| (body.capsule.a[k] + body.capsule.b[k]) / 2.0)
            .collect();
        let rad = body.capsule.radius_mm;
        let hcfg = HarvestPhysicsConfig::default();
        let g = hcfg.effector;
        let mut h = HarvestPhysics::new(hcfg, Box::new(field));
        // Tool Z along base +Y (the picking orientation), the blade tips level with the body's
        // middle, half a radius in front of its axis; the tool slides along +X so the +X blade
        // runs into the body's flank and 15 mm on.
        let rot = UnitQuaternion::from_euler_angles((-90.0f64).to_radians(), 0.0, 0.0);
        let tip = g.jaw_length_mm / 2.0;
        let blade_out = g.open_width_mm / 2.0 + g.jaw_thickness_mm;
        let y = m[1] - 0.5 * rad - tip;
        let flank = m[0] - (0.75f64).sqrt() * rad;
        for x in [flank - blade_out - 80.0, flank - blade_out + 15.0] {
            h.sweep(&Isometry3::from_parts(Translation3::new(x, y, m[2]), rot));
        }
        let pushes: Vec<[f64; 3]> = h
            .recorded()
            .iter()
            .chain(h.pending_events())
            .filter_map(|e| match e {
                PhysicsEvent::Pushed {
                    pushed_fruit_id,
                    delta_base_mm,
                    ..
                } if *pushed_fruit_id == u64::from(id) => Some(*delta_base_mm),
                _ => None,
            })
            .collect();
        assert!(
            !pushes.is_empty(),
            "the blade pushed fruit {id}: {:?}",
            h.recorded()
        );
        let total: Vec<f64> = (0..3).map(|k| pushes.iter().map(|d| d[k]).sum()).collect();
        let w = live.lock();
        let moved = w.fruits[fi].displaced_mm;
        for k in 0..3 {
            assert!(
                (moved[k] - total[k]).abs() < 1e-6,
                "world {moved:?} events {total:?}"
            );
        }
        assert!(moved[0] > 5.0, "pushed along the blade's travel: {moved:?}");
        assert!(!w.fruits[fi].harvested && h.counts().pushes >= 1);
        r.render_ids(&w, &cam, 0.0, full);
        let after = centroid(&r, &own);
        let (p0, p1) = (project(junction0), project(crate::math::add(junction0, moved)));
        let expect = [p1[0] - p0[0], p1[1] - p0[1]];
        let seen = [after.1[0] - before.1[0], after.1[1] - before.1[1]];
        let norm = (expect[0] * expect[0] + expect[1] * expect[1]).sqrt();
        assert!(norm > 3.0, "a visible push: {expect:?} px");
        // The drawn fruit moved with its junction (within a pixel or two of edge effects).
        let along = (seen[0] * expect[0] + seen[1] * expect[1]) / norm;
        let off = ((seen[0] - expect[0]).powi(2) + (seen[1] - expect[1]).powi(2)).sqrt();
        assert!(
            along > 0.6 * norm && off < 0.4 * norm + 1.5,
            "drawn {seen:?} px, expected {expect:?} px"
        );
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
