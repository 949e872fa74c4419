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

/// Kills per kind (PEPPER_SAFE_STATE_ROUNDS; more for a measurement run, 5 in CI).
fn rounds() -> usize {
    std::env::var("PEPPER_SAFE_STATE_ROUNDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(5)
}

/// Like `wait_for`, but also accepts a line already read.
fn seen_or_wait(run: &mut Spawned, what: &str, needle: &str) {
    if !run.seen.iter().any(|l| l.contains(needle)) {
        run.wait_for(what, GENEROUS, |l| l.contains(needle));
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
    for _ in 0..rounds() {
        let pid = latest_pid(&run, "planning");
        let killed = Instant::now();
        kill(Pid::from_raw(pid), Signal::SIGKILL).expect("kill planning");
        let at = wait_stop(&ctl, &mut run, killed, "StopMotion after planning died");
        via_hwio.push(at.duration_since(killed));
        wait_resumed(&mut run);
    }

    // hwio dies: the supervisor stops the arm over its own connection.
    for _ in 0..rounds() {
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

/// The same contract with the real hwio, on both emulators (FR5 over loopback, STM32 over a pty):
/// planning's death is stopped by hwio, hwio's own death by the supervisor (arm and
/// end-effector), and a probe death in the middle of a pick this test asked for aborts the pick.
#[test]
fn real_hwio_stops_the_arm_and_the_supervisor_stops_it_when_hwio_dies() {
    use pepper_shared_types::ipc::{create_named_node, MessageSubscriber, RequestClient};
    use pepper_shared_types::{ArmState, PickOutcome, PickPhase, PickRequest, PickResult, FORMAT_VERSION};
    use pepper_sim::emulators::{Fr5EmulatorConfig, Stm32Emulator, Stm32EmulatorConfig};

    if !stages_built(
        "real_hwio_stops_the_arm_and_the_supervisor_stops_it_when_hwio_dies",
        &["hwio", "planning"],
    ) {
        return;
    }
    let defaults = pepper_config::Config::default();
    let ctl = Controller::start_with(Fr5EmulatorConfig {
        initial_pose: defaults.arm.initial_pose,
        ..Default::default()
    });
    let board = Stm32Emulator::start(Stm32EmulatorConfig::default(), None).expect("STM32 emulator");
    let ns = unique_namespace("realhwio");
    let cfg_path = write_config("realhwio", "");
    let log_path = cfg_path.with_file_name("harvest.sqlite");
    let toml = config(&ns, ctl.rpc_port())
        .replace(
            "[effector]\ndevice = \"/nonexistent/pepper-test-effector\"",
            &format!("[effector]\ndevice = \"{}\"", board.device_path().display()),
        )
        .replace(
            "call_timeout_ms = 2000",
            &format!(
                "call_timeout_ms = 2000\nstate_port = {}",
                ctl.emu.state_addr().port()
            ),
        )
        + &format!("[planning]\nharvest_log_path = \"{}\"\n", log_path.display());
    let cfg = write_config("realhwio", &toml);
    let cfg_s = path_str(&cfg);
    let mut run = Spawned::new(
        &bin_dir().join("pepper"),
        &["run", "--config", &cfg_s],
        &repo_root(),
    );
    run.wait_for("all healthy", GENEROUS, |l| l.contains("all 3 stages healthy"));
    seen_or_wait(&mut run, "hwio ready", "ready for picks");
    let mut via_hwio = Vec::new();
    let mut direct = Vec::new();

    for _ in 0..3 {
        let pid = latest_pid(&run, "planning");
        let killed = Instant::now();
        kill(Pid::from_raw(pid), Signal::SIGKILL).expect("kill planning");
        let at = wait_stop(&ctl, &mut run, killed, "StopMotion from hwio after planning died");
        via_hwio.push(at.duration_since(killed));
        wait_resumed(&mut run);
        run.wait_for("hwio back home", GENEROUS, |l| l.contains("accepting picks"));
    }
    for _ in 0..3 {
        let pid = latest_pid(&run, "hwio");
        let board_before = board.commands().len();
        let killed = Instant::now();
        kill(Pid::from_raw(pid), Signal::SIGKILL).expect("kill hwio");
        let at = wait_stop(&ctl, &mut run, killed, "direct StopMotion after hwio died");
        direct.push(at.duration_since(killed));
        run.wait_for("direct stop", GENEROUS, |l| {
            l.contains("StopMotion acknowledged by the controller")
        });
        let deadline = Instant::now() + GENEROUS;
        while !board.commands()[board_before..]
            .iter()
            .any(|(_, c)| format!("{c:?}").starts_with("Stop"))
        {
            assert!(Instant::now() < deadline, "the end-effector never got its stop");
            std::thread::sleep(Duration::from_millis(20));
        }
        run.wait_for("hwio ready again", GENEROUS, |l| l.contains("ready for picks"));
        wait_resumed(&mut run);
        run.wait_for("hwio back home", GENEROUS, |l| l.contains("accepting picks"));
    }

    // A pick of our own (we play planning's part), and the probe dies in the middle of it.
    let node = create_named_node("safestatetest").expect("node");
    let client = RequestClient::<PickRequest, PickResult>::new(&node, &pepper_shared_types::pick(&ns))
        .expect("pick client");
    let arm = MessageSubscriber::<ArmState>::new(&node, &pepper_shared_types::arm_state(&ns)).expect("arm");
    let request = PickRequest {
        format_version: FORMAT_VERSION,
        _pad: 0,
        request_id: 0xfeed_0001,
        track_id: 1,
        target_base_mm: [150.0, 600.0, 400.0],
        requested_time_ns: pepper_shared_types::time::monotonic_ns(),
    };
    let pending = client.send(&request).expect("send pick");
    let deadline = Instant::now() + GENEROUS;
    loop {
        assert!(Instant::now() < deadline, "the pick never started");
        if let Ok(Some(a)) = arm.receive() {
            if PickPhase::from_u32(a.phase).is_some_and(|p| p != PickPhase::Idle) && a.pick_request_id != 0 {
                break;
            }
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let pid = latest_pid(&run, "probe");
    let killed = Instant::now();
    kill(Pid::from_raw(pid), Signal::SIGKILL).expect("kill probe");
    let at = wait_stop(&ctl, &mut run, killed, "StopMotion after a death mid-pick");
    via_hwio.push(at.duration_since(killed));
    let deadline = Instant::now() + GENEROUS;
    let result = loop {
        assert!(Instant::now() < deadline, "no pick result");
        if let Ok(Some(r)) = client.receive(&pending) {
            break r;
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    assert_eq!(
        result.outcome,
        PickOutcome::Aborted as u32,
        "the interrupted pick is aborted: {}",
        result.reason_text()
    );
    wait_resumed(&mut run);

    let (p50, p99, max) = percentiles_ms(&via_hwio);
    eprintln!(
        "real hwio: death -> StopMotion at the controller via hwio: n {} p50 {p50:.1} ms p99 {p99:.1} ms max {max:.1} ms",
        via_hwio.len()
    );
    let (p50, p99, max) = percentiles_ms(&direct);
    eprintln!(
        "real hwio: hwio death -> StopMotion at the controller, direct: n {} p50 {p50:.1} ms p99 {p99:.1} ms max {max:.1} ms",
        direct.len()
    );
    for d in via_hwio.iter().chain(&direct) {
        assert!(*d < Duration::from_secs(5), "a stop took {d:?}");
    }
    run.signal(Signal::SIGTERM);
    assert!(run.wait_exit(GENEROUS).success());
}

/// Too many restarts of one stage escalate: the arm is stopped (hwio alive: by hwio), the run
/// ends with the reason and a failure status.
#[test]
fn restart_limit_escalates_to_a_safe_stop_and_ends_the_run() {
    let ctl = Controller::start();
    let ns = unique_namespace("escalate");
    let toml = config(&ns, ctl.rpc_port()).replace("max_restarts = 100", "max_restarts = 1");
    let cfg = write_config("escalate", &toml);
    let bins = bin_dir_with_fakes("escalate", &["hwio", "planning"]);
    let cfg_s = path_str(&cfg);
    let mut run = Spawned::with_env(
        &bin_dir().join("pepper"),
        &["run", "--config", &cfg_s],
        &repo_root(),
        &[("PEPPER_BIN_DIR", &path_str(&bins))],
    );
    run.wait_for("all healthy", GENEROUS, |l| l.contains("all 3 stages healthy"));
    let first = latest_pid(&run, "probe");
    kill(Pid::from_raw(first), Signal::SIGKILL).expect("kill probe");
    run.wait_for("probe back", GENEROUS, |l| {
        l.contains("started probe (pid") && started_pid(l) != Some(first)
    });
    let second = latest_pid(&run, "probe");
    let killed = Instant::now();
    kill(Pid::from_raw(second), Signal::SIGKILL).expect("kill probe again");
    run.wait_for("escalation", GENEROUS, |l| l.contains("SAFE STOP (escalation"));
    let at = wait_stop(&ctl, &mut run, killed, "StopMotion on escalation");
    eprintln!(
        "escalation -> StopMotion at the controller: {:.1} ms",
        at.duration_since(killed).as_secs_f64() * 1e3
    );
    let status = run.wait_exit(GENEROUS);
    run.drain(Duration::from_secs(5));
    assert!(!status.success(), "the run ends with a failure");
    assert!(
        run.seen
            .iter()
            .any(|l| l.contains("stage probe restarted 2 times within 60 s: giving up")),
        "the reason is said"
    );
    let _ = std::fs::remove_dir_all(&bins);
}

/// The hardware disappears (both emulators go away, as when the simulated world is killed) and
/// comes back: hwio fails on the lost link, the supervisor keeps restarting it (its own stop
/// cannot reach a dead controller and says so), and the harvest resumes once the controller
/// and the board answer again.
#[test]
fn hardware_that_disappears_and_returns_is_survived() {
    use pepper_sim::emulators::{Fr5EmulatorConfig, Stm32Emulator, Stm32EmulatorConfig};
    if !stages_built(
        "hardware_that_disappears_and_returns_is_survived",
        &["hwio", "planning"],
    ) {
        return;
    }
    let defaults = pepper_config::Config::default();
    let emu_cfg = |rpc_port: u16, state_port: u16| Fr5EmulatorConfig {
        initial_pose: defaults.arm.initial_pose,
        rpc_port,
        state_port,
        ..Default::default()
    };
    let ctl = Controller::start_with(emu_cfg(0, 0));
    let (rpc_port, state_port) = (ctl.rpc_port(), ctl.emu.state_addr().port());
    let board = Stm32Emulator::start(Stm32EmulatorConfig::default(), None).expect("STM32 emulator");
    let cfg_path = write_config("hwgone", "");
    // The board's pty changes when it comes back: hwio opens it through a link we re-point.
    let device = cfg_path.with_file_name("effector");
    let _ = std::fs::remove_file(&device);
    std::os::unix::fs::symlink(board.device_path(), &device).expect("device link");
    let ns = unique_namespace("hwgone");
    let toml = config(&ns, rpc_port)
        .replace(
            "[effector]\ndevice = \"/nonexistent/pepper-test-effector\"",
            &format!("[effector]\ndevice = \"{}\"", device.display()),
        )
        .replace(
            "call_timeout_ms = 2000",
            &format!("call_timeout_ms = 500\nstate_port = {state_port}\nlink_loss_ms = 1000"),
        )
        + &format!(
            "[planning]\nharvest_log_path = \"{}\"\n",
            cfg_path.with_file_name("harvest.sqlite").display()
        );
    let cfg = write_config("hwgone", &toml);
    let cfg_s = path_str(&cfg);
    let mut run = Spawned::new(
        &bin_dir().join("pepper"),
        &["run", "--config", &cfg_s],
        &repo_root(),
    );
    run.wait_for("all healthy", GENEROUS, |l| l.contains("all 3 stages healthy"));
    seen_or_wait(&mut run, "hwio ready", "ready for picks");
    let hwio_pid = latest_pid(&run, "hwio");
    drop(ctl);
    drop(board);
    run.wait_for("hwio fails on the lost hardware", GENEROUS, |l| {
        l.contains(&format!("hwio (pid {hwio_pid}) failed"))
    });
    run.wait_for("safe stop", GENEROUS, |l| l.contains("SAFE STOP (hwio"));
    std::thread::sleep(Duration::from_secs(2));
    // The hardware returns on the same addresses.
    let ctl = Controller::start_with(emu_cfg(rpc_port, state_port));
    let board = Stm32Emulator::start(Stm32EmulatorConfig::default(), None).expect("STM32 emulator");
    let _ = std::fs::remove_file(&device);
    std::os::unix::fs::symlink(board.device_path(), &device).expect("device link");
    run.wait_for("hwio ready again", GENEROUS, |l| l.contains("ready for picks"));
    wait_resumed(&mut run);
    run.wait_for("back home", GENEROUS, |l| l.contains("accepting picks"));
    assert!(
        ctl.emu
            .commands()
            .iter()
            .any(|c| c.method == "MoveJ" || c.method == "MoveL"),
        "the arm was driven home on the returned controller"
    );
    run.signal(Signal::SIGTERM);
    assert!(run.wait_exit(GENEROUS).success());
}
