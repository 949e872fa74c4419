//! Progress of long commands: an indicatif bar on a terminal; elsewhere (CI logs, pipes) a
//! plain line now and then, so a log shows the command is alive without a flood of redraws.

use indicatif::{ProgressBar, ProgressStyle};
use std::io::IsTerminal;
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// A plain line at most this often (and at every tenth of the work).
const PLAIN_PERIOD: Duration = Duration::from_secs(10);

/// How progress is shown.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// An indicatif bar on stderr.
    Bar,
    /// Plain lines on stderr.
    Lines,
    /// Nothing (tests, `--json` output on a terminal that must stay clean).
    Quiet,
}

impl Mode {
    /// A bar when stderr is a terminal, lines otherwise.
    pub fn auto() -> Self {
        if std::io::stderr().is_terminal() {
            Self::Bar
        } else {
            Self::Lines
        }
    }
}

struct Plain {
    done: u64,
    total: Option<u64>,
    last_line: Instant,
    last_tenth: u64,
    message: String,
}

/// Progress of one piece of work with a known total (or a spinner without one).
pub struct Progress {
    label: String,
    bar: Option<ProgressBar>,
    plain: Option<Mutex<Plain>>,
    started: Instant,
}

impl Progress {
    /// `total` units of `label` (None: unknown, a counter); shown as [`Mode::auto`] says.
    pub fn new(label: &str, total: Option<u64>) -> Self {
        Self::with_mode(label, total, Mode::auto())
    }

    pub fn with_mode(label: &str, total: Option<u64>, mode: Mode) -> Self {
        let (bar, plain) = match mode {
            Mode::Bar => {
                let bar = match total {
                    Some(n) => {
                        let b = ProgressBar::new(n);
                        if let Ok(style) = ProgressStyle::with_template(
                            "{prefix} [{bar:32}] {pos}/{len} {elapsed_precise} eta {eta} {msg}",
                        ) {
                            b.set_style(style.progress_chars("=> "));
                        }
                        b
                    }
                    None => {
                        let b = ProgressBar::new_spinner();
                        if let Ok(style) =
                            ProgressStyle::with_template("{prefix} {spinner} {pos} {elapsed_precise} {msg}")
                        {
                            b.set_style(style);
                        }
                        b.enable_steady_tick(Duration::from_millis(200));
                        b
                    }
                };
                bar.set_prefix(label.to_string());
                (Some(bar), None)
            }
            Mode::Lines => (
                None,
                Some(Mutex::new(Plain {
                    done: 0,
                    total,
                    last_line: Instant::now(),
                    last_tenth: 0,
                    message: String::new(),
                })),
            ),
            Mode::Quiet => (None, None),
        };
        Self {
            label: label.to_string(),
            bar,
            plain,
            started: Instant::now(),
        }
    }

    /// `n` more units done.
    pub fn inc(&self, n: u64) {
        if let Some(b) = &self.bar {
            b.inc(n);
        }
        if let Some(p) = &self.plain {
            if let Ok(mut p) = p.lock() {
                p.done += n;
                let tenth = p.total.map(|t| p.done * 10 / t.max(1)).unwrap_or(0);
                if tenth > p.last_tenth || p.last_line.elapsed() >= PLAIN_PERIOD {
                    p.last_tenth = tenth;
                    p.last_line = Instant::now();
                    eprintln!("{}", self.plain_line(&p));
                }
            }
        }
    }

    /// A short note shown beside the count (the item being worked on, a running figure).
    pub fn set_message(&self, msg: impl Into<String>) {
        let msg = msg.into();
        if let Some(b) = &self.bar {
            b.set_message(msg);
        } else if let Some(p) = &self.plain {
            if let Ok(mut p) = p.lock() {
                p.message = msg;
            }
        }
    }

    /// A line of output that must not be overdrawn by the bar.
    pub fn println(&self, line: impl AsRef<str>) {
        match &self.bar {
            Some(b) => b.println(line.as_ref()),
            None => eprintln!("{}", line.as_ref()),
        }
    }

    /// Ends the bar, leaving a final line with the count and the time taken.
    pub fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish();
        }
        if let Some(p) = &self.plain {
            if let Ok(p) = p.lock() {
                eprintln!("{} (done)", self.plain_line(&p));
            }
        }
    }

    fn plain_line(&self, p: &Plain) -> String {
        let elapsed = self.started.elapsed().as_secs_f64();
        let mut s = match p.total {
            Some(t) => format!(
                "{}: {}/{} ({:.0} %), {:.0} s",
                self.label,
                p.done,
                t,
                100.0 * p.done as f64 / t.max(1) as f64,
                elapsed
            ),
            None => format!("{}: {}, {:.0} s", self.label, p.done, elapsed),
        };
        if !p.message.is_empty() {
            s.push_str(", ");
            s.push_str(&p.message);
        }
        s
    }

    /// Units done so far (for tests and summaries).
    pub fn position(&self) -> u64 {
        if let Some(b) = &self.bar {
            return b.position();
        }
        self.plain
            .as_ref()
            .and_then(|p| p.lock().ok().map(|p| p.done))
            .unwrap_or(0)
    }
}

impl Drop for Progress {
    fn drop(&mut self) {
        if let Some(b) = &self.bar {
            if !b.is_finished() {
                b.abandon();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_in_every_mode() {
        for mode in [Mode::Lines, Mode::Quiet] {
            let p = Progress::with_mode("work", Some(20), mode);
            for _ in 0..20 {
                p.inc(1);
            }
            p.set_message("last item");
            if mode == Mode::Lines {
                assert_eq!(p.position(), 20);
                let line = p.plain.as_ref().map(|m| p.plain_line(&m.lock().expect("lock")));
                let line = line.expect("plain");
                assert!(line.starts_with("work: 20/20 (100 %)"), "{line}");
                assert!(line.ends_with("last item"), "{line}");
            }
            p.finish();
        }
        let spinner = Progress::with_mode("frames", None, Mode::Lines);
        spinner.inc(3);
        let line = spinner
            .plain
            .as_ref()
            .map(|m| spinner.plain_line(&m.lock().expect("lock")));
        assert!(line.expect("plain").starts_with("frames: 3,"));
    }
}
