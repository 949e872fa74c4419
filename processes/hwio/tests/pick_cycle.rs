//! Whole pick cycles against both emulators, over a real loopback socket and a pty.

use pepper_hwio::effector::protocol::Command;
use pepper_hwio::fr5::Fr5Error;
use pepper_hwio::pick::ArmPort;
use pepper_shared_types::{PickOutcome, PickPhase};
use pepper_sim::emulators::Stm32Faults;
use pepper_test_fixture::drivers::{DriverRig, TIME_SCALE};
use pepper_test_fixture::{
    board_actuations, distance_mm, lucky_physics, two_fruits, wait_until_within, FRUIT_A,
};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

#[test]
fn a_whole_pick_puts_the_fruit_in_the_basket() {
    let mut r = DriverRig::start();
    let (rep, phases) = r.pick(FRUIT_A);
    assert_eq!(rep.outcome, PickOutcome::Success, "{}", rep.reason);
    use PickPhase::*;
    // The jaws open on the way to P (arm.open_during_approach): no Opening phase of its own.
    assert_eq!(
        phases,
        vec![
            MoveToApproach,
            Advance,
            CutAndGrip,
            Retreat,
            MoveToUnload,
            Release,
            ReturnHome,
            Idle
        ]
    );
    // Ground truth: the fruit is in the basket, the other still on the plant.
    let h = r.emu.physics.lock().unwrap();
    assert_eq!(h.counts().in_basket, 1, "{:?}", h.counts());
    let j = h.field().junctions();
    assert!(j.iter().find(|j| j.fruit_id == 11).unwrap().harvested);
    assert!(!j.iter().find(|j| j.fruit_id == 12).unwrap().harvested);
    drop(h);
    // The arm is home, the board saw the handshake in order.
    let home = r.cycle.geometry.initial_pose;
    let at = r.emu.fr5.snapshot().tcp_pose;
    let d = distance_mm(&at, &home);
    assert!(d < 1.0, "not home: {at:?}");
    assert_eq!(
        board_actuations(&r.emu.board),
        vec![Command::Open { width_mm: 25.0 }, Command::Close, Command::Release]
    );
    // One command connection throughout; introspection never sent.
    assert_eq!(r.emu.fr5.max_concurrent_rpc_clients(), 1);
    assert!(!r.emu.fr5.powered_off());
    assert!(r
        .emu
        .fr5
        .commands()
        .iter()
        .all(|c| !c.method.starts_with("system.")));
    // Every MoveL on the wire is one 33-element array.
    for c in r.emu.fr5.commands().iter().filter(|c| c.method == "MoveL") {
        assert_eq!(c.params.len(), 1);
        assert_eq!(c.params[0].as_array().map(|a| a.len()), Some(33));
    }
    let (to_p, cut_grip, deposit_return) = rep.paper_groups_s();
    eprintln!(
        "phase times (robot s): to P {to_p:.2}, cutting and gripping {cut_grip:.2}, depositing and returning {deposit_return:.2}; per phase {:?}",
        rep.phase_duration.map(|d| (d.as_secs_f64() * 100.0).round() / 100.0)
    );
    for t in [to_p, cut_grip, deposit_return] {
        assert!(t > 0.0);
    }
}

#[test]
fn a_miss_is_a_failed_pick_that_skips_the_basket() {
    // The fruit is 15 mm away from where the target says: the jaws close on nothing.
    let mut junctions = two_fruits();
    junctions[0].position_base_mm[0] += 15.0;
    let mut r = DriverRig::start_with(TIME_SCALE, lucky_physics(), junctions);
    let (rep, phases) = r.pick(FRUIT_A);
    assert_eq!(rep.outcome, PickOutcome::Failed, "{}", rep.reason);
    assert!(!phases.contains(&PickPhase::MoveToUnload));
    assert!(phases.contains(&PickPhase::ReturnHome));
    assert_eq!(r.emu.physics.lock().unwrap().counts().in_basket, 0);
}

#[test]
fn unreachable_and_out_of_box_targets_are_refused_without_motion() {
    let mut r = DriverRig::start();
    r.emu.fr5.clear_record();
    let (rep, _) = r.pick([150.0, 5000.0, 400.0]);
    assert_eq!(rep.outcome, PickOutcome::Refused);
    r.emu.fr5.set_ik_unreachable(true);
    let (rep, _) = r.pick(FRUIT_A);
    assert_eq!(rep.outcome, PickOutcome::Refused);
    assert!(rep.reason.contains("unreachable"), "{}", rep.reason);
    assert!(
        r.emu.fr5.motion_commands().is_empty(),
        "{:?}",
        r.emu.fr5.motion_commands()
    );
    assert!(r.emu.board.commands().is_empty());
}

#[test]
fn a_latched_fault_refuses_motion_until_reset() {
    let mut r = DriverRig::start();
    r.emu.fr5.inject_fault(1, 22);
    r.emu.fr5.clear_record();
    let (rep, _) = r.pick(FRUIT_A);
    assert_eq!(rep.outcome, PickOutcome::Refused);
    assert!(rep.reason.contains("main=1 sub=22"), "{}", rep.reason);
    // Getters answer 14 while faulted.
    assert!(matches!(
        r.arm.get_actual_tcp_pose(0),
        Err(Fr5Error::ControllerFaulted { .. })
    ));
    // The driver itself refuses motion (not just the cycle).
    let j = r.emu.fr5.snapshot().joints_deg;
    let p = r.emu.fr5.snapshot().tcp_pose;
    assert!(matches!(
        ArmPort::move_j(&mut r.arm, &j, &p),
        Err(Fr5Error::Faulted { main: 1, sub: 22 })
    ));
    assert!(r.emu.fr5.motion_commands().is_empty());
    r.arm.reset_all_error().unwrap();
    let (rep, _) = r.pick(FRUIT_A);
    assert_eq!(rep.outcome, PickOutcome::Success, "{}", rep.reason);
}

#[test]
fn a_frozen_stream_blocks_motion() {
    let mut r = DriverRig::start();
    r.emu.fr5.freeze_stream(true);
    std::thread::sleep(Duration::from_millis(1800));
    r.emu.fr5.clear_record();
    let (rep, _) = r.pick(FRUIT_A);
    assert_eq!(rep.outcome, PickOutcome::Refused);
    assert!(rep.reason.contains("stale"), "{}", rep.reason);
    assert!(r.emu.fr5.motion_commands().is_empty());
    r.emu.fr5.freeze_stream(false);
    assert!(r.arm.stream().wait_fresh(Duration::from_secs(10)));
}

#[test]
fn corrupt_frames_are_counted_and_dropped() {
    let r = DriverRig::start();
    let before = r.arm.stream_stats();
    r.emu.fr5.corrupt_next_frames(5);
    wait_until_within("5 bad checksums", Duration::from_secs(20), 20, || {
        r.arm.stream_stats().bad_checksum >= before.bad_checksum + 5
    });
    assert_eq!(r.arm.stream_stats().bad_checksum, before.bad_checksum + 5);
    assert!(r.arm.stream().wait_fresh(Duration::from_secs(5)));
}

#[test]
fn dropped_connections_reconnect() {
    let mut r = DriverRig::start();
    r.arm.get_robot_error_code().unwrap();
    let conns = r.emu.fr5.rpc_connections();
    r.emu.fr5.drop_connections();
    std::thread::sleep(Duration::from_millis(200));
    // Getters reconnect transparently; so does the stream.
    assert_eq!(r.arm.get_robot_error_code().unwrap(), (0, 0));
    assert!(r.emu.fr5.rpc_connections() > conns);
    wait_until_within("the stream to reconnect", Duration::from_secs(20), 20, || {
        r.arm.stream_stats().connects >= 2
    });
    assert!(r.arm.stream_stats().connects >= 2, "{:?}", r.arm.stream_stats());
    assert!(r.arm.stream().wait_fresh(Duration::from_secs(10)));
}

#[test]
fn safe_stop_aborts_mid_move_within_the_deceleration() {
    // Real time, so the stop lands mid-move.
    let mut r = DriverRig::start_with(1.0, lucky_physics(), two_fruits());
    let abort = Arc::new(AtomicBool::new(false));
    let a2 = abort.clone();
    let stopper = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(700));
        a2.store(true, Ordering::SeqCst);
    });
    let (rep, phases) = r.pick_until(FRUIT_A, &abort);
    stopper.join().unwrap();
    assert_eq!(rep.outcome, PickOutcome::Aborted, "{}", rep.reason);
    assert_eq!(phases.last(), Some(&PickPhase::SafeStop));
    // The arm comes to rest, and it did so within a deceleration.
    wait_until_within("the arm to rest", Duration::from_secs(10), 10, || {
        !r.emu.fr5.snapshot().moving
    });
    assert!(!r.emu.fr5.snapshot().moving);
    let stops = r.emu.fr5.stop_distances();
    assert!(!stops.is_empty());
    // 180 deg/s at 50 % is 90 deg/s; a stop at twice 150*sqrt(0.5) deg/s^2 takes < 0.5 deg..45 deg.
    for s in &stops {
        assert!(*s >= 0.0 && *s < 45.0, "stopping distance {s} deg");
    }
    assert!(r.emu.fr5.commands().iter().any(|c| c.method == "StopMotion"));
    // The jaws got a STOP, not a release.
    assert!(!board_actuations(&r.emu.board).contains(&Command::Release));
}

#[test]
fn a_silent_board_is_a_fault_and_the_arm_stops() {
    let mut r = DriverRig::start();
    r.emu.board.set_faults(Stm32Faults {
        silent: true,
        ..Default::default()
    });
    let (rep, _) = r.pick(FRUIT_A);
    assert_eq!(rep.outcome, PickOutcome::Aborted, "{}", rep.reason);
    assert!(rep.reason.contains("end-effector"), "{}", rep.reason);
    assert!(r.gripper.fault().is_some());
    assert!(r.emu.fr5.commands().iter().any(|c| c.method == "StopMotion"));
}

#[test]
fn board_garbage_and_corrupt_replies_are_rejected() {
    let mut r = DriverRig::start();
    r.emu.board.set_faults(Stm32Faults {
        garbage_lines: 2,
        corrupt_replies: 1,
        ..Default::default()
    });
    // The corrupt ACK is dropped, so OPEN times out; the garbage is counted.
    let e = r.gripper.open(25.0, None).unwrap_err();
    assert!(e.to_string().contains("ACK"), "{e}");
    let s = r.gripper.stats();
    assert!(s.bad_checksum >= 1, "{s:?}");
    assert!(s.garbage >= 2, "{s:?}");
    r.emu.board.set_faults(Stm32Faults::default());
    r.gripper.ping().unwrap();
    let st = r.gripper.status().unwrap();
    assert!(st.width_mm >= 0.0);
}
