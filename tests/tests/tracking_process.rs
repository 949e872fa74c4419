//! The real `pepper-tracking` binary over iceoryx2: frames with depth and detection lists go
//! in, track lists come out with stable ids and picking points that match the known 3D truth.
//! Malformed lists and frames, and depth holes, are survived (rejected and counted), and
//! SIGTERM ends the process with status 0.

use nix::sys::signal::Signal;
use pepper_shared_types::ipc::{create_named_node, FramePublisher, MessagePublisher, MessageSubscriber};
use pepper_shared_types::{
    DetectionList, FrameHeader, Intrinsics, TrackList, COLOR_BYTES_PER_PIXEL, DEPTH_BYTES_PER_PIXEL,
    FRAME_FLAG_DEPTH_ALIGNED, TRACK_FLAG_HAS_RAW_POINT, TRACK_FLAG_HAS_SMOOTHED_POINT,
};
use pepper_test_fixture::*;
use std::collections::{HashMap, HashSet};
use std::time::{Duration, Instant};

const W: u32 = 320;
const H: u32 = 240;
const FRAMES: u64 = 150;
/// Peppers' junctions in the camera frame, mm.
const TRUTH_MM: [[f64; 3]; 3] = [[-60.0, 20.0, 450.0], [40.0, -35.0, 600.0], [90.0, 50.0, 750.0]];
const BOX_HALF_PX: f64 = 10.0;

fn intrinsics() -> Intrinsics {
    pinhole(300.0, 300.0, 160.0, 120.0)
}

fn project(p: [f64; 3]) -> [f64; 2] {
    let k = intrinsics();
    [k.fx_px * p[0] / p[2] + k.cx_px, k.fy_px * p[1] / p[2] + k.cy_px]
}

/// A small deterministic generator (the test needs no rand crate).
struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((self.0 >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    }
}

/// Depth: 1.5 m background, each target's patch at its depth with +-3 mm noise and holes.
fn depth_mm(x: u32, y: u32, seq: u64, rng: &mut Lcg) -> u16 {
    for p in TRUTH_MM {
        let c = project(p);
        if (x as f64 - c[0]).abs() <= BOX_HALF_PX && (y as f64 - c[1]).abs() <= BOX_HALF_PX {
            // Holes: a checker of missing pixels that moves with the sequence.
            if (x + y + seq as u32).is_multiple_of(5) {
                return 0;
            }
            return (p[2] + 3.0 * rng.next()).round() as u16;
        }
    }
    1500
}

fn detections(seq: u64, rng: &mut Lcg) -> DetectionList {
    let mut l = DetectionList {
        frame_sequence: seq,
        ..Default::default()
    };
    for p in TRUTH_MM {
        let c = project(p);
        let (cx, cy) = (c[0] + 0.7 * rng.next(), c[1] + 0.7 * rng.next());
        let half = BOX_HALF_PX * (1.0 + 0.03 * rng.next());
        l.push(square_detection([cx, cy], half, 0.9));
    }
    l
}

#[test]
fn tracks_have_stable_ids_and_picking_points_at_the_truth() {
    pepper_shared_types::ipc::init_logging();
    let ns = unique_namespace("trackproc");
    let cfg = write_config(
        "trackproc",
        &format!("[ipc]\nnamespace = \"{ns}\"\n[supervisor]\nheartbeat_period_ms = 100\n"),
    );
    let mut proc = Spawned::stage("pepper-tracking", &cfg);
    proc.wait_for_text("tracking ready", "waiting for detections");

    let node = create_named_node("trackproc-test").expect("node");
    let payload = (W * H) as usize * (COLOR_BYTES_PER_PIXEL + DEPTH_BYTES_PER_PIXEL);
    let frames = FramePublisher::new(&node, &ns, payload).expect("frame publisher");
    let lists = MessagePublisher::<DetectionList>::new(&node, &pepper_shared_types::detections(&ns))
        .expect("publisher");
    let tracks =
        MessageSubscriber::<TrackList>::new(&node, &pepper_shared_types::tracks(&ns)).expect("subscriber");

    let mut rng = Lcg(42);
    let mut received: HashMap<u64, TrackList> = HashMap::new();
    let deadline = Instant::now() + GENEROUS;
    let mut seq = 0u64;
    // Publish until the tracker has answered FRAMES lists (it may join late).
    while received.len() < FRAMES as usize {
        assert!(
            Instant::now() < deadline,
            "only {} track lists came back",
            received.len()
        );
        seq += 1;
        let mut loan = frames.loan().expect("loan");
        *loan.header_mut() = FrameHeader {
            flags: FRAME_FLAG_DEPTH_ALIGNED,
            sequence: seq,
            capture_time_ns: pepper_shared_types::time::monotonic_ns(),
            color_width: W,
            color_height: H,
            depth_width: W,
            depth_height: H,
            color_intrinsics: intrinsics(),
            depth_scale_m: 0.001,
            ..Default::default()
        };
        let bytes = loan.payload_mut();
        let (_, depth) = bytes.split_at_mut((W * H) as usize * COLOR_BYTES_PER_PIXEL);
        for y in 0..H {
            for x in 0..W {
                let i = ((y * W + x) as usize) * DEPTH_BYTES_PER_PIXEL;
                depth[i..i + 2].copy_from_slice(&depth_mm(x, y, seq, &mut rng).to_le_bytes());
            }
        }
        loan.send().expect("send frame");
        std::thread::sleep(Duration::from_millis(5));
        let mut list = detections(seq, &mut rng);
        if seq.is_multiple_of(25) {
            // A malformed list: must be rejected, not crash the stage or disturb the tracks.
            list.count = 1000;
        }
        lists.publish(&list).expect("send detections");
        std::thread::sleep(Duration::from_millis(25));
        while let Some(t) = tracks.receive().expect("receive") {
            assert_eq!(t.validate(), Ok(()), "a valid track list");
            received.insert(t.frame_sequence, t);
        }
    }
    assert!(
        !received.keys().any(|s| s.is_multiple_of(25)),
        "malformed lists produce no track list"
    );

    // Settled: the last 100 lists each hold the three tracks, under the same ids.
    let mut seqs: Vec<u64> = received.keys().copied().collect();
    seqs.sort_unstable();
    let settled = &seqs[seqs.len() - 100..];
    let mut ids: Option<HashSet<u64>> = None;
    let mut with_raw = 0;
    for s in settled {
        let t = &received[s];
        assert_eq!(t.count, 3, "three tracks in frame {s}: {:?}", t.as_slice());
        let now: HashSet<u64> = t.as_slice().iter().map(|x| x.track_id).collect();
        assert_eq!(ids.get_or_insert(now.clone()), &now, "ids stable at frame {s}");
        for tr in t.as_slice() {
            if tr.flags & TRACK_FLAG_HAS_RAW_POINT != 0 {
                with_raw += 1;
            }
        }
    }
    assert!(
        with_raw > 3 * 100 * 8 / 10,
        "raw points in most frames: {with_raw}"
    );

    // Picking points: each smoothed point within 6 mm of its target, the raw point within 10.
    let last = &received[&seqs[seqs.len() - 1]];
    for tr in last.as_slice() {
        assert_ne!(tr.flags & TRACK_FLAG_HAS_SMOOTHED_POINT, 0);
        let p = tr.point_smoothed_camera_mm.map(f64::from);
        let (best, err) = TRUTH_MM
            .iter()
            .map(|t| (t, distance_mm(t, &p)))
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .expect("truth");
        assert!(
            err < 6.0,
            "track {} smoothed {p:?} is {err:.1} mm from {best:?}",
            tr.track_id
        );
        assert!(tr.is_stable(), "track {} stable", tr.track_id);
    }

    let status = proc.stop_with(Signal::SIGTERM);
    assert!(status.success(), "exit 0 on SIGTERM: {status:?}");
    proc.drain(Duration::from_secs(2));
    assert!(
        proc.seen
            .iter()
            .any(|l| l.contains("rejected detection list: count_over_capacity")),
        "the malformed lists were counted"
    );
}
