//! Harvest physics: what a pick does to the plant, from contact geometry alone.
//!
//! The end-effector and the wrist link are capsules in the TCP frame
//! ([`crate::contact::EffectorGeometry`]); the plant is capsules along the skeletons of the
//! parts the renderer draws. [`HarvestPhysics::sweep`] follows the true tool pose the FR5
//! emulator executes (every motion: approach to P, advance, retreat, unload, return home) in
//! steps of `sweep_step_mm`; at each step:
//! - a stem, branch or peduncle pressed deeper than `strike_tolerance_mm` by a rigid part is
//!   damaged;
//! - a fruit body touched is pushed out of the part (it stays moved, the renders show it); a
//!   push beyond `fruit_swing_limit_mm` tears its peduncle (damage);
//! - a leaf touched bends out of the way (an event, not damage).
//!
//! A close grips when the true junction lies inside the jaws' capture box (across: the gap
//! less the peduncle, vertically: the blade height, along the approach: `capture_depth_mm`);
//! within `partial_grip_margin_mm` of its edge the fruit is cut but slips (a drop); anything
//! else caught between the blades is damaged. A fruit released above the basket is harvested.
//! No rate, and nothing that depends on the occlusion level, is in here: the level only
//! changes what geometry stands in the way.
//!
//! Events are attributed to the pick's target (the fruit the close gripped, or the junction
//! nearest the jaws when it missed) and handed to the [`FieldModel`] once known.

use super::stm32::JawHook;
use crate::contact::{
    self, Capsule, EffectorGeometry, EffectorPart, EffectorSolid, PlantElement, PlantSolid,
};
use nalgebra::{Isometry3, Point3, Vector3};
use pepper_config::ContactConfig;
use std::collections::{BTreeMap, BTreeSet};
use std::sync::{Arc, Mutex};
mod field;
#[cfg(test)]
mod tests;

pub use field::{DropCause, FieldModel, InMemoryField, Junction, PhysicsEvent, PickStage};

/// The physics' settings: the sim's contact model as configured (`sim.contact`), the
/// effector's solids it implies, and where the basket and the initial pose are.
#[derive(Debug, Clone)]
pub struct HarvestPhysicsConfig {
    pub contact: ContactConfig,
    /// The solids of `contact` with the configured tool, jaw opening and true camera mount.
    pub effector: EffectorGeometry,
    /// A missed close names the junction this near the jaws as the pick's target.
    pub approach_radius_mm: f64,
    pub basket_center_mm: [f64; 3],
    /// A fruit released within this horizontal radius of the basket centre, above it,
    /// lands in the basket.
    pub basket_radius_mm: f64,
    /// The initial pose's position (TCP): arriving there ends a pick.
    pub home_tcp_mm: [f64; 3],
}

impl HarvestPhysicsConfig {
    pub fn from_config(cfg: &pepper_config::Config) -> Self {
        let c = &cfg.sim.contact;
        let t = &cfg.sim.tool_T_camera_true;
        let tool_len = cfg.arm.tcp_in_flange_mm.iter().map(|x| x * x).sum::<f64>().sqrt();
        let p = cfg.arm.initial_pose;
        Self {
            effector: EffectorGeometry {
                open_width_mm: cfg.effector.open_width_mm,
                jaw_length_mm: c.jaw_length_mm,
                finger_length_mm: c.finger_length_mm,
                jaw_height_mm: c.jaw_height_mm,
                jaw_thickness_mm: c.jaw_thickness_mm,
                body_width_mm: c.body_width_mm,
                flange_to_tcp_mm: tool_len,
                camera_size_mm: c.camera_housing_mm,
                camera_in_tcp_mm: [t[3], t[7], t[11]],
                wrist_diameter_mm: c.wrist_diameter_mm,
                wrist_length_mm: c.wrist_length_mm,
            },
            contact: c.clone(),
            approach_radius_mm: 60.0,
            basket_center_mm: cfg.arm.basket_center_mm,
            basket_radius_mm: 150.0,
            home_tcp_mm: [p[0], p[1], p[2]],
        }
    }
}

impl Default for HarvestPhysicsConfig {
    fn default() -> Self {
        Self::from_config(&pepper_config::Config::default())
    }
}

/// What one close did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CloseEvent {
    /// The pick's target: the gripped junction, or the nearest one when nothing was gripped.
    pub approached: Option<u64>,
    pub damaged: bool,
    /// Gripped (and cut): the fruit now hangs in the jaws.
    pub gripped: Option<u64>,
    /// Cut but slipped out of a partial grip.
    pub slipped: Option<u64>,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct HarvestCounts {
    pub in_basket: u64,
    /// Cut and lost (partial grip, or released away from the basket).
    pub dropped: u64,
    pub grips: u64,
    pub missed_closes: u64,
    pub pushes: u64,
    pub damage_events: u64,
    pub leaves_bent: u64,
}

/// A contact event waiting for its pick's target, keyed so one strike is one event.
struct Pending {
    key: (EffectorPart, usize, u8),
    event: PhysicsEvent,
    targeted: bool,
}

/// The harvest physics over a field and a source of the true tool pose.
pub struct HarvestPhysics {
    cfg: HarvestPhysicsConfig,
    tool: Vec<EffectorSolid>,
    field: Box<dyn FieldModel>,
    held: Option<u64>,
    counts: HarvestCounts,
    events: Vec<CloseEvent>,
    last_pose: Option<Isometry3<f64>>,
    stage: PickStage,
    target: Option<u64>,
    pending: Vec<Pending>,
    /// This pick's push per fruit so far, and the fruit whose peduncle tore.
    swing: BTreeMap<u64, Vector3<f64>>,
    torn: BTreeSet<u64>,
    recorded: Vec<PhysicsEvent>,
}

impl HarvestPhysics {
    pub fn new(cfg: HarvestPhysicsConfig, field: Box<dyn FieldModel>) -> Self {
        Self {
            tool: cfg.effector.solids(),
            cfg,
            field,
            held: None,
            counts: HarvestCounts::default(),
            events: Vec::new(),
            last_pose: None,
            stage: PickStage::Approach,
            target: None,
            pending: Vec::new(),
            swing: BTreeMap::new(),
            torn: BTreeSet::new(),
            recorded: Vec::new(),
        }
    }

    pub fn field(&self) -> &dyn FieldModel {
        self.field.as_ref()
    }

    pub fn counts(&self) -> HarvestCounts {
        self.counts
    }

    pub fn events(&self) -> &[CloseEvent] {
        &self.events
    }

    pub fn held(&self) -> Option<u64> {
        self.held
    }

    pub fn stage(&self) -> PickStage {
        self.stage
    }

    fn in_tool(base_T_tool: &Isometry3<f64>, p: &[f64; 3]) -> Vector3<f64> {
        (base_T_tool.inverse() * Point3::new(p[0], p[1], p[2])).coords
    }

    /// How far inside the capture box a junction is (negative: outside), mm.
    fn capture_margin(&self, base_T_tool: &Isometry3<f64>, p: &[f64; 3], open_width_mm: f64) -> f64 {
        let t = Self::in_tool(base_T_tool, p);
        let half_gap = (open_width_mm - self.cfg.contact.peduncle_width_mm) / 2.0;
        if half_gap <= 0.0 {
            return -1.0;
        }
        (half_gap - t.x.abs())
            .min(self.cfg.effector.jaw_height_mm / 2.0 - t.y.abs())
            .min(self.cfg.contact.capture_depth_mm - t.z.abs())
    }

    /// Queues (or deepens) a contact event of this pick.
    fn note(
        &mut self,
        key: (EffectorPart, usize, u8),
        pen: f64,
        push: Option<[f64; 3]>,
        make: impl FnOnce(f64) -> PhysicsEvent,
    ) {
        if let Some(p) = self.pending.iter_mut().find(|p| p.key == key) {
            p.event.deepen(pen, push);
            return;
        }
        let mut event = make(self.field.now_s());
        let targeted = self.stage != PickStage::Approach;
        if targeted {
            event.set_target(self.target);
        }
        match &event {
            PhysicsEvent::Damaged { .. } => self.counts.damage_events += 1,
            PhysicsEvent::Pushed { .. } => self.counts.pushes += 1,
            PhysicsEvent::LeafBent { .. } => self.counts.leaves_bent += 1,
            _ => {}
        }
        self.pending.push(Pending { key, event, targeted });
    }

    fn flush(&mut self) {
        for p in std::mem::take(&mut self.pending) {
            let mut e = p.event;
            if !p.targeted {
                e.set_target(self.target);
            }
            self.record(&e);
        }
    }

    /// The tool moved to `base_T_tool` (the true TCP pose): sweeps the solids along the path
    /// from the last pose and applies every contact.
    pub fn sweep(&mut self, base_T_tool: &Isometry3<f64>) {
        let Some(from) = self.last_pose.replace(*base_T_tool) else {
            return;
        };
        let moved = (base_T_tool.translation.vector - from.translation.vector).norm();
        let turned = (base_T_tool.rotation * from.rotation.inverse()).angle();
        if moved < 1e-6 && turned < 1e-9 {
            return;
        }
        let mut solids = self.field.solids();
        for pose in contact::sweep_poses(&from, base_T_tool, self.cfg.contact.sweep_step_mm) {
            for c in contact::contacts(&self.tool, &pose, &solids) {
                let s = solids[c.solid];
                self.apply_contact(&c, &s, &mut solids);
            }
        }
        let home = Vector3::from(self.cfg.home_tcp_mm);
        if self.stage != PickStage::Approach && (base_T_tool.translation.vector - home).norm() < 5.0 {
            // Back at the initial pose: the pick is over.
            self.flush();
            self.stage = PickStage::Approach;
            self.target = None;
            self.swing.clear();
        }
    }

    fn apply_contact(&mut self, c: &contact::Contact, s: &PlantSolid, solids: &mut [PlantSolid]) {
        let stage = self.stage;
        let fruit = s.fruit_id.map(u64::from);
        if fruit.is_some() && fruit == self.held {
            // The fruit in the jaws moves with them.
            return;
        }
        match s.element {
            PlantElement::Leaf => self.note((c.part, s.part, 0), c.penetration_mm, None, |t| {
                PhysicsEvent::LeafBent {
                    target_fruit_id: None,
                    part: c.part,
                    plant: s.plant,
                    penetration_mm: c.penetration_mm,
                    stage,
                    world_time_s: t,
                }
            }),
            PlantElement::Fruit => {
                let Some(id) = fruit else { return };
                if self.torn.contains(&id) {
                    return;
                }
                let push = Vector3::from(c.normal) * c.penetration_mm;
                let so_far = self.swing.get(&id).copied().unwrap_or_else(Vector3::zeros);
                if (so_far + push).norm() > self.cfg.contact.fruit_swing_limit_mm {
                    // Pushed past what its peduncle allows: torn.
                    self.torn.insert(id);
                    self.note((c.part, s.part, 1), c.penetration_mm, None, |t| {
                        PhysicsEvent::Damaged {
                            target_fruit_id: None,
                            part: c.part,
                            element: PlantElement::Peduncle,
                            plant: s.plant,
                            struck_fruit_id: Some(id),
                            penetration_mm: c.penetration_mm,
                            stage,
                            point_base_mm: c.point_mm,
                            world_time_s: t,
                        }
                    });
                    return;
                }
                self.swing.insert(id, so_far + push);
                let d = [push.x, push.y, push.z];
                self.field.displace(id, d);
                for o in solids.iter_mut().filter(|o| o.fruit_id == s.fruit_id) {
                    for (k, dk) in d.iter().enumerate() {
                        o.capsule.a[k] += dk;
                        o.capsule.b[k] += dk;
                    }
                }
                self.note((c.part, s.part, 2), c.penetration_mm, Some(d), |t| {
                    PhysicsEvent::Pushed {
                        target_fruit_id: None,
                        part: c.part,
                        pushed_fruit_id: id,
                        penetration_mm: c.penetration_mm,
                        delta_base_mm: d,
                        stage,
                        world_time_s: t,
                    }
                });
            }
            PlantElement::MainStem | PlantElement::Branch | PlantElement::Peduncle => {
                if c.penetration_mm <= self.cfg.contact.strike_tolerance_mm {
                    return;
                }
                self.note((c.part, s.part, 1), c.penetration_mm, None, |t| {
                    PhysicsEvent::Damaged {
                        target_fruit_id: None,
                        part: c.part,
                        element: s.element,
                        plant: s.plant,
                        struck_fruit_id: fruit,
                        penetration_mm: c.penetration_mm,
                        stage,
                        point_base_mm: c.point_mm,
                        world_time_s: t,
                    }
                });
            }
        }
    }

    /// The jaws close at `base_T_tool` from `open_width_mm`. Returns the width at which they
    /// stop on a peduncle, or `None` when they close on nothing.
    pub fn close(&mut self, base_T_tool: &Isometry3<f64>, open_width_mm: f64) -> Option<f64> {
        if self.held.is_some() {
            // Already holding a fruit: the jaws stop on its peduncle again.
            return Some(self.cfg.contact.peduncle_width_mm);
        }
        self.sweep(base_T_tool);
        let live: Vec<Junction> = self
            .field
            .junctions()
            .into_iter()
            .filter(|j| !j.harvested)
            .collect();
        let dist = |j: &Junction| Self::in_tool(base_T_tool, &j.position_base_mm).norm();
        let inside = live
            .iter()
            .map(|j| {
                (
                    j,
                    self.capture_margin(base_T_tool, &j.position_base_mm, open_width_mm),
                )
            })
            .filter(|(_, m)| *m >= 0.0)
            .min_by(|a, b| dist(a.0).total_cmp(&dist(b.0)));
        let nearest = live
            .iter()
            .map(|j| (j, dist(j)))
            .filter(|(_, d)| *d <= self.cfg.approach_radius_mm)
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(j, _)| *j);
        let target = inside.map(|(j, _)| *j).or(nearest);
        self.target = target.map(|j| j.fruit_id);
        self.stage = PickStage::Close;
        let damage_before = self.counts.damage_events;
        self.jaws_close_on(base_T_tool, open_width_mm, inside.map(|(j, _)| j.fruit_id));
        let mut ev = CloseEvent {
            approached: self.target,
            damaged: false,
            gripped: None,
            slipped: None,
        };
        let out = match inside {
            Some((j, margin)) if margin < self.cfg.contact.partial_grip_margin_mm => {
                // Cut at a blade's edge: the fruit falls.
                self.field.mark_harvested(j.fruit_id);
                let now = self.field.now_s();
                self.record(&PhysicsEvent::Dropped {
                    fruit_id: j.fruit_id,
                    cause: DropCause::PartialGrip,
                    world_time_s: now,
                });
                self.counts.dropped += 1;
                ev.slipped = Some(j.fruit_id);
                None
            }
            Some((j, _)) => {
                self.held = Some(j.fruit_id);
                ev.gripped = Some(j.fruit_id);
                self.counts.grips += 1;
                Some(self.cfg.contact.peduncle_width_mm)
            }
            None => {
                self.counts.missed_closes += 1;
                let now = self.field.now_s();
                self.record(&PhysicsEvent::Missed {
                    target_fruit_id: self.target,
                    junction_in_tool_mm: nearest.map(|j| {
                        let t = Self::in_tool(base_T_tool, &j.position_base_mm);
                        [t.x, t.y, t.z]
                    }),
                    world_time_s: now,
                });
                None
            }
        };
        ev.damaged = self.counts.damage_events > damage_before || self.pending_damage();
        self.flush();
        self.stage = PickStage::Retreat;
        self.events.push(ev);
        out
    }

    fn record(&mut self, e: &PhysicsEvent) {
        self.field.record(e);
        self.recorded.push(e.clone());
    }

    /// Every event handed to the field so far.
    pub fn recorded(&self) -> &[PhysicsEvent] {
        &self.recorded
    }

    /// Contact events of the pick in progress that wait for its target (handed to the field
    /// at the close or back home).
    pub fn pending_events(&self) -> impl Iterator<Item = &PhysicsEvent> {
        self.pending.iter().map(|p| &p.event)
    }

    fn pending_damage(&self) -> bool {
        self.pending
            .iter()
            .any(|p| matches!(p.event, PhysicsEvent::Damaged { .. }))
    }

    /// Whatever lies between the blades as they close, other than the gripped fruit's own
    /// peduncle and body, is cut or crushed.
    fn jaws_close_on(&mut self, base_T_tool: &Isometry3<f64>, open_width_mm: f64, gripped: Option<u64>) {
        let g = &self.cfg.effector;
        let r = (g.jaw_height_mm / 2.0).min(g.jaw_length_mm / 4.0);
        let w = open_width_mm / 2.0;
        let gap: Vec<EffectorSolid> = [-g.jaw_length_mm / 4.0, g.jaw_length_mm / 4.0]
            .iter()
            .map(|z| EffectorSolid {
                part: EffectorPart::Jaws,
                capsule: Capsule {
                    a: [-w + r.min(w), 0.0, *z],
                    b: [w - r.min(w), 0.0, *z],
                    radius_mm: r,
                },
            })
            .collect();
        let solids = self.field.solids();
        for c in contact::contacts(&gap, base_T_tool, &solids) {
            let s = solids[c.solid];
            let own = gripped.is_some() && s.fruit_id.map(u64::from) == gripped;
            if own && matches!(s.element, PlantElement::Peduncle | PlantElement::Fruit) {
                continue;
            }
            let fruit = s.fruit_id.map(u64::from);
            self.note((EffectorPart::Jaws, s.part, 3), c.penetration_mm, None, |t| {
                PhysicsEvent::Damaged {
                    target_fruit_id: None,
                    part: EffectorPart::Jaws,
                    element: s.element,
                    plant: s.plant,
                    struck_fruit_id: fruit,
                    penetration_mm: c.penetration_mm,
                    stage: PickStage::Close,
                    point_base_mm: c.point_mm,
                    world_time_s: t,
                }
            });
        }
    }

    /// The jaws open at `base_T_tool`: a held fruit falls; into the basket when above it.
    pub fn release(&mut self, base_T_tool: &Isometry3<f64>) {
        self.sweep(base_T_tool);
        let Some(id) = self.held.take() else { return };
        let p = base_T_tool.translation.vector;
        let c = self.cfg.basket_center_mm;
        let horizontal = ((p.x - c[0]).powi(2) + (p.y - c[1]).powi(2)).sqrt();
        // Cut either way: it is off the plant.
        self.field.mark_harvested(id);
        let now = self.field.now_s();
        if horizontal <= self.cfg.basket_radius_mm && p.z >= c[2] {
            self.record(&PhysicsEvent::Harvested {
                fruit_id: id,
                world_time_s: now,
            });
            self.counts.in_basket += 1;
        } else {
            self.record(&PhysicsEvent::Dropped {
                fruit_id: id,
                cause: DropCause::ReleasedAway,
                world_time_s: now,
            });
            self.counts.dropped += 1;
        }
        self.stage = PickStage::ReturnHome;
    }
}

/// Joins the physics to the STM32 emulator (jaw events) and a true-pose source (the FR5
/// emulator's [`super::fr5::Fr5PoseHandle`]).
pub struct HarvestJaws {
    pub physics: Arc<Mutex<HarvestPhysics>>,
    pose: Box<dyn Fn() -> Isometry3<f64> + Send + Sync>,
}

impl HarvestJaws {
    pub fn new(
        physics: Arc<Mutex<HarvestPhysics>>,
        pose: impl Fn() -> Isometry3<f64> + Send + Sync + 'static,
    ) -> Self {
        Self {
            physics,
            pose: Box::new(pose),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, HarvestPhysics> {
        self.physics.lock().unwrap_or_else(|p| p.into_inner())
    }
}

impl JawHook for HarvestJaws {
    fn on_close(&self, open_width_mm: f64) -> Option<f64> {
        let t = (self.pose)();
        self.lock().close(&t, open_width_mm)
    }

    fn on_release(&self) {
        let t = (self.pose)();
        self.lock().release(&t);
    }
}
