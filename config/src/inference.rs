use crate::Validator;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// The YOLOv8 stem detector (paper 2.3.1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct InferenceConfig {
    /// ONNX model, relative to the repository root unless absolute.
    pub model_path: PathBuf,
    /// ONNX Runtime shared library; `None` searches the project-local install.
    pub onnxruntime_path: Option<PathBuf>,
    /// Square network input side in pixels (letterboxed).
    pub input_size_px: u32,
    pub confidence_threshold: f32,
    pub nms_iou_threshold: f32,
    pub intra_op_threads: u32,
}

impl Default for InferenceConfig {
    fn default() -> Self {
        Self {
            model_path: PathBuf::from("models/stem-yolov8n.onnx"),
            onnxruntime_path: None,
            input_size_px: 640,
            confidence_threshold: 0.25,
            nms_iou_threshold: 0.45,
            intra_op_threads: 2,
        }
    }
}

impl InferenceConfig {
    pub(crate) fn validate(&self, v: &mut Validator) {
        v.range_u32("inference.input_size_px", self.input_size_px, 32, 2048);
        if !self.input_size_px.is_multiple_of(32) {
            v.fail(
                "inference.input_size_px",
                &format!(
                    "must be a multiple of 32 (YOLOv8 stride); got {}",
                    self.input_size_px
                ),
            );
        }
        v.range_f64(
            "inference.confidence_threshold",
            self.confidence_threshold as f64,
            0.0,
            1.0,
        );
        v.range_f64(
            "inference.nms_iou_threshold",
            self.nms_iou_threshold as f64,
            0.0,
            1.0,
        );
        v.range_u32("inference.intra_op_threads", self.intra_op_threads, 1, 64);
    }
}
