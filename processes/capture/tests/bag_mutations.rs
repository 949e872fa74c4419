//! Damaged recordings through the `bag` backend, in process: librealsense parses the rosbag
//! (C++, so libFuzzer cannot guide it; docs/fuzzing.md), capture takes the profile,
//! intrinsics and buffers. A copy of the committed fixture with bytes overwritten (mostly in
//! the bag's header, connection and index records at both ends), a stretch zeroed, or the
//! file cut short must either be refused with a message, or play frames of the size and with
//! the intrinsics it declares: never a panic, never a profile that every consumer would
//! reject. `PEPPER_FUZZ_CASES=N` runs N cases (CI: 12).
#![cfg(feature = "realsense")]

use pepper_capture::realsense::RealsenseSource;
use pepper_capture::{CaptureError, FrameSource};
use pepper_config::{CameraBackend, CameraConfig};
use proptest::prelude::*;
use proptest::test_runner::{Config, TestRunner};
use std::path::PathBuf;

fn fixture() -> Vec<u8> {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/sim-d435i.bag");
    std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// Where an edit lands: the first or last 64 KiB (records librealsense reads to open the bag)
/// or anywhere.
fn position(len: usize, region: u8, offset: u32) -> usize {
    let edge = 64 * 1024usize;
    match region % 3 {
        0 => offset as usize % edge.min(len),
        1 => len - 1 - offset as usize % edge.min(len),
        _ => offset as usize % len,
    }
}

fn damage(bag: &[u8], kind: u8, edits: &[(u8, u32, u8)]) -> Vec<u8> {
    let mut v = bag.to_vec();
    match kind % 4 {
        0 | 1 => {
            for &(region, offset, byte) in edits {
                let at = position(v.len(), region, offset);
                v[at] = byte;
            }
        }
        2 => {
            let &(region, offset, n) = &edits[0];
            let at = position(v.len(), region, offset);
            let end = (at + 16 * usize::from(n) + 1).min(v.len());
            v[at..end].fill(0);
        }
        _ => {
            let &(region, offset, _) = &edits[0];
            v.truncate(position(v.len(), region, offset));
        }
    }
    v
}

fn play(path: &std::path::Path) -> Result<usize, CaptureError> {
    let cfg = CameraConfig {
        backend: CameraBackend::Bag,
        bag_path: Some(path.to_path_buf()),
        max_frames: 3,
        ..CameraConfig::default()
    };
    let mut src = RealsenseSource::open(&cfg)?;
    let p = src.profile();
    assert!(
        p.width > 0 && p.height > 0 && p.width <= 4096 && p.height <= 4096,
        "a recording opened with a {}x{} profile",
        p.width,
        p.height
    );
    assert_eq!(
        p.intrinsics.validate(p.width, p.height),
        Ok(()),
        "a recording opened with intrinsics every consumer rejects: {:?}",
        p.intrinsics
    );
    let mut color = vec![0u8; p.width as usize * p.height as usize * 3];
    let mut depth = vec![0u8; p.width as usize * p.height as usize * 2];
    let mut frames = 0;
    loop {
        match src.next_frame(&mut color, &mut depth) {
            Ok(_) => frames += 1,
            Err(CaptureError::EndOfStream) => return Ok(frames),
            Err(e) => {
                assert!(!e.to_string().is_empty());
                return Ok(frames);
            }
        }
    }
}

#[test]
fn damaged_recordings_are_refused_or_played_within_their_declared_profile() {
    let bag = fixture();
    let cases = std::env::var("PEPPER_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(12);
    let dir = std::env::temp_dir().join(format!("pepper-bag-mutations-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let path = dir.join("damaged.bag");
    let (refused, played) = (std::cell::Cell::new(0u32), std::cell::Cell::new(0u32));
    let mut runner = TestRunner::new(Config {
        cases,
        failure_persistence: None,
        ..Config::default()
    });
    let strategy = (
        any::<u8>(),
        proptest::collection::vec((any::<u8>(), any::<u32>(), any::<u8>()), 1..24),
    );
    let result = runner.run(&strategy, |(kind, edits)| {
        std::fs::write(&path, damage(&bag, kind, &edits)).expect("write the damaged copy");
        match play(&path) {
            Ok(_) => played.set(played.get() + 1),
            Err(e) => {
                assert!(!e.to_string().is_empty());
                refused.set(refused.get() + 1);
            }
        }
        Ok(())
    });
    let _ = std::fs::remove_dir_all(&dir);
    result.unwrap_or_else(|e| panic!("{e}"));
    let (refused, played) = (refused.get(), played.get());
    eprintln!("damaged recordings: {refused} refused, {played} opened and played");
    assert!(refused + played >= cases);
}
