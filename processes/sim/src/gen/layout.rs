//! Where each pot stands. `sim.layout = "envelope"`: as an operator sets pots in front of the
//! arm, every plant's fruiting zone (the heights and the ring around the stem where fruit
//! hang, widened by the stem's largest lean), as far as the camera at the initial pose sees
//! it, lies inside the arm's picking envelope; `"free"`: the camera distance band only.

use super::*;
use pepper_config::FieldLayout;

/// Candidate pot distances from the camera are tried this far apart.
const STEP_MM: f64 = 20.0;
/// Room left around the fruiting zone inside the envelope: picks aim at estimated junctions.
const AIM_MARGIN_MM: f64 = 30.0;
/// The nearest a pot may stand to the camera (the config's lower bound for the band).
const NEAREST_MM: f64 = 200.0;

impl Builder {
    /// Distance from the design camera, along its horizontal forward direction, of the pot of a
    /// plant `lateral_mm` to the side, for row `row`.
    pub(super) fn plant_distance(&mut self, lateral_mm: f64, row: usize) -> f64 {
        let sim = &self.w.spec.sim;
        let row_mm = row as f64 * sim.row_spacing_m * 1000.0;
        let (lo, hi) = (
            sim.min_distance_m * 1000.0 + row_mm,
            sim.max_distance_m * 1000.0 + row_mm,
        );
        if sim.layout == FieldLayout::Free {
            return self.rng.random_range(lo..=hi);
        }
        // Every candidate distance where the seen zone is wholly pickable (a miss ends the
        // check early: world generation runs at every stage start).
        let n = ((hi - NEAREST_MM) / STEP_MM).floor().max(0.0) as usize;
        let distances: Vec<f64> = (0..=n).map(|k| NEAREST_MM + k as f64 * STEP_MM).collect();
        let full: Vec<f64> = distances
            .iter()
            .copied()
            .filter(|d| self.zone_fits(*d, lateral_mm))
            .collect();
        let in_band: Vec<f64> = full.iter().copied().filter(|d| *d >= lo && *d <= hi).collect();
        let pick = |rng: &mut ChaCha8Rng, v: &[f64]| v[rng.random_range(0..v.len())];
        if !in_band.is_empty() {
            pick(&mut self.rng, &in_band)
        } else if !full.is_empty() {
            // Nearer than the band: the camera then sees the plant from closer.
            let far = full.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let near: Vec<f64> = full.iter().copied().filter(|d| *d >= far - 60.0).collect();
            pick(&mut self.rng, &near)
        } else {
            // Nowhere wholly inside (a very wide row): the distance that covers most of it
            // (samples the camera sees, of which the arm can pick).
            let scored: Vec<(f64, usize, usize)> = distances
                .iter()
                .map(|d| {
                    let (seen, inside) = self.zone_coverage(*d, lateral_mm);
                    (*d, seen, inside)
                })
                .collect();
            let best = scored.iter().map(|(_, _, c)| *c).max().unwrap_or(0);
            let v: Vec<f64> = scored
                .iter()
                .filter(|(_, _, c)| *c == best)
                .map(|(d, _, _)| *d)
                .collect();
            if v.is_empty() {
                self.rng.random_range(lo..=hi)
            } else {
                pick(&mut self.rng, &v)
            }
        }
    }

    pub(super) fn pot_base(&self, dist_mm: f64, lateral_mm: f64) -> Vec3 {
        let c = self.cam.t;
        [
            c[0] + self.forward[0] * dist_mm + self.right[0] * lateral_mm,
            c[1] + self.forward[1] * dist_mm + self.right[1] * lateral_mm,
            self.w.ground_z_mm,
        ]
    }

    /// Points of the fruiting zone of a pot at this place: at its lowest, middle and highest
    /// junction heights (over the pot heights and plant heights [`Builder::plant`] draws), on
    /// rings around the pot axis out to the largest junction radius plus the stem's largest
    /// lean, facing the camera as fruit do.
    fn zone_samples(&self, dist_mm: f64, lateral_mm: f64) -> Vec<Vec3> {
        let base = self.pot_base(dist_mm, lateral_mm);
        let (pot_lo, pot_hi, h_lo, h_hi) = (200.0, 260.0, 560.0, 760.0);
        let (z_lo, z_hi) = (base[2] + pot_lo + 0.3 * h_lo, base[2] + pot_hi + 0.9 * h_hi);
        let c = self.cam.t;
        let to_cam = math::normalize([c[0] - base[0], c[1] - base[1], 0.0]);
        let az0 = to_cam[1].atan2(to_cam[0]);
        let mut out = Vec::new();
        for k in 0..=6 {
            let z = z_lo + (z_hi - z_lo) * k as f64 / 6.0;
            // The stem leans any way by up to 0.12 rad over its height above the soil, and its
            // wobble adds as much again; fruit hang 35-110 mm from it, facing the camera within 1.2 rad.
            let lean = 0.22 * (z - base[2] - pot_lo).max(0.0);
            for j in 0..=8 {
                // The unleaned axis, then eight lean directions.
                let (dx, dy) = if j == 0 {
                    (0.0, 0.0)
                } else {
                    let t = f64::from(j) * std::f64::consts::FRAC_PI_4;
                    (t.cos(), t.sin())
                };
                let stem = [base[0] + lean * dx, base[1] + lean * dy, z];
                out.push(stem);
                for rho in [35.0, 75.0, 110.0] {
                    for a in [-1.2, -0.6, 0.0, 0.6, 1.2] {
                        let az = az0 + a;
                        out.push([stem[0] + rho * az.cos(), stem[1] + rho * az.sin(), z]);
                    }
                }
            }
        }
        out
    }

    /// The zone's samples the design camera sees (a fruit the camera cannot see is not kept:
    /// `fruit_fits`).
    fn seen_samples(&self, dist_mm: f64, lateral_mm: f64) -> Vec<Vec3> {
        let (w, h) = (self.renderer.width() as f64, self.renderer.height() as f64);
        let margin = 30.0;
        self.zone_samples(dist_mm, lateral_mm)
            .into_iter()
            .filter(|p| {
                self.project(*p)
                    .is_some_and(|[u, v]| u >= margin && v >= margin && u <= w - margin && v <= h - margin)
            })
            .collect()
    }

    /// A sample the arm can pick with room to spare where the envelope ends: deeper along the
    /// approach, higher up and farther out from the base column (where the box and the reach
    /// bind).
    pub(super) fn pickable(&self, p: &Vec3) -> bool {
        let e = &self.w.spec.envelope;
        let a = e.approach_axis();
        let deeper = math::scale(math::normalize([a.x, a.y, 0.0]), AIM_MARGIN_MM);
        let out = math::scale(math::normalize([p[0], p[1], 0.0]), AIM_MARGIN_MM);
        e.contains(*p)
            && e.contains(math::add(*p, deeper))
            && e.contains(math::add(*p, out))
            && e.contains(math::add(*p, [0.0, 0.0, AIM_MARGIN_MM]))
    }

    /// Of the zone's samples, how many the design camera sees and how many of those the arm
    /// can pick.
    fn zone_coverage(&self, dist_mm: f64, lateral_mm: f64) -> (usize, usize) {
        let seen = self.seen_samples(dist_mm, lateral_mm);
        let inside = seen.iter().filter(|p| self.pickable(p)).count();
        (seen.len(), inside)
    }

    /// Every seen sample is pickable (and some are seen); the highest first, where the reach
    /// binds, so that a miss is found early.
    fn zone_fits(&self, dist_mm: f64, lateral_mm: f64) -> bool {
        let seen = self.seen_samples(dist_mm, lateral_mm);
        !seen.is_empty() && seen.iter().rev().all(|p| self.pickable(p))
    }
}

#[cfg(test)]
mod tests {
    use crate::world::World;
    use pepper_config::{Config, FieldLayout};

    fn world(base: &Config, seed: u64, layout: FieldLayout) -> World {
        let mut cfg = base.clone();
        cfg.camera.width = 640;
        cfg.camera.height = 360;
        cfg.sim.seed = seed;
        cfg.sim.layout = layout;
        World::from_config(&cfg).expect("world")
    }

    /// The check, for the built-in defaults and for config/sim.toml (what `pepper run`
    /// and `pepper eval harvest` use): three-plant fields with the default layout, seeds 0-20
    /// (`pepper eval harvest` starts at seed 1), every fruit lies where the arm can pick it: the
    /// FR5's closed-form IK with the 185 mm tool has a solution at the picking orientation for
    /// its junction, its approach point P and the advance between them, all inside the
    /// workspace box that hwio enforces. The free layout on the same seeds leaves fruit out of reach, so this fails if
    /// the layout stops using the envelope.
    #[test]
    fn default_fields_put_every_fruit_inside_the_picking_envelope() {
        let sim_toml = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/sim.toml");
        // Its hand-eye file path is relative to the repo root; this test runs in the crate's
        // folder and needs only the arm and the field.
        let text = std::fs::read_to_string(&sim_toml).expect("config/sim.toml");
        let text: String = text
            .lines()
            .filter(|l| !l.trim_start().starts_with("hand_eye_path"))
            .map(|l| format!("{l}\n"))
            .collect();
        let shipped = Config::from_toml_str(&text, &sim_toml).expect("config/sim.toml parses");
        for (name, base) in [("defaults", Config::default()), ("config/sim.toml", shipped)] {
            let (mut fruit, mut outside, mut free_outside, mut levels) = (0, Vec::new(), 0, [0usize; 4]);
            for seed in 0..=20 {
                let w = world(&base, seed, FieldLayout::Envelope);
                assert_eq!(w.plants.len(), 3);
                let e = w.spec.envelope;
                for f in &w.fruits {
                    fruit += 1;
                    levels[f.design_level.index()] += 1;
                    if !e.contains(f.junction_mm) {
                        outside.push((seed, f.id, f.junction_mm));
                    }
                }
                if seed <= 3 {
                    let free = world(&base, seed, FieldLayout::Free);
                    free_outside += free.fruits.iter().filter(|f| !e.contains(f.junction_mm)).count();
                }
            }
            eprintln!(
                "{name}: {fruit} fruit on 21 fields, levels {levels:?}, free layout outside {free_outside}"
            );
            assert!(fruit >= 63, "{name}: {fruit} fruit on 21 fields");
            assert!(
                outside.is_empty(),
                "{name}: {} of {fruit} fruit out of reach: {outside:?}",
                outside.len()
            );
            // The occlusion mix is the generator's as before: every level present in numbers.
            assert!(levels.iter().all(|n| *n * 8 >= fruit), "{name}: {levels:?}");
            assert!(
                free_outside > 0,
                "{name}: the free layout reaches beyond the envelope"
            );
        }
    }
}
