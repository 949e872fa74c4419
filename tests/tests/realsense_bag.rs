//! The RealSense path without a camera: a real `.bag` written by librealsense from simulator
//! frames (tests/fixtures/, tools/make-bag-fixture/) plays through `pepper-capture` into the
//! frame service with the recorded sizes, intrinsics and pixel values; bad recordings and an
//! absent camera fail clearly. Needs `--features pepper-integration-tests/realsense` (and the
//! capture binary built with `pepper-capture/realsense`): scripts/test.sh does both.
#![cfg(feature = "realsense")]

use pepper_shared_types::ipc::{create_named_node, FrameSubscriber};
use pepper_shared_types::{DistortionModel, FrameView, FRAME_FLAG_DEPTH_ALIGNED};
use pepper_test_fixture::{binary, repo_root, unique_namespace, write_config, Spawned, GENEROUS};
use std::time::{Duration, Instant};

const FIXTURE: &str = "tests/fixtures/sim-d435i.bag";

fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= *b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

fn bag_config(test: &str, ns: &str, bag: &str) -> std::path::PathBuf {
    write_config(
        test,
        &format!(
            "[ipc]\nnamespace = \"{ns}\"\n[camera]\nbackend = \"bag\"\nbag_path = \"{bag}\"\n\
             [supervisor]\nstages = [\"capture\"]\n"
        ),
    )
}

fn run_capture_expect_failure(test: &str, toml_path: &std::path::Path) -> String {
    let out = std::process::Command::new(binary("pepper-capture"))
        .arg("--config")
        .arg(toml_path)
        .current_dir(repo_root())
        .output()
        .expect("run pepper-capture");
    let text = String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr);
    assert_eq!(
        out.status.code(),
        Some(1),
        "{test}: must exit 1 with an error, got {text}"
    );
    text
}

#[test]
fn fixture_bag_plays_through_capture_with_recorded_sizes_intrinsics_and_pixels() {
    let root = repo_root();
    let bag = root.join(FIXTURE);
    let expect: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(root.join(format!("{FIXTURE}.expect.json"))).unwrap())
            .unwrap();
    let ns = unique_namespace("bagplay");
    let cfg = bag_config("bagplay", &ns, &bag.display().to_string());

    // Subscribe before capture starts so that no frame is missed.
    let node = create_named_node("bagtest").unwrap();
    let frames = FrameSubscriber::new(&node, &ns).unwrap();
    let mut capture = Spawned::stage("pepper-capture", &cfg);

    let (w, h) = (
        expect["width"].as_u64().unwrap() as u32,
        expect["height"].as_u64().unwrap() as u32,
    );
    let fps = expect["fps"].as_f64().unwrap();
    let recorded = expect["frames"].as_array().unwrap();
    let mut matched = std::collections::BTreeSet::new();
    let deadline = Instant::now() + GENEROUS;
    let mut ended = false;
    while Instant::now() < deadline && !(ended && matched.len() + 1 >= recorded.len()) {
        frames.wait(Duration::from_millis(100)).unwrap();
        while let Some(sample) = frames.receive().unwrap() {
            let view = FrameView::new(sample.user_header(), sample.payload()).expect("a valid frame");
            let hd = view.header;
            assert_eq!((hd.color_width, hd.color_height), (w, h));
            assert_eq!(
                (hd.depth_width, hd.depth_height),
                (w, h),
                "depth aligned to color"
            );
            assert!(hd.has_flag(FRAME_FLAG_DEPTH_ALIGNED));
            let k = hd.color_intrinsics;
            for (got, key) in [
                (k.fx_px, "fx"),
                (k.fy_px, "fy"),
                (k.cx_px, "ppx"),
                (k.cy_px, "ppy"),
            ] {
                let want = expect[key].as_f64().unwrap();
                assert!((got - want).abs() < 1e-3, "{key}: {got} vs recorded {want}");
            }
            assert_eq!(k.distortion_model(), Some(DistortionModel::BrownConrady));
            for (i, c) in expect["coeffs"].as_array().unwrap().iter().enumerate() {
                assert!((k.coeffs[i] - c.as_f64().unwrap()).abs() < 1e-5, "coeff {i}");
            }
            assert!((hd.depth_scale_m - expect["depth_scale"].as_f64().unwrap()).abs() < 1e-6);
            // The device timestamp says which recorded frame this is.
            let index = (hd.device_time_ns as f64 / 1e9 * fps).round() as usize;
            let want = &recorded[index];
            assert_eq!(
                fnv1a64(view.color_rgb8),
                want["color_fnv1a64"].as_u64().unwrap(),
                "color pixels of frame {index}"
            );
            assert_eq!(
                fnv1a64(view.depth_z16),
                want["depth_fnv1a64"].as_u64().unwrap(),
                "depth values of frame {index}"
            );
            matched.insert(index);
        }
        while let Some(line) = capture.try_line() {
            if line.contains("end of stream") {
                ended = true;
            }
        }
    }
    assert!(
        ended,
        "capture reports the end of the recording: {:?}",
        capture.seen
    );
    // librealsense's frame syncer may hold back the first frameset of a recording.
    assert!(
        matched.len() + 1 >= recorded.len(),
        "played {} of {} recorded frames: {matched:?}",
        matched.len(),
        recorded.len()
    );
    capture.signal(nix::sys::signal::Signal::SIGTERM);
    assert!(
        capture.wait_exit(GENEROUS).success(),
        "capture stops cleanly after the recording"
    );
}

#[test]
fn missing_and_corrupt_bags_and_an_absent_camera_fail_clearly() {
    let ns = unique_namespace("bagbad");
    let missing = bag_config("bagmissing", &ns, "/nonexistent/recording.bag");
    let text = run_capture_expect_failure("missing", &missing);
    assert!(text.contains("no such recording"), "{text}");

    let corrupt_path = std::env::temp_dir().join(format!("pepper-corrupt-{}.bag", std::process::id()));
    // The first half of a real recording: a truncated copy from the field.
    let real = std::fs::read(repo_root().join(FIXTURE)).unwrap();
    std::fs::write(&corrupt_path, &real[..real.len() / 2]).unwrap();
    let corrupt = bag_config("bagcorrupt", &ns, &corrupt_path.display().to_string());
    let text = run_capture_expect_failure("corrupt", &corrupt);
    assert!(text.contains("cannot be played"), "{text}");
    let _ = std::fs::remove_file(&corrupt_path);

    let live = write_config(
        "baglive",
        &format!("[ipc]\nnamespace = \"{ns}\"\n[camera]\nbackend = \"realsense\"\n[supervisor]\nstages = [\"capture\"]\n"),
    );
    let text = run_capture_expect_failure("absent camera", &live);
    assert!(text.contains("no RealSense camera is attached"), "{text}");
}
