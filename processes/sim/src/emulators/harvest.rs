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
use std::collections::{BTreeMap, BTreeSet};
use std::sync::{Arc, Mutex};

/// One fruit's junction, as the world knows it (ground truth).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Junction {
    pub fruit_id: u64,
    /// Robot base frame, mm.
    pub position_base_mm: [f64; 3],
    /// 0 = none, 1 = light, 2 = moderate, 3 = severe (paper Table 7).
    pub occlusion: u8,
    pub harvested: bool,
}

/// The plants as the harvest physics sees them.
pub trait FieldModel: Send {
    /// Every junction, harvested or not.
    fn junctions(&self) -> Vec<Junction>;
    /// The plant's solids where they are now (a field without geometry has none).
    fn solids(&self) -> Vec<PlantSolid>;
    /// The fruit left the plant (cut): into the basket or lost.
    fn mark_harvested(&mut self, fruit_id: u64);
    /// The fruit (and its junction) moved by this much, base frame mm.
    fn displace(&mut self, fruit_id: u64, delta_base_mm: [f64; 3]);
    /// World time now, s (stamped on events).
    fn now_s(&self) -> f64;
    /// One event of the physics (the simulated world logs it and marks damage).
    fn record(&mut self, event: &PhysicsEvent);
}

/// Which motion of the pick cycle a contact happened in, as the physics can tell it from the
/// jaws: before the close (to P and the advance), the close, after it (retreat and unload),
/// after the release (return home).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum PickStage {
    Approach,
    Close,
    Retreat,
    ReturnHome,
}

impl PickStage {
    pub fn name(self) -> &'static str {
        match self {
            Self::Approach => "approach",
            Self::Close => "close",
            Self::Retreat => "retreat",
            Self::ReturnHome => "return_home",
        }
    }
}

/// Why a cut fruit did not reach the basket.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum DropCause {
    /// The junction sat at the edge of the capture box: cut, but not held.
    PartialGrip,
    /// Released away from the basket.
    ReleasedAway,
}

/// What the physics did, with what hit what. `target_fruit_id` is the pick's fruit.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum PhysicsEvent {
    /// Cut and released above the basket.
    Harvested { fruit_id: u64, world_time_s: f64 },
    /// Cut and lost.
    Dropped {
        fruit_id: u64,
        cause: DropCause,
        world_time_s: f64,
    },
    /// The jaws closed with no junction in the capture box; the nearest junction (within the
    /// approach radius) in the tool frame, when there was one.
    Missed {
        target_fruit_id: Option<u64>,
        junction_in_tool_mm: Option<[f64; 3]>,
        world_time_s: f64,
    },
    Damaged {
        target_fruit_id: Option<u64>,
        part: EffectorPart,
        element: PlantElement,
        plant: u32,
        /// The fruit the struck peduncle or body belongs to.
        struck_fruit_id: Option<u64>,
        penetration_mm: f64,
        stage: PickStage,
        point_base_mm: [f64; 3],
        world_time_s: f64,
    },
    Pushed {
        target_fruit_id: Option<u64>,
        part: EffectorPart,
        pushed_fruit_id: u64,
        penetration_mm: f64,
        /// The push so far in this pick, base frame.
        delta_base_mm: [f64; 3],
        stage: PickStage,
        world_time_s: f64,
    },
    LeafBent {
        target_fruit_id: Option<u64>,
        part: EffectorPart,
        plant: u32,
        penetration_mm: f64,
        stage: PickStage,
        world_time_s: f64,
    },
}

impl PhysicsEvent {
    fn set_target(&mut self, t: Option<u64>) {
        match self {
            Self::Damaged { target_fruit_id, .. }
            | Self::Pushed { target_fruit_id, .. }
            | Self::LeafBent { target_fruit_id, .. }
            | Self::Missed { target_fruit_id, .. } => *target_fruit_id = t,
            _ => {}
        }
    }

    fn deepen(&mut self, pen: f64, push: Option<[f64; 3]>) {
        match self {
            Self::Damaged { penetration_mm, .. } | Self::LeafBent { penetration_mm, .. } => {
                *penetration_mm = penetration_mm.max(pen)
            }
            Self::Pushed {
                penetration_mm,
                delta_base_mm,
                ..
            } => {
                *penetration_mm = penetration_mm.max(pen);
                if let Some(d) = push {
                    for (a, b) in delta_base_mm.iter_mut().zip(d) {
                        *a += b;
                    }
                }
            }
            _ => {}
        }
    }
}

/// A plain list of junctions (and optionally solids), with what it received.
#[derive(Debug, Clone, Default)]
pub struct InMemoryField {
    pub junctions: Vec<Junction>,
    pub solids: Vec<PlantSolid>,
    pub events: Vec<PhysicsEvent>,
}

impl InMemoryField {
    pub fn new(junctions: Vec<Junction>) -> Self {
        Self {
            junctions,
            ..Default::default()
        }
    }

    pub fn damaged(&self) -> Vec<&PhysicsEvent> {
        self.events
            .iter()
            .filter(|e| matches!(e, PhysicsEvent::Damaged { .. }))
            .collect()
    }
}

impl FieldModel for InMemoryField {
    fn junctions(&self) -> Vec<Junction> {
        self.junctions.clone()
    }

    fn solids(&self) -> Vec<PlantSolid> {
        let gone: BTreeSet<u32> = self
            .junctions
            .iter()
            .filter(|j| j.harvested)
            .filter_map(|j| u32::try_from(j.fruit_id).ok())
            .collect();
        self.solids
            .iter()
            .filter(|s| s.fruit_id.is_none_or(|f| !gone.contains(&f)))
            .copied()
            .collect()
    }

    fn mark_harvested(&mut self, fruit_id: u64) {
        if let Some(j) = self.junctions.iter_mut().find(|j| j.fruit_id == fruit_id) {
            j.harvested = true;
        }
    }

    fn displace(&mut self, fruit_id: u64, d: [f64; 3]) {
        if let Some(j) = self.junctions.iter_mut().find(|j| j.fruit_id == fruit_id) {
            for (p, dv) in j.position_base_mm.iter_mut().zip(d) {
                *p += dv;
            }
        }
        for s in self
            .solids
            .iter_mut()
            .filter(|s| s.fruit_id.map(u64::from) == Some(fruit_id))
        {
            for (k, dk) in d.iter().enumerate() {
                s.capsule.a[k] += dk;
                s.capsule.b[k] += dk;
            }
        }
    }

    fn now_s(&self) -> f64 {
        0.0
    }

    fn record(&mut self, event: &PhysicsEvent) {
        self.events.push(event.clone());
    }
}

#[derive(Debug, Clone)]
pub struct HarvestPhysicsConfig {
    pub effector: EffectorGeometry,
    pub strike_tolerance_mm: f64,
    pub fruit_swing_limit_mm: f64,
    /// Peduncle diameter: the jaws stop at this width on a grip.
    pub peduncle_width_mm: f64,
    /// Along the approach axis (tool Z): how far the junction may sit before/behind the jaw
    /// line.
    pub capture_depth_mm: f64,
    pub partial_grip_margin_mm: f64,
    pub sweep_step_mm: f64,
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
            strike_tolerance_mm: c.strike_tolerance_mm,
            fruit_swing_limit_mm: c.fruit_swing_limit_mm,
            peduncle_width_mm: c.peduncle_width_mm,
            capture_depth_mm: c.capture_depth_mm,
            partial_grip_margin_mm: c.partial_grip_margin_mm,
            sweep_step_mm: c.sweep_step_mm,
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
        let half_gap = (open_width_mm - self.cfg.peduncle_width_mm) / 2.0;
        if half_gap <= 0.0 {
            return -1.0;
        }
        (half_gap - t.x.abs())
            .min(self.cfg.effector.jaw_height_mm / 2.0 - t.y.abs())
            .min(self.cfg.capture_depth_mm - t.z.abs())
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
        for pose in contact::sweep_poses(&from, base_T_tool, self.cfg.sweep_step_mm) {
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
                if (so_far + push).norm() > self.cfg.fruit_swing_limit_mm {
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
                if c.penetration_mm <= self.cfg.strike_tolerance_mm {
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
            return Some(self.cfg.peduncle_width_mm);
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
            Some((j, margin)) if margin < self.cfg.partial_grip_margin_mm => {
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
                Some(self.cfg.peduncle_width_mm)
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

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    fn tool_at(p: [f64; 3]) -> Isometry3<f64> {
        // Tool Z along base +Y (the default picking orientation rx = -90).
        let r = UnitQuaternion::from_euler_angles((-90.0f64).to_radians(), 0.0, 0.0);
        Isometry3::from_parts(Translation3::new(p[0], p[1], p[2]), r)
    }

    fn junction(id: u64, p: [f64; 3]) -> Junction {
        Junction {
            fruit_id: id,
            position_base_mm: p,
            occlusion: 0,
            harvested: false,
        }
    }

    fn field() -> Box<InMemoryField> {
        Box::new(InMemoryField::new(vec![
            junction(1, [100.0, 600.0, 400.0]),
            junction(2, [300.0, 600.0, 400.0]),
        ]))
    }

    fn solid(
        element: PlantElement,
        fruit_id: Option<u32>,
        part: usize,
        a: [f64; 3],
        b: [f64; 3],
        r: f64,
    ) -> PlantSolid {
        PlantSolid {
            element,
            plant: 0,
            fruit_id,
            part,
            capsule: Capsule { a, b, radius_mm: r },
        }
    }

    /// A plant around fruit 1: its main stem 60 mm behind the junction, its peduncle above
    /// it, its body below, a leaf off to the side.
    fn plant() -> InMemoryField {
        let mut f = InMemoryField::new(vec![junction(1, [100.0, 600.0, 400.0])]);
        f.solids = vec![
            solid(
                PlantElement::MainStem,
                None,
                1,
                [100.0, 660.0, 0.0],
                [100.0, 660.0, 900.0],
                6.0,
            ),
            solid(
                PlantElement::Peduncle,
                Some(1),
                2,
                [100.0, 600.0, 430.0],
                [100.0, 600.0, 404.0],
                3.0,
            ),
            solid(
                PlantElement::Fruit,
                Some(1),
                3,
                [100.0, 600.0, 370.0],
                [100.0, 600.0, 320.0],
                20.0,
            ),
            solid(
                PlantElement::Leaf,
                None,
                4,
                [40.0, 560.0, 400.0],
                [0.0, 560.0, 400.0],
                10.0,
            ),
        ];
        f
    }

    fn physics(f: InMemoryField) -> HarvestPhysics {
        let mut cfg = HarvestPhysicsConfig::default();
        // No camera housing in the way of these scripted paths.
        cfg.effector.camera_in_tcp_mm = [0.0, -300.0, -300.0];
        HarvestPhysics::new(cfg, Box::new(f))
    }

    fn events(h: &HarvestPhysics) -> Vec<PhysicsEvent> {
        h.recorded().to_vec()
    }

    fn drive(h: &mut HarvestPhysics, path: &[[f64; 3]]) {
        for p in path {
            h.sweep(&tool_at(*p));
        }
    }

    #[test]
    fn enclosing_the_junction_grips_and_the_basket_counts() {
        let mut h = HarvestPhysics::new(HarvestPhysicsConfig::default(), field());
        assert_eq!(h.close(&tool_at([103.0, 604.0, 398.0]), 25.0), Some(6.0));
        assert_eq!(h.held(), Some(1));
        h.release(&tool_at([-200.0, 280.0, 350.0]));
        assert_eq!(h.counts().in_basket, 1);
        assert!(h.field().junctions()[0].harvested);
        assert!(!h.field().junctions()[1].harvested);
        assert!(events(&h)
            .iter()
            .any(|e| matches!(e, PhysicsEvent::Harvested { fruit_id: 1, .. })));
    }

    #[test]
    fn a_miss_grips_nothing_a_partial_grip_drops_and_a_far_release_drops() {
        let mut h = HarvestPhysics::new(HarvestPhysicsConfig::default(), field());
        // 12 mm off across the jaws: outside (25 - 6) / 2 = 9.5 mm.
        assert_eq!(h.close(&tool_at([112.0, 600.0, 400.0]), 25.0), None);
        // 15 mm short along the approach axis.
        assert_eq!(h.close(&tool_at([100.0, 585.0, 400.0]), 25.0), None);
        // Jaws not open wider than the peduncle.
        assert_eq!(h.close(&tool_at([100.0, 600.0, 400.0]), 5.0), None);
        assert_eq!(h.counts().missed_closes, 3);
        let missed = events(&h)
            .iter()
            .filter(|e| {
                matches!(
                    e,
                    PhysicsEvent::Missed {
                        target_fruit_id: Some(1),
                        ..
                    }
                )
            })
            .count();
        assert_eq!(missed, 3);
        // 9 mm across: inside the box by 0.5 mm, within the partial-grip margin: cut, lost.
        assert_eq!(h.close(&tool_at([109.0, 600.0, 400.0]), 25.0), None);
        assert_eq!(h.counts().dropped, 1);
        assert!(h.field().junctions()[0].harvested);
        assert_eq!(h.close(&tool_at([300.0, 600.0, 400.0]), 25.0), Some(6.0));
        h.release(&tool_at([400.0, 400.0, 400.0]));
        assert_eq!(h.counts().dropped, 2);
        assert_eq!(h.counts().in_basket, 0);
        let ev = events(&h);
        let dropped = |id: u64, why: DropCause| {
            ev.iter()
                .any(|e| matches!(e, PhysicsEvent::Dropped { fruit_id, cause, .. } if *fruit_id == id && *cause == why))
        };
        assert!(dropped(1, DropCause::PartialGrip), "{ev:?}");
        assert!(dropped(2, DropCause::ReleasedAway), "{ev:?}");
    }

    #[test]
    fn a_straight_pick_clear_of_the_plant_damages_nothing() {
        let mut h = physics(plant());
        // Approach along +Y at the junction height, advance, close, retreat.
        drive(
            &mut h,
            &[
                [100.0, 400.0, 420.0],
                [100.0, 500.0, 420.0],
                [100.0, 500.0, 400.0],
                [100.0, 600.0, 400.0],
            ],
        );
        assert_eq!(h.close(&tool_at([100.0, 600.0, 400.0]), 25.0), Some(6.0));
        drive(&mut h, &[[100.0, 500.0, 400.0]]);
        h.release(&tool_at([-200.0, 280.0, 350.0]));
        assert_eq!(h.counts().damage_events, 0, "{:?}", events(&h));
        assert_eq!(h.counts().in_basket, 1);
    }

    #[test]
    fn driving_through_the_stem_damages_it_and_says_what_hit_what() {
        // The stem alone (its fruit's own solids would be pushed aside first).
        let mut f = plant();
        f.solids.retain(|s| s.element == PlantElement::MainStem);
        let mut h = physics(f);
        // Aimed 14 mm to the side and on past the junction: a blade runs into the stem 60 mm
        // behind it.
        drive(&mut h, &[[114.0, 500.0, 400.0], [114.0, 680.0, 400.0]]);
        assert_eq!(h.close(&tool_at([100.0, 600.0, 400.0]), 25.0), Some(6.0));
        let ev = events(&h);
        let hit = ev
            .iter()
            .find_map(|e| match e {
                PhysicsEvent::Damaged {
                    target_fruit_id,
                    part,
                    element: PlantElement::MainStem,
                    penetration_mm,
                    stage: PickStage::Approach,
                    ..
                } => Some((*target_fruit_id, *part, *penetration_mm)),
                _ => None,
            })
            .unwrap_or_else(|| panic!("no stem strike in {ev:?}"));
        assert_eq!(hit.0, Some(1), "attributed to the pick's target");
        assert!(hit.2 > 3.0, "beyond the tolerance: {hit:?}");
        // One strike, one event, however many steps it lasted.
        let strikes = ev
            .iter()
            .filter(|e| {
                matches!(
                    e,
                    PhysicsEvent::Damaged {
                        element: PlantElement::MainStem,
                        ..
                    }
                )
            })
            .count();
        assert!(strikes <= 2, "{ev:?}");
    }

    #[test]
    fn a_touched_fruit_is_pushed_and_stays_where_it_went() {
        // A second fruit hanging 24 mm beside the approach line: a blade grazes its shoulder.
        let mut f = plant();
        f.junctions.push(junction(2, [124.0, 560.0, 400.0]));
        f.solids.push(solid(
            PlantElement::Fruit,
            Some(2),
            7,
            [124.0, 560.0, 385.0],
            [124.0, 560.0, 330.0],
            12.0,
        ));
        let mut h = physics(f);
        drive(&mut h, &[[100.0, 450.0, 400.0], [100.0, 600.0, 400.0]]);
        let moved = h.field().junctions()[1].position_base_mm;
        assert!(moved[0] > 124.5, "pushed away from the jaws: {moved:?}");
        assert!(h.counts().pushes >= 1);
        assert_eq!(
            h.counts().damage_events,
            0,
            "a push within the swing is no damage"
        );
        // The junction the physics grips next is where the pushes left it: back out, line up
        // with it and advance straight onto it.
        drive(&mut h, &[[100.0, 450.0, 400.0]]);
        let now = h.field().junctions()[1].position_base_mm;
        assert!(now[0] >= moved[0], "{now:?}");
        drive(&mut h, &[[now[0], 450.0, now[2]]]);
        assert_eq!(h.close(&tool_at(now), 25.0), Some(6.0));
        assert_eq!(h.held(), Some(2));
        let pushed = events(&h)
            .iter()
            .filter(|e| {
                matches!(
                    e,
                    PhysicsEvent::Pushed {
                        pushed_fruit_id: 2,
                        ..
                    }
                )
            })
            .count();
        assert!(pushed >= 1);
    }

    /// Property: on random plants (stem, branches, peduncles, fruit bodies, leaves), random
    /// straight tool motions whose every solid keeps more than a clearance from every plant
    /// capsule all along them leave no event at all: no damage, no push, no bent leaf, and
    /// nothing moved. Only contact makes events.
    #[test]
    fn clear_paths_through_random_plants_make_no_events() {
        let mut x: u64 = 0x9e37_79b9_7f4a_7c15;
        let mut next = || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x >> 11) as f64 / (1u64 << 53) as f64
        };
        let cfg = HarvestPhysicsConfig::default();
        let tool = cfg.effector.solids();
        let clearance_mm = 1.0;
        let (mut tested, mut plants) = (0, 0);
        for _ in 0..60 {
            // A plant: a stem, then per fruit a branch out to its junction, a peduncle, a body
            // and a leaf nearby.
            let sx = next() * 400.0 - 100.0;
            let sy = next() * 300.0 + 600.0;
            let mut f = InMemoryField::default();
            f.solids.push(solid(
                PlantElement::MainStem,
                None,
                0,
                [sx, sy, 0.0],
                [sx, sy, 900.0],
                6.0,
            ));
            for k in 0..3u32 {
                let az = next() * std::f64::consts::TAU;
                let (rho, z) = (35.0 + next() * 75.0, 300.0 + next() * 400.0);
                let j = [sx + rho * az.cos(), sy + rho * az.sin(), z];
                let id = u64::from(k + 1);
                f.junctions.push(junction(id, j));
                let part = 1 + 4 * k as usize;
                let fruit = Some(k + 1);
                f.solids.extend([
                    solid(
                        PlantElement::Branch,
                        None,
                        part,
                        [sx, sy, z + 40.0],
                        [j[0], j[1], j[2] + 30.0],
                        3.0,
                    ),
                    solid(
                        PlantElement::Peduncle,
                        fruit,
                        part + 1,
                        [j[0], j[1], j[2] + 30.0],
                        j,
                        3.0,
                    ),
                    solid(
                        PlantElement::Fruit,
                        fruit,
                        part + 2,
                        [j[0], j[1], j[2] - 25.0],
                        [j[0], j[1], j[2] - 90.0],
                        25.0,
                    ),
                    solid(
                        PlantElement::Leaf,
                        None,
                        part + 3,
                        [j[0], j[1], j[2] + 50.0],
                        [j[0] + 60.0 * az.sin(), j[1] - 60.0 * az.cos(), j[2] + 60.0],
                        8.0,
                    ),
                ]);
            }
            plants += 1;
            for _ in 0..20 {
                let p = |next: &mut dyn FnMut() -> f64| {
                    [
                        next() * 1000.0 - 400.0,
                        next() * 700.0 + 200.0,
                        next() * 700.0 + 100.0,
                    ]
                };
                let (a, b) = (p(&mut next), p(&mut next));
                let (ta, tb) = (tool_at(a), tool_at(b));
                let clear = contact::sweep_poses(&ta, &tb, 1.0).iter().all(|t| {
                    tool.iter().all(|e| {
                        let pa = (t * Point3::from(e.capsule.a)).coords;
                        let pb = (t * Point3::from(e.capsule.b)).coords;
                        f.solids.iter().all(|o| {
                            contact::segment_distance(pa.into(), pb.into(), o.capsule.a, o.capsule.b)
                                > e.capsule.radius_mm + o.capsule.radius_mm + clearance_mm
                        })
                    })
                });
                if !clear {
                    continue;
                }
                tested += 1;
                let before = f.junctions.clone();
                let mut h = HarvestPhysics::new(cfg.clone(), Box::new(f.clone()));
                drive(&mut h, &[a, b]);
                assert!(
                    h.recorded().is_empty() && h.pending_events().next().is_none(),
                    "{a:?} -> {b:?}: {:?} {:?}",
                    h.recorded(),
                    h.pending_events().collect::<Vec<_>>()
                );
                assert_eq!(h.counts(), HarvestCounts::default());
                assert_eq!(h.field().junctions(), before, "nothing moved");
            }
        }
        assert!(tested > 100, "{tested} clear paths on {plants} plants");
    }

    #[test]
    fn leaves_bend_and_a_closing_jaw_on_a_leaf_cuts_it() {
        let mut f = plant();
        // A leaf hanging across the jaws at the junction.
        f.solids.push(solid(
            PlantElement::Leaf,
            None,
            8,
            [100.0, 606.0, 380.0],
            [100.0, 606.0, 395.0],
            3.0,
        ));
        let mut h = physics(f);
        drive(
            &mut h,
            &[
                [20.0, 400.0, 400.0],
                [20.0, 560.0, 400.0],
                [100.0, 560.0, 400.0],
                [100.0, 600.0, 400.0],
            ],
        );
        assert!(h.counts().leaves_bent >= 1);
        assert_eq!(h.close(&tool_at([100.0, 600.0, 400.0]), 25.0), Some(6.0));
        let ev = events(&h);
        assert!(
            ev.iter().any(|e| matches!(
                e,
                PhysicsEvent::Damaged {
                    part: EffectorPart::Jaws,
                    element: PlantElement::Leaf,
                    stage: PickStage::Close,
                    ..
                }
            )),
            "{ev:?}"
        );
        assert!(ev.iter().any(|e| matches!(
            e,
            PhysicsEvent::LeafBent {
                stage: PickStage::Approach,
                ..
            }
        )));
    }
}
