//! Occlusion: leaves placed on purpose in front of junctions until each fruit reaches its
//! requested occlusion level, measured from renders; everything else is kept clear of the boxes.

use super::*;

/// Extra margin (px) around a junction box inside which no leaf may hang unless placed on
/// purpose: leaves sway more than fruit and must not drift into a box.
const CLEAR_MARGIN_PX: f64 = 14.0;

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
    /// Clears every junction of things that were not put there on purpose: leaves hanging in
    /// front of a box (with a margin for sway) are removed; a fruit whose box is blocked by a
    /// stem, a branch or another fruit is dropped.
    pub(super) fn clear_junctions(&mut self) {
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
    pub(super) fn occluders(&mut self) -> Result<(), WorldError> {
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
}
