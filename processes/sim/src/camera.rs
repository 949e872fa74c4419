//! The modelled D435i color camera: pinhole intrinsics of a real unit and a Brown-Conrady lens.
//!
//! Distortion model (the one the frame header calls `DistortionModel::BrownConrady`, wire value
//! 1): coefficients `[k1, k2, p1, p2, k3]` map *ideal* normalised coordinates `(x, y) = (X/Z,
//! Y/Z)` to *observed* ones, exactly as OpenCV's `projectPoints`:
//!
//! ```text
//! r2 = x^2 + y^2,  radial = 1 + k1 r2 + k2 r2^2 + k3 r2^3
//! xd = x radial + 2 p1 x y + p2 (r2 + 2 x^2)
//! yd = y radial + p1 (r2 + 2 y^2) + 2 p2 x y
//! u = fx xd + cx,  v = fy yd + cy
//! ```
//!
//! Pixel coordinates follow librealsense: `(0, 0)` is the centre of the top-left pixel. A
//! consumer undistorts with [`CameraModel::undistort_normalized`] (fixed-point iteration) or
//! OpenCV's `undistortPoints` with the same coefficients.

use crate::math::Vec3;

/// Focal lengths and principal point of the D435i color imager (a real unit, 1280x720).
pub const D435I_FX_PX: f64 = 918.6;
pub const D435I_FY_PX: f64 = 916.0;
pub const D435I_CX_PX: f64 = 631.4;
pub const D435I_CY_PX: f64 = 356.7;
pub const D435I_WIDTH: u32 = 1280;
pub const D435I_HEIGHT: u32 = 720;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraModel {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// k1, k2, p1, p2, k3 (RealSense and OpenCV order).
    pub coeffs: [f64; 5],
}

impl CameraModel {
    /// The D435i color intrinsics scaled to `width x height` (the real unit's are 1280x720).
    pub fn d435i_color(width: u32, height: u32, coeffs: [f64; 5]) -> Self {
        let sx = width as f64 / D435I_WIDTH as f64;
        let sy = height as f64 / D435I_HEIGHT as f64;
        Self {
            width,
            height,
            fx: D435I_FX_PX * sx,
            fy: D435I_FY_PX * sy,
            // Pixel centres: scale the continuous coordinate (centre + 0.5).
            cx: (D435I_CX_PX + 0.5) * sx - 0.5,
            cy: (D435I_CY_PX + 0.5) * sy - 0.5,
            coeffs,
        }
    }

    pub fn has_distortion(&self) -> bool {
        self.coeffs.iter().any(|c| *c != 0.0)
    }

    /// Ideal normalised coordinates to observed (distorted) ones.
    #[inline]
    pub fn distort_normalized(&self, x: f64, y: f64) -> (f64, f64) {
        let [k1, k2, p1, p2, k3] = self.coeffs;
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        (
            x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
            y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
        )
    }

    /// Observed normalised coordinates back to ideal ones (fixed-point iteration, as OpenCV's
    /// `undistortPoints`; converges to < 1e-9 for the small coefficients of this lens).
    pub fn undistort_normalized(&self, xd: f64, yd: f64) -> (f64, f64) {
        let [k1, k2, p1, p2, k3] = self.coeffs;
        let (mut x, mut y) = (xd, yd);
        for _ in 0..20 {
            let r2 = x * x + y * y;
            let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
            let dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
            let dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
            let nx = (xd - dx) / radial;
            let ny = (yd - dy) / radial;
            let done = (nx - x).abs() < 1e-12 && (ny - y).abs() < 1e-12;
            x = nx;
            y = ny;
            if done {
                break;
            }
        }
        (x, y)
    }

    /// A camera-frame point (mm, z forward) to a pixel; `None` behind the camera.
    pub fn project(&self, p: Vec3) -> Option<[f64; 2]> {
        if p[2] <= 1e-6 {
            return None;
        }
        let (xd, yd) = self.distort_normalized(p[0] / p[2], p[1] / p[2]);
        Some([self.fx * xd + self.cx, self.fy * yd + self.cy])
    }

    /// A pixel and its depth (camera z, mm) back to the camera-frame point.
    pub fn back_project(&self, u: f64, v: f64, z_mm: f64) -> Vec3 {
        let (x, y) = self.undistort_normalized((u - self.cx) / self.fx, (v - self.cy) / self.fy);
        [x * z_mm, y * z_mm, z_mm]
    }

    /// The ideal normalised ray `(X/Z, Y/Z)` of every pixel centre, row-major (for per-pixel
    /// surfaces such as the ground and the backdrop).
    pub fn ray_table(&self) -> Vec<[f32; 2]> {
        let mut out = Vec::with_capacity(self.width as usize * self.height as usize);
        for v in 0..self.height {
            for u in 0..self.width {
                let (x, y) =
                    self.undistort_normalized((u as f64 - self.cx) / self.fx, (v as f64 - self.cy) / self.fy);
                out.push([x as f32, y as f32]);
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cam() -> CameraModel {
        CameraModel::d435i_color(1280, 720, [-0.055, 0.065, 0.0008, -0.0005, -0.021])
    }

    #[test]
    fn projection_back_projection_round_trip_with_distortion() {
        let c = cam();
        let mut worst: f64 = 0.0;
        for v in (0..720).step_by(37) {
            for u in (0..1280).step_by(41) {
                let z = 350.0 + (u + v) as f64;
                let p = c.back_project(u as f64, v as f64, z);
                assert!((p[2] - z).abs() < 1e-12);
                let px = c.project(p).expect("in front");
                worst = worst.max((px[0] - u as f64).abs()).max((px[1] - v as f64).abs());
            }
        }
        assert!(worst < 1e-6, "worst round-trip error {worst} px");
    }

    #[test]
    fn distortion_is_small_but_present() {
        let c = cam();
        // Centre: no shift. Corner: a few pixels to a few tens, as small lens coefficients give.
        let centre = c.project([0.0, 0.0, 500.0]).expect("front");
        assert!((centre[0] - c.cx).abs() < 1e-9 && (centre[1] - c.cy).abs() < 1e-9);
        let x = (0.0 - c.cx) / c.fx;
        let y = (0.0 - c.cy) / c.fy;
        let p = c.project([x * 500.0, y * 500.0, 500.0]).expect("front");
        let shift = ((p[0] - 0.0).powi(2) + (p[1] - 0.0).powi(2)).sqrt();
        assert!(shift > 3.0 && shift < 60.0, "corner shift {shift} px");
        let plain = CameraModel {
            coeffs: [0.0; 5],
            ..c
        };
        assert!(!plain.has_distortion());
        let q = plain.project([x * 500.0, y * 500.0, 500.0]).expect("front");
        assert!(q[0].abs() < 1e-9 && q[1].abs() < 1e-9);
    }

    #[test]
    fn intrinsics_are_the_real_unit_at_1280x720_and_scale() {
        let c = cam();
        assert_eq!((c.fx, c.fy, c.cx, c.cy), (918.6, 916.0, 631.4, 356.7));
        let s = CameraModel::d435i_color(640, 360, [0.0; 5]);
        assert!((s.fx - 459.3).abs() < 1e-9 && (s.cx - 315.45).abs() < 1e-9);
        assert!(c.project([0.0, 0.0, -1.0]).is_none());
    }
}
