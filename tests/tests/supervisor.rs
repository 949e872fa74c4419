//! The supervisor's observable behaviour: systemd notifications on a NOTIFY_SOCKET this test
//! creates, and `pepper status` reflecting restarts.

use nix::sys::signal::Signal;
use pepper_test_fixture::*;
use std::os::unix::net::UnixDatagram;
use std::time::{Duration, Instant};

fn config(ns: &str) -> String {
    synthetic_camera_toml(ns, 160, 120, 30)
        + r#"
[supervisor]
stages = ["capture", "probe"]
heartbeat_deadline_ms = 3000
"#
}

/// `pepper run` of `toml`, with the pid of its first probe once both stages are healthy.
fn start(test: &str, toml: &str) -> (Spawned, std::path::PathBuf, i32) {
    let cfg = write_config(test, toml);
    let mut run = Spawned::pepper_run(&cfg);
    let probe_pid = run.wait_started("probe");
    run.wait_until_healthy(2);
    (run, cfg, probe_pid)
}

/// Waits for a new probe (not `old`) to start and become healthy.
fn wait_probe_back(run: &mut Spawned, old: i32) {
    run.wait_restarted("probe", old);
    run.wait_for_text("probe healthy again", "probe healthy");
}

#[test]
fn systemd_notify_ready_watchdog_status_stopping() {
    let ns = unique_namespace("sdnotify");
    let cfg = write_config("sdnotify", &config(&ns));
    let sock_path = cfg.with_file_name("notify.sock");
    let _ = std::fs::remove_file(&sock_path);
    let sock = UnixDatagram::bind(&sock_path).expect("bind notify socket");
    sock.set_read_timeout(Some(Duration::from_millis(200)))
        .expect("timeout");
    let sock_s = path_str(&sock_path);
    let mut run = Spawned::pepper_run_with_env(
        &cfg,
        // 400 ms watchdog: the supervisor must ping every 200 ms.
        &[("NOTIFY_SOCKET", &sock_s), ("WATCHDOG_USEC", "400000")],
    );
    let mut messages: Vec<String> = Vec::new();
    let mut buf = [0u8; 4096];
    let deadline = Instant::now() + GENEROUS;
    // Collect until READY and a few watchdog pings after it.
    loop {
        assert!(
            Instant::now() < deadline,
            "no READY=1 and watchdog pings: {messages:?}"
        );
        if let Ok(n) = sock.recv(&mut buf) {
            messages.push(String::from_utf8_lossy(&buf[..n]).trim().to_string());
        }
        let ready_at = messages.iter().position(|m| m == "READY=1");
        if let Some(i) = ready_at {
            if messages[i..].iter().filter(|m| *m == "WATCHDOG=1").count() >= 3 {
                break;
            }
        }
    }
    let ready_at = messages.iter().position(|m| m == "READY=1").expect("READY=1");
    assert!(
        messages[..ready_at]
            .iter()
            .any(|m| m == "STATUS=0/2 stages healthy: capture starting, probe starting")
            || messages[..ready_at]
                .iter()
                .any(|m| m.starts_with("STATUS=") && !m.contains("2/2")),
        "a not-yet-healthy status precedes READY: {messages:?}"
    );
    assert!(
        messages.iter().any(|m| m == "STATUS=2/2 stages healthy"),
        "{messages:?}"
    );
    assert!(run.stop_with(Signal::SIGTERM).success());
    let stop_deadline = Instant::now() + Duration::from_secs(10);
    while Instant::now() < stop_deadline && !messages.iter().any(|m| m == "STOPPING=1") {
        if let Ok(n) = sock.recv(&mut buf) {
            messages.push(String::from_utf8_lossy(&buf[..n]).trim().to_string());
        }
    }
    assert!(messages.iter().any(|m| m == "STOPPING=1"), "{messages:?}");
    let _ = std::fs::remove_file(&sock_path);
}

fn status_json(cfg: &str) -> serde_json::Value {
    let mut st = Spawned::pepper(&["status", "--json", "--config", cfg]);
    assert!(st.wait_end().success(), "pepper status failed");
    let line = st
        .seen
        .iter()
        .find(|l| l.starts_with('{'))
        .expect("json line")
        .clone();
    serde_json::from_str(&line).expect("valid json")
}

fn stage<'a>(v: &'a serde_json::Value, name: &str) -> &'a serde_json::Value {
    v["stages"]
        .as_array()
        .expect("stages")
        .iter()
        .find(|s| s["stage"] == name)
        .expect("stage row")
}

#[test]
fn status_shows_pids_states_and_restarts() {
    let (mut run, cfg, probe_pid) = start("status", &config(&unique_namespace("status")));
    let cfg_s = path_str(&cfg);
    let v = status_json(&cfg_s);
    assert_eq!(v["all_healthy"], true);
    assert_eq!(stage(&v, "probe")["pid"], probe_pid);
    assert_eq!(stage(&v, "probe")["state"], "healthy");
    assert_eq!(stage(&v, "probe")["restarts"], 0);

    kill_pid(probe_pid, Signal::SIGKILL);
    wait_probe_back(&mut run, probe_pid);
    wait_until("status to show the restart", 300, || {
        let v = status_json(&cfg_s);
        let p = stage(&v, "probe");
        if p["restarts"] == 1 && p["state"] == "healthy" {
            assert_eq!(p["last_exit"], "killed by SIGKILL");
            assert_ne!(p["pid"], probe_pid);
            return true;
        }
        false
    });
    assert!(run.stop_with(Signal::SIGTERM).success());
}

#[test]
fn sigstopped_stage_is_detected_by_its_heartbeat_deadline_killed_and_restarted() {
    let ns = unique_namespace("sigstop");
    let toml = config(&ns).replace("heartbeat_deadline_ms = 3000", "heartbeat_deadline_ms = 600");
    let (mut run, _cfg, probe_pid) = start("sigstop", &toml);
    let stopped_at = Instant::now();
    kill_pid(probe_pid, Signal::SIGSTOP);
    let hung = run.wait_for("hang detected", GENEROUS, |l| {
        l.contains(&format!("probe (pid {probe_pid}) failed"))
    });
    let detected_after = stopped_at.elapsed();
    assert!(hung.contains("no heartbeat for 600 ms (hung)"), "{hung}");
    assert!(
        detected_after >= Duration::from_millis(400),
        "a hang is a missed deadline, not a guess: detected after {detected_after:?}"
    );
    // Lost heartbeats put the arm into the safe state (here: no hwio, the command is published).
    run.wait_for_text("safe stop for the hang", "SAFE STOP (probe no heartbeat");
    wait_probe_back(&mut run, probe_pid);
    run.wait_for_text("resume", "every stage healthy again: Resume");
    assert!(
        !std::path::Path::new(&format!("/proc/{probe_pid}")).exists()
            || std::fs::read_to_string(format!("/proc/{probe_pid}/stat"))
                .map(|s| s.contains(") Z "))
                .unwrap_or(true),
        "the hung process was killed"
    );
    assert!(run.stop_with(Signal::SIGTERM).success());
}
