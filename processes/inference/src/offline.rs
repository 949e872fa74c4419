//! Offline detection (`pepper detect`): the shipped detector on a folder of images or the
//! frames of a recording, through the same [`Detector`] (letterbox, network, decoding) as the
//! inference stage, writing what ultralytics' `predict` writes with `save_txt` and `save_conf`:
//! one `labels/<image stem>.txt` per image, `class cx cy w h conf` normalised to the image,
//! most confident first, numbers as Python's `%g`. An image without detections gets an empty
//! file (ultralytics writes none), so every processed image has one; an image that cannot be
//! read gets none and is named in `summary.json`, and the others go on.

use crate::detector::{Detector, DetectorError};
use pepper_report::annotate::{draw_boxes, Labeled};
use pepper_shared_types::Detection;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// Image files ultralytics' predictor takes from a folder (its `IMG_FORMATS`); the ones this
/// build decodes are [`DECODED`], the others are reported as unsupported.
pub const IMAGE_EXTENSIONS: [&str; 11] = [
    "bmp", "dng", "jpeg", "jpg", "mpo", "png", "tif", "tiff", "webp", "pfm", "heic",
];
/// What the `image` crate here decodes.
pub const DECODED: [&str; 3] = ["jpeg", "jpg", "png"];

/// C's `%g` (six significant digits, trailing zeros removed, exponent form outside
/// 1e-4..1e6), as ultralytics formats label files.
pub fn format_g(v: f64) -> String {
    if v == 0.0 {
        return "0".into();
    }
    if !v.is_finite() {
        return format!("{v}");
    }
    let exp = v.abs().log10().floor() as i32;
    // Rounding to 6 digits may carry into the next power of ten (999999.5 -> 1e+06).
    let rounded: f64 = format!("{:.5e}", v).parse().unwrap_or(v);
    let exp = if rounded.abs() >= 10f64.powi(exp + 1) {
        exp + 1
    } else {
        exp
    };
    if !(-4..6).contains(&exp) {
        let s = format!("{:.5e}", v);
        let (mant, e) = s.split_once('e').unwrap_or((&s, "0"));
        let mant = trim_zeros(mant);
        let e: i32 = e.parse().unwrap_or(0);
        format!("{mant}e{}{:02}", if e < 0 { '-' } else { '+' }, e.abs())
    } else {
        let decimals = (5 - exp).max(0) as usize;
        trim_zeros(&format!("{v:.decimals$}")).to_string()
    }
}

fn trim_zeros(s: &str) -> &str {
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.')
    } else {
        s
    }
}

/// The label file of one image: `class cx cy w h conf` per detection, normalised.
pub fn label_text(detections: &[Detection], width: u32, height: u32) -> String {
    let (w, h) = (width.max(1) as f64, height.max(1) as f64);
    let mut out = String::new();
    for d in detections {
        let b = &d.bbox;
        let (x0, y0, x1, y1) = (
            b.x_min_px as f64,
            b.y_min_px as f64,
            b.x_max_px as f64,
            b.y_max_px as f64,
        );
        let fields = [
            ((x0 + x1) / 2.0) / w,
            ((y0 + y1) / 2.0) / h,
            (x1 - x0) / w,
            (y1 - y0) / h,
            d.confidence as f64,
        ];
        out.push_str(&d.class_id.to_string());
        for f in fields {
            out.push(' ');
            out.push_str(&format_g(f as f32 as f64));
        }
        out.push('\n');
    }
    out
}

/// Why a folder cannot be listed.
#[derive(Debug, thiserror::Error)]
pub enum InputError {
    #[error("image folder {0} does not exist")]
    Missing(PathBuf),
    #[error("{0} is not a folder (pass a folder of images with --images, or a recording with --bag)")]
    NotAFolder(PathBuf),
    #[error("cannot list {path}: {reason}")]
    Unreadable { path: PathBuf, reason: String },
    #[error("{0} has no images (looked for {exts})", exts = IMAGE_EXTENSIONS.join(", "))]
    Empty(PathBuf),
}

/// The image files of a folder (not its subfolders), sorted by name.
pub fn list_images(dir: &Path) -> Result<Vec<PathBuf>, InputError> {
    if !dir.exists() {
        return Err(InputError::Missing(dir.to_path_buf()));
    }
    if !dir.is_dir() {
        return Err(InputError::NotAFolder(dir.to_path_buf()));
    }
    let rd = std::fs::read_dir(dir).map_err(|e| InputError::Unreadable {
        path: dir.to_path_buf(),
        reason: e.to_string(),
    })?;
    let mut files: Vec<PathBuf> = rd
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            p.is_file()
                && p.extension()
                    .and_then(|x| x.to_str())
                    .is_some_and(|x| IMAGE_EXTENSIONS.contains(&x.to_ascii_lowercase().as_str()))
        })
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(InputError::Empty(dir.to_path_buf()));
    }
    Ok(files)
}

/// Decodes an image file into packed RGB8.
pub fn read_rgb8(path: &Path) -> Result<(Vec<u8>, u32, u32), String> {
    let ext = path
        .extension()
        .and_then(|x| x.to_str())
        .map(|x| x.to_ascii_lowercase())
        .unwrap_or_default();
    if !DECODED.contains(&ext.as_str()) {
        return Err(format!(
            "{ext} images are not supported by this build (decodes {})",
            DECODED.join(", ")
        ));
    }
    let bytes = std::fs::read(path).map_err(|e| format!("cannot read: {e}"))?;
    let img = image::load_from_memory(&bytes).map_err(|e| format!("not a readable image: {e}"))?;
    let rgb = img.to_rgb8();
    let (w, h) = rgb.dimensions();
    Ok((rgb.into_raw(), w, h))
}

/// What happened to one image.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ImageResult {
    /// The image file, or `<recording>#<frame>` for a recording.
    pub source: String,
    pub stem: String,
    pub width: u32,
    pub height: u32,
    pub detections: usize,
    /// The label file written (relative to the output folder); None when the image failed.
    pub labels: Option<String>,
    pub annotated: Option<String>,
    pub error: Option<String>,
    pub network_ms: f64,
}

/// The run as a whole (written to `summary.json`).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct DetectSummary {
    pub model: String,
    pub input_width_px: u32,
    pub input_height_px: u32,
    pub class_names: Vec<String>,
    pub confidence_threshold: f32,
    pub nms_iou_threshold: f32,
    pub images: usize,
    pub processed: usize,
    pub failed: usize,
    pub detections: usize,
    pub wall_s: f64,
    pub results: Vec<ImageResult>,
}

/// Options of a run.
#[derive(Debug, Clone)]
pub struct OfflineOptions {
    pub out: PathBuf,
    pub save_images: bool,
}

/// Writes labels (and annotated images) for images handed to it one at a time.
pub struct OfflineDetector {
    detector: Detector,
    options: OfflineOptions,
    summary: DetectSummary,
    started: std::time::Instant,
}

impl OfflineDetector {
    /// Creates `out/labels` (and `out/images` when saving images) and takes a loaded detector.
    pub fn new(
        detector: Detector,
        options: OfflineOptions,
        confidence: f32,
        iou: f32,
    ) -> Result<Self, String> {
        let labels = options.out.join("labels");
        std::fs::create_dir_all(&labels).map_err(|e| format!("cannot create {}: {e}", labels.display()))?;
        if options.save_images {
            let images = options.out.join("images");
            std::fs::create_dir_all(&images)
                .map_err(|e| format!("cannot create {}: {e}", images.display()))?;
        }
        let info = detector.info().clone();
        Ok(Self {
            summary: DetectSummary {
                model: info.path.display().to_string(),
                input_width_px: info.input_width_px,
                input_height_px: info.input_height_px,
                class_names: info.class_names.clone(),
                confidence_threshold: confidence,
                nms_iou_threshold: iou,
                images: 0,
                processed: 0,
                failed: 0,
                detections: 0,
                wall_s: 0.0,
                results: Vec::new(),
            },
            detector,
            options,
            started: std::time::Instant::now(),
        })
    }

    /// Detects in one image and writes its label file; an error is recorded, not returned
    /// (the next image goes on). Returns this image's result.
    pub fn process(
        &mut self,
        source: &str,
        stem: &str,
        rgb8: &mut [u8],
        width: u32,
        height: u32,
    ) -> &ImageResult {
        let result = match self.detect_one(stem, rgb8, width, height) {
            Ok((n, labels, annotated, ms)) => ImageResult {
                source: source.to_string(),
                stem: stem.to_string(),
                width,
                height,
                detections: n,
                labels: Some(labels),
                annotated,
                error: None,
                network_ms: ms,
            },
            Err(e) => ImageResult {
                source: source.to_string(),
                stem: stem.to_string(),
                width,
                height,
                detections: 0,
                labels: None,
                annotated: None,
                error: Some(e),
                network_ms: 0.0,
            },
        };
        self.push(result)
    }

    /// Records an image that could not even be decoded.
    pub fn failed(&mut self, source: &str, stem: &str, error: String) -> &ImageResult {
        self.push(ImageResult {
            source: source.to_string(),
            stem: stem.to_string(),
            width: 0,
            height: 0,
            detections: 0,
            labels: None,
            annotated: None,
            error: Some(error),
            network_ms: 0.0,
        })
    }

    fn push(&mut self, r: ImageResult) -> &ImageResult {
        self.summary.images += 1;
        if r.error.is_some() {
            self.summary.failed += 1;
        } else {
            self.summary.processed += 1;
            self.summary.detections += r.detections;
        }
        self.summary.results.push(r);
        let last = self.summary.results.len() - 1;
        &self.summary.results[last]
    }

    fn detect_one(
        &mut self,
        stem: &str,
        rgb8: &mut [u8],
        width: u32,
        height: u32,
    ) -> Result<(usize, String, Option<String>, f64), String> {
        let (found, times) = self
            .detector
            .detect_all(rgb8, width, height)
            .map_err(|e| e.to_string())?;
        let rel = format!("labels/{stem}.txt");
        let path = self.options.out.join(&rel);
        std::fs::write(&path, label_text(&found, width, height))
            .map_err(|e| format!("cannot write {}: {e}", path.display()))?;
        let mut annotated = None;
        if self.options.save_images {
            let names = &self.detector.info().class_names;
            let boxes: Vec<Labeled> = found
                .iter()
                .map(|d| Labeled {
                    x_min: d.bbox.x_min_px,
                    y_min: d.bbox.y_min_px,
                    x_max: d.bbox.x_max_px,
                    y_max: d.bbox.y_max_px,
                    text: format!(
                        "{} {:.2}",
                        names
                            .get(d.class_id as usize)
                            .map(String::as_str)
                            .unwrap_or("class"),
                        d.confidence
                    ),
                    colour: d.class_id as usize,
                })
                .collect();
            draw_boxes(rgb8, width, height, &boxes)?;
            let rel_img = format!("images/{stem}.jpg");
            let img_path = self.options.out.join(&rel_img);
            let img = image::RgbImage::from_raw(width, height, rgb8.to_vec()).ok_or("image size")?;
            img.save(&img_path)
                .map_err(|e| format!("cannot write {}: {e}", img_path.display()))?;
            annotated = Some(rel_img);
        }
        Ok((found.len(), rel, annotated, times.inference.as_secs_f64() * 1e3))
    }

    pub fn summary(&self) -> &DetectSummary {
        &self.summary
    }

    /// Writes `summary.json` and returns the summary.
    pub fn finish(mut self) -> Result<DetectSummary, String> {
        self.summary.wall_s = self.started.elapsed().as_secs_f64();
        let path = self.options.out.join("summary.json");
        let text = serde_json::to_string_pretty(&self.summary).map_err(|e| e.to_string())?;
        std::fs::write(&path, text + "\n").map_err(|e| format!("cannot write {}: {e}", path.display()))?;
        Ok(self.summary)
    }
}

/// Loads ONNX Runtime and the model (relative paths found like the inference stage finds
/// them), with the given thresholds.
pub fn load_detector(
    model: &Path,
    confidence: f32,
    iou: f32,
    threads: u32,
) -> Result<Detector, DetectorError> {
    let c = pepper_config::InferenceConfig {
        model_path: model.to_path_buf(),
        confidence_threshold: confidence,
        nms_iou_threshold: iou,
        intra_op_threads: threads.max(1),
        ..Default::default()
    };
    Detector::from_config(&c)
}

#[cfg(test)]
mod tests {
    use super::*;
    use pepper_shared_types::PixelBox;

    #[test]
    fn numbers_are_printed_as_pythons_percent_g() {
        let cases = [
            (0.5, "0.5"),
            (0.123456789, "0.123457"),
            (0.000123456, "0.000123456"),
            (0.0000123456, "1.23456e-05"),
            (1.0, "1"),
            (0.9999999, "1"),
            (123456.7, "123457"),
            (1234567.0, "1.23457e+06"),
            (0.0, "0"),
            (-0.25, "-0.25"),
            (0.0390625, "0.0390625"),
        ];
        for (v, want) in cases {
            assert_eq!(format_g(v), want, "{v}");
        }
    }

    #[test]
    fn label_lines_are_class_centre_size_and_confidence_normalised() {
        let d = Detection {
            bbox: PixelBox {
                x_min_px: 100.0,
                y_min_px: 50.0,
                x_max_px: 300.0,
                y_max_px: 150.0,
            },
            confidence: 0.875,
            class_id: 0,
        };
        assert_eq!(label_text(&[d], 400, 200), "0 0.5 0.5 0.5 0.5 0.875\n");
        assert_eq!(label_text(&[], 400, 200), "");
    }

    #[test]
    fn folders_are_listed_sorted_and_bad_folders_named() {
        let dir = std::env::temp_dir().join(format!("pepper-offline-list-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("sub")).expect("dir");
        for f in ["b.png", "a.JPG", "notes.txt", "c.webp"] {
            std::fs::write(dir.join(f), b"x").expect("file");
        }
        let names: Vec<String> = list_images(&dir)
            .expect("list")
            .iter()
            .filter_map(|p| p.file_name().and_then(|n| n.to_str()).map(String::from))
            .collect();
        assert_eq!(names, vec!["a.JPG", "b.png", "c.webp"]);
        assert!(matches!(
            list_images(&dir.join("nope")),
            Err(InputError::Missing(_))
        ));
        assert!(matches!(
            list_images(&dir.join("b.png")),
            Err(InputError::NotAFolder(_))
        ));
        assert!(matches!(list_images(&dir.join("sub")), Err(InputError::Empty(_))));
        assert!(read_rgb8(&dir.join("c.webp"))
            .expect_err("webp")
            .contains("not supported"));
        assert!(read_rgb8(&dir.join("b.png"))
            .expect_err("corrupt")
            .contains("not a readable image"));
        std::fs::remove_dir_all(&dir).ok();
    }
}
