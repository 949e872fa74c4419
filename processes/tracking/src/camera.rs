//! Pinhole back-projection with RealSense's distortion conventions (paper Eqs. 1-3).
//!
//! Both models use the Brown-Conrady polynomial on normalised coordinates
//! `(x, y) = ((u - cx) / fx, (v - cy) / fy)` with `r^2 = x^2 + y^2`:
//!
//! ```text
//! x' = x (1 + k1 r^2 + k2 r^4 + k3 r^6) + 2 p1 x y + p2 (r^2 + 2 x^2)
//! y' = y (1 + k1 r^2 + k2 r^4 + k3 r^6) + 2 p2 x y + p1 (r^2 + 2 y^2)
//! ```
//!
//! and differ in its direction, as in librealsense's `rs2_deproject_pixel_to_point`:
//! - `BrownConrady`: the polynomial distorts ideal points into observed ones, so back-projection
//!   inverts it (fixed-point iteration, converged to 1e-12 here rather than librealsense's ten
//!   fixed steps);
//! - `InverseBrownConrady` (the D435i color stream): the polynomial maps observed points to ideal
//!   ones, so back-projection applies it directly, and projection inverts it.
//!
//! Coefficients are ordered k1, k2, p1, p2, k3, as RealSense reports them.

use pepper_shared_types::{DistortionModel, Intrinsics};

/// The Brown-Conrady polynomial.
pub fn brown_conrady_apply(c: &[f64; 5], x: f64, y: f64) -> (f64, f64) {
    let r2 = x * x + y * y;
    let f = 1.0 + c[0] * r2 + c[1] * r2 * r2 + c[4] * r2 * r2 * r2;
    (
        x * f + 2.0 * c[2] * x * y + c[3] * (r2 + 2.0 * x * x),
        y * f + 2.0 * c[3] * x * y + c[2] * (r2 + 2.0 * y * y),
    )
}

/// The point the polynomial maps to `(xd, yd)`, by fixed-point iteration (OpenCV's scheme).
/// Converges for the mild distortion of depth cameras; stops after 50 steps otherwise.
pub fn brown_conrady_invert(c: &[f64; 5], xd: f64, yd: f64) -> (f64, f64) {
    let (mut x, mut y) = (xd, yd);
    for _ in 0..50 {
        let r2 = x * x + y * y;
        let f = 1.0 + c[0] * r2 + c[1] * r2 * r2 + c[4] * r2 * r2 * r2;
        let dx = 2.0 * c[2] * x * y + c[3] * (r2 + 2.0 * x * x);
        let dy = 2.0 * c[3] * x * y + c[2] * (r2 + 2.0 * y * y);
        let (nx, ny) = ((xd - dx) / f, (yd - dy) / f);
        let step = (nx - x).abs() + (ny - y).abs();
        (x, y) = (nx, ny);
        if step < 1e-12 {
            break;
        }
    }
    (x, y)
}

/// The undistorted normalised ray `(X/Z, Y/Z)` through a pixel; `None` for an unknown model.
pub fn undistort_pixel(k: &Intrinsics, pixel_px: [f64; 2]) -> Option<[f64; 2]> {
    let x = (pixel_px[0] - k.cx_px) / k.fx_px;
    let y = (pixel_px[1] - k.cy_px) / k.fy_px;
    let (x, y) = match k.distortion_model()? {
        DistortionModel::None => (x, y),
        DistortionModel::BrownConrady => brown_conrady_invert(&k.coeffs, x, y),
        DistortionModel::InverseBrownConrady => brown_conrady_apply(&k.coeffs, x, y),
    };
    Some([x, y])
}

/// Eqs. 1-3 after undistortion: the camera-frame point (mm) seen at `pixel_px` with depth
/// `depth_mm` (the Z of the point, as depth cameras report it).
pub fn deproject_pixel_mm(k: &Intrinsics, pixel_px: [f64; 2], depth_mm: f64) -> Option<[f64; 3]> {
    let [x, y] = undistort_pixel(k, pixel_px)?;
    Some([x * depth_mm, y * depth_mm, depth_mm])
}

/// The pixel a camera-frame point projects to (the inverse of [`deproject_pixel_mm`]); `None`
/// behind the camera or for an unknown model.
/// Points further off the optical axis than this (tan of the angle; 63 deg) do not project.
pub const MAX_TAN_OFF_AXIS: f64 = 2.0;

pub fn project_point_px(k: &Intrinsics, point_mm: [f64; 3]) -> Option<[f64; 2]> {
    // NaN depth fails this test too.
    if point_mm[2].partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
        return None;
    }
    let x = point_mm[0] / point_mm[2];
    let y = point_mm[1] / point_mm[2];
    // Far outside the lens' field (the D435i's color camera sees about +-35 deg across) the
    // distortion polynomial diverges and a pinhole sends a point beside the lens thousands of
    // pixels out: such a point has no place in this image. Boxes carried there made whole
    // track lists invalid while the camera passed close beside a junction.
    if x.abs() > MAX_TAN_OFF_AXIS || y.abs() > MAX_TAN_OFF_AXIS {
        return None;
    }
    let (x, y) = match k.distortion_model()? {
        DistortionModel::None => (x, y),
        DistortionModel::BrownConrady => brown_conrady_apply(&k.coeffs, x, y),
        DistortionModel::InverseBrownConrady => brown_conrady_invert(&k.coeffs, x, y),
    };
    Some([x * k.fx_px + k.cx_px, y * k.fy_px + k.cy_px])
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// The D435i color intrinsics the simulator uses, with a distortion of a real unit's size.
    pub(crate) fn d435i(model: DistortionModel, coeffs: [f64; 5]) -> Intrinsics {
        Intrinsics {
            fx_px: 918.6,
            fy_px: 916.0,
            cx_px: 631.4,
            cy_px: 356.7,
            coeffs,
            model: model as u32,
            _pad: 0,
        }
    }

    const COEFFS: [f64; 5] = [0.12, -0.25, 0.001, -0.0015, 0.1];

    #[test]
    fn no_distortion_is_the_pinhole_of_eqs_1_to_3() {
        let k = d435i(DistortionModel::None, COEFFS);
        let p = deproject_pixel_mm(&k, [631.4 + 91.86, 356.7 - 45.8], 500.0).expect("model");
        assert!((p[0] - 50.0).abs() < 1e-9 && (p[1] + 25.0).abs() < 1e-9 && p[2] == 500.0);
        let c = deproject_pixel_mm(&k, [631.4, 356.7], 800.0).expect("model");
        assert_eq!(c, [0.0, 0.0, 800.0]);
    }

    #[test]
    fn projection_and_back_projection_are_inverse_for_both_models() {
        for model in [
            DistortionModel::BrownConrady,
            DistortionModel::InverseBrownConrady,
        ] {
            let k = d435i(model, COEFFS);
            for &(u, v) in &[
                (0.0, 0.0),
                (1279.0, 719.0),
                (631.4, 356.7),
                (100.0, 600.0),
                (900.0, 50.0),
            ] {
                let p = deproject_pixel_mm(&k, [u, v], 650.0).expect("model");
                assert!((p[2] - 650.0).abs() < 1e-12);
                let back = project_point_px(&k, p).expect("in front");
                assert!(
                    (back[0] - u).abs() < 1e-6 && (back[1] - v).abs() < 1e-6,
                    "{model:?} ({u}, {v}) -> {back:?}"
                );
            }
        }
    }

    #[test]
    fn distortion_moves_corner_points_and_models_are_opposite() {
        let bc = d435i(DistortionModel::BrownConrady, COEFFS);
        let ibc = d435i(DistortionModel::InverseBrownConrady, COEFFS);
        let plain = d435i(DistortionModel::None, COEFFS);
        let corner = [0.0, 0.0];
        let a = undistort_pixel(&bc, corner).expect("model");
        let b = undistort_pixel(&ibc, corner).expect("model");
        let n = undistort_pixel(&plain, corner).expect("model");
        // With positive k1 the ideal ray of an observed corner pixel is further in for BC
        // (distortion pushed it out) and further out for inverse BC.
        assert!(
            a[0].abs() < n[0].abs() && b[0].abs() > n[0].abs(),
            "{a:?} {b:?} {n:?}"
        );
        // Inverse BC back-projection is the polynomial itself (librealsense's formula).
        let (x, y) = brown_conrady_apply(&COEFFS, n[0], n[1]);
        assert_eq!(b, [x, y]);
    }

    #[test]
    fn unknown_model_and_points_behind_are_refused() {
        let mut k = d435i(DistortionModel::None, COEFFS);
        assert!(project_point_px(&k, [0.0, 0.0, -1.0]).is_none());
        assert!(project_point_px(&k, [0.0, 0.0, f64::NAN]).is_none());
        // Beside the lens, 5 mm in front of it: outside any field of view.
        assert!(project_point_px(&k, [-400.0, 0.0, 5.0]).is_none());
        assert!(project_point_px(&k, [0.0, 300.0, 100.0]).is_none());
        // The image corners still project.
        let corner = deproject_pixel_mm(&k, [0.0, 0.0], 300.0).expect("model");
        assert!(project_point_px(&k, corner).is_some());
        k.model = 9;
        assert!(deproject_pixel_mm(&k, [1.0, 1.0], 500.0).is_none());
    }
}
