//! Helpers for tests that spawn the real binaries: find them, give each test its own iceoryx2
//! namespace and config, and read their output line by line with generous deadlines.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{channel, Receiver, RecvTimeoutError};
use std::time::{Duration, Instant};

/// Deadline for things that take a second on an idle machine; CI machines are slow and loaded.
pub const GENEROUS: Duration = Duration::from_secs(90);

/// The directory holding `pepper` and the `pepper-<stage>` binaries of this build.
pub fn bin_dir() -> PathBuf {
    if let Some(d) = std::env::var_os("PEPPER_BIN_DIR") {
        return PathBuf::from(d);
    }
    // target/<profile>/deps/<test-binary> -> target/<profile>
    let exe = std::env::current_exe().expect("test executable path");
    let dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("target directory")
        .to_path_buf();
    assert!(
        dir.join("pepper").is_file(),
        "{} has no `pepper` binary: run `cargo build --workspace --bins` before the integration tests",
        dir.display()
    );
    dir
}

/// The repository root (for `config/`).
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("repo root")
        .to_path_buf()
}

/// A namespace unique to this test process and name.
pub fn unique_namespace(test: &str) -> String {
    let mut ns = format!("t{}{}", std::process::id(), test);
    ns.retain(|c| c.is_ascii_alphanumeric());
    ns.truncate(32);
    ns
}

/// A loopback TCP port nobody listens on right now (for emulators a test starts).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free loopback port")
}

/// An empty temporary directory of this test process (removed first if a run left it).
pub fn fresh_temp_dir(test: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("pepper-{test}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}

/// Writes a config file into a fresh temporary directory and returns its path.
pub fn write_config(test: &str, toml: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("pepper-test-{}-{}", std::process::id(), test));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let path = dir.join("config.toml");
    std::fs::write(&path, toml).expect("write config");
    path
}

/// A spawned process whose stdout and stderr lines arrive on one channel.
pub struct Spawned {
    pub child: Child,
    lines: Receiver<String>,
    /// Every line seen so far.
    pub seen: Vec<String>,
}

impl Spawned {
    pub fn new(program: &Path, args: &[&str], cwd: &Path) -> Self {
        Self::with_env(program, args, cwd, &[])
    }

    /// Like [`Spawned::new`] with extra environment variables.
    pub fn with_env(program: &Path, args: &[&str], cwd: &Path, env: &[(&str, &str)]) -> Self {
        let mut child = Command::new(program)
            .args(args)
            .envs(env.iter().copied())
            .current_dir(cwd)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("spawn {}: {e}", program.display()));
        let (tx, rx) = channel();
        for stream in [
            Box::new(child.stdout.take().expect("stdout")) as Box<dyn std::io::Read + Send>,
            Box::new(child.stderr.take().expect("stderr")),
        ] {
            let tx = tx.clone();
            std::thread::spawn(move || {
                for line in BufReader::new(stream).lines() {
                    let Ok(line) = line else { break };
                    if tx.send(line).is_err() {
                        break;
                    }
                }
            });
        }
        Self {
            child,
            lines: rx,
            seen: Vec::new(),
        }
    }

    /// Waits for a line for which `pred` holds; returns it. Panics with the output so far on
    /// timeout or when the process closes its output first.
    pub fn wait_for(&mut self, what: &str, timeout: Duration, pred: impl Fn(&str) -> bool) -> String {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(line) => {
                    eprintln!("  | {line}");
                    self.seen.push(line.clone());
                    if pred(&line) {
                        return line;
                    }
                }
                Err(RecvTimeoutError::Timeout) => panic!("timed out after {timeout:?} waiting for {what}"),
                Err(RecvTimeoutError::Disconnected) => panic!("output ended while waiting for {what}"),
            }
        }
    }

    /// Reads the remaining output until the process closes it (or the timeout passes).
    pub fn drain(&mut self, timeout: Duration) {
        let deadline = Instant::now() + timeout;
        while let Ok(line) = self
            .lines
            .recv_timeout(deadline.saturating_duration_since(Instant::now()))
        {
            eprintln!("  | {line}");
            self.seen.push(line);
        }
    }

    /// The next line if one is already there (never waits).
    pub fn try_line(&mut self) -> Option<String> {
        let line = self.lines.try_recv().ok()?;
        eprintln!("  | {line}");
        self.seen.push(line.clone());
        Some(line)
    }

    pub fn pid(&self) -> i32 {
        self.child.id() as i32
    }

    /// Sends a signal to the process.
    pub fn signal(&self, sig: nix::sys::signal::Signal) {
        let _ = nix::sys::signal::kill(nix::unistd::Pid::from_raw(self.pid()), sig);
    }

    /// Waits for the exit status with a deadline; kills on timeout.
    pub fn wait_exit(&mut self, timeout: Duration) -> std::process::ExitStatus {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(s) = self.child.try_wait().expect("try_wait") {
                return s;
            }
            if Instant::now() > deadline {
                let _ = self.child.kill();
                panic!("process did not exit within {timeout:?}");
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Spawned {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Parses `ok N bad M` from a probe report line.
pub fn probe_counts(line: &str) -> Option<(u64, u64)> {
    let words: Vec<&str> = line.split_whitespace().collect();
    let ok = words.iter().position(|w| *w == "ok")?;
    let bad = words.iter().position(|w| *w == "bad")?;
    Some((
        words.get(ok + 1)?.parse().ok()?,
        words.get(bad + 1)?.parse().ok()?,
    ))
}

/// Pids of live processes whose command line contains `needle` (for leak checks).
pub fn pids_with_cmdline(needle: &str) -> Vec<i32> {
    let mut out = Vec::new();
    if let Ok(entries) = std::fs::read_dir("/proc") {
        for e in entries.flatten() {
            let Ok(pid) = e.file_name().to_string_lossy().parse::<i32>() else {
                continue;
            };
            if let Ok(cmd) = std::fs::read(e.path().join("cmdline")) {
                let cmd = String::from_utf8_lossy(&cmd).replace('\0', " ");
                if cmd.contains(needle) {
                    out.push(pid);
                }
            }
        }
    }
    out
}

/// The pid in a supervisor line like `started capture (pid 1234)`.
pub fn started_pid(line: &str) -> Option<i32> {
    line.split("(pid ").nth(1)?.trim_end_matches(')').parse().ok()
}

/// Sets `[section] key = value` in a parsed config.
pub fn set_config_key(cfg: &mut toml::Table, section: &str, key: &str, v: toml::Value) {
    cfg.entry(section)
        .or_insert_with(|| toml::Value::Table(Default::default()))
        .as_table_mut()
        .expect("a table")
        .insert(key.into(), v);
}

/// The shipped `config/sim.toml` with what parallel tests must not share (namespace, ports, the
/// pty link, the database, the ground truth under `dir`) and the operator page off.
pub fn shipped_sim_config(ns: &str, dir: &Path) -> toml::Table {
    let shipped = std::fs::read_to_string(repo_root().join("config/sim.toml")).expect("config/sim.toml");
    let mut cfg: toml::Table = shipped.parse().expect("sim.toml parses");
    let path = |p: &str| toml::Value::from(dir.join(p).display().to_string());
    set_config_key(&mut cfg, "ipc", "namespace", ns.into());
    set_config_key(&mut cfg, "arm", "rpc_port", i64::from(free_port()).into());
    set_config_key(&mut cfg, "arm", "state_port", i64::from(free_port()).into());
    set_config_key(&mut cfg, "effector", "device", path("effector"));
    set_config_key(&mut cfg, "planning", "harvest_log_path", path("harvest.sqlite"));
    set_config_key(&mut cfg, "sim", "ground_truth_path", path("truth.jsonl"));
    set_config_key(&mut cfg, "operator", "enabled", false.into());
    cfg
}
