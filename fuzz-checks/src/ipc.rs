//! Samples from shared memory: another process (another build, a crashed writer, a hostile
//! one) wrote the bytes. `validate` must reject what consumers cannot use, and what it accepts
//! must hold what consumers rely on.

use crate::input::Input;
use bytemuck::{Pod, Zeroable};
use pepper_shared_types::{
    ArmState, DetectionList, FrameHeader, FrameView, Heartbeat, PickOutcome, PickPhase, PickRequest,
    PickResult, SafetyCommand, SimWorldState, StageId, StageState, StageStats, SupervisorStatus, TrackList,
    TrackState, MAX_DETECTIONS, MAX_SUPERVISED_STAGES, MAX_TRACKS,
};

fn sample<T: Pod + Zeroable>(bytes: &[u8]) -> T {
    let mut v = bytes.to_vec();
    v.resize(std::mem::size_of::<T>(), 0);
    bytemuck::pod_read_unaligned(&v[..std::mem::size_of::<T>()])
}

/// Every message type read from the same bytes (the first byte picks the type; the rest is
/// the sample, zero-padded).
pub fn ipc_messages(data: &[u8]) {
    let Some((&kind, bytes)) = data.split_first() else {
        return;
    };
    match kind % 11 {
        0 => {
            let d: DetectionList = sample(bytes);
            if d.validate().is_ok() {
                assert_eq!(d.as_slice().len(), d.count as usize);
                assert!(d.as_slice().len() <= MAX_DETECTIONS);
                for x in d.as_slice() {
                    assert!((0.0..=1.0).contains(&x.confidence));
                    assert!(x.bbox.width_px() >= 0.0 && x.bbox.height_px() >= 0.0);
                    assert!(x.bbox.center_px().iter().all(|c| c.is_finite()));
                }
            }
        }
        1 => {
            let t: TrackList = sample(bytes);
            if t.validate().is_ok() {
                assert!(t.as_slice().len() <= MAX_TRACKS);
                for x in t.as_slice() {
                    assert!(TrackState::from_u32(x.state).is_some());
                    let _ = x.is_stable();
                }
            }
        }
        2 => {
            let a: ArmState = sample(bytes);
            if a.validate().is_ok() {
                assert!(PickPhase::from_u32(a.phase).is_some());
                assert!(a.tcp_pose.iter().chain(&a.joints_deg).all(|v| v.is_finite()));
            }
        }
        3 => {
            let r: PickRequest = sample(bytes);
            if r.validate().is_ok() {
                assert!(r.target_base_mm.iter().all(|v| v.is_finite()));
            }
        }
        4 => {
            let r: PickResult = sample(bytes);
            let _ = r.reason_text();
            if r.validate().is_ok() {
                assert!(PickOutcome::from_u32(r.outcome).is_some());
            }
        }
        5 => {
            let c: SafetyCommand = sample(bytes);
            let _ = c.validate();
        }
        6 => {
            let h: Heartbeat = sample(bytes);
            if h.validate().is_ok() {
                assert!(StageId::from_u32(h.stage).is_some());
            }
        }
        7 => {
            let s: StageStats = sample(bytes);
            let _ = s.validate();
        }
        8 => {
            let s: SupervisorStatus = sample(bytes);
            if s.validate().is_ok() {
                assert!(s.as_slice().len() <= MAX_SUPERVISED_STAGES);
                for st in s.as_slice() {
                    assert!(
                        StageId::from_u32(st.stage).is_some() && StageState::from_u32(st.state).is_some()
                    );
                    let _ = st.last_exit_text();
                }
            }
        }
        9 => {
            let w: SimWorldState = sample(bytes);
            if w.validate().is_ok() {
                for id in 0..=300 {
                    let _ = w.is_harvested(id);
                }
            }
        }
        _ => {
            let mut inp = Input::new(bytes);
            let _ = pepper_shared_types::read_text(inp.rest());
        }
    }
}

/// A frame sample: a header from the input with a payload either of the length the input
/// says or of the length the header promises (so that accepted frames are reached).
pub fn frame_view(data: &[u8]) {
    let mut inp = Input::new(data);
    let mode = inp.u8();
    let header: FrameHeader = sample(&inp.padded(std::mem::size_of::<FrameHeader>()));
    let len = if mode & 1 == 0 {
        usize::from(inp.u16())
    } else {
        header.payload_bytes()
    };
    // Stay within what a test may allocate; real frames are at most a few MB.
    if len > 1 << 20 {
        assert!(FrameView::new(&header, &[]).is_err());
        return;
    }
    let mut payload = inp.rest().to_vec();
    payload.resize(len, 0);
    if let Ok(v) = FrameView::new(&header, &payload) {
        let h = v.header;
        assert_eq!(v.color_rgb8.len(), h.color_bytes());
        assert_eq!(v.depth_z16.len(), h.depth_bytes());
        let (w, ht) = (h.depth_width, h.depth_height);
        for (x, y) in [
            (0, 0),
            (w - 1, ht - 1),
            (w, 0),
            (0, ht),
            (u32::MAX, u32::MAX),
            (w / 2, ht / 2),
        ] {
            let inside = x < w && y < ht;
            assert_eq!(v.depth_units(x, y).is_some(), inside, "({x}, {y}) in {w}x{ht}");
        }
        assert!(h.depth_scale_m.is_finite() && h.depth_scale_m > 0.0);
    }
}
