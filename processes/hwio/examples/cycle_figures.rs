//! Measures the pick cycle's phase times on the emulators in real time (time_scale 1) and
//! prints them beside the paper's Figure 17: `cargo run -p pepper-hwio --example cycle_figures`.

use pepper_hwio::effector::{EffectorLink, LinkTimeouts};
use pepper_hwio::fr5::{Fr5, Fr5Settings};
use pepper_hwio::pick::{PickCycle, PickGeometry, PickSettings};
use pepper_sim::emulators::{
    Fr5Emulator, Fr5EmulatorConfig, HarvestJaws, HarvestPhysics, HarvestPhysicsConfig, InMemoryField,
    JawHook, Junction, Stm32Emulator, Stm32EmulatorConfig,
};
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};
use std::time::Duration;

fn main() -> anyhow::Result<()> {
    let cfg = pepper_config::Config::default();
    let targets = [[150.0, 600.0, 400.0], [0.0, 700.0, 450.0], [300.0, 550.0, 320.0]];
    let junctions = targets
        .iter()
        .enumerate()
        .map(|(i, t)| Junction {
            fruit_id: i as u64 + 1,
            position_base_mm: *t,
            occlusion: 0,
            harvested: false,
        })
        .collect();
    let emu = Fr5Emulator::start(Fr5EmulatorConfig {
        initial_pose: cfg.arm.initial_pose,
        ..Default::default()
    })?;
    let physics = Arc::new(Mutex::new(HarvestPhysics::new(
        HarvestPhysicsConfig::from_config(&cfg),
        Box::new(InMemoryField::new(junctions)),
    )));
    let pose = emu.pose_handle();
    let hook: Arc<dyn JawHook> = Arc::new(HarvestJaws::new(physics.clone(), move || pose.base_T_tool()));
    let board = Stm32Emulator::start(Stm32EmulatorConfig::default(), Some(hook))?;
    let mut arm = Fr5::new(&Fr5Settings {
        host: "127.0.0.1".into(),
        rpc_port: emu.rpc_addr().port(),
        state_port: emu.state_addr().port(),
        call_timeout: Duration::from_secs(5),
        stream_stale: Duration::from_millis(500),
    });
    anyhow::ensure!(
        arm.stream().wait_fresh(Duration::from_secs(10)),
        "stream not fresh"
    );
    let mut gripper = EffectorLink::open_serial(
        &board.device_path().to_string_lossy(),
        115_200,
        LinkTimeouts::from_config(&cfg.effector),
        cfg.effector.max_width_mm,
    )?;
    let cycle = PickCycle::new(
        PickGeometry::from_config(&cfg.arm),
        PickSettings::from_config(&cfg),
    );
    let abort = AtomicBool::new(false);
    println!(
        "paper Figure 17:      to P 1.95 s, cutting and gripping 2.35 s, depositing and returning 5.28 s"
    );
    let mut sums = (0.0, 0.0, 0.0);
    for t in targets {
        let rep = cycle.run(&mut arm, &mut gripper, t, &abort, &mut |_| {});
        let (a, b, c) = rep.paper_groups_s();
        sums = (sums.0 + a, sums.1 + b, sums.2 + c);
        println!(
            "target {t:?}: {:?} ({}); to P {a:.2} s, cutting and gripping {b:.2} s, depositing and returning {c:.2} s, total {:.2} s",
            rep.outcome,
            rep.reason,
            a + b + c
        );
        if std::env::var("FIGURES_VERBOSE").is_ok() {
            println!(
                "  per phase (s): {:?}",
                rep.phase_duration
                    .map(|d| (d.as_secs_f64() * 100.0).round() / 100.0)
            );
        }
    }
    let n = targets.len() as f64;
    println!(
        "mean: to P {:.2} s, cutting and gripping {:.2} s, depositing and returning {:.2} s, total {:.2} s",
        sums.0 / n,
        sums.1 / n,
        sums.2 / n,
        (sums.0 + sums.1 + sums.2) / n
    );
    println!(
        "in basket: {}",
        physics.lock().map(|p| p.counts().in_basket).unwrap_or(0)
    );
    Ok(())
}
