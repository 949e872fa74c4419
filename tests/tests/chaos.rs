//! `pepper chaos` on the process graph (capture, tracking, planning, hwio, probe; inference in
//! the harvest), with the FR5 and STM32 emulators owned by the test: every blow is recovered, the arm gets its stop whenever hwio or planning died, a stage
//! hung or a pick was under way, and the harvest log keeps every committed record, once.

use pepper_sim::emulators::Stm32EmulatorConfig;
use pepper_test_fixture::*;
use std::path::Path;
use std::time::Duration;

/// Runs `pepper chaos --config CFG --seed S --kills N --min-gap-ms A --max-gap-ms B ARGS --json`;
/// its exit success and its JSON report.
fn run_chaos(cfg: &Path, blows: [&str; 4], args: &[&str], timeout: Duration) -> (bool, serde_json::Value) {
    let cfg = path_str(cfg);
    let [seed, kills, min_gap, max_gap] = blows;
    let mut all = vec!["chaos", "--config", &cfg, "--seed", seed, "--kills", kills];
    all.extend_from_slice(&["--min-gap-ms", min_gap, "--max-gap-ms", max_gap]);
    all.extend_from_slice(args);
    all.push("--json");
    let mut chaos = Spawned::pepper(&all);
    let status = chaos.wait_exit(timeout);
    chaos.drain(Duration::from_secs(5));
    let line = chaos
        .seen
        .iter()
        .find(|l| l.starts_with('{'))
        .unwrap_or_else(|| panic!("no JSON report (exit {status})"))
        .clone();
    let v: serde_json::Value = serde_json::from_str(&line).expect("json");
    eprintln!("chaos report: {v}");
    (status.success(), v)
}

/// Every blow that must stop the arm (hwio, planning or the world killed, a hang, a blow
/// mid-pick) stopped it, within 5 s when there is an arm to time.
fn assert_arm_stopped_when_needed(v: &serde_json::Value, timed: bool) {
    for r in v["rounds"].as_array().expect("rounds") {
        let stage = r["stage"].as_str().unwrap_or("?");
        if matches!(stage, "hwio" | "planning" | "sim") || r["signal"] == "SIGSTOP" || r["mid_pick"] == true {
            assert_eq!(r["stop_issued"], true, "no safe stop for {r}");
            if timed {
                let ms = r["arm_stop_ms"]
                    .as_f64()
                    .unwrap_or_else(|| panic!("arm never stopped: {r}"));
                assert!(ms < 5000.0, "arm stop took {ms} ms: {r}");
            }
        }
    }
}

#[test]
fn chaos_kills_and_a_hang_are_recovered_with_the_arm_stopped() {
    let ctl = Controller::at_initial_pose(1.0);
    let board = start_board(Stm32EmulatorConfig::default());
    // The graph in pipeline order (inference needs a model file: left out here); binary()
    // panics for a stage this build lacks.
    let stages = ["capture", "tracking", "planning", "hwio", "probe"];
    for s in stages {
        binary(&format!("pepper-{s}"));
    }
    assert!(stages.contains(&"capture") && stages.contains(&"probe"));
    let ns = unique_namespace("chaos");
    let dir = fresh_temp_dir("chaos");
    let log_path = dir.join("harvest.sqlite");
    let toml = synthetic_camera_toml(&ns, 160, 120, 30)
        + &loopback_arm_toml(ctl.rpc_port(), ctl.state_port())
        + &format!(
            "[effector]\ndevice = \"{dev}\"\n[planning]\nharvest_log_path = \"{log}\"\n",
            dev = board.device_path().display(),
            log = log_path.display(),
        )
        + &supervisor_toml(&stages, 800)
        + "restart_backoff_max_ms = 800\nmax_restarts = 100\nresume_settle_ms = 300\n";
    let cfg = write_config_in(&dir, &toml);
    let (ok, v) = run_chaos(&cfg, ["11", "8", "200", "1500"], &[], Duration::from_secs(600));
    assert_eq!(v["not_recovered"], 0, "every stage came back");
    assert_eq!(v["sigstops"], 1, "one hang");
    assert_arm_stopped_when_needed(&v, stages.contains(&"hwio"));
    if stages.contains(&"planning") {
        assert_eq!(v["duplicate_picks"], 0);
        assert_eq!(v["lost_records"], 0);
        assert_eq!(v["harvest_log_integrity"], "ok");
    }
    assert!(ok, "pepper chaos failed: {v}");
}

/// With the simulated world in the graph (it hosts both emulators), chaos also kills the world:
/// the hardware disappears and comes back, and every stage recovers.
#[test]
fn chaos_with_the_simulated_world_in_the_graph() {
    // These stages must be built: binary() panics otherwise (no silent skip).
    for stage in ["pepper-sim", "pepper-hwio", "pepper-planning"] {
        binary(stage);
    }
    let (rpc, state) = (free_port(), free_port());
    let ns = unique_namespace("chaossim");
    let dir = fresh_temp_dir("chaossim");
    let toml = format!(
        r#"
[ipc]
namespace = "{ns}"
[camera]
backend = "sim"
width = 424
height = 240
fps = 15
[arm]
controller_host = "127.0.0.1"
rpc_port = {rpc}
state_port = {state}
[effector]
device = "{dev}"
[planning]
harvest_log_path = "{log}"
[sim]
time_scale = 4.0
[supervisor]
stages = ["sim", "capture", "planning", "hwio", "probe"]
heartbeat_deadline_ms = 1500
restart_backoff_max_ms = 1000
max_restarts = 100
"#,
        dev = dir.join("effector").display(),
        log = dir.join("harvest.sqlite").display(),
    );
    let cfg = write_config_in(&dir, &toml);
    let (ok, v) = run_chaos(&cfg, ["5", "6", "300", "1000"], &[], Duration::from_secs(600));
    assert_eq!(v["not_recovered"], 0, "every stage came back");
    let rounds = v["rounds"].as_array().expect("rounds");
    assert!(rounds.iter().any(|r| r["stage"] == "sim"), "the world was killed");
    for r in rounds {
        if matches!(r["stage"].as_str(), Some("hwio" | "planning" | "sim")) || r["signal"] == "SIGSTOP" {
            assert_eq!(r["stop_issued"], true, "no safe stop for {r}");
        }
    }
    assert_eq!(v["lost_records"], 0);
    assert_eq!(v["harvest_log_integrity"], "ok");
    assert!(ok, "pepper chaos failed: {v}");
}

/// Chaos during a real simulated harvest: the shipped `config/sim.toml` graph (the detector
/// included) with fruit going into the basket while stages die. The harvest log must keep every
/// committed record, no fruit may be attempted after it was picked, and the field must still be
/// finished afterwards.
#[test]
fn chaos_during_a_real_harvest_loses_nothing_and_the_field_is_finished() {
    let ns = unique_namespace("chaosharvest");
    let dir = fresh_temp_dir("chaos-harvest");
    let cfg_path = ShippedConfig::with_namespace(&ns, &dir)
        .set("sim", "plants", 2i64)
        .set("sim", "plants_per_row", 2i64)
        .set("sim", "time_scale", 4.0)
        .set("supervisor", "max_restarts", 100i64)
        .set("supervisor", "startup_timeout_ms", 60_000i64)
        .write_in(&dir);
    let (ok, v) = run_chaos(
        &cfg_path,
        ["3", "8", "300", "2000"],
        &["--finish-timeout-s", "300"],
        Duration::from_secs(900),
    );
    assert!(ok, "pepper chaos failed: {v}");
    assert_eq!(v["not_recovered"], 0, "every stage came back");
    assert!(
        v["attempts_seen"].as_u64().unwrap_or(0) >= 1,
        "picks happened: {v}"
    );
    assert_eq!(v["duplicate_picks"], 0);
    assert_eq!(v["lost_records"], 0);
    assert_eq!(v["harvest_log_integrity"], "ok");
    assert_eq!(
        v["harvest_completed"], true,
        "the field was finished after the blows"
    );
    assert_arm_stopped_when_needed(&v, true);
    // Ground truth: the field's own harvest events; no fruit leaves the plant twice, and every
    // success in the log is one of them.
    let events = std::fs::read_to_string(dir.join("truth.events.jsonl")).unwrap_or_default();
    let mut harvested: Vec<u64> = events
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|e| e["event"] == "harvested")
        .filter_map(|e| e["fruit_id"].as_u64())
        .collect();
    let n = harvested.len();
    harvested.sort_unstable();
    harvested.dedup();
    assert_eq!(harvested.len(), n, "a fruit was harvested twice");
    // Issue 17: nothing lost from the count. Every fruit off the plant is a success in the log
    // (a pick interrupted with its fruit in the jaws is finished by hwio's recovery and settled
    // from its journal), and every success is a fruit off the plant.
    let log = pepper_planning::harvest_log::HarvestLog::open_read_only(&dir.join("harvest.sqlite"))
        .expect("harvest log");
    let mut successes = 0;
    for run in log.runs().expect("runs") {
        for a in log.attempts(run.run_id).expect("attempts") {
            successes += usize::from(a.outcome.as_deref() == Some("success"));
            assert!(
                a.outcome.is_some(),
                "an attempt left open after the clean stop: {a:?}"
            );
        }
    }
    assert_eq!(
        n, successes,
        "fruit taken off the plant (the field's events) == successes in the log"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
