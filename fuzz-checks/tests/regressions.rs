//! Inputs that once broke a decoder, found by the fuzz targets; each stays here with its fix
//! (docs/fuzzing.md, "Found and fixed").

use pepper_fuzz_checks::target;
use pepper_shared_types::{FrameHeader, FrameView};

fn run(name: &str, data: &[u8]) {
    (target(name).expect("known target").run)(data);
}

fn le(words: &[u32]) -> Vec<u8> {
    words.iter().flat_map(|w| w.to_le_bytes()).collect()
}

/// capture's row copy multiplied device sizes unchecked (overflow panic) and handed zero-byte
/// rows to `chunks_exact_mut(0)` (panic).
#[test]
fn bag_rows_with_overflowing_or_empty_geometry() {
    let mut huge = Vec::new();
    for tag in [0x80u8, 0x81, 0x82] {
        huge.push(tag);
        huge.extend(u32::MAX.to_le_bytes());
    }
    huge.extend([0, 1]);
    run("bag_rows", &huge);
    // stride 5, rows of 0 bytes, 2 rows, 16-byte destination, 16 source bytes.
    let mut empty_rows = vec![5u8, 0, 2, 16, 0];
    empty_rows.extend([7u8; 16]);
    run("bag_rows", &empty_rows);
}

/// `FrameHeader::payload_bytes` of a hostile header overflowed (u32 sides multiplied in usize).
#[test]
fn frame_header_with_sides_of_u32_max() {
    let h = FrameHeader {
        color_width: u32::MAX,
        color_height: u32::MAX,
        depth_width: u32::MAX,
        depth_height: u32::MAX,
        ..Default::default()
    };
    assert_eq!(h.payload_bytes(), usize::MAX);
    assert!(FrameView::new(&h, &[0u8; 16]).is_err());
    let mut data = vec![1u8];
    data.extend_from_slice(bytemuck::bytes_of(&h));
    run("frame_view", &data);
}

/// A model output with a negative box width made the published detection list invalid as a
/// whole (min > max), so tracking dropped every detection of the frame.
#[test]
fn model_output_with_a_negative_width() {
    // 1 class, 1 anchor, a 640x640 frame into a 640x640 input, threshold 0.25, NMS 0.45.
    let mut data = vec![0u8, 0];
    data.extend(639u16.to_le_bytes());
    data.extend(639u16.to_le_bytes());
    data.extend([19u8, 19, 64, 115]);
    // cx 100, cy 100, w -20, h 10, score 0.9 (odd bit patterns: taken as raw floats).
    data.extend(le(&[
        0x42C8_0001,
        0x42C8_0001,
        0xC1A0_0001,
        0x4120_0001,
        0x3F66_6667,
    ]));
    run("model_output", &data);
}
