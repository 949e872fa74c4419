//! Field generation from a seed: a row (or rows) of potted pepper plants in front of the
//! camera's design view, fruit hung on peduncles from twigs, and leaves placed on purpose in
//! front of junctions to reach each fruit's requested occlusion level, measured from renders.

mod fruit;
mod layout;
mod occlusion;

use crate::contact::{Capsule, PlantElement};
use crate::light::Light;
use crate::math::{self, Pose, Vec3};
use crate::render::{Renderer, Window};
use crate::scene::{MeshBuilder, Motion, Owner, PartKind, PartStyle};
use crate::texture::Texture;
use crate::truth::{self, describe_part};
use crate::wind::{mix64, Channel, Wind};
use crate::world::{
    next_static_version, Fruit, OcclusionLevel, Plant, RestSolid, World, WorldError, WorldSpec, WorldState,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f64::consts::{PI, TAU};

const UP: Vec3 = [0.0, 0.0, 1.0];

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
            solids: Vec::new(),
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

fn point_on_path(path: &[Vec3], q: f64) -> Vec3 {
    let x = q.clamp(0.0, 1.0) * (path.len() - 1) as f64;
    let k = (x.floor() as usize).min(path.len() - 2);
    math::lerp(path[k], path[k + 1], x - k as f64)
}

impl Builder {
    fn channel(&mut self) -> u32 {
        let r: [f64; 7] = std::array::from_fn(|_| self.rng.random());
        self.w.channels.push(Channel::from_unit_randoms(r));
        (self.w.channels.len() - 1) as u32
    }

    /// The capsules of a tube (one per segment, the larger end radius) as part `part`'s solids.
    fn tube_solids(&mut self, part: usize, element: PlantElement, path: &[Vec3], radii: &[f64]) {
        for k in 0..path.len().saturating_sub(1) {
            let r = radii
                .get(k)
                .copied()
                .unwrap_or(0.0)
                .max(radii.get(k + 1).copied().unwrap_or(0.0));
            self.w.solids.push(RestSolid {
                element,
                part,
                capsule: Capsule {
                    a: path[k],
                    b: path[k + 1],
                    radius_mm: r,
                },
            });
        }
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
            let dist = self.plant_distance(lateral, row);
            far = far.max(dist);
            let base = self.pot_base(dist, lateral);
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
        let part = self.add(
            &MeshBuilder::tube(&stem, &radii, 8),
            Self::style(PartKind::Stem, owner, stem_color),
        )?;
        self.tube_solids(part, PlantElement::MainStem, &stem, &radii);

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
            let part = self.add(
                &MeshBuilder::tube(&path, &radii, 6),
                Self::style(PartKind::Branch, owner, stem_color),
            )?;
            self.tube_solids(part, PlantElement::Branch, &path, &radii);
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
        let part = self.add_swaying(&mesh, style, node, None, gain, ch)?;
        // The blade as two capsules along its midrib (it droops), as thick as its half-width.
        let at = |q: f64| {
            math::add(
                math::add(node, math::scale(dir, q * length)),
                math::scale(droop, q * q * length),
            )
        };
        let path = [node, at(0.5), at(1.0)];
        self.tube_solids(
            part,
            PlantElement::Leaf,
            &path,
            &[width * 0.3, width * 0.3, width * 0.15],
        );
        Ok(part)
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
