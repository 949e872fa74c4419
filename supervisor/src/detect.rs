//! `pepper detect`: the shipped detector on a folder of images or a `.bag` recording, offline,
//! like ultralytics' `yolo predict` (docs/detector.md). The detection itself is
//! `pepper_inference::offline`, the inference stage's own code; a recording's frames come from
//! `pepper-capture frames` over a pipe, so that only the capture binary links librealsense.

use anyhow::{bail, Context};
use pepper_inference::offline::{
    list_images, load_detector, read_rgb8, DetectSummary, OfflineDetector, OfflineOptions,
};
use pepper_report::Progress;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

#[derive(clap::Args, Debug, Clone)]
pub struct DetectArgs {
    /// A folder of images (jpg, png; not its subfolders).
    #[arg(long, required_unless_present = "bag", conflicts_with = "bag")]
    pub images: Option<PathBuf>,
    /// A RealSense recording: every color frame is an image `<bag stem>_<frame>`.
    #[arg(long)]
    pub bag: Option<PathBuf>,
    /// Output folder: labels/<image stem>.txt, summary.json, images/ with --save-images.
    #[arg(long)]
    pub out: PathBuf,
    /// Keep boxes whose confidence is above this (ultralytics' predict default 0.25; 0.001 to
    /// score AP as its validator does).
    #[arg(long, default_value_t = 0.25)]
    pub conf: f32,
    /// Non-maximum suppression IoU (ultralytics' default 0.7).
    #[arg(long, default_value_t = 0.7)]
    pub iou: f32,
    /// Also write the images with the boxes drawn (images/<stem>.jpg).
    #[arg(long)]
    pub save_images: bool,
    /// The detector (ONNX, YOLOv8 layout); relative paths are found like the inference stage
    /// finds them.
    #[arg(long, default_value = "models/stem-yolov8n.onnx")]
    pub model: PathBuf,
    /// ONNX Runtime threads.
    #[arg(long, default_value_t = 2)]
    pub threads: u32,
    /// Score the labels against this folder of YOLO truth labels (same stems): AP50 as
    /// ultralytics' validator computes it, printed and written to summary.json.
    #[arg(long)]
    pub truth: Option<PathBuf>,
    /// With --bag: stop after this many frames (0: the whole recording).
    #[arg(long, default_value_t = 0)]
    pub max_frames: u64,
}

/// What `pepper detect` found; `failed` images make the command exit 1 after all others.
pub struct DetectOutcome {
    pub summary: DetectSummary,
    pub ap: Option<pepper_inference::score::ApReport>,
}

fn check_args(a: &DetectArgs) -> anyhow::Result<()> {
    if !(a.conf > 0.0 && a.conf < 1.0) {
        bail!("--conf must be between 0 and 1 (exclusive); got {}", a.conf);
    }
    if !(a.iou > 0.0 && a.iou <= 1.0) {
        bail!("--iou must be in (0, 1]; got {}", a.iou);
    }
    if let Some(t) = &a.truth {
        if !t.is_dir() {
            bail!("--truth {}: no such folder of label files", t.display());
        }
    }
    Ok(())
}

/// Runs the command; errors before the first image (bad folder, bad model) are returned,
/// errors of single images are in the summary.
pub fn run_detect(a: &DetectArgs) -> anyhow::Result<DetectOutcome> {
    check_args(a)?;
    // The input is checked before the model is loaded: a typo fails at once.
    let images = match (&a.images, &a.bag) {
        (Some(dir), _) => Some(list_images(dir)?),
        (None, Some(bag)) => {
            if !bag.is_file() {
                bail!("recording {} does not exist", bag.display());
            }
            None
        }
        (None, None) => bail!("give --images DIR or --bag FILE"),
    };
    let detector = load_detector(&a.model, a.conf, a.iou, a.threads).context("cannot load the detector")?;
    let info = detector.info().clone();
    eprintln!(
        "model {} ({}x{} input, classes {:?}), conf {}, iou {}",
        info.path.display(),
        info.input_width_px,
        info.input_height_px,
        info.class_names,
        a.conf,
        a.iou
    );
    let mut off = OfflineDetector::new(
        detector,
        OfflineOptions {
            out: a.out.clone(),
            save_images: a.save_images,
        },
        a.conf,
        a.iou,
    )
    .map_err(anyhow::Error::msg)?;
    match images {
        Some(files) => detect_files(&mut off, &files),
        None => detect_bag(&mut off, a.bag.as_deref().unwrap_or(Path::new("")), a.max_frames)?,
    }
    let ap = match &a.truth {
        Some(truth) => Some(
            pepper_inference::score::score_label_dirs(truth, &a.out.join("labels"))
                .map_err(anyhow::Error::msg)?,
        ),
        None => None,
    };
    let summary = off.finish().map_err(anyhow::Error::msg)?;
    if let Some(r) = &ap {
        let path = a.out.join("ap50.json");
        std::fs::write(&path, serde_json::to_string_pretty(r)? + "\n")
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(DetectOutcome { summary, ap })
}

fn stem_of(p: &Path) -> String {
    p.file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("image")
        .to_string()
}

fn detect_files(off: &mut OfflineDetector, files: &[PathBuf]) {
    let progress = Progress::new("detect", Some(files.len() as u64));
    for f in files {
        let source = f.display().to_string();
        let stem = stem_of(f);
        let r = match read_rgb8(f) {
            Ok((mut rgb, w, h)) => off.process(&source, &stem, &mut rgb, w, h).clone(),
            Err(e) => off.failed(&source, &stem, e).clone(),
        };
        if let Some(e) = &r.error {
            progress.println(format!("{source}: {e}"));
        }
        progress.set_message(format!("{} detections", off.summary().detections));
        progress.inc(1);
    }
    progress.finish();
}

/// Plays the recording through `pepper-capture frames` and detects in every color frame.
fn detect_bag(off: &mut OfflineDetector, bag: &Path, max_frames: u64) -> anyhow::Result<()> {
    let capture = crate::child::stage_binary("capture").map_err(anyhow::Error::msg)?;
    let bag_abs = std::fs::canonicalize(bag).with_context(|| format!("recording {}", bag.display()))?;
    let cfg_path = std::env::temp_dir().join(format!("pepper-detect-bag-{}.toml", std::process::id()));
    // TOML basic strings: escape backslashes and quotes of the path.
    let quoted = bag_abs
        .display()
        .to_string()
        .replace('\\', "\\\\")
        .replace('"', "\\\"");
    std::fs::write(
        &cfg_path,
        format!("[camera]\nbackend = \"bag\"\nbag_path = \"{quoted}\"\n"),
    )
    .with_context(|| format!("writing {}", cfg_path.display()))?;
    let mut child = Command::new(&capture)
        .arg("--config")
        .arg(&cfg_path)
        .arg("frames")
        .arg("--max-frames")
        .arg(max_frames.to_string())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .with_context(|| format!("cannot run {}", capture.display()))?;
    let stem = stem_of(bag);
    let progress = Progress::new("detect (frames)", None);
    let mut stream_error = None;
    if let Some(stdout) = child.stdout.take() {
        let mut reader = std::io::BufReader::new(stdout);
        loop {
            match pepper_shared_types::frame_pipe::read_frame(&mut reader) {
                Ok(Some(mut f)) => {
                    let name = format!("{stem}_{:06}", f.index);
                    let source = format!("{}#{}", bag.display(), f.index);
                    let r = off
                        .process(&source, &name, &mut f.rgb8, f.width, f.height)
                        .clone();
                    if let Some(e) = &r.error {
                        progress.println(format!("{source}: {e}"));
                    }
                    progress.inc(1);
                }
                Ok(None) => break,
                Err(e) => {
                    stream_error = Some(e);
                    break;
                }
            }
        }
    }
    progress.finish();
    let status = child.wait().context("waiting for pepper-capture")?;
    let _ = std::fs::remove_file(&cfg_path);
    if let Some(e) = stream_error {
        bail!("reading the frames of {}: {e}", bag.display());
    }
    if !status.success() {
        bail!(
            "pepper-capture could not play {} ({status}); its message is above",
            bag.display()
        );
    }
    if off.summary().images == 0 {
        bail!("{} delivered no frames", bag.display());
    }
    Ok(())
}

/// Prints the outcome; false when some images failed.
pub fn report(out: &Path, o: &DetectOutcome) -> bool {
    let s = &o.summary;
    println!(
        "{} images: {} processed, {} failed, {} detections; labels in {}, summary {}",
        s.images,
        s.processed,
        s.failed,
        s.detections,
        out.join("labels").display(),
        out.join("summary.json").display()
    );
    if let Some(r) = &o.ap {
        println!(
            "AP50 {:.4} over {} images, {} truths, {} predictions (ultralytics' method; {})",
            r.map50,
            r.images,
            r.truths,
            r.predictions,
            out.join("ap50.json").display()
        );
    }
    for r in s.results.iter().filter(|r| r.error.is_some()) {
        eprintln!("failed: {}: {}", r.source, r.error.as_deref().unwrap_or(""));
    }
    s.failed == 0
}
