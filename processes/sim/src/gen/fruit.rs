//! Fruit: drawn on a peduncle from a twig at a height on its plant, kept only where it fits
//! beside every stem and fruit already there and its boxes stay clear at the design view.

use super::*;

fn seg_seg_distance(p1: Vec3, q1: Vec3, p2: Vec3, q2: Vec3) -> f64 {
    crate::contact::segment_distance(p1, q1, p2, q2)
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

impl Builder {
    pub(super) fn project(&self, p: Vec3) -> Option<[f64; 2]> {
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
        // Where a pot stands at the envelope's edge (the row's far end, high up), a fruit
        // hanging beyond the arm's reach is not kept: the field holds what an operator would
        // set in front of the arm (docs/sim.md "Field layout").
        if self.w.spec.sim.layout == pepper_config::FieldLayout::Envelope && !self.pickable(&d.junction) {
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
    pub(super) fn fruit(&mut self, plant: u32, level: OcclusionLevel) -> Result<(), WorldError> {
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
        // Solids: the pericarp below the shoulder along its (slightly bent) axis (the jaws grip
        // the peduncle at the junction, above it), the peduncle along its curve.
        let top = (0.12 * l + r).min(0.5 * l);
        let body_path: Vec<Vec3> = (0..=3)
            .map(|k| axis_at(top + (0.9 * l - top) * k as f64 / 3.0))
            .collect();
        self.tube_solids(parts[0], PlantElement::Fruit, &body_path, &[0.9 * r; 4]);
        self.tube_solids(parts[2], PlantElement::Peduncle, &path, &radii);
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
        self.tube_solids(twig_part, PlantElement::Branch, &twig_path, &twig_radii);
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

    pub(super) fn reject_fruit(&mut self, i: usize) {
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
}
