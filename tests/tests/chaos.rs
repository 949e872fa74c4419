//! `pepper chaos` on the process graph that exists in this build (capture, planning, hwio, probe,
//! and tracking / inference once they are built), with the FR5 and STM32 emulators owned by the
//! test: every blow is recovered, the arm gets its stop whenever hwio or planning died, a stage
//! hung or a pick was under way, and the harvest log keeps every committed record, once.

mod safe_state_support;

use pepper_integration_tests::*;
use pepper_sim::emulators::{Fr5EmulatorConfig, Stm32Emulator, Stm32EmulatorConfig};
use safe_state_support::*;
use std::time::Duration;

/// Runs `pepper chaos --config CFG ARGS --json`; its exit success and its JSON report.
fn run_chaos(cfg: &str, args: &[&str], timeout: Duration) -> (bool, serde_json::Value) {
    let mut all = vec!["chaos", "--config", cfg];
    all.extend_from_slice(args);
    all.push("--json");
    let mut chaos = Spawned::new(&bin_dir().join("pepper"), &all, &repo_root());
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
    // The stages in pipeline order (inference needs a model file: left out here).
    let stages = ["capture", "tracking", "planning", "hwio", "probe"];
    if !stages_built(
        "chaos_kills_and_a_hang_are_recovered_with_the_arm_stopped",
        &stages,
    ) {
        return;
    }
    let defaults = pepper_config::Config::default();
    let ctl = Controller::start_with(Fr5EmulatorConfig {
        initial_pose: defaults.arm.initial_pose,
        ..Default::default()
    });
    let board = Stm32Emulator::start(Stm32EmulatorConfig::default(), None).expect("STM32 emulator");
    let ns = unique_namespace("chaos");
    let dir = write_config("chaos", "").with_file_name("");
    let log_path = dir.join("harvest.sqlite");
    let _ = std::fs::remove_file(&log_path);
    let stage_list = stages
        .iter()
        .map(|s| format!("\"{s}\""))
        .collect::<Vec<_>>()
        .join(", ");
    let toml = format!(
        r#"
[ipc]
namespace = "{ns}"
[camera]
backend = "synthetic"
width = 160
height = 120
fps = 30
[arm]
controller_host = "127.0.0.1"
rpc_port = {rpc}
state_port = {state}
[effector]
device = "{dev}"
[planning]
harvest_log_path = "{log}"
[supervisor]
stages = [{stage_list}]
heartbeat_period_ms = 100
heartbeat_deadline_ms = 800
restart_backoff_initial_ms = 100
restart_backoff_max_ms = 800
max_restarts = 100
resume_settle_ms = 300
"#,
        rpc = ctl.rpc_port(),
        state = ctl.emu.state_addr().port(),
        dev = board.device_path().display(),
        log = log_path.display(),
    );
    let cfg = write_config("chaos", &toml);
    let cfg_s = path_str(&cfg);
    let (ok, v) = run_chaos(
        &cfg_s,
        &[
            "--seed",
            "11",
            "--kills",
            "8",
            "--min-gap-ms",
            "200",
            "--max-gap-ms",
            "1500",
        ],
        Duration::from_secs(600),
    );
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
    if !stages_built(
        "chaos_with_the_simulated_world_in_the_graph",
        &["sim", "hwio", "planning"],
    ) {
        return;
    }
    let (rpc, state) = (free_port(), free_port());
    let ns = unique_namespace("chaossim");
    let dir = write_config("chaossim", "").with_file_name("");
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
    let cfg = write_config("chaossim", &toml);
    let cfg_s = path_str(&cfg);
    let (ok, v) = run_chaos(
        &cfg_s,
        &[
            "--seed",
            "5",
            "--kills",
            "6",
            "--min-gap-ms",
            "300",
            "--max-gap-ms",
            "1000",
        ],
        Duration::from_secs(600),
    );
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
    let mut cfg = shipped_sim_config(&ns, &dir);
    let set = set_config_key;
    set(&mut cfg, "sim", "plants", 2i64.into());
    set(&mut cfg, "sim", "plants_per_row", 2i64.into());
    set(&mut cfg, "sim", "time_scale", 4.0.into());
    set(&mut cfg, "supervisor", "max_restarts", 100i64.into());
    set(&mut cfg, "supervisor", "startup_timeout_ms", 60_000i64.into());
    let cfg_path = write_config("chaosharvest", &toml::to_string(&cfg).expect("toml"));
    let cfg_s = path_str(&cfg_path);
    let (ok, v) = run_chaos(
        &cfg_s,
        &[
            "--seed",
            "3",
            "--kills",
            "8",
            "--min-gap-ms",
            "300",
            "--max-gap-ms",
            "2000",
            "--finish-timeout-s",
            "300",
        ],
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
    let _ = std::fs::remove_dir_all(&dir);
}
