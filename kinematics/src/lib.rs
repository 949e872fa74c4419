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

/// Frames 0..=6 (base, after each joint).
fn frames(q_rad: &[f64; 6]) -> [Isometry3<f64>; 7] {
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

/// Seeds tried after the caller's own (the current joints): common FR5 postures.
const SEEDS: [Joints6; 6] = [
    [90.0, -90.0, 90.0, -90.0, -90.0, 0.0],
    [0.0, -90.0, 90.0, -90.0, -90.0, 0.0],
    [90.0, -60.0, 110.0, -140.0, -90.0, 0.0],
    [135.0, -80.0, 100.0, -110.0, -90.0, 0.0],
    [45.0, -80.0, 100.0, -110.0, -90.0, 0.0],
    [180.0, -90.0, 90.0, -90.0, -90.0, 0.0],
];

/// IK: the solution within the joint limits, from `seed` first (continuity), else from the
/// standard seeds. `None` = unreachable (the controller's error 112).
pub fn inverse(target: &Pose6, seed: &Joints6) -> Option<Joints6> {
    if !target.iter().all(|v| v.is_finite()) {
        return None;
    }
    let t = pose_to_iso(target);
    // Beyond the arm's reach no seed helps; skip the search.
    let reach = 425.0 + 395.0 + 102.0 + 102.0 + 100.0 + 152.0;
    if t.translation.vector.norm() > reach {
        return None;
    }
    std::iter::once(*seed)
        .chain(SEEDS.iter().copied())
        .chain(scattered_seeds())
        .find_map(|s| solve_from(&t, &s).and_then(|q| normalise(&q, seed)))
}

/// Deterministic seeds spread over the joint ranges (a cheap global search for postures
/// the fixed seeds miss).
fn scattered_seeds() -> impl Iterator<Item = Joints6> {
    let mut x: u64 = 0x2545_F491_4F6C_DD1D;
    (0..32).map(move |_| {
        let mut q = [0.0; 6];
        for (i, v) in q.iter_mut().enumerate() {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let u = (x >> 11) as f64 / (1u64 << 53) as f64;
            let (lo, hi) = JOINT_LIMITS_DEG[i];
            *v = lo + u * (hi - lo);
        }
        q
    })
}

#[cfg(test)]
mod tests {
    use super::*;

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
