//! The depth plane of a frame and the median depth around a pixel (Algorithm 1 line 19).

use pepper_shared_types::{FrameView, Intrinsics, DEPTH_BYTES_PER_PIXEL, FRAME_FLAG_DEPTH_ALIGNED};

/// Why a depth plane cannot be used.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DepthError {
    #[error("depth plane is {got} bytes; {width}x{height} Z16 needs {want}")]
    SizeMismatch {
        width: u32,
        height: u32,
        got: usize,
        want: usize,
    },
    #[error("depth is not aligned to the color image; the tracker samples depth at color pixels")]
    NotAligned,
    #[error("depth scale must be a positive finite number of metres per unit; got {0}")]
    BadScale(String),
}

/// Z16 little-endian depth, 0 = no depth.
#[derive(Debug, Clone, Copy)]
pub struct DepthPlane<'a> {
    width: u32,
    height: u32,
    data: &'a [u8],
}

impl<'a> DepthPlane<'a> {
    pub fn new(width: u32, height: u32, data: &'a [u8]) -> Result<Self, DepthError> {
        // Checked: the sides may come from an unvalidated header.
        let want = (width as usize)
            .checked_mul(height as usize)
            .and_then(|n| n.checked_mul(DEPTH_BYTES_PER_PIXEL))
            .unwrap_or(usize::MAX);
        if data.len() != want {
            return Err(DepthError::SizeMismatch {
                width,
                height,
                got: data.len(),
                want,
            });
        }
        Ok(Self { width, height, data })
    }

    pub fn width(&self) -> u32 {
        self.width
    }
    pub fn height(&self) -> u32 {
        self.height
    }

    /// Raw units at a pixel inside the plane.
    fn units(&self, x: u32, y: u32) -> u16 {
        let i = (y as usize * self.width as usize + x as usize) * DEPTH_BYTES_PER_PIXEL;
        u16::from_le_bytes([self.data[i], self.data[i + 1]])
    }
}

/// Everything the 3D stage needs of one frame.
#[derive(Debug, Clone, Copy)]
pub struct DepthInput<'a> {
    pub plane: DepthPlane<'a>,
    /// Of the color image, which the depth is aligned to.
    pub intrinsics: Intrinsics,
    /// Metres per depth unit.
    pub depth_scale_m: f64,
}

impl<'a> DepthInput<'a> {
    pub fn new(
        plane: DepthPlane<'a>,
        intrinsics: Intrinsics,
        depth_scale_m: f64,
    ) -> Result<Self, DepthError> {
        if !(depth_scale_m.is_finite() && depth_scale_m > 0.0) {
            return Err(DepthError::BadScale(depth_scale_m.to_string()));
        }
        Ok(Self {
            plane,
            intrinsics,
            depth_scale_m,
        })
    }

    /// The depth of a validated frame; refuses depth not aligned to color.
    pub fn from_frame(view: &FrameView<'a>) -> Result<Self, DepthError> {
        let h = view.header;
        if !h.has_flag(FRAME_FLAG_DEPTH_ALIGNED) {
            return Err(DepthError::NotAligned);
        }
        let plane = DepthPlane::new(h.depth_width, h.depth_height, view.depth_z16)?;
        Self::new(plane, h.color_intrinsics, h.depth_scale_m)
    }

    /// Median of the valid depths (mm) in the `(2 w + 1)^2` window around `center_px`, clipped
    /// to the image; 0 and readings outside `min_mm..=max_mm` are invalid. `None` when no pixel
    /// of the window is valid or the center is off the image. `scratch` is reused between calls.
    pub fn median_depth_mm(
        &self,
        center_px: [f64; 2],
        window_px: u32,
        min_mm: f64,
        max_mm: f64,
        scratch: &mut Vec<f64>,
    ) -> Option<f64> {
        let (cx, cy) = (center_px[0].round(), center_px[1].round());
        if !(cx >= 0.0 && cy >= 0.0 && cx < self.plane.width as f64 && cy < self.plane.height as f64) {
            return None;
        }
        let (cx, cy, w) = (cx as i64, cy as i64, window_px as i64);
        let x0 = (cx - w).max(0) as u32;
        let x1 = (cx + w).min(self.plane.width as i64 - 1) as u32;
        let y0 = (cy - w).max(0) as u32;
        let y1 = (cy + w).min(self.plane.height as i64 - 1) as u32;
        let mm_per_unit = self.depth_scale_m * 1000.0;
        scratch.clear();
        for y in y0..=y1 {
            for x in x0..=x1 {
                let u = self.plane.units(x, y);
                if u == 0 {
                    continue;
                }
                let mm = u as f64 * mm_per_unit;
                if mm >= min_mm && mm <= max_mm {
                    scratch.push(mm);
                }
            }
        }
        median(scratch)
    }
}

/// Median (mean of the middle two for an even count); reorders `v`.
pub fn median(v: &mut [f64]) -> Option<f64> {
    let n = v.len();
    if n == 0 {
        return None;
    }
    let mid = n / 2;
    let (_, m, _) = v.select_nth_unstable_by(mid, f64::total_cmp);
    let hi = *m;
    if n % 2 == 1 {
        return Some(hi);
    }
    let lo = v[..mid].iter().copied().fold(f64::NEG_INFINITY, f64::max);
    Some((lo + hi) * 0.5)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::camera::tests::d435i;
    use pepper_shared_types::DistortionModel;

    pub(crate) fn plane_bytes(width: u32, height: u32, mut f: impl FnMut(u32, u32) -> u16) -> Vec<u8> {
        let mut out = Vec::with_capacity((width * height * 2) as usize);
        for y in 0..height {
            for x in 0..width {
                out.extend_from_slice(&f(x, y).to_le_bytes());
            }
        }
        out
    }

    fn input(bytes: &[u8], w: u32, h: u32) -> DepthInput<'_> {
        DepthInput::new(
            DepthPlane::new(w, h, bytes).expect("size"),
            d435i(DistortionModel::None, [0.0; 5]),
            0.001,
        )
        .expect("scale")
    }

    #[test]
    fn median_skips_invalid_and_out_of_range_depth() {
        // 5x5 window at (10, 10): mostly 500 mm, some holes, one 10 m outlier and a 100 mm one.
        let bytes = plane_bytes(32, 32, |x, y| match (x, y) {
            (10, 10) => 0,
            (11, 10) => 10_000,
            (9, 9) => 100,
            (8, _) => 0,
            (12, 12) => 520,
            _ => 500,
        });
        let d = input(&bytes, 32, 32);
        let mut s = Vec::new();
        let m = d
            .median_depth_mm([10.2, 9.8], 2, 150.0, 3000.0, &mut s)
            .expect("valid");
        assert_eq!(m, 500.0);
        // Window 0 at the hole: nothing valid.
        assert_eq!(d.median_depth_mm([10.0, 10.0], 0, 150.0, 3000.0, &mut s), None);
        // Off the image.
        assert_eq!(d.median_depth_mm([-3.0, 10.0], 2, 150.0, 3000.0, &mut s), None);
        assert_eq!(
            d.median_depth_mm([f64::NAN, 10.0], 2, 150.0, 3000.0, &mut s),
            None
        );
        // At a corner the window is clipped.
        assert_eq!(
            d.median_depth_mm([0.0, 0.0], 2, 150.0, 3000.0, &mut s),
            Some(500.0)
        );
    }

    #[test]
    fn median_of_even_count_is_mean_of_middle() {
        assert_eq!(median(&mut [4.0, 1.0, 3.0, 2.0]), Some(2.5));
        assert_eq!(median(&mut [7.0]), Some(7.0));
        assert_eq!(median(&mut []), None);
    }

    #[test]
    fn depth_scale_is_applied() {
        let bytes = plane_bytes(4, 4, |_, _| 4000);
        let d = DepthInput::new(
            DepthPlane::new(4, 4, &bytes).expect("size"),
            d435i(DistortionModel::None, [0.0; 5]),
            0.000125,
        )
        .expect("scale");
        assert_eq!(
            d.median_depth_mm([1.0, 1.0], 1, 150.0, 3000.0, &mut Vec::new()),
            Some(500.0)
        );
    }

    #[test]
    fn bad_planes_are_refused() {
        assert!(matches!(
            DepthPlane::new(u32::MAX, u32::MAX, &[0u8; 32]),
            Err(DepthError::SizeMismatch { .. })
        ));
        assert!(matches!(
            DepthPlane::new(4, 4, &[0u8; 31]),
            Err(DepthError::SizeMismatch { want: 32, .. })
        ));
        let bytes = plane_bytes(4, 4, |_, _| 1);
        let plane = DepthPlane::new(4, 4, &bytes).expect("size");
        let k = d435i(DistortionModel::None, [0.0; 5]);
        assert!(DepthInput::new(plane, k, 0.0).is_err());
        assert!(DepthInput::new(plane, k, f64::NAN).is_err());
    }
}
