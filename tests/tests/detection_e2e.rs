//! `pepper run` with `config/sim.toml` detects the simulated fruit: sim, capture and inference
//! as processes, the committed detector, and the detections scored frame by frame against the
//! ground truth capture writes beside the run (never read by the pipeline).

use pepper_shared_types::ipc::{create_named_node, init_logging, MessageSubscriber};
use pepper_shared_types::DetectionList;
use pepper_test_fixture::*;
use std::collections::HashMap;
use std::time::{Duration, Instant};

/// Lists scored per run.
const LISTS: usize = 40;

fn iou(a: [f64; 4], b: [f64; 4]) -> f64 {
    let iw = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let ih = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = iw * ih;
    let area = |r: [f64; 4]| (r[2] - r[0]) * (r[3] - r[1]);
    inter / (area(a) + area(b) - inter)
}

#[test]
fn the_running_graph_detects_the_visible_unoccluded_junctions() {
    init_logging();
    let ns = unique_namespace("detecte2e");
    let dir = fresh_temp_dir("detect-e2e");
    // No planning or hwio: the arm stays at the initial pose and the view stays put.
    let cfg_path = ShippedConfig::with_namespace(&ns, &dir)
        .set("supervisor", "stages", vec!["sim", "capture", "inference"])
        .set("supervisor", "startup_timeout_ms", 60_000i64)
        .write_in(&dir);

    let node = create_named_node("detecte2etest").expect("node");
    let detections =
        MessageSubscriber::<DetectionList>::new(&node, &pepper_shared_types::services::detections(&ns))
            .expect("detections");
    let mut run = Spawned::pepper_run(&cfg_path);
    run.wait_for_text("all stages healthy", "stages healthy");
    let mut lists: HashMap<u64, Vec<[f64; 4]>> = HashMap::new();
    let deadline = Instant::now() + GENEROUS;
    while lists.len() < LISTS && Instant::now() < deadline {
        let _ = detections.wait(Duration::from_millis(200));
        while let Ok(Some(l)) = detections.receive() {
            let boxes = l.as_slice().iter().map(|d| {
                let b = d.bbox;
                [b.x_min_px, b.y_min_px, b.x_max_px, b.y_max_px].map(f64::from)
            });
            lists.insert(l.frame_sequence, boxes.collect());
        }
        while run.try_line().is_some() {}
    }
    let status = run.stop_with(nix::sys::signal::Signal::SIGINT);
    assert!(
        lists.len() >= LISTS,
        "only {} detection lists arrived",
        lists.len()
    );

    // Every unoccluded junction fully in the image, in every scored frame.
    let truth = std::fs::read_to_string(dir.join("truth.jsonl")).expect("ground truth");
    let (mut visible, mut found, mut detections_seen, mut true_positives) = (0u32, 0u32, 0usize, 0usize);
    for line in truth.lines() {
        let v: serde_json::Value = serde_json::from_str(line).expect("truth line");
        let seq = v["sequence"].as_u64().expect("sequence");
        let Some(boxes) = lists.get(&seq) else { continue };
        if v["world_state"] != true {
            continue;
        }
        let fruits = v["truth"]["fruits"].as_array().expect("fruits");
        let truth_boxes: Vec<([f64; 4], bool)> = fruits
            .iter()
            .map(|f| {
                let b: Vec<f64> = f["box_px"]
                    .as_array()
                    .expect("box")
                    .iter()
                    .filter_map(|x| x.as_f64())
                    .collect();
                let easy = f["occlusion_level"] == "none" && f["in_image_fraction"].as_f64() == Some(1.0);
                ([b[0], b[1], b[2], b[3]], easy)
            })
            .collect();
        for (b, easy) in &truth_boxes {
            if *easy {
                visible += 1;
                found += u32::from(boxes.iter().any(|d| iou(*d, *b) >= 0.5));
            }
        }
        detections_seen += boxes.len();
        true_positives += boxes
            .iter()
            .filter(|d| truth_boxes.iter().any(|(b, _)| iou(**d, *b) >= 0.5))
            .count();
    }
    assert!(visible >= 20, "too few unoccluded junctions scored ({visible})");
    let recall = f64::from(found) / f64::from(visible);
    let precision = true_positives as f64 / detections_seen.max(1) as f64;
    eprintln!("recall on unoccluded junctions {recall:.3} ({found}/{visible}); precision {precision:.3} ({true_positives}/{detections_seen})");
    assert!(
        recall >= RECALL_FLOOR,
        "recall {recall:.3} on unoccluded junctions"
    );
    assert!(precision >= PRECISION_FLOOR, "precision {precision:.3}");
    assert!(status.success(), "pepper run stops cleanly");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Floors well below what the shipped model measured here (docs/detector.md: recall 0.96,
/// precision 0.95 over 40 lists of the seed-1 field), so that a broken pipeline or model fails
/// and a loaded machine's timing does not.
const RECALL_FLOOR: f64 = 0.7;
const PRECISION_FLOOR: f64 = 0.7;
