//! `pepper-capture`: loans frame samples, lets the configured backend write pixels into them,
//! and publishes them.

use anyhow::Context;
use clap::Parser;
use pepper_capture::{open_source, CaptureError};
use pepper_config::StageArgs;
use pepper_shared_types::ipc::{create_node, FramePublisher};
use pepper_shared_types::stage::{run_stage, StageRuntime};
use pepper_shared_types::StageId;
use std::time::Duration;

#[derive(Parser)]
#[command(about = "Capture stage: camera frames into shared memory")]
struct Cli {
    #[command(flatten)]
    stage: StageArgs,
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(clap::Subcommand)]
enum Command {
    /// Record the live RealSense camera into a .bag (replays with camera.backend = "bag").
    Record {
        #[arg(long)]
        out: std::path::PathBuf,
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
    },
    /// Write the configured source's color frames to stdout as a frame stream
    /// (`pepper_shared_types::frame_pipe`) until it ends: `pepper detect --bag` reads them.
    Frames {
        /// Stop after this many frames (0: until the source ends).
        #[arg(long, default_value_t = 0)]
        max_frames: u64,
    },
}

fn main() {
    run_stage(
        "capture",
        |cli: &Cli| cli.stage.paths(),
        pepper_config::load,
        |cli, config| match &cli.command {
            Some(Command::Record { out, seconds }) => record(&config, out, *seconds),
            Some(Command::Frames { max_frames }) => frames_to_stdout(&config, *max_frames),
            None => run(&config),
        },
    )
}

#[cfg(feature = "realsense")]
fn record(config: &pepper_config::Config, out: &std::path::Path, seconds: f64) -> anyhow::Result<()> {
    let n = pepper_capture::realsense::record_bag(&config.camera, out, seconds, &mut |frames, t| {
        log::info!("recording: {frames} framesets, {t:.1} s of {seconds:.1} s")
    })?;
    log::info!("recorded {n} framesets to {}", out.display());
    Ok(())
}

#[cfg(not(feature = "realsense"))]
fn record(_config: &pepper_config::Config, _out: &std::path::Path, _seconds: f64) -> anyhow::Result<()> {
    anyhow::bail!(
        "recording needs the `realsense` cargo feature (scripts/setup-realsense.sh, then cargo build \
         --features pepper-capture/realsense)"
    )
}

/// The source's color frames on stdout, for offline tools; no IPC, no heartbeats.
fn frames_to_stdout(config: &pepper_config::Config, max_frames: u64) -> anyhow::Result<()> {
    use std::io::Write;
    let mut source = open_source(config).context("opening the camera backend")?;
    let profile = source.profile();
    let mut color = vec![0u8; profile.color_bytes()];
    let mut depth = vec![0u8; profile.depth_bytes()];
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    let (mut written, mut timeouts) = (0u64, 0u32);
    while max_frames == 0 || written < max_frames {
        match source.next_frame(&mut color, &mut depth) {
            Ok(meta) => {
                timeouts = 0;
                pepper_shared_types::frame_pipe::write_frame(
                    &mut out,
                    written,
                    meta.device_time_ns,
                    profile.width,
                    profile.height,
                    &color,
                )
                .context("writing to stdout")?;
                written += 1;
            }
            Err(CaptureError::EndOfStream) => break,
            // A live camera may recover; a source that keeps timing out is given up on.
            Err(CaptureError::Timeout(why)) if timeouts < 5 => {
                timeouts += 1;
                log::warn!("frame timeout: {why}");
            }
            Err(e) => return Err(e.into()),
        }
    }
    out.flush().context("writing to stdout")?;
    log::info!("{written} frames written");
    Ok(())
}

fn run(config: &pepper_config::Config) -> anyhow::Result<()> {
    let ns = &config.ipc.namespace;
    let mut source = open_source(config).context("opening the camera backend")?;
    let profile = source.profile();
    let node = create_node(StageId::Capture)?;
    let publisher = FramePublisher::new(&node, ns, profile.payload_bytes())?;
    let mut runtime = StageRuntime::new(
        &node,
        ns,
        StageId::Capture,
        Duration::from_millis(config.supervisor.heartbeat_period_ms),
    )?;
    log::info!(
        "streaming {}x{} @ {} FPS from {:?} backend ({} bytes per frame)",
        profile.width,
        profile.height,
        profile.fps,
        config.camera.backend,
        profile.payload_bytes()
    );
    let mut sequence = 0u64;
    let mut timeouts = 0u64;
    loop {
        // Reports SIGTERM/SIGINT received by iceoryx2's handler.
        if node.wait(Duration::ZERO).is_err() {
            log::info!("termination requested after {sequence} frames");
            break;
        }
        runtime.tick();
        let _frame = tracing::info_span!("frame", sequence).entered();
        let mut loan = publisher.loan()?;
        let payload = loan.payload_mut();
        let (color, depth) = payload.split_at_mut(profile.color_bytes());
        let next = tracing::info_span!("next_frame").in_scope(|| source.next_frame(color, depth));
        match next {
            Ok(meta) => {
                *loan.header_mut() = profile.header(sequence, &meta);
                tracing::info_span!("send").in_scope(|| loan.send())?;
                runtime.count_in();
                runtime.count_out();
                runtime.record_latency_ns(
                    pepper_shared_types::time::monotonic_ns().saturating_sub(meta.capture_time_ns),
                );
                sequence += 1;
            }
            Err(CaptureError::EndOfStream) => {
                log::info!("end of stream after {sequence} frames");
                // Keep beating until told to stop, so the supervisor sees a finished, healthy stage.
                while node.wait(Duration::from_millis(50)).is_ok() {
                    runtime.tick();
                }
                break;
            }
            Err(CaptureError::Timeout(why)) => {
                timeouts += 1;
                runtime.custom[0] = timeouts;
                runtime.custom[1] = source.device_resets();
                log::warn!("frame timeout ({timeouts} so far): {why}");
            }
            Err(e) => return Err(e.into()),
        }
    }
    Ok(())
}
