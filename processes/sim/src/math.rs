//! Small rigid-body math in f64 (world, poses, ground truth). The renderer converts what it
//! needs to f32 once per frame.

pub type Vec3 = [f64; 3];

pub fn add(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
pub fn sub(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
pub fn scale(a: Vec3, s: f64) -> Vec3 {
    [a[0] * s, a[1] * s, a[2] * s]
}
pub fn dot(a: Vec3, b: Vec3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
pub fn cross(a: Vec3, b: Vec3) -> Vec3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
pub fn norm(a: Vec3) -> f64 {
    dot(a, a).sqrt()
}
/// Unit vector along `a`; a zero vector stays zero.
pub fn normalize(a: Vec3) -> Vec3 {
    let n = norm(a);
    if n > 0.0 {
        scale(a, 1.0 / n)
    } else {
        a
    }
}
pub fn lerp(a: Vec3, b: Vec3, t: f64) -> Vec3 {
    add(a, scale(sub(b, a), t))
}

/// A unit vector perpendicular to `a` (any one).
pub fn any_perpendicular(a: Vec3) -> Vec3 {
    let helper = if a[0].abs() < 0.9 {
        [1.0, 0.0, 0.0]
    } else {
        [0.0, 1.0, 0.0]
    };
    normalize(cross(a, helper))
}

/// Row-major 3x3 rotation.
pub type Mat3 = [[f64; 3]; 3];

pub const IDENTITY3: Mat3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

pub fn mat_mul(a: &Mat3, b: &Mat3) -> Mat3 {
    let mut m = [[0.0; 3]; 3];
    for (i, row) in m.iter_mut().enumerate() {
        for (j, x) in row.iter_mut().enumerate() {
            *x = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    m
}
pub fn mat_vec(a: &Mat3, v: Vec3) -> Vec3 {
    [dot(a[0], v), dot(a[1], v), dot(a[2], v)]
}
pub fn transpose(a: &Mat3) -> Mat3 {
    let mut m = [[0.0; 3]; 3];
    for (i, row) in m.iter_mut().enumerate() {
        for (j, x) in row.iter_mut().enumerate() {
            *x = a[j][i];
        }
    }
    m
}
pub fn rot_x(rad: f64) -> Mat3 {
    let (s, c) = rad.sin_cos();
    [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]
}
pub fn rot_y(rad: f64) -> Mat3 {
    let (s, c) = rad.sin_cos();
    [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]
}
pub fn rot_z(rad: f64) -> Mat3 {
    let (s, c) = rad.sin_cos();
    [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
}
/// Rotation by `rad` about the unit `axis` (Rodrigues).
pub fn rot_axis(axis: Vec3, rad: f64) -> Mat3 {
    let [x, y, z] = normalize(axis);
    let (s, c) = rad.sin_cos();
    let t = 1.0 - c;
    [
        [t * x * x + c, t * x * y - s * z, t * x * z + s * y],
        [t * x * y + s * z, t * y * y + c, t * y * z - s * x],
        [t * x * z - s * y, t * y * z + s * x, t * z * z + c],
    ]
}

/// A rigid transform `parent_T_child`: `p_parent = r * p_child + t` (mm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub r: Mat3,
    pub t: Vec3,
}

/// Why a 4x4 is not a rigid transform.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PoseError {
    #[error("transform has non-finite entries")]
    NonFinite,
    #[error("transform's last row is not [0, 0, 0, 1]")]
    NotAffine,
    #[error("transform's rotation is not orthonormal with determinant +1")]
    NotRotation,
}

impl Pose {
    pub const IDENTITY: Pose = Pose {
        r: IDENTITY3,
        t: [0.0; 3],
    };

    pub fn new(r: Mat3, t: Vec3) -> Self {
        Self { r, t }
    }

    /// The FR5 / Fairino pose convention used by `arm.initial_pose`: x, y, z in mm and
    /// rx, ry, rz in degrees with `R = Rz(rz) * Ry(ry) * Rx(rx)` (fixed-axis X-Y-Z).
    pub fn from_xyz_rxryrz_deg(p: [f64; 6]) -> Self {
        let r = mat_mul(
            &rot_z(p[5].to_radians()),
            &mat_mul(&rot_y(p[4].to_radians()), &rot_x(p[3].to_radians())),
        );
        Self {
            r,
            t: [p[0], p[1], p[2]],
        }
    }

    /// From a row-major 4x4, checked to be rigid.
    pub fn from_matrix(m: &[f64; 16]) -> Result<Self, PoseError> {
        if m.iter().any(|x| !x.is_finite()) {
            return Err(PoseError::NonFinite);
        }
        if m[12] != 0.0 || m[13] != 0.0 || m[14] != 0.0 || m[15] != 1.0 {
            return Err(PoseError::NotAffine);
        }
        let r = [[m[0], m[1], m[2]], [m[4], m[5], m[6]], [m[8], m[9], m[10]]];
        let rt = mat_mul(&transpose(&r), &r);
        for (i, row) in rt.iter().enumerate() {
            for (j, x) in row.iter().enumerate() {
                let expect = if i == j { 1.0 } else { 0.0 };
                if (x - expect).abs() > 1e-6 {
                    return Err(PoseError::NotRotation);
                }
            }
        }
        if dot(r[0], cross(r[1], r[2])) <= 0.0 {
            return Err(PoseError::NotRotation);
        }
        Ok(Self {
            r,
            t: [m[3], m[7], m[11]],
        })
    }

    pub fn to_matrix(&self) -> [f64; 16] {
        let (r, t) = (&self.r, &self.t);
        [
            r[0][0], r[0][1], r[0][2], t[0], //
            r[1][0], r[1][1], r[1][2], t[1], //
            r[2][0], r[2][1], r[2][2], t[2], //
            0.0, 0.0, 0.0, 1.0,
        ]
    }

    /// `self * other`: with `self = a_T_b` and `other = b_T_c`, gives `a_T_c`.
    pub fn compose(&self, other: &Pose) -> Pose {
        Pose {
            r: mat_mul(&self.r, &other.r),
            t: add(mat_vec(&self.r, other.t), self.t),
        }
    }

    pub fn inverse(&self) -> Pose {
        let rt = transpose(&self.r);
        Pose {
            r: rt,
            t: scale(mat_vec(&rt, self.t), -1.0),
        }
    }

    pub fn apply(&self, p: Vec3) -> Vec3 {
        add(mat_vec(&self.r, p), self.t)
    }

    pub fn rotate(&self, v: Vec3) -> Vec3 {
        mat_vec(&self.r, v)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: Vec3, b: Vec3, tol: f64) -> bool {
        (0..3).all(|i| (a[i] - b[i]).abs() <= tol)
    }

    #[test]
    fn rz_ry_rx_order_matches_the_documented_convention() {
        // rx = -90: the tool z axis points along base +y, tool y along base -z.
        let p = Pose::from_xyz_rxryrz_deg([0.0, 0.0, 0.0, -90.0, 0.0, 0.0]);
        assert!(close(p.rotate([0.0, 0.0, 1.0]), [0.0, 1.0, 0.0], 1e-12));
        assert!(close(p.rotate([0.0, 1.0, 0.0]), [0.0, 0.0, -1.0], 1e-12));
        // Extrinsic X then Y then Z equals the matrix product Rz*Ry*Rx.
        let q = Pose::from_xyz_rxryrz_deg([0.0, 0.0, 0.0, 30.0, 20.0, 10.0]);
        let v = [0.3, -0.5, 0.8];
        let by_hand = mat_vec(
            &rot_z(10f64.to_radians()),
            mat_vec(&rot_y(20f64.to_radians()), mat_vec(&rot_x(30f64.to_radians()), v)),
        );
        assert!(close(q.rotate(v), by_hand, 1e-12));
    }

    #[test]
    fn matrix_round_trip_and_inverse() {
        let p = Pose::from_xyz_rxryrz_deg([10.0, -20.0, 30.0, 12.0, -40.0, 75.0]);
        let m = p.to_matrix();
        let q = Pose::from_matrix(&m).expect("rigid");
        assert!(close(q.t, p.t, 1e-12));
        let x = [5.0, 6.0, 7.0];
        assert!(close(p.inverse().apply(p.apply(x)), x, 1e-9));
        assert!(close(p.compose(&p.inverse()).t, [0.0; 3], 1e-9));
    }

    #[test]
    fn non_rigid_matrices_are_refused() {
        let mut m = Pose::IDENTITY.to_matrix();
        m[0] = 2.0;
        assert_eq!(Pose::from_matrix(&m), Err(PoseError::NotRotation));
        let mut m = Pose::IDENTITY.to_matrix();
        m[15] = 0.0;
        assert_eq!(Pose::from_matrix(&m), Err(PoseError::NotAffine));
        let mut m = Pose::IDENTITY.to_matrix();
        m[3] = f64::NAN;
        assert_eq!(Pose::from_matrix(&m), Err(PoseError::NonFinite));
        // A reflection is orthonormal but not a rotation.
        let mut m = Pose::IDENTITY.to_matrix();
        m[0] = -1.0;
        assert_eq!(Pose::from_matrix(&m), Err(PoseError::NotRotation));
    }
}
