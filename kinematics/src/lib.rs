//! A kinematic model of the Fairino FR5: standard Denavit-Hartenberg parameters of the
//! UR-like geometry Fairino publishes, the FR5 joint limits, forward kinematics, and a
//! damped-least-squares numeric inverse.
//!
//! DH (standard convention, mm / rad): d = [152.0, 0, 0, 102.0, 102.0, 100.0],
//! a = [0, -425.0, -395.0, 0, 0, 0], alpha = [pi/2, 0, 0, pi/2, -pi/2, 0].
//! Joint limits (deg): J1 +-175, J2 -265..85, J3 +-160, J4 -265..85, J5 +-175, J6 +-175.
//! Poses are x, y, z mm and rx, ry, rz deg with R = Rz(rz) Ry(ry) Rx(rx), as the controller
//! reports them.

use nalgebra::{Isometry3, Matrix6, Rotation3, Translation3, UnitQuaternion, Vector3, Vector6};

pub const DH_D_MM: [f64; 6] = [152.0, 0.0, 0.0, 102.0, 102.0, 100.0];
pub const DH_A_MM: [f64; 6] = [0.0, -425.0, -395.0, 0.0, 0.0, 0.0];
pub const DH_ALPHA_RAD: [f64; 6] = [
    std::f64::consts::FRAC_PI_2,
    0.0,
    0.0,
    std::f64::consts::FRAC_PI_2,
    -std::f64::consts::FRAC_PI_2,
    0.0,
];
pub const JOINT_LIMITS_DEG: [(f64, f64); 6] = [
    (-175.0, 175.0),
    (-265.0, 85.0),
    (-160.0, 160.0),
    (-265.0, 85.0),
    (-175.0, 175.0),
    (-175.0, 175.0),
];

pub type Pose6 = [f64; 6];
pub type Joints6 = [f64; 6];

/// Pose6 -> isometry (mm).
pub fn pose_to_iso(p: &Pose6) -> Isometry3<f64> {
    let r = Rotation3::from_euler_angles(p[3].to_radians(), p[4].to_radians(), p[5].to_radians());
    Isometry3::from_parts(
        Translation3::new(p[0], p[1], p[2]),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

/// Isometry -> Pose6.
pub fn iso_to_pose(t: &Isometry3<f64>) -> Pose6 {
    let (r, p, y) = t.rotation.euler_angles();
    let v = t.translation.vector;
    [v.x, v.y, v.z, r.to_degrees(), p.to_degrees(), y.to_degrees()]
}

/// Row-major 4x4 of an isometry (the wire convention of `base_T_tool`).
pub fn iso_to_row_major(t: &Isometry3<f64>) -> [f64; 16] {
    let m = t.to_homogeneous();
    let mut out = [0.0; 16];
    for r in 0..4 {
        for c in 0..4 {
            out[r * 4 + c] = m[(r, c)];
        }
    }
    out
}

fn dh(i: usize, theta: f64) -> Isometry3<f64> {
    // Rz(theta) Tz(d) Tx(a) Rx(alpha)
    let rz = Isometry3::from_parts(
        Translation3::new(0.0, 0.0, DH_D_MM[i]),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), theta),
    );
    let rx = Isometry3::from_parts(
        Translation3::new(DH_A_MM[i], 0.0, 0.0),
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), DH_ALPHA_RAD[i]),
    );
    rz * rx
}

/// Frames 0..=6 (base, after each joint; frame 6 is the flange).
pub fn frames(q_rad: &[f64; 6]) -> [Isometry3<f64>; 7] {
    let mut out = [Isometry3::identity(); 7];
    for i in 0..6 {
        out[i + 1] = out[i] * dh(i, q_rad[i]);
    }
    out
}

pub fn forward_iso(joints_deg: &Joints6) -> Isometry3<f64> {
    let q = joints_deg.map(f64::to_radians);
    frames(&q)[6]
}

pub fn forward(joints_deg: &Joints6) -> Pose6 {
    iso_to_pose(&forward_iso(joints_deg))
}

pub fn within_limits(joints_deg: &Joints6) -> bool {
    joints_deg
        .iter()
        .zip(JOINT_LIMITS_DEG.iter())
        .all(|(q, (lo, hi))| *q >= *lo - 1e-9 && *q <= *hi + 1e-9)
}

/// Weight of orientation error against position error (mm per rad).
const ROT_WEIGHT_MM: f64 = 200.0;

fn pose_error(target: &Isometry3<f64>, current: &Isometry3<f64>) -> Vector6<f64> {
    let dp = target.translation.vector - current.translation.vector;
    let dr = (target.rotation * current.rotation.inverse()).scaled_axis();
    Vector6::new(
        dp.x,
        dp.y,
        dp.z,
        dr.x * ROT_WEIGHT_MM,
        dr.y * ROT_WEIGHT_MM,
        dr.z * ROT_WEIGHT_MM,
    )
}

fn jacobian(q_rad: &[f64; 6]) -> Matrix6<f64> {
    let f = frames(q_rad);
    let pe = f[6].translation.vector;
    let mut j = Matrix6::zeros();
    for i in 0..6 {
        let z = f[i].rotation * Vector3::z();
        let o = f[i].translation.vector;
        let v = z.cross(&(pe - o));
        let w = z * ROT_WEIGHT_MM;
        for k in 0..3 {
            j[(k, i)] = v[k];
            j[(k + 3, i)] = w[k];
        }
    }
    j
}

/// Damped-least-squares IK from one seed; `None` when it does not converge.
fn solve_from(target: &Isometry3<f64>, seed_deg: &Joints6) -> Option<Joints6> {
    let mut q = seed_deg.map(f64::to_radians);
    for _ in 0..300 {
        let cur = frames(&q)[6];
        let e = pose_error(target, &cur);
        let pos_err = Vector3::new(e[0], e[1], e[2]).norm();
        let rot_err = Vector3::new(e[3], e[4], e[5]).norm() / ROT_WEIGHT_MM;
        if pos_err < 1e-3 && rot_err < 1e-6 {
            return Some(q.map(f64::to_degrees));
        }
        let j = jacobian(&q);
        let lambda2 = 1.0 + (pos_err * 0.01).min(100.0);
        let jjt = j * j.transpose() + Matrix6::identity() * lambda2;
        let dq = j.transpose() * jjt.lu().solve(&e)?;
        // Limit the step: keeps the solver on one branch.
        let max = dq.amax();
        let scale = if max > 0.2 { 0.2 / max } else { 1.0 };
        for i in 0..6 {
            q[i] += dq[i] * scale;
        }
    }
    None
}

/// Brings each joint into its limits by whole turns when that is possible, nearest `near`.
fn normalise(q: &Joints6, near: &Joints6) -> Option<Joints6> {
    let mut out = *q;
    for i in 0..6 {
        let (lo, hi) = JOINT_LIMITS_DEG[i];
        let mut best: Option<f64> = None;
        for k in -2..=2 {
            let v = q[i] + 360.0 * f64::from(k);
            if v >= lo && v <= hi && best.is_none_or(|b| (v - near[i]).abs() < (b - near[i]).abs()) {
                best = Some(v);
            }
        }
        out[i] = best?;
    }
    Some(out)
}

/// IK: the solution within the joint limits, from `seed` first (continuity), else the
/// closed-form solution nearest the seed. `None` = unreachable (the controller's error 112).
pub fn inverse(target: &Pose6, seed: &Joints6) -> Option<Joints6> {
    if !target.iter().all(|v| v.is_finite()) {
        return None;
    }
    inverse_iso(&pose_to_iso(target), seed)
}

/// [`inverse`] for a flange pose given as an isometry.
pub fn inverse_iso(t: &Isometry3<f64>, seed: &Joints6) -> Option<Joints6> {
    // Beyond the arm's reach no seed helps; skip the search.
    let reach = 425.0 + 395.0 + 102.0 + 102.0 + 100.0 + 152.0;
    if !t.translation.vector.iter().all(|v| v.is_finite()) || t.translation.vector.norm() > reach {
        return None;
    }
    if let Some(q) = solve_from(t, seed).and_then(|q| normalise(&q, seed)) {
        return Some(q);
    }
    // The closed form lists every posture (none: unreachable, at once); the numeric solver
    // polishes the one nearest the seed and picks each joint's turn nearest the seed.
    let mut exact = analytic_solutions(t);
    let dist = |q: &Joints6| -> f64 { q.iter().zip(seed).map(|(a, b)| (a - b).abs()).sum() };
    exact.sort_by(|a, b| dist(a).total_cmp(&dist(b)));
    exact
        .iter()
        .find_map(|s| solve_from(t, s).and_then(|q| normalise(&q, seed)))
        .or_else(|| exact.first().and_then(|q| normalise(q, seed)))
}

/// Every closed-form IK solution of a flange pose within the joint limits (up to 8: shoulder
/// left/right, wrist up/down, elbow up/down), the usual UR-type derivation for this DH table:
/// the wrist point `p5 = p6 - d6 z6` fixes joint 1 (its offset from the base axis along `z1`
/// is `d4`), `p6 . z1 = d4 + d6 cos(q5)` fixes joint 5, the direction of `z1` in the flange
/// frame fixes joint 6, and joints 2-4 are a planar 3R chain.
pub fn analytic_solutions(t: &Isometry3<f64>) -> Vec<Joints6> {
    use std::f64::consts::PI;
    let (d4, d6) = (DH_D_MM[3], DH_D_MM[5]);
    let (a2, a3) = (DH_A_MM[1], DH_A_MM[2]);
    let r = t.rotation.to_rotation_matrix();
    let p6 = t.translation.vector;
    let z6 = r.matrix().column(2).into_owned();
    let p5 = p6 - z6 * d6;
    let rho = (p5.x * p5.x + p5.y * p5.y).sqrt();
    let mut out = Vec::new();
    if !rho.is_finite() || rho < d4 - 1e-9 {
        return out;
    }
    let phi = p5.y.atan2(p5.x);
    let s = (d4 / rho).clamp(-1.0, 1.0).asin();
    for q1 in [phi + s, phi + PI - s] {
        let z1 = Vector3::new(q1.sin(), -q1.cos(), 0.0);
        let c5 = (p6.dot(&z1) - d4) / d6;
        if c5.abs() > 1.0 + 1e-9 {
            continue;
        }
        let a5 = c5.clamp(-1.0, 1.0).acos();
        for q5 in [a5, -a5] {
            let s5 = q5.sin();
            // z1 seen from the flange: (s5 c6, -s5 s6, c5).
            let w = r.inverse() * z1;
            let q6 = if s5.abs() < 1e-9 {
                0.0
            } else {
                (-w.y / s5).atan2(w.x / s5)
            };
            let t14 = dh(0, q1).inverse() * t * dh(5, q6).inverse() * dh(4, q5).inverse();
            let p = t14.translation.vector;
            let c3 = (p.x * p.x + p.y * p.y - a2 * a2 - a3 * a3) / (2.0 * a2 * a3);
            if c3.abs() > 1.0 + 1e-9 {
                continue;
            }
            let a3ang = c3.clamp(-1.0, 1.0).acos();
            for q3 in [a3ang, -a3ang] {
                let q2 = p.y.atan2(p.x) - (a3 * q3.sin()).atan2(a2 + a3 * q3.cos());
                let m = t14.rotation.to_rotation_matrix();
                let q234 = m[(1, 0)].atan2(m[(0, 0)]);
                let q4 = q234 - q2 - q3;
                let q = [q1, q2, q3, q4, q5, q6].map(f64::to_degrees);
                let Some(q) = normalise(&q, &[0.0; 6]) else {
                    continue;
                };
                // Guard the derivation: keep only what the forward kinematics confirms.
                let f = forward_iso(&q);
                let dp = (f.translation.vector - p6).norm();
                let dr = (f.rotation * t.rotation.inverse()).angle();
                if dp < 1e-6 && dr < 1e-9 && !out.iter().any(|o: &Joints6| same_joints(o, &q)) {
                    out.push(q);
                }
            }
        }
    }
    out
}

fn same_joints(a: &Joints6, b: &Joints6) -> bool {
    a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-6)
}

/// The tool centre point in the flange frame: the controller's tool coordinate system, set
/// once when the end-effector is mounted (paper 2.5: "after calibrating the tool center
/// point"). Poses on the wire are TCP poses; the DH chain above ends at the flange.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tool {
    pub tcp_in_flange_mm: [f64; 3],
}

impl Tool {
    /// No tool: the TCP is the flange.
    pub const FLANGE: Tool = Tool {
        tcp_in_flange_mm: [0.0; 3],
    };

    pub fn new(tcp_in_flange_mm: [f64; 3]) -> Self {
        Self { tcp_in_flange_mm }
    }

    pub fn flange_T_tcp(&self) -> Isometry3<f64> {
        let [x, y, z] = self.tcp_in_flange_mm;
        Isometry3::translation(x, y, z)
    }

    /// `base_T_tcp` of a joint position.
    pub fn tcp_iso(&self, joints_deg: &Joints6) -> Isometry3<f64> {
        forward_iso(joints_deg) * self.flange_T_tcp()
    }

    pub fn tcp_pose(&self, joints_deg: &Joints6) -> Pose6 {
        iso_to_pose(&self.tcp_iso(joints_deg))
    }

    /// `base_T_flange` for a TCP pose.
    pub fn flange_of(&self, base_T_tcp: &Isometry3<f64>) -> Isometry3<f64> {
        base_T_tcp * self.flange_T_tcp().inverse()
    }

    /// IK of a TCP pose ([`inverse`] of its flange pose).
    pub fn inverse(&self, tcp: &Pose6, seed: &Joints6) -> Option<Joints6> {
        if !tcp.iter().all(|v| v.is_finite()) {
            return None;
        }
        inverse_iso(&self.flange_of(&pose_to_iso(tcp)), seed)
    }

    /// Every closed-form solution of a TCP pose within the joint limits.
    pub fn solutions(&self, tcp: &Isometry3<f64>) -> Vec<Joints6> {
        analytic_solutions(&self.flange_of(tcp))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Common FR5 postures.
    const SEEDS: [Joints6; 6] = [
        [90.0, -90.0, 90.0, -90.0, -90.0, 0.0],
        [0.0, -90.0, 90.0, -90.0, -90.0, 0.0],
        [90.0, -60.0, 110.0, -140.0, -90.0, 0.0],
        [135.0, -80.0, 100.0, -110.0, -90.0, 0.0],
        [45.0, -80.0, 100.0, -110.0, -90.0, 0.0],
        [180.0, -90.0, 90.0, -90.0, -90.0, 0.0],
    ];

    #[test]
    fn the_closed_form_finds_every_posture_and_only_true_ones() {
        // Deterministic joint samples over the limits: each must be among the solutions of its
        // own forward pose, and every solution must reproduce that pose.
        let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
        let mut next = || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x >> 11) as f64 / (1u64 << 53) as f64
        };
        for _ in 0..400 {
            let q: Joints6 = std::array::from_fn(|i| {
                let (lo, hi) = JOINT_LIMITS_DEG[i];
                lo + 1.0 + next() * (hi - lo - 2.0)
            });
            let f = forward_iso(&q);
            let sols = analytic_solutions(&f);
            assert!(!sols.is_empty() && sols.len() <= 8, "{q:?}: {}", sols.len());
            let found = sols.iter().any(|s| {
                s.iter().zip(&q).all(|(a, b)| {
                    let d = (a - b).rem_euclid(360.0);
                    !(1e-5..=360.0 - 1e-5).contains(&d)
                })
            });
            assert!(found, "{q:?} not among {sols:?}");
            for s in &sols {
                assert!(within_limits(s));
                let g = forward_iso(s);
                assert!((g.translation.vector - f.translation.vector).norm() < 1e-6);
            }
        }
    }

    #[test]
    fn a_tool_moves_the_tcp_along_the_flange_axis() {
        let tool = Tool::new([0.0, 0.0, 185.0]);
        let q = [90.0, -80.0, 100.0, -110.0, -90.0, 10.0];
        let flange = forward_iso(&q);
        let tcp = tool.tcp_iso(&q);
        let along = flange.rotation * Vector3::z() * 185.0;
        assert!((tcp.translation.vector - flange.translation.vector - along).norm() < 1e-9);
        let back = tool.inverse(&tool.tcp_pose(&q), &q).expect("reachable");
        assert!(close(&tool.tcp_pose(&back), &tool.tcp_pose(&q), 0.01, 0.01));
    }

    fn close(a: &Pose6, b: &Pose6, tol_mm: f64, tol_deg: f64) -> bool {
        let ta = pose_to_iso(a);
        let tb = pose_to_iso(b);
        let dp = (ta.translation.vector - tb.translation.vector).norm();
        let dr = (ta.rotation * tb.rotation.inverse()).angle().to_degrees();
        dp < tol_mm && dr < tol_deg
    }

    #[test]
    fn zero_pose_matches_the_dh_table() {
        // All joints zero: the arm lies along -X, wrist offsets along Y and Z.
        let p = forward(&[0.0; 6]);
        assert!((p[0] - (-820.0)).abs() < 1e-9, "{p:?}");
        assert!((p[1] - (-(102.0 + 100.0))).abs() < 1e-9, "{p:?}");
        assert!((p[2] - (152.0 - 102.0)).abs() < 1e-9, "{p:?}");
    }

    #[test]
    fn ik_inverts_fk() {
        let samples = [
            [90.0, -80.0, 100.0, -110.0, -90.0, 10.0],
            [60.0, -100.0, 80.0, -70.0, -80.0, -20.0],
            [120.0, -70.0, 120.0, -140.0, -95.0, 30.0],
        ];
        for q in samples {
            let p = forward(&q);
            let seed = [q[0] + 8.0, q[1] - 5.0, q[2] + 6.0, q[3], q[4] + 4.0, q[5]];
            let s = inverse(&p, &seed).expect("reachable");
            assert!(close(&forward(&s), &p, 0.01, 0.01), "{q:?} -> {s:?}");
            assert!(within_limits(&s));
        }
    }

    #[test]
    fn the_configured_poses_are_reachable() {
        let cfg = pepper_config_defaults();
        for p in cfg {
            let s = inverse(&p, &SEEDS[0]).unwrap_or_else(|| panic!("unreachable {p:?}"));
            assert!(close(&forward(&s), &p, 0.01, 0.01));
        }
    }

    fn pepper_config_defaults() -> Vec<Pose6> {
        vec![
            [200.0, 300.0, 450.0, -90.0, 0.0, 0.0],
            [150.0, 600.0, 350.0, -90.0, 0.0, 0.0],
            [-100.0, 280.0, 350.0, -90.0, 0.0, 0.0],
        ]
    }

    #[test]
    fn far_targets_are_unreachable() {
        assert!(inverse(&[2000.0, 0.0, 0.0, 0.0, 0.0, 0.0], &SEEDS[0]).is_none());
        assert!(inverse(&[f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0], &SEEDS[0]).is_none());
    }
}
