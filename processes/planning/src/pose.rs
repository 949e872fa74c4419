//! Rigid transforms: the row-major `[f64; 16]` wire form, nalgebra inside, and the FR5 pose
//! convention.
//!
//! Depends on nalgebra and std only, so that other stages (hwio) can take this file as is.
//!
//! Conventions:
//! - `a_T_b` maps points in frame `b` into frame `a`: `p_a = a_T_b * p_b`.
//! - Wire transforms are row-major 4x4, `t[4 * row + col]`, translations in mm.
//! - FR5 TCP poses are `[x, y, z, rx, ry, rz]`, mm and degrees, the tool frame in the base
//!   frame. The angles are taken as fixed-axis (extrinsic) X-Y-Z rotations: first `rx` about the
//!   base X axis, then `ry` about the base Y axis, then `rz` about the base Z axis, so
//!   `R = Rz(rz) * Ry(ry) * Rx(rx)` (the same matrix as intrinsic Z-Y'-X''). This is the usual
//!   reading of Fairino's "rx, ry, rz" and the one the FR5 emulator must implement; it is an
//!   assumption until checked on the controller (command a pose, read back `GetActualTCPPose`
//!   and the flange axes).

use nalgebra::{Isometry3, Matrix3, Matrix4, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

/// Largest deviation of `R^T R` from identity accepted for a rotation from outside.
pub const ORTHONORMAL_TOLERANCE: f64 = 1e-3;

/// Why a transform or pose cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PoseError {
    #[error("transform contains a non-finite number")]
    NonFinite,
    #[error("last row of the transform must be [0, 0, 0, 1]; got {0:?}")]
    BadLastRow([f64; 4]),
    #[error("rotation part is not orthonormal (|R^T R - I| = {deviation:.2e}, allowed {ORTHONORMAL_TOLERANCE:.0e})")]
    NotOrthonormal { deviation: f64 },
    #[error("rotation part is a reflection (det = {det:.3})")]
    Reflection { det: f64 },
}

/// Largest element of `|R^T R - I|`.
pub fn orthonormality_deviation(r: &Matrix3<f64>) -> f64 {
    (r.transpose() * r - Matrix3::identity()).abs().max()
}

/// A proper rotation (orthonormal within [`ORTHONORMAL_TOLERANCE`], det +1), snapped onto
/// SO(3).
pub fn rotation_from_matrix(r: &Matrix3<f64>) -> Result<Rotation3<f64>, PoseError> {
    if r.iter().any(|v| !v.is_finite()) {
        return Err(PoseError::NonFinite);
    }
    let deviation = orthonormality_deviation(r);
    if deviation > ORTHONORMAL_TOLERANCE {
        return Err(PoseError::NotOrthonormal { deviation });
    }
    let det = r.determinant();
    if det < 0.0 {
        return Err(PoseError::Reflection { det });
    }
    // Nearest rotation (polar decomposition via SVD) so that small rounding does not accumulate.
    let svd = r.svd(true, true);
    match (svd.u, svd.v_t) {
        (Some(u), Some(v_t)) => Ok(Rotation3::from_matrix_unchecked(u * v_t)),
        _ => Err(PoseError::NotOrthonormal { deviation }),
    }
}

/// The 4x4 matrix of a row-major wire transform, unchecked.
pub fn matrix_from_row_major(t: &[f64; 16]) -> Matrix4<f64> {
    Matrix4::from_row_slice(t)
}

/// Row-major wire form of a 4x4 matrix.
pub fn matrix_to_row_major(m: &Matrix4<f64>) -> [f64; 16] {
    let mut out = [0.0; 16];
    for row in 0..4 {
        for col in 0..4 {
            out[4 * row + col] = m[(row, col)];
        }
    }
    out
}

/// A checked rigid transform from the wire form.
pub fn isometry_from_row_major(t: &[f64; 16]) -> Result<Isometry3<f64>, PoseError> {
    if t.iter().any(|v| !v.is_finite()) {
        return Err(PoseError::NonFinite);
    }
    let last = [t[12], t[13], t[14], t[15]];
    if last[0] != 0.0 || last[1] != 0.0 || last[2] != 0.0 || (last[3] - 1.0).abs() > 1e-9 {
        return Err(PoseError::BadLastRow(last));
    }
    let m = matrix_from_row_major(t);
    let r = rotation_from_matrix(&m.fixed_view::<3, 3>(0, 0).into_owned())?;
    Ok(Isometry3::from_parts(
        Translation3::new(t[3], t[7], t[11]),
        UnitQuaternion::from_rotation_matrix(&r),
    ))
}

/// The wire form of a rigid transform.
pub fn isometry_to_row_major(iso: &Isometry3<f64>) -> [f64; 16] {
    matrix_to_row_major(&iso.to_homogeneous())
}

/// Rotation matrix of fixed-axis X-Y-Z angles in degrees: `Rz(rz) * Ry(ry) * Rx(rx)`.
pub fn rotation_from_rxyz_deg(rx_deg: f64, ry_deg: f64, rz_deg: f64) -> Rotation3<f64> {
    let rx = Rotation3::from_axis_angle(&Vector3::x_axis(), rx_deg.to_radians());
    let ry = Rotation3::from_axis_angle(&Vector3::y_axis(), ry_deg.to_radians());
    let rz = Rotation3::from_axis_angle(&Vector3::z_axis(), rz_deg.to_radians());
    rz * ry * rx
}

/// Fixed-axis X-Y-Z angles in degrees of a rotation, each in (-180, 180], `ry` in [-90, 90].
/// At gimbal lock (`|ry| = 90`) only `rz - rx` (or `rz + rx`) is defined; `rx` is then 0.
pub fn rotation_to_rxyz_deg(r: &Rotation3<f64>) -> [f64; 3] {
    let m = r.matrix();
    // R = Rz Ry Rx: m20 = -sin(ry), m21 = cos(ry) sin(rx), m22 = cos(ry) cos(rx),
    // m10 = sin(rz) cos(ry), m00 = cos(rz) cos(ry).
    let sy = (-m[(2, 0)]).clamp(-1.0, 1.0);
    let cy = (m[(0, 0)].powi(2) + m[(1, 0)].powi(2)).sqrt();
    let (rx, ry, rz) = if cy > 1e-9 {
        (
            m[(2, 1)].atan2(m[(2, 2)]),
            sy.atan2(cy),
            m[(1, 0)].atan2(m[(0, 0)]),
        )
    } else {
        // Gimbal lock: set rx = 0; then m01 = -sin(rz), m11 = cos(rz) for either sign of ry.
        let ry = if sy > 0.0 {
            std::f64::consts::FRAC_PI_2
        } else {
            -std::f64::consts::FRAC_PI_2
        };
        (0.0, ry, (-m[(0, 1)]).atan2(m[(1, 1)]))
    };
    [
        normalize_deg(rx.to_degrees()),
        ry.to_degrees(),
        normalize_deg(rz.to_degrees()),
    ]
}

fn normalize_deg(a: f64) -> f64 {
    let mut a = a % 360.0;
    if a <= -180.0 {
        a += 360.0;
    } else if a > 180.0 {
        a -= 360.0;
    }
    a
}

/// `base_T_tool` of an FR5 TCP pose `[x, y, z (mm), rx, ry, rz (deg)]`.
pub fn fr5_pose_to_isometry(pose: &[f64; 6]) -> Result<Isometry3<f64>, PoseError> {
    if pose.iter().any(|v| !v.is_finite()) {
        return Err(PoseError::NonFinite);
    }
    let r = rotation_from_rxyz_deg(pose[3], pose[4], pose[5]);
    Ok(Isometry3::from_parts(
        Translation3::new(pose[0], pose[1], pose[2]),
        UnitQuaternion::from_rotation_matrix(&r),
    ))
}

/// The FR5 TCP pose of `base_T_tool`.
pub fn isometry_to_fr5_pose(iso: &Isometry3<f64>) -> [f64; 6] {
    let t = iso.translation.vector;
    let [rx, ry, rz] = rotation_to_rxyz_deg(&iso.rotation.to_rotation_matrix());
    [t.x, t.y, t.z, rx, ry, rz]
}

/// Maps a point through `a_T_b`.
pub fn transform_point(a_T_b: &Isometry3<f64>, p_b: &[f64; 3]) -> [f64; 3] {
    let p = a_T_b * Point3::new(p_b[0], p_b[1], p_b[2]);
    [p.x, p.y, p.z]
}

/// Angle of the rotation between two orientations, in degrees.
pub fn rotation_angle_between_deg(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> f64 {
    a.angle_to(b).to_degrees()
}

/// The camera pose in the base frame from the tool pose at the frame's capture time and the
/// hand-eye result: `base_T_camera = base_T_tool * tool_T_camera`.
pub fn base_T_camera(base_T_tool: &Isometry3<f64>, tool_T_camera: &Isometry3<f64>) -> Isometry3<f64> {
    base_T_tool * tool_T_camera
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rx(a: f64) -> Matrix3<f64> {
        let (s, c) = a.to_radians().sin_cos();
        Matrix3::new(1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c)
    }
    fn ry(a: f64) -> Matrix3<f64> {
        let (s, c) = a.to_radians().sin_cos();
        Matrix3::new(c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c)
    }
    fn rz(a: f64) -> Matrix3<f64> {
        let (s, c) = a.to_radians().sin_cos();
        Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
    }

    #[test]
    fn fixed_axis_xyz_is_rz_ry_rx() {
        let r = rotation_from_rxyz_deg(10.0, -35.0, 120.0);
        let expect = rz(120.0) * ry(-35.0) * rx(10.0);
        assert!((r.matrix() - expect).abs().max() < 1e-12);
        // Fixed-axis X then Y then Z equals intrinsic Z, Y', X'' (nalgebra's roll-pitch-yaw).
        let n = Rotation3::from_euler_angles(10f64.to_radians(), (-35f64).to_radians(), 120f64.to_radians());
        assert!((n.matrix() - expect).abs().max() < 1e-12);
    }

    #[test]
    fn a_quarter_turn_about_x_maps_y_to_z() {
        let iso = fr5_pose_to_isometry(&[0.0, 0.0, 0.0, 90.0, 0.0, 0.0]).unwrap();
        let p = transform_point(&iso, &[0.0, 1.0, 0.0]);
        assert!((p[0]).abs() < 1e-12 && (p[1]).abs() < 1e-12 && (p[2] - 1.0).abs() < 1e-12);
    }

    #[test]
    fn fr5_pose_round_trips_including_gimbal_lock() {
        let poses = [
            [200.0, 300.0, 450.0, -90.0, 0.0, 0.0],
            [1.0, -2.0, 3.0, 179.0, 89.0, -179.0],
            [0.0, 0.0, 0.0, 30.0, -60.0, 45.0],
            [5.0, 5.0, 5.0, 0.0, 90.0, 40.0],
            [5.0, 5.0, 5.0, 0.0, -90.0, -70.0],
            [5.0, 5.0, 5.0, 180.0, 0.0, 180.0],
        ];
        for p in poses {
            let iso = fr5_pose_to_isometry(&p).unwrap();
            let back = isometry_to_fr5_pose(&iso);
            let iso2 = fr5_pose_to_isometry(&back).unwrap();
            // Angles may differ by representation; the transform must not.
            let d = (iso.to_homogeneous() - iso2.to_homogeneous()).abs().max();
            assert!(d < 1e-9, "{p:?} -> {back:?}: {d}");
            assert!(back[4].abs() <= 90.0 + 1e-9);
        }
        // Away from gimbal lock, the angles themselves come back.
        let p = [10.0, 20.0, 30.0, -120.0, 33.0, 75.0];
        let back = isometry_to_fr5_pose(&fr5_pose_to_isometry(&p).unwrap());
        for i in 0..6 {
            assert!((p[i] - back[i]).abs() < 1e-9, "{p:?} vs {back:?}");
        }
    }

    #[test]
    fn row_major_round_trip_and_layout() {
        let iso = fr5_pose_to_isometry(&[100.0, -50.0, 25.0, 12.0, 34.0, 56.0]).unwrap();
        let t = isometry_to_row_major(&iso);
        assert_eq!(
            (t[3], t[7], t[11]),
            (100.0, -50.0, 25.0),
            "translation in the last column"
        );
        assert_eq!(&t[12..], &[0.0, 0.0, 0.0, 1.0]);
        let back = isometry_from_row_major(&t).unwrap();
        assert!((back.to_homogeneous() - iso.to_homogeneous()).abs().max() < 1e-12);
        assert_eq!(matrix_to_row_major(&matrix_from_row_major(&t)), t);
    }

    #[test]
    fn bad_wire_transforms_are_rejected() {
        let mut t = isometry_to_row_major(&Isometry3::identity());
        t[0] = 2.0;
        assert!(matches!(
            isometry_from_row_major(&t),
            Err(PoseError::NotOrthonormal { .. })
        ));
        let mut t = isometry_to_row_major(&Isometry3::identity());
        t[0] = -1.0;
        assert!(matches!(
            isometry_from_row_major(&t),
            Err(PoseError::Reflection { .. })
        ));
        let mut t = isometry_to_row_major(&Isometry3::identity());
        t[13] = 1.0;
        assert!(matches!(
            isometry_from_row_major(&t),
            Err(PoseError::BadLastRow(_))
        ));
        let mut t = isometry_to_row_major(&Isometry3::identity());
        t[5] = f64::NAN;
        assert_eq!(isometry_from_row_major(&t), Err(PoseError::NonFinite));
        assert_eq!(
            fr5_pose_to_isometry(&[0.0, 0.0, f64::INFINITY, 0.0, 0.0, 0.0]),
            Err(PoseError::NonFinite)
        );
    }

    #[test]
    fn camera_point_reaches_base_through_tool_and_hand_eye() {
        // Tool 400 mm above the base origin, looking down (tool Z = base -Z).
        let base_T_tool = fr5_pose_to_isometry(&[0.0, 0.0, 400.0, 180.0, 0.0, 0.0]).unwrap();
        // Camera 60 mm along tool -Y and 40 mm along tool Z, axes parallel to the tool's.
        let tool_T_camera = isometry_from_row_major(&[
            1.0, 0.0, 0.0, 0.0, //
            0.0, 1.0, 0.0, -60.0, //
            0.0, 0.0, 1.0, 40.0, //
            0.0, 0.0, 0.0, 1.0,
        ])
        .unwrap();
        let bTc = base_T_camera(&base_T_tool, &tool_T_camera);
        // A point 300 mm in front of the camera.
        let p = transform_point(&bTc, &[0.0, 0.0, 300.0]);
        // Camera origin: tool (0,-60,40) -> base (0, 60, 360); 300 mm further down: z = 60.
        let expect = [0.0, 60.0, 60.0];
        for i in 0..3 {
            assert!((p[i] - expect[i]).abs() < 1e-9, "{p:?}");
        }
    }
}
