//! Letterboxing a frame's RGB8 color plane into the network's NCHW f32 input, in one pass.
//!
//! The geometry and the resampling follow ultralytics' `LetterBox` (resize with OpenCV's
//! `INTER_LINEAR`, then gray 114 borders centred on both sides) so that the network sees the
//! same tensor as under ultralytics' own predictor: that is what makes the parity test hold.
//! The resize is OpenCV's fixed-point bilinear for 8-bit images (11-bit coefficients, rounding
//! shift of 22 bits), computed straight into the three f32 planes without an intermediate image.

/// The padding gray of ultralytics' letterbox.
pub const PAD_VALUE: u8 = 114;

/// OpenCV's `INTER_RESIZE_COEF_BITS`.
const COEF_BITS: u32 = 11;
const COEF_SCALE: f32 = (1 << COEF_BITS) as f32;
const ROUND_SHIFT: u32 = 2 * COEF_BITS;

/// One resampling tap pair along an axis: source indices and fixed-point weights.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Tap {
    i0: u32,
    i1: u32,
    w0: i32,
    w1: i32,
}

/// Where a frame lands in the network input, and how boxes map back.
#[derive(Debug, Clone, PartialEq)]
pub struct Letterbox {
    pub src_width_px: u32,
    pub src_height_px: u32,
    pub input_width_px: u32,
    pub input_height_px: u32,
    /// Size of the resized image inside the padding.
    pub resized_width_px: u32,
    pub resized_height_px: u32,
    pub pad_left_px: u32,
    pub pad_top_px: u32,
    /// Back mapping as ultralytics' `scale_boxes` computes it (per-axis gain, rounded pad).
    gain_x: f32,
    gain_y: f32,
    back_pad_x_px: f32,
    back_pad_y_px: f32,
    x_taps: Vec<Tap>,
    y_taps: Vec<Tap>,
    /// `v / 255` for every byte value, as the predictor's float division gives it.
    to_unit: [f32; 256],
}

/// Python's `round()` (ties to even), which ultralytics uses for sizes and pads.
fn py_round(v: f64) -> f64 {
    v.round_ties_even()
}

impl Letterbox {
    /// Geometry for a `src` image into an `input` tensor; `None` when a side is zero.
    pub fn new(
        src_width_px: u32,
        src_height_px: u32,
        input_width_px: u32,
        input_height_px: u32,
    ) -> Option<Self> {
        if src_width_px == 0 || src_height_px == 0 || input_width_px == 0 || input_height_px == 0 {
            return None;
        }
        let (sw, sh) = (src_width_px as f64, src_height_px as f64);
        let (iw, ih) = (input_width_px as f64, input_height_px as f64);
        let r = (ih / sh).min(iw / sw);
        let resized_width_px = (py_round(sw * r).max(1.0) as u32).min(input_width_px);
        let resized_height_px = (py_round(sh * r).max(1.0) as u32).min(input_height_px);
        let dw = (input_width_px - resized_width_px) as f64 / 2.0;
        let dh = (input_height_px - resized_height_px) as f64 / 2.0;
        let pad_left_px = py_round(dw - 0.1) as u32;
        let pad_top_px = py_round(dh - 0.1) as u32;
        let mut to_unit = [0f32; 256];
        for (v, slot) in to_unit.iter_mut().enumerate() {
            *slot = v as f32 / 255.0;
        }
        Some(Self {
            src_width_px,
            src_height_px,
            input_width_px,
            input_height_px,
            resized_width_px,
            resized_height_px,
            pad_left_px,
            pad_top_px,
            gain_x: (resized_width_px as f64 / sw) as f32,
            gain_y: (resized_height_px as f64 / sh) as f32,
            back_pad_x_px: py_round((iw - resized_width_px as f64) / 2.0 - 0.1) as f32,
            back_pad_y_px: py_round((ih - resized_height_px as f64) / 2.0 - 0.1) as f32,
            x_taps: taps(src_width_px, resized_width_px),
            y_taps: taps(src_height_px, resized_height_px),
            to_unit,
        })
    }

    /// Number of f32 values of the input tensor (1 x 3 x H x W).
    pub fn input_len(&self) -> usize {
        3 * self.input_width_px as usize * self.input_height_px as usize
    }

    /// Bytes the RGB8 source must have.
    pub fn src_len(&self) -> usize {
        3 * self.src_width_px as usize * self.src_height_px as usize
    }

    /// Writes the letterboxed image as RGB planes scaled to 0..1 into `out` (NCHW, batch 1).
    /// Returns false, writing nothing, when a buffer has the wrong size.
    pub fn fill_nchw(&self, rgb8: &[u8], out: &mut [f32]) -> bool {
        if rgb8.len() != self.src_len() || out.len() != self.input_len() {
            return false;
        }
        let iw = self.input_width_px as usize;
        let plane = iw * self.input_height_px as usize;
        let (r_plane, rest) = out.split_at_mut(plane);
        let (g_plane, b_plane) = rest.split_at_mut(plane);
        let pad = self.to_unit[PAD_VALUE as usize];
        let top = self.pad_top_px as usize;
        let left = self.pad_left_px as usize;
        let rw = self.resized_width_px as usize;
        let rh = self.resized_height_px as usize;
        let src_stride = 3 * self.src_width_px as usize;
        let round = 1i32 << (ROUND_SHIFT - 1);
        for y in 0..self.input_height_px as usize {
            let row = y * iw..(y + 1) * iw;
            let (r_row, g_row, b_row) = (
                &mut r_plane[row.clone()],
                &mut g_plane[row.clone()],
                &mut b_plane[row],
            );
            if y < top || y >= top + rh {
                r_row.fill(pad);
                g_row.fill(pad);
                b_row.fill(pad);
                continue;
            }
            for row in [&mut *r_row, &mut *g_row, &mut *b_row] {
                row[..left].fill(pad);
                row[left + rw..].fill(pad);
            }
            let ty = self.y_taps[y - top];
            let s0 = &rgb8[ty.i0 as usize * src_stride..][..src_stride];
            let s1 = &rgb8[ty.i1 as usize * src_stride..][..src_stride];
            for (x, tx) in self.x_taps.iter().enumerate() {
                let (a, b) = (3 * tx.i0 as usize, 3 * tx.i1 as usize);
                let mut px = [0u8; 3];
                for (c, v) in px.iter_mut().enumerate() {
                    // Horizontal pass on both rows, then vertical, as OpenCV's resizeGeneric does.
                    let h0 = s0[a + c] as i32 * tx.w0 + s0[b + c] as i32 * tx.w1;
                    let h1 = s1[a + c] as i32 * tx.w0 + s1[b + c] as i32 * tx.w1;
                    let acc = h0 * ty.w0 + h1 * ty.w1 + round;
                    *v = (acc >> ROUND_SHIFT).clamp(0, 255) as u8;
                }
                r_row[left + x] = self.to_unit[px[0] as usize];
                g_row[left + x] = self.to_unit[px[1] as usize];
                b_row[left + x] = self.to_unit[px[2] as usize];
            }
        }
        true
    }

    /// Maps an x coordinate of the network input back to frame pixels, clipped to the frame.
    pub fn x_to_frame(&self, x_input_px: f32) -> f32 {
        ((x_input_px - self.back_pad_x_px) / self.gain_x).clamp(0.0, self.src_width_px as f32)
    }

    /// Maps a y coordinate of the network input back to frame pixels, clipped to the frame.
    pub fn y_to_frame(&self, y_input_px: f32) -> f32 {
        ((y_input_px - self.back_pad_y_px) / self.gain_y).clamp(0.0, self.src_height_px as f32)
    }
}

/// OpenCV's INTER_LINEAR taps from `src` samples to `dst` samples (pixel centres aligned,
/// edge samples clamped, weights rounded to 11 bits each).
fn taps(src: u32, dst: u32) -> Vec<Tap> {
    let scale = src as f64 / dst as f64;
    (0..dst)
        .map(|d| {
            let f = ((d as f64 + 0.5) * scale - 0.5) as f32;
            let mut s = f.floor() as i64;
            let mut frac = f - s as f32;
            if s < 0 {
                s = 0;
                frac = 0.0;
            }
            if s >= src as i64 - 1 {
                s = src as i64 - 1;
                frac = 0.0;
            }
            let i0 = s as u32;
            let i1 = (i0 + 1).min(src - 1);
            // saturate_cast<short>(float) rounds half to even (cvRound).
            let w0 = ((1.0 - frac) * COEF_SCALE).round_ties_even() as i32;
            let w1 = (frac * COEF_SCALE).round_ties_even() as i32;
            Tap { i0, i1, w0, w1 }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hd_frame_into_640x384_halves_and_pads_twelve_rows() {
        let lb = Letterbox::new(1280, 720, 640, 384).expect("geometry");
        assert_eq!((lb.resized_width_px, lb.resized_height_px), (640, 360));
        assert_eq!((lb.pad_left_px, lb.pad_top_px), (0, 12));
        assert_eq!(lb.x_to_frame(100.0), 200.0);
        assert_eq!(lb.y_to_frame(12.0), 0.0);
        assert_eq!(lb.y_to_frame(372.0), 720.0);
        assert_eq!(lb.y_to_frame(500.0), 720.0, "clipped to the frame");
    }

    #[test]
    fn square_input_matches_ultralytics_geometry() {
        // 1280x720 into 640x640: 640x360 image, 140 rows of gray above and below.
        let lb = Letterbox::new(1280, 720, 640, 640).expect("geometry");
        assert_eq!(
            (lb.resized_width_px, lb.resized_height_px, lb.pad_top_px),
            (640, 360, 140)
        );
        // Odd padding: 639x480 into 640x640 -> r = 640/639, 640x481, dh = 79.5: top 79.
        let lb = Letterbox::new(639, 480, 640, 640).expect("geometry");
        assert_eq!((lb.resized_width_px, lb.resized_height_px), (640, 481));
        assert_eq!((lb.pad_left_px, lb.pad_top_px), (0, 79));
        assert!(Letterbox::new(0, 480, 640, 640).is_none());
    }

    #[test]
    fn two_to_one_is_the_rounded_mean_of_each_2x2_block() {
        let (w, h) = (8u32, 4u32);
        let rgb: Vec<u8> = (0..w * h * 3).map(|i| (i * 37 % 251) as u8).collect();
        let lb = Letterbox::new(w, h, 4, 4).expect("geometry");
        assert_eq!(
            (lb.resized_width_px, lb.resized_height_px, lb.pad_top_px),
            (4, 2, 1)
        );
        let mut out = vec![-1.0f32; lb.input_len()];
        assert!(lb.fill_nchw(&rgb, &mut out));
        let px = |x: u32, y: u32, c: u32| rgb[((y * w + x) * 3 + c) as usize] as u32;
        for c in 0..3u32 {
            for y in 0..4u32 {
                for x in 0..4u32 {
                    let got = out[(c * 16 + y * 4 + x) as usize];
                    let want = if y == 0 || y == 3 {
                        PAD_VALUE as u32
                    } else {
                        let (sx, sy) = (2 * x, 2 * (y - 1));
                        (px(sx, sy, c) + px(sx + 1, sy, c) + px(sx, sy + 1, c) + px(sx + 1, sy + 1, c) + 2)
                            / 4
                    };
                    assert_eq!(got, want as f32 / 255.0, "c{c} x{x} y{y}");
                }
            }
        }
    }

    #[test]
    fn identity_scale_copies_pixels_and_splits_planes() {
        let rgb = [10u8, 20, 30, 40, 50, 60];
        let lb = Letterbox::new(2, 1, 2, 2).expect("geometry");
        // r = min(2/1, 2/2) = 1: no resize, one row of padding below (dh = 0.5: top 0).
        assert_eq!(
            (lb.resized_width_px, lb.resized_height_px, lb.pad_top_px),
            (2, 1, 0)
        );
        let mut out = vec![0.0f32; lb.input_len()];
        assert!(lb.fill_nchw(&rgb, &mut out));
        let p = PAD_VALUE as f32 / 255.0;
        let u = |v: u8| v as f32 / 255.0;
        assert_eq!(
            out,
            vec![u(10), u(40), p, p, u(20), u(50), p, p, u(30), u(60), p, p]
        );
    }

    #[test]
    fn wrong_buffer_sizes_are_refused() {
        let lb = Letterbox::new(4, 4, 4, 4).expect("geometry");
        let mut out = vec![0.0; lb.input_len()];
        assert!(!lb.fill_nchw(&[0u8; 47], &mut out));
        assert!(!lb.fill_nchw(&[0u8; 48], &mut out[1..]));
        assert!(lb.fill_nchw(&[0u8; 48], &mut out));
    }

    #[test]
    fn upscaling_stays_within_source_range() {
        // A 3x2 image into 16x16 exercises the clamped edge taps.
        let rgb: Vec<u8> = vec![
            0, 0, 0, 255, 255, 255, 0, 0, 0, 255, 255, 255, 0, 0, 0, 255, 255, 255,
        ];
        let lb = Letterbox::new(3, 2, 16, 16).expect("geometry");
        let mut out = vec![0.0; lb.input_len()];
        assert!(lb.fill_nchw(&rgb, &mut out));
        assert!(out.iter().all(|v| (0.0..=1.0).contains(v)));
    }
}
