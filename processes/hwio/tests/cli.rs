//! The bring-up commands against the emulators.

use pepper_hwio::cli::{run_arm, run_effector, ArmArgs, ArmCommand, EffectorArgs, EffectorCommand};
use pepper_sim::emulators::{Fr5Emulator, Stm32EmulatorConfig};
use pepper_test_fixture::{start_board, Controller};

fn effector_args(device: &str, command: EffectorCommand) -> EffectorArgs {
    EffectorArgs {
        config: pepper_config::DEFAULT_CONFIG_PATH.into(),
        device: Some(device.into()),
        baud: None,
        command,
    }
}

fn arm_args(emu: &Fr5Emulator, command: ArmCommand) -> ArmArgs {
    ArmArgs {
        config: pepper_config::DEFAULT_CONFIG_PATH.into(),
        host: Some("127.0.0.1".into()),
        rpc_port: Some(emu.rpc_addr().port()),
        state_port: Some(emu.state_addr().port()),
        command,
    }
}

#[test]
fn arm_commands_move_check_and_refuse() {
    let cfg = pepper_config::Config::default();
    let emu = Controller::at_initial_pose(10.0).emu;
    run_arm(&arm_args(&emu, ArmCommand::Status), &cfg).unwrap();
    let mv = ArmCommand::Move {
        x: 150.0,
        y: 500.0,
        z: 420.0,
        orientation: vec![],
        linear: false,
        speed: 50.0,
    };
    run_arm(&arm_args(&emu, mv), &cfg).unwrap();
    let p = emu.snapshot().tcp_pose;
    assert!(
        (p[0] - 150.0).abs() < 0.5 && (p[1] - 500.0).abs() < 0.5 && (p[2] - 420.0).abs() < 0.5,
        "{p:?}"
    );
    run_arm(&arm_args(&emu, ArmCommand::Home), &cfg).unwrap();
    let p = emu.snapshot().tcp_pose;
    assert!((p[1] - cfg.arm.initial_pose[1]).abs() < 0.5, "{p:?}");
    // Outside the box: refused, nothing sent.
    emu.clear_record();
    let far = ArmCommand::Move {
        x: 150.0,
        y: 2000.0,
        z: 420.0,
        orientation: vec![],
        linear: true,
        speed: 10.0,
    };
    let e = run_arm(&arm_args(&emu, far), &cfg).unwrap_err();
    assert!(e.to_string().contains("outside the workspace"), "{e}");
    assert!(emu.motion_commands().is_empty());
    run_arm(&arm_args(&emu, ArmCommand::Stop), &cfg).unwrap();
    emu.inject_fault(1, 22);
    run_arm(&arm_args(&emu, ArmCommand::Reset), &cfg).unwrap();
    assert_eq!(emu.snapshot().error, (0, 0));
}

#[test]
fn effector_commands_over_the_pty() {
    let cfg = pepper_config::Config::default();
    let board = start_board(Stm32EmulatorConfig {
        time_scale: 5.0,
        ..Default::default()
    });
    let dev = board.device_path().to_string_lossy().to_string();
    for command in [
        EffectorCommand::Ping,
        EffectorCommand::Status,
        EffectorCommand::Open { width_mm: 25.0 },
        EffectorCommand::Close,
        EffectorCommand::Release,
        EffectorCommand::Stop,
        EffectorCommand::Reset,
    ] {
        run_effector(&effector_args(&dev, command.clone()), &cfg)
            .unwrap_or_else(|e| panic!("{command:?}: {e}"));
    }
    assert!(
        (board.snapshot().width_mm - 30.0).abs() < 0.1,
        "{:?}",
        board.snapshot()
    );
    let bad = effector_args(&dev, EffectorCommand::Open { width_mm: 80.0 });
    assert!(run_effector(&bad, &cfg).is_err());
    let missing = effector_args("/dev/pepper-no-such-tty", EffectorCommand::Status);
    assert!(run_effector(&missing, &cfg).is_err());
}
