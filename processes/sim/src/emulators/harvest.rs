//! Harvest physics: what happens to the plant when the jaws close and open.
//!
//! The rule: a close succeeds when the jaws enclose the true junction (calyx-peduncle
//! point) within tolerances in the tool frame (the jaws close along tool X, tool Z is the
//! approach axis). The approach can hit leaves or neighbouring stems, more often at higher
//! occlusion: that damages the plant or pushes the fruit away (paper Figures 18-19). A
//! fruit released above the basket is harvested and counted.
//!
//! The world is behind [`FieldModel`]: [`InMemoryField`] serves tests; the simulated world
//! implements the same trait.

use super::stm32::JawHook;
use nalgebra::{Isometry3, Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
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
    /// The fruit left the plant and lies in the basket.
    fn mark_harvested(&mut self, fruit_id: u64);
    /// The fruit (and its junction) moved by this much, base frame mm.
    fn displace(&mut self, fruit_id: u64, delta_base_mm: [f64; 3]);
    /// The plant near this fruit was damaged (a cut leaf or stem).
    fn damage(&mut self, fruit_id: u64);
}

/// A plain list of junctions, with the damage it received.
#[derive(Debug, Clone, Default)]
pub struct InMemoryField {
    pub junctions: Vec<Junction>,
    pub damaged: Vec<u64>,
}

impl InMemoryField {
    pub fn new(junctions: Vec<Junction>) -> Self {
        Self {
            junctions,
            damaged: Vec::new(),
        }
    }
}

impl FieldModel for InMemoryField {
    fn junctions(&self) -> Vec<Junction> {
        self.junctions.clone()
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
    }

    fn damage(&mut self, fruit_id: u64) {
        self.damaged.push(fruit_id);
    }
}

#[derive(Debug, Clone)]
pub struct HarvestPhysicsConfig {
    /// Peduncle diameter: the jaws stop at this width on a grip.
    pub peduncle_width_mm: f64,
    /// Half-height of the jaw blades (tool Y): the junction must lie within it.
    pub jaw_half_height_mm: f64,
    /// Along the approach axis (tool Z): how far the junction may sit before/behind the
    /// jaw line.
    pub jaw_depth_tol_mm: f64,
    /// Probability per approach that the head pushes the target away, by occlusion level.
    pub push_probability: [f64; 4],
    /// How far a push moves the fruit, mm (uniform in this range, across the approach axis).
    pub push_distance_mm: (f64, f64),
    /// Probability per approach of plant damage, by occlusion level (paper Table 7 damage
    /// rates: 11.11, 34.48, 51.49, 75.00 %).
    pub damage_probability: [f64; 4],
    /// Junctions this close to the jaws count as being approached.
    pub approach_radius_mm: f64,
    pub basket_center_mm: [f64; 3],
    /// A fruit released within this horizontal radius of the basket centre, above it,
    /// lands in the basket.
    pub basket_radius_mm: f64,
    pub seed: u64,
}

impl Default for HarvestPhysicsConfig {
    fn default() -> Self {
        Self {
            peduncle_width_mm: 6.0,
            jaw_half_height_mm: 8.0,
            jaw_depth_tol_mm: 10.0,
            push_probability: [0.03, 0.08, 0.25, 0.40],
            push_distance_mm: (15.0, 35.0),
            damage_probability: [0.1111, 0.3448, 0.5149, 0.75],
            approach_radius_mm: 60.0,
            basket_center_mm: [-100.0, 280.0, 200.0],
            basket_radius_mm: 150.0,
            seed: 1,
        }
    }
}

/// What one close did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CloseEvent {
    /// The junction the jaws approached, if any was near.
    pub approached: Option<u64>,
    pub pushed: bool,
    pub damaged: bool,
    /// Gripped (and cut): the fruit now hangs in the jaws.
    pub gripped: Option<u64>,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct HarvestCounts {
    pub in_basket: u64,
    /// Released away from the basket.
    pub dropped: u64,
    pub grips: u64,
    pub missed_closes: u64,
    pub pushes: u64,
    pub damage_events: u64,
}

/// The harvest physics over a field and a source of the true tool pose.
pub struct HarvestPhysics {
    cfg: HarvestPhysicsConfig,
    field: Box<dyn FieldModel>,
    rng: ChaCha8Rng,
    held: Option<u64>,
    counts: HarvestCounts,
    events: Vec<CloseEvent>,
}

impl HarvestPhysics {
    pub fn new(cfg: HarvestPhysicsConfig, field: Box<dyn FieldModel>) -> Self {
        Self {
            rng: ChaCha8Rng::seed_from_u64(cfg.seed),
            cfg,
            field,
            held: None,
            counts: HarvestCounts::default(),
            events: Vec::new(),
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

    fn in_tool(base_T_tool: &Isometry3<f64>, p: &[f64; 3]) -> Vector3<f64> {
        (base_T_tool.inverse() * Point3::new(p[0], p[1], p[2])).coords
    }

    fn encloses(&self, base_T_tool: &Isometry3<f64>, p: &[f64; 3], open_width_mm: f64) -> bool {
        let t = Self::in_tool(base_T_tool, p);
        let half_gap = (open_width_mm - self.cfg.peduncle_width_mm) / 2.0;
        half_gap > 0.0
            && t.x.abs() <= half_gap
            && t.y.abs() <= self.cfg.jaw_half_height_mm
            && t.z.abs() <= self.cfg.jaw_depth_tol_mm
    }

    /// The jaws close at `base_T_tool` from `open_width_mm`. Returns the width at which they
    /// stop on a peduncle, or `None` when they close on nothing.
    pub fn close(&mut self, base_T_tool: &Isometry3<f64>, open_width_mm: f64) -> Option<f64> {
        if self.held.is_some() {
            // Already holding a fruit: the jaws stop on its peduncle again.
            return Some(self.cfg.peduncle_width_mm);
        }
        let mut ev = CloseEvent {
            approached: None,
            pushed: false,
            damaged: false,
            gripped: None,
        };
        let live: Vec<Junction> = self
            .field
            .junctions()
            .into_iter()
            .filter(|j| !j.harvested)
            .collect();
        let nearest = live
            .iter()
            .map(|j| (j, Self::in_tool(base_T_tool, &j.position_base_mm).norm()))
            .filter(|(_, d)| *d <= self.cfg.approach_radius_mm)
            .min_by(|a, b| a.1.total_cmp(&b.1));
        if let Some((j, _)) = nearest {
            ev.approached = Some(j.fruit_id);
            let level = usize::from(j.occlusion.min(3));
            if self.rng.random::<f64>() < self.cfg.damage_probability[level] {
                self.field.damage(j.fruit_id);
                ev.damaged = true;
                self.counts.damage_events += 1;
            }
            if self.rng.random::<f64>() < self.cfg.push_probability[level] {
                // Pushed across the approach axis, in a random direction.
                let ang = self.rng.random::<f64>() * std::f64::consts::TAU;
                let (lo, hi) = self.cfg.push_distance_mm;
                let dist = lo + self.rng.random::<f64>() * (hi - lo).max(0.0);
                let d_tool = Vector3::new(ang.cos() * dist, ang.sin() * dist, 0.0);
                let d = base_T_tool.rotation * d_tool;
                self.field.displace(j.fruit_id, [d.x, d.y, d.z]);
                ev.pushed = true;
                self.counts.pushes += 1;
            }
        }
        // Enclosure is judged on the junctions where they are now (after any push).
        let gripped = self
            .field
            .junctions()
            .into_iter()
            .filter(|j| !j.harvested)
            .filter(|j| self.encloses(base_T_tool, &j.position_base_mm, open_width_mm))
            .min_by(|a, b| {
                let da = Self::in_tool(base_T_tool, &a.position_base_mm).norm();
                let db = Self::in_tool(base_T_tool, &b.position_base_mm).norm();
                da.total_cmp(&db)
            });
        let out = match gripped {
            Some(j) => {
                self.held = Some(j.fruit_id);
                ev.gripped = Some(j.fruit_id);
                self.counts.grips += 1;
                Some(self.cfg.peduncle_width_mm)
            }
            None => {
                self.counts.missed_closes += 1;
                None
            }
        };
        self.events.push(ev);
        out
    }

    /// The jaws open at `base_T_tool`: a held fruit falls; into the basket when above it.
    pub fn release(&mut self, base_T_tool: &Isometry3<f64>) {
        let Some(id) = self.held.take() else { return };
        let p = base_T_tool.translation.vector;
        let c = self.cfg.basket_center_mm;
        let horizontal = ((p.x - c[0]).powi(2) + (p.y - c[1]).powi(2)).sqrt();
        if horizontal <= self.cfg.basket_radius_mm && p.z >= c[2] {
            self.field.mark_harvested(id);
            self.counts.in_basket += 1;
        } else {
            // Cut but lost: it is off the plant either way.
            self.field.mark_harvested(id);
            self.counts.dropped += 1;
        }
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

    fn field(occlusion: u8) -> Box<InMemoryField> {
        Box::new(InMemoryField::new(vec![
            Junction {
                fruit_id: 1,
                position_base_mm: [100.0, 600.0, 400.0],
                occlusion,
                harvested: false,
            },
            Junction {
                fruit_id: 2,
                position_base_mm: [300.0, 600.0, 400.0],
                occlusion,
                harvested: false,
            },
        ]))
    }

    fn no_luck() -> HarvestPhysicsConfig {
        HarvestPhysicsConfig {
            push_probability: [0.0; 4],
            damage_probability: [0.0; 4],
            ..Default::default()
        }
    }

    #[test]
    fn enclosing_the_junction_grips_and_the_basket_counts() {
        let mut h = HarvestPhysics::new(no_luck(), field(0));
        assert_eq!(h.close(&tool_at([103.0, 604.0, 398.0]), 25.0), Some(6.0));
        assert_eq!(h.held(), Some(1));
        h.release(&tool_at([-100.0, 280.0, 350.0]));
        assert_eq!(h.counts().in_basket, 1);
        assert!(h.field().junctions()[0].harvested);
        assert!(!h.field().junctions()[1].harvested);
    }

    #[test]
    fn a_miss_grips_nothing_and_a_far_release_drops() {
        let mut h = HarvestPhysics::new(no_luck(), field(0));
        // 12 mm off across the jaws: outside (25 - 6) / 2 = 9.5 mm.
        assert_eq!(h.close(&tool_at([112.0, 600.0, 400.0]), 25.0), None);
        // 15 mm short along the approach axis.
        assert_eq!(h.close(&tool_at([100.0, 585.0, 400.0]), 25.0), None);
        // Jaws not open wider than the peduncle.
        assert_eq!(h.close(&tool_at([100.0, 600.0, 400.0]), 5.0), None);
        assert_eq!(h.counts().missed_closes, 3);
        assert_eq!(h.close(&tool_at([100.0, 600.0, 400.0]), 25.0), Some(6.0));
        h.release(&tool_at([400.0, 400.0, 400.0]));
        assert_eq!(h.counts().dropped, 1);
        assert_eq!(h.counts().in_basket, 0);
    }

    #[test]
    fn occlusion_raises_push_and_damage() {
        let mut rates = Vec::new();
        for level in 0..4u8 {
            let cfg = HarvestPhysicsConfig {
                seed: 7,
                ..Default::default()
            };
            let mut grips = 0;
            let mut damage = 0;
            let n = 400;
            for k in 0..n {
                let mut h = HarvestPhysics::new(
                    HarvestPhysicsConfig {
                        seed: cfg.seed + k,
                        ..cfg.clone()
                    },
                    field(level),
                );
                if h.close(&tool_at([100.0, 600.0, 400.0]), 25.0).is_some() {
                    grips += 1;
                }
                damage += h.counts().damage_events;
            }
            rates.push((grips as f64 / n as f64, damage as f64 / n as f64));
        }
        for w in rates.windows(2) {
            assert!(
                w[1].0 < w[0].0 + 0.02,
                "success should fall with occlusion: {rates:?}"
            );
            assert!(w[1].1 > w[0].1, "damage should rise with occlusion: {rates:?}");
        }
        // Severe occlusion: the paper's 75 % damage rate, within sampling noise.
        assert!((rates[3].1 - 0.75).abs() < 0.08, "{rates:?}");
    }
}
