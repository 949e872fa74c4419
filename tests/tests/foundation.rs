//! The foundation: `pepper run` starts capture and a consumer as separate processes, frames
//! flow over iceoryx2, Ctrl-C stops everything, a run after `kill -9` starts cleanly, a killed
//! stage is restarted, and a bad config stops before any stage starts.

use nix::sys::signal::Signal;
use pepper_test_fixture::*;
use std::time::Duration;

fn config(ns: &str) -> String {
    synthetic_camera_toml(ns, 320, 240, 30) + &supervisor_toml(&["capture", "probe"], 3000)
}

fn start(test: &str) -> (Spawned, String) {
    let ns = unique_namespace(test);
    let cfg = write_config(test, &config(&ns));
    (Spawned::pepper_run(&cfg), path_str(&cfg))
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
    run.wait_until_healthy(2);
    wait_frames(&mut run, 20);
    let stage_pids_before = pids_with_cmdline(&cfg);
    assert!(
        stage_pids_before.len() >= 2,
        "capture and probe run as separate processes: {stage_pids_before:?}"
    );
    let status = run.stop_with(Signal::SIGINT);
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
    run.wait_until_healthy(2);
    wait_frames(&mut run, 5);
    // SIGKILL the supervisor: PR_SET_PDEATHSIG takes the stages with it, leaving stale nodes.
    run.signal(Signal::SIGKILL);
    let _ = run.wait_exit(GENEROUS);
    wait_until("the stages to end with the supervisor", 50, || {
        pids_with_cmdline(&cfg).is_empty()
    });
    let mut again = Spawned::pepper(&["run", "--config", &cfg]);
    again.wait_until_healthy(2);
    wait_frames(&mut again, 20);
    assert!(
        again.saw("stale iceoryx2 node"),
        "the second run removed the killed run's stale nodes"
    );
    assert!(again.stop_with(Signal::SIGTERM).success());
}

#[test]
fn killed_stage_is_restarted_and_frames_flow_again() {
    let (mut run, cfg) = start("restart");
    let pid = run.wait_started("capture");
    wait_frames(&mut run, 10);
    kill_pid(pid, Signal::SIGKILL);
    run.wait_for("capture failure noticed", GENEROUS, |l| {
        l.contains("capture") && l.contains("killed by SIGKILL")
    });
    run.wait_for("capture restarted", GENEROUS, |l| {
        l.contains("started capture (pid") && !l.contains(&pid.to_string())
    });
    // The restarted capture's sequence starts at 0 again: the probe reports it, then good frames.
    run.wait_for_text("capture healthy again", "capture healthy");
    let before = run.latest_probe_ok();
    run.wait_for("frames after restart", GENEROUS, |l| {
        l.starts_with("[probe]") && probe_counts(l).is_some_and(|(ok, _)| ok >= before + 20)
    });
    assert!(run.stop_with(Signal::SIGTERM).success());
    assert!(pids_with_cmdline(&cfg).is_empty());
}

#[test]
fn bad_config_exits_2_naming_file_and_key_before_starting_anything() {
    let cfg = write_config("badcfg", "[camera]\nfps = 0\n[tracking]\nbogus = 1\n");
    let cfg_s = path_str(&cfg);
    let mut run = Spawned::pepper_run(&cfg);
    let status = run.wait_end();
    assert_eq!(status.code(), Some(2));
    let all = run.seen.join("\n");
    assert!(all.contains(&cfg_s) && all.contains("bogus"), "{all}");
    assert!(!all.contains("started"), "no stage may start: {all}");

    let cfg = write_config("badrange", "[camera]\nfps = 0\n");
    let mut check = Spawned::pepper(&["config", "check", &path_str(&cfg)]);
    assert_eq!(check.wait_end().code(), Some(2));
    let all = check.seen.join("\n");
    assert!(
        all.contains("camera.fps") && all.contains("between 1 and 90"),
        "{all}"
    );
}

#[test]
fn config_check_prints_the_effective_config() {
    let mut check = Spawned::pepper(&["config", "check", "config/sim.toml"]);
    assert!(check.wait_end().success());
    let all = check.seen.join("\n");
    assert!(
        all.contains("smoothing_alpha = 0.7"),
        "paper default shown: {all}"
    );
    assert!(all.contains("namespace = \"sim\""), "{all}");
}
