//! The foundation: `pepper run` starts capture and a consumer as separate processes, frames
//! flow over iceoryx2, Ctrl-C stops everything, a run after `kill -9` starts cleanly, a killed
//! stage is restarted, and a bad config stops before any stage starts.

use nix::sys::signal::Signal;
use pepper_integration_tests::*;
use std::time::Duration;

fn config(ns: &str) -> String {
    format!(
        r#"
[ipc]
namespace = "{ns}"
[camera]
backend = "synthetic"
width = 320
height = 240
fps = 30
[supervisor]
stages = ["capture", "probe"]
heartbeat_period_ms = 100
heartbeat_deadline_ms = 3000
restart_backoff_initial_ms = 100
"#
    )
}

fn start(test: &str) -> (Spawned, String) {
    let ns = unique_namespace(test);
    let cfg = write_config(test, &config(&ns));
    let cfg_s = cfg.display().to_string();
    let run = Spawned::new(
        &bin_dir().join("pepper"),
        &["run", "--config", &cfg_s],
        &repo_root(),
    );
    (run, cfg_s)
}

/// Waits until the probe has checked at least `n` more frames, all good.
fn wait_frames(run: &mut Spawned, n: u64) {
    run.wait_for(&format!("probe reporting {n} good frames"), GENEROUS, |l| {
        l.starts_with("[probe]")
            && probe_counts(l).is_some_and(|(ok, bad)| {
                assert_eq!(bad, 0, "probe saw bad frames: {l}");
                ok >= n
            })
    });
}

#[test]
fn frames_flow_between_processes_and_sigint_stops_everything() {
    let (mut run, cfg) = start("flow");
    run.wait_for("all stages healthy", GENEROUS, |l| {
        l.contains("all 2 stages healthy")
    });
    wait_frames(&mut run, 20);
    let stage_pids_before = pids_with_cmdline(&cfg);
    assert!(
        stage_pids_before.len() >= 2,
        "capture and probe run as separate processes: {stage_pids_before:?}"
    );
    run.signal(Signal::SIGINT);
    let status = run.wait_exit(GENEROUS);
    assert!(status.success(), "clean exit after SIGINT: {status:?}");
    run.drain(Duration::from_secs(5));
    assert!(run
        .seen
        .iter()
        .any(|l| l.contains("capture exited with status 0")));
    assert!(run.seen.iter().any(|l| l.contains("probe exited with status 0")));
    std::thread::sleep(Duration::from_millis(200));
    assert!(
        pids_with_cmdline(&cfg).is_empty(),
        "no stage outlives the supervisor"
    );
}

#[test]
fn run_after_kill_9_of_everything_starts_cleanly() {
    let (mut run, cfg) = start("kill9");
    run.wait_for("all stages healthy", GENEROUS, |l| {
        l.contains("all 2 stages healthy")
    });
    wait_frames(&mut run, 5);
    // SIGKILL the supervisor: PR_SET_PDEATHSIG takes the stages with it, leaving stale nodes.
    run.signal(Signal::SIGKILL);
    let _ = run.wait_exit(GENEROUS);
    let deadline = std::time::Instant::now() + GENEROUS;
    while !pids_with_cmdline(&cfg).is_empty() {
        assert!(
            std::time::Instant::now() < deadline,
            "stages outlived a SIGKILLed supervisor"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let cfg_path = std::path::PathBuf::from(&cfg);
    let mut again = Spawned::new(
        &bin_dir().join("pepper"),
        &["run", "--config", &cfg],
        &repo_root(),
    );
    again.wait_for("all stages healthy", GENEROUS, |l| {
        l.contains("all 2 stages healthy")
    });
    wait_frames(&mut again, 20);
    assert!(
        again.seen.iter().any(|l| l.contains("stale iceoryx2 node")),
        "the second run removed the killed run's stale nodes"
    );
    again.signal(Signal::SIGTERM);
    assert!(again.wait_exit(GENEROUS).success());
    drop(cfg_path);
}

#[test]
fn killed_stage_is_restarted_and_frames_flow_again() {
    let (mut run, cfg) = start("restart");
    let line = run.wait_for("capture started", GENEROUS, |l| {
        l.contains("started capture (pid")
    });
    let pid: i32 = line
        .split("pid ")
        .nth(1)
        .and_then(|s| s.trim_end_matches(')').parse().ok())
        .expect("capture pid");
    wait_frames(&mut run, 10);
    nix::sys::signal::kill(nix::unistd::Pid::from_raw(pid), Signal::SIGKILL).expect("kill capture");
    run.wait_for("capture failure noticed", GENEROUS, |l| {
        l.contains("capture") && l.contains("killed by SIGKILL")
    });
    run.wait_for("capture restarted", GENEROUS, |l| {
        l.contains("started capture (pid") && !l.contains(&pid.to_string())
    });
    // The restarted capture's sequence starts at 0 again: the probe reports it, then good frames.
    run.wait_for("capture healthy again", GENEROUS, |l| {
        l.contains("capture healthy")
    });
    let before = run
        .seen
        .iter()
        .rev()
        .find_map(|l| probe_counts(l))
        .map(|c| c.0)
        .unwrap_or(0);
    run.wait_for("frames after restart", GENEROUS, |l| {
        l.starts_with("[probe]") && probe_counts(l).is_some_and(|(ok, _)| ok >= before + 20)
    });
    run.signal(Signal::SIGTERM);
    assert!(run.wait_exit(GENEROUS).success());
    assert!(pids_with_cmdline(&cfg).is_empty());
}

#[test]
fn bad_config_exits_2_naming_file_and_key_before_starting_anything() {
    let cfg = write_config("badcfg", "[camera]\nfps = 0\n[tracking]\nbogus = 1\n");
    let cfg_s = cfg.display().to_string();
    let mut run = Spawned::new(
        &bin_dir().join("pepper"),
        &["run", "--config", &cfg_s],
        &repo_root(),
    );
    let status = run.wait_exit(GENEROUS);
    run.drain(Duration::from_secs(5));
    assert_eq!(status.code(), Some(2));
    let all = run.seen.join("\n");
    assert!(all.contains(&cfg_s) && all.contains("bogus"), "{all}");
    assert!(!all.contains("started"), "no stage may start: {all}");

    let cfg = write_config("badrange", "[camera]\nfps = 0\n");
    let cfg_s = cfg.display().to_string();
    let mut check = Spawned::new(
        &bin_dir().join("pepper"),
        &["config", "check", &cfg_s],
        &repo_root(),
    );
    assert_eq!(check.wait_exit(GENEROUS).code(), Some(2));
    check.drain(Duration::from_secs(5));
    let all = check.seen.join("\n");
    assert!(
        all.contains("camera.fps") && all.contains("between 1 and 90"),
        "{all}"
    );
}

#[test]
fn config_check_prints_the_effective_config() {
    let mut check = Spawned::new(
        &bin_dir().join("pepper"),
        &["config", "check", "config/sim.toml"],
        &repo_root(),
    );
    assert!(check.wait_exit(GENEROUS).success());
    check.drain(Duration::from_secs(5));
    let all = check.seen.join("\n");
    assert!(
        all.contains("smoothing_alpha = 0.7"),
        "paper default shown: {all}"
    );
    assert!(all.contains("namespace = \"sim\""), "{all}");
}
