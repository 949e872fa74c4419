//! One supervised stage process: spawned in its own process group, ended with the supervisor
//! (PR_SET_PDEATHSIG), its output prefixed with the stage name. hwio gets SIGTERM, which it
//! handles by stopping the arm and the jaws before it exits (whatever ended the supervisor:
//! SIGKILL, the OOM killer, a panic); every other stage gets SIGKILL.

use nix::sys::signal::{killpg, Signal};
use nix::unistd::Pid;
use std::io::{BufRead, BufReader, Read, Write};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// Where stage binaries live: beside the `pepper` executable, unless PEPPER_BIN_DIR says.
pub fn stage_binary(stage: &str) -> Result<PathBuf, String> {
    let dir = match std::env::var_os("PEPPER_BIN_DIR") {
        Some(d) => PathBuf::from(d),
        None => std::env::current_exe()
            .map_err(|e| format!("cannot locate the pepper executable: {e}"))?
            .parent()
            .map(Path::to_path_buf)
            .ok_or("the pepper executable has no parent directory")?,
    };
    let path = dir.join(format!("pepper-{stage}"));
    if path.is_file() {
        Ok(path)
    } else {
        Err(format!(
            "stage binary {} not found (build the workspace: cargo build --release)",
            path.display()
        ))
    }
}

/// A running stage process.
pub struct StageChild {
    pub stage: String,
    child: Child,
    pub started: Instant,
}

impl StageChild {
    /// Spawns `binary` with `args`, in a new process group, dying with us.
    pub fn spawn(stage: &str, binary: &Path, args: &[String], restarts: u32) -> std::io::Result<Self> {
        let mut cmd = Command::new(binary);
        cmd.args(args)
            .env(pepper_shared_types::stage::RESTARTS_ENV, restarts.to_string())
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .process_group(0);
        for var in crate::systemd::SYSTEMD_ENV {
            cmd.env_remove(var);
        }
        // SAFETY: pre_exec runs in the forked child before exec; prctl is async-signal-safe.
        let death_signal = if stage == "hwio" {
            Signal::SIGTERM
        } else {
            Signal::SIGKILL
        };
        unsafe {
            cmd.pre_exec(move || {
                nix::sys::prctl::set_pdeathsig(death_signal).map_err(std::io::Error::from)?;
                // The parent may have died between fork and prctl: then nobody would kill us.
                if nix::unistd::getppid() == Pid::from_raw(1) {
                    return Err(std::io::Error::other("supervisor died during spawn"));
                }
                Ok(())
            });
        }
        let mut child = cmd.spawn()?;
        if let Some(out) = child.stdout.take() {
            prefix_lines(stage, out, false);
        }
        if let Some(err) = child.stderr.take() {
            prefix_lines(stage, err, true);
        }
        Ok(Self {
            stage: stage.to_string(),
            child,
            started: Instant::now(),
        })
    }

    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// The exit status, if the process has ended.
    pub fn try_wait(&mut self) -> Option<ExitStatus> {
        self.child.try_wait().ok().flatten()
    }

    /// Sends a signal to the stage's whole process group.
    pub fn signal(&self, sig: Signal) {
        let _ = killpg(Pid::from_raw(self.child.id() as i32), sig);
    }

    /// SIGTERM, then SIGKILL after `grace`; reaps the process.
    pub fn stop(&mut self, grace: Duration) -> Option<ExitStatus> {
        if let Some(s) = self.try_wait() {
            return Some(s);
        }
        self.signal(Signal::SIGTERM);
        let deadline = Instant::now() + grace;
        while Instant::now() < deadline {
            if let Some(s) = self.try_wait() {
                return Some(s);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        log::warn!("{} did not stop within {:?}: SIGKILL", self.stage, grace);
        self.kill()
    }

    /// SIGKILL and reap.
    pub fn kill(&mut self) -> Option<ExitStatus> {
        self.signal(Signal::SIGKILL);
        let _ = self.child.kill();
        self.child.wait().ok()
    }
}

/// Copies a child's output to ours, one line at a time, prefixed with `[stage]`.
fn prefix_lines<R: Read + Send + 'static>(stage: &str, stream: R, to_stderr: bool) {
    let prefix = format!("[{stage}] ");
    std::thread::spawn(move || {
        let reader = BufReader::new(stream);
        for line in reader.split(b'\n') {
            let Ok(line) = line else { break };
            let text = String::from_utf8_lossy(&line);
            if to_stderr {
                let _ = writeln!(std::io::stderr().lock(), "{prefix}{text}");
            } else {
                let _ = writeln!(std::io::stdout().lock(), "{prefix}{text}");
            }
        }
    });
}

/// Describes how a process ended, for logs and `pepper status`.
pub fn describe_exit(status: ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (status.code(), status.signal()) {
        (Some(c), _) => format!("exited with status {c}"),
        (None, Some(s)) => match Signal::try_from(s) {
            Ok(sig) => format!("killed by {sig:?}"),
            Err(_) => format!("killed by signal {s}"),
        },
        _ => "ended".into(),
    }
}
