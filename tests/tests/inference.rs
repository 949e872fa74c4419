//! The shipped stem detector on rendered simulator frames with known ground truth: the library
//! path and the `pepper-inference` process (frames in over iceoryx2, DetectionList out), plus
//! the clear failures of a broken install.
//!
//! The frames in tests/data/inference/ come from the held-out test split of the training render
//! (`pepper sim dataset --seed 7`), with the simulator's per-image truth next to them. The parity
//! reference (tests/data/inference/reference.json) is ultralytics' own ONNX predictor on those
//! frames with the shipped model, written by tools/train-detector/reference.py: retraining the
//! model means running that script again.

use pepper_inference::{open_model, PostprocessParams};
use pepper_shared_types::ipc::{create_named_node, FramePublisher, MessageSubscriber};
use pepper_shared_types::{
    DetectionList, DistortionModel, FrameHeader, Intrinsics, PixelBox, FORMAT_VERSION,
    FRAME_FLAG_DEPTH_ALIGNED,
};
use pepper_test_fixture::*;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

const FRAMES: [&str; 2] = ["frame-a", "frame-b"];
/// A detection matches a ground-truth junction at this IoU (the mAP50 criterion).
const MATCH_IOU: f32 = 0.5;

fn data(name: &str) -> PathBuf {
    repo_root().join("tests/data/inference").join(name)
}

fn model() -> PathBuf {
    repo_root().join("models/stem-yolov8n.onnx")
}

/// A ground-truth junction of a test frame.
#[derive(Debug)]
struct Junction {
    bbox: PixelBox,
    occlusion_fraction: f64,
}

/// The labeled junctions of a frame (the ones written to the YOLO label file).
fn truth(frame: &str) -> Vec<Junction> {
    let text = std::fs::read_to_string(data(&format!("{frame}.json"))).expect("truth file");
    let v: serde_json::Value = serde_json::from_str(&text).expect("truth JSON");
    v["fruits"]
        .as_array()
        .expect("fruits")
        .iter()
        .filter(|f| f["labeled"].as_bool() == Some(true))
        .map(|f| {
            let b: Vec<f32> = f["box_px"]
                .as_array()
                .expect("box")
                .iter()
                .map(|x| x.as_f64().expect("number") as f32)
                .collect();
            // Truth boxes are inclusive pixel indices; detections are pixel edges.
            Junction {
                bbox: PixelBox {
                    x_min_px: b[0] - 0.5,
                    y_min_px: b[1] - 0.5,
                    x_max_px: b[2] + 0.5,
                    y_max_px: b[3] + 0.5,
                },
                occlusion_fraction: f["occlusion_fraction"].as_f64().expect("occlusion"),
            }
        })
        .collect()
}

fn rgb(frame: &str) -> (Vec<u8>, u32, u32) {
    let img = image::open(data(&format!("{frame}.png")))
        .expect("test frame")
        .to_rgb8();
    let (w, h) = img.dimensions();
    (img.into_raw(), w, h)
}

fn iou(a: &PixelBox, b: &PixelBox) -> f32 {
    let w = (a.x_max_px.min(b.x_max_px) - a.x_min_px.max(b.x_min_px)).max(0.0);
    let h = (a.y_max_px.min(b.y_max_px) - a.y_min_px.max(b.y_min_px)).max(0.0);
    let inter = w * h;
    inter / (a.width_px() * a.height_px() + b.width_px() * b.height_px() - inter)
}

/// Greedy one-to-one matching, most confident detection first (lists are sorted that way).
/// Returns (matched truth flags, unmatched detections).
fn match_detections(list: &DetectionList, gt: &[Junction]) -> (Vec<bool>, usize) {
    let mut used = vec![false; gt.len()];
    let mut false_positives = 0;
    for d in list.as_slice() {
        let best = gt
            .iter()
            .enumerate()
            .filter(|(j, _)| !used[*j])
            .map(|(j, g)| (j, iou(&d.bbox, &g.bbox)))
            .filter(|(_, v)| *v >= MATCH_IOU)
            .max_by(|a, b| a.1.total_cmp(&b.1));
        match best {
            Some((j, _)) => used[j] = true,
            None => false_positives += 1,
        }
    }
    (used, false_positives)
}

/// The detections of a frame must find every clearly visible junction and put almost none where
/// there is no junction.
fn assert_matches_truth(frame: &str, list: &DetectionList) {
    let gt = truth(frame);
    assert!(!gt.is_empty(), "{frame} has labeled junctions");
    assert_eq!(list.validate(), Ok(()));
    let (matched, false_positives) = match_detections(list, &gt);
    let report = format!("{frame}: truth {gt:?}\ndetections {:?}", list.as_slice());
    for (g, m) in gt.iter().zip(&matched) {
        if g.occlusion_fraction < 0.25 {
            assert!(
                m,
                "visible junction {:?} not detected at IoU >= {MATCH_IOU}\n{report}",
                g.bbox
            );
        }
    }
    let recall = matched.iter().filter(|m| **m).count() as f64 / gt.len() as f64;
    assert!(recall >= 0.6, "recall {recall:.2}\n{report}");
    // A detection that misses IoU 0.5 is still on a junction when it overlaps one: heavily
    // occluded junctions get boxes around their visible part. Strays overlap none at all.
    let strays = list
        .as_slice()
        .iter()
        .filter(|d| gt.iter().all(|g| iou(&d.bbox, &g.bbox) < 0.1))
        .count();
    assert!(
        strays <= 1,
        "{strays} detections on no junction ({false_positives} below IoU {MATCH_IOU})\n{report}"
    );
}

#[test]
fn the_shipped_model_finds_the_ground_truth_junctions() {
    let params = PostprocessParams {
        confidence_threshold: 0.25,
        nms_iou_threshold: 0.45,
    };
    let mut det = open_model(&model(), params, 2).expect("shipped model and ONNX Runtime load");
    for frame in FRAMES {
        let (px, w, h) = rgb(frame);
        let mut list = DetectionList::default();
        det.detect_rgb(&px, w, h, &mut list).expect("detect");
        assert_matches_truth(frame, &list);
    }
}

/// Parity with ultralytics' own ONNX predictor (tools/train-detector/reference.py wrote the
/// reference with the same model and thresholds): same boxes within 1 px, confidences within 1e-3.
#[test]
fn detections_equal_ultralytics_onnx_predictor() {
    let text = std::fs::read_to_string(data("reference.json")).expect("reference.json");
    let reference: serde_json::Value = serde_json::from_str(&text).expect("reference JSON");
    let num = |v: &serde_json::Value| v.as_f64().expect("number") as f32;
    let params = PostprocessParams {
        confidence_threshold: num(&reference["conf"]),
        nms_iou_threshold: num(&reference["iou"]),
    };
    let mut det = open_model(&model(), params, 2).expect("model loads");
    let frames = reference["frames"].as_object().expect("frames");
    assert!(frames.len() >= FRAMES.len(), "reference covers the test frames");
    for (frame, want) in frames {
        let want = want.as_array().expect("detections");
        let (px, w, h) = rgb(frame);
        let mut list = DetectionList::default();
        det.detect_rgb(&px, w, h, &mut list).expect("detect");
        let got = list.as_slice();
        assert_eq!(got.len(), want.len(), "{frame}: count; got {got:?}");
        let mut used = vec![false; got.len()];
        for r in want {
            let b: Vec<f32> = r["box"].as_array().expect("box").iter().map(num).collect();
            let conf = num(&r["confidence"]);
            let hit = got.iter().enumerate().position(|(i, d)| {
                !used[i]
                    && (d.bbox.x_min_px - b[0]).abs() <= 1.0
                    && (d.bbox.y_min_px - b[1]).abs() <= 1.0
                    && (d.bbox.x_max_px - b[2]).abs() <= 1.0
                    && (d.bbox.y_max_px - b[3]).abs() <= 1.0
                    && (d.confidence - conf).abs() <= 1e-3
            });
            match hit {
                Some(i) => used[i] = true,
                None => panic!("{frame}: ultralytics detection {b:?} @ {conf} has no twin in {got:?}"),
            }
        }
    }
}

fn header(sequence: u64, w: u32, h: u32) -> FrameHeader {
    FrameHeader {
        format_version: FORMAT_VERSION,
        flags: FRAME_FLAG_DEPTH_ALIGNED,
        sequence,
        capture_time_ns: pepper_shared_types::time::monotonic_ns(),
        device_time_ns: 0,
        publish_time_ns: 0,
        color_width: w,
        color_height: h,
        depth_width: w,
        depth_height: h,
        color_intrinsics: Intrinsics {
            fx_px: 918.6,
            fy_px: 916.0,
            cx_px: w as f64 / 2.0,
            cy_px: h as f64 / 2.0,
            coeffs: [0.0; 5],
            model: DistortionModel::InverseBrownConrady as u32,
            _pad: 0,
        },
        depth_scale_m: 0.001,
        base_T_camera: pepper_shared_types::IDENTITY_TRANSFORM,
    }
}

fn stage_config(test: &str, ns: &str, model: &Path, input_size_px: u32) -> String {
    let cfg = format!(
        r#"
[ipc]
namespace = "{ns}"
[inference]
model_path = "{}"
input_size_px = {input_size_px}
intra_op_threads = 2
[supervisor]
heartbeat_period_ms = 100
"#,
        model.display()
    );
    write_config(test, &cfg).display().to_string()
}

/// Publishes frames until `done` says enough lists came back; returns them by sequence.
fn exchange(
    ns: &str,
    cfg: &str,
    frame_for: impl Fn(u64) -> (Vec<u8>, u32, u32),
    done: impl Fn(&std::collections::BTreeMap<u64, DetectionList>) -> bool,
) -> std::collections::BTreeMap<u64, DetectionList> {
    let node = create_named_node("inference-test").expect("node");
    let (_, w, h) = frame_for(0);
    let payload = (w * h * 3 + w * h * 2) as usize;
    let publisher = FramePublisher::new(&node, ns, payload).expect("frame publisher");
    let detections = MessageSubscriber::<DetectionList>::new(&node, &pepper_shared_types::detections(ns))
        .expect("subscriber");
    let mut stage = Spawned::stage("pepper-inference", Path::new(cfg));
    stage.wait_for("detector ready", GENEROUS, |l| l.contains("ready in"));
    let mut lists = std::collections::BTreeMap::new();
    let deadline = Instant::now() + GENEROUS;
    let mut sequence = 100u64;
    while !done(&lists) {
        assert!(
            Instant::now() < deadline,
            "not enough detection lists in time: {lists:?}"
        );
        let (px, fw, fh) = frame_for(sequence);
        let mut loan = publisher.loan().expect("loan");
        *loan.header_mut() = header(sequence, fw, fh);
        let p = loan.payload_mut();
        p[..px.len()].copy_from_slice(&px);
        p[px.len()..].fill(0);
        loan.send().expect("send");
        sequence += 1;
        let until = Instant::now() + Duration::from_millis(300);
        while Instant::now() < until {
            while let Some(list) = detections.receive().expect("receive") {
                assert!(
                    list.frame_sequence >= 100 && list.frame_sequence < sequence,
                    "{list:?}"
                );
                assert!(list.published_time_ns >= list.frame_capture_time_ns);
                assert_eq!(list.frame_flags, FRAME_FLAG_DEPTH_ALIGNED);
                assert_eq!(list.validate(), Ok(()));
                lists.insert(list.frame_sequence, list);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }
    stage.signal(nix::sys::signal::Signal::SIGTERM);
    assert!(stage.wait_exit(GENEROUS).success(), "exit 0 on SIGTERM");
    lists
}

/// The process path on a hand-built graph with a YOLOv8 signature whose one box scores the
/// mean of the input (tools/train-detector/make_fixture.py): white frames must come back with
/// that box in frame pixels, black ones with none, each list stamped with its frame's sequence.
#[test]
fn the_process_reads_each_frame_and_stamps_its_sequence() {
    let ns = unique_namespace("infproc");
    let cfg = stage_config("infproc", &ns, &data("fixture-yolov8-shape.onnx"), 416);
    let (w, h) = (1280u32, 720u32);
    let white = vec![255u8; (w * h * 3) as usize];
    let black = vec![0u8; (w * h * 3) as usize];
    let lists = exchange(
        &ns,
        &cfg,
        |seq| {
            (
                if seq % 2 == 0 {
                    white.clone()
                } else {
                    black.clone()
                },
                w,
                h,
            )
        },
        |l| l.keys().filter(|s| *s % 2 == 0).count() >= 2 && l.keys().filter(|s| *s % 2 == 1).count() >= 2,
    );
    // 1280x720 into 416x256: scale 0.325, 416x234 image, 11 gray (114) rows above and below.
    let pad = 114.0f32 / 255.0;
    let mean = (234.0 + 22.0 * pad) / 256.0;
    for (seq, list) in &lists {
        if seq % 2 == 1 {
            assert_eq!(list.count, 0, "black frame {seq}: {list:?}");
            continue;
        }
        assert_eq!(list.count, 1, "white frame {seq}: {list:?}");
        let d = list.as_slice()[0];
        assert!((d.confidence - mean).abs() < 1e-3, "{d:?} vs mean {mean}");
        let want = [188.0 / 0.325, 107.0 / 0.325, 228.0 / 0.325, 127.0 / 0.325];
        let got = [d.bbox.x_min_px, d.bbox.y_min_px, d.bbox.x_max_px, d.bbox.y_max_px];
        for (g, w) in got.iter().zip(want) {
            assert!((g - w).abs() < 0.5, "box {got:?} vs {want:?}");
        }
    }
}

/// The shipped model in the running process, on rendered frames with known truth.
#[test]
fn the_process_detects_the_ground_truth_junctions_with_the_shipped_model() {
    let ns = unique_namespace("infmodel");
    let cfg = stage_config("infmodel", &ns, &model(), 320);
    let frames: Vec<(Vec<u8>, u32, u32)> = FRAMES.iter().map(|f| rgb(f)).collect();
    let lists = exchange(
        &ns,
        &cfg,
        |seq| frames[(seq % 2) as usize].clone(),
        |l| l.keys().any(|s| s % 2 == 0) && l.keys().any(|s| s % 2 == 1),
    );
    for (seq, list) in &lists {
        assert_matches_truth(FRAMES[(seq % 2) as usize], list);
    }
}

fn expect_startup_failure(test: &str, cfg_extra: &str, must_contain: &[&str]) {
    let ns = unique_namespace(test);
    let cfg = write_config(test, &format!("[ipc]\nnamespace = \"{ns}\"\n{cfg_extra}"));
    let mut stage = Spawned::stage("pepper-inference", &cfg);
    let status = stage.wait_end();
    let all = stage.seen.join("\n");
    assert_eq!(status.code(), Some(1), "{all}");
    for s in must_contain {
        assert!(all.contains(s), "missing {s:?} in: {all}");
    }
}

#[test]
fn a_missing_model_stops_the_stage_with_the_path_and_the_fix() {
    expect_startup_failure(
        "infnomodel",
        "[inference]\nmodel_path = \"models/no-such-model.onnx\"\n",
        &["no-such-model.onnx", "not found", "train"],
    );
}

#[test]
fn a_file_that_is_not_a_model_stops_the_stage() {
    let bogus = std::env::temp_dir().join(format!("pepper-bogus-{}.onnx", std::process::id()));
    std::fs::write(&bogus, b"definitely not protobuf").expect("file");
    expect_startup_failure(
        "infbogus",
        &format!("[inference]\nmodel_path = \"{}\"\n", bogus.display()),
        &["pepper-bogus", "ONNX"],
    );
    std::fs::remove_file(&bogus).ok();
}

#[test]
fn a_missing_onnx_runtime_library_stops_the_stage() {
    expect_startup_failure(
        "infnoort",
        "[inference]\nonnxruntime_path = \"/nonexistent/libonnxruntime.so.1.31.1\"\n",
        &["/nonexistent/libonnxruntime.so.1.31.1", "does not exist"],
    );
}
