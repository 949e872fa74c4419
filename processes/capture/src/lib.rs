//! Capture stage: camera backends that write RGB-D frames straight into a loaned
//! shared-memory sample.
//!
//! Every backend implements [`FrameSource`]. The capture loop (in `main.rs`) loans a sample,
//! hands its color and depth planes to the source, fills the header from the returned
//! [`FrameMeta`] and publishes: no intermediate frame buffer on the hot path, and the same
//! path for the synthetic pattern, the simulated world and the real camera.

#[cfg(feature = "realsense")]
pub mod realsense;
pub mod recovery;
pub mod sim;
pub mod synthetic;

use pepper_config::{CameraBackend, Config};
use pepper_shared_types::{FrameHeader, Intrinsics, Transform4, FORMAT_VERSION};
use std::time::{Duration, Instant};

/// The clock of the generated sources (synthetic pattern, simulated world): frames are due on a
/// fixed grid of `period`, as a camera's own clock delivers them, and a source that falls
/// behind drops to its own rate instead of bursting to catch up. The stream ends after
/// `max_frames` (0: never).
#[derive(Debug, Clone)]
pub(crate) struct FrameClock {
    pub(crate) period: Duration,
    max_frames: u64,
    next_due: Option<Instant>,
}

impl FrameClock {
    pub(crate) fn new(period: Duration, max_frames: u64) -> Self {
        Self {
            period,
            max_frames,
            next_due: None,
        }
    }

    /// Before frame `sequence` is made: refuses it past the end of the stream or into buffers
    /// that do not fit `profile`, else waits until it is due.
    pub(crate) fn begin_frame(
        &mut self,
        sequence: u64,
        profile: &StreamProfile,
        color_rgb8: &[u8],
        depth_z16: &[u8],
    ) -> Result<(), CaptureError> {
        if self.max_frames != 0 && sequence >= self.max_frames {
            return Err(CaptureError::EndOfStream);
        }
        if color_rgb8.len() != profile.color_bytes() || depth_z16.len() != profile.depth_bytes() {
            return Err(CaptureError::Device(
                "frame buffer does not match the stream profile".into(),
            ));
        }
        let now = Instant::now();
        let due = *self.next_due.get_or_insert(now);
        if due > now {
            std::thread::sleep(due - now);
        }
        self.next_due = Some(due.max(Instant::now() - self.period) + self.period);
        Ok(())
    }
}

/// What a source reports about the frame it just wrote.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameMeta {
    /// The device's own timestamp (RealSense device clock, simulator world clock).
    pub device_time_ns: u64,
    /// When the frame was captured, CLOCK_MONOTONIC.
    pub capture_time_ns: u64,
    /// `FRAME_FLAG_*` bits (depth aligned, arm in motion, pose valid).
    pub flags: u32,
    /// Camera pose in the base frame at capture time, when known.
    pub base_T_camera: Transform4,
}

/// Fixed properties of a stream, known before the first frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StreamProfile {
    pub width: u32,
    pub height: u32,
    pub fps: u32,
    pub intrinsics: Intrinsics,
    /// Metres per depth unit.
    pub depth_scale_m: f64,
}

impl StreamProfile {
    pub fn color_bytes(&self) -> usize {
        self.width as usize * self.height as usize * pepper_shared_types::COLOR_BYTES_PER_PIXEL
    }
    pub fn depth_bytes(&self) -> usize {
        self.width as usize * self.height as usize * pepper_shared_types::DEPTH_BYTES_PER_PIXEL
    }
    pub fn payload_bytes(&self) -> usize {
        self.color_bytes() + self.depth_bytes()
    }

    /// The header of a frame of this profile (depth aligned to color).
    pub fn header(&self, sequence: u64, meta: &FrameMeta) -> FrameHeader {
        FrameHeader {
            format_version: FORMAT_VERSION,
            flags: meta.flags,
            sequence,
            capture_time_ns: meta.capture_time_ns,
            device_time_ns: meta.device_time_ns,
            publish_time_ns: 0,
            color_width: self.width,
            color_height: self.height,
            depth_width: self.width,
            depth_height: self.height,
            color_intrinsics: self.intrinsics,
            depth_scale_m: self.depth_scale_m,
            base_T_camera: meta.base_T_camera,
        }
    }
}

/// Why a source could not deliver a frame.
#[derive(Debug, thiserror::Error)]
pub enum CaptureError {
    /// The source has no more frames (end of a recording, `max_frames` reached).
    #[error("end of stream")]
    EndOfStream,
    /// A frame did not arrive in time; the loop may retry or reset the device.
    #[error("frame timeout: {0}")]
    Timeout(String),
    /// The device or recording cannot be used.
    #[error("{0}")]
    Device(String),
    /// The configuration asks for something this build or backend cannot do.
    #[error("unsupported: {0}")]
    Unsupported(String),
}

/// A camera backend.
pub trait FrameSource {
    fn profile(&self) -> StreamProfile;

    /// Waits until the next frame is due or available and writes it in place: `color_rgb8`
    /// is `width * height * 3` bytes, `depth_z16` is `width * height * 2` bytes (little-endian
    /// depth units, 0 = no depth).
    fn next_frame(&mut self, color_rgb8: &mut [u8], depth_z16: &mut [u8]) -> Result<FrameMeta, CaptureError>;

    /// Hardware resets the source did to recover a stuck device (reported in the stage's
    /// statistics).
    fn device_resets(&self) -> u64 {
        0
    }
}

/// Opens the backend the configuration names.
pub fn open_source(config: &Config) -> Result<Box<dyn FrameSource>, CaptureError> {
    match config.camera.backend {
        CameraBackend::Synthetic => Ok(Box::new(synthetic::SyntheticSource::new(&config.camera))),
        CameraBackend::Sim => Ok(Box::new(sim::SimSource::new(config, false)?)),
        #[cfg(feature = "realsense")]
        CameraBackend::Realsense | CameraBackend::Bag => {
            Ok(Box::new(realsense::RealsenseSource::open(&config.camera)?))
        }
        #[cfg(not(feature = "realsense"))]
        CameraBackend::Realsense | CameraBackend::Bag => Err(CaptureError::Unsupported(format!(
            "camera.backend = {:?} needs the `realsense` cargo feature (scripts/setup-realsense.sh, then \
             cargo build --features pepper-capture/realsense), which this build does not have",
            config.camera.backend
        ))),
    }
}
