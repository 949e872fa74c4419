//! `pepper effector ...` and `pepper arm ...` (the bring-up commands of the real binary)
//! against the emulators started in this test process.
//!
//! Needs `cargo build -p pepper-supervisor --bins` first.

use pepper_hwio::effector::protocol::Command as BoardCommand;
use pepper_integration_tests::*;
use pepper_sim::emulators::{EmulatorRig, InMemoryField};
use std::process::Command;

#[test]
fn bring_up_commands_reach_the_board_and_the_controller() {
    let dir = std::env::temp_dir().join(format!("pepper-hwio-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let mut c = pepper_config::Config::default();
    c.arm.controller_host = "127.0.0.1".into();
    c.arm.rpc_port = 0;
    c.arm.state_port = 0;
    c.effector.device = dir.join("tty").to_string_lossy().into();
    c.sim.time_scale = 10.0;
    let rig = EmulatorRig::start(&c, Box::new(InMemoryField::default())).expect("emulators");
    let cfg = write_config(
        "hwio-cli",
        &format!(
            "[arm]\ncontroller_host = \"127.0.0.1\"\nrpc_port = {}\nstate_port = {}\n[effector]\ndevice = \"{}\"\n",
            rig.fr5.rpc_addr().port(),
            rig.fr5.state_addr().port(),
            c.effector.device
        ),
    );
    let pepper = |args: &[&str]| {
        let cfg = cfg.display().to_string();
        let mut all = vec![args[0], "--config", &cfg];
        all.extend_from_slice(&args[1..]);
        let out = Command::new(bin_dir().join("pepper"))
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
