//! Measures the pick cycle's phase times on the emulators in real time (time_scale 1) and
//! prints them beside the paper's Figure 17: `cargo run -p pepper-hwio --example cycle_figures`.
//! Five cycles on the same targets, each on fresh emulators, in one run, with the same arm
//! speed: the paper's (every leg stops, the jaws open at P, release above the basket centre),
//! each of the three changes alone (jaws open on the way to P, the retreat blended into the
//! move to the basket, release on the way home), and all three (the defaults).

use pepper_hwio::effector::{EffectorLink, LinkTimeouts};
use pepper_hwio::fr5::{Fr5, Fr5Settings};
use pepper_hwio::pick::{PickCycle, PickGeometry, PickSettings};
use pepper_shared_types::{PickOutcome, PICK_PHASES_TIMED};
use pepper_sim::emulators::{
    Fr5Emulator, Fr5EmulatorConfig, HarvestJaws, HarvestPhysics, HarvestPhysicsConfig, InMemoryField,
    JawHook, Junction, Stm32Emulator, Stm32EmulatorConfig,
};
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};
use std::time::Duration;

const TARGETS: [[f64; 3]; 3] = [[150.0, 600.0, 400.0], [0.0, 700.0, 450.0], [300.0, 550.0, 320.0]];

/// What one cycle variant measured: mean seconds over the targets.
struct Measured {
    /// To P, cutting and gripping, depositing and returning (the paper's Figure 17 groups).
    groups: (f64, f64, f64),
    /// Per timed phase (`PickPhase as usize - 1`).
    phases: [f64; PICK_PHASES_TIMED],
}

/// Runs the targets on fresh emulators with `cfg`.
fn measure(name: &str, cfg: &pepper_config::Config) -> anyhow::Result<Measured> {
    let targets = TARGETS;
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
        HarvestPhysicsConfig::from_config(cfg),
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
        PickSettings::from_config(cfg),
    );
    let abort = AtomicBool::new(false);
    println!("{name}:");
    let mut sums = (0.0, 0.0, 0.0);
    let mut phase_sums = [0.0; PICK_PHASES_TIMED];
    for t in targets {
        let rep = cycle.run(&mut arm, &mut gripper, t, &abort, &mut |_| {});
        anyhow::ensure!(
            rep.outcome == PickOutcome::Success,
            "{name}: target {t:?}: {:?} ({})",
            rep.outcome,
            rep.reason
        );
        let (a, b, c) = rep.paper_groups_s();
        sums = (sums.0 + a, sums.1 + b, sums.2 + c);
        for (s, d) in phase_sums.iter_mut().zip(rep.phase_duration) {
            *s += d.as_secs_f64();
        }
        println!(
            "  target {t:?}: {:?} ({}); to P {a:.2} s, cutting and gripping {b:.2} s, depositing and returning {c:.2} s, total {:.2} s",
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
    let mean = (sums.0 / n, sums.1 / n, sums.2 / n);
    println!(
        "  mean: to P {:.2} s, cutting and gripping {:.2} s, depositing and returning {:.2} s, total {:.2} s; in basket {}",
        mean.0,
        mean.1,
        mean.2,
        mean.0 + mean.1 + mean.2,
        physics.lock().map(|p| p.counts().in_basket).unwrap_or(0)
    );
    Ok(Measured {
        groups: mean,
        phases: phase_sums.map(|s| s / n),
    })
}

fn main() -> anyhow::Result<()> {
    let ours = pepper_config::Config::default();
    let mut paper = ours.clone();
    paper.arm.open_during_approach = false;
    paper.arm.retreat_blend_mm = 0.0;
    paper.arm.unload_radius_mm = 0.0;
    // Each change alone on the paper's cycle, then all of them (the defaults).
    let mut open = paper.clone();
    open.arm.open_during_approach = ours.arm.open_during_approach;
    let mut blend = paper.clone();
    blend.arm.retreat_blend_mm = ours.arm.retreat_blend_mm;
    let mut unload = paper.clone();
    unload.arm.unload_radius_mm = ours.arm.unload_radius_mm;
    let variants = [
        ("paper's cycle", paper),
        ("+ open on the way to P", open),
        ("+ retreat blended", blend),
        ("+ release on the way home", unload),
        ("configured (all three)", ours.clone()),
    ];
    println!(
        "paper Figure 17: to P 1.95 s, cutting and gripping 2.35 s, depositing and returning 5.28 s, total 9.58 s (9.8 with convergence)"
    );
    let mut rows = Vec::new();
    for (name, cfg) in &variants {
        rows.push((*name, measure(name, cfg)?));
    }
    println!(
        "\nmean s over {} targets, same arm speed ({} %), emulators in real time:",
        TARGETS.len(),
        ours.arm.speed_percent
    );
    println!(
        "| cycle | to P | opening | advance | cut+grip | retreat | to unload | release | home | to P (Fig. 17) | cutting and gripping | depositing and returning | total |"
    );
    println!("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |");
    println!("| paper, Figure 17 | | | | | | | | | 1.95 | 2.35 | 5.28 | 9.58 |");
    for (name, m) in &rows {
        let p: Vec<String> = m.phases.iter().map(|s| format!("{s:.2}")).collect();
        let (a, b, c) = m.groups;
        println!(
            "| {name} | {} | {a:.2} | {b:.2} | {c:.2} | {:.2} |",
            p.join(" | "),
            a + b + c
        );
    }
    let total = |m: &Measured| m.groups.0 + m.groups.1 + m.groups.2;
    let (old, new) = (&rows[0].1, &rows[rows.len() - 1].1);
    println!(
        "configured / paper's cycle: total {:.2} ({:.2} s -> {:.2} s)",
        total(new) / total(old),
        total(old),
        total(new)
    );
    Ok(())
}
