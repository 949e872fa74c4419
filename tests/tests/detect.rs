//! `pepper detect`: the shipped model on a fresh `pepper sim dataset` split and on a recording,
//! label files in ultralytics' save_txt + save_conf format, AP50 by ultralytics' validation
//! method, and bad input (a corrupt image among good ones, a missing folder, a wrong model)
//! failing clearly while the other images still get their labels.

use pepper_inference::score::{parse_labels, score_label_dirs};
use pepper_test_fixture::*;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn pepper(args: &[&str]) -> Output {
    Command::new(bin_dir().join("pepper"))
        .args(args)
        .current_dir(repo_root())
        .output()
        .expect("run pepper")
}

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

fn summary(out: &Path) -> serde_json::Value {
    let s = std::fs::read_to_string(out.join("summary.json")).expect("summary.json");
    serde_json::from_str(&s).expect("summary JSON")
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

/// A fresh dataset (a seed the model never saw: it was trained on seed 7).
fn dataset(test: &str, images: u32, seed: u32) -> PathBuf {
    let dir = fresh_temp_dir(test).join("dataset");
    let o = pepper(&[
        "sim",
        "dataset",
        "--out",
        s(&dir),
        "--images",
        &images.to_string(),
        "--seed",
        &seed.to_string(),
    ]);
    assert!(o.status.success(), "pepper sim dataset failed: {}", text(&o));
    dir
}

#[test]
fn labels_of_a_fresh_test_split_score_like_the_model_card() {
    let ds = dataset("detect-ap", 60, 4242);
    let images = ds.join("images/test");
    let truth = ds.join("labels/test");
    let out = ds.parent().expect("parent").join("out");
    let o = pepper(&[
        "detect",
        "--images",
        s(&images),
        "--out",
        s(&out),
        "--conf",
        "0.001",
        "--iou",
        "0.7",
        "--truth",
        s(&truth),
        "--save-images",
    ]);
    assert!(o.status.success(), "pepper detect failed: {}", text(&o));
    let sum = summary(&out);
    let n_images = std::fs::read_dir(&images).expect("images").count();
    assert_eq!(n_images, 12, "60 images split 7:2:1 put 12 in test");
    assert_eq!(sum["images"], serde_json::json!(n_images));
    assert_eq!(sum["failed"], serde_json::json!(0));
    // One label file and one annotated image per image, lines `class cx cy w h conf` in [0, 1].
    let mut lines = 0;
    for entry in std::fs::read_dir(&images).expect("images").flatten() {
        let stem = entry
            .path()
            .file_stem()
            .and_then(|x| x.to_str())
            .expect("stem")
            .to_string();
        let label = out.join("labels").join(format!("{stem}.txt"));
        let body =
            std::fs::read_to_string(&label).unwrap_or_else(|_| panic!("no label file {}", label.display()));
        for line in body.lines() {
            let f: Vec<f64> = line.split(' ').map(|x| x.parse().expect("number")).collect();
            assert_eq!(f.len(), 6, "{line}");
            assert_eq!(f[0], 0.0, "one class");
            assert!(f[1..].iter().all(|v| (0.0..=1.0).contains(v)), "{line}");
            lines += 1;
        }
        let boxes = parse_labels(&body).expect("parse");
        assert!(
            boxes.windows(2).all(|w| w[0].confidence >= w[1].confidence),
            "most confident first"
        );
        assert!(
            out.join("images").join(format!("{stem}.jpg")).is_file(),
            "annotated image"
        );
    }
    assert!(lines > 0);
    // The AP50 the command printed is the scorer's on these folders.
    let ap: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("ap50.json")).expect("ap50.json"))
            .expect("json");
    let rescored = score_label_dirs(&truth, &out.join("labels")).expect("score");
    assert!((ap["map50"].as_f64().expect("map50") - rescored.map50).abs() < 1e-12);
    // The card: test mAP50 0.885 on the training render's 50 held-out images; a fresh split of
    // 12 images varies by several points, so this is a floor that a broken pipeline (wrong
    // letterbox, wrong normalisation, swapped axes) falls far below.
    assert!(
        rescored.map50 > 0.70,
        "AP50 {:.3} on a fresh split",
        rescored.map50
    );
    assert!(text(&o).contains("AP50"), "{}", text(&o));
}

#[test]
fn the_scorer_equals_ultralytics_on_committed_labels() {
    // Label files of `pepper detect` on a fresh split and ultralytics' own AP50 of them
    // (tools/train-detector/score_detect.py --write-fixture).
    let fx = repo_root().join("tests/data/inference/ap50");
    let expected: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(fx.join("expected.json")).expect("expected.json"))
            .expect("json");
    let want = expected["ultralytics_ap50"].as_f64().expect("ultralytics_ap50");
    let got = score_label_dirs(&fx.join("truth"), &fx.join("pred")).expect("score");
    assert_eq!(got.images as u64, expected["images"].as_u64().expect("images"));
    // Equal confidences (labels keep six digits) may be ranked differently: numpy's argsort is
    // not stable; that moves the AP by about 1e-5 here.
    assert!(
        (got.map50 - want).abs() < 1e-4,
        "Rust AP50 {} vs ultralytics {want}",
        got.map50
    );
}

#[test]
fn a_corrupt_image_among_good_ones_is_named_and_the_others_get_labels() {
    let dir = fresh_temp_dir("detect-bad");
    let images = dir.join("images");
    std::fs::create_dir_all(&images).expect("dir");
    for f in ["frame-a.png", "frame-b.png"] {
        std::fs::copy(repo_root().join("tests/data/inference").join(f), images.join(f)).expect("copy");
    }
    std::fs::write(images.join("broken.jpg"), b"\xff\xd8\xff\xe0 not really a jpeg").expect("write");
    let png = std::fs::read(images.join("frame-a.png")).expect("read");
    std::fs::write(images.join("truncated.png"), &png[..png.len() / 3]).expect("write");
    std::fs::write(images.join("notes.txt"), b"not an image, ignored").expect("write");
    let out = dir.join("out");
    let o = pepper(&["detect", "--images", s(&images), "--out", s(&out)]);
    assert_eq!(o.status.code(), Some(1), "some images failed: {}", text(&o));
    let t = text(&o);
    assert!(t.contains("broken.jpg") && t.contains("truncated.png"), "{t}");
    let sum = summary(&out);
    assert_eq!(
        (
            sum["images"].as_u64(),
            sum["processed"].as_u64(),
            sum["failed"].as_u64()
        ),
        (Some(4), Some(2), Some(2))
    );
    for stem in ["frame-a", "frame-b"] {
        let body = std::fs::read_to_string(out.join("labels").join(format!("{stem}.txt"))).expect("label");
        assert!(!body.is_empty(), "{stem} has junctions");
    }
    for stem in ["broken", "truncated"] {
        assert!(!out.join("labels").join(format!("{stem}.txt")).exists());
        let r = sum["results"]
            .as_array()
            .expect("results")
            .iter()
            .find(|r| r["stem"] == stem)
            .expect("result");
        assert!(r["error"].as_str().is_some_and(|e| !e.is_empty()), "{r}");
    }
}

#[test]
fn a_missing_folder_and_a_wrong_model_fail_before_any_image() {
    let dir = fresh_temp_dir("detect-input");
    let o = pepper(&[
        "detect",
        "--images",
        "/no/such/folder",
        "--out",
        s(&dir.join("o1")),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        text(&o).contains("/no/such/folder") && text(&o).contains("does not exist"),
        "{}",
        text(&o)
    );
    let images = dir.join("images");
    std::fs::create_dir_all(&images).expect("dir");
    std::fs::copy(
        repo_root().join("tests/data/inference/frame-a.png"),
        images.join("a.png"),
    )
    .expect("copy");
    let fake = dir.join("model.onnx");
    std::fs::write(&fake, b"this is not a model").expect("write");
    let o = pepper(&[
        "detect",
        "--images",
        s(&images),
        "--out",
        s(&dir.join("o2")),
        "--model",
        s(&fake),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o).contains("model.onnx"), "{}", text(&o));
    // Arguments out of range are refused before anything runs.
    let o = pepper(&[
        "detect",
        "--images",
        s(&images),
        "--out",
        s(&dir.join("o3")),
        "--conf",
        "1.5",
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o).contains("--conf"), "{}", text(&o));
}

#[cfg(feature = "realsense")]
#[test]
fn every_frame_of_a_recording_gets_a_label_file() {
    let bag = repo_root().join("tests/fixtures/sim-d435i.bag");
    let expect: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(repo_root().join("tests/fixtures/sim-d435i.bag.expect.json"))
            .expect("expect.json"),
    )
    .expect("json");
    let out = fresh_temp_dir("detect-bag").join("out");
    let o = pepper(&["detect", "--bag", s(&bag), "--out", s(&out)]);
    assert!(o.status.success(), "{}", text(&o));
    let sum = summary(&out);
    let frames = sum["images"].as_u64().expect("images");
    let recorded = expect["frames"]
        .as_array()
        .map(|f| f.len() as u64)
        .expect("frames");
    // librealsense's syncer may hold back the first frameset of a recording.
    assert!(
        frames >= recorded.saturating_sub(1) && frames <= recorded,
        "{frames} of {recorded} frames"
    );
    for i in 0..frames {
        assert!(
            out.join("labels").join(format!("sim-d435i_{i:06}.txt")).is_file(),
            "frame {i}"
        );
    }
    assert_eq!(sum["failed"], serde_json::json!(0));
}
