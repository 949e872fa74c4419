//! `pepper-hwio`: serves pick requests on the FR5 and the end-effector, publishes the arm
//! state, and obeys safety commands (docs/hwio.md).

use clap::Parser;
use pepper_config::StageArgs;
use pepper_hwio::service::{refusal, Event, Hwio, HwioSettings};
use pepper_shared_types::ipc::{create_node, MessagePublisher, MessageSubscriber, RequestServer};
use pepper_shared_types::stage::{run_stage, StageRuntime};
use pepper_shared_types::time::monotonic_ns;
use pepper_shared_types::{
    ArmState, PickId, PickOutcome, PickRequest, PickResult, SafetyCommand, SafetyCommandKind, StageId,
};
use std::time::{Duration, Instant};

#[derive(Parser)]
#[command(about = "Hardware I/O: FR5 controller, end-effector board, pick cycle")]
struct Cli {
    #[command(flatten)]
    stage: StageArgs,
}

fn main() {
    run_stage(
        "hwio",
        |cli: &Cli| cli.stage.paths(),
        pepper_config::load,
        |_, config| run(&config),
    )
}

fn run(config: &pepper_config::Config) -> anyhow::Result<()> {
    let ns = &config.ipc.namespace;
    let node = create_node(StageId::Hwio)?;
    let server = RequestServer::<PickRequest, PickResult>::new(&node, &pepper_shared_types::pick(ns))?;
    let arm_state = MessagePublisher::<ArmState>::new(&node, &pepper_shared_types::arm_state(ns))?;
    let safety = MessageSubscriber::<SafetyCommand>::new(&node, &pepper_shared_types::safety(ns))?;
    // A motion stage beats faster (supervisor.motion_heartbeat_period_ms): its hang stops the arm.
    let period = Duration::from_millis(config.supervisor.heartbeat_period_ms_of("hwio"));
    let mut runtime = StageRuntime::new(&node, ns, StageId::Hwio, period)?;
    let state_period = Duration::from_secs_f64(1.0 / config.arm.state_publish_hz);
    let mut settings = HwioSettings::from_config(config);
    // Restarted by the supervisor: it holds a SafeStop and resumes the graph itself.
    settings.recover_at_start = std::env::var(pepper_shared_types::stage::RESTARTS_ENV)
        .ok()
        .and_then(|v| v.parse::<u32>().ok())
        .unwrap_or(0)
        == 0;
    let mut hw = Hwio::start(settings)?;
    // The request being worked on: answered when the worker reports it.
    let mut in_flight = None;
    let mut next_state = Instant::now();
    let mut outcome_counts = [0u64; 4];
    let mut last_safety: Option<SafetyCommand> = None;
    let result = loop {
        if node.wait(Duration::ZERO).is_err() {
            log::info!("termination requested");
            break Ok(());
        }
        runtime.tick();
        // Sleeps until the next arm-state publication, waking at once for a safety command.
        // (At least 1 ms: a zero timeout on the listener's socket means wait forever.)
        let nap = next_state.saturating_duration_since(Instant::now()).min(period);
        safety.wait(nap.max(Duration::from_millis(1)))?;
        while let Some(cmd) = safety.receive()? {
            runtime.count_in();
            if let Err(r) = cmd.validate() {
                runtime.reject("safety command", r);
                continue;
            }
            // The topic's history can hand a new subscriber the same sample twice.
            if last_safety == Some(cmd) {
                continue;
            }
            last_safety = Some(cmd);
            if cmd.kind == SafetyCommandKind::SafeStop as u32 {
                hw.safe_stop();
                log::warn!("safety stop (command {})", cmd.sequence);
            } else {
                hw.resume();
                log::info!(
                    "resume (command {}): returning home at the recovery speed",
                    cmd.sequence
                );
            }
        }
        while let Some(active) = server.receive()? {
            runtime.count_in();
            let req = *active.payload();
            if let Err(r) = req.validate() {
                runtime.reject("pick request", r);
                server.respond(&active, &refusal(&req, &format!("invalid request: {r}")))?;
                continue;
            }
            // `submit` refuses while a pick is in progress: at most one request is in flight.
            match hw.submit(req) {
                Ok(()) => in_flight = Some((active, Instant::now())),
                Err(why) => {
                    log::info!("pick {} refused: {why}", PickId(req.request_id));
                    server.respond(&active, &refusal(&req, &why.to_string()))?;
                    outcome_counts[PickOutcome::Refused as usize] += 1;
                }
            }
        }
        let mut fatal = None;
        while let Some(ev) = hw.poll_event() {
            match ev {
                Event::Ready => log::info!("ready for picks"),
                Event::PickDone { request, report } => {
                    let msg = report.to_result(request.request_id, request.track_id);
                    outcome_counts[(report.outcome as usize).min(3)] += 1;
                    // A pick finished by the recovery of an earlier hwio has nobody waiting
                    // here (planning reads its end from the journal): it must not answer
                    // the request in flight.
                    match in_flight.take() {
                        Some((active, started)) if active.payload().request_id == request.request_id => {
                            runtime.record_latency_ns(
                                u64::try_from(started.elapsed().as_nanos()).unwrap_or(u64::MAX),
                            );
                            if let Err(e) = server.respond(&active, &msg) {
                                log::warn!("pick {}: result not delivered: {e}", PickId(request.request_id));
                            }
                            runtime.count_out();
                        }
                        other => {
                            in_flight = other;
                            log::info!(
                                "pick {} finished with nobody waiting (its end is in the pick journal)",
                                PickId(request.request_id)
                            )
                        }
                    }
                }
                Event::PickHeld { request_id, why } => log::warn!(
                    "pick {request_id} stays open ({why}): it is answered once the recovery after \
                     Resume has deposited its fruit"
                ),
                Event::Stopped(Ok(())) => log::info!("safe state: arm stopped, end-effector stopped"),
                Event::Stopped(Err(e)) => log::error!("{e}"),
                Event::Resumed => log::info!("back at the initial pose; accepting picks"),
                Event::ResumeFailed(why) => log::error!("resume failed, still stopped: {why}"),
                // The first reason is the real one (the worker ends right after it).
                Event::Fatal(why) => {
                    fatal.get_or_insert(why);
                }
            }
        }
        runtime.custom = outcome_counts;
        if let Some(why) = fatal {
            break Err(anyhow::anyhow!(
                "{why}; the arm was sent StopMotion and the end-effector STOP"
            ));
        }
        if Instant::now() >= next_state {
            next_state += state_period;
            if next_state < Instant::now() {
                // Fell behind (a loaded machine): keep the rate, skip the backlog.
                next_state = Instant::now() + state_period;
            }
            arm_state.publish(&hw.arm_state(monotonic_ns()))?;
        }
    };
    hw.shutdown(Duration::from_secs(3));
    result
}
