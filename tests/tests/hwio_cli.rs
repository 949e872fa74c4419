//! `pepper effector ...` and `pepper arm ...` (the bring-up commands of the real binary)
//! against the emulators started in this test process.
//!
//! Needs `cargo build -p pepper-supervisor --bins` first.

use pepper_hwio::effector::protocol::Command as BoardCommand;
use pepper_test_fixture::*;
use std::process::Command;

#[test]
fn bring_up_commands_reach_the_board_and_the_controller() {
    let dir = fresh_temp_dir("hwio-cli");
    // No fruit: the commands only move the arm and the jaws.
    let device = dir.join("tty");
    let rig = start_emulators(&EmulatorSetup {
        time_scale: 10.0,
        junctions: Vec::new(),
        ..EmulatorSetup::at(&device)
    });
    let cfg = write_config_in(
        &dir,
        &(loopback_arm_toml(rig.fr5.rpc_addr().port(), rig.fr5.state_addr().port())
            + &format!("[effector]\ndevice = \"{}\"\n", device.display())),
    );
    let pepper = |args: &[&str]| {
        let cfg = cfg.display().to_string();
        let mut all = vec![args[0], "--config", &cfg];
        all.extend_from_slice(&args[1..]);
        let out = Command::new(binary("pepper"))
            .args(&all)
            .current_dir(repo_root())
            .output()
            .expect("run pepper");
        let text = format!(
            "{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        eprintln!("pepper {args:?}: {text}");
        (out.status, text)
    };
    let (st, out) = pepper(&["effector", "open", "25"]);
    assert!(st.success() && out.contains("open: 25.0 mm"), "{out}");
    let (st, out) = pepper(&["effector", "status"]);
    assert!(st.success() && out.contains("width 25.0 mm"), "{out}");
    let (st, _) = pepper(&["effector", "open", "80"]);
    assert!(!st.success(), "wider than effector.max_width_mm is refused");
    let (st, out) = pepper(&["arm", "status"]);
    assert!(st.success() && out.contains("fault: main 0 sub 0"), "{out}");
    // Outside the workspace box: refused before anything is sent.
    rig.fr5.clear_record();
    let (st, out) = pepper(&["arm", "move", "150", "2000", "420"]);
    assert!(!st.success() && out.contains("outside the workspace"), "{out}");
    assert!(rig.fr5.motion_commands().is_empty());
    let (st, out) = pepper(&["arm", "stop"]);
    assert!(st.success(), "{out}");
    assert!(rig.fr5.commands().iter().any(|c| c.method == "StopMotion"));
    let board: Vec<BoardCommand> = rig.board.commands().into_iter().map(|(_, c)| c).collect();
    assert!(
        board.contains(&BoardCommand::Open { width_mm: 25.0 }),
        "{board:?}"
    );
    assert!(
        !board.contains(&BoardCommand::Open { width_mm: 80.0 }),
        "{board:?}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
