//! `pepper-inference`: detects calyx-pericarp junctions in the newest camera frame and publishes
//! them with the frame's sequence number.

use anyhow::Context;
use clap::Parser;
use pepper_config::StageArgs;
use pepper_inference::{list_for_frame, DetectError, Detector, FrameGaps};
use pepper_shared_types::ipc::{create_node, FrameSubscriber, MessagePublisher};
use pepper_shared_types::stage::{run_stage, StageRuntime};
use pepper_shared_types::time::monotonic_ns;
use pepper_shared_types::{DetectionList, FrameView, StageId};
use std::time::{Duration, Instant};

#[derive(Parser)]
#[command(about = "Inference stage: YOLOv8 stem detector on ONNX Runtime")]
struct Cli {
    #[command(flatten)]
    stage: StageArgs,
    /// Load ONNX Runtime and the model, validate and warm up, print what was loaded and exit.
    #[arg(long)]
    check: bool,
}

fn main() {
    run_stage(
        "inference",
        |cli: &Cli| cli.stage.paths(),
        pepper_config::load,
        |cli, config| run(&config, cli.check),
    )
}

fn run(config: &pepper_config::Config, check_only: bool) -> anyhow::Result<()> {
    // Runtime and model before any IPC: a broken install fails here, before the first frame.
    let started = Instant::now();
    let mut detector = Detector::from_config(&config.inference).context("cannot start the detector")?;
    let info = detector.info().clone();
    let side = info.input_width_px.max(info.input_height_px);
    if side != config.inference.input_size_px {
        anyhow::bail!(
            "model {} takes {}x{} input but inference.input_size_px is {}; set it to {side}",
            info.path.display(),
            info.input_width_px,
            info.input_height_px,
            config.inference.input_size_px
        );
    }
    log::info!(
        "ONNX Runtime {} from {}; model {} ({}x{} input, classes {:?}, {}), ready in {} ms",
        detector.runtime().version,
        detector.runtime().path.display(),
        info.path.display(),
        info.input_width_px,
        info.input_height_px,
        info.class_names,
        info.producer,
        started.elapsed().as_millis()
    );
    if check_only {
        println!(
            "ok: ONNX Runtime {} ({}), model {} {}x{} -> [1, {}, {}]",
            detector.runtime().version,
            detector.runtime().path.display(),
            info.path.display(),
            info.input_width_px,
            info.input_height_px,
            4 + info.layout.classes,
            info.layout.anchors
        );
        return Ok(());
    }

    let ns = &config.ipc.namespace;
    let node = create_node(StageId::Inference)?;
    let frames = FrameSubscriber::new(&node, ns)?;
    let publisher = MessagePublisher::<DetectionList>::new(&node, &pepper_shared_types::detections(ns))?;
    let period = Duration::from_millis(config.supervisor.heartbeat_period_ms);
    let mut runtime = StageRuntime::new(&node, ns, StageId::Inference, period)?;
    let mut gaps = FrameGaps::default();
    let mut detections_total = 0u64;
    let mut last_report = Instant::now();
    while node.wait(Duration::ZERO).is_ok() {
        runtime.tick();
        frames.wait(period)?;
        // Keep up with the camera by dropping: only the newest queued frame is processed.
        let (sample, _drained) = frames.receive_newest()?;
        let Some(sample) = sample else { continue };
        let header = sample.user_header();
        runtime.count_in();
        runtime.count_dropped(gaps.observe(header.sequence));
        let _span = tracing::info_span!("detect_frame", sequence = header.sequence).entered();
        let view = match FrameView::new(header, sample.payload()) {
            Ok(v) => v,
            Err(reason) => {
                runtime.reject("frame", reason);
                continue;
            }
        };
        let mut list = list_for_frame(header);
        let times = match detector.detect(&view, &mut list) {
            Ok(t) => t,
            Err(e @ DetectError::FrameSize { .. }) => {
                log::warn!("frame {}: {e}", header.sequence);
                runtime.reject("frame", pepper_shared_types::RejectReason::SizeMismatch);
                continue;
            }
            Err(e) => return Err(e).context("inference failed"),
        };
        list.published_time_ns = monotonic_ns();
        drop(sample);
        publisher.publish(&list)?;
        runtime.count_out();
        runtime.record_latency_ns(list.published_time_ns.saturating_sub(list.frame_capture_time_ns));
        detections_total += list.count as u64;
        runtime.custom = [
            gaps.skipped_total,
            detections_total,
            times.inference.as_micros() as u64,
            times.total().as_micros() as u64,
        ];
        if last_report.elapsed() >= Duration::from_secs(5) {
            log::info!(
                "frame {}: {} detections; pre {} us, net {} us, post {} us; {} frames skipped so far",
                list.frame_sequence,
                list.count,
                times.preprocess.as_micros(),
                times.inference.as_micros(),
                times.postprocess.as_micros(),
                gaps.skipped_total
            );
            last_report = Instant::now();
        }
    }
    log::info!(
        "termination requested: {detections_total} detections, {} frames skipped",
        gaps.skipped_total
    );
    Ok(())
}
