use crate::*;
use bytemuck::Zeroable;

fn det(x0: f32, y0: f32, x1: f32, y1: f32, c: f32) -> Detection {
    Detection {
        bbox: PixelBox {
            x_min_px: x0,
            y_min_px: y0,
            x_max_px: x1,
            y_max_px: y1,
        },
        confidence: c,
        class_id: 0,
    }
}

#[test]
fn detection_list_push_and_validate() {
    let mut l = DetectionList::default();
    assert!(l.push(det(10.0, 10.0, 40.0, 40.0, 0.9)));
    assert_eq!(l.validate(), Ok(()));
    assert_eq!(l.as_slice().len(), 1);
    for _ in 0..MAX_DETECTIONS {
        l.push(det(1.0, 1.0, 2.0, 2.0, 0.5));
    }
    assert_eq!(l.count as usize, MAX_DETECTIONS);
    assert!(!l.push(det(1.0, 1.0, 2.0, 2.0, 0.5)));
}

#[test]
fn hostile_detection_lists_are_rejected() {
    let l = DetectionList {
        count: 1_000_000,
        ..Default::default()
    };
    assert_eq!(l.validate(), Err(RejectReason::CountOverCapacity));
    assert_eq!(
        l.as_slice().len(),
        MAX_DETECTIONS,
        "as_slice never indexes past capacity"
    );

    let mut l = DetectionList::default();
    l.push(det(40.0, 10.0, 10.0, 40.0, 0.9));
    assert_eq!(l.validate(), Err(RejectReason::BadBox));

    let mut l = DetectionList::default();
    l.push(det(f32::NAN, 10.0, 10.0, 40.0, 0.9));
    assert_eq!(l.validate(), Err(RejectReason::NonFinite));

    let mut l = DetectionList::default();
    l.push(det(1.0, 1.0, 2.0, 2.0, 1.5));
    assert_eq!(l.validate(), Err(RejectReason::OutOfRange));

    let mut l = DetectionList::default();
    l.push(det(1.0, 1.0, 1e9, 2.0, 0.5));
    assert_eq!(l.validate(), Err(RejectReason::BadBox));

    let l = DetectionList {
        format_version: 0,
        ..Default::default()
    };
    assert_eq!(l.validate(), Err(RejectReason::WrongFormatVersion));
}

#[test]
fn hostile_track_lists_are_rejected() {
    let mut l = TrackList::default();
    let mut t = Track {
        track_id: 1,
        ..Default::default()
    };
    t.bbox = PixelBox {
        x_min_px: 0.0,
        y_min_px: 0.0,
        x_max_px: 10.0,
        y_max_px: 10.0,
    };
    l.push(t);
    assert_eq!(l.validate(), Ok(()));
    l.tracks[0].state = 42;
    assert_eq!(l.validate(), Err(RejectReason::UnknownEnumValue));
    l.tracks[0].state = 0;
    l.tracks[0].point_smoothed_camera_mm[2] = f32::INFINITY;
    assert_eq!(l.validate(), Err(RejectReason::NonFinite));
    l.tracks[0].point_smoothed_camera_mm[2] = 500.0;
    l.tracks[0].point_base_mm[0] = f32::NAN;
    assert_eq!(l.validate(), Err(RejectReason::NonFinite));
    l.tracks[0].point_base_mm[0] = 100.0;
    l.tracks[0].point_confidence = 1.5;
    assert_eq!(l.validate(), Err(RejectReason::OutOfRange));
    l.tracks[0].point_confidence = 0.8;
    l.tracks[0].flags = TRACK_FLAG_HAS_BASE_POINT | TRACK_FLAG_OCCLUDED | TRACK_FLAG_CONFIRMED;
    assert_eq!(l.validate(), Ok(()));
    l.tracks[0].flags = 1 << 6;
    assert_eq!(l.validate(), Err(RejectReason::UnknownEnumValue));
    l.tracks[0].flags = 0;
    l.frame_flags = crate::FRAME_FLAG_POSE_VALID;
    l.base_T_camera = [0.0; 16];
    assert_eq!(l.validate(), Err(RejectReason::BadTransform));
    l.count = MAX_TRACKS as u32 + 1;
    assert_eq!(l.validate(), Err(RejectReason::CountOverCapacity));
}

#[test]
fn pick_messages_validate() {
    let mut r = PickRequest {
        format_version: FORMAT_VERSION,
        _pad: 0,
        request_id: 1,
        track_id: 2,
        target_base_mm: [1.0, 2.0, 3.0],
        requested_time_ns: 0,
    };
    assert_eq!(r.validate(), Ok(()));
    r.target_base_mm[1] = f64::NAN;
    assert_eq!(r.validate(), Err(RejectReason::NonFinite));

    let mut res = PickResult::zeroed();
    res.format_version = FORMAT_VERSION;
    res.outcome = 9;
    assert_eq!(res.validate(), Err(RejectReason::UnknownEnumValue));
    res.outcome = PickOutcome::Unknown as u32;
    assert_eq!(
        res.validate(),
        Err(RejectReason::UnknownEnumValue),
        "never an answer"
    );
    res.outcome = PickOutcome::Aborted as u32;
    assert_eq!(res.validate(), Ok(()));
}

#[test]
fn reason_text_round_trips_and_truncates_on_char_boundary() {
    let mut res = PickResult::zeroed();
    res.set_reason("workspace: z below floor");
    assert_eq!(res.reason_text(), "workspace: z below floor");
    let long = "é".repeat(100);
    res.set_reason(&long);
    let back = res.reason_text();
    assert!(back.len() <= REASON_LEN);
    assert!(back.chars().all(|c| c == 'é'));
}

#[test]
fn enum_round_trips() {
    for s in StageId::ALL {
        assert_eq!(StageId::from_u32(s as u32), Some(s));
        assert_eq!(StageId::from_name(s.name()), Some(s));
    }
    assert_eq!(StageId::from_u32(0), None);
    for v in 0..10 {
        assert_eq!(PickPhase::from_u32(v).map(|p| p as u32), Some(v));
    }
    assert_eq!(PickPhase::from_u32(10), None);
}

proptest::proptest! {
    #[test]
    fn random_bytes_never_panic_validators(seed in proptest::collection::vec(proptest::num::u8::ANY, core::mem::size_of::<TrackList>())) {
        let t: TrackList = bytemuck::pod_read_unaligned(&seed);
        let _ = t.validate();
        let _ = t.as_slice();
        let d: DetectionList = bytemuck::pod_read_unaligned(&seed[..core::mem::size_of::<DetectionList>()]);
        let _ = d.validate();
        let _ = d.as_slice();
        let a: ArmState = bytemuck::pod_read_unaligned(&seed[..core::mem::size_of::<ArmState>()]);
        let _ = a.validate();
        let s: StageStats = bytemuck::pod_read_unaligned(&seed[..core::mem::size_of::<StageStats>()]);
        let _ = s.validate();
    }
}

#[test]
fn sim_world_state_mask_and_validation() {
    let mut s = SimWorldState::zeroed();
    s.format_version = FORMAT_VERSION;
    s.base_T_tool = crate::IDENTITY_TRANSFORM;
    assert_eq!(s.validate(), Ok(()));
    assert!(s.set_harvested(1) && s.set_harvested(256));
    assert!(!s.set_harvested(0) && !s.set_harvested(257));
    assert!(s.is_harvested(1) && s.is_harvested(256) && !s.is_harvested(2));
    s.plant_offset_mm[3][1] = f32::NAN;
    assert_eq!(s.validate(), Err(RejectReason::NonFinite));
    s.plant_offset_mm[3][1] = 0.0;
    s.fruit_count = 257;
    assert_eq!(s.validate(), Err(RejectReason::CountOverCapacity));
    s.fruit_count = 3;
    s.format_version += 1;
    assert_eq!(s.validate(), Err(RejectReason::WrongFormatVersion));
}
