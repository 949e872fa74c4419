//! Contact geometry of a pick: the end-effector and the wrist link as capsules fixed in the
//! TCP frame, the plant as capsules along the skeletons of the parts the renderer draws (main
//! stems, branches and twigs, peduncles, leaves, fruit bodies), and the test of one against the
//! other at a tool pose. Plain geometry: what a contact *does* (damage, push, bend) is decided
//! by the harvest physics from these penetrations and the configured tolerances.
//!
//! Tool frame (TCP): origin at the middle of the jaws, +Z the approach axis, the jaws close
//! along X; the flange is at `-arm.tcp_in_flange_mm`.

use crate::math::{self, Vec3};
use nalgebra::{Isometry3, Point3};

/// A rigid part of the end-effector or the arm.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum EffectorPart {
    /// The two cutting-gripping blades.
    Jaws,
    /// The gripper housing between the flange and the jaws.
    Body,
    /// The D435i in its housing, where the hand-eye transform puts it.
    Camera,
    /// The FR5's last link (joint 6 to the flange).
    Wrist,
}

impl EffectorPart {
    pub const ALL: [EffectorPart; 4] = [Self::Jaws, Self::Body, Self::Camera, Self::Wrist];

    pub fn name(self) -> &'static str {
        match self {
            Self::Jaws => "jaws",
            Self::Body => "body",
            Self::Camera => "camera",
            Self::Wrist => "wrist",
        }
    }
}

/// What part of a plant a solid is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum PlantElement {
    MainStem,
    /// A side branch or the twig that carries a fruit.
    Branch,
    Peduncle,
    Leaf,
    /// A fruit's body (calyx included).
    Fruit,
}

impl PlantElement {
    pub const ALL: [PlantElement; 5] = [
        Self::MainStem,
        Self::Branch,
        Self::Peduncle,
        Self::Leaf,
        Self::Fruit,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Self::MainStem => "main_stem",
            Self::Branch => "branch",
            Self::Peduncle => "peduncle",
            Self::Leaf => "leaf",
            Self::Fruit => "fruit",
        }
    }
}

/// A segment swept by a sphere.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Capsule {
    pub a: Vec3,
    pub b: Vec3,
    pub radius_mm: f64,
}

/// One capsule of a plant, where it is now (base frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantSolid {
    pub element: PlantElement,
    /// Index of the plant in the field.
    pub plant: u32,
    /// The fruit a peduncle or fruit body belongs to (1-based fruit id).
    pub fruit_id: Option<u32>,
    /// Identifies the rendered part the capsule belongs to (one contact per part and pick).
    pub part: usize,
    pub capsule: Capsule,
}

/// One capsule of the end-effector, in the TCP frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EffectorSolid {
    pub part: EffectorPart,
    pub capsule: Capsule,
}

/// The end-effector's dimensions (`[sim.contact]`, docs/sim.md "The end-effector").
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EffectorGeometry {
    /// Jaw opening at the approach (`effector.open_width_mm`).
    pub open_width_mm: f64,
    pub jaw_length_mm: f64,
    /// The fingers carrying the blades reach this far behind the jaw line (the TCP), in the
    /// blades' plane, to where the housing begins.
    pub finger_length_mm: f64,
    pub jaw_height_mm: f64,
    pub jaw_thickness_mm: f64,
    pub body_width_mm: f64,
    /// The flange is this far behind the TCP (`arm.tcp_in_flange_mm`, its length).
    pub flange_to_tcp_mm: f64,
    /// Camera housing size, x y z (D435i: 90 x 25 x 25 mm), and its centre in the TCP frame.
    pub camera_size_mm: [f64; 3],
    pub camera_in_tcp_mm: Vec3,
    pub wrist_diameter_mm: f64,
    pub wrist_length_mm: f64,
}

impl EffectorGeometry {
    /// The solids, in the TCP frame.
    pub fn solids(&self) -> Vec<EffectorSolid> {
        let mut out = Vec::new();
        let blade_r = self.jaw_thickness_mm / 2.0;
        let half_gap = self.open_width_mm / 2.0 + blade_r;
        let z0 = -self.finger_length_mm.max(self.jaw_length_mm / 2.0) + blade_r;
        let z1 = self.jaw_length_mm / 2.0 - blade_r;
        // Each blade and its finger: capsules along the approach axis, stacked over its height.
        let rows = (self.jaw_height_mm / self.jaw_thickness_mm).ceil().max(1.0) as usize;
        for side in [-1.0, 1.0] {
            for k in 0..rows {
                let y = if rows == 1 {
                    0.0
                } else {
                    -self.jaw_height_mm / 2.0
                        + blade_r
                        + (self.jaw_height_mm - 2.0 * blade_r) * k as f64 / (rows - 1) as f64
                };
                out.push(EffectorSolid {
                    part: EffectorPart::Jaws,
                    capsule: Capsule {
                        a: [side * half_gap, y, z0],
                        b: [side * half_gap, y, z1],
                        radius_mm: blade_r,
                    },
                });
            }
        }
        // The housing from the jaws' root back to the flange.
        let body_r = self.body_width_mm / 2.0;
        out.push(EffectorSolid {
            part: EffectorPart::Body,
            capsule: Capsule {
                a: [
                    0.0,
                    0.0,
                    -self.finger_length_mm.max(self.jaw_length_mm / 2.0) - body_r,
                ],
                b: [0.0, 0.0, -self.flange_to_tcp_mm + body_r],
                radius_mm: body_r,
            },
        });
        let [cx, cy, cz] = self.camera_size_mm;
        let cam_r = cy.min(cz) / 2.0;
        let c = self.camera_in_tcp_mm;
        out.push(EffectorSolid {
            part: EffectorPart::Camera,
            capsule: Capsule {
                a: [c[0] - (cx / 2.0 - cam_r), c[1], c[2]],
                b: [c[0] + (cx / 2.0 - cam_r), c[1], c[2]],
                radius_mm: cam_r,
            },
        });
        let wr = self.wrist_diameter_mm / 2.0;
        out.push(EffectorSolid {
            part: EffectorPart::Wrist,
            capsule: Capsule {
                a: [0.0, 0.0, -self.flange_to_tcp_mm - wr],
                b: [0.0, 0.0, -self.flange_to_tcp_mm - self.wrist_length_mm + wr],
                radius_mm: wr,
            },
        });
        out
    }
}

/// Closest points of two segments (Ericson, Real-Time Collision Detection 5.1.9).
pub fn closest_points(p1: Vec3, q1: Vec3, p2: Vec3, q2: Vec3) -> (Vec3, Vec3) {
    let d1 = math::sub(q1, p1);
    let d2 = math::sub(q2, p2);
    let r = math::sub(p1, p2);
    let a = math::dot(d1, d1);
    let e = math::dot(d2, d2);
    let f = math::dot(d2, r);
    let (s, t);
    if a <= 1e-12 && e <= 1e-12 {
        return (p1, p2);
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
    (
        math::add(p1, math::scale(d1, s)),
        math::add(p2, math::scale(d2, t)),
    )
}

/// Distance between two segments.
pub fn segment_distance(p1: Vec3, q1: Vec3, p2: Vec3, q2: Vec3) -> f64 {
    let (c1, c2) = closest_points(p1, q1, p2, q2);
    math::norm(math::sub(c1, c2))
}

/// One overlap of a tool capsule and a plant capsule.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Contact {
    pub part: EffectorPart,
    /// Index into the plant solids tested.
    pub solid: usize,
    /// How deep the two overlap, mm (> 0).
    pub penetration_mm: f64,
    /// Unit direction from the tool into the plant solid (base frame): a push moves it so.
    pub normal: Vec3,
    /// Where, base frame.
    pub point_mm: Vec3,
}

fn to_base(t: &Isometry3<f64>, p: Vec3) -> Vec3 {
    let q = t * Point3::new(p[0], p[1], p[2]);
    [q.x, q.y, q.z]
}

/// Every overlap of the tool at `base_T_tcp` with the plant, deepest per (part, solid).
pub fn contacts(tool: &[EffectorSolid], base_T_tcp: &Isometry3<f64>, plant: &[PlantSolid]) -> Vec<Contact> {
    let mut out: Vec<Contact> = Vec::new();
    let placed: Vec<(EffectorPart, Capsule)> = tool
        .iter()
        .map(|s| {
            (
                s.part,
                Capsule {
                    a: to_base(base_T_tcp, s.capsule.a),
                    b: to_base(base_T_tcp, s.capsule.b),
                    radius_mm: s.capsule.radius_mm,
                },
            )
        })
        .collect();
    // A cheap bound first: the tool's bounding sphere.
    let centre = to_base(base_T_tcp, [0.0, 0.0, 0.0]);
    let reach = tool
        .iter()
        .map(|s| math::norm(s.capsule.a).max(math::norm(s.capsule.b)) + s.capsule.radius_mm)
        .fold(0.0, f64::max);
    for (i, s) in plant.iter().enumerate() {
        let c = &s.capsule;
        if segment_distance(centre, centre, c.a, c.b) > reach + c.radius_mm {
            continue;
        }
        for (part, t) in &placed {
            let (pt, ps) = closest_points(t.a, t.b, c.a, c.b);
            let d = math::sub(ps, pt);
            let dist = math::norm(d);
            let pen = t.radius_mm + c.radius_mm - dist;
            if pen <= 0.0 {
                continue;
            }
            let normal = if dist > 1e-9 {
                math::scale(d, 1.0 / dist)
            } else {
                [0.0, 0.0, 1.0]
            };
            let found = out.iter_mut().find(|o| o.part == *part && o.solid == i);
            match found {
                Some(o) if o.penetration_mm >= pen => {}
                Some(o) => {
                    o.penetration_mm = pen;
                    o.normal = normal;
                    o.point_mm = ps;
                }
                None => out.push(Contact {
                    part: *part,
                    solid: i,
                    penetration_mm: pen,
                    normal,
                    point_mm: ps,
                }),
            }
        }
    }
    out
}

/// Poses between two tool poses, no farther apart than `step_mm` (translation) or about 2 deg,
/// `to` included, `from` not: the path the arm swept since the last sample.
pub fn sweep_poses(from: &Isometry3<f64>, to: &Isometry3<f64>, step_mm: f64) -> Vec<Isometry3<f64>> {
    let dist = (to.translation.vector - from.translation.vector).norm();
    let ang = (to.rotation * from.rotation.inverse()).angle();
    let n = ((dist / step_mm.max(0.1)).max(ang / 0.035))
        .ceil()
        .clamp(1.0, 2000.0) as usize;
    (1..=n)
        .map(|k| {
            let u = k as f64 / n as f64;
            let p = from.translation.vector.lerp(&to.translation.vector, u);
            let r = from.rotation.slerp(&to.rotation, u);
            Isometry3::from_parts(p.into(), r)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    pub(crate) fn geometry() -> EffectorGeometry {
        EffectorGeometry {
            open_width_mm: 25.0,
            jaw_length_mm: 25.0,
            finger_length_mm: 60.0,
            jaw_height_mm: 16.0,
            jaw_thickness_mm: 5.0,
            body_width_mm: 60.0,
            flange_to_tcp_mm: 185.0,
            camera_size_mm: [90.0, 25.0, 25.0],
            camera_in_tcp_mm: [0.0, -61.5, -150.0],
            wrist_diameter_mm: 90.0,
            wrist_length_mm: 100.0,
        }
    }

    /// Tool Z along base +Y (the default picking orientation).
    fn tool_at(p: Vec3) -> Isometry3<f64> {
        let r = UnitQuaternion::from_euler_angles((-90.0f64).to_radians(), 0.0, 0.0);
        Isometry3::from_parts(Translation3::new(p[0], p[1], p[2]), r)
    }

    fn stem(x: f64, y: f64) -> PlantSolid {
        PlantSolid {
            element: PlantElement::MainStem,
            plant: 0,
            fruit_id: None,
            part: 1,
            capsule: Capsule {
                a: [x, y, 0.0],
                b: [x, y, 900.0],
                radius_mm: 6.0,
            },
        }
    }

    #[test]
    fn a_path_through_a_stem_touches_it_with_the_jaws_first() {
        let solids = geometry().solids();
        let plant = [stem(100.0, 600.0)];
        // Approach along +Y straight at the stem, jaws aimed 14 mm to its side: a blade hits.
        let mut first = None;
        for y in (400..620).step_by(2) {
            let c = contacts(&solids, &tool_at([114.0, f64::from(y), 400.0]), &plant);
            if let Some(c) = c.first() {
                first = Some((y, *c));
                break;
            }
        }
        let (y, c) = first.expect("the path meets the stem");
        assert_eq!(c.part, EffectorPart::Jaws);
        assert!(y > 570 && y < 600, "{y}");
        assert!(c.penetration_mm > 0.0);
        // Between the blades the stem passes untouched until the body arrives.
        let between = contacts(&solids, &tool_at([100.0, 600.0, 400.0]), &plant);
        assert!(
            between.iter().all(|c| c.part != EffectorPart::Jaws),
            "{between:?}"
        );
    }

    /// Property: random straight paths that keep more than a clearance from every plant
    /// capsule (measured to the tool's bounding capsules) yield no contact anywhere along them.
    #[test]
    fn clear_paths_touch_nothing() {
        let solids = geometry().solids();
        let plant = [stem(100.0, 800.0), stem(-300.0, 700.0), stem(400.0, 900.0)];
        let mut x: u64 = 0x1234_5678_9abc_def1;
        let mut next = || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut tested = 0;
        for _ in 0..400 {
            let a = [
                next() * 1200.0 - 500.0,
                next() * 800.0 + 200.0,
                next() * 600.0 + 100.0,
            ];
            let b = [
                next() * 1200.0 - 500.0,
                next() * 800.0 + 200.0,
                next() * 600.0 + 100.0,
            ];
            let (ta, tb) = (tool_at(a), tool_at(b));
            // Clearance: every tool capsule's swept hull (both ends) stays 1 mm off every stem.
            let clear = sweep_poses(&ta, &tb, 5.0).iter().all(|t| {
                solids.iter().all(|s| {
                    let (p, q) = (to_base(t, s.capsule.a), to_base(t, s.capsule.b));
                    plant.iter().all(|o| {
                        segment_distance(p, q, o.capsule.a, o.capsule.b)
                            > s.capsule.radius_mm + o.capsule.radius_mm + 1.0
                    })
                })
            });
            if !clear {
                continue;
            }
            tested += 1;
            for t in sweep_poses(&ta, &tb, 1.0) {
                assert!(contacts(&solids, &t, &plant).is_empty(), "{a:?} -> {b:?}");
            }
        }
        assert!(tested > 50, "{tested} clear paths");
    }

    #[test]
    fn sweeps_are_fine_enough() {
        let a = tool_at([0.0, 0.0, 0.0]);
        let b = tool_at([0.0, 100.0, 0.0]);
        let p = sweep_poses(&a, &b, 2.0);
        assert_eq!(p.len(), 50);
        assert!((p[49].translation.vector - b.translation.vector).norm() < 1e-9);
    }
}
