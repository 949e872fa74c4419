//! The safe state through the real supervisor: a stage death or hang reaches the FR5 controller
//! (the emulator, owned by this test) as StopMotion, by hwio when hwio is alive and over the
//! supervisor's own connection when hwio is the one that died; the run resumes once every stage
//! is healthy again. Latencies from the death to the controller receiving the stop are printed.
//!
//! hwio and planning are the fake stage here (tests/src/bin/fake_stage.rs): it plays hwio's side
//! of the SafetyCommand contract against the emulator.

mod safe_state_support;

use nix::sys::signal::Signal;
use pepper_test_fixture::*;
use safe_state_support::*;
use std::path::{Path, PathBuf};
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
"#
    ) + &supervisor_toml(&["hwio", "planning", "probe"], 600)
        + "restart_backoff_max_ms = 400\nmax_restarts = 100\nresume_settle_ms = 300\n"
}

/// The same graph on both emulators: the board at `device`, the state stream at `state_port`,
/// `arm` in place of the call timeout, and a harvest log at `log`.
fn hardware_config(ns: &str, ports: (u16, u16), device: &Path, arm: &str, log: &Path) -> String {
    let (rpc_port, state_port) = ports;
    config(ns, rpc_port)
        .replace(
            "[effector]\ndevice = \"/nonexistent/pepper-test-effector\"",
            &format!("[effector]\ndevice = \"{}\"", device.display()),
        )
        .replace(
            "call_timeout_ms = 2000",
            &format!("{arm}\nstate_port = {state_port}"),
        )
        + &format!("[planning]\nharvest_log_path = \"{}\"\n", log.display())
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

/// SIGKILLs the latest `stage` and returns how long until the controller received StopMotion.
fn kill_until_stop(ctl: &Controller, run: &mut Spawned, stage: &str, what: &str) -> Duration {
    signal_until_stop(ctl, run, stage, Signal::SIGKILL, what)
}

/// Sends `sig` to the latest `stage`; the time until the controller received StopMotion.
fn signal_until_stop(ctl: &Controller, run: &mut Spawned, stage: &str, sig: Signal, what: &str) -> Duration {
    let pid = run.latest_pid(stage);
    let sent = Instant::now();
    kill_pid(pid, sig);
    wait_stop(ctl, run, sent, what).duration_since(sent)
}

/// `supervisor.motion_heartbeat_deadline_ms` by default: hwio and planning (the stages that
/// command the arm) count as hung after this much silence, whatever the other stages' deadline.
const MOTION_DEADLINE_MS: u64 = 50;

/// What a test asserts of SIGSTOP -> StopMotion for a motion stage: generous, so that it holds
/// on a loaded 2-core machine; the figure itself (target p99 under 100 ms) is printed and
/// reported in docs/results.md.
const HANG_STOP_BOUND: Duration = Duration::from_millis(500);

/// `arm.call_timeout_ms` in these tests' configs.
const CALL_TIMEOUT: Duration = Duration::from_millis(2000);

/// Kills per kind (PEPPER_SAFE_STATE_ROUNDS; more for a measurement run, 5 in CI).
fn rounds() -> usize {
    std::env::var("PEPPER_SAFE_STATE_ROUNDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(5)
}

/// Both emulators at the configured initial pose, for the real hwio and planning (which must be
/// built: `binary` panics otherwise, no skip).
fn real_hardware() -> (Controller, pepper_sim::emulators::Stm32Emulator) {
    binary("pepper-hwio");
    binary("pepper-planning");
    let ctl = Controller::at_initial_pose(1.0);
    (ctl, start_board(Default::default()))
}

/// Both emulators and a config for them in a directory and namespace of this test's own, the
/// harvest log beside it, the call timeout `arm.call_timeout_ms = 2000`.
struct HardwareRig {
    ctl: Controller,
    board: pepper_sim::emulators::Stm32Emulator,
    ns: String,
    cfg: PathBuf,
}

impl HardwareRig {
    fn start(test: &str) -> Self {
        let (ctl, board) = real_hardware();
        let ns = unique_namespace(test);
        let dir = fresh_temp_dir(test);
        let toml = hardware_config(
            &ns,
            (ctl.rpc_port(), ctl.state_port()),
            board.device_path(),
            &format!("call_timeout_ms = {}", CALL_TIMEOUT.as_millis()),
            &dir.join("harvest.sqlite"),
        );
        let cfg = write_config_in(&dir, &toml);
        Self { ctl, board, ns, cfg }
    }
}

/// This test playing planning's part: a pick client and the arm states.
struct PlanningPart {
    _node: iceoryx2::prelude::Node<pepper_shared_types::ipc::Svc>,
    client: pepper_shared_types::ipc::RequestClient<
        pepper_shared_types::PickRequest,
        pepper_shared_types::PickResult,
    >,
    arm: pepper_shared_types::ipc::MessageSubscriber<pepper_shared_types::ArmState>,
}

impl PlanningPart {
    fn new(ns: &str, node_name: &str) -> Self {
        use pepper_shared_types::ipc::{create_named_node, MessageSubscriber, RequestClient};
        let node = create_named_node(node_name).expect("node");
        let client = RequestClient::new(&node, &pepper_shared_types::pick(ns)).expect("pick client");
        let arm = MessageSubscriber::new(&node, &pepper_shared_types::arm_state(ns)).expect("arm");
        Self {
            _node: node,
            client,
            arm,
        }
    }
}

fn wait_resumed(run: &mut Spawned) {
    run.wait_for_text("resume", "every stage healthy again: Resume");
}

/// `pepper run` of `cfg` with hwio and planning the fake stage.
fn run_with_fakes(test: &str, cfg: &Path, env: &[(&str, &str)]) -> (Spawned, PathBuf) {
    let bins = bin_dir_with_fakes(test, &["hwio", "planning"]);
    let bins_s = path_str(&bins);
    let mut env = env.to_vec();
    env.push(("PEPPER_BIN_DIR", &bins_s));
    let mut run = Spawned::pepper_run_with_env(cfg, &env);
    run.wait_until_healthy(3);
    (run, bins)
}

#[test]
fn stage_deaths_and_hangs_stop_the_arm_at_the_controller_then_resume() {
    let ctl = Controller::start();
    let ns = unique_namespace("safestate");
    let cfg = write_config("safestate", &config(&ns, ctl.rpc_port()));
    let pick_file = cfg.with_file_name("picking");
    let _ = std::fs::remove_file(&pick_file);
    let (mut run, bins) = run_with_fakes(
        "safestate",
        &cfg,
        &[("PEPPER_FAKE_PICK_FILE", &path_str(&pick_file))],
    );
    let mut via_hwio = Vec::new();
    let mut direct = Vec::new();

    // planning dies: hwio is alive and stops the arm on the SafetyCommand.
    for _ in 0..rounds() {
        via_hwio.push(kill_until_stop(
            &ctl,
            &mut run,
            "planning",
            "StopMotion after planning died",
        ));
        wait_resumed(&mut run);
    }

    // hwio dies: the supervisor stops the arm over its own connection.
    for _ in 0..rounds() {
        direct.push(kill_until_stop(
            &ctl,
            &mut run,
            "hwio",
            "StopMotion after hwio died",
        ));
        run.wait_for_text(
            "direct stop acknowledged",
            "StopMotion acknowledged by the controller",
        );
        // (the fake hwio beats only once connected: resumed means reconnected)
        wait_resumed(&mut run);
    }

    // A non-critical stage dying while idle does not stop the arm...
    let pid = run.latest_pid("probe");
    let idle_kill = Instant::now();
    kill_pid(pid, Signal::SIGKILL);
    run.wait_restarted("probe", pid);
    run.wait_for_text("probe healthy", "probe healthy");
    std::thread::sleep(Duration::from_millis(500));
    assert!(
        ctl.stops_after(idle_kill).is_empty(),
        "idle probe death must not stop the arm"
    );
    // ...but during a pick it does.
    std::fs::write(&pick_file, b"1").expect("pick file");
    std::thread::sleep(Duration::from_millis(300));
    via_hwio.push(kill_until_stop(
        &ctl,
        &mut run,
        "probe",
        "StopMotion after a death mid-pick",
    ));
    run.wait_for_text("mid-pick reason", "during a pick");
    std::fs::remove_file(&pick_file).expect("rm pick file");
    wait_resumed(&mut run);

    // hwio hangs (SIGSTOP): found by its motion-stage heartbeat deadline (50 ms by default, not
    // the 600 ms of the other stages here), killed, then the direct stop.
    let pid = run.latest_pid("hwio");
    let hang_to_stop = signal_until_stop(
        &ctl,
        &mut run,
        "hwio",
        Signal::SIGSTOP,
        "StopMotion after hwio hung",
    );
    run.wait_for_text(
        "hwio hang",
        &format!("hwio (pid {pid}) failed: no heartbeat for {MOTION_DEADLINE_MS} ms (hung)"),
    );
    wait_resumed(&mut run);

    let (p50, p99, max) = percentiles_ms(&via_hwio);
    eprintln!("death -> StopMotion at the controller via hwio: n {} p50 {p50:.1} ms p99 {p99:.1} ms max {max:.1} ms", via_hwio.len());
    let (p50, p99, max) = percentiles_ms(&direct);
    eprintln!("hwio death -> StopMotion at the controller, direct: n {} p50 {p50:.1} ms p99 {p99:.1} ms max {max:.1} ms", direct.len());
    eprintln!(
        "hwio SIGSTOP -> StopMotion (includes the {MOTION_DEADLINE_MS} ms motion heartbeat deadline): {:.1} ms",
        hang_to_stop.as_secs_f64() * 1e3
    );
    eprintln!(
        "controller: most command connections at once {}",
        ctl.emu.max_concurrent_rpc_clients()
    );
    assert!(
        hang_to_stop < HANG_STOP_BOUND,
        "hwio SIGSTOP -> StopMotion took {hang_to_stop:?}"
    );
    for d in via_hwio.iter().chain(&direct) {
        assert!(*d < Duration::from_secs(5), "a stop took {d:?}");
    }
    assert!(run.stop_with(Signal::SIGTERM).success());
    let _ = std::fs::remove_dir_all(&bins);
}

/// The same contract with the real hwio, on both emulators (FR5 over loopback, STM32 over a pty):
/// planning's death is stopped by hwio, hwio's own death by the supervisor (arm and
/// end-effector), and a probe death in the middle of a pick this test asked for aborts the pick.
#[test]
fn real_hwio_stops_the_arm_and_the_supervisor_stops_it_when_hwio_dies() {
    use pepper_shared_types::{PickOutcome, PickPhase, PickRequest};
    let HardwareRig { ctl, board, ns, cfg } = HardwareRig::start("realhwio");
    let mut run = Spawned::pepper_run(&cfg);
    run.wait_until_healthy(3);
    run.seen_or_wait_for("hwio ready", "ready for picks");
    let mut via_hwio = Vec::new();
    let mut direct = Vec::new();

    for _ in 0..3 {
        let what = "StopMotion from hwio after planning died";
        via_hwio.push(kill_until_stop(&ctl, &mut run, "planning", what));
        wait_resumed(&mut run);
        run.wait_for_text("hwio back home", "accepting picks");
    }
    for _ in 0..3 {
        let board_before = board.commands().len();
        direct.push(kill_until_stop(
            &ctl,
            &mut run,
            "hwio",
            "direct StopMotion after hwio died",
        ));
        run.wait_for_text("direct stop", "StopMotion acknowledged by the controller");
        wait_until("the end-effector's stop", 20, || {
            board.commands()[board_before..]
                .iter()
                .any(|(_, c)| format!("{c:?}").starts_with("Stop"))
        });
        run.wait_for_text("hwio ready again", "ready for picks");
        wait_resumed(&mut run);
        run.wait_for_text("hwio back home", "accepting picks");
    }

    // A pick of our own (we play planning's part), and the probe dies in the middle of it.
    let PlanningPart {
        _node, client, arm, ..
    } = PlanningPart::new(&ns, "safestatetest");
    let request = PickRequest {
        requested_time_ns: pepper_shared_types::time::monotonic_ns(),
        ..pick_request(0xfeed_0001, 1, FRUIT_A)
    };
    let pending = client.send(&request).expect("send pick");
    wait_until("the pick to start", 5, || {
        arm.receive().ok().flatten().is_some_and(|a| {
            PickPhase::from_u32(a.phase).is_some_and(|p| p != PickPhase::Idle) && a.pick_request_id != 0
        })
    });
    via_hwio.push(kill_until_stop(
        &ctl,
        &mut run,
        "probe",
        "StopMotion after a death mid-pick",
    ));
    let result = wait_for_some("a pick result", 10, || client.receive(&pending).ok().flatten());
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
    assert!(run.stop_with(Signal::SIGTERM).success());
}

/// Too many restarts of one stage escalate: the arm is stopped (hwio alive: by hwio), the run
/// ends with the reason and a failure status.
#[test]
fn restart_limit_escalates_to_a_safe_stop_and_ends_the_run() {
    let ctl = Controller::start();
    let ns = unique_namespace("escalate");
    let toml = config(&ns, ctl.rpc_port()).replace("max_restarts = 100", "max_restarts = 1");
    let cfg = write_config("escalate", &toml);
    let (mut run, bins) = run_with_fakes("escalate", &cfg, &[]);
    let first = run.latest_pid("probe");
    kill_pid(first, Signal::SIGKILL);
    let second = run.wait_restarted("probe", first);
    let killed = Instant::now();
    kill_pid(second, Signal::SIGKILL);
    run.wait_for_text("escalation", "SAFE STOP (escalation");
    let at = wait_stop(&ctl, &mut run, killed, "StopMotion on escalation");
    eprintln!(
        "escalation -> StopMotion at the controller: {:.1} ms",
        at.duration_since(killed).as_secs_f64() * 1e3
    );
    let status = run.wait_end();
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
    use pepper_sim::emulators::{Fr5EmulatorConfig, Stm32EmulatorConfig};
    let (ctl, board) = real_hardware();
    let (rpc_port, state_port) = (ctl.rpc_port(), ctl.state_port());
    let dir = fresh_temp_dir("hwgone");
    // The board's pty changes when it comes back: hwio opens it through a link we re-point.
    let device = dir.join("effector");
    std::os::unix::fs::symlink(board.device_path(), &device).expect("device link");
    let ns = unique_namespace("hwgone");
    let toml = hardware_config(
        &ns,
        (rpc_port, state_port),
        &device,
        "call_timeout_ms = 500\nlink_loss_ms = 1000",
        &dir.join("harvest.sqlite"),
    );
    let mut run = Spawned::pepper_run(&write_config_in(&dir, &toml));
    run.wait_until_healthy(3);
    run.seen_or_wait_for("hwio ready", "ready for picks");
    let hwio_pid = run.latest_pid("hwio");
    drop(ctl);
    drop(board);
    run.wait_for_text(
        "hwio fails on the lost hardware",
        &format!("hwio (pid {hwio_pid}) failed"),
    );
    run.wait_for_text("safe stop", "SAFE STOP (hwio");
    std::thread::sleep(Duration::from_secs(2));
    // The hardware returns on the same addresses.
    let ctl = Controller::start_with(Fr5EmulatorConfig {
        rpc_port,
        state_port,
        ..fr5_at_initial_pose()
    });
    let board = start_board(Stm32EmulatorConfig::default());
    let _ = std::fs::remove_file(&device);
    std::os::unix::fs::symlink(board.device_path(), &device).expect("device link");
    run.wait_for_text("hwio ready again", "ready for picks");
    wait_resumed(&mut run);
    run.wait_for_text("back home", "accepting picks");
    assert!(
        ctl.emu
            .commands()
            .iter()
            .any(|c| c.method == "MoveJ" || c.method == "MoveL"),
        "the arm was driven home on the returned controller"
    );
    assert!(run.stop_with(Signal::SIGTERM).success());
}

/// Issue 17: `kill -9` of the supervisor itself mid-motion. hwio learns of it (its
/// PR_SET_PDEATHSIG is SIGTERM) and sends StopMotion and the end-effector STOP before it exits;
/// the controller (owned by this test, outliving the robot's processes as a real one does)
/// receives the stop. The next `pepper run` (what systemd's restart does) finds the arm where
/// it stopped and the pick open in hwio's journal, says so, and brings the arm home at the
/// recovery speed with nobody sending a Resume.
#[test]
fn a_sigkilled_supervisor_has_the_arm_stopped_and_the_next_start_brings_it_home() {
    use pepper_hwio::journal::JournalView;
    use pepper_shared_types::{PickRequest, ARM_FLAG_MOVING};
    let HardwareRig {
        ctl,
        board: _board,
        ns,
        cfg,
    } = HardwareRig::start("supkill");
    let journal = pepper_config::load(&cfg).expect("config").pick_journal_path();
    let mut stops = Vec::new();
    for round in 0..2 {
        let mut run = Spawned::pepper_run(&cfg);
        run.wait_until_healthy(3);
        run.seen_or_wait_for("hwio ready", "ready for picks");
        if round > 0 {
            // The start after the kill: the arm was found in the canopy and brought back.
            run.seen_or_wait_for("hwio's take-over", "on start:");
            run.seen_or_wait_for("the way out", "backing out along the approach axis");
            run.seen_or_wait_for("the arm home", "back at the initial pose");
        }
        let hwio_pid = run.latest_pid("hwio");
        // We play planning's part: one pick, and the supervisor dies while the arm moves.
        let PlanningPart {
            _node, client, arm, ..
        } = PlanningPart::new(&ns, &format!("supkilltest{round}"));
        let request = PickRequest {
            requested_time_ns: pepper_shared_types::time::monotonic_ns(),
            ..pick_request(0xdead_0001 + round, 1, FRUIT_A)
        };
        let _pending = client.send(&request).expect("send pick");
        // Mid-motion in the canopy (the linear advance to the junction), far from home.
        wait_until("the arm advancing to the fruit", 2, || {
            arm.receive().ok().flatten().is_some_and(|a| {
                a.flags & ARM_FLAG_MOVING != 0
                    && a.pick_request_id == request.request_id
                    && a.phase == pepper_shared_types::PickPhase::Advance as u32
            })
        });
        let killed = Instant::now();
        kill_pid(run.pid(), Signal::SIGKILL);
        let at = wait_stop(&ctl, &mut run, killed, "StopMotion after the supervisor died");
        stops.push(at.duration_since(killed));
        eprintln!(
            "supervisor SIGKILL -> StopMotion at the controller: {:?}",
            at.duration_since(killed)
        );
        // hwio exits after its stop (no orphan holds the controller).
        wait_until("hwio to exit", 20, || {
            !Path::new(&format!("/proc/{hwio_pid}")).exists()
                || std::fs::read_to_string(format!("/proc/{hwio_pid}/stat")).is_ok_and(|s| s.contains(") Z "))
        });
        // Stopped in the canopy: left open in the journal, so that the next start backs out.
        let view = JournalView::read(&journal).expect("journal");
        assert!(
            view.get(request.request_id).is_some_and(|p| p.finished.is_none()),
            "the interrupted pick stays open in the journal for the next start"
        );
        drop(run);
    }
    let mut run = Spawned::pepper_run(&cfg);
    run.wait_until_healthy(3);
    run.seen_or_wait_for("hwio's take-over", "on start:");
    run.seen_or_wait_for("the way out", "backing out along the approach axis");
    run.seen_or_wait_for("the arm home", "back at the initial pose");
    let view = JournalView::read(&journal).expect("journal");
    assert!(
        view.open_picks().is_empty(),
        "every pick finished: {:?}",
        view.open_picks()
    );
    let (p50, p99, max) = percentiles_ms(&stops);
    eprintln!(
        "supervisor SIGKILL -> StopMotion at the controller (by hwio): n {} p50 {p50:.1} ms p99 {p99:.1} ms max {max:.1} ms",
        stops.len()
    );
    for d in &stops {
        assert!(*d < Duration::from_secs(5), "a stop took {d:?}");
    }
    assert!(run.stop_with(Signal::SIGTERM).success());
}

/// Issue 17 part 3: a hang of a stage that commands the arm, during arm motion, stops the arm
/// within the motion stages' own heartbeat deadline. Real hwio and planning on the FR5
/// emulator at real-time speed; this test plays planning's part for the picks (the real planning
/// runs beside it with nothing to pick). Each round sends a pick, waits until the arm moves, and
/// SIGSTOPs planning (hwio stops the arm on the supervisor's SafetyCommand) or hwio (the
/// supervisor kills it and sends StopMotion over its own connection). Prints p50/p99/max of
/// SIGSTOP -> StopMotion received by the controller (PEPPER_SAFE_STATE_ROUNDS per kind, 5 by
/// default) and the hang verdicts that no SIGSTOP caused; asserts only a generous bound.
#[test]
fn hangs_of_hwio_and_planning_mid_motion_stop_the_arm_within_the_motion_deadline() {
    use pepper_shared_types::{PickRequest, ARM_FLAG_MOVING};
    let HardwareRig {
        ctl,
        board: _board,
        ns,
        cfg,
    } = HardwareRig::start("hangstop");
    let loaded = pepper_config::load(&cfg).expect("config");
    assert_eq!(
        loaded.supervisor.heartbeat_deadline_ms_of("hwio"),
        MOTION_DEADLINE_MS,
        "the shipped default is what is measured"
    );
    assert_eq!(
        loaded.supervisor.heartbeat_deadline_ms_of("planning"),
        MOTION_DEADLINE_MS
    );
    let mut run = Spawned::pepper_run(&cfg);
    run.wait_until_healthy(3);
    run.seen_or_wait_for("hwio ready", "ready for picks");
    let PlanningPart {
        _node, client, arm, ..
    } = PlanningPart::new(&ns, "hangstoptest");
    let mut figures: Vec<(&str, Vec<Duration>)> = vec![("planning", Vec::new()), ("hwio", Vec::new())];
    let mut request_id = 0x4a46_0000_u64;
    for _ in 0..rounds() {
        for (stage, samples) in figures.iter_mut() {
            // A spurious verdict of a loaded machine may put hwio into the safe stop just then:
            // a refused pick is sent again (with a new id) once the arm is back.
            let started = Instant::now();
            loop {
                request_id += 1;
                let request = PickRequest {
                    requested_time_ns: pepper_shared_types::time::monotonic_ns(),
                    ..pick_request(request_id, 1, FRUIT_A)
                };
                let _pending = client.send(&request).expect("send pick");
                let tried = Instant::now();
                let mut moving = false;
                while !moving && tried.elapsed() < Duration::from_secs(10) {
                    moving =
                        arm.receive().ok().flatten().is_some_and(|a| {
                            a.flags & ARM_FLAG_MOVING != 0 && a.pick_request_id == request_id
                        });
                    if !moving {
                        std::thread::sleep(Duration::from_millis(2));
                    }
                }
                if moving {
                    break;
                }
                assert!(started.elapsed() < GENEROUS, "no pick got the arm moving");
                while run.try_line().is_some() {}
            }
            // The stage's latest pid, including a restart after a spurious verdict.
            while run.try_line().is_some() {}
            let pid = run.latest_pid(stage);
            let what = format!("StopMotion after {stage} hung mid-motion");
            let d = signal_until_stop(&ctl, &mut run, stage, Signal::SIGSTOP, &what);
            let verdict = run.wait_for_text(
                "the hang verdict",
                &format!("{stage} (pid {pid}) failed: no heartbeat for {MOTION_DEADLINE_MS} ms (hung)"),
            );
            // The silence when the verdict fell bounds SIGSTOP -> verdict from above.
            let silence_ms: u64 = text_between(&verdict, "last beat seen ", ' ')
                .and_then(|v| v.parse().ok())
                .unwrap_or_else(|| panic!("no silence in {verdict:?}"));
            assert!(
                silence_ms < HANG_STOP_BOUND.as_millis() as u64,
                "{stage}: verdict after {silence_ms} ms"
            );
            eprintln!("{stage} SIGSTOP -> StopMotion: {:.1} ms", d.as_secs_f64() * 1e3);
            samples.push(d);
            wait_resumed(&mut run);
            run.wait_for_text("hwio back home", "accepting picks");
            // Drain the states of the stopped pick: the next round waits for its own.
            while arm.receive().ok().flatten().is_some() {}
        }
    }
    let verdicts = run
        .seen
        .iter()
        .filter(|l| l.contains("failed: no heartbeat"))
        .count();
    let blows = figures.iter().map(|(_, v)| v.len()).sum::<usize>();
    for (stage, samples) in &figures {
        let (p50, p99, max) = percentiles_ms(samples);
        eprintln!(
            "{stage} SIGSTOP mid-motion -> StopMotion at the controller: n {} p50 {p50:.1} ms p99 {p99:.1} ms max {max:.1} ms",
            samples.len()
        );
        // hwio sends its StopMotion on its one controller connection after the call in flight
        // there: a call the (loaded) emulator does not answer delays it by up to the call
        // timeout (seen once in 60 hangs; docs/results.md). The bound allows for that.
        for d in samples {
            assert!(
                *d < HANG_STOP_BOUND + CALL_TIMEOUT,
                "{stage} SIGSTOP -> StopMotion took {d:?}"
            );
        }
    }
    eprintln!(
        "hang verdicts {verdicts} for {blows} SIGSTOPs: {} spurious",
        verdicts.saturating_sub(blows)
    );
    assert!(run.stop_with(Signal::SIGTERM).success());
}
