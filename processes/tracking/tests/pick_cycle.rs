//! A whole pick cycle replayed through the tracking stage: frames from the observation pose,
//! the arm moving (flagged), frames stopped at the approach point, at the gripping point and
//! at the basket, and back home. Each frame carries its camera pose, detections of the
//! junctions the camera sees (projected), and a depth plane with the junctions' patches.
//!
//! The default preset (`state_frame = "base"`) must give every fruit the id it had before the
//! cycle; the paper's image-plane preset, which this replaces, loses them.

use pepper_config::{TrackingConfig, TrackingPreset};
use pepper_shared_types::{
    Detection, DetectionList, FrameHeader, Intrinsics, PixelBox, TrackList, FRAME_FLAG_ARM_IN_MOTION,
    FRAME_FLAG_DEPTH_ALIGNED, FRAME_FLAG_POSE_VALID, TRACK_FLAG_HAS_BASE_POINT,
};
use pepper_tracking::camera::project_point_px;
use pepper_tracking::stage::{depth_input, TrackingStage};
use pepper_tracking::view::Pose;

const W: u32 = 640;
const H: u32 = 480;
/// Junction box side, mm (calyx and the top of the pericarp).
const BOX_MM: f64 = 30.0;

fn intrinsics() -> Intrinsics {
    Intrinsics::pinhole([600.0, 600.0], [320.0, 240.0])
}

/// Junctions in the base frame, mm: the camera at home looks along +y from (0, 0, 500).
const FRUIT: [[f64; 3]; 4] = [
    [0.0, 450.0, 500.0],
    [60.0, 500.0, 470.0],
    [-130.0, 520.0, 540.0],
    [140.0, 560.0, 430.0],
];

struct Frame {
    header: FrameHeader,
    list: DetectionList,
    /// The fruit of each detection.
    fruit: Vec<usize>,
    depth: Vec<u8>,
}

/// Renders what the camera at `pose` sees of the fruit in `present` (`detected`: those the
/// detector reports), with a small sway `t` (frames).
fn render(seq: u64, pose: &Pose, present: &[usize], detected: &[usize], t: f64, moving: bool) -> Frame {
    let camera_T_base = pose.inverse();
    let k = intrinsics();
    let mut depth_mm = vec![1500u16; (W * H) as usize];
    let mut list = DetectionList {
        frame_sequence: seq,
        frame_capture_time_ns: 1000 + seq,
        ..Default::default()
    };
    let mut fruit = Vec::new();
    for &i in present {
        let sway = [3.0 * (t / 17.0 + i as f64).sin(), 0.0, 2.0 * (t / 23.0).cos()];
        let base = [FRUIT[i][0] + sway[0], FRUIT[i][1], FRUIT[i][2] + sway[2]];
        let c = camera_T_base.apply(base);
        if c[2] < 100.0 {
            continue;
        }
        let Some(px) = project_point_px(&k, c) else {
            continue;
        };
        let half = 0.5 * BOX_MM * 600.0 / c[2];
        // The patch: the surface at the junction's depth (no offset in this scene).
        for y in (px[1] - half).max(0.0) as u32..((px[1] + half).max(0.0) as u32).min(H) {
            for x in (px[0] - half).max(0.0) as u32..((px[0] + half).max(0.0) as u32).min(W) {
                let d = &mut depth_mm[(y * W + x) as usize];
                *d = (*d).min(c[2].round() as u16);
            }
        }
        let inside = px[0] > 0.0 && px[1] > 0.0 && px[0] < W as f64 && px[1] < H as f64;
        if detected.contains(&i) && inside {
            list.push(Detection {
                bbox: PixelBox::around(px, [half, half]),
                confidence: 0.9,
                class_id: 0,
            });
            fruit.push(i);
        }
    }
    let header = FrameHeader {
        flags: FRAME_FLAG_DEPTH_ALIGNED
            | FRAME_FLAG_POSE_VALID
            | if moving { FRAME_FLAG_ARM_IN_MOTION } else { 0 },
        sequence: seq,
        capture_time_ns: 1000 + seq,
        color_width: W,
        color_height: H,
        depth_width: W,
        depth_height: H,
        color_intrinsics: k,
        depth_scale_m: 0.001,
        base_T_camera: pose.to_transform(),
        ..Default::default()
    };
    list.frame_flags = header.flags;
    Frame {
        header,
        list,
        fruit,
        depth: depth_mm.iter().flat_map(|d| d.to_le_bytes()).collect(),
    }
}

/// One phase of the cycle: `frames` frames stopped at `pose`, after `moving` frames of motion
/// from the previous pose.
struct Phase {
    pose: Pose,
    frames: u64,
    present: Vec<usize>,
    detected: Vec<usize>,
}

/// Replays the phases; returns, per phase, the id each fruit's detection got in the phase's
/// last frame (fruit index -> id), and the last list.
fn replay(cfg: &TrackingConfig, phases: &[Phase]) -> (Vec<Vec<(usize, u64)>>, TrackList) {
    let mut stage = TrackingStage::new(cfg, 7).expect("valid config");
    let mut out = TrackList::default();
    let mut seq = 0u64;
    let mut prev: Option<Pose> = None;
    let mut ids = Vec::new();
    for ph in phases {
        if let Some(from) = prev {
            // 8 frames of arm motion between the poses: the tracker must not step.
            for k in 1..=8 {
                seq += 1;
                let a = k as f64 / 9.0;
                let mid = Pose {
                    rotation: if a < 0.5 { from.rotation } else { ph.pose.rotation },
                    translation_mm: from.translation_mm * (1.0 - a) + ph.pose.translation_mm * a,
                };
                let f = render(seq, &mid, &ph.present, &ph.present, seq as f64, true);
                let input = depth_input(&f.header, &f.depth).expect("depth");
                stage
                    .process(&f.list, Some((&f.header, input)), 0, &mut out)
                    .expect("suspended");
            }
        }
        let mut last = Vec::new();
        for _ in 0..ph.frames {
            seq += 1;
            let f = render(seq, &ph.pose, &ph.present, &ph.detected, seq as f64, false);
            let input = depth_input(&f.header, &f.depth).expect("depth");
            stage
                .process(&f.list, Some((&f.header, input)), 0, &mut out)
                .expect("tracked");
            assert_eq!(out.validate(), Ok(()));
            // Which track took which fruit's detection: the track whose box center is the
            // detection's.
            last.clear();
            for (d, &i) in f.list.as_slice().iter().zip(&f.fruit) {
                let c = d.bbox.center_px();
                if let Some(t) = out.as_slice().iter().find(|t| {
                    t.state == 0
                        && (t.center_filtered_px[0] - c[0]).abs() < 0.3 * d.bbox.width_px()
                        && (t.center_filtered_px[1] - c[1]).abs() < 0.3 * d.bbox.height_px()
                }) {
                    last.push((i, t.track_id));
                }
            }
        }
        ids.push(last);
        prev = Some(ph.pose);
    }
    (ids, out)
}

fn cycle() -> Vec<Phase> {
    let home = Pose::looking_along_y([0.0, 0.0, 500.0], 0.0);
    let all = vec![0, 1, 2, 3];
    let rest = vec![1, 2, 3];
    vec![
        // Observation: everything is seen and becomes stable.
        Phase {
            pose: home,
            frames: 40,
            present: all.clone(),
            detected: all.clone(),
        },
        // Approach point 250 mm along the axis to fruit 0: it fills the view; fruit 1 is in
        // the view but undetected from this close; the others are outside it.
        Phase {
            pose: Pose::looking_along_y([0.0, 250.0, 500.0], 0.0),
            frames: 25,
            present: all.clone(),
            detected: vec![0],
        },
        // Gripping point: everything is nearer than the depth range; nothing is detected.
        Phase {
            pose: Pose::looking_along_y([0.0, 390.0, 500.0], 0.0),
            frames: 25,
            present: all.clone(),
            detected: vec![],
        },
        // The basket, off to the side: no fruit in view. Fruit 0 is cut.
        Phase {
            pose: Pose::looking_along_y([400.0, 100.0, 400.0], -90.0),
            frames: 25,
            present: rest.clone(),
            detected: rest.clone(),
        },
        // Home again: the three left are seen again.
        Phase {
            pose: home,
            frames: 30,
            present: rest.clone(),
            detected: rest,
        },
    ]
}

#[test]
fn ids_survive_a_whole_pick_cycle() {
    let cfg = TrackingConfig::preset(TrackingPreset::Default);
    let (ids, last) = replay(&cfg, &cycle());
    let before: Vec<(usize, u64)> = ids[0].clone();
    assert_eq!(
        before.len(),
        4,
        "every fruit tracked at the observation pose: {ids:?}"
    );
    let id_of = |i: usize| before.iter().find(|(f, _)| *f == i).map(|x| x.1);
    // At the approach point the target keeps its id.
    assert_eq!(ids[1], vec![(0, id_of(0).expect("fruit 0"))], "{ids:?}");
    // Home again: the same ids for the fruit left, no new ones.
    let after = &ids[4];
    assert_eq!(after.len(), 3, "{ids:?}");
    for (i, id) in after {
        assert_eq!(Some(*id), id_of(*i), "fruit {i}: {ids:?}");
    }
    // The cut fruit's track was dropped once home saw it missing; no track was born for
    // nothing, and every track left carries a base-frame point at its fruit.
    let live: Vec<u64> = last.as_slice().iter().map(|t| t.track_id).collect();
    assert!(!live.contains(&id_of(0).expect("fruit 0")), "{live:?}");
    assert_eq!(live.len(), 3, "{live:?}");
    for t in last.as_slice() {
        assert!(t.flags & TRACK_FLAG_HAS_BASE_POINT != 0);
        let p = t.point_base_mm.map(f64::from);
        let near = FRUIT
            .iter()
            .map(|f| ((f[0] - p[0]).powi(2) + (f[1] - p[1]).powi(2) + (f[2] - p[2]).powi(2)).sqrt())
            .fold(f64::INFINITY, f64::min);
        assert!(near < 10.0, "{p:?} is {near} mm from the nearest junction");
    }
}

#[test]
fn the_papers_image_plane_tracks_lose_their_ids_in_the_same_cycle() {
    let cfg = TrackingConfig::preset(TrackingPreset::Paper);
    let (ids, _) = replay(&cfg, &cycle());
    assert_eq!(ids[0].len(), 4, "{ids:?}");
    let kept = ids[4]
        .iter()
        .filter(|(i, id)| ids[0].iter().any(|(j, b)| j == i && b == id))
        .count();
    assert!(kept < 3, "the paper's preset kept {kept} of 3: {ids:?}");
}

#[test]
fn a_second_look_from_another_viewpoint_keeps_the_ids() {
    let home = Pose::looking_along_y([0.0, 0.0, 500.0], 0.0);
    let all = vec![0, 1, 2, 3];
    let phases = [
        Phase {
            pose: home,
            frames: 30,
            present: all.clone(),
            detected: all.clone(),
        },
        // 120 mm to the side and turned 12 degrees back towards the plants.
        Phase {
            pose: Pose::looking_along_y([120.0, 30.0, 520.0], 12.0),
            frames: 20,
            present: all.clone(),
            detected: all.clone(),
        },
    ];
    let (ids, _) = replay(&TrackingConfig::preset(TrackingPreset::Default), &phases);
    let mut a = ids[0].clone();
    let mut b = ids[1].clone();
    a.sort_unstable();
    b.sort_unstable();
    assert_eq!(a.len(), 4, "{ids:?}");
    assert_eq!(a, b, "same fruit, same ids from the second viewpoint");
}
