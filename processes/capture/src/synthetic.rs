//! A moving test pattern with a known depth, for bring-up and IPC tests: a square moves across
//! a gradient; depth is a plane at 800 mm with the square at 500 mm. Every pixel is a pure
//! function of (x, y, sequence), so a consumer can check the frame it received byte for byte.

use crate::{CaptureError, FrameClock, FrameMeta, FrameSource, StreamProfile};
use pepper_config::CameraConfig;
use pepper_shared_types::time::monotonic_ns;
use pepper_shared_types::{DistortionModel, Intrinsics, FRAME_FLAG_DEPTH_ALIGNED, IDENTITY_TRANSFORM};
use std::time::Duration;

/// Depth of the background plane.
pub const BACKGROUND_DEPTH_MM: u16 = 800;
/// Depth of the moving square.
pub const SQUARE_DEPTH_MM: u16 = 500;
/// Side of the moving square.
pub const SQUARE_SIDE_PX: u32 = 64;

pub struct SyntheticSource {
    profile: StreamProfile,
    sequence: u64,
    clock: FrameClock,
}

impl SyntheticSource {
    pub fn new(camera: &CameraConfig) -> Self {
        // D435i color intrinsics of a real unit at 1280x720, scaled to the configured size.
        let sx = camera.width as f64 / 1280.0;
        let sy = camera.height as f64 / 720.0;
        let profile = StreamProfile {
            width: camera.width,
            height: camera.height,
            fps: camera.fps,
            intrinsics: Intrinsics {
                fx_px: 918.6 * sx,
                fy_px: 916.0 * sy,
                cx_px: 631.4 * sx,
                cy_px: 356.7 * sy,
                coeffs: [0.0; 5],
                model: DistortionModel::None as u32,
                _pad: 0,
            },
            depth_scale_m: 0.001,
        };
        Self {
            profile,
            sequence: 0,
            clock: FrameClock::new(
                Duration::from_secs_f64(1.0 / camera.fps as f64),
                camera.max_frames,
            ),
        }
    }

    /// Where the square's top-left corner is in frame `sequence`.
    pub fn square_origin(width: u32, height: u32, sequence: u64) -> (u32, u32) {
        let span_x = width.saturating_sub(SQUARE_SIDE_PX).max(1) as u64;
        let span_y = height.saturating_sub(SQUARE_SIDE_PX).max(1) as u64;
        (((sequence * 8) % span_x) as u32, ((sequence * 3) % span_y) as u32)
    }

    /// The expected color of pixel (x, y) in frame `sequence`.
    pub fn color_at(width: u32, height: u32, sequence: u64, x: u32, y: u32) -> [u8; 3] {
        if Self::in_square(width, height, sequence, x, y) {
            [20, 200, 40]
        } else {
            [(x % 256) as u8, (y % 256) as u8, (sequence % 256) as u8]
        }
    }

    /// The expected depth (mm) of pixel (x, y) in frame `sequence`.
    pub fn depth_at(width: u32, height: u32, sequence: u64, x: u32, y: u32) -> u16 {
        if Self::in_square(width, height, sequence, x, y) {
            SQUARE_DEPTH_MM
        } else {
            BACKGROUND_DEPTH_MM
        }
    }

    fn in_square(width: u32, height: u32, sequence: u64, x: u32, y: u32) -> bool {
        let (ox, oy) = Self::square_origin(width, height, sequence);
        x >= ox && x < ox + SQUARE_SIDE_PX && y >= oy && y < oy + SQUARE_SIDE_PX
    }

    fn render(&self, color: &mut [u8], depth: &mut [u8]) {
        let (w, h, seq) = (self.profile.width, self.profile.height, self.sequence);
        let (ox, oy) = Self::square_origin(w, h, seq);
        for y in 0..h {
            let row = (y * w) as usize;
            let in_rows = y >= oy && y < oy + SQUARE_SIDE_PX;
            let crow = &mut color[row * 3..(row + w as usize) * 3];
            let drow = &mut depth[row * 2..(row + w as usize) * 2];
            for x in 0..w {
                let inside = in_rows && x >= ox && x < ox + SQUARE_SIDE_PX;
                let (c, d) = if inside {
                    ([20, 200, 40], SQUARE_DEPTH_MM)
                } else {
                    (
                        [(x % 256) as u8, (y % 256) as u8, (seq % 256) as u8],
                        BACKGROUND_DEPTH_MM,
                    )
                };
                let i = x as usize;
                crow[i * 3..i * 3 + 3].copy_from_slice(&c);
                drow[i * 2..i * 2 + 2].copy_from_slice(&d.to_le_bytes());
            }
        }
    }
}

impl FrameSource for SyntheticSource {
    fn profile(&self) -> StreamProfile {
        self.profile
    }

    fn next_frame(&mut self, color_rgb8: &mut [u8], depth_z16: &mut [u8]) -> Result<FrameMeta, CaptureError> {
        // Pace like a camera: frames are due on a fixed grid, not "as fast as possible".
        self.clock
            .begin_frame(self.sequence, &self.profile, color_rgb8, depth_z16)?;
        let capture_time_ns = monotonic_ns();
        self.render(color_rgb8, depth_z16);
        let meta = FrameMeta {
            device_time_ns: self.sequence * self.clock.period.as_nanos() as u64,
            capture_time_ns,
            flags: FRAME_FLAG_DEPTH_ALIGNED,
            base_T_camera: IDENTITY_TRANSFORM,
        };
        self.sequence += 1;
        Ok(meta)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rendered_pixels_match_the_pure_functions() {
        let cam = CameraConfig {
            width: 160,
            height: 120,
            fps: 90,
            max_frames: 3,
            ..Default::default()
        };
        let mut s = SyntheticSource::new(&cam);
        let p = s.profile();
        let mut color = vec![0u8; p.color_bytes()];
        let mut depth = vec![0u8; p.depth_bytes()];
        for seq in 0..3u64 {
            s.next_frame(&mut color, &mut depth).expect("frame");
            for (x, y) in [
                (0, 0),
                (159, 119),
                (80, 60),
                (SquareProbe::x(seq), SquareProbe::y(seq)),
            ] {
                let i = (y * 160 + x) as usize;
                assert_eq!(
                    &color[i * 3..i * 3 + 3],
                    &SyntheticSource::color_at(160, 120, seq, x, y)
                );
                let d = u16::from_le_bytes([depth[i * 2], depth[i * 2 + 1]]);
                assert_eq!(d, SyntheticSource::depth_at(160, 120, seq, x, y));
            }
        }
        assert!(matches!(
            s.next_frame(&mut color, &mut depth),
            Err(CaptureError::EndOfStream)
        ));
    }

    struct SquareProbe;
    impl SquareProbe {
        fn x(seq: u64) -> u32 {
            SyntheticSource::square_origin(160, 120, seq).0 + 1
        }
        fn y(seq: u64) -> u32 {
            SyntheticSource::square_origin(160, 120, seq).1 + 1
        }
    }

    #[test]
    fn square_pixel_is_near() {
        let (x, y) = SyntheticSource::square_origin(160, 120, 5);
        assert_eq!(SyntheticSource::depth_at(160, 120, 5, x, y), SQUARE_DEPTH_MM);
        assert_eq!(SyntheticSource::color_at(160, 120, 5, x, y), [20, 200, 40]);
    }

    #[test]
    fn wrong_buffer_size_is_an_error_not_a_panic() {
        let cam = CameraConfig {
            width: 32,
            height: 32,
            ..Default::default()
        };
        let mut s = SyntheticSource::new(&cam);
        let mut color = vec![0u8; 10];
        let mut depth = vec![0u8; 10];
        assert!(matches!(
            s.next_frame(&mut color, &mut depth),
            Err(CaptureError::Device(_))
        ));
    }
}
