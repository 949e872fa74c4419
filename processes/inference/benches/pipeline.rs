//! Per-frame cost of the detector: letterbox, network, decode + NMS, on a 1280x720 frame.
//!
//! `cargo bench -p pepper-inference --bench pipeline -- [--model M] [--image I] [--runs N]
//! [--threads T]` prints medians and 90th percentiles in milliseconds. Defaults: the shipped
//! model, the committed test frame, 50 runs, 2 intra-op threads (the config default).
//! `tools/train-detector/bench.sh` runs this and ultralytics' ONNX pipeline side by side.

use pepper_inference::{open_model, PostprocessParams};
use pepper_shared_types::DetectionList;
use std::path::PathBuf;
use std::time::Duration;

fn arg(args: &[String], name: &str) -> Option<String> {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1).cloned())
}

/// Nearest-rank percentile in ms, `p` in percent (`pepper_shared_types::stats`).
fn pct(v: &[Duration], p: f64) -> f64 {
    let ms: Vec<f64> = v.iter().map(|d| d.as_secs_f64() * 1e3).collect();
    pepper_shared_types::stats::percentile(&ms, p).unwrap_or(f64::NAN)
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    let model = arg(&args, "--model")
        .map(PathBuf::from)
        .unwrap_or(root.join("models/stem-yolov8n.onnx"));
    let image = arg(&args, "--image")
        .map(PathBuf::from)
        .unwrap_or(root.join("tests/data/inference/frame-a.png"));
    let runs: usize = arg(&args, "--runs").and_then(|s| s.parse().ok()).unwrap_or(50);
    let threads: usize = arg(&args, "--threads").and_then(|s| s.parse().ok()).unwrap_or(2);
    let img = image::open(&image)?.to_rgb8();
    let (w, h) = img.dimensions();
    let params = PostprocessParams {
        confidence_threshold: 0.25,
        nms_iou_threshold: 0.45,
    };
    let mut det = open_model(&model, params, threads)?;
    det.warm_up(3)?;
    let info = det.info().clone();
    let mut out = DetectionList::default();
    let (mut pre, mut net, mut post, mut total) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for _ in 0..runs {
        let t = det.detect_rgb(img.as_raw(), w, h, &mut out)?;
        pre.push(t.preprocess);
        net.push(t.inference);
        post.push(t.postprocess);
        total.push(t.total());
    }
    println!(
        "pepper-inference pipeline: {} on {}x{} -> {}x{} input, {threads} threads, {runs} runs, {} detections",
        model.display(),
        w,
        h,
        info.input_width_px,
        info.input_height_px,
        out.count
    );
    for (name, v) in [
        ("preprocess", &pre),
        ("inference", &net),
        ("postprocess", &post),
        ("total", &total),
    ] {
        println!(
            "  {name:<12} p50 {:7.2} ms  p90 {:7.2} ms",
            pct(v, 50.0),
            pct(v, 90.0)
        );
    }
    Ok(())
}
