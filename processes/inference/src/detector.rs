//! The YOLOv8 stem detector on an ONNX Runtime session: load, validate, warm up, detect.

use crate::letterbox::Letterbox;
use crate::postprocess::{OutputLayout, PostprocessParams, Postprocessor};
use crate::runtime::{self, list_paths, resolve_existing, Runtime, RuntimeError};
use ort::session::builder::GraphOptimizationLevel;
use ort::session::Session;
use ort::value::{TensorElementType, TensorRef, ValueType};
use pepper_shared_types::{DetectionList, FrameView};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Why the detector cannot start.
#[derive(Debug, thiserror::Error)]
pub enum DetectorError {
    #[error(
        "model file {path} not found (looked at: {tried}); set inference.model_path, or train one with \
         tools/train-detector/train.py"
    )]
    ModelMissing { path: PathBuf, tried: String },
    #[error("model {path} cannot be read: {reason}")]
    ModelUnreadable { path: PathBuf, reason: String },
    #[error("{path} is not an ONNX model: {reason}")]
    NotOnnx { path: PathBuf, reason: String },
    #[error("ONNX Runtime cannot load the model {path}: {reason}")]
    ModelLoad { path: PathBuf, reason: String },
    #[error(
        "{path} is not a YOLOv8 detector: {reason} (expected one float32 input [1, 3, H, W] with H and W fixed \
         multiples of 32, and one float32 output [1, 4 + classes, anchors])"
    )]
    NotYoloDetector { path: PathBuf, reason: String },
    #[error(transparent)]
    Runtime(#[from] RuntimeError),
    #[error("ONNX Runtime session option {what}: {reason}")]
    SessionOption { what: &'static str, reason: String },
    #[error("execution provider {0} could not be registered: {1}")]
    ExecutionProvider(&'static str, String),
    #[error(transparent)]
    Detect(#[from] DetectError),
}

/// Why one frame could not be processed.
#[derive(Debug, thiserror::Error)]
pub enum DetectError {
    #[error("frame color plane has {got} bytes, {width}x{height} RGB8 needs {want}")]
    FrameSize {
        width: u32,
        height: u32,
        got: usize,
        want: usize,
    },
    #[error("ONNX Runtime run failed: {0}")]
    Run(String),
    #[error("model output has {got} values, expected {want}")]
    OutputSize { got: usize, want: usize },
}

/// Where the network runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Execution {
    /// ONNX Runtime's CPU execution provider.
    #[default]
    Cpu,
    /// NVIDIA CUDA (needs the `cuda` cargo feature and a CUDA build of ONNX Runtime).
    Cuda,
}

/// What the detector needs besides the runtime.
#[derive(Debug, Clone, PartialEq)]
pub struct DetectorOptions {
    pub model_path: PathBuf,
    pub params: PostprocessParams,
    pub intra_op_threads: usize,
    pub execution: Execution,
}

impl DetectorOptions {
    /// From the `[inference]` section; the CUDA provider is used when built with `cuda`.
    pub fn from_config(c: &pepper_config::InferenceConfig) -> Self {
        Self {
            model_path: c.model_path.clone(),
            params: PostprocessParams {
                confidence_threshold: c.confidence_threshold,
                nms_iou_threshold: c.nms_iou_threshold,
            },
            intra_op_threads: c.intra_op_threads as usize,
            execution: if cfg!(feature = "cuda") {
                Execution::Cuda
            } else {
                Execution::Cpu
            },
        }
    }
}

/// What the model file says about itself.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelInfo {
    pub path: PathBuf,
    pub input_name: String,
    pub input_width_px: u32,
    pub input_height_px: u32,
    pub layout: OutputLayout,
    /// Class names from ultralytics' metadata (`{0: 'Stem'}`), when present.
    pub class_names: Vec<String>,
    /// Producer and description from the ONNX metadata, for the log.
    pub producer: String,
}

/// Time spent on one frame, by step.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StepTimes {
    pub preprocess: Duration,
    pub inference: Duration,
    pub postprocess: Duration,
}

impl StepTimes {
    pub fn total(&self) -> Duration {
        self.preprocess + self.inference + self.postprocess
    }
}

/// Most classes a detection model may have (ultralytics' largest pretrained set, Open Images V7,
/// has 601).
pub const MAX_CLASSES: usize = 1024;

/// The number of anchors YOLOv8's three heads (strides 8, 16, 32) produce for an input size.
pub fn yolov8_anchors(width_px: u32, height_px: u32) -> usize {
    [8u32, 16, 32]
        .iter()
        .map(|s| (width_px / s) as usize * (height_px / s) as usize)
        .sum()
}

/// Checks the input and output signature of a YOLOv8 detection model.
pub fn validate_signature(
    inputs: &[(String, ValueType)],
    outputs: &[(String, ValueType)],
) -> Result<(u32, u32, OutputLayout), String> {
    let [(input_name, input)] = inputs else {
        return Err(format!("it has {} inputs", inputs.len()));
    };
    let [(output_name, output)] = outputs else {
        return Err(format!(
            "it has {} outputs ({}); a segmentation or pose model has more than one",
            outputs.len(),
            outputs
                .iter()
                .map(|(n, _)| n.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        ));
    };
    let tensor = |v: &ValueType, name: &str| -> Result<Vec<i64>, String> {
        match v {
            ValueType::Tensor {
                ty: TensorElementType::Float32,
                shape,
                ..
            } => Ok(shape.iter().copied().collect()),
            ValueType::Tensor { ty, .. } => Err(format!("'{name}' is {ty:?}, not float32")),
            other => Err(format!("'{name}' is not a tensor but {other:?}")),
        }
    };
    let ishape = tensor(input, input_name)?;
    let &[batch, channels, h, w] = ishape.as_slice() else {
        return Err(format!("input '{input_name}' has shape {ishape:?}"));
    };
    if !(batch == 1 || batch == -1) || channels != 3 {
        return Err(format!("input '{input_name}' has shape {ishape:?}"));
    }
    if h <= 0 || w <= 0 {
        return Err(format!(
            "input '{input_name}' has dynamic height or width {ishape:?}; export with a fixed imgsz"
        ));
    }
    if h % 32 != 0 || w % 32 != 0 || h > 4096 || w > 4096 {
        return Err(format!(
            "input '{input_name}' has shape {ishape:?}, sides must be multiples of 32 up to 4096"
        ));
    }
    let (h, w) = (h as u32, w as u32);
    let oshape = tensor(output, output_name)?;
    let &[obatch, channels, anchors] = oshape.as_slice() else {
        return Err(format!("output '{output_name}' has shape {oshape:?}"));
    };
    let want_anchors = yolov8_anchors(w, h) as i64;
    if !(obatch == 1 || obatch == -1) || channels < 5 || anchors != want_anchors {
        let hint = if channels == want_anchors {
            " (transposed: anchors first)"
        } else if anchors == 300 || channels == 300 {
            " (an end-to-end model with NMS inside, like YOLOv10/YOLO26)"
        } else {
            ""
        };
        return Err(format!(
            "output '{output_name}' has shape {oshape:?}, expected [1, 4 + classes, {want_anchors}] for a {w}x{h} input{hint}"
        ));
    }
    // A corrupted or hostile file may declare any channel count; the decoder's buffers are
    // sized from it.
    if channels - 4 > MAX_CLASSES as i64 {
        return Err(format!(
            "output '{output_name}' has shape {oshape:?}: {} classes, at most {MAX_CLASSES}",
            channels - 4
        ));
    }
    Ok((
        w,
        h,
        OutputLayout {
            classes: channels as usize - 4,
            anchors: anchors as usize,
        },
    ))
}

/// Parses ultralytics' `names` metadata, a Python dict literal like `{0: 'Stem', 1: 'leaf'}`.
pub fn parse_class_names(s: &str) -> Vec<String> {
    let inner = s.trim().trim_start_matches('{').trim_end_matches('}');
    let mut names: Vec<(usize, String)> = inner
        .split(',')
        .filter_map(|kv| {
            let (k, v) = kv.split_once(':')?;
            let k = k.trim().parse().ok()?;
            let v = v.trim().trim_matches(|c| c == '\'' || c == '"').to_string();
            Some((k, v))
        })
        .collect();
    names.sort_by_key(|(k, _)| *k);
    names.into_iter().map(|(_, v)| v).collect()
}

/// A loaded, validated, ready-to-run detector.
pub struct Detector {
    session: Session,
    info: ModelInfo,
    params: PostprocessParams,
    input: Vec<f32>,
    letterbox: Option<Letterbox>,
    post: Postprocessor,
    runtime: Runtime,
}

impl std::fmt::Debug for Detector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Detector")
            .field("info", &self.info)
            .finish_non_exhaustive()
    }
}

impl Detector {
    /// Locates and loads ONNX Runtime (see [`crate::runtime`]) and the model named in the
    /// configuration (relative paths against the same bases), validates it and warms it up.
    pub fn from_config(c: &pepper_config::InferenceConfig) -> Result<Self, DetectorError> {
        let bases = runtime::search_bases();
        let env = std::env::var("ORT_DYLIB_PATH").ok();
        let lib = runtime::locate(c.onnxruntime_path.as_deref(), &bases, env.as_deref())?;
        let rt = runtime::load(&lib)?;
        let mut options = DetectorOptions::from_config(c);
        options.model_path =
            resolve_existing(&c.model_path, &bases).map_err(|tried| DetectorError::ModelMissing {
                path: c.model_path.clone(),
                tried: list_paths(&tried),
            })?;
        let mut d = Self::new(&rt, &options)?;
        d.warm_up(2)?;
        Ok(d)
    }

    /// Loads and validates a model on a loaded runtime (no warm-up).
    pub fn new(rt: &Runtime, options: &DetectorOptions) -> Result<Self, DetectorError> {
        let path = &options.model_path;
        if !path.is_file() {
            return Err(DetectorError::ModelMissing {
                path: path.clone(),
                tried: path.display().to_string(),
            });
        }
        let bytes = std::fs::read(path).map_err(|e| DetectorError::ModelUnreadable {
            path: path.clone(),
            reason: e.to_string(),
        })?;
        if bytes.is_empty() {
            return Err(DetectorError::NotOnnx {
                path: path.clone(),
                reason: "the file is empty".into(),
            });
        }
        let opt = |what: &'static str| {
            move |e: ort::Error<ort::session::builder::SessionBuilder>| DetectorError::SessionOption {
                what,
                reason: e.to_string(),
            }
        };
        let mut builder = Session::builder(&rt.environment)
            .map_err(|e| DetectorError::SessionOption {
                what: "builder",
                reason: e.to_string(),
            })?
            .with_optimization_level(GraphOptimizationLevel::All)
            .map_err(opt("optimization level"))?
            .with_intra_threads(options.intra_op_threads.max(1))
            .map_err(opt("intra-op threads"))?
            .with_inter_threads(1)
            .map_err(opt("inter-op threads"))?;
        if options.execution == Execution::Cuda {
            builder = register_cuda(builder)?;
        }
        let session = builder.commit_from_memory(&bytes).map_err(|e| {
            let reason = e.to_string();
            if e.code() == ort::ErrorCode::InvalidProtobuf {
                DetectorError::NotOnnx {
                    path: path.clone(),
                    reason,
                }
            } else {
                DetectorError::ModelLoad {
                    path: path.clone(),
                    reason,
                }
            }
        })?;
        let sig = |outlets: &[ort::value::Outlet]| -> Vec<(String, ValueType)> {
            outlets
                .iter()
                .map(|o| (o.name().to_string(), o.dtype().clone()))
                .collect()
        };
        let (w, h, layout) =
            validate_signature(&sig(session.inputs()), &sig(session.outputs())).map_err(|reason| {
                DetectorError::NotYoloDetector {
                    path: path.clone(),
                    reason,
                }
            })?;
        let (mut class_names, mut producer) = (Vec::new(), String::new());
        if let Ok(meta) = session.metadata() {
            if let Some(task) = meta.custom("task") {
                if task != "detect" {
                    return Err(DetectorError::NotYoloDetector {
                        path: path.clone(),
                        reason: format!("its metadata says task '{task}'"),
                    });
                }
            }
            class_names = meta
                .custom("names")
                .map(|s| parse_class_names(&s))
                .unwrap_or_default();
            producer = [meta.producer(), meta.description()]
                .into_iter()
                .flatten()
                .collect::<Vec<_>>()
                .join(", ");
        }
        if !class_names.is_empty() && class_names.len() != layout.classes {
            return Err(DetectorError::NotYoloDetector {
                path: path.clone(),
                reason: format!(
                    "its metadata names {} classes but the output has {}",
                    class_names.len(),
                    layout.classes
                ),
            });
        }
        let info = ModelInfo {
            path: path.clone(),
            input_name: session.inputs()[0].name().to_string(),
            input_width_px: w,
            input_height_px: h,
            layout,
            class_names,
            producer,
        };
        Ok(Self {
            input: vec![0.0; 3 * w as usize * h as usize],
            session,
            info,
            params: options.params,
            letterbox: None,
            post: Postprocessor::default(),
            runtime: rt.clone(),
        })
    }

    pub fn info(&self) -> &ModelInfo {
        &self.info
    }

    pub fn runtime(&self) -> &Runtime {
        &self.runtime
    }

    /// Runs the network `runs` times on a gray input so that the first frame does not pay for
    /// ONNX Runtime's lazy allocations; returns the time of the last run.
    pub fn warm_up(&mut self, runs: usize) -> Result<Duration, DetectError> {
        self.input.fill(crate::letterbox::PAD_VALUE as f32 / 255.0);
        let mut last = Duration::ZERO;
        for _ in 0..runs {
            let t = Instant::now();
            self.infer()?;
            last = t.elapsed();
        }
        Ok(last)
    }

    /// Detects junctions in a frame's color plane; fills `out.count` and `out.detections`
    /// (the caller sets the header fields).
    pub fn detect(
        &mut self,
        frame: &FrameView<'_>,
        out: &mut DetectionList,
    ) -> Result<StepTimes, DetectError> {
        self.detect_rgb(
            frame.color_rgb8,
            frame.header.color_width,
            frame.header.color_height,
            out,
        )
    }

    /// Detects junctions in a packed RGB8 image; fills `out` with the most confident
    /// [`pepper_shared_types::MAX_DETECTIONS`] (the caller sets the header fields).
    pub fn detect_rgb(
        &mut self,
        rgb8: &[u8],
        width: u32,
        height: u32,
        out: &mut DetectionList,
    ) -> Result<StepTimes, DetectError> {
        let mut times = self.run_network(rgb8, width, height)?;
        let t = Instant::now();
        if let Some(lb) = self.letterbox.as_ref() {
            self.post.fill(lb, out);
        }
        times.postprocess += t.elapsed();
        Ok(times)
    }

    /// Every detection of a packed RGB8 image in image pixels, most confident first, up to
    /// ultralytics' `max_det` (300): the offline tools (`pepper detect`), which are not bound
    /// by the IPC list's capacity. Same letterbox, network and decoding as [`Self::detect_rgb`].
    pub fn detect_all(
        &mut self,
        rgb8: &[u8],
        width: u32,
        height: u32,
    ) -> Result<(Vec<pepper_shared_types::Detection>, StepTimes), DetectError> {
        let mut times = self.run_network(rgb8, width, height)?;
        let t = Instant::now();
        let found = match self.letterbox.as_ref() {
            Some(lb) => self.post.frame_detections(lb).collect(),
            None => Vec::new(),
        };
        times.postprocess += t.elapsed();
        Ok((found, times))
    }

    /// Letterbox, network and decoding of one image; the kept boxes stay in the postprocessor
    /// (network-input pixels) with the letterbox that maps them back.
    fn run_network(&mut self, rgb8: &[u8], width: u32, height: u32) -> Result<StepTimes, DetectError> {
        let t0 = Instant::now();
        let want = 3 * width as usize * height as usize;
        let size_err = DetectError::FrameSize {
            width,
            height,
            got: rgb8.len(),
            want,
        };
        if rgb8.len() != want {
            return Err(size_err);
        }
        let (iw, ih) = (self.info.input_width_px, self.info.input_height_px);
        let reuse = self
            .letterbox
            .as_ref()
            .is_some_and(|l| l.src_width_px == width && l.src_height_px == height);
        if !reuse {
            self.letterbox = Letterbox::new(width, height, iw, ih);
        }
        let Some(lb) = self.letterbox.as_ref() else {
            return Err(size_err);
        };
        if !lb.fill_nchw(rgb8, &mut self.input) {
            return Err(size_err);
        }
        let t1 = Instant::now();
        let layout = self.info.layout;
        let params = self.params;
        let (session, input, post) = (&mut self.session, &self.input, &mut self.post);
        let shape = [1usize, 3, ih as usize, iw as usize];
        let tensor = TensorRef::from_array_view((shape, input.as_slice()))
            .map_err(|e| DetectError::Run(e.to_string()))?;
        let outputs = session
            .run(ort::inputs![tensor])
            .map_err(|e| DetectError::Run(e.to_string()))?;
        let t2 = Instant::now();
        let Some(value) = outputs.values().next() else {
            return Err(DetectError::Run("the model returned no output".into()));
        };
        let (_, data) = value
            .try_extract_tensor::<f32>()
            .map_err(|e| DetectError::Run(e.to_string()))?;
        if !post.run(data, layout, params) {
            return Err(DetectError::OutputSize {
                got: data.len(),
                want: layout.len(),
            });
        }
        drop(outputs);
        let t3 = Instant::now();
        Ok(StepTimes {
            preprocess: t1 - t0,
            inference: t2 - t1,
            postprocess: t3 - t2,
        })
    }

    /// One run of the network on the current input buffer, output discarded.
    fn infer(&mut self) -> Result<(), DetectError> {
        let shape = [
            1usize,
            3,
            self.info.input_height_px as usize,
            self.info.input_width_px as usize,
        ];
        let tensor = TensorRef::from_array_view((shape, self.input.as_slice()))
            .map_err(|e| DetectError::Run(e.to_string()))?;
        let outputs = self
            .session
            .run(ort::inputs![tensor])
            .map_err(|e| DetectError::Run(e.to_string()))?;
        let Some(value) = outputs.values().next() else {
            return Err(DetectError::Run("the model returned no output".into()));
        };
        let n = match value.try_extract_tensor::<f32>() {
            Ok((_, d)) => d.len(),
            Err(e) => return Err(DetectError::Run(e.to_string())),
        };
        if n != self.info.layout.len() {
            return Err(DetectError::OutputSize {
                got: n,
                want: self.info.layout.len(),
            });
        }
        Ok(())
    }
}

/// Detections of a model file on an image, for tools and tests: loads the runtime by the
/// standard search and the model at `model_path` as it is.
pub fn open_model(
    model_path: &Path,
    params: PostprocessParams,
    intra_op_threads: usize,
) -> Result<Detector, DetectorError> {
    let bases = runtime::search_bases();
    let env = std::env::var("ORT_DYLIB_PATH").ok();
    let lib = runtime::locate(None, &bases, env.as_deref())?;
    let rt = runtime::load(&lib)?;
    Detector::new(
        &rt,
        &DetectorOptions {
            model_path: model_path.to_path_buf(),
            params,
            intra_op_threads,
            execution: Execution::Cpu,
        },
    )
}

#[cfg(feature = "cuda")]
fn register_cuda(
    builder: ort::session::builder::SessionBuilder,
) -> Result<ort::session::builder::SessionBuilder, DetectorError> {
    // error_on_failure: a robot configured for the GPU must not silently run on the CPU.
    builder
        .with_execution_providers([ort::ep::CUDA::default().build().error_on_failure()])
        .map_err(|e| DetectorError::ExecutionProvider("CUDA", e.to_string()))
}

#[cfg(not(feature = "cuda"))]
fn register_cuda(
    _builder: ort::session::builder::SessionBuilder,
) -> Result<ort::session::builder::SessionBuilder, DetectorError> {
    Err(DetectorError::ExecutionProvider(
        "CUDA",
        "this build has no CUDA support; rebuild pepper-inference with `--features cuda`".into(),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use ort::value::Shape;

    fn t(shape: &[i64]) -> ValueType {
        ValueType::Tensor {
            ty: TensorElementType::Float32,
            shape: Shape::new(shape.iter().copied()),
            dimension_symbols: ort::value::SymbolicDimensions::empty(shape.len()),
        }
    }

    fn io(shape: &[i64]) -> Vec<(String, ValueType)> {
        vec![("x".to_string(), t(shape))]
    }

    #[test]
    fn anchors_of_common_sizes() {
        assert_eq!(yolov8_anchors(640, 640), 8400);
        assert_eq!(yolov8_anchors(640, 384), 5040);
        assert_eq!(yolov8_anchors(320, 320), 2100);
    }

    #[test]
    fn yolov8_signatures_pass_and_others_are_named() {
        let ok = validate_signature(&io(&[1, 3, 384, 640]), &io(&[1, 5, 5040])).expect("valid");
        assert_eq!(
            ok,
            (
                640,
                384,
                OutputLayout {
                    classes: 1,
                    anchors: 5040
                }
            )
        );
        let bad = |i: &[i64], o: &[i64]| validate_signature(&io(i), &io(o)).expect_err("invalid");
        assert!(bad(&[1, 3, 384], &[1, 5, 5040]).contains("input"));
        assert!(bad(&[1, 1, 384, 640], &[1, 5, 5040]).contains("input"));
        assert!(bad(&[1, 3, -1, -1], &[1, 5, 5040]).contains("dynamic"));
        assert!(bad(&[1, 3, 380, 640], &[1, 5, 5040]).contains("multiples of 32"));
        assert!(bad(&[1, 3, 384, 640], &[1, 5040, 5]).contains("transposed"));
        assert!(bad(&[1, 3, 384, 640], &[1, 300, 6]).contains("end-to-end"));
        assert!(bad(&[1, 3, 384, 640], &[1, 4, 5040]).contains("expected [1, 4 + classes"));
        assert!(bad(&[1, 3, 640, 640], &[1, 5, 5040]).contains("8400"));
        // Found by the property tests: a channel count whose output size overflows.
        assert!(bad(&[1, 3, 384, 640], &[1, i64::MAX / 2, 5040]).contains("at most 1024"));
        assert!(bad(&[1, 3, 384, 640], &[1, 4 + 1025, 5040]).contains("1025 classes"));
        assert!(validate_signature(&io(&[1, 3, 384, 640]), &io(&[1, 4 + 1024, 5040])).is_ok());
        let two = vec![
            ("a".to_string(), t(&[1, 38, 5040])),
            ("b".to_string(), t(&[1, 32, 96, 160])),
        ];
        assert!(validate_signature(&io(&[1, 3, 384, 640]), &two)
            .expect_err("seg")
            .contains("segmentation"));
        let int_in = vec![(
            "x".to_string(),
            ValueType::Tensor {
                ty: TensorElementType::Uint8,
                shape: Shape::new([1, 3, 384, 640]),
                dimension_symbols: ort::value::SymbolicDimensions::empty(4),
            },
        )];
        assert!(validate_signature(&int_in, &io(&[1, 5, 5040]))
            .expect_err("u8")
            .contains("not float32"));
    }

    fn runtime_for_tests() -> Runtime {
        // CI installs the library with scripts/setup.sh; the tests run against it.
        let lib = runtime::locate(
            None,
            &runtime::search_bases(),
            std::env::var("ORT_DYLIB_PATH").ok().as_deref(),
        )
        .expect("ONNX Runtime installed (bash scripts/setup.sh)");
        runtime::load(&lib).expect("runtime loads")
    }

    fn options(path: &Path) -> DetectorOptions {
        DetectorOptions {
            model_path: path.to_path_buf(),
            params: PostprocessParams {
                confidence_threshold: 0.25,
                nms_iou_threshold: 0.45,
            },
            intra_op_threads: 1,
            execution: Execution::Cpu,
        }
    }

    #[test]
    fn a_missing_model_is_named_with_the_fix() {
        let rt = runtime_for_tests();
        let e = Detector::new(&rt, &options(Path::new("/no/such/model.onnx"))).expect_err("missing");
        assert!(matches!(e, DetectorError::ModelMissing { .. }), "{e}");
        assert!(
            e.to_string().contains("/no/such/model.onnx") && e.to_string().contains("train"),
            "{e}"
        );
    }

    #[test]
    fn files_that_are_not_onnx_are_refused_before_any_frame() {
        let rt = runtime_for_tests();
        let dir = std::env::temp_dir().join(format!("pepper-bad-models-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let empty = dir.join("empty.onnx");
        std::fs::write(&empty, b"").expect("file");
        let e = Detector::new(&rt, &options(&empty)).expect_err("empty");
        assert!(matches!(e, DetectorError::NotOnnx { .. }), "{e}");
        let text = dir.join("text.onnx");
        std::fs::write(&text, b"this is a text file pretending to be a model\n").expect("file");
        let e = Detector::new(&rt, &options(&text)).expect_err("text");
        assert!(
            matches!(e, DetectorError::NotOnnx { .. } | DetectorError::ModelLoad { .. }),
            "{e}"
        );
        assert!(e.to_string().contains("text.onnx"), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn the_configured_model_missing_fails_from_config() {
        let c = pepper_config::InferenceConfig {
            model_path: PathBuf::from("models/does-not-exist.onnx"),
            ..Default::default()
        };
        let e = Detector::from_config(&c).expect_err("missing");
        assert!(matches!(e, DetectorError::ModelMissing { .. }), "{e}");
    }

    #[test]
    fn a_configured_runtime_that_does_not_exist_is_an_error_not_a_fallback() {
        let c = pepper_config::InferenceConfig {
            onnxruntime_path: Some(PathBuf::from("/no/such/libonnxruntime.so")),
            ..Default::default()
        };
        let e = Detector::from_config(&c).expect_err("missing runtime");
        assert!(
            matches!(e, DetectorError::Runtime(RuntimeError::ConfiguredMissing { .. })),
            "{e}"
        );
    }

    #[test]
    fn class_names_from_ultralytics_metadata() {
        assert_eq!(parse_class_names("{0: 'Stem'}"), vec!["Stem"]);
        assert_eq!(parse_class_names("{1: 'b', 0: \"a\"}"), vec!["a", "b"]);
        assert!(parse_class_names("").is_empty());
    }
}
