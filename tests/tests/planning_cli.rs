//! The planning tools of the `pepper` binary: `pepper calibrate collect` against the FR5
//! emulator (the real driver over loopback XML-RPC), `pepper calibrate hand-eye` checked against
//! the simulator's true `tool_T_camera`, and `pepper log`.
//!
//! Needs `cargo build -p pepper-supervisor --bins` first.

use pepper_planning::harvest_log::{HarvestLog, RunMode};
use pepper_planning::planner::PickOrder;
use pepper_test_fixture::{fresh_temp_dir, loopback_arm_toml, write_config, Controller, Spawned, GENEROUS};
use std::path::Path;

/// Runs `pepper ARGS`, expects success, returns its output lines.
fn pepper(args: &[&str]) -> Vec<String> {
    let mut p = Spawned::pepper(args);
    p.drain(GENEROUS);
    let status = p.wait_exit(GENEROUS);
    assert!(
        status.success(),
        "pepper {args:?}: {status}\n{}",
        p.seen.join("\n")
    );
    p.seen.clone()
}

fn error_vs_truth(path: &Path) -> (f64, f64) {
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(path).expect("result")).expect("json");
    let e = &v["error_vs_truth"];
    (
        e["translation_mm"].as_f64().expect("translation_mm"),
        e["rotation_deg"].as_f64().expect("rotation_deg"),
    )
}

#[test]
fn collect_on_the_fr5_emulator_then_calibrate_recovers_the_true_hand_eye() {
    let defaults = pepper_config::Config::default();
    let emulator = Controller::at_initial_pose(8.0).emu;
    // A camera turned and tilted on the flange, so that no axis is trivially right.
    let truth = pepper_planning::pose::isometry_to_row_major(
        &pepper_planning::pose::fr5_pose_to_isometry(&[32.0, -61.0, 44.0, 5.0, -3.0, 12.0]).expect("pose"),
    );
    let toml = loopback_arm_toml(emulator.rpc_addr().port(), emulator.state_addr().port())
        + &format!("\n[sim]\ntool_T_camera_true = {:?}\n", truth.to_vec());
    let config = write_config("plancal", &toml);
    let dir = config.parent().expect("dir").to_path_buf();
    let c = config.to_str().expect("utf-8");

    let obs = dir.join("obs.json");
    pepper(&[
        "calibrate",
        "collect",
        "--config",
        c,
        "--out",
        obs.to_str().expect("utf-8"),
        "--poses",
        "8",
    ]);
    let motions = emulator.motion_commands();
    assert!(
        motions.len() >= 9,
        "8 poses and the way home: {} motions",
        motions.len()
    );
    let ws = (defaults.arm.workspace_min_mm, defaults.arm.workspace_max_mm);
    for m in &motions {
        if let Some(p) = m.motion_target() {
            assert!(
                (0..3).all(|k| p[k] >= ws.0[k] && p[k] <= ws.1[k]),
                "motion outside the workspace: {p:?}"
            );
        }
    }
    // The arm ends where picking starts.
    let at = emulator.base_T_tool();
    let home = pepper_planning::pose::isometry_to_row_major(
        &pepper_planning::pose::fr5_pose_to_isometry(&defaults.arm.initial_pose).expect("home"),
    );
    for k in [3, 7, 11] {
        assert!((at[k] - home[k]).abs() < 1.0, "not back home: {at:?}");
    }

    for method in ["tsai", "park", "horaud"] {
        let out = dir.join(format!("he-{method}.json"));
        pepper(&[
            "calibrate",
            "hand-eye",
            "--input",
            obs.to_str().expect("utf-8"),
            "--method",
            method,
            "--truth-config",
            c,
            "--out",
            out.to_str().expect("utf-8"),
        ]);
        let (mm, deg) = error_vs_truth(&out);
        // Noise-free: the poses went through the wire (FR5 degrees) and back.
        assert!(mm < 1.0 && deg < 0.1, "{method}: {mm} mm, {deg} deg");
    }

    // With camera noise the error is reported, and stays small with 12 poses.
    let noisy = dir.join("obs-noisy.json");
    pepper(&[
        "calibrate",
        "collect",
        "--config",
        c,
        "--out",
        noisy.to_str().expect("utf-8"),
        "--poses",
        "12",
        "--seed",
        "4",
        "--camera-noise-mm",
        "0.5",
        "--camera-noise-deg",
        "0.1",
    ]);
    let out = dir.join("he-noisy.json");
    let lines = pepper(&[
        "calibrate",
        "hand-eye",
        "--input",
        noisy.to_str().expect("utf-8"),
        "--truth-config",
        c,
        "--out",
        out.to_str().expect("utf-8"),
    ]);
    assert!(
        lines.iter().any(|l| l.contains("from the true tool_T_camera")),
        "{lines:?}"
    );
    let (mm, deg) = error_vs_truth(&out);
    assert!(mm < 5.0 && deg < 1.0, "noisy: {mm} mm, {deg} deg");
}

#[test]
fn pepper_log_prints_runs_as_csv_and_json() {
    let dir = fresh_temp_dir("planlog");
    let db = dir.join("harvest.sqlite");
    let mut log = HarvestLog::open(&db).expect("log");
    log.start_session(RunMode::New, "cfg", PickOrder::DepthFirst)
        .expect("run 1");
    log.end_run(1, "complete").expect("end");
    log.start_session(RunMode::New, "cfg", PickOrder::DetectionOrder)
        .expect("run 2");
    drop(log);
    let d = db.to_str().expect("utf-8");

    let list = pepper(&["log", "--db", d, "--list"]);
    assert!(
        list.iter().any(|l| l.starts_with("1,") && l.contains("complete")),
        "{list:?}"
    );
    assert!(
        list.iter()
            .any(|l| l.starts_with("2,") && l.contains("detection_order")),
        "{list:?}"
    );

    let json = pepper(&["log", "--db", d, "--run", "1", "--format", "json"]).join("\n");
    let v: serde_json::Value = serde_json::from_str(&json).expect("json");
    assert_eq!(v["run"]["run_id"], 1);
    assert_eq!(v["summary"]["attempts"], 0);

    let csv = pepper(&["log", "--db", d]);
    assert!(csv[0].starts_with("run_id,order_index"), "{csv:?}");

    // A missing log is a clear error, not a new empty file.
    let missing = dir.join("nope.sqlite");
    let mut p = Spawned::pepper(&["log", "--db", missing.to_str().expect("utf-8")]);
    p.drain(GENEROUS);
    assert!(!p.wait_exit(GENEROUS).success());
    assert!(
        p.seen.iter().any(|l| l.contains("no such harvest log")),
        "{:?}",
        p.seen
    );
    assert!(!missing.exists());
}
