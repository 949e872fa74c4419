//! Field generation from a seed: a row (or rows) of potted pepper plants in front of the
//! camera's design view, fruit hung on peduncles from twigs, and leaves placed on purpose in
//! front of junctions to reach each fruit's requested occlusion level, measured from renders.

use crate::light::Light;
use crate::math::{self, Pose, Vec3};
use crate::render::{Renderer, Window};
use crate::scene::{MeshBuilder, Motion, Owner, PartKind, PartStyle};
use crate::texture::Texture;
use crate::truth::{self, describe_part};
use crate::wind::{mix64, Channel, Wind};
use crate::world::{
    next_static_version, Fruit, OcclusionLevel, Plant, World, WorldError, WorldSpec, WorldState,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f64::consts::{PI, TAU};

const UP: Vec3 = [0.0, 0.0, 1.0];
/// Extra margin (px) around a junction box inside which no leaf may hang unless placed on
/// purpose: leaves sway more than fruit and must not drift into a box.
const CLEAR_MARGIN_PX: f64 = 14.0;

struct Builder {
    w: World,
    rng: ChaCha8Rng,
    cam: Pose,
    /// Horizontal forward direction of the design camera and the row direction.
    forward: Vec3,
    right: Vec3,
    rejected: Vec<bool>,
    /// Junction box and whole-fruit box at the design view, per fruit.
    fruit_boxes: Vec<Option<([f64; 4], [f64; 4])>>,
    renderer: Renderer,
}

impl World {
    /// Builds the world a spec describes. Deterministic: the same spec gives the same world.
    pub fn generate(spec: WorldSpec) -> Result<World, WorldError> {
        let sim = spec.sim.clone();
        let mut rng = ChaCha8Rng::seed_from_u64(sim.seed);
        let cam = spec.design_base_T_camera();
        let fwd = cam.rotate([0.0, 0.0, 1.0]);
        let forward = math::normalize([fwd[0], fwd[1], 0.0]);
        if math::norm(forward) < 0.5 || fwd[2].abs() > 0.8 {
            return Err(WorldError::Invalid(
                "the design camera looks too steeply up or down to face a row of plants".into(),
            ));
        }
        let right = [forward[1], -forward[0], 0.0];
        let pitch = fwd[2].clamp(-1.0, 1.0).asin();
        let d_mid = 500.0 * (sim.min_distance_m + sim.max_distance_m);
        let zone_z = cam.t[2] + pitch.tan() * d_mid;
        let light = if spec.vary_light {
            Light::varied(sim.lighting, &mut rng)
        } else {
            Light::nominal(sim.lighting)
        };
        let ground_texture = Texture::ground(mix64(sim.seed ^ 0x47));
        let hedge_texture = Texture::hedge(mix64(sim.seed ^ 0x48));
        let lit_ground = ground_texture.lit(&light, UP);
        let lit_hedge = hedge_texture.lit(&light, math::scale(forward, -1.0));
        let state = WorldState {
            time_s: 0.0,
            base_T_tool: spec.design_base_T_tool,
            tool_T_camera_true: spec.tool_T_camera_true,
            arm_in_motion: false,
        };
        let w = World {
            scene: Default::default(),
            plants: Vec::new(),
            fruits: Vec::new(),
            channels: Vec::new(),
            wind: Wind {
                amplitude_mm: sim.wind_amplitude_mm,
                gusts: sim.gusts,
                seed: mix64(sim.seed ^ 0x5749_4E44),
            },
            lighting: sim.lighting,
            light,
            ground_z_mm: zone_z - 640.0,
            backdrop_normal: forward,
            backdrop_right: right,
            backdrop_offset_mm: 0.0,
            backdrop_top_z_mm: 0.0,
            ground_texture,
            hedge_texture,
            lit_ground,
            lit_hedge,
            state,
            static_version: next_static_version(),
            design_mismatches: 0,
            spec: spec.clone(),
        };
        let mut b = Builder {
            w,
            rng,
            cam,
            forward,
            right,
            rejected: Vec::new(),
            fruit_boxes: Vec::new(),
            renderer: Renderer::new(spec.camera),
        };
        b.plants()?;
        b.clear_junctions();
        b.occluders()?;
        b.finish()
    }
}

fn seg_seg_distance(p1: Vec3, q1: Vec3, p2: Vec3, q2: Vec3) -> f64 {
    // Closest points of two segments (Ericson, Real-Time Collision Detection 5.1.9).
    let d1 = math::sub(q1, p1);
    let d2 = math::sub(q2, p2);
    let r = math::sub(p1, p2);
    let a = math::dot(d1, d1);
    let e = math::dot(d2, d2);
    let f = math::dot(d2, r);
    let (s, t);
    if a <= 1e-12 && e <= 1e-12 {
        return math::norm(r);
    }
    if a <= 1e-12 {
        s = 0.0;
        t = (f / e).clamp(0.0, 1.0);
    } else {
        let c = math::dot(d1, r);
        if e <= 1e-12 {
            t = 0.0;
            s = (-c / a).clamp(0.0, 1.0);
        } else {
            let b = math::dot(d1, d2);
            let denom = a * e - b * b;
            let mut s0 = if denom > 1e-12 {
                ((b * f - c * e) / denom).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let mut t0 = (b * s0 + f) / e;
            if t0 < 0.0 {
                t0 = 0.0;
                s0 = (-c / a).clamp(0.0, 1.0);
            } else if t0 > 1.0 {
                t0 = 1.0;
                s0 = ((b - c) / a).clamp(0.0, 1.0);
            }
            s = s0;
            t = t0;
        }
    }
    let c1 = math::add(p1, math::scale(d1, s));
    let c2 = math::add(p2, math::scale(d2, t));
    math::norm(math::sub(c1, c2))
}

fn boxes_overlap(a: &[f64; 4], b: &[f64; 4], margin: f64) -> bool {
    a[0] - margin <= b[2] && b[0] - margin <= a[2] && a[1] - margin <= b[3] && b[1] - margin <= a[3]
}

/// Point at height `z` along a stem polyline (clamped to its ends).
fn stem_at_height(path: &[Vec3], z: f64) -> Vec3 {
    for k in 0..path.len() - 1 {
        let (a, b) = (path[k], path[k + 1]);
        if z >= a[2] && z <= b[2] && b[2] > a[2] {
            return math::lerp(a, b, (z - a[2]) / (b[2] - a[2]));
        }
    }
    if z < path[0][2] {
        path[0]
    } else {
        path[path.len() - 1]
    }
}

fn point_on_path(path: &[Vec3], q: f64) -> Vec3 {
    let x = q.clamp(0.0, 1.0) * (path.len() - 1) as f64;
    let k = (x.floor() as usize).min(path.len() - 2);
    math::lerp(path[k], path[k + 1], x - k as f64)
}

/// Parameters of a fruit drawn before it is accepted.
#[derive(Debug, Clone, Copy)]
struct FruitDraw {
    junction: Vec3,
    axis: Vec3,
    u: Vec3,
    v: Vec3,
    radius: f64,
    length: f64,
    bend: f64,
    pivot: Vec3,
    peduncle_len: f64,
    outward: Vec3,
}

/// Parameters of an occluder leaf; `lateral` is what the design searches.
#[derive(Debug, Clone, Copy)]
struct OccluderDraw {
    in_front_mm: f64,
    angle: f64,
    side: f64,
    along: f64,
    length: f64,
    width: f64,
    tilt: f64,
    fold: f64,
}

impl Builder {
    fn channel(&mut self) -> u32 {
        let r: [f64; 7] = std::array::from_fn(|_| self.rng.random());
        self.w.channels.push(Channel::from_unit_randoms(r));
        (self.w.channels.len() - 1) as u32
    }

    fn add(&mut self, mesh: &MeshBuilder, style: PartStyle) -> Result<usize, WorldError> {
        self.w.scene.add(mesh, style).ok_or(WorldError::TooManyParts)
    }

    /// Swaying parts swing about `pivot`; their lever is the part's centre.
    fn add_swaying(
        &mut self,
        mesh: &MeshBuilder,
        mut style: PartStyle,
        pivot: Vec3,
        lever_to: Option<Vec3>,
        gain: f64,
        channel: u32,
    ) -> Result<usize, WorldError> {
        style.motion = Motion::Sway {
            pivot,
            lever: [0.0, 0.0, -1.0],
            channel,
            gain,
        };
        let i = self.add(mesh, style)?;
        let target = lever_to.unwrap_or(self.w.scene.parts[i].center);
        self.w.scene.parts[i].motion = Motion::Sway {
            pivot,
            lever: math::sub(target, pivot),
            channel,
            gain,
        };
        Ok(i)
    }

    fn plants(&mut self) -> Result<(), WorldError> {
        let sim = self.w.spec.sim.clone();
        let n = sim.plants as usize;
        let per_row = sim.plants_per_row.max(1) as usize;
        let mut far: f64 = 0.0;
        for i in 0..n {
            let row = i / per_row;
            let col = i % per_row;
            let in_row = per_row.min(n - row * per_row);
            let spacing = sim.plant_spacing_m * 1000.0;
            let lateral = (col as f64 - (in_row as f64 - 1.0) / 2.0) * spacing
                + self.rng.random_range(-0.08..0.08) * spacing;
            let dist = self.rng.random_range(sim.min_distance_m..=sim.max_distance_m) * 1000.0
                + row as f64 * sim.row_spacing_m * 1000.0;
            far = far.max(dist);
            let c = self.cam.t;
            let base = [
                c[0] + self.forward[0] * dist + self.right[0] * lateral,
                c[1] + self.forward[1] * dist + self.right[1] * lateral,
                self.w.ground_z_mm,
            ];
            self.plant(i as u32, base)?;
        }
        let c = self.cam.t;
        self.w.backdrop_offset_mm = math::dot(self.forward, c) + far + self.rng.random_range(1800.0..3200.0);
        self.w.backdrop_top_z_mm = self.w.ground_z_mm + self.rng.random_range(1400.0..2400.0);
        // Fruit after all plants, so that placement checks see every stem.
        let lo = sim.min_fruit_per_plant.min(sim.max_fruit_per_plant);
        let hi = sim.max_fruit_per_plant.max(lo);
        let counts: Vec<u32> = (0..n).map(|_| self.rng.random_range(lo..=hi)).collect();
        let total: u32 = counts.iter().sum();
        let mut levels = self.level_plan(total as usize);
        for (p, count) in counts.into_iter().enumerate() {
            for _ in 0..count {
                let level = levels.pop().unwrap_or(OcclusionLevel::None);
                self.fruit(p as u32, level)?;
            }
        }
        Ok(())
    }

    /// Requested levels for `n` fruit in proportion to the weights (largest remainder), in
    /// random order, so that even a small field is balanced.
    fn level_plan(&mut self, n: usize) -> Vec<OcclusionLevel> {
        let w = self.w.spec.sim.occlusion_weights;
        let sum: f64 = w.iter().sum();
        let exact: Vec<f64> = w.iter().map(|x| x / sum * n as f64).collect();
        let mut counts: Vec<usize> = exact.iter().map(|x| x.floor() as usize).collect();
        let mut rest = n - counts.iter().sum::<usize>();
        let mut order: Vec<usize> = (0..4).collect();
        // Ties broken at random so that no level is always short.
        let jitter: Vec<f64> = (0..4).map(|_| self.rng.random::<f64>() * 1e-6).collect();
        order.sort_by(|a, b| {
            let fa = exact[*a] - exact[*a].floor() + jitter[*a];
            let fb = exact[*b] - exact[*b].floor() + jitter[*b];
            fb.total_cmp(&fa)
        });
        for k in order {
            if rest == 0 {
                break;
            }
            if w[k] > 0.0 {
                counts[k] += 1;
                rest -= 1;
            }
        }
        let mut plan: Vec<OcclusionLevel> = Vec::with_capacity(n);
        for (k, c) in counts.iter().enumerate() {
            plan.extend(std::iter::repeat_n(OcclusionLevel::ALL[k], *c));
        }
        for i in (1..plan.len()).rev() {
            let j = self.rng.random_range(0..=i);
            plan.swap(i, j);
        }
        plan
    }

    fn style(kind: PartKind, owner: Owner, albedo: [f32; 3]) -> PartStyle {
        PartStyle {
            kind,
            owner,
            two_sided: false,
            motion: Motion::Static,
            albedo,
            albedo_back: albedo,
            specular: 0.0,
            shininess: 1.0,
        }
    }

    fn plant(&mut self, index: u32, base: Vec3) -> Result<(), WorldError> {
        let owner = Owner::Plant(index);
        let rng = &mut self.rng;
        let pot_h = rng.random_range(200.0..260.0);
        let rt = rng.random_range(95.0..130.0);
        let rb = rt * 0.78;
        let height = rng.random_range(560.0..760.0);
        let pot_colors: [[f32; 3]; 4] = [
            [0.40, 0.15, 0.07],
            [0.025, 0.025, 0.025],
            [0.04, 0.08, 0.04],
            [0.18, 0.18, 0.17],
        ];
        let pot_color = pot_colors[rng.random_range(0..pot_colors.len())];
        let axis = move |s: f64| math::add(base, [0.0, 0.0, s]);
        let pot = MeshBuilder::lathe(
            &axis,
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            &[
                (0.0, 0.0),
                (2.0, rb),
                (pot_h - 14.0, rt),
                (pot_h - 10.0, rt + 6.0),
                (pot_h, rt + 6.0),
                (pot_h - 3.0, rt - 2.0),
            ],
            24,
            &|_, _| 1.0,
        );
        let mut s = Self::style(PartKind::Pot, owner, pot_color);
        s.specular = 0.05;
        s.shininess = 8.0;
        self.add(&pot, s)?;
        let soil_z = pot_h - 12.0;
        let soil_axis = move |s: f64| math::add(base, [0.0, 0.0, soil_z + s]);
        let soil = MeshBuilder::lathe(
            &soil_axis,
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            &[(0.0, rt - 2.0), (5.0, 0.0)],
            24,
            &|_, _| 1.0,
        );
        self.add(&soil, Self::style(PartKind::Soil, owner, [0.07, 0.045, 0.03]))?;

        // Main stem: leaning a little, wobbling, tapering.
        let rng = &mut self.rng;
        let lean_az: f64 = rng.random_range(0.0..TAU);
        let lean: f64 = rng.random_range(0.0..0.12);
        let mut dir = math::normalize([lean.sin() * lean_az.cos(), lean.sin() * lean_az.sin(), lean.cos()]);
        let mut p = math::add(base, [0.0, 0.0, soil_z]);
        let segments = 9;
        let mut stem = vec![p];
        for _ in 0..segments {
            let wob = [rng.random_range(-0.05..0.05), rng.random_range(-0.05..0.05), 0.0];
            dir = math::normalize(math::add(dir, wob));
            p = math::add(p, math::scale(dir, height / segments as f64));
            stem.push(p);
        }
        let thick = rng.random_range(0.85..1.15);
        let radii: Vec<f64> = (0..stem.len())
            .map(|k| thick * (8.5 - 5.0 * k as f64 / segments as f64))
            .collect();
        let stem_color = [0.08, 0.17, 0.05];
        self.add(
            &MeshBuilder::tube(&stem, &radii, 8),
            Self::style(PartKind::Stem, owner, stem_color),
        )?;

        // Branches with leaves along them; a crown of leaves at the top.
        let nb = self.rng.random_range(3..=5);
        let az0 = self.rng.random_range(0.0..TAU);
        for j in 0..nb {
            let rng = &mut self.rng;
            let hq = 0.32 + 0.55 * (j as f64 + rng.random_range(0.0..0.6)) / nb as f64;
            let start = point_on_path(&stem, hq);
            let az = az0 + j as f64 * 2.4 + rng.random_range(-0.3..0.3);
            let elev = rng.random_range(0.35..0.9);
            let len = rng.random_range(110.0..220.0);
            let mut path = vec![start];
            let mut q = start;
            for k in 0..5 {
                let el = elev - 0.12 * k as f64;
                let d = [el.cos() * az.cos(), el.cos() * az.sin(), el.sin()];
                q = math::add(q, math::scale(d, len / 5.0));
                path.push(q);
            }
            let radii: Vec<f64> = (0..path.len()).map(|k| 4.2 - 2.2 * k as f64 / 5.0).collect();
            self.add(
                &MeshBuilder::tube(&path, &radii, 6),
                Self::style(PartKind::Branch, owner, stem_color),
            )?;
            let nl = self.rng.random_range(4..=7);
            for _ in 0..nl {
                let qpos = self.rng.random_range(0.3..1.0);
                let node = point_on_path(&path, qpos);
                let laz = az + self.rng.random_range(-1.2..1.2);
                self.leaf(owner, node, laz)?;
            }
        }
        let top = stem[stem.len() - 1];
        let crown = self.rng.random_range(4..=7);
        for _ in 0..crown {
            let laz = self.rng.random_range(0.0..TAU);
            self.leaf(owner, top, laz)?;
        }
        self.w.plants.push(Plant {
            index,
            pot_base_mm: base,
            pot_height_mm: pot_h,
            height_mm: height,
            stem_path: stem,
            offset_mm: [0.0; 3],
        });
        Ok(())
    }

    fn leaf_style(&mut self, owner: Owner) -> PartStyle {
        let rng = &mut self.rng;
        let g = rng.random_range(0.07..0.15f32);
        let front = [
            g * rng.random_range(0.25..0.45),
            g,
            g * rng.random_range(0.12..0.3),
        ];
        let back = [front[0] * 1.5 + 0.01, front[1] * 1.35, front[2] * 1.6 + 0.005];
        PartStyle {
            kind: PartKind::Leaf,
            owner,
            two_sided: true,
            motion: Motion::Static,
            albedo: front,
            albedo_back: back,
            specular: 0.12,
            shininess: 14.0,
        }
    }

    fn leaf(&mut self, owner: Owner, node: Vec3, azimuth: f64) -> Result<usize, WorldError> {
        let rng = &mut self.rng;
        let el: f64 = rng.random_range(-0.6..0.35);
        let dir = [el.cos() * azimuth.cos(), el.cos() * azimuth.sin(), el.sin()];
        let side = math::normalize(math::cross(UP, dir));
        let normal = math::normalize(math::cross(dir, side));
        let normal = math::mat_vec(&math::rot_axis(dir, rng.random_range(-0.5..0.5)), normal);
        let length = rng.random_range(50.0..105.0);
        let width = length * rng.random_range(0.32..0.46);
        let fold = rng.random_range(0.08..0.3);
        let droop = [0.0, 0.0, -rng.random_range(0.05..0.3)];
        let gain = rng.random_range(1.2..1.9);
        let mesh = MeshBuilder::leaf(node, dir, normal, length, width, fold, droop);
        let style = self.leaf_style(owner);
        let ch = self.channel();
        self.add_swaying(&mesh, style, node, None, gain, ch)
    }

    fn project(&self, p: Vec3) -> Option<[f64; 2]> {
        let pc = self.cam.inverse().apply(p);
        if pc[2] < 50.0 {
            return None;
        }
        self.renderer.camera.project(pc)
    }

    /// The junction box and the whole-fruit box of a drawn fruit at the design view.
    fn draw_boxes(&self, d: &FruitDraw) -> Option<([f64; 4], [f64; 4])> {
        let f = Fruit {
            id: 0,
            plant: 0,
            junction_mm: d.junction,
            axis: d.axis,
            across_u: d.u,
            across_v: d.v,
            radius_mm: d.radius,
            length_mm: d.length,
            pivot_mm: d.pivot,
            channel: 0,
            sway_gain: 1.0,
            parts: vec![],
            twig_part: None,
            occluders: vec![],
            requested_level: OcclusionLevel::None,
            design_fraction: 0.0,
            design_level: OcclusionLevel::None,
            harvested: false,
            displaced_mm: [0.0; 3],
            damaged: false,
        };
        let mut jb = [f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY];
        for p in f.junction_outline_rest() {
            let [u, v] = self.project(p)?;
            jb = [jb[0].min(u), jb[1].min(v), jb[2].max(u), jb[3].max(v)];
        }
        let mut fb = jb;
        for k in 0..=8 {
            let c = math::add(d.junction, math::scale(d.axis, d.length * k as f64 / 8.0));
            for a in 0..8 {
                let t = a as f64 / 8.0 * TAU;
                let off = math::add(
                    math::scale(d.u, t.cos() * d.radius),
                    math::scale(d.v, t.sin() * d.radius),
                );
                let [u, v] = self.project(math::add(c, off))?;
                fb = [fb[0].min(u), fb[1].min(v), fb[2].max(u), fb[3].max(v)];
            }
        }
        let [u, v] = self.project(d.pivot)?;
        fb = [fb[0].min(u), fb[1].min(v), fb[2].max(u), fb[3].max(v)];
        Some((jb, fb))
    }

    fn draw_fruit(&mut self, plant: u32) -> FruitDraw {
        let p = &self.w.plants[plant as usize];
        let pot_top = p.pot_base_mm[2] + p.pot_height_mm;
        let (zlo, zhi) = (pot_top + 0.3 * p.height_mm, pot_top + 0.9 * p.height_mm);
        let stem = p.stem_path.clone();
        let rng = &mut self.rng;
        let radius = rng.random_range(17.0..29.0);
        let length = (radius * rng.random_range(2.4..4.4f64)).clamp(55.0, 130.0);
        let z = rng.random_range(zlo..zhi);
        let s = stem_at_height(&stem, z);
        let c = self.cam.t;
        let to_cam = math::normalize([c[0] - s[0], c[1] - s[1], 0.0]);
        let az = to_cam[1].atan2(to_cam[0]) + rng.random_range(-1.2..1.2);
        let rho = rng.random_range(35.0..110.0);
        let outward = [az.cos(), az.sin(), 0.0];
        let junction = [s[0] + rho * outward[0], s[1] + rho * outward[1], z];
        let tilt: f64 = rng.random_range(0.0..0.45);
        let psi = rng.random_range(0.0..TAU);
        let axis = math::normalize([tilt.sin() * psi.cos(), tilt.sin() * psi.sin(), -tilt.cos()]);
        let u = math::any_perpendicular(axis);
        let v = math::cross(axis, u);
        let peduncle_len = rng.random_range(22.0..40.0);
        let top = math::sub(junction, math::scale(axis, 0.3 * radius));
        let pivot = math::add(
            math::add(top, math::scale(UP, peduncle_len * 0.85)),
            math::scale(outward, peduncle_len * 0.3),
        );
        FruitDraw {
            junction,
            axis,
            u,
            v,
            radius,
            length,
            bend: rng.random_range(-0.12..0.12),
            pivot,
            peduncle_len,
            outward,
        }
    }

    fn fruit_fits(&self, d: &FruitDraw, boxes: &([f64; 4], [f64; 4])) -> bool {
        let (jb, fb) = boxes;
        let (w, h) = (self.renderer.width() as f64, self.renderer.height() as f64);
        let margin = 30.0;
        if jb[0] < margin || jb[1] < margin || jb[2] > w - margin || jb[3] > h - margin {
            return false;
        }
        let tip = math::add(d.junction, math::scale(d.axis, d.length));
        for p in &self.w.plants {
            if tip[2] < p.pot_base_mm[2] + p.pot_height_mm + 25.0
                && math::norm(math::sub(
                    [tip[0], tip[1], 0.0],
                    [p.pot_base_mm[0], p.pot_base_mm[1], 0.0],
                )) < 200.0
            {
                return false;
            }
            for k in 0..p.stem_path.len() - 1 {
                let dist = seg_seg_distance(d.junction, tip, p.stem_path[k], p.stem_path[k + 1]);
                if dist < d.radius + 12.0 {
                    return false;
                }
            }
        }
        for (i, f) in self.w.fruits.iter().enumerate() {
            if self.rejected[i] {
                continue;
            }
            let ftip = math::add(f.junction_mm, math::scale(f.axis, f.length_mm));
            if seg_seg_distance(d.junction, tip, f.junction_mm, ftip) < d.radius + f.radius_mm + 6.0 {
                return false;
            }
            if let Some((ojb, ofb)) = self.fruit_boxes[i] {
                if boxes_overlap(jb, &ojb, 10.0)
                    || boxes_overlap(fb, &ojb, 10.0)
                    || boxes_overlap(jb, &ofb, 10.0)
                {
                    return false;
                }
            }
        }
        true
    }

    /// Draws fruit until one fits (or gives up: the plant then has one fruit fewer).
    fn fruit(&mut self, plant: u32, level: OcclusionLevel) -> Result<(), WorldError> {
        for _ in 0..120 {
            let d = self.draw_fruit(plant);
            let Some(boxes) = self.draw_boxes(&d) else {
                continue;
            };
            if self.fruit_fits(&d, &boxes) {
                self.build_fruit(plant, level, &d)?;
                self.fruit_boxes.push(Some(boxes));
                return Ok(());
            }
        }
        Ok(())
    }

    fn build_fruit(&mut self, plant: u32, level: OcclusionLevel, d: &FruitDraw) -> Result<(), WorldError> {
        let index = self.w.fruits.len() as u32;
        let owner = Owner::Fruit(index);
        let channel = self.channel();
        let rng = &mut self.rng;
        let (r, l) = (d.radius, d.length);
        let (j, a, u, v, bend) = (d.junction, d.axis, d.u, d.v, d.bend);
        let axis_at = move |s: f64| {
            let q = (s / l).max(0.0);
            math::add(math::add(j, math::scale(a, s)), math::scale(u, bend * l * q * q))
        };
        // Body profile: shoulder rising from the calyx, a long body, a rounded tip.
        let q_body_end = rng.random_range(0.45..0.7);
        let tip_power = rng.random_range(1.6..2.6);
        let shape = |q: f64| -> f64 {
            if q < 0.12 {
                0.58 + 0.42 * (PI / 2.0 * q / 0.12).sin()
            } else if q < q_body_end {
                1.0 - 0.08 * (q - 0.12) / (q_body_end - 0.12)
            } else {
                let x = ((q - q_body_end) / (1.0 - q_body_end)).min(1.0);
                0.92 * (1.0 - x.powf(tip_power)).max(0.0).sqrt()
            }
        };
        let mut profile = vec![(-0.12 * r, 0.0), (-0.04 * r, 0.45 * r), (0.0, 0.58 * r)];
        for k in 1..=14 {
            let q = k as f64 / 14.0;
            profile.push((q * l, if k == 14 { 0.0 } else { r * shape(q) }));
        }
        let lobes = rng.random_range(3..=4) as f64;
        let lobe_amp = rng.random_range(0.0..0.07);
        let lobe_phase = rng.random_range(0.0..TAU);
        let body = MeshBuilder::lathe(&axis_at, u, v, &profile, 16, &move |t, s| {
            let q = s / l;
            let window = if q > 0.05 && q < 0.85 {
                (PI * (q - 0.05) / 0.8).sin()
            } else {
                0.0
            };
            1.0 + lobe_amp * window * (lobes * t + lobe_phase).cos()
        });
        let g = rng.random_range(0.16..0.28f32);
        let fruit_albedo = [
            g * rng.random_range(0.22..0.4),
            g,
            g * rng.random_range(0.05..0.14),
        ];
        let specular = rng.random_range(0.45..0.8f32);
        let shininess = rng.random_range(30.0..60.0f32);
        let calyx_profile = [
            (-0.3 * r, 0.14 * r),
            (-0.2 * r, 0.32 * r),
            (-0.1 * r, 0.52 * r),
            (0.0, 0.66 * r),
            (0.08 * r, 0.74 * r),
            (0.14 * r, 0.72 * r),
        ];
        let sepal_phase = rng.random_range(0.0..TAU);
        let calyx = MeshBuilder::lathe(&axis_at, u, v, &calyx_profile, 20, &move |t, s| {
            if s >= 0.0 {
                1.0 + 0.08 * (5.0 * t + sepal_phase).cos()
            } else {
                1.0
            }
        });
        // Peduncle: from the pivot down into the calyx, entering along the fruit axis.
        let end = math::sub(j, math::scale(a, 0.2 * r));
        let ctrl = math::sub(end, math::scale(a, d.peduncle_len * 0.6));
        let path: Vec<Vec3> = (0..=6)
            .map(|k| {
                let q = k as f64 / 6.0;
                let p01 = math::lerp(d.pivot, ctrl, q);
                let p12 = math::lerp(ctrl, end, q);
                math::lerp(p01, p12, q)
            })
            .collect();
        let pr = rng.random_range(2.5..3.6);
        let radii: Vec<f64> = (0..path.len())
            .map(|k| pr * (1.0 + 0.15 * k as f64 / 6.0))
            .collect();
        let peduncle = MeshBuilder::tube(&path, &radii, 7);
        let lever_to = Some(j);
        let mut body_style = Self::style(PartKind::Fruit, owner, fruit_albedo);
        body_style.specular = specular;
        body_style.shininess = shininess;
        let mut calyx_style = Self::style(PartKind::Calyx, owner, [0.045, 0.11, 0.025]);
        calyx_style.specular = 0.2;
        calyx_style.shininess = 20.0;
        let peduncle_style = Self::style(PartKind::Peduncle, owner, [0.09, 0.2, 0.05]);
        let parts = vec![
            self.add_swaying(&body, body_style, d.pivot, lever_to, 1.0, channel)?,
            self.add_swaying(&calyx, calyx_style, d.pivot, lever_to, 1.0, channel)?,
            self.add_swaying(&peduncle, peduncle_style, d.pivot, lever_to, 1.0, channel)?,
        ];
        // Twig from the main stem to the peduncle's top (static, part of the plant).
        let stem = self.w.plants[plant as usize].stem_path.clone();
        let from = stem_at_height(&stem, d.pivot[2] + self.rng.random_range(5.0..25.0));
        let mid = math::add(math::lerp(from, d.pivot, 0.5), [0.0, 0.0, 4.0]);
        let twig_path = vec![
            from,
            math::lerp(from, mid, 0.5),
            mid,
            math::lerp(mid, d.pivot, 0.5),
            d.pivot,
        ];
        let twig_radii: Vec<f64> = (0..5).map(|k| 3.0 - 0.2 * k as f64).collect();
        let twig = MeshBuilder::tube(&twig_path, &twig_radii, 6);
        let twig_part = self.add(
            &twig,
            Self::style(PartKind::Branch, Owner::Plant(plant), [0.08, 0.17, 0.05]),
        )?;
        let _ = d.outward;
        self.w.fruits.push(Fruit {
            id: index + 1,
            plant,
            junction_mm: j,
            axis: a,
            across_u: u,
            across_v: v,
            radius_mm: r,
            length_mm: l,
            pivot_mm: d.pivot,
            channel,
            sway_gain: 1.0,
            parts,
            twig_part: Some(twig_part),
            occluders: Vec::new(),
            requested_level: level,
            design_fraction: 0.0,
            design_level: OcclusionLevel::None,
            harvested: false,
            displaced_mm: [0.0; 3],
            damaged: false,
        });
        self.rejected.push(false);
        Ok(())
    }

    fn reject_fruit(&mut self, i: usize) {
        self.rejected[i] = true;
        let f = &self.w.fruits[i];
        let mut parts = f.parts.clone();
        parts.extend(f.twig_part);
        parts.extend(f.occluders.iter().copied());
        for p in parts {
            self.w.scene.parts[p].removed = true;
        }
        self.fruit_boxes[i] = None;
    }

    /// Clears every junction of things that were not put there on purpose: leaves hanging in
    /// front of a box (with a margin for sway) are removed; a fruit whose box is blocked by a
    /// stem, a branch or another fruit is dropped.
    fn clear_junctions(&mut self) {
        let cam = self.cam;
        for _ in 0..8 {
            let mut changed = false;
            for i in 0..self.w.fruits.len() {
                if self.rejected[i] {
                    continue;
                }
                let Some((_, cov)) =
                    truth::measure_fruit_fresh(&self.w, &mut self.renderer, i, &cam, 0.0, CLEAR_MARGIN_PX)
                else {
                    self.reject_fruit(i);
                    changed = true;
                    continue;
                };
                for (id, _) in cov.by_part {
                    match describe_part(&self.w, id) {
                        Some((PartKind::Leaf, _)) => {
                            if let Some(p) = self.w.scene.parts.iter_mut().find(|p| p.pixel_id == id) {
                                p.removed = true;
                            }
                            changed = true;
                        }
                        _ => {
                            self.reject_fruit(i);
                            changed = true;
                            break;
                        }
                    }
                }
            }
            if !changed {
                break;
            }
        }
    }

    fn occluder_mesh(&self, i: usize, o: &OccluderDraw, lateral: f64) -> MeshBuilder {
        let f = &self.w.fruits[i];
        let j = f.junction_mm;
        let view = math::normalize(math::sub(j, self.cam.t));
        let q = math::sub(j, math::scale(view, o.in_front_mm));
        let down = [0.0, 0.0, -1.0];
        let d0 = math::normalize(math::sub(down, math::scale(view, math::dot(view, down))));
        let dir = math::mat_vec(&math::rot_axis(view, o.angle), d0);
        let lat = math::normalize(math::cross(view, dir));
        let centre = math::add(
            math::add(q, math::scale(lat, o.side * lateral)),
            math::scale(dir, o.along * o.length),
        );
        let base = math::sub(centre, math::scale(dir, 0.42 * o.length));
        let normal = math::mat_vec(&math::rot_axis(dir, o.tilt), math::scale(view, -1.0));
        MeshBuilder::leaf(base, dir, normal, o.length, o.width, o.fold, [0.0, 0.0, -0.04])
    }

    fn coverage_now(&mut self, i: usize) -> Option<f64> {
        let cam = self.cam;
        truth::measure_fruit_fresh(&self.w, &mut self.renderer, i, &cam, 0.0, 0.0).map(|(f, _)| f)
    }

    /// Places a leaf in front of every junction that asks for occlusion, sliding it sideways
    /// (bisection on the measured covered fraction) until the level's target is met, and
    /// checking that no other junction changed level.
    fn occluders(&mut self) -> Result<(), WorldError> {
        let n = self.w.fruits.len();
        let mut designed = vec![false; n];
        let mut current: Vec<f64> = vec![0.0; n];
        for (i, c) in current.iter_mut().enumerate() {
            if self.rejected[i] {
                continue;
            }
            *c = self.coverage_now(i).unwrap_or(0.0);
        }
        for i in 0..n {
            if self.rejected[i] || self.w.fruits[i].requested_level == OcclusionLevel::None {
                designed[i] = true;
                continue;
            }
            let target = self.w.fruits[i].requested_level.design_target();
            let level = self.w.fruits[i].requested_level;
            let plant = self.w.fruits[i].plant;
            let mut placed = None;
            for attempt in 0..8 {
                let grow = 1.0 + 0.2 * attempt as f64;
                let rng = &mut self.rng;
                let length = rng.random_range(70.0..105.0) * grow;
                let o = OccluderDraw {
                    in_front_mm: rng.random_range(30.0..70.0),
                    angle: rng.random_range(-0.8..0.8),
                    side: if rng.random::<bool>() { 1.0 } else { -1.0 },
                    along: rng.random_range(-0.12..0.12),
                    length,
                    width: length * rng.random_range(0.38..0.48),
                    tilt: rng.random_range(-0.35..0.35),
                    fold: rng.random_range(0.05..0.2),
                };
                let radius = self.w.fruits[i].radius_mm;
                let max_lateral = 0.5 * o.width + radius + 15.0;
                let mesh = self.occluder_mesh(i, &o, max_lateral);
                let style = self.leaf_style(Owner::Plant(plant));
                let ch = self.channel();
                let centre = mesh.positions[mesh.positions.len() / 2];
                let k = self.add_swaying(&mesh, style, mesh.positions[0], Some(centre), 1.0, ch)?;
                let set = |b: &mut Self, lateral: f64| {
                    let m = b.occluder_mesh(i, &o, lateral);
                    b.w.scene.replace(k, &m);
                    let base = m.positions[0];
                    if let Motion::Sway { channel, gain, .. } = b.w.scene.parts[k].motion {
                        b.w.scene.parts[k].motion = Motion::Sway {
                            pivot: base,
                            lever: math::sub(b.w.scene.parts[k].center, base),
                            channel,
                            gain,
                        };
                    }
                };
                set(self, 0.0);
                let full = self.coverage_now(i).unwrap_or(0.0);
                if full < target + 0.05 {
                    self.w.scene.parts[k].removed = true;
                    continue;
                }
                let (mut lo, mut hi) = (0.0, max_lateral);
                let mut frac = full;
                for _ in 0..14 {
                    let mid = 0.5 * (lo + hi);
                    set(self, mid);
                    frac = self.coverage_now(i).unwrap_or(0.0);
                    if (frac - target).abs() < 0.02 {
                        break;
                    }
                    if frac > target {
                        lo = mid;
                    } else {
                        hi = mid;
                    }
                }
                if OcclusionLevel::from_fraction(frac) != level || (frac - target).abs() > 0.08 {
                    self.w.scene.parts[k].removed = true;
                    continue;
                }
                // No other junction may change level because of this leaf.
                let mut disturbs = false;
                for jx in 0..n {
                    if jx == i || self.rejected[jx] {
                        continue;
                    }
                    let now = self.coverage_now(jx).unwrap_or(0.0);
                    let moved = (now - current[jx]).abs() > 0.03;
                    if moved
                        && (!designed[jx]
                            || OcclusionLevel::from_fraction(now)
                                != OcclusionLevel::from_fraction(current[jx]))
                    {
                        disturbs = true;
                        break;
                    }
                }
                if disturbs {
                    self.w.scene.parts[k].removed = true;
                    continue;
                }
                placed = Some((k, frac));
                break;
            }
            if let Some((k, frac)) = placed {
                self.w.fruits[i].occluders.push(k);
                current[i] = frac;
            }
            designed[i] = true;
        }
        Ok(())
    }

    /// Measures every fruit once more on a full render, drops rejected fruit and renumbers.
    fn finish(mut self) -> Result<World, WorldError> {
        let cam = self.cam;
        let (w, h) = (self.renderer.width(), self.renderer.height());
        self.renderer.render_ids(&self.w, &cam, 0.0, Window::full(w, h));
        let mut mismatches = 0;
        for i in 0..self.w.fruits.len() {
            if self.rejected[i] {
                continue;
            }
            match truth::measure_fruit(&self.w, &self.renderer, i, &cam, 0.0) {
                Some((ft, _)) => {
                    let f = &mut self.w.fruits[i];
                    f.design_fraction = ft.occlusion_fraction;
                    f.design_level = ft.occlusion_level;
                    if f.design_level != f.requested_level {
                        mismatches += 1;
                    }
                }
                None => self.reject_fruit(i),
            }
        }
        // Renumber the kept fruit 1..n and point their parts at the new indices.
        let mut map = vec![u32::MAX; self.w.fruits.len()];
        let mut kept = Vec::new();
        for (i, f) in std::mem::take(&mut self.w.fruits).into_iter().enumerate() {
            if !self.rejected[i] {
                map[i] = kept.len() as u32;
                kept.push(f);
            }
        }
        for (k, f) in kept.iter_mut().enumerate() {
            f.id = k as u32 + 1;
        }
        for p in &mut self.w.scene.parts {
            if let Owner::Fruit(old) = p.owner {
                p.owner = Owner::Fruit(map[old as usize]);
            }
        }
        self.w.fruits = kept;
        self.w.design_mismatches = mismatches;
        self.w.static_version = next_static_version();
        Ok(self.w)
    }
}
