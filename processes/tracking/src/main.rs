//! `pepper-tracking`: pairs detections with their frame's depth, runs Algorithm 1, and publishes
//! the tracks with their camera-frame picking points every frame.

use clap::Parser;
use pepper_config::StageArgs;
use pepper_shared_types::ipc::{
    create_node, FrameSample, FrameSubscriber, MessagePublisher, MessageSubscriber, FRAME_MAX_BORROWED,
};
use pepper_shared_types::stage::{run_stage, StageRuntime};
use pepper_shared_types::time::monotonic_ns;
use pepper_shared_types::{DetectionList, FrameView, StageId, TrackList};
use pepper_tracking::stage::{depth_input, DepthRing, Outcome, StageError, TrackingStage};
use std::collections::VecDeque;
use std::time::Duration;

/// How long the loop sleeps on the detections listener before it looks at frames again: frames
/// must be taken from the subscriber's two-slot buffer before newer ones overwrite them.
const FRAME_POLL: Duration = Duration::from_millis(5);

#[derive(Parser)]
#[command(about = "Tracking stage: association, Kalman filter, 3D picking points")]
struct Cli {
    #[command(flatten)]
    stage: StageArgs,
}

fn main() {
    run_stage(
        "tracking",
        |cli: &Cli| cli.stage.paths(),
        pepper_config::load,
        |_, config| run(&config),
    )
}

/// The id epoch: the wall clock in seconds, so a restarted tracker (the supervisor backs off
/// for longer than a second) never reissues an id planning may have frozen.
fn epoch_now() -> u32 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs() as u32)
        .unwrap_or(1)
}

fn run(config: &pepper_config::Config) -> anyhow::Result<()> {
    let ns = &config.ipc.namespace;
    let node = create_node(StageId::Tracking)?;
    let frames = FrameSubscriber::new(&node, ns)?;
    let detections = MessageSubscriber::<DetectionList>::new(&node, &pepper_shared_types::detections(ns))?;
    let tracks = MessagePublisher::<TrackList>::new(&node, &pepper_shared_types::tracks(ns))?;
    let period = Duration::from_millis(config.supervisor.heartbeat_period_ms);
    let mut runtime = StageRuntime::new(&node, ns, StageId::Tracking, period)?;
    let epoch = epoch_now();
    let mut stage = TrackingStage::new(&config.tracking, epoch)?;
    log::info!(
        "tracking preset {} (epoch {epoch}), waiting for detections",
        config.tracking.preset
    );

    // Frames held in shared memory (validated), oldest first; copies of released ones.
    let mut held: VecDeque<FrameSample> = VecDeque::with_capacity(FRAME_MAX_BORROWED);
    let mut ring = DepthRing::default();
    let mut out = TrackList::default();
    while node.wait(Duration::ZERO).is_ok() {
        runtime.tick();
        detections.wait(FRAME_POLL.min(period))?;

        // Frames first: the frame of a detection list always arrives before the list.
        while frames.has_samples()? {
            if held.len() >= FRAME_MAX_BORROWED {
                if let Some(old) = held.pop_front() {
                    // Still awaited by a later list? Keep its depth; otherwise let it go.
                    if stage
                        .last_sequence()
                        .is_none_or(|s| old.user_header().sequence > s)
                    {
                        if let Ok(v) = FrameView::new(old.user_header(), old.payload()) {
                            ring.store(v.header, v.depth_z16);
                        }
                    }
                }
            }
            let Some(sample) = frames.receive()? else { break };
            match FrameView::new(sample.user_header(), sample.payload()) {
                Ok(_) => held.push_back(sample),
                Err(reason) => runtime.reject("frame", reason),
            }
        }

        while let Some(list) = detections.receive()? {
            runtime.count_in();
            let seq = list.frame_sequence;
            let _span = tracing::info_span!("track_frame", sequence = seq).entered();
            let held_frame = held.iter().find(|s| s.user_header().sequence == seq);
            let frame = match held_frame {
                Some(s) => Some((s.user_header(), &s.payload()[s.user_header().color_bytes()..])),
                None => ring.get(seq),
            };
            let paired = frame.and_then(|(h, d)| match depth_input(h, d) {
                Ok(input) => Some((h, input)),
                Err(e) => {
                    log::debug!("frame {seq}: depth unusable: {e}");
                    None
                }
            });
            match stage.process(&list, paired, monotonic_ns(), &mut out) {
                Ok(outcome) => {
                    if let Outcome::Tracked(st) = outcome {
                        if st.detections_rejected > 0 {
                            log::debug!("frame {seq}: {} detections refused", st.detections_rejected);
                        }
                    }
                    out.published_time_ns = monotonic_ns();
                    tracks.publish(&out)?;
                    runtime.count_out();
                    runtime
                        .record_latency_ns(out.published_time_ns.saturating_sub(out.frame_capture_time_ns));
                }
                Err(StageError::Rejected(reason)) => runtime.reject("detection list", reason),
                Err(e @ StageError::Tracker(_)) => return Err(e.into()),
            }
            // Frames up to this list's are no longer awaited.
            while held.front().is_some_and(|s| s.user_header().sequence <= seq) {
                held.pop_front();
            }
        }
        let c = &stage.counters;
        runtime.custom = [
            stage.tracker().tracks().len() as u64,
            c.lists_without_depth,
            c.lists_suspended,
            stage
                .tracker()
                .tracks()
                .iter()
                .filter(|t| t.points.is_stable())
                .count() as u64,
        ];
    }
    log::info!(
        "termination requested: {} lists tracked, {} suspended (arm in motion), {} without depth, {} invalid track(s) left out",
        stage.counters.lists_tracked,
        stage.counters.lists_suspended,
        stage.counters.lists_without_depth,
        stage.counters.tracks_invalid
    );
    Ok(())
}
