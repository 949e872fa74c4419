//! The camera a frame was taken with: where it was in the robot base frame and how it
//! projects. The tracker keeps each junction in the base frame and carries it into every new
//! view with this (the `base` state frame); without a pose it tracks in the image plane.

use crate::camera::project_point_px;
use nalgebra::{Matrix3, Vector3};
use pepper_shared_types::{validate_transform, FrameHeader, Intrinsics, Transform4, FRAME_FLAG_POSE_VALID};

/// A rigid transform `a_T_b` (mm): rotation and translation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub rotation: Matrix3<f64>,
    pub translation_mm: Vector3<f64>,
}

impl Pose {
    pub const IDENTITY: Pose = Pose {
        rotation: Matrix3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0),
        translation_mm: Vector3::new(0.0, 0.0, 0.0),
    };

    /// A wire transform (row-major 4x4, mm); `None` unless it is a finite rigid transform.
    pub fn from_transform(t: &Transform4) -> Option<Self> {
        validate_transform(t).ok()?;
        Some(Self {
            rotation: Matrix3::new(t[0], t[1], t[2], t[4], t[5], t[6], t[8], t[9], t[10]),
            translation_mm: Vector3::new(t[3], t[7], t[11]),
        })
    }

    /// The wire form (row-major 4x4, mm).
    pub fn to_transform(&self) -> Transform4 {
        let (r, t) = (&self.rotation, &self.translation_mm);
        [
            r[(0, 0)],
            r[(0, 1)],
            r[(0, 2)],
            t[0], //
            r[(1, 0)],
            r[(1, 1)],
            r[(1, 2)],
            t[1], //
            r[(2, 0)],
            r[(2, 1)],
            r[(2, 2)],
            t[2], //
            0.0,
            0.0,
            0.0,
            1.0,
        ]
    }

    /// A camera at `position_mm` in a base frame whose y axis points at the plants and z axis
    /// up, looking along base +y turned by `yaw_deg` about base z (camera x = base x, camera y
    /// = -base z at yaw 0): the harvester's camera in tests and examples.
    pub fn looking_along_y(position_mm: [f64; 3], yaw_deg: f64) -> Self {
        let look = Matrix3::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, -1.0, 0.0);
        let yaw = nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), yaw_deg.to_radians());
        Pose {
            rotation: yaw.matrix() * look,
            translation_mm: Vector3::new(position_mm[0], position_mm[1], position_mm[2]),
        }
    }

    /// `b_T_a` for this `a_T_b`.
    pub fn inverse(&self) -> Self {
        let rt = self.rotation.transpose();
        Self {
            rotation: rt,
            translation_mm: -(rt * self.translation_mm),
        }
    }

    /// Maps a point of frame `b` into frame `a`.
    pub fn apply(&self, p: [f64; 3]) -> [f64; 3] {
        let v = self.rotation * Vector3::new(p[0], p[1], p[2]) + self.translation_mm;
        [v[0], v[1], v[2]]
    }

    /// Whether two camera poses look at the scene from about the same place: camera centres
    /// within `mm` and optical axes within `deg`.
    pub fn near(&self, other: &Pose, mm: f64, deg: f64) -> bool {
        let d = (self.translation_mm - other.translation_mm).norm();
        // The optical axis is the third column of base_R_camera.
        let cos = self
            .rotation
            .column(2)
            .dot(&other.rotation.column(2))
            .clamp(-1.0, 1.0);
        d <= mm && cos.acos().to_degrees() <= deg
    }
}

/// A frame's camera: `base_T_camera`, the color intrinsics and the image size.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraView {
    pub base_T_camera: Pose,
    pub camera_T_base: Pose,
    pub intrinsics: Intrinsics,
    pub size_px: [u32; 2],
}

impl CameraView {
    pub fn new(base_T_camera: Pose, intrinsics: Intrinsics, size_px: [u32; 2]) -> Self {
        Self {
            camera_T_base: base_T_camera.inverse(),
            base_T_camera,
            intrinsics,
            size_px,
        }
    }

    /// The view of a validated frame header, if it carries a valid pose.
    pub fn from_header(h: &FrameHeader) -> Option<Self> {
        if !h.has_flag(FRAME_FLAG_POSE_VALID) {
            return None;
        }
        let pose = Pose::from_transform(&h.base_T_camera)?;
        Some(Self::new(
            pose,
            h.color_intrinsics,
            [h.color_width, h.color_height],
        ))
    }

    /// Where a base-frame point appears: the camera-frame point and, in front of the camera,
    /// its pixel.
    pub fn project(&self, base_mm: [f64; 3]) -> ([f64; 3], Option<[f64; 2]>) {
        let c = self.camera_T_base.apply(base_mm);
        (c, project_point_px(&self.intrinsics, c))
    }

    /// Whether a pixel is inside the image.
    pub fn contains(&self, px: [f64; 2]) -> bool {
        px[0] >= 0.0 && px[1] >= 0.0 && px[0] < self.size_px[0] as f64 && px[1] < self.size_px[1] as f64
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    pub(crate) fn camera_at(position_mm: [f64; 3], yaw_deg: f64) -> Pose {
        Pose::looking_along_y(position_mm, yaw_deg)
    }

    #[test]
    fn wire_transforms_round_trip_and_bad_ones_are_refused() {
        let p = camera_at([10.0, 20.0, 30.0], 15.0);
        let r = p.rotation;
        let t = p.to_transform();
        assert_eq!((t[3], t[7], t[11], t[15]), (10.0, 20.0, 30.0, 1.0));
        let back = Pose::from_transform(&t).expect("rigid");
        assert!((back.rotation - r).abs().max() < 1e-12);
        let x = [5.0, -7.0, 400.0];
        let y = back.inverse().apply(back.apply(x));
        assert!((0..3).all(|a| (y[a] - x[a]).abs() < 1e-9), "{y:?}");
        assert!(Pose::from_transform(&[0.0; 16]).is_none());
        let mut nan = t;
        nan[3] = f64::NAN;
        assert!(Pose::from_transform(&nan).is_none());
    }

    #[test]
    fn near_compares_position_and_axis() {
        let a = camera_at([0.0, 0.0, 0.0], 0.0);
        assert!(a.near(&camera_at([30.0, 0.0, 0.0], 5.0), 50.0, 10.0));
        assert!(!a.near(&camera_at([80.0, 0.0, 0.0], 0.0), 50.0, 10.0));
        assert!(!a.near(&camera_at([0.0, 0.0, 0.0], 25.0), 50.0, 10.0));
    }

    #[test]
    fn a_point_ahead_projects_into_the_view() {
        let k = Intrinsics::pinhole([600.0, 600.0], [320.0, 240.0]);
        let v = CameraView::new(camera_at([0.0, 0.0, 500.0], 0.0), k, [640, 480]);
        // 400 mm ahead (base +y), 50 mm to the right (+x), level with the camera.
        let (c, px) = v.project([50.0, 400.0, 500.0]);
        assert!((c[2] - 400.0).abs() < 1e-9 && (c[0] - 50.0).abs() < 1e-9, "{c:?}");
        let px = px.expect("in front");
        assert!(
            (px[0] - 395.0).abs() < 1e-9 && (px[1] - 240.0).abs() < 1e-9,
            "{px:?}"
        );
        assert!(v.contains(px));
        // Behind the camera: no pixel.
        assert!(v.project([0.0, -100.0, 500.0]).1.is_none());
    }
}
