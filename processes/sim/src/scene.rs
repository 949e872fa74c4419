//! Renderable geometry: one vertex/triangle pool in the base frame (mm, at rest) and parts that
//! move rigidly (a leaf, a fruit body, a pot). Builders make the simple shapes the field needs:
//! tubes (stems, peduncles), surfaces of revolution (fruit, calyx, pot) and leaf blades.

use crate::math::{self, Vec3};
use std::ops::Range;

/// What a part is; the renderer shades by it and ground truth asks "is this the fruit's own
/// surface or something in front of it".
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum PartKind {
    Pot,
    Soil,
    Stem,
    Branch,
    Leaf,
    Peduncle,
    Calyx,
    Fruit,
}

/// Who a part belongs to: moving or removing a fruit moves or removes all its parts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Owner {
    Plant(u32),
    /// Index into `World::fruits`.
    Fruit(u32),
}

/// How a part moves in the wind.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Motion {
    /// Never moves (pots, stems, branches): rendered into the cached static layer.
    Static,
    /// Rotates about `pivot` so that the point `lever` (mm from the pivot) swings by the wind
    /// displacement of channel `channel`, scaled by `gain`.
    Sway {
        pivot: Vec3,
        lever: Vec3,
        channel: u32,
        gain: f64,
    },
}

#[derive(Debug, Clone, PartialEq)]
pub struct Part {
    /// Pixel id written into the id buffer (0 is background); unique per part.
    pub pixel_id: u16,
    pub kind: PartKind,
    pub owner: Owner,
    pub verts: Range<u32>,
    pub tris: Range<u32>,
    /// Leaves are open sheets: both faces are drawn, each with its own color.
    pub two_sided: bool,
    pub motion: Motion,
    /// Linear albedo of the front face and of the back face (two-sided parts).
    pub albedo: [f32; 3],
    pub albedo_back: [f32; 3],
    /// Specular strength and exponent (glossy fruit skin, waxy leaves).
    pub specular: f32,
    pub shininess: f32,
    /// Bounding sphere at rest, base frame.
    pub center: Vec3,
    pub radius: f64,
    /// Removed from the scene (a leaf cleared during occlusion design); kept so indices hold.
    pub removed: bool,
}

/// All geometry of a field.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Scene {
    pub positions: Vec<[f32; 3]>,
    pub normals: Vec<[f32; 3]>,
    pub tris: Vec<[u32; 3]>,
    pub parts: Vec<Part>,
}

/// Appearance and behaviour of a part being built.
#[derive(Debug, Clone, Copy)]
pub struct PartStyle {
    pub kind: PartKind,
    pub owner: Owner,
    pub two_sided: bool,
    pub motion: Motion,
    pub albedo: [f32; 3],
    pub albedo_back: [f32; 3],
    pub specular: f32,
    pub shininess: f32,
}

/// Geometry of one part before it is added.
#[derive(Debug, Clone, Default)]
pub struct MeshBuilder {
    pub positions: Vec<Vec3>,
    pub tris: Vec<[u32; 3]>,
}

impl MeshBuilder {
    fn vertex(&mut self, p: Vec3) -> u32 {
        self.positions.push(p);
        (self.positions.len() - 1) as u32
    }

    /// Area-weighted vertex normals (outward for the counter-clockwise winding used here).
    fn normals(&self) -> Vec<Vec3> {
        let mut n = vec![[0.0; 3]; self.positions.len()];
        for t in &self.tris {
            let [a, b, c] = t.map(|i| self.positions[i as usize]);
            let f = math::cross(math::sub(b, a), math::sub(c, a));
            for i in t {
                n[*i as usize] = math::add(n[*i as usize], f);
            }
        }
        n.into_iter().map(math::normalize).collect()
    }

    /// Rings of vertices stitched into a surface. Winding is parametric: with ring angle
    /// increasing counter-clockwise about the direction in which the rings advance, the
    /// normals `d/dtheta x d/ds` point outward, whatever the profile does (a pot's rim that
    /// turns inward still faces up).
    fn stitch(&mut self, rings: &[Vec<u32>]) {
        for k in 0..rings.len().saturating_sub(1) {
            let (a, b) = (&rings[k], &rings[k + 1]);
            let n = a.len();
            for i in 0..n {
                let j = (i + 1) % n;
                self.tris.push([a[i], a[j], b[j]]);
                self.tris.push([a[i], b[j], b[i]]);
            }
        }
    }

    /// Closes a ring with a fan to `apex`; `at_start` when the apex lies before the first ring.
    fn cap(&mut self, ring: &[u32], apex: Vec3, at_start: bool) {
        let a = self.vertex(apex);
        let n = ring.len();
        for i in 0..n {
            let j = (i + 1) % n;
            if at_start {
                self.tris.push([a, ring[j], ring[i]]);
            } else {
                self.tris.push([a, ring[i], ring[j]]);
            }
        }
    }

    /// A generalised cylinder along `path` with radius `radii[k]` at each path point, capped.
    pub fn tube(path: &[Vec3], radii: &[f64], sides: usize) -> Self {
        let mut m = Self::default();
        if path.len() < 2 || radii.len() != path.len() || sides < 3 {
            return m;
        }
        // Parallel-transported frame so the tube does not twist.
        let mut tangent = math::normalize(math::sub(path[1], path[0]));
        let mut u = math::any_perpendicular(tangent);
        let mut rings = Vec::with_capacity(path.len());
        for k in 0..path.len() {
            let next_t = if k + 1 < path.len() {
                math::normalize(math::sub(path[k + 1], path[k]))
            } else {
                tangent
            };
            let t = math::normalize(math::add(tangent, next_t));
            let t = if math::norm(t) > 0.0 { t } else { next_t };
            u = math::normalize(math::sub(u, math::scale(t, math::dot(u, t))));
            let v = math::cross(t, u);
            let ring: Vec<u32> = (0..sides)
                .map(|i| {
                    let a = i as f64 / sides as f64 * std::f64::consts::TAU;
                    let off = math::add(
                        math::scale(u, a.cos() * radii[k]),
                        math::scale(v, a.sin() * radii[k]),
                    );
                    m.vertex(math::add(path[k], off))
                })
                .collect();
            rings.push(ring);
            tangent = next_t;
        }
        // (u, v, t) is right-handed (v = t x u), as the parametric winding needs.
        m.stitch(&rings);
        let n = path.len();
        let (first, last) = (rings[0].clone(), rings[n - 1].clone());
        let back = math::normalize(math::sub(path[0], path[1]));
        let fwd = math::normalize(math::sub(path[n - 1], path[n - 2]));
        m.cap(
            &first,
            math::add(path[0], math::scale(back, radii[0] * 0.3)),
            true,
        );
        m.cap(
            &last,
            math::add(path[n - 1], math::scale(fwd, radii[n - 1] * 0.3)),
            false,
        );
        m
    }

    /// A surface of revolution about the curve `axis_at(s)`: `profile` lists `(s, r)` from one
    /// end to the other; `radius_mod(theta, s)` scales the radius (lobes, sepals). Ends whose
    /// radius is zero become a point; others stay open.
    pub fn lathe(
        axis_at: &dyn Fn(f64) -> Vec3,
        u: Vec3,
        v: Vec3,
        profile: &[(f64, f64)],
        sides: usize,
        radius_mod: &dyn Fn(f64, f64) -> f64,
    ) -> Self {
        let mut m = Self::default();
        if profile.len() < 2 || sides < 3 {
            return m;
        }
        // Make (u, v, axis) right-handed for the parametric winding.
        let (s0, s1) = (profile[0].0, profile[profile.len() - 1].0);
        let d = math::sub(axis_at(s1), axis_at(s0));
        let (u, v) = if math::dot(math::cross(u, v), d) >= 0.0 {
            (u, v)
        } else {
            (v, u)
        };
        let mut rings = Vec::new();
        let mut apex_start = None;
        let mut apex_end = None;
        for (k, &(s, r)) in profile.iter().enumerate() {
            let c = axis_at(s);
            if r <= 1e-9 {
                if k == 0 {
                    apex_start = Some(c);
                } else {
                    apex_end = Some(c);
                }
                continue;
            }
            let ring: Vec<u32> = (0..sides)
                .map(|i| {
                    let a = i as f64 / sides as f64 * std::f64::consts::TAU;
                    let rr = r * radius_mod(a, s);
                    let off = math::add(math::scale(u, a.cos() * rr), math::scale(v, a.sin() * rr));
                    m.vertex(math::add(c, off))
                })
                .collect();
            rings.push(ring);
        }
        if rings.is_empty() {
            return m;
        }
        m.stitch(&rings);
        if let Some(a) = apex_start {
            let ring = rings[0].clone();
            m.cap(&ring, a, true);
        }
        if let Some(a) = apex_end {
            let ring = rings[rings.len() - 1].clone();
            m.cap(&ring, a, false);
        }
        m
    }

    /// A leaf blade from `base` along `dir` (unit), `normal` its upper side: lanceolate outline,
    /// a V-fold about the midrib, and a droop that displaces the blade by `droop * q^2 * length`
    /// at fraction `q` of its length (so the tip bends the most).
    pub fn leaf(
        base: Vec3,
        dir: Vec3,
        normal: Vec3,
        length: f64,
        width: f64,
        fold: f64,
        droop: Vec3,
    ) -> Self {
        let mut m = Self::default();
        let side = math::normalize(math::cross(normal, dir));
        let stations = 8;
        let across = [-1.0, -0.5, 0.0, 0.5, 1.0];
        let mut grid = Vec::new();
        for i in 0..=stations {
            let q = i as f64 / stations as f64;
            // Half-width: zero at base and tip, widest at about 40 % of the length.
            let half = 0.5 * width * (std::f64::consts::PI * q).sin().powf(0.8) * (1.15 - 0.35 * q);
            let centre = math::add(
                math::add(base, math::scale(dir, q * length)),
                math::scale(droop, q * q * length),
            );
            let row: Vec<u32> = across
                .iter()
                .map(|a: &f64| {
                    let p = math::add(centre, math::scale(side, a * half));
                    let p = math::add(p, math::scale(normal, fold * a.abs() * half));
                    m.vertex(p)
                })
                .collect();
            grid.push(row);
        }
        for i in 0..stations {
            for j in 0..across.len() - 1 {
                let (a, b, c, d) = (grid[i][j], grid[i][j + 1], grid[i + 1][j + 1], grid[i + 1][j]);
                // Counter-clockwise seen from the `normal` side. The quad's diagonals decide:
                // at the base and tip one edge collapses to a point, so a single triangle's
                // normal would be zero there and pick the winding at random.
                let pos = |k: u32| m.positions[k as usize];
                let f = math::cross(math::sub(pos(c), pos(a)), math::sub(pos(d), pos(b)));
                if math::dot(f, normal) >= 0.0 {
                    m.tris.push([a, b, c]);
                    m.tris.push([a, c, d]);
                } else {
                    m.tris.push([a, c, b]);
                    m.tris.push([a, d, c]);
                }
            }
        }
        m
    }

    /// Moves every vertex by `f`.
    pub fn map(&mut self, f: &dyn Fn(Vec3) -> Vec3) {
        for p in &mut self.positions {
            *p = f(*p);
        }
    }
}

impl Scene {
    /// Adds a part and returns its index. Pixel ids are assigned in order; a scene holds at
    /// most 65535 parts.
    pub fn add(&mut self, mesh: &MeshBuilder, style: PartStyle) -> Option<usize> {
        let index = self.parts.len();
        let pixel_id = u16::try_from(index + 1).ok()?;
        let v0 = self.positions.len() as u32;
        let t0 = self.tris.len() as u32;
        let normals = mesh.normals();
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for (p, n) in mesh.positions.iter().zip(&normals) {
            self.positions.push([p[0] as f32, p[1] as f32, p[2] as f32]);
            self.normals.push([n[0] as f32, n[1] as f32, n[2] as f32]);
            for i in 0..3 {
                lo[i] = lo[i].min(p[i]);
                hi[i] = hi[i].max(p[i]);
            }
        }
        for t in &mesh.tris {
            self.tris.push(t.map(|i| i + v0));
        }
        let center = if mesh.positions.is_empty() {
            [0.0; 3]
        } else {
            math::lerp(lo, hi, 0.5)
        };
        let radius = mesh
            .positions
            .iter()
            .map(|p| math::norm(math::sub(*p, center)))
            .fold(0.0, f64::max);
        self.parts.push(Part {
            pixel_id,
            kind: style.kind,
            owner: style.owner,
            verts: v0..self.positions.len() as u32,
            tris: t0..self.tris.len() as u32,
            two_sided: style.two_sided,
            motion: style.motion,
            albedo: style.albedo,
            albedo_back: style.albedo_back,
            specular: style.specular,
            shininess: style.shininess,
            center,
            radius,
            removed: false,
        });
        Some(index)
    }

    /// Replaces the geometry of a part in place (same vertex and triangle counts), used while
    /// designing occluders.
    pub fn replace(&mut self, index: usize, mesh: &MeshBuilder) -> bool {
        let Some(part) = self.parts.get(index) else {
            return false;
        };
        let (vr, tr) = (part.verts.clone(), part.tris.clone());
        if mesh.positions.len() != vr.len() || mesh.tris.len() != tr.len() {
            return false;
        }
        let normals = mesh.normals();
        let v0 = vr.start;
        for (k, (p, n)) in mesh.positions.iter().zip(&normals).enumerate() {
            self.positions[vr.start as usize + k] = [p[0] as f32, p[1] as f32, p[2] as f32];
            self.normals[vr.start as usize + k] = [n[0] as f32, n[1] as f32, n[2] as f32];
        }
        for (k, t) in mesh.tris.iter().enumerate() {
            self.tris[tr.start as usize + k] = t.map(|i| i + v0);
        }
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for p in &mesh.positions {
            for i in 0..3 {
                lo[i] = lo[i].min(p[i]);
                hi[i] = hi[i].max(p[i]);
            }
        }
        let center = math::lerp(lo, hi, 0.5);
        let radius = mesh
            .positions
            .iter()
            .map(|p| math::norm(math::sub(*p, center)))
            .fold(0.0, f64::max);
        let part = &mut self.parts[index];
        part.center = center;
        part.radius = radius;
        // A swaying part's lever ends at its new centre.
        if let Motion::Sway { pivot, lever, .. } = &mut part.motion {
            *lever = math::sub(center, *pivot);
        }
        true
    }

    /// The part that owns a pixel id.
    pub fn part_by_pixel_id(&self, id: u16) -> Option<&Part> {
        if id == 0 {
            return None;
        }
        self.parts.get(id as usize - 1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn outward_fraction(m: &MeshBuilder, centre: Vec3) -> f64 {
        let n = m.normals();
        let ok = m
            .positions
            .iter()
            .zip(&n)
            .filter(|(p, n)| math::dot(**n, math::sub(**p, centre)) > 0.0)
            .count();
        ok as f64 / m.positions.len() as f64
    }

    #[test]
    fn closed_shapes_have_outward_normals() {
        let t = MeshBuilder::tube(
            &[[0.0, 0.0, 0.0], [0.0, 0.0, 50.0], [5.0, 0.0, 100.0]],
            &[5.0, 5.0, 4.0],
            8,
        );
        assert!(!t.tris.is_empty());
        assert!(outward_fraction(&t, [1.0, 0.0, 50.0]) > 0.9);
        let l = MeshBuilder::lathe(
            &|s| [0.0, 0.0, -s],
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            &[(-5.0, 0.0), (0.0, 10.0), (30.0, 20.0), (60.0, 10.0), (80.0, 0.0)],
            12,
            &|_, _| 1.0,
        );
        assert!(outward_fraction(&l, [0.0, 0.0, -40.0]) > 0.95);
    }

    #[test]
    fn leaf_faces_its_normal_and_parts_get_ids() {
        let l = MeshBuilder::leaf(
            [0.0; 3],
            [1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0],
            80.0,
            30.0,
            0.1,
            [0.0, 0.0, -0.2],
        );
        let n = l.normals();
        let up = n.iter().filter(|n| n[2] > 0.5).count();
        assert!(up as f64 > 0.9 * n.len() as f64);
        let mut s = Scene::default();
        let style = PartStyle {
            kind: PartKind::Leaf,
            owner: Owner::Plant(0),
            two_sided: true,
            motion: Motion::Static,
            albedo: [0.1, 0.3, 0.1],
            albedo_back: [0.2, 0.4, 0.2],
            specular: 0.1,
            shininess: 8.0,
        };
        let i = s.add(&l, style).expect("room");
        assert_eq!(s.parts[i].pixel_id, 1);
        assert_eq!(s.part_by_pixel_id(1).map(|p| p.kind), Some(PartKind::Leaf));
        assert!(s.part_by_pixel_id(0).is_none());
        assert!(s.parts[i].radius > 39.0 && s.parts[i].radius < 45.0);
    }
}
