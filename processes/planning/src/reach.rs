//! What the arm can reach, known before anything is asked of hwio: the FR5's kinematics
//! (`pepper-kinematics`, the model the controller emulator moves) with the tool, the joint
//! limits and the workspace box. hwio checks every waypoint again against the controller's own
//! IK before it moves; planning checks first so that a pick hwio would refuse is never sent
//! (docs/planning.md, "Reach").
//!
//! A pick is reachable when every waypoint has an IK solution within the joint limits and
//! inside the box, and when the two straight legs (the advance from P to the junction and the
//! retreat back) stay solvable along their whole length: the controller follows a MoveL point by
//! point and faults where the line leaves the reachable space.

use pepper_hwio::pick::{PickGeometry, Refusal};
use pepper_kinematics::{self as kin, Joints6, Pose6};

/// Straight legs are checked at points this far apart.
pub const LINE_STEP_MM: f64 = 10.0;

/// Why a pose or a leg is out of reach.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Unreachable {
    #[error("{which} ({x:.0}, {y:.0}, {z:.0}) mm lies outside the workspace box")]
    OutsideWorkspace {
        which: &'static str,
        x: f64,
        y: f64,
        z: f64,
    },
    #[error("{which} has no IK solution within the joint limits")]
    NoSolution { which: &'static str },
    #[error("the straight {which} leaves the arm's reach {at_mm:.0} mm along")]
    LineLeavesReach { which: &'static str, at_mm: f64 },
    #[error("the target is not a finite point")]
    NonFinite,
}

/// The arm as planning models it.
#[derive(Debug, Clone)]
pub struct ArmReach {
    /// hwio's own waypoints of a pick (the same code computes them there).
    geometry: PickGeometry,
    workspace_min_mm: [f64; 3],
    workspace_max_mm: [f64; 3],
    /// The tool centre point in the flange frame (mm): poses are TCP poses, the DH chain ends at
    /// the flange.
    tcp_in_flange_mm: [f64; 3],
    /// Joints at the initial pose: the controller solves IK from the arm's current joints, and
    /// hwio checks a pick while the arm is there.
    home_joints: Joints6,
}

/// Joint solutions of a reachable pick, in the order of the cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PickJoints {
    pub approach: Joints6,
    pub grip: Joints6,
    pub unload: Joints6,
}

impl ArmReach {
    /// `initial_pose` is where the arm waits between picks.
    pub fn new(geometry: PickGeometry, tcp_in_flange_mm: [f64; 3]) -> Result<Self, String> {
        let initial_pose = geometry.initial_pose;
        let mut r = Self {
            workspace_min_mm: geometry.workspace_min_mm,
            workspace_max_mm: geometry.workspace_max_mm,
            geometry,
            tcp_in_flange_mm,
            home_joints: [90.0, -90.0, 90.0, -90.0, -90.0, 0.0],
        };
        r.home_joints = r
            .solve(&initial_pose, &r.home_joints)
            .ok_or_else(|| format!("arm.initial_pose {initial_pose:?} has no IK solution"))?;
        Ok(r)
    }

    pub fn from_config(arm: &pepper_config::ArmConfig) -> Result<Self, String> {
        // The TCP the controller is configured with (the emulator moves the same tool).
        Self::new(PickGeometry::from_config(arm), arm.tcp_in_flange_mm)
    }

    pub fn home_joints(&self) -> &Joints6 {
        &self.home_joints
    }

    pub fn inside(&self, p: &[f64]) -> bool {
        (0..3)
            .all(|i| p[i].is_finite() && p[i] >= self.workspace_min_mm[i] && p[i] <= self.workspace_max_mm[i])
    }

    /// The flange pose of a TCP pose.
    fn flange_pose(&self, tcp: &Pose6) -> Pose6 {
        let [x, y, z] = self.tcp_in_flange_mm;
        if x == 0.0 && y == 0.0 && z == 0.0 {
            return *tcp;
        }
        let flange = kin::pose_to_iso(tcp) * nalgebra::Isometry3::translation(-x, -y, -z);
        kin::iso_to_pose(&flange)
    }

    /// IK of a TCP pose from `seed`, within the joint limits: the very call the controller
    /// emulator makes (`Tool::inverse`), so that the two agree on the posture they land in
    /// (the numeric polish from a seed is not continuous in its input: a flange pose that went
    /// through Euler angles once more found another home posture, from which the unload point
    /// had no solution that the emulator's home posture had).
    pub fn solve(&self, tcp: &Pose6, seed: &Joints6) -> Option<Joints6> {
        if !within_wrist_reach(&self.flange_pose(tcp)) {
            return None;
        }
        kin::Tool::new(self.tcp_in_flange_mm)
            .inverse(tcp, seed)
            .filter(kin::within_limits)
    }

    /// A waypoint: inside the box and solvable from `seed`.
    pub fn waypoint(&self, which: &'static str, tcp: &Pose6, seed: &Joints6) -> Result<Joints6, Unreachable> {
        if !self.inside(tcp) {
            return Err(Unreachable::OutsideWorkspace {
                which,
                x: tcp[0],
                y: tcp[1],
                z: tcp[2],
            });
        }
        self.solve(tcp, seed).ok_or(Unreachable::NoSolution { which })
    }

    /// A straight leg from `from` (solved as `from_joints`) to `to`, orientation interpolated as
    /// the controller does (linear position, slerp rotation), solved point by point from the
    /// previous point's joints. Returns the joints at `to`.
    pub fn line(
        &self,
        which: &'static str,
        from: &Pose6,
        from_joints: &Joints6,
        to: &Pose6,
    ) -> Result<Joints6, Unreachable> {
        let a = kin::pose_to_iso(from);
        let b = kin::pose_to_iso(to);
        let length = (b.translation.vector - a.translation.vector).norm();
        let steps = (length / LINE_STEP_MM).ceil().max(1.0) as usize;
        let mut q = *from_joints;
        for k in 1..=steps {
            let u = k as f64 / steps as f64;
            let p = a.translation.vector.lerp(&b.translation.vector, u);
            let r = a.rotation.slerp(&b.rotation, u);
            let pose = kin::iso_to_pose(&nalgebra::Isometry3::from_parts(p.into(), r));
            if !self.inside(&pose) {
                return Err(Unreachable::LineLeavesReach {
                    which,
                    at_mm: u * length,
                });
            }
            q = self.solve(&pose, &q).ok_or(Unreachable::LineLeavesReach {
                which,
                at_mm: u * length,
            })?;
        }
        Ok(q)
    }

    /// Every waypoint and both straight legs of a pick, solved the way hwio and the
    /// controller will: P and the unload point from the initial pose, the advance from P.
    pub fn check_pick(
        &self,
        approach: &Pose6,
        grip: &Pose6,
        unload: &Pose6,
    ) -> Result<PickJoints, Unreachable> {
        let home = self.home_joints;
        let at_p = self.waypoint("approach point P", approach, &home)?;
        self.waypoint("gripping point", grip, &home)?;
        let at_grip = self.line("advance", approach, &at_p, grip)?;
        self.line("retreat", grip, &at_grip, approach)?;
        let at_unload = self.waypoint("unload point", unload, &home)?;
        Ok(PickJoints {
            approach: at_p,
            grip: at_grip,
            unload: at_unload,
        })
    }

    /// A pick of `target_mm` as hwio will run it (its waypoints from the same geometry):
    /// reachable, or why not.
    pub fn check_target(&self, target_mm: &[f64; 3]) -> Result<PickJoints, Unreachable> {
        let plan = self.geometry.plan(*target_mm).map_err(|r| match r {
            Refusal::OutsideWorkspace { which, x, y, z } => Unreachable::OutsideWorkspace { which, x, y, z },
            _ => Unreachable::NonFinite,
        })?;
        self.check_pick(&plan.approach, &plan.grip, &plan.unload)
    }
}

/// A necessary condition for a flange pose to have any IK solution, cheap enough to run before
/// the iterative search (which tries every seed before it gives up): the wrist centre (d6 back
/// along the flange's Z) lies within the reach of the arm from the shoulder (frame 1's origin,
/// d1 up): the in-plane links a2, a3, d5 at most straight, the offset d4 across the plane.
pub fn within_wrist_reach(flange: &Pose6) -> bool {
    let t = kin::pose_to_iso(flange);
    let wrist = t.translation.vector - t.rotation * nalgebra::Vector3::z() * kin::DH_D_MM[5];
    let shoulder = nalgebra::Vector3::new(0.0, 0.0, kin::DH_D_MM[0]);
    let in_plane = kin::DH_A_MM[1].abs() + kin::DH_A_MM[2].abs() + kin::DH_D_MM[4];
    let across = kin::DH_D_MM[3];
    (wrist - shoulder).norm() <= (in_plane * in_plane + across * across).sqrt() + 1e-6
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_wrist_bound_holds_for_every_posture() {
        // Deterministic postures spread over the joint ranges: the bound never rejects a pose
        // the arm can take.
        let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
        for _ in 0..5000 {
            let mut q = [0.0; 6];
            for (i, v) in q.iter_mut().enumerate() {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                let u = (x >> 11) as f64 / (1u64 << 53) as f64;
                let (lo, hi) = kin::JOINT_LIMITS_DEG[i];
                *v = lo + u * (hi - lo);
            }
            let p = kin::forward(&q);
            assert!(within_wrist_reach(&p), "{q:?} -> {p:?}");
        }
        // Stretched out: on the bound; beyond it: rejected.
        assert!(!within_wrist_reach(&[650.0, 600.0, 890.0, -90.0, 0.0, 0.0]));
    }

    fn reach() -> ArmReach {
        ArmReach::from_config(&pepper_config::ArmConfig::default()).expect("default is reachable")
    }

    #[test]
    fn the_paper_approach_to_a_near_fruit_is_reachable_and_far_fruit_are_not() {
        let r = reach();
        let o = [-90.0, 0.0, 0.0];
        let pose = |p: [f64; 3]| [p[0], p[1], p[2], o[0], o[1], o[2]];
        let unload = pose([-200.0, 280.0, 350.0]);
        // 600 mm ahead of the base at working height: reachable.
        let j = r
            .check_pick(
                &pose([150.0, 500.0, 420.0]),
                &pose([150.0, 600.0, 400.0]),
                &unload,
            )
            .expect("reachable");
        let tool = kin::Tool::new(pepper_config::ArmConfig::default().tcp_in_flange_mm);
        let back = tool.tcp_pose(&j.grip);
        assert!((back[1] - 600.0).abs() < 0.5, "{back:?}");
        // 1 m ahead is beyond the FR5's reach (and P outside the box).
        let e = r
            .check_pick(
                &pose([150.0, 950.0, 420.0]),
                &pose([150.0, 1050.0, 400.0]),
                &unload,
            )
            .unwrap_err();
        assert!(matches!(e, Unreachable::OutsideWorkspace { .. }), "{e}");
        // Inside the box but beyond the reach sphere.
        let e = r
            .check_pick(
                &pose([600.0, 780.0, 420.0]),
                &pose([600.0, 880.0, 400.0]),
                &unload,
            )
            .unwrap_err();
        assert!(
            matches!(
                e,
                Unreachable::NoSolution { .. } | Unreachable::LineLeavesReach { .. }
            ),
            "{e}"
        );
    }

    #[test]
    fn targets_are_checked_with_hwios_own_waypoints() {
        let r = reach();
        let g = PickGeometry::from_config(&pepper_config::ArmConfig::default());
        let target = [150.0, 600.0, 400.0];
        let j = r.check_target(&target).expect("reachable");
        let plan = g.plan(target).expect("inside the box");
        let tool = kin::Tool::new(pepper_config::ArmConfig::default().tcp_in_flange_mm);
        let at = |q: &Joints6, w: &Pose6| {
            let p = tool.tcp_pose(q);
            ((p[0] - w[0]).powi(2) + (p[1] - w[1]).powi(2) + (p[2] - w[2]).powi(2)).sqrt() < 0.5
        };
        assert!(at(&j.approach, &plan.approach) && at(&j.grip, &plan.grip) && at(&j.unload, &plan.unload));
        assert!(matches!(
            r.check_target(&[0.0, -150.0, 400.0]),
            Err(Unreachable::OutsideWorkspace {
                which: "approach point P",
                ..
            })
        ));
        assert_eq!(r.check_target(&[f64::NAN, 0.0, 0.0]), Err(Unreachable::NonFinite));
        assert!(r.check_target(&[650.0, 700.0, 870.0]).is_err());
    }

    #[test]
    fn the_reach_model_is_the_controllers_with_the_tool() {
        // The tool from the config (the home posture is the emulator's: Tool::inverse from the
        // same seed), not the bare flange.
        let arm = pepper_config::ArmConfig::default();
        let r = reach();
        let tool = kin::Tool::new(arm.tcp_in_flange_mm);
        let home = tool.tcp_pose(r.home_joints());
        assert!(
            (0..3).all(|i| (home[i] - arm.initial_pose[i]).abs() < 0.01),
            "{home:?} against {:?}",
            arm.initial_pose
        );
        let emulator_home = tool
            .inverse(&arm.initial_pose, &[90.0, -90.0, 90.0, -90.0, -90.0, 0.0])
            .expect("home");
        assert_eq!(r.home_joints(), &emulator_home);
    }

    #[test]
    fn wherever_the_grip_is_reachable_so_is_the_release_on_the_way_home() {
        // The release disc must not reach in toward the base column, where the wrist would
        // sit inside it (a 100 mm disc around the default basket did, for almost every fruit).
        let arm = pepper_config::ArmConfig::default();
        let r = reach();
        let g = PickGeometry::from_config(&arm);
        let (mut tried, mut released) = (0, 0);
        for x in (-300..=500).step_by(50) {
            for y in (450..=800).step_by(50) {
                for z in (250..=650).step_by(50) {
                    let t = [x as f64, y as f64, z as f64];
                    let Ok(plan) = g.plan(t) else { continue };
                    if r.check_pick(&plan.approach, &plan.grip, &plan.approach).is_err() {
                        continue;
                    }
                    tried += 1;
                    if r.check_target(&t).is_ok() {
                        released += 1;
                    } else {
                        panic!("{t:?}: grip reachable, release {:?} not", plan.unload);
                    }
                }
            }
        }
        assert!(tried > 500 && released == tried, "{released}/{tried}");
    }
}
