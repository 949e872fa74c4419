//! The real `pepper-hwio` binary against both emulators started in this test process (the
//! FR5 controller on loopback TCP, the STM32 board on a pty linked at `effector.device`),
//! driven through the pick request-response service and the safety topic exactly as
//! planning and the supervisor drive it.
//!
//! Needs `cargo build -p pepper-hwio -p pepper-supervisor --bins` first.

use pepper_hwio::effector::protocol::{BoardState, Command as BoardCommand};
use pepper_shared_types::ipc::{
    create_named_node, init_logging, MessagePublisher, MessageSubscriber, PendingRequest, RequestClient, Svc,
};
use pepper_shared_types::{
    ArmState, PickOutcome, PickPhase, PickRequest, PickResult, SafetyCommand, SafetyCommandKind,
    ARM_FLAG_CONNECTED, ARM_FLAG_EFFECTOR_OK, ARM_FLAG_FAULTED, ARM_FLAG_MOVING, ARM_FLAG_STREAM_FRESH,
    FORMAT_VERSION,
};
use pepper_sim::emulators::EmulatorRig;
use pepper_test_fixture::*;
use std::path::PathBuf;
use std::time::{Duration, Instant};

const TIME_SCALE: f64 = 8.0;

struct Harness {
    rig: EmulatorRig,
    hwio: Spawned,
    node: iceoryx2::prelude::Node<Svc>,
    client: RequestClient<PickRequest, PickResult>,
    safety: MessagePublisher<SafetyCommand>,
    arm_state: MessageSubscriber<ArmState>,
    next_id: u64,
    safety_seq: u64,
    /// Every arm state received so far.
    states: Vec<ArmState>,
    _dir: PathBuf,
}

fn start(test: &str) -> Harness {
    start_with(test, Mode::Direct)
}

#[derive(Clone, Copy, PartialEq)]
enum Mode {
    /// pepper-hwio spawned by the test, after the emulators.
    Direct,
    /// pepper-hwio first, the emulators a second later (as when pepper-sim and pepper-hwio
    /// start together).
    Late,
    /// `pepper run` with stages = ["hwio"]: the supervisor spawns and watches hwio.
    Supervised,
}

fn start_with(test: &str, mode: Mode) -> Harness {
    init_logging();
    let dir = fresh_temp_dir(&format!("hwio-{test}"));
    // Two fruit, no pushes or damage: the test asserts the ground truth of a clean pick.
    let mut setup = EmulatorSetup {
        time_scale: TIME_SCALE,
        ..EmulatorSetup::at(&dir.join("effector-tty"))
    };
    let early = if mode == Mode::Late {
        // Free ports, released for the emulators to bind a second after hwio started.
        setup.rpc_port = free_port();
        setup.state_port = free_port();
        None
    } else {
        let rig = start_emulators(&setup);
        setup.rpc_port = rig.fr5.rpc_addr().port();
        setup.state_port = rig.fr5.state_addr().port();
        Some(rig)
    };
    let ns = unique_namespace(&format!("hw{test}"));
    let toml = format!("[ipc]\nnamespace = \"{ns}\"\n")
        + &loopback_arm_toml(setup.rpc_port, setup.state_port)
        + &format!(
            r#"call_timeout_ms = 5000
stream_stale_ms = 1500
motion_timeout_ms = 120000
link_loss_ms = 2000
[effector]
device = "{device}"
actuation_timeout_ms = 20000
[sim]
time_scale = {TIME_SCALE}
[supervisor]
{stages}
"#,
            stages = if mode == Mode::Supervised {
                // No pepper-sim here: the test process holds the emulators (so robot time is
                // wall time).
                "stages = [\"hwio\"]\nresume_settle_ms = 300"
            } else {
                "stages = [\"sim\", \"hwio\"]"
            },
            device = setup.device.display(),
        );
    let cfg = write_config_in(&dir, &toml);
    let node = create_named_node(&format!("hwiotest{test}")).expect("node");
    let client = RequestClient::new(&node, &pepper_shared_types::pick(&ns)).expect("pick client");
    let safety = MessagePublisher::new(&node, &pepper_shared_types::safety(&ns)).expect("safety publisher");
    let arm_state = MessageSubscriber::new(&node, &pepper_shared_types::arm_state(&ns)).expect("arm state");
    let mut hwio = if mode == Mode::Supervised {
        Spawned::pepper_run(&cfg)
    } else {
        Spawned::stage("pepper-hwio", &cfg)
    };
    let rig = match early {
        Some(rig) => rig,
        None => {
            std::thread::sleep(Duration::from_secs(1));
            start_emulators(&setup)
        }
    };
    hwio.wait_for_text("hwio ready", "ready for picks");
    let mut h = Harness {
        rig,
        hwio,
        node,
        client,
        safety,
        arm_state,
        next_id: 1,
        safety_seq: 0,
        states: Vec::new(),
        _dir: dir,
    };
    let want = ARM_FLAG_CONNECTED | ARM_FLAG_STREAM_FRESH | ARM_FLAG_EFFECTOR_OK;
    h.wait_state("arm state: connected, stream fresh, board ok", |s| {
        s.flags & want == want && s.phase == PickPhase::Idle as u32
    });
    h
}

impl Drop for Harness {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self._dir);
    }
}

impl Harness {
    fn drain_states(&mut self) {
        while let Ok(Some(s)) = self.arm_state.receive() {
            assert!(s.validate().is_ok(), "hwio published an invalid arm state: {s:?}");
            self.states.push(s);
        }
    }

    fn wait_state(&mut self, what: &str, pred: impl Fn(&ArmState) -> bool) -> ArmState {
        let deadline = Instant::now() + GENEROUS;
        loop {
            let seen = self.states.len();
            self.drain_states();
            if let Some(s) = self.states[seen..].iter().find(|s| pred(s)) {
                return *s;
            }
            assert!(Instant::now() < deadline, "timed out waiting for {what}");
            let _ = self.arm_state.wait(Duration::from_millis(20));
        }
    }

    fn send_pick(&mut self, target: [f64; 3]) -> (u64, PendingRequest<PickRequest, PickResult>) {
        let id = self.next_id;
        self.next_id += 1;
        let req = pick_request(id, 100 + id, target);
        let pending = self.client.send(&req).expect("send the pick request");
        assert_eq!(
            pending.number_of_server_connections(),
            1,
            "hwio serves the pick service"
        );
        (id, pending)
    }

    fn wait_result(&mut self, id: u64, pending: &PendingRequest<PickRequest, PickResult>) -> PickResult {
        let deadline = Instant::now() + GENEROUS;
        loop {
            if let Some(r) = self.client.receive(pending).expect("receive") {
                assert!(r.validate().is_ok(), "{r:?}");
                assert_eq!(r.request_id, id);
                assert_eq!(r.track_id, 100 + id);
                self.drain_states();
                return r;
            }
            assert!(Instant::now() < deadline, "no result for pick {id}");
            self.drain_states();
            let _ = self.node.wait(Duration::from_millis(10));
        }
    }

    fn pick(&mut self, target: [f64; 3]) -> PickResult {
        let (id, pending) = self.send_pick(target);
        self.wait_result(id, &pending)
    }

    fn safety(&mut self, kind: SafetyCommandKind) -> Instant {
        self.safety_seq += 1;
        let cmd = SafetyCommand {
            format_version: FORMAT_VERSION,
            kind: kind as u32,
            sequence: self.safety_seq,
            issued_time_ns: pepper_shared_types::time::monotonic_ns(),
        };
        let t = Instant::now();
        self.safety.publish(&cmd).expect("publish the safety command");
        t
    }

    fn board_actuations(&self) -> Vec<BoardCommand> {
        board_actuations(&self.rig.board)
    }

    fn home_distance_mm(&self) -> f64 {
        let home = pepper_config::ArmConfig::default().initial_pose;
        distance_mm(&self.rig.fr5.snapshot().tcp_pose, &home)
    }

    /// Polls the emulators (every `every`) until `done` holds.
    fn wait_rig(&self, what: &str, every_ms: u64, done: impl Fn(&EmulatorRig) -> bool) {
        wait_until(what, every_ms, || done(&self.rig));
    }
}

fn assert_outcome(r: &PickResult, want: PickOutcome) {
    assert_eq!(
        PickOutcome::from_u32(r.outcome),
        Some(want),
        "{}",
        r.reason_text()
    );
}

#[test]
fn a_pick_request_runs_the_whole_cycle_on_the_wire() {
    let mut h = start("pick");
    h.rig.fr5.clear_record();
    let r = h.pick(FRUIT_A);
    assert_outcome(&r, PickOutcome::Success);
    // Every phase of a successful pick took robot time, but for the opening (the jaws open on
    // the way to P).
    let d = r.phase_duration_ns;
    assert!([0, 2, 3, 4, 5, 6, 7].iter().all(|&k| d[k] > 0), "{d:?}");
    assert_eq!(d[1], 0, "{d:?}");

    // The controller saw approach (MoveJ to P), advance (MoveL to the junction), retreat
    // (MoveL back to P), unload (MoveJ) and home (MoveJ), in that order.
    let moves: Vec<(String, [f64; 6])> = h
        .rig
        .fr5
        .motion_commands()
        .into_iter()
        .map(|c| (c.method.clone(), c.motion_target().expect("a decodable target")))
        .collect();
    let kinds: Vec<&str> = moves.iter().map(|(m, _)| m.as_str()).collect();
    assert_eq!(kinds, ["MoveJ", "MoveL", "MoveL", "MoveJ", "MoveJ"], "{moves:?}");
    let near = |p: &[f64; 6], q: [f64; 3]| (0..3).map(|i| (p[i] - q[i]).powi(2)).sum::<f64>().sqrt() < 1.0;
    assert!(
        near(&moves[1].1, FRUIT_A),
        "advance ends at the junction: {moves:?}"
    );
    assert!(
        near(&moves[0].1, [150.0, 500.0, 420.0]),
        "P = target + offset: {moves:?}"
    );
    assert!(
        near(&moves[2].1, [150.0, 500.0, 420.0]),
        "retreat to P: {moves:?}"
    );
    // Released on the way home: 150 mm above the basket, 40 mm (arm.unload_radius_mm) off its axis.
    let u = moves[3].1;
    let off = ((u[0] + 200.0).powi(2) + (u[1] - 280.0).powi(2)).sqrt();
    assert!(
        (off - 40.0).abs() < 1.0 && (u[2] - 350.0).abs() < 1.0,
        "{moves:?}"
    );
    // The retreat is the one blended move (40 mm before P), the advance stops at the junction.
    let blends: Vec<f64> = h
        .rig
        .fr5
        .motion_commands()
        .iter()
        .filter(|c| c.method == "MoveL")
        .filter_map(|c| {
            c.params
                .first()
                .and_then(|v| v.as_array())
                .and_then(pepper_hwio::fr5::MoveL::from_wire)
        })
        .map(|m| m.blend_r)
        .collect();
    assert_eq!(blends, [0.0, 40.0]);
    assert!(h.home_distance_mm() < 1.0, "the arm is home");
    // The board saw the handshake: open (on the way to P), close at the junction, release at
    // unload.
    assert_eq!(
        h.board_actuations(),
        [
            BoardCommand::Open { width_mm: 25.0 },
            BoardCommand::Close,
            BoardCommand::Release
        ]
    );
    // Ground truth: the fruit is in the basket, its neighbour still on the plant.
    {
        let p = h.rig.physics.lock().expect("physics");
        assert_eq!(p.counts().in_basket, 1, "{:?}", p.counts());
        let j = p.field().junctions();
        assert!(j.iter().any(|j| j.fruit_id == 11 && j.harvested));
        assert!(j.iter().any(|j| j.fruit_id == 12 && !j.harvested));
        assert_eq!(p.held(), None);
    }
    // Arm state followed the pick: every phase, the request id, moving while moving, and a
    // base_T_tool that matches the controller's pose.
    let phases: Vec<u32> = h
        .states
        .iter()
        .filter(|s| s.pick_request_id == r.request_id)
        .map(|s| s.phase)
        .collect();
    // The long phases always show at 50 Hz; the short ones (a 0.1 s close at this time
    // scale) may fall between samples on a loaded machine. Whatever shows, shows in order.
    for p in [
        PickPhase::MoveToApproach,
        PickPhase::MoveToUnload,
        PickPhase::ReturnHome,
    ] {
        assert!(
            phases.contains(&(p as u32)),
            "arm state never showed {p:?}: {phases:?}"
        );
    }
    let moving: Vec<u32> = phases
        .iter()
        .copied()
        .filter(|p| *p != PickPhase::Idle as u32)
        .collect();
    assert!(moving.windows(2).all(|w| w[0] <= w[1]), "{phases:?}");
    assert!(h.states.iter().any(|s| s.flags & ARM_FLAG_MOVING != 0));
    let last = h.wait_state("idle after the pick", |s| {
        s.phase == PickPhase::Idle as u32 && s.pick_request_id == 0
    });
    let t = last.base_T_tool;
    assert!((t[3] - last.tcp_pose[0]).abs() < 1e-9 && (t[11] - last.tcp_pose[2]).abs() < 1e-9);
    // One command connection throughout; no introspection.
    assert_eq!(h.rig.fr5.max_concurrent_rpc_clients(), 1);
    assert!(!h.rig.fr5.powered_off());

    // SIGTERM: a clean exit.
    assert!(h.hwio.stop_with(nix::sys::signal::Signal::SIGTERM).success());
}

#[test]
fn targets_outside_the_workspace_are_refused_with_no_motion() {
    let mut h = start("refuse");
    h.rig.fr5.clear_record();
    for (target, why) in [
        ([5000.0, 600.0, 400.0], "outside the workspace"),
        // Inside the box, but the approach point P is not.
        ([0.0, -150.0, 400.0], "approach point P"),
        ([f64::NAN, 600.0, 400.0], "invalid request"),
    ] {
        let r = h.pick(target);
        assert_outcome(&r, PickOutcome::Refused);
        assert!(r.reason_text().contains(why), "{target:?}: {}", r.reason_text());
    }
    assert!(
        h.rig.fr5.motion_commands().is_empty(),
        "no motion command for a refused pick: {:?}",
        h.rig.fr5.motion_commands()
    );
    assert!(h.board_actuations().is_empty(), "{:?}", h.board_actuations());
    // Hostile messages are rejected, not acted on: a request from another format version, a
    // safety command of an unknown kind or version.
    let (id, pending) = {
        let id = h.next_id;
        h.next_id += 1;
        let req = PickRequest {
            format_version: FORMAT_VERSION + 1,
            ..pick_request(id, 100 + id, FRUIT_A)
        };
        (id, h.client.send(&req).expect("send"))
    };
    let r = h.wait_result(id, &pending);
    assert_outcome(&r, PickOutcome::Refused);
    assert!(r.reason_text().contains("invalid request"), "{}", r.reason_text());
    for (version, kind) in [
        (FORMAT_VERSION, 7),
        (FORMAT_VERSION + 1, SafetyCommandKind::SafeStop as u32),
    ] {
        h.safety
            .publish(&SafetyCommand {
                format_version: version,
                kind,
                sequence: 99,
                issued_time_ns: 0,
            })
            .expect("publish");
    }
    assert!(h.rig.fr5.commands().iter().all(|c| c.method != "StopMotion"));
    // A good target still works afterwards.
    let r = h.pick(FRUIT_B);
    assert_outcome(&r, PickOutcome::Success);
}

#[test]
fn a_controller_fault_shows_in_arm_state_and_refuses_picks() {
    let mut h = start("fault");
    h.rig.fr5.inject_fault(1, 22);
    let s = h.wait_state("the fault in arm state", |s| {
        s.flags & ARM_FLAG_FAULTED != 0 && (s.error_main, s.error_sub) == (1, 22)
    });
    assert_eq!(s.phase, PickPhase::Idle as u32);
    h.rig.fr5.clear_record();
    let r = h.pick(FRUIT_A);
    assert_outcome(&r, PickOutcome::Refused);
    assert!(r.reason_text().contains("main=1 sub=22"), "{}", r.reason_text());
    assert!(h.rig.fr5.motion_commands().is_empty());
    // Cleared at the controller: the flag drops and picks run again.
    h.rig.fr5.inject_fault(0, 0);
    h.wait_state("fault cleared", |s| s.flags & ARM_FLAG_FAULTED == 0);
    let r = h.pick(FRUIT_A);
    assert_outcome(&r, PickOutcome::Success);
}

#[test]
fn a_safety_stop_mid_pick_stops_the_arm_at_once_and_resume_goes_home() {
    let mut h = start("stop");
    let trials: usize = std::env::var("HWIO_STOP_TRIALS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(4)
        .max(2);
    let mut latencies_ms = Vec::new();
    for k in 0..trials {
        let (id, pending) = h.send_pick(FRUIT_A);
        // Trial 0 stops during the close (the board must get STOP too); the others during an
        // arm motion, at varying points of it.
        let during_close = k == 0;
        if during_close {
            // Watched on the emulator itself: the close lasts only ~0.1 s at this time scale.
            h.wait_rig("the jaws to close", 1, |r| {
                r.board.snapshot().state == BoardState::Closing
            });
        } else {
            h.wait_state("moving to P", |s| {
                s.pick_request_id == id && s.phase == PickPhase::MoveToApproach as u32
            });
            h.wait_rig("the arm to move", 2, |r| r.fr5.snapshot().moving);
            std::thread::sleep(Duration::from_millis(25 * k as u64));
        }
        let stops_before = stop_motions(&h.rig.fr5);
        let issued = h.safety(SafetyCommandKind::SafeStop);
        if during_close {
            // The cut may be done and the fruit in the jaws: the pick stays open (journaled)
            // and is answered by the recovery after Resume, not called aborted.
            std::thread::sleep(Duration::from_millis(500));
            assert!(
                h.client.receive(&pending).expect("receive").is_none(),
                "a pick stopped during the close is not answered before the recovery"
            );
        } else {
            let r = h.wait_result(id, &pending);
            assert_outcome(&r, PickOutcome::Aborted);
            assert!(r.reason_text().contains("safety stop"), "{}", r.reason_text());
        }
        // The controller recorded StopMotion; time it from the command.
        let started = h.rig.fr5.started_at();
        let stop = h
            .rig
            .fr5
            .commands()
            .into_iter()
            .filter(|c| c.method == "StopMotion")
            .nth(stops_before)
            .expect("the controller received StopMotion");
        let at = started + stop.at;
        latencies_ms.push(at.saturating_duration_since(issued).as_secs_f64() * 1e3);
        // The arm comes to rest within its deceleration and stays there.
        h.wait_rig("the arm to stop", 5, |r| !r.fr5.snapshot().moving);
        let motions = h.rig.fr5.motion_commands().len();
        // Behaviour, not speed: after the stop command no further motion went out.
        let late: Vec<_> = h
            .rig
            .fr5
            .motion_commands()
            .into_iter()
            .filter(|c| started + c.at > issued)
            .collect();
        assert!(late.is_empty(), "motion after the safety stop: {late:?}");
        if during_close {
            let board_stop = h
                .rig
                .board
                .commands()
                .into_iter()
                .find(|(_, c)| *c == BoardCommand::Stop)
                .map(|(at, _)| h.rig.board.started_at() + at)
                .expect("the board got STOP");
            eprintln!(
                "safety stop during the close -> STOP at the board: {:.1} ms",
                board_stop.saturating_duration_since(issued).as_secs_f64() * 1e3
            );
            assert!(
                !h.board_actuations().contains(&BoardCommand::Release),
                "the grip is kept"
            );
        }
        h.wait_state("safe stop", |s| s.phase == PickPhase::SafeStop as u32);
        // While stopped, picks are refused and nothing moves.
        let r = h.pick(FRUIT_B);
        assert_outcome(&r, PickOutcome::Refused);
        assert!(r.reason_text().contains("safe stop"), "{}", r.reason_text());
        assert_eq!(h.rig.fr5.motion_commands().len(), motions);

        // Resume: home at the recovery speed, then idle.
        let before = h.rig.fr5.commands().len();
        h.safety(SafetyCommandKind::Resume);
        h.wait_state("idle after resume", |s| s.phase == PickPhase::Idle as u32);
        assert!(h.home_distance_mm() < 1.0, "resume goes home");
        let after: Vec<_> = h.rig.fr5.commands().into_iter().skip(before).collect();
        let speeds: Vec<i64> = after
            .iter()
            .filter(|c| c.method == "SetSpeed")
            .filter_map(|c| c.params.first().and_then(|v| v.as_i32()).map(i64::from))
            .collect();
        assert_eq!(speeds, [15], "home at arm.recovery_speed_percent");
        assert!(after.iter().any(|c| c.method == "MoveJ"));
        if during_close {
            // The recovery finished the cut, deposited the fruit and answered the pick.
            let r = h.wait_result(id, &pending);
            assert_outcome(&r, PickOutcome::Success);
            assert!(r.reason_text().contains("recovered after"), "{}", r.reason_text());
            assert!(
                h.board_actuations().contains(&BoardCommand::Release),
                "released over the basket"
            );
        }
    }
    let mut sorted = latencies_ms.clone();
    sorted.sort_by(f64::total_cmp);
    let p50 = pepper_shared_types::stats::percentile_sorted(&sorted, 50.0).unwrap_or(f64::NAN);
    let max = sorted[sorted.len() - 1];
    eprintln!(
        "safety stop -> StopMotion at the controller over {} stops: p50 {p50:.1} ms, max {max:.1} ms ({latencies_ms:.1?})",
        sorted.len()
    );
    assert!(max.is_finite());
}

#[test]
fn hwio_started_before_the_emulators_connects_when_they_appear() {
    let mut h = start_with("late", Mode::Late);
    let r = h.pick(FRUIT_B);
    assert_outcome(&r, PickOutcome::Success);
}

/// The supervisor's safe state with hwio in the graph: a `kill -9` of hwio mid-pick stops the
/// arm over the supervisor's own connection, the restarted hwio starts stopped (the last
/// safety command), and the supervisor's Resume brings it home and back to work.
#[test]
fn a_killed_hwio_is_restarted_and_resumes_under_the_supervisor() {
    let mut h = start_with("sup", Mode::Supervised);
    let first = h
        .hwio
        .seen
        .iter()
        .find_map(|l| l.contains("started hwio (pid").then(|| started_pid(l)).flatten());
    let hwio_pid = first.expect("the supervisor's start line for hwio");
    let (id, pending) = h.send_pick(FRUIT_A);
    h.wait_state("moving to P", |s| {
        s.pick_request_id == id && s.phase == PickPhase::MoveToApproach as u32
    });
    h.wait_rig("the arm to move", 2, |r| r.fr5.snapshot().moving);
    let stops_before = stop_motions(&h.rig.fr5);
    let killed = Instant::now();
    kill_pid(hwio_pid, nix::sys::signal::Signal::SIGKILL);
    drop(pending);
    // The supervisor stops the arm itself while hwio is down.
    let stop_at = wait_for_some("StopMotion after hwio died", 5, || {
        let fr5 = &h.rig.fr5;
        let mut stops = fr5.commands().into_iter().filter(|c| c.method == "StopMotion");
        stops.nth(stops_before).map(|c| fr5.started_at() + c.at)
    });
    eprintln!(
        "kill -9 of hwio mid-pick -> StopMotion from the supervisor: {:.1} ms",
        stop_at.saturating_duration_since(killed).as_secs_f64() * 1e3
    );
    h.wait_rig("the arm to stop", 5, |r| !r.fr5.snapshot().moving);
    h.hwio.wait_restarted("hwio", hwio_pid);
    // The new hwio becomes ready and starts stopped (the supervisor's SafeStop is the safety
    // topic's history), in either order; then the supervisor's Resume (every stage healthy
    // again) brings it home.
    let since = h.hwio.seen.len();
    for needle in [
        "ready for picks",
        "safety stop (command",
        "back at the initial pose",
    ] {
        if !h.hwio.seen[since..].iter().any(|l| l.contains(needle)) {
            h.hwio.wait_for_text(needle, needle);
        }
    }
    h.wait_state("idle after the resume", |s| {
        s.phase == PickPhase::Idle as u32 && s.flags & ARM_FLAG_CONNECTED != 0
    });
    wait_until("home after the resume", 20, || h.home_distance_mm() <= 1.0);
    let r = h.pick(FRUIT_B);
    assert_outcome(&r, PickOutcome::Success);
    assert!(h.hwio.stop_with(nix::sys::signal::Signal::SIGTERM).success());
}

#[test]
fn a_lost_controller_ends_hwio_with_a_clear_error() {
    let mut h = start("lostarm");
    h.rig.fr5.power_off();
    let status = h.hwio.wait_end();
    assert!(!status.success(), "{status:?}");
    assert!(
        h.hwio.seen.iter().any(|l| l.contains("lost the FR5 controller")),
        "{:?}",
        h.hwio.seen
    );
}

#[test]
fn a_silent_board_ends_hwio_with_a_clear_error() {
    let mut h = start("lostboard");
    h.rig.board.set_faults(pepper_sim::emulators::Stm32Faults {
        silent: true,
        ..Default::default()
    });
    let status = h.hwio.wait_end();
    assert!(!status.success(), "{status:?}");
    assert!(
        h.hwio
            .seen
            .iter()
            .any(|l| l.contains("lost the end-effector board")),
        "{:?}",
        h.hwio.seen
    );
    // The arm was never moved.
    assert!(h.rig.fr5.motion_commands().is_empty());
}
