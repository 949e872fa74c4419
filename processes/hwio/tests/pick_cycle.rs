//! Whole pick cycles against both emulators, over a real loopback socket and a pty.

mod common;

use common::*;
use pepper_hwio::effector::protocol::Command;
use pepper_hwio::fr5::Fr5Error;
use pepper_hwio::pick::ArmPort;
use pepper_shared_types::{PickOutcome, PickPhase};
use pepper_sim::emulators::Stm32Faults;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

#[test]
fn a_whole_pick_puts_the_fruit_in_the_basket() {
    let mut r = rig();
    let abort = AtomicBool::new(false);
    let mut phases = Vec::new();
    let rep = r.cycle.run(
        &mut r.arm,
        &mut r.gripper,
        [150.0, 600.0, 400.0],
        &abort,
        &mut |p| phases.push(p),
    );
    assert_eq!(rep.outcome, PickOutcome::Success, "{}", rep.reason);
    use PickPhase::*;
    assert_eq!(
        phases,
        vec![
            MoveToApproach,
            Opening,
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
    let h = r.physics.lock().unwrap();
    assert_eq!(h.counts().in_basket, 1, "{:?}", h.counts());
    let j = h.field().junctions();
    assert!(j.iter().find(|j| j.fruit_id == 11).unwrap().harvested);
    assert!(!j.iter().find(|j| j.fruit_id == 12).unwrap().harvested);
    drop(h);
    // The arm is home, the board saw the handshake in order.
    let home = r.cycle.geometry.initial_pose;
    let at = r.fr5_emu.snapshot().tcp_pose;
    let d = ((at[0] - home[0]).powi(2) + (at[1] - home[1]).powi(2) + (at[2] - home[2]).powi(2)).sqrt();
    assert!(d < 1.0, "not home: {at:?}");
    let cmds: Vec<Command> = r.board.commands().into_iter().map(|(_, c)| c).collect();
    let acts: Vec<&Command> = cmds
        .iter()
        .filter(|c| !matches!(c, Command::Ping | Command::Status))
        .collect();
    assert_eq!(
        acts,
        vec![
            &Command::Open { width_mm: 25.0 },
            &Command::Close,
            &Command::Release
        ]
    );
    // One command connection throughout; introspection never sent.
    assert_eq!(r.fr5_emu.max_concurrent_rpc_clients(), 1);
    assert!(!r.fr5_emu.powered_off());
    assert!(r
        .fr5_emu
        .commands()
        .iter()
        .all(|c| !c.method.starts_with("system.")));
    // Every MoveL on the wire is one 33-element array.
    for c in r.fr5_emu.commands().iter().filter(|c| c.method == "MoveL") {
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
    let mut junctions = field();
    junctions[0].position_base_mm[0] += 15.0;
    let mut r = rig_with(TIME_SCALE, lucky(), junctions);
    let abort = AtomicBool::new(false);
    let mut phases = Vec::new();
    let rep = r.cycle.run(
        &mut r.arm,
        &mut r.gripper,
        [150.0, 600.0, 400.0],
        &abort,
        &mut |p| phases.push(p),
    );
    assert_eq!(rep.outcome, PickOutcome::Failed, "{}", rep.reason);
    assert!(!phases.contains(&PickPhase::MoveToUnload));
    assert!(phases.contains(&PickPhase::ReturnHome));
    assert_eq!(r.physics.lock().unwrap().counts().in_basket, 0);
}

#[test]
fn unreachable_and_out_of_box_targets_are_refused_without_motion() {
    let mut r = rig();
    let abort = AtomicBool::new(false);
    r.fr5_emu.clear_record();
    let rep = r.cycle.run(
        &mut r.arm,
        &mut r.gripper,
        [150.0, 5000.0, 400.0],
        &abort,
        &mut |_| {},
    );
    assert_eq!(rep.outcome, PickOutcome::Refused);
    r.fr5_emu.set_ik_unreachable(true);
    let rep = r.cycle.run(
        &mut r.arm,
        &mut r.gripper,
        [150.0, 600.0, 400.0],
        &abort,
        &mut |_| {},
    );
    assert_eq!(rep.outcome, PickOutcome::Refused);
    assert!(rep.reason.contains("unreachable"), "{}", rep.reason);
    assert!(
        r.fr5_emu.motion_commands().is_empty(),
        "{:?}",
        r.fr5_emu.motion_commands()
    );
    assert!(r.board.commands().is_empty());
}

#[test]
fn a_latched_fault_refuses_motion_until_reset() {
    let mut r = rig();
    let abort = AtomicBool::new(false);
    r.fr5_emu.inject_fault(1, 22);
    r.fr5_emu.clear_record();
    let rep = r.cycle.run(
        &mut r.arm,
        &mut r.gripper,
        [150.0, 600.0, 400.0],
        &abort,
        &mut |_| {},
    );
    assert_eq!(rep.outcome, PickOutcome::Refused);
    assert!(rep.reason.contains("main=1 sub=22"), "{}", rep.reason);
    // Getters answer 14 while faulted.
    assert!(matches!(
        r.arm.get_actual_tcp_pose(0),
        Err(Fr5Error::ControllerFaulted { .. })
    ));
    // The driver itself refuses motion (not just the cycle).
    let j = r.fr5_emu.snapshot().joints_deg;
    let p = r.fr5_emu.snapshot().tcp_pose;
    assert!(matches!(
        ArmPort::move_j(&mut r.arm, &j, &p),
        Err(Fr5Error::Faulted { main: 1, sub: 22 })
    ));
    assert!(r.fr5_emu.motion_commands().is_empty());
    r.arm.reset_all_error().unwrap();
    let rep = r.cycle.run(
        &mut r.arm,
        &mut r.gripper,
        [150.0, 600.0, 400.0],
        &abort,
        &mut |_| {},
    );
    assert_eq!(rep.outcome, PickOutcome::Success, "{}", rep.reason);
}

#[test]
fn a_frozen_stream_blocks_motion() {
    let mut r = rig();
    let abort = AtomicBool::new(false);
    r.fr5_emu.freeze_stream(true);
    std::thread::sleep(Duration::from_millis(1800));
    r.fr5_emu.clear_record();
    let rep = r.cycle.run(
        &mut r.arm,
        &mut r.gripper,
        [150.0, 600.0, 400.0],
        &abort,
        &mut |_| {},
    );
    assert_eq!(rep.outcome, PickOutcome::Refused);
    assert!(rep.reason.contains("stale"), "{}", rep.reason);
    assert!(r.fr5_emu.motion_commands().is_empty());
    r.fr5_emu.freeze_stream(false);
    assert!(r.arm.stream().wait_fresh(Duration::from_secs(10)));
}

#[test]
fn corrupt_frames_are_counted_and_dropped() {
    let r = rig();
    let before = r.arm.stream_stats();
    r.fr5_emu.corrupt_next_frames(5);
    let end = std::time::Instant::now() + Duration::from_secs(20);
    while r.arm.stream_stats().bad_checksum < before.bad_checksum + 5 && std::time::Instant::now() < end {
        std::thread::sleep(Duration::from_millis(20));
    }
    assert_eq!(r.arm.stream_stats().bad_checksum, before.bad_checksum + 5);
    assert!(r.arm.stream().wait_fresh(Duration::from_secs(5)));
}

#[test]
fn dropped_connections_reconnect() {
    let mut r = rig();
    r.arm.get_robot_error_code().unwrap();
    let conns = r.fr5_emu.rpc_connections();
    r.fr5_emu.drop_connections();
    std::thread::sleep(Duration::from_millis(200));
    // Getters reconnect transparently; so does the stream.
    assert_eq!(r.arm.get_robot_error_code().unwrap(), (0, 0));
    assert!(r.fr5_emu.rpc_connections() > conns);
    let end = std::time::Instant::now() + Duration::from_secs(20);
    while r.arm.stream_stats().connects < 2 && std::time::Instant::now() < end {
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(r.arm.stream_stats().connects >= 2, "{:?}", r.arm.stream_stats());
    assert!(r.arm.stream().wait_fresh(Duration::from_secs(10)));
}

#[test]
fn safe_stop_aborts_mid_move_within_the_deceleration() {
    // Real time, so the stop lands mid-move.
    let mut r = rig_with(1.0, lucky(), field());
    let abort = Arc::new(AtomicBool::new(false));
    let a2 = abort.clone();
    let stopper = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(700));
        a2.store(true, Ordering::SeqCst);
    });
    let mut phases = Vec::new();
    let rep = r.cycle.run(
        &mut r.arm,
        &mut r.gripper,
        [150.0, 600.0, 400.0],
        &abort,
        &mut |p| phases.push(p),
    );
    stopper.join().unwrap();
    assert_eq!(rep.outcome, PickOutcome::Aborted, "{}", rep.reason);
    assert_eq!(phases.last(), Some(&PickPhase::SafeStop));
    // The arm comes to rest, and it did so within a deceleration.
    let end = std::time::Instant::now() + Duration::from_secs(10);
    while r.fr5_emu.snapshot().moving && std::time::Instant::now() < end {
        std::thread::sleep(Duration::from_millis(10));
    }
    assert!(!r.fr5_emu.snapshot().moving);
    let stops = r.fr5_emu.stop_distances();
    assert!(!stops.is_empty());
    // 180 deg/s at 50 % is 90 deg/s; a stop at twice 150*sqrt(0.5) deg/s^2 takes < 0.5 deg..45 deg.
    for s in &stops {
        assert!(*s >= 0.0 && *s < 45.0, "stopping distance {s} deg");
    }
    assert!(r.fr5_emu.commands().iter().any(|c| c.method == "StopMotion"));
    // The jaws got a STOP, not a release.
    let cmds: Vec<Command> = r.board.commands().into_iter().map(|(_, c)| c).collect();
    assert!(!cmds.contains(&Command::Release));
}

#[test]
fn a_silent_board_is_a_fault_and_the_arm_stops() {
    let mut r = rig();
    r.board.set_faults(Stm32Faults {
        silent: true,
        ..Default::default()
    });
    let abort = AtomicBool::new(false);
    let rep = r.cycle.run(
        &mut r.arm,
        &mut r.gripper,
        [150.0, 600.0, 400.0],
        &abort,
        &mut |_| {},
    );
    assert_eq!(rep.outcome, PickOutcome::Aborted, "{}", rep.reason);
    assert!(rep.reason.contains("end-effector"), "{}", rep.reason);
    assert!(r.gripper.fault().is_some());
    assert!(r.fr5_emu.commands().iter().any(|c| c.method == "StopMotion"));
}

#[test]
fn board_garbage_and_corrupt_replies_are_rejected() {
    let mut r = rig();
    r.board.set_faults(Stm32Faults {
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
    r.board.set_faults(Stm32Faults::default());
    r.gripper.ping().unwrap();
    let st = r.gripper.status().unwrap();
    assert!(st.width_mm >= 0.0);
}
