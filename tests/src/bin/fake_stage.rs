//! `pepper-fake-stage`: a test double of a pipeline stage for the supervisor's fault tests.
//!
//! Run through a symlink named `pepper-<stage>`: it beats as that stage. As `pepper-hwio` it
//! also plays hwio's side of the safety contract against a real FR5 controller (the emulator):
//! it keeps one XML-RPC connection open, publishes an arm state that says "picking" while the
//! file named by `PEPPER_FAKE_PICK_FILE` exists, sends StopMotion on a SafeStop command and
//! returns to idle on Resume. Not a stage of the real pipeline.

use pepper_config::StageArgs;
use pepper_shared_types::ipc::{create_node, MessagePublisher, MessageSubscriber};
use pepper_shared_types::stage::{run_stage, StageRuntime};
use pepper_shared_types::time::monotonic_ns;
use pepper_shared_types::{
    ArmState, PickPhase, SafetyCommand, SafetyCommandKind, StageId, ARM_FLAG_CONNECTED, ARM_FLAG_EFFECTOR_OK,
    ARM_FLAG_PICK_IN_PROGRESS, ARM_FLAG_STREAM_FRESH, FORMAT_VERSION,
};
use std::path::PathBuf;
use std::time::{Duration, Instant};

#[derive(clap::Parser)]
struct Cli {
    #[command(flatten)]
    stage: StageArgs,
}

fn main() {
    let argv0 = std::env::args().next().unwrap_or_default();
    let name = PathBuf::from(&argv0)
        .file_name()
        .map(|n| n.to_string_lossy().trim_start_matches("pepper-").to_string())
        .unwrap_or_default();
    run_stage(
        &name,
        |cli: &Cli| cli.stage.paths(),
        pepper_config::load,
        |_, config| run(&argv0, &name, &config),
    )
}

fn run(argv0: &str, name: &str, config: &pepper_config::Config) -> anyhow::Result<()> {
    let stage =
        StageId::from_name(name).ok_or_else(|| anyhow::anyhow!("run me as pepper-<stage>, not {argv0}"))?;
    let ns = &config.ipc.namespace;
    let node = create_node(stage)?;
    let period = Duration::from_millis(config.supervisor.heartbeat_period_ms_of(name));
    let mut runtime = StageRuntime::new(&node, ns, stage, period)?;
    if stage != StageId::Hwio {
        log::info!("fake {name} running");
        while node.wait(period).is_ok() {
            runtime.tick();
        }
        return Ok(());
    }
    let safety = MessageSubscriber::<SafetyCommand>::new(&node, &pepper_shared_types::safety(ns))?;
    let arm_pub = MessagePublisher::<ArmState>::new(&node, &pepper_shared_types::arm_state(ns))?;
    let mut rpc = pepper_hwio::rpc::RpcClient::new(
        &config.arm.controller_host,
        config.arm.rpc_port,
        Duration::from_millis(config.arm.call_timeout_ms),
    );
    rpc.call("GetRobotErrorCode", &[], true)?;
    log::info!("fake hwio connected to the controller");
    let pick_file = std::env::var_os("PEPPER_FAKE_PICK_FILE").map(PathBuf::from);
    let started_ns = monotonic_ns();
    let mut safe_stopped = false;
    let mut last_seq = 0u64;
    let mut last_keepalive = Instant::now();
    let mut arm = bytemuck::Zeroable::zeroed();
    let identity = [
        1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0,
    ];
    while node.wait(Duration::ZERO).is_ok() {
        runtime.tick();
        safety.wait(Duration::from_millis(5))?;
        while let Some(cmd) = safety.receive()? {
            if cmd.validate().is_err() || cmd.sequence == last_seq {
                continue;
            }
            last_seq = cmd.sequence;
            if cmd.kind == SafetyCommandKind::SafeStop as u32 {
                safe_stopped = true;
                if cmd.issued_time_ns < started_ns {
                    // Issued before this process existed: the arm was stopped without us.
                    log::info!("fake hwio: starting in safe stop (command {})", cmd.sequence);
                    continue;
                }
                rpc.call("StopMotion", &[], true)?;
                log::info!("fake hwio: StopMotion sent for safety command {}", cmd.sequence);
            } else {
                safe_stopped = false;
                log::info!("fake hwio: resumed by safety command {}", cmd.sequence);
            }
        }
        if last_keepalive.elapsed() > Duration::from_millis(500) {
            last_keepalive = Instant::now();
            rpc.call("GetRobotErrorCode", &[], true)?;
        }
        let picking = pick_file.as_ref().is_some_and(|p| p.exists());
        let state: &mut ArmState = &mut arm;
        state.format_version = FORMAT_VERSION;
        state.time_ns = monotonic_ns();
        state.base_T_tool = identity;
        state.flags = ARM_FLAG_CONNECTED | ARM_FLAG_STREAM_FRESH | ARM_FLAG_EFFECTOR_OK;
        (state.phase, state.pick_request_id) = match (safe_stopped, picking) {
            (true, _) => (PickPhase::SafeStop as u32, 0),
            (false, true) => {
                state.flags |= ARM_FLAG_PICK_IN_PROGRESS;
                (PickPhase::Advance as u32, 1)
            }
            (false, false) => (PickPhase::Idle as u32, 0),
        };
        arm_pub.publish(state)?;
    }
    Ok(())
}
