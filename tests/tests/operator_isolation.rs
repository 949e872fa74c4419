//! The operator page is a stage of its own: during a simulated harvest (the shipped sim.toml
//! graph), `kill -9` and `SIGSTOP` of `pepper-operator` and a flood of requests on it never
//! touch supervision. The page is restarted (a new pid, serving again), no safe stop is issued
//! for it, the supervisor keeps publishing its status while the page is frozen, and the harvest
//! goes on to the end of the field.

use pepper_test_fixture::*;
use std::io::{Read, Write};
use std::net::TcpStream;
use std::time::{Duration, Instant};

const TOKEN: &str = "isolation-token-0123456789";

fn get(addr: &str, path: &str, auth: Option<&str>, method: &str) -> Option<u16> {
    let mut s = TcpStream::connect(addr).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(10))).ok()?;
    s.set_write_timeout(Some(Duration::from_secs(10))).ok()?;
    let auth = auth
        .map(|t| format!("Authorization: Bearer {t}\r\n"))
        .unwrap_or_default();
    write!(
        s,
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\n{auth}Content-Length: 0\r\n\r\n"
    )
    .ok()?;
    let mut raw = Vec::new();
    s.read_to_end(&mut raw).ok()?;
    String::from_utf8_lossy(&raw)
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()
}

fn page_address(line: &str) -> String {
    line.split("http://")
        .nth(1)
        .and_then(|s| s.split('/').next())
        .expect("address")
        .to_string()
}

/// `pepper status --json`: the supervisor's status, read over iceoryx2 within 3 s.
fn status(cfg: &str) -> serde_json::Value {
    let out = std::process::Command::new(bin_dir().join("pepper"))
        .args(["status", "--json", "--config", cfg])
        .current_dir(repo_root())
        .output()
        .expect("pepper status");
    assert!(
        out.status.success(),
        "pepper status failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("status JSON")
}

fn stage_state(status: &serde_json::Value, stage: &str) -> String {
    status["stages"]
        .as_array()
        .and_then(|a| a.iter().find(|s| s["stage"] == stage))
        .and_then(|s| s["state"].as_str())
        .unwrap_or("?")
        .to_string()
}

#[test]
fn killing_freezing_and_flooding_the_page_never_touches_the_harvest() {
    let ns = unique_namespace("opisolation");
    let dir = fresh_temp_dir("opisolation");
    let mut cfg = ShippedConfig::with_namespace(&ns, &dir);
    cfg.set("sim", "plants", 1i64)
        .set("sim", "plants_per_row", 1i64)
        .set("sim", "min_fruit_per_plant", 4i64)
        .set("sim", "max_fruit_per_plant", 4i64)
        .set("sim", "time_scale", 8.0)
        .set("supervisor", "startup_timeout_ms", 60_000i64)
        .set("operator", "enabled", true)
        .set("operator", "address", "127.0.0.1:0")
        .set("operator", "token", TOKEN);
    let stages = cfg.table["supervisor"]["stages"]
        .as_array()
        .cloned()
        .unwrap_or_default();
    assert!(
        stages.iter().any(|s| s.as_str() == Some("operator")),
        "sim.toml runs the page as a stage"
    );
    let cfg_path = cfg.write_in(&dir);
    let cfg_s = cfg_path.display().to_string();
    let mut run = Spawned::new(
        &bin_dir().join("pepper"),
        &["run", "--config", &cfg_s],
        &repo_root(),
    );
    let started = run.wait_for("the page started", GENEROUS, |l| {
        l.contains("started operator (pid")
    });
    let pid1 = started_pid(&started).expect("pid");
    let addr = page_address(&run.wait_for("the page address", GENEROUS, |l| {
        l.contains("operator page on http://")
    }));
    run.wait_for("all stages healthy", Duration::from_secs(180), |l| {
        l.contains("stages healthy")
    });
    assert_eq!(get(&addr, "/", None, "GET"), Some(200));
    run.wait_for("the first pick", Duration::from_secs(300), |l| {
        l.contains("[planning]") && l.contains("pick request")
    });

    // kill -9: restarted with a new pid, serving again; no safe stop for it.
    kill_pid(pid1, nix::sys::signal::Signal::SIGKILL);
    run.wait_for("the death noticed", GENEROUS, |l| {
        l.contains(&format!("operator (pid {pid1}) failed"))
    });
    let restarted = run.wait_for("the page restarted", GENEROUS, |l| {
        l.contains("started operator (pid")
    });
    let pid2 = started_pid(&restarted).expect("pid");
    assert_ne!(pid1, pid2);
    let addr = page_address(&run.wait_for("the page back", GENEROUS, |l| {
        l.contains("operator page on http://")
    }));
    assert_eq!(get(&addr, "/api/state", None, "GET"), Some(200));

    // A flood: many connections at once, refused actions, junk. The supervisor keeps answering.
    let flood: Vec<_> = (0..8)
        .map(|t| {
            let a = addr.clone();
            std::thread::spawn(move || {
                let mut answered = 0;
                for i in 0..40 {
                    let r = match (t + i) % 4 {
                        0 => get(&a, "/api/state", None, "GET"),
                        1 => get(&a, "/api/action/stop", Some("wrong-token-wrong-token"), "POST"),
                        2 => get(&a, "/api/history", None, "GET"),
                        _ => get(&a, "/no/such/thing", None, "DELETE"),
                    };
                    answered += r.is_some() as u32;
                }
                answered
            })
        })
        .collect();
    let during = status(&cfg_s);
    let answered: u32 = flood.into_iter().map(|h| h.join().expect("flood thread")).sum();
    assert!(answered > 0, "the page answered none of the flood");
    assert_eq!(during["all_healthy"], serde_json::json!(true), "{during}");
    assert_eq!(
        run.seen
            .iter()
            .filter(|l| l.contains("operator: SafeStop"))
            .count(),
        0,
        "no refused action acted"
    );

    // SIGSTOP: the heartbeat deadline catches it; the supervisor's status keeps coming meanwhile.
    kill_pid(pid2, nix::sys::signal::Signal::SIGSTOP);
    let frozen_at = Instant::now();
    let frozen = status(&cfg_s);
    assert_eq!(
        frozen["all_healthy"],
        serde_json::json!(true),
        "the pipeline is healthy while the page is frozen: {frozen}"
    );
    for s in ["sim", "capture", "inference", "tracking", "planning", "hwio"] {
        assert_eq!(stage_state(&frozen, s), "healthy", "{s}: {frozen}");
    }
    run.wait_for("the hang noticed", GENEROUS, |l| {
        l.contains(&format!("operator (pid {pid2}) failed")) && l.contains("hung")
    });
    let third = run.wait_for("the page restarted again", GENEROUS, |l| {
        l.contains("started operator (pid")
    });
    let pid3 = started_pid(&third).expect("pid");
    assert_ne!(pid3, pid2);
    let addr = page_address(&run.wait_for("the page back again", GENEROUS, |l| {
        l.contains("operator page on http://")
    }));
    assert_eq!(get(&addr, "/", None, "GET"), Some(200));
    eprintln!(
        "frozen page replaced after {:.1} s",
        frozen_at.elapsed().as_secs_f64()
    );

    // The harvest goes on to the end of the field.
    run.wait_for("the field finished", Duration::from_secs(600), |l| {
        l.contains("harvest task complete")
    });
    let stops_for_the_page: Vec<&String> = run
        .seen
        .iter()
        .filter(|l| l.contains("SAFE STOP") && l.contains("operator"))
        .collect();
    assert!(
        stops_for_the_page.is_empty(),
        "safe stops for the page: {stops_for_the_page:?}"
    );
    assert!(
        !run.seen.iter().any(|l| l.contains("giving up")),
        "the run never escalated: {:?}",
        &run.seen[run.seen.len().saturating_sub(30)..]
    );
    run.signal(nix::sys::signal::Signal::SIGINT);
    let st = run.wait_exit(GENEROUS);
    assert!(st.success(), "{st:?}");
}
