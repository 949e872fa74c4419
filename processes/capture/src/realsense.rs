//! The real camera (backend `realsense`) and recordings of it (backend `bag`), through
//! realsense-rust and librealsense 2.56.
//!
//! Both open a librealsense pipeline with color RGB8 and depth Z16, align depth to color, and
//! copy each pair once, from librealsense's buffers straight into the loaned shared-memory
//! sample (librealsense owns its frame memory, so one copy is the least the API allows).
//! Intrinsics and distortion come from the device (or the recording), never from the config.

use crate::recovery::{copy_packed_rows, Recovery, RecoveryAction, RecoveryPolicy};
use crate::{CaptureError, FrameMeta, FrameSource, StreamProfile};
use pepper_config::{CameraBackend, CameraConfig};
use pepper_shared_types::time::monotonic_ns;
use pepper_shared_types::{
    DistortionModel, Intrinsics, FRAME_FLAG_DEPTH_ALIGNED, IDENTITY_TRANSFORM, MAX_IMAGE_SIDE_PX,
};
use realsense_rust::config::Config as RsConfig;
use realsense_rust::context::Context;
use realsense_rust::frame::{ColorFrame, DepthFrame, FrameEx};
use realsense_rust::kind::{Rs2CameraInfo, Rs2DistortionModel, Rs2Format, Rs2StreamKind};
use realsense_rust::pipeline::{ActivePipeline, FrameWaitError, InactivePipeline};
use realsense_rust::processing_blocks::align::Align;
use std::collections::HashSet;
use std::path::PathBuf;
use std::time::Duration;

/// librealsense's own default; the field failure mode "Frame didn't arrive within 5000".
const FRAME_TIMEOUT: Duration = Duration::from_millis(5000);
/// A recording that delivers nothing for this long has ended (playback has no end event in
/// realsense-rust 1.3).
const BAG_END_TIMEOUT: Duration = Duration::from_millis(1500);

#[derive(Debug, Clone)]
enum Origin {
    Live { serial: Option<String> },
    Bag { path: PathBuf },
}

pub struct RealsenseSource {
    origin: Origin,
    want: CameraConfig,
    context: Context,
    pipeline: Option<ActivePipeline>,
    align: Align,
    profile: StreamProfile,
    serial: Option<String>,
    recovery: Recovery,
    frames: u64,
}

fn device_err(what: &str, e: impl std::fmt::Display) -> CaptureError {
    CaptureError::Device(format!("{what}: {e}"))
}

/// The wire form of librealsense intrinsics; models the pipeline cannot describe are refused.
pub fn intrinsics_from_rs(
    fx: f32,
    fy: f32,
    ppx: f32,
    ppy: f32,
    model: Rs2DistortionModel,
    coeffs: [f32; 5],
) -> Result<Intrinsics, CaptureError> {
    let model = match model {
        Rs2DistortionModel::None => DistortionModel::None,
        Rs2DistortionModel::BrownConrady => DistortionModel::BrownConrady,
        Rs2DistortionModel::BrownConradyInverse => DistortionModel::InverseBrownConrady,
        other => {
            return Err(CaptureError::Unsupported(format!(
                "color stream distortion model {other:?}: the pipeline handles none, Brown-Conrady and \
                 inverse Brown-Conrady"
            )))
        }
    };
    Ok(Intrinsics {
        fx_px: fx as f64,
        fy_px: fy as f64,
        cx_px: ppx as f64,
        cy_px: ppy as f64,
        coeffs: coeffs.map(|c| c as f64),
        model: model as u32,
        _pad: 0,
    })
}

impl RealsenseSource {
    pub fn open(config: &CameraConfig) -> Result<Self, CaptureError> {
        let origin = match config.backend {
            CameraBackend::Realsense => Origin::Live {
                serial: config.serial.clone(),
            },
            CameraBackend::Bag => {
                let path = config.bag_path.clone().ok_or_else(|| {
                    CaptureError::Unsupported("camera.backend = \"bag\" needs camera.bag_path".into())
                })?;
                if config.bag_as_fast_as_possible {
                    // realsense-rust 1.3 does not expose the playback device (set_real_time).
                    return Err(CaptureError::Unsupported(
                        "camera.bag_as_fast_as_possible: realsense-rust 1.3 has no playback control; \
                         bags play in real time"
                            .into(),
                    ));
                }
                if !path.is_file() {
                    return Err(CaptureError::Device(format!(
                        "camera.bag_path {}: no such recording",
                        path.display()
                    )));
                }
                Origin::Bag { path }
            }
            other => {
                return Err(CaptureError::Unsupported(format!(
                    "backend {other:?} is not a RealSense backend"
                )))
            }
        };
        let context = Context::new().map_err(|e| device_err("librealsense context", e))?;
        let align = Align::new(Rs2StreamKind::Color, 1).map_err(|e| device_err("align block", e))?;
        let mut source = Self {
            origin,
            want: config.clone(),
            context,
            pipeline: None,
            align,
            profile: StreamProfile {
                width: 0,
                height: 0,
                fps: 0,
                // Replaced by the device's own in `start`, before the first frame.
                intrinsics: pepper_shared_types::bytemuck_zeroed(),
                depth_scale_m: 0.001,
            },
            serial: None,
            recovery: Recovery::new(RecoveryPolicy::default()),
            frames: 0,
        };
        source.start()?;
        Ok(source)
    }

    fn rs_config(&self) -> Result<RsConfig, CaptureError> {
        let mut cfg = RsConfig::new();
        match &self.origin {
            Origin::Live { serial } => {
                if let Some(s) = serial {
                    let c = std::ffi::CString::new(s.as_str())
                        .map_err(|_| CaptureError::Unsupported("camera.serial contains a NUL byte".into()))?;
                    cfg.enable_device_from_serial(&c)
                        .map_err(|e| device_err("camera.serial", e))?;
                }
                let (w, h, fps) = (
                    self.want.width as usize,
                    self.want.height as usize,
                    self.want.fps as usize,
                );
                cfg.enable_stream(Rs2StreamKind::Color, None, w, h, Rs2Format::Rgb8, fps)
                    .map_err(|e| device_err("enabling color", e))?;
                cfg.enable_stream(Rs2StreamKind::Depth, None, w, h, Rs2Format::Z16, fps)
                    .map_err(|e| device_err("enabling depth", e))?;
            }
            Origin::Bag { path } => {
                cfg.enable_device_from_file(path, false).map_err(|e| {
                    CaptureError::Device(format!("opening recording {}: {e}", path.display()))
                })?;
            }
        }
        Ok(cfg)
    }

    fn start(&mut self) -> Result<(), CaptureError> {
        let cfg = self.rs_config()?;
        let inactive = InactivePipeline::try_from(&self.context).map_err(|e| device_err("pipeline", e))?;
        if let Origin::Live { serial } = &self.origin {
            let present = self.context.query_devices(HashSet::new());
            if present.is_empty() {
                return Err(CaptureError::Device(
                    "no RealSense camera is attached (librealsense sees 0 devices)".into(),
                ));
            }
            if !inactive.can_resolve(&cfg) {
                return Err(CaptureError::Device(format!(
                    "the attached camera{} cannot stream color RGB8 + depth Z16 at {}x{} @ {} FPS",
                    serial.as_deref().map(|s| format!(" {s}")).unwrap_or_default(),
                    self.want.width,
                    self.want.height,
                    self.want.fps
                )));
            }
        }
        let pipeline = inactive.start(Some(cfg)).map_err(|e| match &self.origin {
            Origin::Bag { path } => CaptureError::Device(format!(
                "recording {} cannot be played (corrupt or not a RealSense bag?): {e}",
                path.display()
            )),
            Origin::Live { .. } => device_err("starting the camera", e),
        })?;
        let profile = pipeline.profile();
        self.serial = profile
            .device()
            .info(Rs2CameraInfo::SerialNumber)
            .map(|s| s.to_string_lossy().into_owned());
        let color = profile
            .streams()
            .iter()
            .find(|s| s.kind() == Rs2StreamKind::Color)
            .ok_or_else(|| CaptureError::Device("the device or recording has no color stream".into()))?;
        if !profile.streams().iter().any(|s| s.kind() == Rs2StreamKind::Depth) {
            return Err(CaptureError::Device(
                "the device or recording has no depth stream".into(),
            ));
        }
        if color.format() != Rs2Format::Rgb8 {
            return Err(CaptureError::Unsupported(format!(
                "color stream format {:?}; the pipeline takes RGB8",
                color.format()
            )));
        }
        let k = color
            .intrinsics()
            .map_err(|e| device_err("color intrinsics", e))?;
        let d = k.distortion();
        let intrinsics = intrinsics_from_rs(k.fx(), k.fy(), k.ppx(), k.ppy(), d.model, d.coeffs)?;
        // A damaged recording (or a confused device) can declare any size and intrinsics:
        // refuse here what every consumer of the frames would reject anyway.
        let (width, height) = (k.width(), k.height());
        if width == 0
            || height == 0
            || width > MAX_IMAGE_SIDE_PX as usize
            || height > MAX_IMAGE_SIDE_PX as usize
        {
            return Err(CaptureError::Device(format!(
                "the color stream declares {width}x{height} pixels (supported: 1 to {MAX_IMAGE_SIDE_PX} per side)"
            )));
        }
        intrinsics.validate(width as u32, height as u32).map_err(|why| {
            CaptureError::Device(format!(
                "the color stream declares unusable intrinsics ({why:?}): {intrinsics:?}"
            ))
        })?;
        self.profile = StreamProfile {
            width: width as u32,
            height: height as u32,
            fps: color.framerate().max(1) as u32,
            intrinsics,
            depth_scale_m: self.profile.depth_scale_m,
        };
        log::info!(
            "RealSense {} {}: color {}x{} @ {} FPS, fx {:.1} fy {:.1} cx {:.1} cy {:.1}",
            match &self.origin {
                Origin::Live { .. } => "camera".to_string(),
                Origin::Bag { path } => format!("recording {}", path.display()),
            },
            self.serial.as_deref().unwrap_or("?"),
            self.profile.width,
            self.profile.height,
            self.profile.fps,
            intrinsics.fx_px,
            intrinsics.fy_px,
            intrinsics.cx_px,
            intrinsics.cy_px
        );
        self.pipeline = Some(pipeline);
        Ok(())
    }

    /// Stops the pipeline, hardware-resets the camera, waits and opens it again.
    fn reset_and_reopen(&mut self, pause: Duration) -> Result<(), CaptureError> {
        log::warn!(
            "resetting the camera (reset {} of this run), re-opening in {} ms",
            self.recovery.resets_total,
            pause.as_millis()
        );
        if let Some(p) = self.pipeline.take() {
            drop(p.stop());
        }
        let wanted = self.serial.clone();
        for dev in self.context.query_devices(HashSet::new()) {
            let serial = dev
                .info(Rs2CameraInfo::SerialNumber)
                .map(|s| s.to_string_lossy().into_owned());
            if wanted.is_none() || serial == wanted {
                dev.hardware_reset();
                break;
            }
        }
        std::thread::sleep(pause);
        self.start()
    }
}

impl FrameSource for RealsenseSource {
    fn profile(&self) -> StreamProfile {
        self.profile
    }

    fn device_resets(&self) -> u64 {
        self.recovery.resets_total
    }

    fn next_frame(&mut self, color_rgb8: &mut [u8], depth_z16: &mut [u8]) -> Result<FrameMeta, CaptureError> {
        if self.want.max_frames > 0 && self.frames >= self.want.max_frames {
            return Err(CaptureError::EndOfStream);
        }
        let is_bag = matches!(self.origin, Origin::Bag { .. });
        let Some(pipeline) = self.pipeline.as_mut() else {
            return Err(CaptureError::Device("the camera pipeline is not running".into()));
        };
        let timeout = if is_bag { BAG_END_TIMEOUT } else { FRAME_TIMEOUT };
        let frames = match pipeline.wait(Some(timeout)) {
            Ok(f) => f,
            Err(FrameWaitError::DidTimeoutBeforeFrameArrival) if is_bag => {
                return if self.frames > 0 {
                    Err(CaptureError::EndOfStream)
                } else {
                    Err(CaptureError::Device("the recording delivered no frames".into()))
                };
            }
            Err(e) => {
                let action = match e {
                    FrameWaitError::DidTimeoutBeforeFrameArrival => self.recovery.on_timeout(),
                    _ => self.recovery.on_device_lost(),
                };
                return match action {
                    RecoveryAction::Retry => Err(CaptureError::Timeout(format!(
                        "frame didn't arrive within {} ms",
                        timeout.as_millis()
                    ))),
                    RecoveryAction::ResetAndReopen { pause } => {
                        self.reset_and_reopen(pause)?;
                        Err(CaptureError::Timeout(format!(
                            "{e}; the camera was reset and re-opened"
                        )))
                    }
                    RecoveryAction::GiveUp => Err(CaptureError::Device(format!(
                        "{e}; giving up after {} resets",
                        self.recovery.resets_total
                    ))),
                };
            }
        };
        let arrived_ns = monotonic_ns();
        self.align
            .queue(frames)
            .map_err(|e| device_err("queueing frames for alignment", e))?;
        let aligned = self
            .align
            .wait(Duration::from_millis(1000))
            .map_err(|e| device_err("aligning depth to color", e))?;
        let color = aligned
            .frames_of_type::<ColorFrame>()
            .into_iter()
            .next()
            .ok_or_else(|| CaptureError::Timeout("a frameset without color".into()))?;
        let depth = aligned
            .frames_of_type::<DepthFrame>()
            .into_iter()
            .next()
            .ok_or_else(|| CaptureError::Timeout("a frameset without depth".into()))?;
        let (w, h) = (self.profile.width as usize, self.profile.height as usize);
        if color.width() != w || color.height() != h || depth.width() != w || depth.height() != h {
            return Err(CaptureError::Device(format!(
                "frame sizes changed mid-stream: color {}x{}, depth {}x{}, expected {w}x{h}",
                color.width(),
                color.height(),
                depth.width(),
                depth.height()
            )));
        }
        if let Ok(units) = depth.depth_units() {
            if units.is_finite() && units > 0.0 {
                self.profile.depth_scale_m = units as f64;
            }
        }
        // SAFETY: librealsense guarantees `get_data_size` readable bytes behind `get_data` for
        // as long as the frame is alive; both frames outlive these slices.
        let color_src = unsafe {
            std::slice::from_raw_parts(
                color.get_data() as *const std::os::raw::c_void as *const u8,
                color.get_data_size(),
            )
        };
        let depth_src = unsafe {
            std::slice::from_raw_parts(
                depth.get_data() as *const std::os::raw::c_void as *const u8,
                depth.get_data_size(),
            )
        };
        if !copy_packed_rows(color_src, color.stride(), color_rgb8, w * 3, h)
            || !copy_packed_rows(depth_src, depth.stride(), depth_z16, w * 2, h)
        {
            return Err(CaptureError::Device(
                "a frame's buffer is smaller than its size says".into(),
            ));
        }
        self.recovery.on_frame();
        self.frames += 1;
        let device_time_ns = (color.timestamp().max(0.0) * 1e6) as u64;
        Ok(FrameMeta {
            device_time_ns,
            capture_time_ns: arrived_ns,
            flags: FRAME_FLAG_DEPTH_ALIGNED,
            base_T_camera: IDENTITY_TRANSFORM,
        })
    }
}

/// Records the live camera (color RGB8 + depth Z16 as configured) into a `.bag` for `seconds`,
/// with librealsense's own recorder, so the file replays through the `bag` backend.
/// Returns the number of framesets seen while recording.
pub fn record_bag(
    config: &CameraConfig,
    out: &std::path::Path,
    seconds: f64,
    progress: &mut dyn FnMut(u64, f64),
) -> Result<u64, CaptureError> {
    if !(seconds.is_finite() && seconds > 0.0) {
        return Err(CaptureError::Unsupported(
            "--seconds must be a positive number".into(),
        ));
    }
    let live = CameraConfig {
        backend: CameraBackend::Realsense,
        ..config.clone()
    };
    let mut source = RealsenseSource::open(&live)?;
    // Restart the pipeline with recording on: the first start proved the camera can stream the
    // profile and gave a clear error otherwise.
    if let Some(p) = source.pipeline.take() {
        drop(p.stop());
    }
    let mut cfg = source.rs_config()?;
    cfg.enable_record_to_file(out)
        .map_err(|e| CaptureError::Device(format!("recording to {}: {e}", out.display())))?;
    let inactive = InactivePipeline::try_from(&source.context).map_err(|e| device_err("pipeline", e))?;
    let mut pipeline = inactive
        .start(Some(cfg))
        .map_err(|e| device_err("starting the camera for recording", e))?;
    let started = std::time::Instant::now();
    let mut framesets = 0u64;
    while started.elapsed().as_secs_f64() < seconds {
        match pipeline.wait(Some(FRAME_TIMEOUT)) {
            Ok(_) => framesets += 1,
            Err(e) => return Err(device_err("while recording", e)),
        }
        if framesets.is_multiple_of(30) {
            progress(framesets, started.elapsed().as_secs_f64());
        }
    }
    // Stopping the pipeline closes the recorder, which writes the bag's index.
    drop(pipeline.stop());
    Ok(framesets)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn device_intrinsics_keep_their_model_and_unknown_models_are_refused() {
        let coeffs = [0.1, -0.2, 0.001, 0.002, 0.05];
        let k = intrinsics_from_rs(
            918.6,
            916.0,
            631.4,
            356.7,
            Rs2DistortionModel::BrownConradyInverse,
            coeffs,
        )
        .unwrap();
        assert_eq!(k.distortion_model(), Some(DistortionModel::InverseBrownConrady));
        assert!((k.fx_px - 918.6).abs() < 1e-4 && (k.cy_px - 356.7).abs() < 1e-4);
        assert!((k.coeffs[4] - 0.05).abs() < 1e-7);
        assert!(k.validate(1280, 720).is_ok());
        let e =
            intrinsics_from_rs(1.0, 1.0, 0.0, 0.0, Rs2DistortionModel::KannalaBrandt, coeffs).unwrap_err();
        assert!(e.to_string().contains("KannalaBrandt"), "{e}");
    }
}
