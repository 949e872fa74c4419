//! `pepper-probe`: subscribes to frames, checks each one, and reports rate and hand-off latency.

use clap::Parser;
use pepper_config::{CameraBackend, StageArgs};
use pepper_probe::FrameChecker;
use pepper_shared_types::ipc::{create_node, FrameSubscriber};
use pepper_shared_types::stage::{run_stage, StageRuntime};
use pepper_shared_types::time::monotonic_ns;
use pepper_shared_types::{FrameView, StageId};
use std::time::{Duration, Instant};

#[derive(Parser)]
#[command(about = "Frame probe: checks frames, reports rate and hand-off latency")]
struct Cli {
    #[command(flatten)]
    stage: StageArgs,
}

fn main() {
    run_stage(
        "probe",
        |cli: &Cli| cli.stage.paths(),
        pepper_config::load,
        |_, config| run(&config),
    )
}

fn run(config: &pepper_config::Config) -> anyhow::Result<()> {
    let ns = &config.ipc.namespace;
    let node = create_node(StageId::Probe)?;
    let frames = FrameSubscriber::new(&node, ns)?;
    let period = Duration::from_millis(config.supervisor.heartbeat_period_ms);
    let mut runtime = StageRuntime::new(&node, ns, StageId::Probe, period)?;
    let mut checker = FrameChecker::new(config.camera.backend == CameraBackend::Synthetic);
    let mut last_report = Instant::now();
    let mut frames_at_report = 0u64;
    while node.wait(Duration::ZERO).is_ok() {
        runtime.tick();
        frames.wait(period)?;
        while let Some(sample) = frames.receive()? {
            let received = monotonic_ns();
            let _check =
                tracing::info_span!("check_frame", sequence = sample.user_header().sequence).entered();
            runtime.count_in();
            let view = FrameView::new(sample.user_header(), sample.payload());
            match checker.check(view, received) {
                Ok(()) => {
                    runtime.record_latency_ns(received.saturating_sub(sample.user_header().publish_time_ns))
                }
                Err(problem) => {
                    if let pepper_probe::FrameProblem::Rejected(r) = problem {
                        runtime.reject("frame", r);
                    } else {
                        log::warn!("bad frame: {problem:?}");
                    }
                }
            }
        }
        let elapsed = last_report.elapsed();
        if elapsed >= Duration::from_secs(1) {
            let total = checker.frames_ok + checker.frames_bad;
            log::info!(
                "frames {:.1}/s ok {} bad {} missed {} hand-off p50 {} us p99 {} us max {} us",
                (total - frames_at_report) as f64 / elapsed.as_secs_f64(),
                checker.frames_ok,
                checker.frames_bad,
                checker.frames_missed,
                checker.handoff_us(0.5),
                checker.handoff_us(0.99),
                checker.handoff_us(1.0)
            );
            runtime.custom = [checker.frames_ok, checker.frames_bad, checker.frames_missed, 0];
            frames_at_report = total;
            last_report = Instant::now();
            checker.reset_latency();
        }
    }
    log::info!(
        "termination requested: {} frames ok, {} bad",
        checker.frames_ok,
        checker.frames_bad
    );
    Ok(())
}
