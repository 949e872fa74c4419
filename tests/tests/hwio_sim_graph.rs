//! The simulated harvest's hardware path as it runs by default: `pepper run` with
//! stages = ["sim", "hwio"]; pepper-sim's emulators behind the wires, pepper-hwio driving them,
//! this test as planning. A pick at a true junction of the seeded world cuts that fruit, and
//! the world reports it harvested.
//!
//! Needs `cargo build -p pepper-sim -p pepper-hwio -p pepper-supervisor --bins` first.

use pepper_hwio::pick::PickGeometry;
use pepper_shared_types::ipc::{create_named_node, init_logging, MessageSubscriber, RequestClient};
use pepper_shared_types::{
    ArmState, PickOutcome, PickPhase, PickRequest, PickResult, SimWorldState, ARM_FLAG_CONNECTED,
    ARM_FLAG_EFFECTOR_OK, ARM_FLAG_STREAM_FRESH,
};
use pepper_test_fixture::*;
use std::time::{Duration, Instant};

#[test]
fn a_pick_through_pepper_sim_harvests_a_true_fruit() {
    init_logging();
    let ns = unique_namespace("hwiosimgraph");
    let dir = fresh_temp_dir("hwio-graph");
    let toml = format!("[ipc]\nnamespace = \"{ns}\"\n")
        + &loopback_arm_toml(free_port(), free_port())
        + &format!(
            r#"motion_timeout_ms = 120000
[effector]
device = "{device}"
[sim]
time_scale = 8.0
# A still field: the test aims at the junction where the world put it.
wind_amplitude_mm = 0.0
[supervisor]
stages = ["sim", "hwio"]
heartbeat_deadline_ms = 5000
startup_timeout_ms = 60000
"#,
            device = dir.join("effector").display(),
        );
    let cfg_path = write_config_in(&dir, &toml);
    let cfg = pepper_config::load(&cfg_path).expect("valid config");
    // The world pepper-sim will build from the same seed: pick an unoccluded junction whose
    // pick plan fits the workspace box.
    let world = pepper_sim::World::from_config(&cfg).expect("world");
    let geometry = PickGeometry::from_config(&cfg.arm);
    let target = world
        .junctions()
        .into_iter()
        .filter(|j| j.occlusion_level == 0)
        .find(|j| geometry.plan(j.position_base_mm).is_ok())
        .expect("an unoccluded, reachable junction in the seeded world");

    let node = create_named_node("hwiosimgraph").expect("node");
    let client = RequestClient::<PickRequest, PickResult>::new(&node, &pepper_shared_types::pick(&ns))
        .expect("client");
    let arm_state =
        MessageSubscriber::<ArmState>::new(&node, &pepper_shared_types::arm_state(&ns)).expect("arm state");
    let world_state =
        MessageSubscriber::<SimWorldState>::new(&node, &pepper_shared_types::sim_world(&ns)).expect("world");
    let mut run = Spawned::pepper_run(&cfg_path);
    run.wait_for("hwio ready", GENEROUS, |l| {
        l.contains("[hwio]") && l.contains("ready for picks")
    });

    // Ready and not stopped (a supervisor safe stop, e.g. after a restart, lasts until its
    // Resume).
    let want = ARM_FLAG_CONNECTED | ARM_FLAG_STREAM_FRESH | ARM_FLAG_EFFECTOR_OK;
    let deadline = Instant::now() + GENEROUS;
    loop {
        let mut ready = false;
        while let Ok(Some(s)) = arm_state.receive() {
            ready = s.phase == PickPhase::Idle as u32 && s.flags & want == want;
        }
        if ready {
            break;
        }
        assert!(Instant::now() < deadline, "hwio never idle and ready");
        let _ = arm_state.wait(Duration::from_millis(20));
    }
    let req = pick_request(1, 1, target.position_base_mm);
    let pending = client.send(&req).expect("send");
    assert_eq!(pending.number_of_server_connections(), 1);
    let deadline = Instant::now() + GENEROUS;
    let mut phases = Vec::new();
    let result = loop {
        while let Ok(Some(s)) = arm_state.receive() {
            if s.pick_request_id == 1 && phases.last() != Some(&s.phase) {
                phases.push(s.phase);
            }
        }
        if let Some(r) = client.receive(&pending).expect("receive") {
            break r;
        }
        assert!(Instant::now() < deadline, "no pick result");
        let _ = node.wait(Duration::from_millis(10));
    };
    assert_eq!(
        PickOutcome::from_u32(result.outcome),
        Some(PickOutcome::Success),
        "fruit {} at {:?}: {}",
        target.fruit_id,
        target.position_base_mm,
        result.reason_text()
    );
    assert!(
        phases.contains(&(PickPhase::CutAndGrip as u32)) && phases.contains(&(PickPhase::Release as u32)),
        "{phases:?}"
    );
    // The world took the fruit away.
    let deadline = Instant::now() + GENEROUS;
    loop {
        let mut harvested = false;
        while let Ok(Some(w)) = world_state.receive() {
            harvested = w.is_harvested(target.fruit_id);
        }
        if harvested {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "the world never marked fruit {} harvested",
            target.fruit_id
        );
        let _ = world_state.wait(Duration::from_millis(20));
    }
    assert!(run.stop_with(nix::sys::signal::Signal::SIGINT).success());
    let _ = std::fs::remove_dir_all(&dir);
}
