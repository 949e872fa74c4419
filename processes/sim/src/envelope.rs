//! The FR5's working envelope for picking: the tool-centre-point positions where the arm can
//! grip at the picking orientation, with the real tool length, and also reach the approach
//! point P in front of it and every point of the straight advance between them, all inside
//! the configured workspace box. Computed from the closed-form inverse kinematics (no guessed
//! radius); the field generator places the pots so that every plant's fruiting zone lies in
//! it (`sim.layout = "envelope"`), as an operator sets pots in front of the arm.

use crate::emulators::kinematics::{pose_to_iso, Tool};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};

/// The picking envelope of one arm configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorkingEnvelope {
    pub tool: Tool,
    /// `base_R_tool` at the picking orientation.
    pub orientation: UnitQuaternion<f64>,
    /// The approach point P in the tool frame at the gripping point (`arm.approach_offset_mm`).
    pub approach_offset_mm: [f64; 3],
    pub workspace_min_mm: [f64; 3],
    pub workspace_max_mm: [f64; 3],
}

/// Points checked along the advance from P to the gripping point (both ends included).
const ADVANCE_SAMPLES: usize = 4;

impl WorkingEnvelope {
    pub fn from_arm(arm: &pepper_config::ArmConfig) -> Self {
        let [rx, ry, rz] = arm.picking_orientation_deg;
        Self {
            tool: Tool::new(arm.tcp_in_flange_mm),
            orientation: pose_to_iso(&[0.0, 0.0, 0.0, rx, ry, rz]).rotation,
            approach_offset_mm: arm.approach_offset_mm,
            workspace_min_mm: arm.workspace_min_mm,
            workspace_max_mm: arm.workspace_max_mm,
        }
    }

    /// The approach axis (tool +Z) in the base frame.
    pub fn approach_axis(&self) -> Vector3<f64> {
        self.orientation * Vector3::z()
    }

    fn inside_box(&self, p: &Vector3<f64>) -> bool {
        (0..3)
            .all(|i| p[i].is_finite() && p[i] >= self.workspace_min_mm[i] && p[i] <= self.workspace_max_mm[i])
    }

    fn reachable(&self, p: &Vector3<f64>) -> bool {
        self.inside_box(p) && {
            let t = Isometry3::from_parts(Translation3::from(*p), self.orientation);
            !self.tool.solutions(&t).is_empty()
        }
    }

    /// A junction here can be picked: the gripping pose, P and the advance between them are
    /// inside the workspace box and have an IK solution within the joint limits.
    pub fn contains(&self, junction_base_mm: [f64; 3]) -> bool {
        let grip = Vector3::from(junction_base_mm);
        let o = self.approach_offset_mm;
        let t = Isometry3::from_parts(Translation3::from(grip), self.orientation);
        let p = (t * Point3::new(o[0], o[1], o[2])).coords;
        (0..ADVANCE_SAMPLES).all(|k| {
            let u = k as f64 / (ADVANCE_SAMPLES - 1) as f64;
            self.reachable(&p.lerp(&grip, u))
        })
    }

    /// The pickable stretch of the ray `from + s * dir` (`dir` horizontal, unit), scanned in
    /// `step_mm` steps up to `max_mm`: the longest run of consecutive pickable samples, as
    /// (first, last) distance along the ray, or `None` when no sample is pickable.
    pub fn interval_along(
        &self,
        from: [f64; 3],
        dir: [f64; 3],
        max_mm: f64,
        step_mm: f64,
    ) -> Option<(f64, f64)> {
        let n = (max_mm / step_mm).floor() as usize;
        let mut best: Option<(f64, f64)> = None;
        let mut run: Option<f64> = None;
        for k in 0..=n + 1 {
            let s = k as f64 * step_mm;
            let ok =
                k <= n && self.contains([from[0] + s * dir[0], from[1] + s * dir[1], from[2] + s * dir[2]]);
            match (ok, run) {
                (true, None) => run = Some(s),
                (false, Some(a)) => {
                    let b = s - step_mm;
                    if best.is_none_or(|(x, y)| b - a > y - x) {
                        best = Some((a, b));
                    }
                    run = None;
                }
                _ => {}
            }
        }
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn default_envelope() -> WorkingEnvelope {
        WorkingEnvelope::from_arm(&pepper_config::ArmConfig::default())
    }

    #[test]
    fn the_envelope_agrees_with_the_kinematics_and_the_box() {
        let e = default_envelope();
        // In front of the arm at working height: pickable.
        assert!(e.contains([150.0, 650.0, 400.0]));
        // Beyond the workspace box (y max 900).
        assert!(!e.contains([150.0, 950.0, 400.0]));
        // Beyond the arm's reach even though the box were larger.
        let big = WorkingEnvelope {
            workspace_min_mm: [-5000.0; 3],
            workspace_max_mm: [5000.0; 3],
            ..e
        };
        assert!(!big.contains([150.0, 1300.0, 400.0]));
        // The tool length matters: the bare flange reaches farther along the same ray.
        let ray = |e: &WorkingEnvelope| e.interval_along([150.0, 0.0, 400.0], [0.0, 1.0, 0.0], 1600.0, 10.0);
        let bare = WorkingEnvelope {
            tool: Tool::FLANGE,
            ..big
        };
        let (_, with_tool) = ray(&big).expect("reachable with the tool");
        let (_, flange) = ray(&bare).expect("reachable bare");
        assert!(
            (flange - with_tool).abs() > 100.0,
            "tool {with_tool} flange {flange}"
        );
    }

    /// With the 185 mm tool the arm must still reach the shipped unload point (above the
    /// basket) and initial poses at the picking orientation: a basket by the base column is not.
    #[test]
    fn the_configured_unload_and_home_poses_are_reachable_with_the_tool() {
        let sim_toml = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/sim.toml");
        let text: String = std::fs::read_to_string(&sim_toml)
            .expect("config/sim.toml")
            .lines()
            .filter(|l| !l.trim_start().starts_with("hand_eye_path"))
            .map(|l| format!("{l}\n"))
            .collect();
        let shipped = pepper_config::Config::from_toml_str(&text, &sim_toml).expect("parses");
        for arm in [pepper_config::ArmConfig::default(), shipped.arm] {
            let e = WorkingEnvelope::from_arm(&arm);
            let reach = |p: [f64; 3]| {
                let t = Isometry3::from_parts(Translation3::new(p[0], p[1], p[2]), e.orientation);
                !e.tool.solutions(&t).is_empty()
            };
            let c = arm.basket_center_mm;
            assert!(
                reach([c[0], c[1], c[2] + arm.unload_height_above_basket_mm]),
                "unload {c:?}"
            );
            let h = arm.initial_pose;
            assert!(reach([h[0], h[1], h[2]]), "home {h:?}");
        }
        // The old basket by the base column: the wrist would have to sit inside it.
        let e = default_envelope();
        let t = Isometry3::from_parts(Translation3::new(-100.0, 280.0, 350.0), e.orientation);
        assert!(e.tool.solutions(&t).is_empty());
    }

    #[test]
    fn intervals_along_a_ray_are_pickable_throughout() {
        let e = default_envelope();
        let (a, b) = e
            .interval_along([150.0, 0.0, 400.0], [0.0, 1.0, 0.0], 1200.0, 10.0)
            .expect("some of the ray is pickable");
        assert!(a < b && b <= 900.0, "{a} {b}");
        for s in [a, (a + b) / 2.0, b] {
            assert!(e.contains([150.0, s, 400.0]));
        }
        assert!(!e.contains([150.0, b + 10.0, 400.0]));
    }
}
