//! The RGB-D frame: one iceoryx2 sample with a [`FrameHeader`] user header and a byte payload
//! holding RGB8 color (row-major, `color_width * color_height * 3` bytes) immediately followed
//! by Z16 depth (`depth_width * depth_height * 2` bytes, little-endian, 0 = no depth).

use crate::{all_finite, validate_transform, RejectReason, Transform4, FORMAT_VERSION};
use bytemuck::{Pod, Zeroable};
use iceoryx2::prelude::ZeroCopySend;

/// Largest image side any supported camera produces (D435i color is 1920 at most).
pub const MAX_IMAGE_SIDE_PX: u32 = 4096;

/// Bytes per color pixel (RGB8).
pub const COLOR_BYTES_PER_PIXEL: usize = 3;
/// Bytes per depth pixel (Z16).
pub const DEPTH_BYTES_PER_PIXEL: usize = 2;

/// Payload bytes of the default 1280x720 color + aligned depth frame (4,608,000).
pub const DEFAULT_FRAME_PAYLOAD_BYTES: usize = 1280 * 720 * (COLOR_BYTES_PER_PIXEL + DEPTH_BYTES_PER_PIXEL);

/// Lens distortion model, with RealSense's names.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum DistortionModel {
    /// No distortion (coefficients ignored).
    None = 0,
    /// Brown-Conrady: distorts ideal pixels into observed ones (k1, k2, p1, p2, k3).
    BrownConrady = 1,
    /// Inverse Brown-Conrady: the coefficients undistort observed pixels (RealSense color).
    InverseBrownConrady = 2,
}

impl DistortionModel {
    /// Parses the wire value.
    pub fn from_u32(v: u32) -> Option<Self> {
        match v {
            0 => Some(Self::None),
            1 => Some(Self::BrownConrady),
            2 => Some(Self::InverseBrownConrady),
            _ => None,
        }
    }
}

/// Pinhole intrinsics of the color stream (depth is aligned to it), in pixels.
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct Intrinsics {
    pub fx_px: f64,
    pub fy_px: f64,
    pub cx_px: f64,
    pub cy_px: f64,
    /// k1, k2, p1, p2, k3 as RealSense orders them.
    pub coeffs: [f64; 5],
    /// A [`DistortionModel`] value.
    pub model: u32,
    pub _pad: u32,
}

impl Intrinsics {
    /// An ideal pinhole (no distortion) with focal lengths `[fx, fy]` and principal point
    /// `[cx, cy]`, pixels.
    pub fn pinhole(focal_px: [f64; 2], principal_px: [f64; 2]) -> Self {
        Self {
            fx_px: focal_px[0],
            fy_px: focal_px[1],
            cx_px: principal_px[0],
            cy_px: principal_px[1],
            coeffs: [0.0; 5],
            model: DistortionModel::None as u32,
            _pad: 0,
        }
    }

    /// The distortion model, if the wire value is a known one.
    pub fn distortion_model(&self) -> Option<DistortionModel> {
        DistortionModel::from_u32(self.model)
    }

    /// Rejects intrinsics no camera can have.
    pub fn validate(&self, width: u32, height: u32) -> Result<(), RejectReason> {
        let v = [self.fx_px, self.fy_px, self.cx_px, self.cy_px];
        if !all_finite(&v) || !all_finite(&self.coeffs) {
            return Err(RejectReason::NonFinite);
        }
        if self.fx_px <= 0.0 || self.fy_px <= 0.0 {
            return Err(RejectReason::BadIntrinsics);
        }
        // The principal point may sit a little off the image, never far outside it.
        let (w, h) = (width as f64, height as f64);
        if self.cx_px < -w || self.cx_px > 2.0 * w || self.cy_px < -h || self.cy_px > 2.0 * h {
            return Err(RejectReason::BadIntrinsics);
        }
        if self.coeffs.iter().any(|c| c.abs() > 10.0) {
            return Err(RejectReason::BadIntrinsics);
        }
        if self.distortion_model().is_none() {
            return Err(RejectReason::UnknownEnumValue);
        }
        Ok(())
    }
}

/// Header flag: depth is aligned to the color image (same pixel grid and intrinsics).
pub const FRAME_FLAG_DEPTH_ALIGNED: u32 = 1 << 0;
/// Header flag: the arm was moving at capture time; vision results are not trusted (paper 2.6).
pub const FRAME_FLAG_ARM_IN_MOTION: u32 = 1 << 1;
/// Header flag: `base_T_camera` holds the camera pose at capture time.
pub const FRAME_FLAG_POSE_VALID: u32 = 1 << 2;
/// Every flag a build of this format may set.
pub const FRAME_FLAGS_KNOWN: u32 =
    FRAME_FLAG_DEPTH_ALIGNED | FRAME_FLAG_ARM_IN_MOTION | FRAME_FLAG_POSE_VALID;

/// The user header of every frame sample.
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct FrameHeader {
    pub format_version: u32,
    /// `FRAME_FLAG_*` bits.
    pub flags: u32,
    /// Increments by one per captured frame of one capture process.
    pub sequence: u64,
    /// When the frame was captured, CLOCK_MONOTONIC.
    pub capture_time_ns: u64,
    /// The camera's own timestamp (RealSense device clock, or the simulator's world clock).
    pub device_time_ns: u64,
    /// When the sample was handed to iceoryx2, CLOCK_MONOTONIC (hand-off latency origin).
    pub publish_time_ns: u64,
    pub color_width: u32,
    pub color_height: u32,
    pub depth_width: u32,
    pub depth_height: u32,
    pub color_intrinsics: Intrinsics,
    /// Metres per depth unit (0.001 for the D435i's default Z16).
    pub depth_scale_m: f64,
    /// Camera pose in the robot base frame at capture time, valid when `FRAME_FLAG_POSE_VALID`.
    pub base_T_camera: Transform4,
}

impl Default for FrameHeader {
    fn default() -> Self {
        let mut h = Self::zeroed();
        h.format_version = FORMAT_VERSION;
        h
    }
}

impl FrameHeader {
    /// Bytes of the color plane.
    /// Saturating, like the others: the header may not be validated yet, and u32 sides of a
    /// hostile header overflow the product (found by fuzzing).
    pub fn color_bytes(&self) -> usize {
        (self.color_width as usize)
            .saturating_mul(self.color_height as usize)
            .saturating_mul(COLOR_BYTES_PER_PIXEL)
    }

    /// Bytes of the depth plane.
    pub fn depth_bytes(&self) -> usize {
        (self.depth_width as usize)
            .saturating_mul(self.depth_height as usize)
            .saturating_mul(DEPTH_BYTES_PER_PIXEL)
    }

    /// Total payload bytes the header promises (`usize::MAX` when beyond any real payload).
    pub fn payload_bytes(&self) -> usize {
        self.color_bytes().saturating_add(self.depth_bytes())
    }

    pub fn has_flag(&self, flag: u32) -> bool {
        self.flags & flag != 0
    }

    /// Checks everything a consumer relies on before it indexes the payload.
    pub fn validate(&self, payload_len: usize) -> Result<(), RejectReason> {
        if self.format_version != FORMAT_VERSION {
            return Err(RejectReason::WrongFormatVersion);
        }
        if self.flags & !FRAME_FLAGS_KNOWN != 0 {
            return Err(RejectReason::UnknownEnumValue);
        }
        for side in [
            self.color_width,
            self.color_height,
            self.depth_width,
            self.depth_height,
        ] {
            if side == 0 || side > MAX_IMAGE_SIDE_PX {
                return Err(RejectReason::BadDimensions);
            }
        }
        if self.has_flag(FRAME_FLAG_DEPTH_ALIGNED)
            && (self.depth_width != self.color_width || self.depth_height != self.color_height)
        {
            return Err(RejectReason::BadDimensions);
        }
        if payload_len != self.payload_bytes() {
            return Err(RejectReason::SizeMismatch);
        }
        self.color_intrinsics
            .validate(self.color_width, self.color_height)?;
        if !self.depth_scale_m.is_finite() {
            return Err(RejectReason::NonFinite);
        }
        if self.depth_scale_m <= 0.0 || self.depth_scale_m > 0.1 {
            return Err(RejectReason::OutOfRange);
        }
        if self.has_flag(FRAME_FLAG_POSE_VALID) {
            validate_transform(&self.base_T_camera)?;
        }
        Ok(())
    }
}

/// A validated view of a frame payload.
#[derive(Debug, Clone, Copy)]
pub struct FrameView<'a> {
    pub header: &'a FrameHeader,
    pub color_rgb8: &'a [u8],
    pub depth_z16: &'a [u8],
}

impl<'a> FrameView<'a> {
    /// Validates the header against the payload and splits the planes.
    pub fn new(header: &'a FrameHeader, payload: &'a [u8]) -> Result<Self, RejectReason> {
        header.validate(payload.len())?;
        let (color_rgb8, depth_z16) = payload.split_at(header.color_bytes());
        Ok(Self {
            header,
            color_rgb8,
            depth_z16,
        })
    }

    /// Raw depth units at a pixel, `None` when outside the image.
    pub fn depth_units(&self, x: u32, y: u32) -> Option<u16> {
        if x >= self.header.depth_width || y >= self.header.depth_height {
            return None;
        }
        let i = (y as usize * self.header.depth_width as usize + x as usize) * DEPTH_BYTES_PER_PIXEL;
        Some(u16::from_le_bytes([self.depth_z16[i], self.depth_z16[i + 1]]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::IDENTITY_TRANSFORM;

    pub(crate) fn good_header() -> FrameHeader {
        FrameHeader {
            format_version: FORMAT_VERSION,
            flags: FRAME_FLAG_DEPTH_ALIGNED | FRAME_FLAG_POSE_VALID,
            sequence: 7,
            capture_time_ns: 1,
            device_time_ns: 1,
            publish_time_ns: 2,
            color_width: 1280,
            color_height: 720,
            depth_width: 1280,
            depth_height: 720,
            color_intrinsics: Intrinsics {
                fx_px: 918.6,
                fy_px: 916.0,
                cx_px: 631.4,
                cy_px: 356.7,
                coeffs: [0.0; 5],
                model: DistortionModel::InverseBrownConrady as u32,
                _pad: 0,
            },
            depth_scale_m: 0.001,
            base_T_camera: IDENTITY_TRANSFORM,
        }
    }

    #[test]
    fn good_header_validates() {
        let h = good_header();
        assert_eq!(h.payload_bytes(), DEFAULT_FRAME_PAYLOAD_BYTES);
        assert_eq!(h.validate(DEFAULT_FRAME_PAYLOAD_BYTES), Ok(()));
    }

    #[test]
    fn hostile_headers_are_rejected_with_reasons() {
        let n = DEFAULT_FRAME_PAYLOAD_BYTES;
        type Mutation = Box<dyn Fn(&mut FrameHeader)>;
        let cases: Vec<(Mutation, usize, RejectReason)> = vec![
            (
                Box::new(|h| h.format_version = 99),
                n,
                RejectReason::WrongFormatVersion,
            ),
            (
                Box::new(|h| h.flags |= 1 << 31),
                n,
                RejectReason::UnknownEnumValue,
            ),
            (Box::new(|h| h.color_width = 0), n, RejectReason::BadDimensions),
            (
                Box::new(|h| h.depth_height = u32::MAX),
                n,
                RejectReason::BadDimensions,
            ),
            (Box::new(|h| h.depth_width = 640), n, RejectReason::BadDimensions),
            (Box::new(|_| {}), n - 1, RejectReason::SizeMismatch),
            (Box::new(|_| {}), 0, RejectReason::SizeMismatch),
            (
                Box::new(|h| h.color_intrinsics.fx_px = f64::NAN),
                n,
                RejectReason::NonFinite,
            ),
            (
                Box::new(|h| h.color_intrinsics.fy_px = -1.0),
                n,
                RejectReason::BadIntrinsics,
            ),
            (
                Box::new(|h| h.color_intrinsics.cx_px = 1e9),
                n,
                RejectReason::BadIntrinsics,
            ),
            (
                Box::new(|h| h.color_intrinsics.model = 17),
                n,
                RejectReason::UnknownEnumValue,
            ),
            (Box::new(|h| h.depth_scale_m = 0.0), n, RejectReason::OutOfRange),
            (
                Box::new(|h| h.depth_scale_m = f64::INFINITY),
                n,
                RejectReason::NonFinite,
            ),
            (
                Box::new(|h| h.base_T_camera[0] = 3.0),
                n,
                RejectReason::BadTransform,
            ),
            (
                Box::new(|h| h.base_T_camera[15] = 0.0),
                n,
                RejectReason::BadTransform,
            ),
            (
                Box::new(|h| h.base_T_camera[3] = f64::NAN),
                n,
                RejectReason::NonFinite,
            ),
        ];
        for (i, (mutate, len, want)) in cases.iter().enumerate() {
            let mut h = good_header();
            mutate(&mut h);
            assert_eq!(h.validate(*len), Err(*want), "case {i}");
        }
    }

    #[test]
    fn garbage_pose_is_ignored_without_pose_flag() {
        let mut h = good_header();
        h.flags &= !FRAME_FLAG_POSE_VALID;
        h.base_T_camera = [f64::NAN; 16];
        assert_eq!(h.validate(DEFAULT_FRAME_PAYLOAD_BYTES), Ok(()));
    }

    #[test]
    fn view_splits_planes_and_reads_depth() {
        let mut h = good_header();
        h.color_width = 4;
        h.color_height = 2;
        h.depth_width = 4;
        h.depth_height = 2;
        h.color_intrinsics.cx_px = 2.0;
        h.color_intrinsics.cy_px = 1.0;
        let mut payload = vec![0u8; h.payload_bytes()];
        let depth_start = h.color_bytes();
        let idx = depth_start + (4 + 3) * 2; // pixel (3, 1)
        payload[idx..idx + 2].copy_from_slice(&1234u16.to_le_bytes());
        let v = FrameView::new(&h, &payload).expect("valid");
        assert_eq!(v.color_rgb8.len(), 24);
        assert_eq!(v.depth_units(3, 1), Some(1234));
        assert_eq!(v.depth_units(4, 1), None);
        assert_eq!(v.depth_units(0, 0), Some(0));
    }

    proptest::proptest! {
        #[test]
        fn random_bytes_never_panic_the_validator(bytes in proptest::collection::vec(proptest::num::u8::ANY, core::mem::size_of::<FrameHeader>()), len in 0usize..10_000_000) {
            let h: FrameHeader = bytemuck::pod_read_unaligned(&bytes);
            let payload = vec![0u8; len.min(64)];
            let _ = h.validate(len);
            let _ = FrameView::new(&h, &payload);
            let _ = h.payload_bytes();
        }
    }
}
