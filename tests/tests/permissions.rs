//! Nobody but the service's user may read or publish on the pipeline's services: a process of a
//! second user must not be able to open the frame service, publish a fake frame, or read it.
//! iceoryx2 creates its shared memory owner-only unless its `dev_permissions` feature is on
//! (it is off in this workspace). Needs root to switch user: fails under CI without it, skips loudly otherwise.

use nix::sys::signal::Signal;
use pepper_test_fixture::*;
use std::os::unix::fs::PermissionsExt;
use std::os::unix::process::CommandExt;
use std::process::{Command, Stdio};
use std::time::Duration;

const NOBODY: u32 = 65534;

#[test]
fn second_user_cannot_open_or_publish_on_pipeline_services() {
    let root = if nix::unistd::geteuid().is_root() {
        Ok(())
    } else {
        Err("switching to a second user needs root".to_string())
    };
    if !pepper_test_fixture::prereq::require(
        "second_user_cannot_open_or_publish_on_pipeline_services",
        root,
        "run the tests as root, as CI does",
    ) {
        return;
    }
    let ns = unique_namespace("perm");
    let toml = synthetic_camera_toml(&ns, 160, 120, 30) + "[supervisor]\nstages = [\"capture\", \"probe\"]\n";
    let cfg = write_config("perm", &toml);
    // The config itself must be readable by the intruder so that only the IPC layer stops it.
    for p in [cfg.parent().expect("dir"), cfg.as_path()] {
        let mut perm = std::fs::metadata(p).expect("meta").permissions();
        perm.set_mode(if p.is_dir() { 0o755 } else { 0o644 });
        std::fs::set_permissions(p, perm).expect("chmod");
    }
    let cfg_s = path_str(&cfg);
    let mut run = Spawned::pepper_run(&cfg);
    run.wait_until_healthy(2);

    for intruder in ["pepper-capture", "pepper-probe"] {
        let out = Command::new(binary(intruder))
            .args(["--config", &cfg_s])
            .current_dir(std::env::temp_dir())
            .uid(NOBODY)
            .gid(NOBODY)
            .stdin(Stdio::null())
            .output()
            .expect("run intruder");
        let text = String::from_utf8_lossy(&out.stderr).to_string() + &String::from_utf8_lossy(&out.stdout);
        assert!(
            !out.status.success(),
            "{intruder} as another user must fail, got {:?}: {text}",
            out.status
        );
        assert!(
            !text.contains("streaming"),
            "{intruder} as another user must not publish: {text}"
        );
    }
    // The real pipeline is unharmed: the probe keeps checking good frames.
    let before = run.latest_probe_ok();
    run.wait_for("frames still flowing", GENEROUS, |l| {
        l.starts_with("[probe]") && probe_counts(l).is_some_and(|(ok, bad)| bad == 0 && ok > before + 10)
    });
    assert!(run.stop_with(Signal::SIGTERM).success());
    run.drain(Duration::from_secs(2));
}
