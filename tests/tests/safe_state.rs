//! The safe state through the real supervisor: a stage death or hang reaches the FR5 controller
//! (the emulator, owned by this test) as StopMotion, by hwio when hwio is alive and over the
//! supervisor's own connection when hwio is the one that died; the run resumes once every stage
//! is healthy again. Latencies from the death to the controller receiving the stop are printed.
//!
//! hwio and planning are the fake stage here (tests/src/bin/fake_stage.rs): it plays hwio's side
//! of the SafetyCommand contract against the emulator.

mod safe_state_support;

use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use pepper_integration_tests::*;
use safe_state_support::*;
use std::time::{Duration, Instant};

fn config(ns: &str, rpc_port: u16) -> String {
    format!(
        r#"
[ipc]
namespace = "{ns}"
[arm]
controller_host = "127.0.0.1"
rpc_port = {rpc_port}
call_timeout_ms = 2000
[effector]
device = "/nonexistent/pepper-test-effector"
[supervisor]
stages = ["hwio", "planning", "probe"]
heartbeat_period_ms = 100
heartbeat_deadline_ms = 600
restart_backoff_initial_ms = 100
restart_backoff_max_ms = 400
max_restarts = 100
resume_settle_ms = 300
"#
    )
}

fn latest_pid(run: &Spawned, stage: &str) -> i32 {
    run.seen
        .iter()
        .rev()
        .find(|l| l.contains(&format!("started {stage} (pid")))
        .and_then(|l| started_pid(l))
        .expect("stage pid")
}

/// The controller's receipt of the first StopMotion after `since`; on timeout, shows the
/// supervisor's output.
fn wait_stop(ctl: &Controller, run: &mut Spawned, since: Instant, what: &str) -> Instant {
    match ctl.wait_stop_after(since, GENEROUS) {
        Some(at) => at,
        None => {
            run.drain(Duration::from_secs(2));
            panic!("no {what}");
        }
    }
}

fn wait_resumed(run: &mut Spawned) {
    run.wait_for("resume", GENEROUS, |l| {
        l.contains("every stage healthy again: Resume")
    });
}

#[test]
fn stage_deaths_and_hangs_stop_the_arm_at_the_controller_then_resume() {
    let ctl = Controller::start();
    let ns = unique_namespace("safestate");
    let cfg = write_config("safestate", &config(&ns, ctl.rpc_port()));
    let pick_file = cfg.with_file_name("picking");
    let _ = std::fs::remove_file(&pick_file);
    let bins = bin_dir_with_fakes("safestate", &["hwio", "planning"]);
    let cfg_s = path_str(&cfg);
    let mut run = Spawned::with_env(
        &bin_dir().join("pepper"),
        &["run", "--config", &cfg_s],
        &repo_root(),
        &[
            ("PEPPER_BIN_DIR", &path_str(&bins)),
            ("PEPPER_FAKE_PICK_FILE", &path_str(&pick_file)),
        ],
    );
    run.wait_for("all healthy", GENEROUS, |l| l.contains("all 3 stages healthy"));
    let mut via_hwio = Vec::new();
    let mut direct = Vec::new();

    // planning dies: hwio is alive and stops the arm on the SafetyCommand.
    for _ in 0..5 {
        let pid = latest_pid(&run, "planning");
        let killed = Instant::now();
        kill(Pid::from_raw(pid), Signal::SIGKILL).expect("kill planning");
        let at = wait_stop(&ctl, &mut run, killed, "StopMotion after planning died");
        via_hwio.push(at.duration_since(killed));
        wait_resumed(&mut run);
    }

    // hwio dies: the supervisor stops the arm over its own connection.
    for _ in 0..5 {
        let pid = latest_pid(&run, "hwio");
        let killed = Instant::now();
        kill(Pid::from_raw(pid), Signal::SIGKILL).expect("kill hwio");
        let at = wait_stop(&ctl, &mut run, killed, "StopMotion after hwio died");
        direct.push(at.duration_since(killed));
        run.wait_for("direct stop acknowledged", GENEROUS, |l| {
            l.contains("StopMotion acknowledged by the controller")
        });
        // (the fake hwio beats only once connected: resumed means reconnected)
        wait_resumed(&mut run);
    }

    // A non-critical stage dying while idle does not stop the arm...
    let pid = latest_pid(&run, "probe");
    let idle_kill = Instant::now();
    kill(Pid::from_raw(pid), Signal::SIGKILL).expect("kill probe");
    run.wait_for("probe back", GENEROUS, |l| {
        l.contains("started probe (pid") && started_pid(l) != Some(pid)
    });
    run.wait_for("probe healthy", GENEROUS, |l| l.contains("probe healthy"));
    std::thread::sleep(Duration::from_millis(500));
    assert!(
        ctl.stops_after(idle_kill).is_empty(),
        "idle probe death must not stop the arm"
    );
    // ...but during a pick it does.
    std::fs::write(&pick_file, b"1").expect("pick file");
    std::thread::sleep(Duration::from_millis(300));
    let pid = latest_pid(&run, "probe");
    let killed = Instant::now();
    kill(Pid::from_raw(pid), Signal::SIGKILL).expect("kill probe");
    let at = wait_stop(&ctl, &mut run, killed, "StopMotion after a death mid-pick");
    via_hwio.push(at.duration_since(killed));
    run.wait_for("mid-pick reason", GENEROUS, |l| l.contains("during a pick"));
    std::fs::remove_file(&pick_file).expect("rm pick file");
    wait_resumed(&mut run);

    // hwio hangs (SIGSTOP): found by its heartbeat deadline, killed, then the direct stop.
    let pid = latest_pid(&run, "hwio");
    let stopped = Instant::now();
    kill(Pid::from_raw(pid), Signal::SIGSTOP).expect("sigstop hwio");
    let at = wait_stop(&ctl, &mut run, stopped, "StopMotion after hwio hung");
    let hang_to_stop = at.duration_since(stopped);
    run.wait_for("hwio hang", GENEROUS, |l| {
        l.contains(&format!("hwio (pid {pid}) failed: no heartbeat"))
    });
    wait_resumed(&mut run);

    let (p50, p99, max) = percentiles_ms(&via_hwio);
    eprintln!("death -> StopMotion at the controller via hwio: n {} p50 {p50:.1} ms p99 {p99:.1} ms max {max:.1} ms", via_hwio.len());
    let (p50, p99, max) = percentiles_ms(&direct);
    eprintln!("hwio death -> StopMotion at the controller, direct: n {} p50 {p50:.1} ms p99 {p99:.1} ms max {max:.1} ms", direct.len());
    eprintln!(
        "hwio SIGSTOP -> StopMotion (includes the 600 ms heartbeat deadline): {:.1} ms",
        hang_to_stop.as_secs_f64() * 1e3
    );
    eprintln!(
        "controller: most command connections at once {}",
        ctl.emu.max_concurrent_rpc_clients()
    );
    assert!(
        hang_to_stop >= Duration::from_millis(400),
        "a hang is a missed deadline"
    );
    for d in via_hwio.iter().chain(&direct) {
        assert!(*d < Duration::from_secs(5), "a stop took {d:?}");
    }
    run.signal(Signal::SIGTERM);
    assert!(run.wait_exit(GENEROUS).success());
    let _ = std::fs::remove_dir_all(&bins);
}
