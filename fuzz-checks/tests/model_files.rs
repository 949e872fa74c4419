//! Damaged model files through ONNX Runtime, in process: the protobuf is parsed by ONNX Runtime
//! (C++, outside libFuzzer's reach here; docs/fuzzing.md), then the detector checks what the
//! runtime reports. A copy of the shipped model cut short, or with bytes overwritten in the
//! protobuf's first 4 KiB or anywhere, must give a `DetectorError`, or a detector whose
//! signature passed validation and whose detections on a frame pass the consumers' check.
//! Needs ONNX Runtime from `scripts/setup.sh` (fails under CI without it).
//! `PEPPER_FUZZ_CASES=N` runs N cases (CI: 12).

use pepper_inference::detector::{Detector, DetectorOptions, Execution};
use pepper_inference::{runtime, PostprocessParams};
use pepper_shared_types::DetectionList;
use proptest::prelude::*;
use proptest::test_runner::{Config, TestRunner};
use std::path::PathBuf;

#[test]
fn damaged_models_are_refused_or_load_as_valid_detectors() {
    let bases = runtime::search_bases();
    let env = std::env::var("ORT_DYLIB_PATH").ok();
    let lib = runtime::locate(None, &bases, env.as_deref());
    let found = lib.as_ref().map(|_| ()).map_err(|e| e.to_string());
    if !pepper_test_fixture::prereq::require("damaged model files", found, "bash scripts/setup.sh") {
        return;
    }
    let rt = runtime::load(&lib.expect("checked above")).expect("ONNX Runtime loads");
    let model = pepper_test_fixture::repo_root().join("models/stem-yolov8n.onnx");
    let bytes = std::fs::read(&model).unwrap_or_else(|e| panic!("{}: {e}", model.display()));
    let cases = std::env::var("PEPPER_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(12);
    let dir = std::env::temp_dir().join(format!("pepper-model-mutations-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let path: PathBuf = dir.join("damaged.onnx");
    let options = DetectorOptions {
        model_path: path.clone(),
        params: PostprocessParams {
            confidence_threshold: 0.25,
            nms_iou_threshold: 0.45,
        },
        intra_op_threads: 1,
        execution: Execution::Cpu,
    };
    let (refused, loaded) = (std::cell::Cell::new(0u32), std::cell::Cell::new(0u32));
    let mut runner = TestRunner::new(Config {
        cases,
        failure_persistence: None,
        ..Config::default()
    });
    let edits = proptest::collection::vec((any::<bool>(), any::<u32>(), any::<u8>()), 1..16);
    let result = runner.run(&(any::<u8>(), any::<u32>(), edits), |(kind, cut, edits)| {
        let mut v = bytes.clone();
        if kind.is_multiple_of(3) {
            v.truncate(cut as usize % v.len());
        } else {
            for (head, at, b) in edits {
                let i = if head {
                    at as usize % 4096
                } else {
                    at as usize % v.len()
                };
                v[i] = b;
            }
        }
        std::fs::write(&path, &v).expect("write the damaged copy");
        match Detector::new(&rt, &options) {
            Err(e) => {
                assert!(
                    e.to_string().contains("damaged.onnx"),
                    "the error names the file: {e}"
                );
                refused.set(refused.get() + 1);
            }
            Ok(mut d) => {
                let info = d.info().clone();
                assert!(
                    info.input_width_px.is_multiple_of(32) && info.input_height_px.is_multiple_of(32),
                    "{info:?}"
                );
                // A frame through the damaged weights: an error, or detections that validate.
                let (w, h) = (64u32, 48u32);
                let rgb: Vec<u8> = (0..w * h * 3).map(|i| (i * 7 % 251) as u8).collect();
                let mut list = DetectionList::default();
                if d.detect_rgb(&rgb, w, h, &mut list).is_ok() {
                    assert_eq!(list.validate(), Ok(()), "{:?}", list.as_slice());
                }
                loaded.set(loaded.get() + 1);
            }
        }
        Ok(())
    });
    let _ = std::fs::remove_dir_all(&dir);
    result.unwrap_or_else(|e| panic!("{e}"));
    eprintln!(
        "damaged models: {} refused, {} loaded and ran",
        refused.get(),
        loaded.get()
    );
}
