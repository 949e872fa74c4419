//! `pepper-sim`: the simulated field as a process. Builds the world from the config's seed,
//! starts the FR5 controller emulator (loopback TCP at `arm.controller_host:rpc_port`) and the
//! STM32 board emulator (a pty linked at `effector.device`), joins them through the harvest
//! physics, and publishes the world's true state to capture's `sim` backend.

use anyhow::Context;
use clap::Parser;
use pepper_config::StageArgs;
use pepper_shared_types::ipc::{create_node, MessagePublisher};
use pepper_shared_types::stage::{run_stage, StageRuntime};
use pepper_shared_types::time::monotonic_ns;
use pepper_shared_types::{services, SimWorldState, StageId};
use pepper_sim::emulators::{
    Fr5Emulator, Fr5EmulatorConfig, HarvestJaws, HarvestPhysics, HarvestPhysicsConfig, Stm32Emulator,
    Stm32EmulatorConfig,
};
use pepper_sim::live::{link_serial_device, unlink_serial_device, LiveWorld};
use pepper_sim::World;
use std::io::Write;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// How often the world state goes to the renderer (faster than the camera's 30 FPS).
const STATE_PERIOD: Duration = Duration::from_millis(10);

#[derive(Parser)]
#[command(about = "Simulated field: world state, FR5 and STM32 emulators")]
struct Cli {
    #[command(flatten)]
    stage: StageArgs,
}

fn main() {
    run_stage(
        "sim",
        |cli: &Cli| cli.stage.paths(),
        pepper_config::load,
        |_, config| run(&config),
    )
}

/// Where field events (harvests, pushes, damage) are logged: beside the frame ground truth.
fn events_path(cfg: &pepper_config::Config) -> Option<PathBuf> {
    let p = cfg.sim.ground_truth_path.as_ref()?;
    let mut name = p.file_stem().unwrap_or_default().to_os_string();
    name.push(".events.jsonl");
    Some(p.with_file_name(name))
}

fn run(config: &pepper_config::Config) -> anyhow::Result<()> {
    let ns = &config.ipc.namespace;
    let world = World::from_config(config).context("generating the field")?;
    log::info!(
        "field seed {}: {} plants, {} fruit, occlusion levels (none, light, moderate, heavy) {:?}",
        config.sim.seed,
        world.plants.len(),
        world.fruits.len(),
        world.level_counts()
    );
    let live = LiveWorld::new(world, monotonic_ns(), monotonic_ns).map_err(anyhow::Error::msg)?;

    let arm = &config.arm;
    let fr5 = Fr5Emulator::start(Fr5EmulatorConfig {
        host: arm.controller_host.clone(),
        rpc_port: arm.rpc_port,
        state_port: arm.state_port,
        time_scale: config.sim.time_scale,
        initial_pose: arm.initial_pose,
        tool: pepper_sim::emulators::kinematics::Tool::new(arm.tcp_in_flange_mm),
        ..Fr5EmulatorConfig::default()
    })
    .context("starting the FR5 controller emulator")?;
    log::info!(
        "FR5 emulator: XML-RPC on {}, state stream on {}",
        fr5.rpc_addr(),
        fr5.state_addr()
    );
    let pose = fr5.pose_handle();
    let physics = Arc::new(Mutex::new(HarvestPhysics::new(
        HarvestPhysicsConfig::from_config(config),
        Box::new(live.field()),
    )));
    let jaw_pose = pose.clone();
    let jaws = HarvestJaws::new(physics.clone(), move || jaw_pose.base_T_tool());
    let stm32 = Stm32Emulator::start(
        Stm32EmulatorConfig {
            max_width_mm: config.effector.max_width_mm,
            time_scale: config.sim.time_scale,
            ..Stm32EmulatorConfig::default()
        },
        Some(Arc::new(jaws)),
    )
    .context("starting the STM32 board emulator")?;
    let link = PathBuf::from(&config.effector.device);
    let pty = stm32.device_path().to_path_buf();
    link_serial_device(&link, &pty).map_err(anyhow::Error::msg)?;
    log::info!(
        "STM32 emulator on {} (linked at {})",
        pty.display(),
        link.display()
    );

    let result = serve(config, ns, &live, &pose, &physics);
    unlink_serial_device(&link, &pty);
    let counts = physics.lock().map(|p| p.counts()).ok();
    log::info!("harvest physics at exit: {counts:?}");
    drop(stm32);
    drop(fr5);
    result
}

fn serve(
    config: &pepper_config::Config,
    ns: &str,
    live: &LiveWorld,
    pose: &pepper_sim::emulators::Fr5PoseHandle,
    physics: &Mutex<HarvestPhysics>,
) -> anyhow::Result<()> {
    let node = create_node(StageId::Sim)?;
    let publisher = MessagePublisher::<SimWorldState>::new(&node, &services::sim_world(ns))?;
    let mut runtime = StageRuntime::new(
        &node,
        ns,
        StageId::Sim,
        Duration::from_millis(config.supervisor.heartbeat_period_ms),
    )?;
    let mut events = match events_path(config) {
        Some(p) => {
            if let Some(dir) = p.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
            }
            // Appended: a restarted pepper-sim (a new world) must not erase what the field
            // recorded before it died; a fruit harvested twice would then be a duplicate pick.
            let f = std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(&p)
                .with_context(|| format!("opening {}", p.display()))?;
            Some(std::io::BufWriter::new(f))
        }
        None => None,
    };
    let mut sequence = 0u64;
    let mut harvested = 0u64;
    loop {
        // Reports SIGTERM/SIGINT received by iceoryx2's handler.
        if node.wait(STATE_PERIOD).is_err() {
            log::info!("termination requested after {sequence} world states");
            break;
        }
        runtime.tick();
        let snap = pose.snapshot();
        // The solids follow every motion the arm executed since the last tick.
        physics
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .sweep(&pose.base_T_tool());
        sequence += 1;
        let msg = live.state_message(pose.base_T_tool_row_major(), snap.moving, sequence);
        publisher.publish(&msg)?;
        runtime.count_out();
        for e in live.take_events() {
            if matches!(e, pepper_sim::live::FieldEvent::Harvested { .. }) {
                harvested += 1;
            }
            if let Some(w) = &mut events {
                writeln!(w, "{}", serde_json::to_string(&e)?)?;
                w.flush()?;
            }
        }
        runtime.custom = [harvested, 0, 0, 0];
    }
    Ok(())
}
