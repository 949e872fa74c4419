//! The depth plane of a frame and the median depth around a pixel (Algorithm 1 line 19).

use pepper_shared_types::{FrameView, Intrinsics, PixelBox, DEPTH_BYTES_PER_PIXEL, FRAME_FLAG_DEPTH_ALIGNED};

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

    /// The valid depths (mm, sorted) of the rows of `bbox` from `from_y_px` down, clipped to
    /// the image, into `out`.
    pub fn box_depths_mm(
        &self,
        bbox: &PixelBox,
        from_y_px: f64,
        min_mm: f64,
        max_mm: f64,
        out: &mut Vec<f64>,
    ) {
        out.clear();
        let (w, h) = (self.plane.width as f64, self.plane.height as f64);
        let clip = |v: f64, hi: f64| if v.is_finite() { v.clamp(0.0, hi) } else { 0.0 };
        let x0 = clip(bbox.x_min_px as f64, w).floor() as u32;
        let x1 = clip(bbox.x_max_px as f64, w).ceil() as u32;
        let y0 = clip(from_y_px.max(bbox.y_min_px as f64), h).floor() as u32;
        let y1 = clip(bbox.y_max_px as f64, h).ceil() as u32;
        let mm_per_unit = self.depth_scale_m * 1000.0;
        for y in y0..y1.min(self.plane.height) {
            for x in x0..x1.min(self.plane.width) {
                let u = self.plane.units(x, y);
                let mm = u as f64 * mm_per_unit;
                if u != 0 && mm >= min_mm && mm <= max_mm {
                    out.push(mm);
                }
            }
        }
        out.sort_unstable_by(f64::total_cmp);
    }

    /// The depth of the surface a junction sits on, looking past what covers it: the median
    /// around the center (as [`Self::median_depth_mm`]) when it lies on the farthest surface
    /// of the box's lower half (the pericarp hangs below the junction, so the background can
    /// only show above the fruit's shoulders), else that surface's median: the center then
    /// reads something in front of the fruit (a leaf) or a gap beside it. A surface needs
    /// `rule.min_share` of the lower half's valid pixels; surfaces are `rule.gap_mm` apart; a
    /// surface more than `rule.max_behind_mm` behind the center reading is background.
    pub fn junction_surface_mm(
        &self,
        center_px: [f64; 2],
        bbox: &PixelBox,
        rule: &SurfaceRule,
        scratch: &mut SurfaceScratch,
    ) -> Option<SurfaceReading> {
        let (range_mm, gap_mm) = (rule.range_mm, rule.gap_mm);
        let center = self.median_depth_mm(
            center_px,
            rule.window_px,
            range_mm[0],
            range_mm[1],
            &mut scratch.values,
        );
        self.box_depths_mm(bbox, center_px[1], range_mm[0], range_mm[1], &mut scratch.values);
        // Too few pixels to see surfaces in: the center alone.
        if scratch.values.len() < 16 {
            return center.map(|depth_mm| SurfaceReading {
                depth_mm,
                share: 0.0,
                behind_occluder: false,
            });
        }
        surfaces(
            &scratch.values,
            0.5 * gap_mm,
            &mut scratch.bins,
            &mut scratch.surfaces,
        );
        let plausible = |s: &&(f64, f64, f64, f64)| {
            s.3 >= rule.min_share && center.is_none_or(|c| s.2 - c <= rule.max_behind_mm)
        };
        let Some(&(near, far, median, share)) = scratch.surfaces.iter().rev().find(plausible) else {
            return center.map(|depth_mm| SurfaceReading {
                depth_mm,
                share: 0.0,
                behind_occluder: false,
            });
        };
        let tol = 0.5 * gap_mm;
        Some(match center {
            Some(c) if c >= near - tol && c <= far + tol => SurfaceReading {
                depth_mm: c,
                share,
                behind_occluder: false,
            },
            c => SurfaceReading {
                depth_mm: median,
                share,
                behind_occluder: c.is_some_and(|c| c < near - tol),
            },
        })
    }
}

/// The parameters of [`DepthInput::junction_surface_mm`] (from the tracking config).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfaceRule {
    pub window_px: u32,
    pub range_mm: [f64; 2],
    pub gap_mm: f64,
    pub min_share: f64,
    pub max_behind_mm: f64,
}

/// Buffers of [`DepthInput::junction_surface_mm`], reused between frames.
#[derive(Debug, Clone, Default)]
pub struct SurfaceScratch {
    values: Vec<f64>,
    bins: Vec<u32>,
    surfaces: Vec<(f64, f64, f64, f64)>,
}

/// The junction depth read from a track's box (`junction_depth = "behind_occluder"`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfaceReading {
    /// The depth of the surface the junction sits on, mm (before
    /// `junction_behind_surface_mm`).
    pub depth_mm: f64,
    /// The share (0..=1) of the valid pixels of the box's lower half on that surface.
    pub share: f64,
    /// A nearer surface covered the box center and was rejected.
    pub behind_occluder: bool,
}

/// Surfaces of a set of depths: runs of histogram bins (`bin_mm` wide) holding at least 1 %
/// of the values, a single emptier bin bridged (so two surfaces need a gap of two bins).
/// Returns `(near_mm, far_mm, median_mm, share)` per surface, nearest first, into `out`.
/// `values` must be sorted ascending.
pub fn surfaces(values: &[f64], bin_mm: f64, bins: &mut Vec<u32>, out: &mut Vec<(f64, f64, f64, f64)>) {
    out.clear();
    let (Some(&lo), Some(&hi)) = (values.first(), values.last()) else {
        return;
    };
    let n = values.len();
    let nb = (((hi - lo) / bin_mm) as usize + 1).min(1 << 16);
    bins.clear();
    bins.resize(nb, 0);
    for v in values {
        bins[(((v - lo) / bin_mm) as usize).min(nb - 1)] += 1;
    }
    let min_count = ((n as f64 * 0.01).ceil() as u32).max(1);
    let occupied = |i: usize| bins[i] >= min_count;
    let mut i = 0;
    while i < nb {
        if !occupied(i) {
            i += 1;
            continue;
        }
        let mut last = i;
        let mut j = i + 1;
        while j < nb && (occupied(j) || j - last <= 1) {
            if occupied(j) {
                last = j;
            }
            j += 1;
        }
        let (near, far) = (lo + i as f64 * bin_mm, lo + (last + 1) as f64 * bin_mm);
        // Values of the run: a contiguous slice of the sorted input.
        let a = values.partition_point(|v| *v < near);
        let b = if last + 1 == nb {
            n
        } else {
            values.partition_point(|v| *v < far)
        };
        if b > a {
            let run = &values[a..b];
            let m = run.len() / 2;
            let median = if run.len() % 2 == 1 {
                run[m]
            } else {
                0.5 * (run[m - 1] + run[m])
            };
            out.push((near, far, median, run.len() as f64 / n as f64));
        }
        i = last + 1;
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
