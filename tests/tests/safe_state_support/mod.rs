//! Shared by the safe-state and chaos tests: an FR5 controller emulator owned by the test, a bin
//! directory where hwio and planning are the fake stage (until the real ones are there), and
//! latency figures.

#![allow(dead_code)]

use pepper_integration_tests::*;
use pepper_sim::emulators::{Fr5Emulator, Fr5EmulatorConfig};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// The controller emulator and the time its record starts from (taken just after it started,
/// so latencies computed from it can only come out too long, never too short).
pub struct Controller {
    pub emu: Fr5Emulator,
    origin: Instant,
}

impl Controller {
    pub fn start() -> Self {
        Self::start_with(Fr5EmulatorConfig {
            start_enabled: true,
            ..Default::default()
        })
    }

    pub fn start_with(cfg: Fr5EmulatorConfig) -> Self {
        let emu = Fr5Emulator::start(cfg).expect("FR5 emulator");
        Self {
            emu,
            origin: Instant::now(),
        }
    }

    pub fn rpc_port(&self) -> u16 {
        self.emu.rpc_addr().port()
    }

    /// Waits for the first StopMotion the controller received after `since`.
    pub fn wait_stop_after(&self, since: Instant, timeout: Duration) -> Option<Instant> {
        let deadline = Instant::now() + timeout;
        while Instant::now() < deadline {
            if let Some(at) = self.stops_after(since).first() {
                return Some(*at);
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        None
    }

    /// When the controller received each StopMotion after `since`.
    pub fn stops_after(&self, since: Instant) -> Vec<Instant> {
        self.emu
            .commands()
            .into_iter()
            .filter(|c| c.method == "StopMotion")
            .map(|c| self.origin + c.at)
            .filter(|at| *at >= since)
            .collect()
    }
}

/// A bin directory for `pepper run`: the listed stages are the fake stage, every other
/// `pepper-*` binary is the real one.
pub fn bin_dir_with_fakes(test: &str, fakes: &[&str]) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("pepper-bins-{}-{test}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("bin dir");
    let real = bin_dir();
    for entry in std::fs::read_dir(&real).expect("read bin dir").flatten() {
        let name = entry.file_name().to_string_lossy().to_string();
        if name.starts_with("pepper-") && !name.contains('.') && entry.path().is_file() {
            let _ = std::os::unix::fs::symlink(entry.path(), dir.join(&name));
        }
    }
    for f in fakes {
        let link = dir.join(format!("pepper-{f}"));
        let _ = std::fs::remove_file(&link);
        std::os::unix::fs::symlink(real.join("pepper-fake-stage"), &link).expect("symlink");
    }
    dir
}

/// Whether the stage binaries a test spawns are built: a failure under CI, a loud skip
/// otherwise (pepper-test-prereq).
pub fn stages_built(test: &str, stages: &[&str]) -> bool {
    let names: Vec<String> = stages.iter().map(|s| format!("pepper-{s}")).collect();
    let names: Vec<&str> = names.iter().map(String::as_str).collect();
    pepper_test_prereq::require(
        test,
        pepper_test_prereq::check_binaries(&bin_dir(), &names),
        "cargo build --workspace --bins",
    )
}

/// p50, p99, max in milliseconds.
pub fn percentiles_ms(samples: &[Duration]) -> (f64, f64, f64) {
    if samples.is_empty() {
        return (f64::NAN, f64::NAN, f64::NAN);
    }
    let mut v: Vec<f64> = samples.iter().map(|d| d.as_secs_f64() * 1e3).collect();
    v.sort_by(f64::total_cmp);
    let at = |q: f64| v[((q * (v.len() - 1) as f64).round() as usize).min(v.len() - 1)];
    (at(0.5), at(0.99), v[v.len() - 1])
}

pub fn path_str(p: &Path) -> String {
    p.display().to_string()
}
