//! The simulated field end to end: `pepper run` starts pepper-sim (the world and its FR5 and
//! STM32 emulators), capture with the `sim` backend and the probe; rendered frames flow to the
//! probe, the FR5 emulator listens on the configured loopback port, the STM32 pty is linked at
//! `effector.device`, ground truth lands in its file, and Ctrl-C stops everything and removes
//! the link. Needs `cargo build -p pepper-supervisor -p pepper-sim -p pepper-capture -p
//! pepper-probe --bins` first.

use nix::sys::signal::Signal;
use pepper_test_fixture::*;
use std::io::BufRead;
use std::net::TcpStream;
use std::path::Path;
use std::time::{Duration, Instant};

#[test]
fn pepper_run_streams_rendered_frames_of_the_simulated_field_through_capture() {
    let ns = unique_namespace("simcap");
    let dir = fresh_temp_dir("simcap-files");
    let link = dir.join("stm32");
    let truth = dir.join("truth.jsonl");
    let (rpc_port, state_port) = (free_port(), free_port());
    let cfg = write_config_in(
        &dir,
        &(format!(
            r#"
[ipc]
namespace = "{ns}"
[camera]
backend = "sim"
width = 320
height = 180
fps = 10
{arm}[effector]
device = "{link}"
[sim]
seed = 5
plants = 2
plants_per_row = 2
ground_truth_path = "{truth}"
"#,
            arm = loopback_arm_toml(rpc_port, state_port),
            link = link.display(),
            truth = truth.display()
        ) + &supervisor_toml(&["sim", "capture", "probe"], 60000)),
    );
    let cfg_s = path_str(&cfg);
    let mut run = Spawned::pepper_run(&cfg);
    run.wait_for("the probe reporting rendered frames", GENEROUS * 2, |l| {
        l.starts_with("[probe]")
            && probe_counts(l).is_some_and(|(ok, bad)| {
                assert_eq!(bad, 0, "probe saw bad frames: {l}");
                ok >= 10
            })
    });

    // The emulators are up where hwio's config says they are.
    assert!(
        TcpStream::connect(("127.0.0.1", rpc_port)).is_ok(),
        "FR5 emulator listens on arm.rpc_port"
    );
    let target = std::fs::read_link(&link).expect("effector.device is a link to the STM32 pty");
    assert!(target.starts_with("/dev/pts"), "{}", target.display());

    // Ground truth is written beside the pipeline, frame by frame, with fruit in view; the
    // renderer received pepper-sim's world state (the true pose) for the later frames.
    let deadline = Instant::now() + GENEROUS;
    let lines = loop {
        let lines = read_lines(&truth);
        if lines.len() >= 10 || Instant::now() > deadline {
            break lines;
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    assert!(lines.len() >= 10, "ground-truth lines: {}", lines.len());
    let last: serde_json::Value = serde_json::from_str(lines.last().expect("a line")).expect("json");
    assert_eq!(
        last["world_state"],
        serde_json::Value::Bool(true),
        "pepper-sim's state reached capture"
    );
    let fruits = last["truth"]["fruits"].as_array().expect("fruit list");
    assert!(!fruits.is_empty(), "fruit in view: {last}");
    for f in fruits {
        let b = f["box_px"].as_array().expect("box");
        let x1 = b[2].as_f64().expect("x");
        assert!(x1 <= 319.0 && f["occlusion_fraction"].as_f64().is_some());
    }

    let status = run.stop_with(Signal::SIGINT);
    assert!(status.success(), "clean exit after SIGINT: {status:?}");
    run.drain(Duration::from_secs(5));
    for stage in ["sim", "capture", "probe"] {
        assert!(
            run.seen
                .iter()
                .any(|l| l.contains(&format!("{stage} exited with status 0"))),
            "{stage} exits cleanly"
        );
    }
    assert!(
        std::fs::symlink_metadata(&link).is_err(),
        "the pty link is removed at exit"
    );
    assert!(
        pids_with_cmdline(&cfg_s).is_empty(),
        "no stage outlives the supervisor"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

fn read_lines(p: &Path) -> Vec<String> {
    match std::fs::File::open(p) {
        Ok(f) => std::io::BufReader::new(f)
            .lines()
            .map_while(Result::ok)
            .filter(|l| !l.trim().is_empty())
            .collect(),
        Err(_) => Vec::new(),
    }
}
