//! The simulated field and the one world state everything shares: time, the true camera pose
//! (eye-in-hand: `base_T_tool * tool_T_camera_true`), and per fruit whether it was harvested,
//! displaced or damaged. World frame = robot base frame, mm.
//!
//! A world is a pure function of its [`WorldSpec`] (seed included): the capture process and
//! the emulators can each build the same field and exchange only [`WorldUpdate`]s.

use crate::camera::CameraModel;
use crate::contact::{Capsule, PlantElement, PlantSolid};
use crate::envelope::WorkingEnvelope;
use crate::light::Light;
use crate::math::{self, Pose, Vec3};
use crate::scene::{Motion, Owner, PartKind, Scene};
use crate::texture::{LitTexture, Texture};
use crate::wind::{Channel, Wind};
use pepper_config::{Lighting, SimConfig};

/// The paper's four occlusion levels of the junction's bounding box (section 2.2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OcclusionLevel {
    /// Fully visible: less than 5 % of the junction box covered.
    None = 0,
    /// A small part covered: 5 % to 25 %.
    Light = 1,
    /// A significant part covered, the junction still partly visible: 25 % to 50 %.
    Moderate = 2,
    /// More than half of the junction box covered.
    Heavy = 3,
}

impl OcclusionLevel {
    pub const ALL: [OcclusionLevel; 4] = [Self::None, Self::Light, Self::Moderate, Self::Heavy];
    /// Upper bounds of the covered fraction for none, light and moderate.
    pub const THRESHOLDS: [f64; 3] = [0.05, 0.25, 0.5];

    pub fn from_fraction(covered: f64) -> Self {
        let [a, b, c] = Self::THRESHOLDS;
        if covered < a {
            Self::None
        } else if covered < b {
            Self::Light
        } else if covered <= c {
            Self::Moderate
        } else {
            Self::Heavy
        }
    }

    /// The covered fraction the occlusion design aims at (the middle of the band, so that a
    /// few millimetres of sway do not change the level).
    pub fn design_target(self) -> f64 {
        match self {
            Self::None => 0.0,
            Self::Light => 0.15,
            Self::Moderate => 0.375,
            Self::Heavy => 0.72,
        }
    }

    pub fn index(self) -> usize {
        self as usize
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::None => "none",
            Self::Light => "light",
            Self::Moderate => "moderate",
            Self::Heavy => "heavy",
        }
    }
}

/// One potted plant.
#[derive(Debug, Clone, PartialEq)]
pub struct Plant {
    pub index: u32,
    /// Centre of the pot's bottom on the ground.
    pub pot_base_mm: Vec3,
    pub pot_height_mm: f64,
    pub height_mm: f64,
    /// Where the main stem's axis is at a height, for placing fruit twigs.
    pub stem_path: Vec<Vec3>,
    /// Moves the whole plant (a touched plant); all its parts and fruit follow.
    pub offset_mm: Vec3,
}

/// One pepper: body, calyx and peduncle swinging together about the peduncle's top.
#[derive(Debug, Clone, PartialEq)]
pub struct Fruit {
    /// Stable id, 1-based (MOTChallenge ids start at 1).
    pub id: u32,
    pub plant: u32,
    /// The calyx-pericarp junction on the fruit axis (the picking target), base frame, rest.
    pub junction_mm: Vec3,
    /// Unit axis from the junction towards the tip, and two unit vectors across it.
    pub axis: Vec3,
    pub across_u: Vec3,
    pub across_v: Vec3,
    /// Largest radius of the body and its length.
    pub radius_mm: f64,
    pub length_mm: f64,
    /// Top of the peduncle, where it meets its twig: the fruit swings about it.
    pub pivot_mm: Vec3,
    pub channel: u32,
    pub sway_gain: f64,
    /// Part indices of body, calyx and peduncle.
    pub parts: Vec<usize>,
    /// The twig joining the peduncle to the stem (part of the plant, static).
    pub twig_part: Option<usize>,
    /// Occluder leaves placed for this fruit.
    pub occluders: Vec<usize>,
    pub requested_level: OcclusionLevel,
    /// Covered fraction and level measured from the render at the design view, time 0.
    pub design_fraction: f64,
    pub design_level: OcclusionLevel,
    pub harvested: bool,
    pub displaced_mm: Vec3,
    pub damaged: bool,
}

impl Fruit {
    /// Points outlining the junction region: two rings around the axis, just above the calyx
    /// base (peduncle side) and just below it on the shoulder. Their projection is the
    /// junction box the detector learns (paper Figure 5: calyx plus the top of the pericarp).
    pub fn junction_outline_rest(&self) -> Vec<Vec3> {
        let r = self.radius_mm;
        let mut pts = Vec::with_capacity(32);
        for (along, ring_r) in [(-0.33 * r, 0.42 * r), (0.0, 0.72 * r), (0.3 * r, 0.8 * r)] {
            let c = math::add(self.junction_mm, math::scale(self.axis, along));
            for k in 0..12 {
                let a = k as f64 / 12.0 * std::f64::consts::TAU;
                let off = math::add(
                    math::scale(self.across_u, a.cos() * ring_r),
                    math::scale(self.across_v, a.sin() * ring_r),
                );
                pts.push(math::add(c, off));
            }
        }
        pts
    }
}

/// The state shared by the renderer, the emulators and the ground truth.
#[derive(Debug, Clone, PartialEq)]
pub struct WorldState {
    /// World time (seconds since the world was made); the camera's device clock.
    pub time_s: f64,
    /// The arm's true flange pose.
    pub base_T_tool: Pose,
    /// The true hand-eye transform (the robot only knows its calibration).
    pub tool_T_camera_true: Pose,
    pub arm_in_motion: bool,
}

impl WorldState {
    /// The true camera pose.
    pub fn base_T_camera(&self) -> Pose {
        self.base_T_tool.compose(&self.tool_T_camera_true)
    }
}

/// What a junction looks like to the harvest physics (the `FieldModel` semantics).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct JunctionInfo {
    pub fruit_id: u32,
    /// Current position (sway and displacement included), base frame, mm.
    pub position_base_mm: Vec3,
    /// 0 none, 1 light, 2 moderate, 3 heavy (as designed and measured at the initial view).
    pub occlusion_level: u8,
    pub harvested: bool,
}

/// A change to the world from outside the renderer (arm emulator, harvest physics, a test).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum WorldUpdate {
    /// The arm's true flange pose (row-major 4x4, mm) and whether it is moving.
    ArmPose { base_T_tool: [f64; 16], in_motion: bool },
    /// The fruit was cut and carried away: it disappears from the field.
    Harvested { fruit_id: u32 },
    /// The fruit was pushed (by the gripper, a collision): it stays moved by this much.
    Displace { fruit_id: u32, offset_mm: Vec3 },
    /// The plant around the fruit was damaged during a pick (paper Table 7's damage rate).
    Damaged { fruit_id: u32 },
    /// Sets world time (normally the capture backend advances it frame by frame).
    Time { time_s: f64 },
}

/// Why a world could not be made or changed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WorldError {
    #[error("no fruit with id {0}")]
    NoSuchFruit(u32),
    #[error("fruit {0} was already harvested")]
    AlreadyHarvested(u32),
    #[error("invalid transform: {0}")]
    BadPose(#[from] math::PoseError),
    #[error("invalid value: {0}")]
    Invalid(String),
    #[error("the scene needs more than 65535 parts")]
    TooManyParts,
}

/// Everything that defines a world; the same spec always gives the same world.
#[derive(Debug, Clone, PartialEq)]
pub struct WorldSpec {
    pub sim: SimConfig,
    /// The camera the occlusion is designed for (its pose is the design view).
    pub camera: CameraModel,
    /// The arm's flange pose at the design view (normally `arm.initial_pose`).
    pub design_base_T_tool: Pose,
    pub tool_T_camera_true: Pose,
    /// Vary the light around the period's nominal (dataset images); off for fixed scenes.
    pub vary_light: bool,
    /// Where the arm can pick (`sim.layout = "envelope"` places the pots inside it).
    pub envelope: WorkingEnvelope,
}

impl WorldSpec {
    /// The spec of a deployment: the camera at `arm.initial_pose`, the true hand-eye from
    /// `sim.tool_T_camera_true`, the camera size from `camera.width/height`.
    pub fn from_config(cfg: &pepper_config::Config) -> Result<Self, WorldError> {
        Ok(Self {
            sim: cfg.sim.clone(),
            camera: CameraModel::d435i_color(cfg.camera.width, cfg.camera.height, cfg.sim.distortion_coeffs),
            design_base_T_tool: Pose::from_xyz_rxryrz_deg(cfg.arm.initial_pose),
            tool_T_camera_true: Pose::from_matrix(&cfg.sim.tool_T_camera_true)?,
            vary_light: false,
            envelope: WorkingEnvelope::from_arm(&cfg.arm),
        })
    }

    /// The design camera pose (true).
    pub fn design_base_T_camera(&self) -> Pose {
        self.design_base_T_tool.compose(&self.tool_T_camera_true)
    }
}

/// One capsule of a rendered part, at rest (base frame); it moves with its part.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RestSolid {
    pub element: PlantElement,
    pub part: usize,
    pub capsule: Capsule,
}

/// The field: geometry, plants, fruit, light, wind, background and the shared state.
#[derive(Debug, Clone)]
pub struct World {
    pub spec: WorldSpec,
    pub scene: Scene,
    /// The plant as capsules at rest (skeletons of stems, branches, twigs, peduncles, leaves and
    /// fruit bodies), for contact with the end-effector ([`World::solids_now`]).
    pub solids: Vec<RestSolid>,
    pub plants: Vec<Plant>,
    pub fruits: Vec<Fruit>,
    pub channels: Vec<Channel>,
    pub wind: Wind,
    pub lighting: Lighting,
    pub light: Light,
    pub ground_z_mm: f64,
    /// The backdrop (a hedge) is the vertical plane `backdrop_normal . p = backdrop_offset_mm`
    /// facing the robot, up to `backdrop_top_z_mm`; `backdrop_right` runs along it.
    pub backdrop_normal: Vec3,
    pub backdrop_right: Vec3,
    pub backdrop_offset_mm: f64,
    pub backdrop_top_z_mm: f64,
    pub ground_texture: Texture,
    pub hedge_texture: Texture,
    pub lit_ground: LitTexture,
    pub lit_hedge: LitTexture,
    pub state: WorldState,
    /// Changes whenever static geometry or light changes (invalidates the renderer's cache);
    /// drawn from a process-wide counter, so no two worlds share a value.
    pub static_version: u64,
    /// Fruits whose measured design level differed from the requested one.
    pub design_mismatches: u32,
}

impl World {
    /// A world from a deployment configuration, designed for the camera at the initial pose.
    pub fn from_config(cfg: &pepper_config::Config) -> Result<Self, WorldError> {
        Self::generate(WorldSpec::from_config(cfg)?)
    }

    pub fn fruit_index(&self, fruit_id: u32) -> Result<usize, WorldError> {
        self.fruits
            .iter()
            .position(|f| f.id == fruit_id)
            .ok_or(WorldError::NoSuchFruit(fruit_id))
    }

    /// The pose a part has at time `t` (`base_T_part`, mapping its rest geometry).
    pub fn part_pose(&self, part_index: usize, t: f64) -> Pose {
        let part = &self.scene.parts[part_index];
        let mut pose = Pose::IDENTITY;
        let plant_offset = match part.owner {
            Owner::Plant(p) => self.plants.get(p as usize).map(|p| p.offset_mm),
            Owner::Fruit(f) => self
                .fruits
                .get(f as usize)
                .and_then(|f| self.plants.get(f.plant as usize))
                .map(|p| p.offset_mm),
        }
        .unwrap_or([0.0; 3]);
        if let Motion::Sway {
            pivot,
            lever,
            channel,
            gain,
        } = part.motion
        {
            if let Some(ch) = self.channels.get(channel as usize) {
                let d = math::scale(self.wind.displacement(ch, t), gain);
                pose = swing(pivot, lever, d);
            }
        }
        let mut extra = plant_offset;
        if let Owner::Fruit(f) = part.owner {
            if let Some(f) = self.fruits.get(f as usize) {
                extra = math::add(extra, f.displaced_mm);
            }
        }
        pose.t = math::add(pose.t, extra);
        pose
    }

    /// The plant's solids where they are at world time `t` (sway, pushes and plant offsets
    /// included), without hidden parts (harvested fruit, cleared leaves).
    pub fn solids_now(&self, t: f64) -> Vec<PlantSolid> {
        self.solids
            .iter()
            .filter(|s| s.part < self.scene.parts.len() && !self.part_hidden(s.part))
            .map(|s| {
                let pose = self.part_pose(s.part, t);
                let (plant, fruit_id) = match self.scene.parts[s.part].owner {
                    Owner::Plant(p) => (p, None),
                    Owner::Fruit(f) => (
                        self.fruits.get(f as usize).map(|f| f.plant).unwrap_or(0),
                        self.fruits.get(f as usize).map(|f| f.id),
                    ),
                };
                PlantSolid {
                    element: s.element,
                    plant,
                    fruit_id,
                    part: s.part,
                    capsule: Capsule {
                        a: pose.apply(s.capsule.a),
                        b: pose.apply(s.capsule.b),
                        radius_mm: s.capsule.radius_mm,
                    },
                }
            })
            .collect()
    }

    /// True for parts that are not drawn (harvested fruit, cleared leaves).
    pub fn part_hidden(&self, part_index: usize) -> bool {
        let part = &self.scene.parts[part_index];
        if part.removed {
            return true;
        }
        match part.owner {
            Owner::Fruit(f) => self.fruits.get(f as usize).is_none_or(|f| f.harvested),
            Owner::Plant(_) => false,
        }
    }

    /// The fruit's junction now (sway, displacement and plant offset included).
    pub fn junction_now(&self, fruit_index: usize) -> Vec3 {
        let f = &self.fruits[fruit_index];
        self.fruit_pose(fruit_index, self.state.time_s)
            .apply(f.junction_mm)
    }

    /// `base_T_fruit` at time `t` (the pose its body, calyx and peduncle share).
    pub fn fruit_pose(&self, fruit_index: usize, t: f64) -> Pose {
        match self.fruits[fruit_index].parts.first() {
            Some(p) => self.part_pose(*p, t),
            None => Pose::IDENTITY,
        }
    }

    // ----- The harvest-physics interface (the `FieldModel` semantics of the emulators). -----

    /// Every fruit's junction with its id, current base-frame position, occlusion level and
    /// harvested flag.
    pub fn junctions(&self) -> Vec<JunctionInfo> {
        (0..self.fruits.len())
            .map(|i| {
                let f = &self.fruits[i];
                JunctionInfo {
                    fruit_id: f.id,
                    position_base_mm: self.junction_now(i),
                    occlusion_level: f.design_level as u8,
                    harvested: f.harvested,
                }
            })
            .collect()
    }

    /// The fruit was cut and carried off; it disappears from the renders.
    pub fn mark_harvested(&mut self, fruit_id: u32) -> Result<(), WorldError> {
        let i = self.fruit_index(fruit_id)?;
        if self.fruits[i].harvested {
            return Err(WorldError::AlreadyHarvested(fruit_id));
        }
        self.fruits[i].harvested = true;
        Ok(())
    }

    /// Moves a fruit (and keeps it moved) by `offset_mm` in the base frame.
    pub fn displace(&mut self, fruit_id: u32, offset_mm: Vec3) -> Result<(), WorldError> {
        if offset_mm.iter().any(|x| !x.is_finite()) {
            return Err(WorldError::Invalid("displacement must be finite".into()));
        }
        let i = self.fruit_index(fruit_id)?;
        let f = &mut self.fruits[i];
        f.displaced_mm = math::add(f.displaced_mm, offset_mm);
        Ok(())
    }

    /// Records plant damage at this fruit.
    pub fn mark_damaged(&mut self, fruit_id: u32) -> Result<(), WorldError> {
        let i = self.fruit_index(fruit_id)?;
        self.fruits[i].damaged = true;
        Ok(())
    }

    /// Moves a whole plant (a touched plant); its static parts change, so the cache goes.
    pub fn displace_plant(&mut self, plant: u32, offset_mm: Vec3) -> Result<(), WorldError> {
        if offset_mm.iter().any(|x| !x.is_finite()) {
            return Err(WorldError::Invalid("displacement must be finite".into()));
        }
        let p = self
            .plants
            .get_mut(plant as usize)
            .ok_or_else(|| WorldError::Invalid(format!("no plant {plant}")))?;
        p.offset_mm = math::add(p.offset_mm, offset_mm);
        self.static_version = next_static_version();
        Ok(())
    }

    /// Applies one update from outside.
    pub fn apply(&mut self, update: WorldUpdate) -> Result<(), WorldError> {
        match update {
            WorldUpdate::ArmPose {
                base_T_tool,
                in_motion,
            } => {
                self.state.base_T_tool = Pose::from_matrix(&base_T_tool)?;
                self.state.arm_in_motion = in_motion;
                Ok(())
            }
            WorldUpdate::Harvested { fruit_id } => self.mark_harvested(fruit_id),
            WorldUpdate::Displace { fruit_id, offset_mm } => self.displace(fruit_id, offset_mm),
            WorldUpdate::Damaged { fruit_id } => self.mark_damaged(fruit_id),
            WorldUpdate::Time { time_s } => {
                if !time_s.is_finite() || time_s < 0.0 {
                    return Err(WorldError::Invalid(format!("time {time_s} s")));
                }
                self.state.time_s = time_s;
                Ok(())
            }
        }
    }

    /// Changes the light (e.g. to render the same field at another time of day).
    pub fn set_light(&mut self, lighting: Lighting, light: Light) {
        self.lighting = lighting;
        self.light = light;
        self.lit_ground = self.ground_texture.lit(&light, [0.0, 0.0, 1.0]);
        self.lit_hedge = self
            .hedge_texture
            .lit(&light, math::scale(self.backdrop_normal, -1.0));
        self.static_version = next_static_version();
    }

    /// Counts of fruit by designed occlusion level.
    pub fn level_counts(&self) -> [usize; 4] {
        let mut c = [0; 4];
        for f in &self.fruits {
            c[f.design_level.index()] += 1;
        }
        c
    }

    /// Parts of a kind (for tests and statistics).
    pub fn count_parts(&self, kind: PartKind) -> usize {
        self.scene
            .parts
            .iter()
            .filter(|p| p.kind == kind && !p.removed)
            .count()
    }
}

/// A fresh, process-wide unique static version.
pub fn next_static_version() -> u64 {
    use std::sync::atomic::{AtomicU64, Ordering};
    static NEXT: AtomicU64 = AtomicU64::new(1);
    NEXT.fetch_add(1, Ordering::Relaxed)
}

/// The rigid motion that swings `pivot + lever` by (about) `d`: a rotation about the pivot,
/// so whatever hangs there stays attached.
pub fn swing(pivot: Vec3, lever: Vec3, d: Vec3) -> Pose {
    let len = math::norm(lever);
    let axis = math::cross(lever, d);
    let an = math::norm(axis);
    if len < 1e-6 || an < 1e-12 {
        return Pose::IDENTITY;
    }
    // Only the part of d across the lever can be produced by a rotation.
    let across = an / len;
    let angle = across / len;
    let r = math::rot_axis(math::scale(axis, 1.0 / an), angle);
    // p' = pivot + R (p - pivot) = R p + (pivot - R pivot)
    Pose::new(r, math::sub(pivot, math::mat_vec(&r, pivot)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn levels_follow_the_paper_bands() {
        assert_eq!(OcclusionLevel::from_fraction(0.0), OcclusionLevel::None);
        assert_eq!(OcclusionLevel::from_fraction(0.1), OcclusionLevel::Light);
        assert_eq!(OcclusionLevel::from_fraction(0.3), OcclusionLevel::Moderate);
        assert_eq!(OcclusionLevel::from_fraction(0.5), OcclusionLevel::Moderate);
        assert_eq!(OcclusionLevel::from_fraction(0.51), OcclusionLevel::Heavy);
        for l in OcclusionLevel::ALL {
            assert_eq!(OcclusionLevel::from_fraction(l.design_target()), l);
        }
    }

    #[test]
    fn swing_keeps_the_pivot_and_moves_the_end() {
        let pivot = [10.0, 20.0, 300.0];
        let lever = [0.0, 0.0, -40.0];
        let p = swing(pivot, lever, [3.0, 0.0, 0.0]);
        let at_pivot = p.apply(pivot);
        assert!(math::norm(math::sub(at_pivot, pivot)) < 1e-9);
        let end = p.apply(math::add(pivot, lever));
        let moved = math::sub(end, math::add(pivot, lever));
        assert!((moved[0] - 3.0).abs() < 0.05, "{moved:?}");
        assert_eq!(swing(pivot, lever, [0.0; 3]), Pose::IDENTITY);
    }
}
