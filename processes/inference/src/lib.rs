//! Inference stage: the YOLOv8 stem detector (paper 2.3.1) on ONNX Runtime.
//!
//! A frame's color plane is letterboxed straight into the network input ([`letterbox`]), the
//! network runs on ONNX Runtime through ort ([`detector`], library search in [`runtime`]), and
//! the raw `[1, 4 + classes, anchors]` output is decoded with ultralytics' thresholds and NMS
//! into frame-pixel [`pepper_shared_types::DetectionList`]s ([`postprocess`]). The pipeline
//! matches ultralytics' own ONNX predictor (see the parity test) without Python at run time.
//! [`offline`] runs the same detector on image folders and recordings (`pepper detect`), and
//! [`score`] scores label files by ultralytics' validation method (AP50).

pub mod detector;
pub mod letterbox;
pub mod offline;
pub mod postprocess;
pub mod runtime;
pub mod score;
pub mod stage;

pub use detector::{
    open_model, DetectError, Detector, DetectorError, DetectorOptions, Execution, ModelInfo, StepTimes,
};
pub use letterbox::Letterbox;
pub use postprocess::{OutputLayout, PostprocessParams, Postprocessor};
pub use runtime::{Runtime, RuntimeError};
pub use stage::{list_for_frame, FrameGaps};
