use super::*;
use pepper_config::TrackingPreset;

pub(crate) fn det(cx: f32, cy: f32, w: f32, h: f32) -> Detection {
    Detection {
        bbox: PixelBox {
            x_min_px: cx - w / 2.0,
            y_min_px: cy - h / 2.0,
            x_max_px: cx + w / 2.0,
            y_max_px: cy + h / 2.0,
        },
        confidence: 0.9,
        class_id: 0,
    }
}

/// Two 40 px boxes 200 px apart.
fn two_boxes() -> [Detection; 2] {
    [det(100.0, 100.0, 40.0, 40.0), det(300.0, 100.0, 40.0, 40.0)]
}

fn tracker(preset: TrackingPreset) -> Tracker {
    Tracker::new(&TrackingConfig::preset(preset), 3).expect("valid")
}

#[test]
fn detections_start_tracks_with_epoch_ids() {
    let mut t = tracker(TrackingPreset::Paper);
    let st = t.step(&two_boxes(), 1.0, None).expect("step");
    assert_eq!(st.born, 2);
    let ids: Vec<u64> = t.tracks().iter().map(|x| x.id).collect();
    assert_eq!(ids, vec![(3u64 << 32) | 1, (3u64 << 32) | 2]);
    assert!(t
        .tracks()
        .iter()
        .all(|x| x.state == TrackState::Tracked && x.age_frames == 1));
}

#[test]
fn static_targets_keep_their_ids() {
    for preset in TrackingPreset::ALL {
        let mut t = tracker(preset);
        for _ in 0..50 {
            let st = t.step(&two_boxes(), 1.0, None).expect("step");
            assert_eq!(st.born + st.matched, 2);
        }
        assert_eq!(t.tracks().len(), 2, "{preset}");
        assert!(t.tracks().iter().all(|x| x.hits == 50 && x.age_frames == 50));
    }
}

#[test]
fn unmatched_tracks_coast_then_drop() {
    let mut cfg = TrackingConfig::preset(TrackingPreset::Paper);
    cfg.max_frames_missing = 3;
    let mut t = Tracker::new(&cfg, 0).expect("valid");
    // Constant velocity of 2 px per frame, then the detection disappears.
    for k in 0..20 {
        t.step(&[det(100.0 + 2.0 * k as f32, 100.0, 40.0, 40.0)], 1.0, None)
            .expect("step");
    }
    let x_before = t.tracks()[0].kf.center_px()[0];
    for missing in 1..=3 {
        let st = t.step(&[], 1.0, None).expect("step");
        assert_eq!(st.dropped, 0);
        let tr = &t.tracks()[0];
        assert_eq!(tr.state, TrackState::Missing);
        assert_eq!(tr.frames_missing, missing);
        // Predict only: it keeps moving with its velocity.
        let x = tr.kf.center_px()[0];
        assert!(
            (x - x_before - 2.0 * missing as f64).abs() < 0.5,
            "{x} vs {x_before}"
        );
    }
    let st = t.step(&[], 1.0, None).expect("step");
    assert_eq!(st.dropped, 1);
    assert!(t.tracks().is_empty());
}

#[test]
fn a_coasting_track_is_recovered_by_its_prediction() {
    let mut t = tracker(TrackingPreset::Default);
    for k in 0..20 {
        t.step(&[det(100.0 + 3.0 * k as f32, 100.0, 40.0, 40.0)], 1.0, None)
            .expect("step");
    }
    for _ in 0..3 {
        t.step(&[], 1.0, None).expect("step");
    }
    let st = t
        .step(&[det(100.0 + 3.0 * 23.0, 100.0, 40.0, 40.0)], 1.0, None)
        .expect("step");
    assert_eq!((st.matched, st.born), (1, 0));
    assert_eq!(t.tracks()[0].id, (3u64 << 32) | 1);
}

#[test]
fn gates_make_pairs_infeasible() {
    // A jump that keeps IoU >= 0.5 but is far outside the paper's R = 1 px^2 gate.
    let mut t = tracker(TrackingPreset::Paper);
    for _ in 0..30 {
        t.step(&[det(100.0, 100.0, 40.0, 40.0)], 1.0, None).expect("step");
    }
    let st = t.step(&[det(106.0, 100.0, 40.0, 40.0)], 1.0, None).expect("step");
    assert_eq!((st.matched, st.born), (0, 1), "Mahalanobis gate");
    // The same jump is accepted by IoU alone ...
    let mut cfg = TrackingConfig::preset(TrackingPreset::Paper);
    cfg.iou_only = true;
    let mut t = Tracker::new(&cfg, 0).expect("valid");
    for _ in 0..30 {
        t.step(&[det(100.0, 100.0, 40.0, 40.0)], 1.0, None).expect("step");
    }
    let st = t.step(&[det(106.0, 100.0, 40.0, 40.0)], 1.0, None).expect("step");
    assert_eq!((st.matched, st.born), (1, 0));
    // ... and by the default preset, whose noise scales with the 40 px box.
    let mut t = tracker(TrackingPreset::Default);
    for _ in 0..30 {
        t.step(&[det(100.0, 100.0, 40.0, 40.0)], 1.0, None).expect("step");
    }
    let st = t.step(&[det(106.0, 100.0, 40.0, 40.0)], 1.0, None).expect("step");
    assert_eq!((st.matched, st.born), (1, 0));
    // IoU below the gate is infeasible in every mode: 40 px box moved by 26 px, IoU 0.2.
    let st = t.step(&[det(132.0, 100.0, 40.0, 40.0)], 1.0, None).expect("step");
    assert_eq!((st.matched, st.born), (0, 1));
}

#[test]
fn fused_cost_prefers_the_detection_the_motion_predicts() {
    // Two candidate detections with equal IoU against the last box; the track moves right,
    // so the fused cost must take the one ahead of it.
    let mut cfg = TrackingConfig::preset(TrackingPreset::Default);
    cfg.iou_box = IouBox::Last;
    let mut t = Tracker::new(&cfg, 0).expect("valid");
    for k in 0..30 {
        t.step(&[det(100.0 + 2.0 * k as f32, 100.0, 40.0, 40.0)], 1.0, None)
            .expect("step");
    }
    let x = t.tracks()[0].bbox().center_px()[0];
    let ahead = det(x + 4.0, 100.0, 40.0, 40.0);
    let behind = det(x - 4.0, 100.0, 40.0, 40.0);
    t.step(&[behind, ahead], 1.0, None).expect("step");
    assert_eq!(t.tracks()[0].detection_index, Some(1));
}

/// One track, then two detections: `a` on the predicted center with a larger box (IoU
/// 0.44), `b` the track's size 12 px off (IoU 0.54), which is 3.7 sigma of the converged
/// filter. IoU alone takes `b`; the fused cost gates `b` out and takes `a`.
#[test]
fn iou_only_and_fusion_disagree_where_the_motion_gate_matters() {
    let a = det(100.0, 100.0, 60.0, 60.0);
    let b = det(112.0, 100.0, 40.0, 40.0);
    for (iou_only, want) in [(true, 1), (false, 0)] {
        let mut cfg = TrackingConfig::preset(TrackingPreset::Default);
        cfg.iou_only = iou_only;
        let mut t = Tracker::new(&cfg, 0).expect("valid");
        for _ in 0..30 {
            t.step(&[det(100.0, 100.0, 40.0, 40.0)], 1.0, None).expect("step");
        }
        let st = t.step(&[a, b], 1.0, None).expect("step");
        assert_eq!(
            (st.matched, st.born, st.recovered),
            (1, 1, 0),
            "iou_only {iou_only}"
        );
        assert_eq!(t.tracks()[0].detection_index, Some(want), "iou_only {iou_only}");
    }
}

/// A detection the motion gate refuses is given to its coasting track by the IoU
/// recovery instead of starting a second track.
#[test]
fn a_jump_the_motion_gate_refuses_is_recovered_by_iou() {
    for (recover, born) in [(true, 0), (false, 1)] {
        let mut cfg = TrackingConfig::preset(TrackingPreset::Default);
        cfg.recover_by_iou = recover;
        let mut t = Tracker::new(&cfg, 0).expect("valid");
        for _ in 0..30 {
            t.step(&[det(100.0, 100.0, 40.0, 40.0)], 1.0, None).expect("step");
        }
        let st = t.step(&[det(112.0, 100.0, 40.0, 40.0)], 1.0, None).expect("step");
        assert_eq!((st.born, st.recovered), (born, 1 - born), "recover {recover}");
    }
}

#[test]
fn unconfirmed_tracks_die_at_their_first_miss() {
    let mut t = tracker(TrackingPreset::Default);
    t.step(&[det(100.0, 100.0, 40.0, 40.0)], 1.0, None).expect("step");
    assert!(!t.tracks()[0].confirmed);
    let st = t.step(&[], 1.0, None).expect("step");
    assert_eq!((st.dropped, t.tracks().len()), (1, 0));
    for _ in 0..2 {
        t.step(&[det(300.0, 100.0, 40.0, 40.0)], 1.0, None).expect("step");
    }
    assert!(t.tracks()[0].confirmed);
    let st = t.step(&[], 1.0, None).expect("step");
    assert_eq!((st.dropped, t.tracks().len()), (0, 1));
}

/// The camera turns by 10 degrees between two frames: the image-plane state would leave
/// every box 100 px behind; the base-frame point carries it into the new view.
#[test]
fn base_frame_tracks_follow_a_camera_motion() {
    use crate::camera::project_point_px;
    use crate::depth::{tests::plane_bytes, DepthPlane};
    use crate::view::{CameraView, Pose};
    use pepper_shared_types::Intrinsics;
    let k = Intrinsics::pinhole([600.0, 600.0], [320.0, 240.0]);
    let junction_base = [30.0, 450.0, 480.0];
    let frame = |pose: Pose| {
        let v = CameraView::new(pose, k, [640, 480]);
        let (c, px) = v.project(junction_base);
        let px = px.expect("in front");
        let half = 15.0 * 600.0 / c[2];
        let bytes = plane_bytes(640, 480, |x, y| {
            if (x as f64 - px[0]).abs() < half && (y as f64 - px[1]).abs() < half {
                c[2].round() as u16
            } else {
                1500
            }
        });
        (
            v,
            det(px[0] as f32, px[1] as f32, 2.0 * half as f32, 2.0 * half as f32),
            bytes,
        )
    };
    for (preset, keeps) in [(TrackingPreset::Default, true), (TrackingPreset::Paper, false)] {
        let mut t = tracker(preset);
        let home = Pose::looking_along_y([0.0, 0.0, 500.0], 0.0);
        let (v, d, bytes) = frame(home);
        let depth = DepthInput::new(DepthPlane::new(640, 480, &bytes).expect("size"), k, 0.001).expect("d");
        for _ in 0..10 {
            t.step_in_view(&[d], 1.0, Some(&depth), Some(&v)).expect("step");
        }
        let id = t.tracks()[0].id;
        let (v2, d2, bytes2) = frame(Pose::looking_along_y([0.0, 0.0, 500.0], 10.0));
        assert!(
            (d2.bbox.center_px()[0] - d.bbox.center_px()[0]).abs() > 80.0,
            "the turn moves the box"
        );
        let depth2 = DepthInput::new(DepthPlane::new(640, 480, &bytes2).expect("size"), k, 0.001).expect("d");
        let st = t
            .step_in_view(&[d2], 1.0, Some(&depth2), Some(&v2))
            .expect("step");
        assert_eq!(st.matched == 1 && t.tracks()[0].id == id, keeps, "{preset}");
        if keeps {
            let p = t.tracks()[0].base_point_mm().expect("base point");
            assert!((0..3).all(|a| (p[a] - junction_base[a]).abs() < 2.0), "{p:?}");
            let m = t.messages().next().expect("track");
            assert!(m.flags & TRACK_FLAG_HAS_BASE_POINT != 0);
            let c = v2.camera_T_base.apply(junction_base);
            assert!((m.point_smoothed_camera_mm[2] as f64 - c[2]).abs() < 2.0);
            let _ = project_point_px(&k, c);
            // The camera passes just beside the junction (5 mm in front of the lens plane,
            // 400 mm aside): the track keeps a box that a track list accepts.
            let beside = Pose::looking_along_y(
                [junction_base[0] + 400.0, junction_base[1] - 5.0, junction_base[2]],
                0.0,
            );
            // And with the lens 1 mm in front of it, as the jaws close.
            let ahead =
                Pose::looking_along_y([junction_base[0], junction_base[1] - 1.0, junction_base[2]], 0.0);
            for pose in [beside, ahead] {
                let v3 = CameraView::new(pose, k, [640, 480]);
                t.step_in_view(&[], 1.0, Some(&depth2), Some(&v3)).expect("step");
                let mut list = pepper_shared_types::TrackList::default();
                for m in t.messages() {
                    assert!(list.push(m));
                }
                assert_eq!(list.as_slice().len(), 1);
                assert_eq!(list.validate(), Ok(()));
            }
        }
    }
}

#[test]
fn malformed_detections_are_counted_and_skipped() {
    let mut t = tracker(TrackingPreset::Default);
    let mut bad = det(100.0, 100.0, 40.0, 40.0);
    bad.bbox.x_min_px = f32::NAN;
    let mut inverted = det(100.0, 100.0, 40.0, 40.0);
    std::mem::swap(&mut inverted.bbox.x_min_px, &mut inverted.bbox.x_max_px);
    let mut conf = det(10.0, 10.0, 4.0, 4.0);
    conf.confidence = 2.0;
    let st = t
        .step(&[bad, inverted, conf, det(5.0, 5.0, 4.0, 4.0)], 1.0, None)
        .expect("step");
    assert_eq!((st.detections_rejected, st.born), (3, 1));
    assert_eq!(t.tracks()[0].detection_index, Some(3));
    assert!(matches!(
        t.step(&[], 0.0, None),
        Err(TrackerError::BadInterval(_))
    ));
    assert!(matches!(
        t.step(&[], f64::NAN, None),
        Err(TrackerError::BadInterval(_))
    ));
}

#[test]
fn bad_config_is_refused() {
    let cfg = TrackingConfig {
        smoothing_alpha: 2.0,
        ..Default::default()
    };
    let e = Tracker::new(&cfg, 0).expect_err("invalid");
    assert!(e.to_string().contains("tracking.smoothing_alpha"), "{e}");
}

#[test]
fn messages_validate_as_a_track_list() {
    let mut t = tracker(TrackingPreset::Default);
    t.step(&[det(100.0, 100.0, 40.0, 40.0)], 1.0, None).expect("step");
    t.step(&[det(100.0, 100.0, 40.0, 40.0)], 1.0, None).expect("step");
    t.step(&[], 1.0, None).expect("step");
    let mut list = pepper_shared_types::TrackList::default();
    for m in t.messages() {
        assert!(list.push(m));
    }
    assert_eq!(list.validate(), Ok(()));
    let m = list.as_slice()[0];
    assert_eq!(m.state, TrackState::Missing as u32);
    assert_eq!(
        (m.age_frames, m.frames_missing, m.flags),
        (3, 1, TRACK_FLAG_CONFIRMED)
    );
}

#[test]
fn three_d_point_converges_to_the_truth_and_becomes_stable() {
    use crate::camera::{project_point_px, tests::d435i};
    use crate::depth::{tests::plane_bytes, DepthInput, DepthPlane};
    use pepper_shared_types::DistortionModel;
    use rand::{Rng, SeedableRng};
    let k = d435i(DistortionModel::BrownConrady, [0.1, -0.2, 0.001, -0.001, 0.05]);
    let truth_mm = [80.0, -40.0, 520.0];
    let px = project_point_px(&k, truth_mm).expect("in front");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    for preset in TrackingPreset::ALL {
        let mut t = tracker(preset);
        let mut stable_at = None;
        for frame in 0..30 {
            // Depth noise of +-2 mm and holes; a 300 mm spike at frame 12.
            let spike = frame == 12;
            let near = |x: u32, y: u32| (x as f64 - px[0]).abs() < 8.0 && (y as f64 - px[1]).abs() < 8.0;
            let bytes = plane_bytes(1280, 720, |x, y| {
                if !near(x, y) {
                    520
                } else if (x + y + frame) % 5 == 0 {
                    0
                } else if spike {
                    820
                } else {
                    (520.0 + rng.random_range(-2.0..2.0f64)).round() as u16
                }
            });
            let d =
                DepthInput::new(DepthPlane::new(1280, 720, &bytes).expect("size"), k, 0.001).expect("scale");
            let jitter = [rng.random_range(-0.5..0.5f32), rng.random_range(-0.5..0.5f32)];
            let dets = [det(
                px[0] as f32 + jitter[0],
                px[1] as f32 + jitter[1],
                30.0,
                30.0,
            )];
            let st = t.step(&dets, 1.0, Some(&d)).expect("step");
            assert_eq!(st.points_measured, 1);
            if t.tracks()[0].points.is_stable() && stable_at.is_none() {
                stable_at = Some(frame);
            }
        }
        assert_eq!(t.tracks().len(), 1, "{preset}");
        let m = t.messages().next().expect("track");
        assert!(m.flags & TRACK_FLAG_HAS_RAW_POINT != 0 && m.flags & TRACK_FLAG_HAS_SMOOTHED_POINT != 0);
        assert!(m.is_stable(), "{preset}");
        let s = m.point_smoothed_camera_mm;
        for a in 0..3 {
            assert!(
                (s[a] as f64 - truth_mm[a]).abs() < 3.0,
                "{preset}: {s:?} vs {truth_mm:?}"
            );
        }
        let at = stable_at.expect("stable");
        assert!(at <= 10, "{preset}: stable only at frame {at}");
    }
}
