//! What every stage does besides its work: beat, count, and report statistics once a second
//! (loop rate, latency percentiles, drops, rejections, CPU and memory), so the supervisor can
//! tell a hung stage from a busy one and `pepper top` can show each process on its own.

use crate::ipc::{IpcError, MessagePublisher, Svc};
use crate::time::monotonic_ns;
use crate::{Heartbeat, RejectCounter, RejectReason, StageId, StageStats, FORMAT_VERSION};
use hdrhistogram::Histogram;
use iceoryx2::prelude::Node;
use std::time::{Duration, Instant};

/// Environment variable through which the supervisor tells a stage how often it was restarted.
pub const RESTARTS_ENV: &str = "PEPPER_RESTARTS";

/// Statistics are published at this period.
pub const STATS_PERIOD: Duration = Duration::from_secs(1);

/// Heartbeat, counters and statistics of one stage process.
pub struct StageRuntime {
    stage: StageId,
    pid: u32,
    restarts: u32,
    heartbeat: MessagePublisher<Heartbeat>,
    stats: MessagePublisher<StageStats>,
    heartbeat_period: Duration,
    last_beat: Option<Instant>,
    last_stats: Instant,
    beat_sequence: u64,
    latency_us: Histogram<u64>,
    samples_in: u64,
    samples_in_at_last_stats: u64,
    samples_out: u64,
    samples_dropped: u64,
    rejects: RejectCounter,
    /// Stage-specific counters published in `StageStats::custom`.
    pub custom: [u64; 4],
}

impl StageRuntime {
    pub fn new(
        node: &Node<Svc>,
        ns: &str,
        stage: StageId,
        heartbeat_period: Duration,
    ) -> Result<Self, IpcError> {
        let restarts = std::env::var(RESTARTS_ENV)
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(0);
        Ok(Self {
            stage,
            pid: std::process::id(),
            restarts,
            heartbeat: MessagePublisher::new(node, &crate::heartbeat(ns, stage))?,
            stats: MessagePublisher::new(node, &crate::stats(ns, stage))?,
            heartbeat_period,
            last_beat: None,
            last_stats: Instant::now(),
            beat_sequence: 0,
            // 1 us .. 60 s, 3 significant digits: a fixed, small allocation made once.
            latency_us: Histogram::new_with_bounds(1, 60_000_000, 3)
                .map_err(|e| IpcError::Name(format!("histogram: {e}")))?,
            samples_in: 0,
            samples_in_at_last_stats: 0,
            samples_out: 0,
            samples_dropped: 0,
            rejects: RejectCounter::default(),
            custom: [0; 4],
        })
    }

    pub fn stage(&self) -> StageId {
        self.stage
    }

    /// Sends the heartbeat and the statistics when they are due. Call at least every
    /// heartbeat period from the stage's main loop: a loop that stops calling it is a hung stage.
    pub fn tick(&mut self) {
        let now = Instant::now();
        if self
            .last_beat
            .is_none_or(|t| now.duration_since(t) >= self.heartbeat_period)
        {
            self.last_beat = Some(now);
            self.beat_sequence += 1;
            let hb = Heartbeat {
                format_version: FORMAT_VERSION,
                stage: self.stage as u32,
                pid: self.pid,
                _pad: 0,
                sequence: self.beat_sequence,
                time_ns: monotonic_ns(),
            };
            if let Err(e) = self.heartbeat.publish(&hb) {
                log::warn!("heartbeat not sent: {e}");
            }
        }
        let elapsed = now.duration_since(self.last_stats);
        if elapsed >= STATS_PERIOD {
            let s = self.snapshot(elapsed);
            self.last_stats = now;
            self.samples_in_at_last_stats = self.samples_in;
            self.latency_us.reset();
            if let Err(e) = self.stats.publish(&s) {
                log::warn!("statistics not sent: {e}");
            }
        }
    }

    /// The statistics of the period that is running now.
    pub fn snapshot(&self, elapsed: Duration) -> StageStats {
        let usage = nix::sys::resource::getrusage(nix::sys::resource::UsageWho::RUSAGE_SELF).ok();
        let tv = |t: nix::sys::time::TimeVal| t.tv_sec() as f64 + t.tv_usec() as f64 * 1e-6;
        let rate = (self.samples_in - self.samples_in_at_last_stats) as f64 / elapsed.as_secs_f64().max(1e-9);
        let pct = |q: f64| {
            if self.latency_us.is_empty() {
                0.0
            } else {
                self.latency_us.value_at_quantile(q) as f64
            }
        };
        StageStats {
            format_version: FORMAT_VERSION,
            stage: self.stage as u32,
            pid: self.pid,
            restarts: self.restarts,
            time_ns: monotonic_ns(),
            loop_rate_hz: rate,
            latency_p50_us: pct(0.5),
            latency_p99_us: pct(0.99),
            latency_max_us: if self.latency_us.is_empty() {
                0.0
            } else {
                self.latency_us.max() as f64
            },
            samples_in: self.samples_in,
            samples_out: self.samples_out,
            samples_dropped: self.samples_dropped,
            samples_rejected: self.rejects.total(),
            cpu_user_s: usage.map(|u| tv(u.user_time())).unwrap_or(0.0),
            cpu_sys_s: usage.map(|u| tv(u.system_time())).unwrap_or(0.0),
            rss_bytes: resident_bytes(),
            custom: self.custom,
        }
    }

    /// One processing latency (e.g. capture-to-done of a frame), in nanoseconds.
    pub fn record_latency_ns(&mut self, ns: u64) {
        let _ = self.latency_us.record((ns / 1000).clamp(1, 60_000_000));
    }

    pub fn count_in(&mut self) {
        self.samples_in += 1;
    }
    pub fn count_out(&mut self) {
        self.samples_out += 1;
    }
    pub fn count_dropped(&mut self, n: u64) {
        self.samples_dropped += n;
    }

    /// Counts a rejected sample and logs it (throttled: first, then every power of two).
    pub fn reject(&mut self, what: &str, reason: RejectReason) {
        if self.rejects.record(reason) {
            log::warn!(
                "rejected {what}: {reason} ({} so far for this reason)",
                self.rejects.count(reason)
            );
        }
    }

    pub fn rejects(&self) -> &RejectCounter {
        &self.rejects
    }
}

/// Resident set size from /proc/self/statm (pages -> bytes); 0 when unreadable.
pub fn resident_bytes() -> u64 {
    let page = nix::unistd::sysconf(nix::unistd::SysconfVar::PAGE_SIZE)
        .ok()
        .flatten()
        .unwrap_or(4096) as u64;
    std::fs::read_to_string("/proc/self/statm")
        .ok()
        .and_then(|s| s.split_whitespace().nth(1).and_then(|v| v.parse::<u64>().ok()))
        .map(|pages| pages * page)
        .unwrap_or(0)
}

/// Keeps the Chrome trace writer alive; the trace file is complete when this is dropped.
pub struct TraceGuard {
    _guard: Option<tracing_chrome::FlushGuard>,
}

/// With `Some(path)`, records every `tracing` span of this process into a Chrome trace file
/// (opens in Perfetto or chrome://tracing). With `None`, spans cost next to nothing.
pub fn init_tracing(path: Option<&std::path::Path>) -> TraceGuard {
    use tracing_subscriber::layer::SubscriberExt;
    let Some(path) = path else {
        return TraceGuard { _guard: None };
    };
    let (layer, guard) = tracing_chrome::ChromeLayerBuilder::new()
        .file(path)
        .include_args(true)
        .build();
    let subscriber = tracing_subscriber::registry().with(layer);
    if tracing::subscriber::set_global_default(subscriber).is_err() {
        log::warn!("a tracing subscriber was already installed; --trace ignored");
        return TraceGuard { _guard: None };
    }
    log::info!("writing a Chrome trace to {}", path.display());
    TraceGuard { _guard: Some(guard) }
}

/// Per-stage log lines: `LEVEL message`; the supervisor prefixes the stage name.
pub fn init_stage_logging() {
    let _ = env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("info"))
        .format_timestamp(None)
        .format_target(false)
        .try_init();
    crate::ipc::init_logging();
}

/// The start-up and exit contract of every `pepper-<stage>` binary, written once; a stage's
/// `main` is one call to it.
///
/// In order: stage logging; the stage's command line (`Cli`, which flattens
/// `pepper_config::StageArgs`; `paths` names its config and trace files, i.e.
/// `|cli: &Cli| cli.stage.paths()`); the configuration; the Chrome trace of `--trace`; then `run`.
/// The configuration loader is passed in (`pepper_config::load`) because shared-types sits
/// below config in the crate graph.
///
/// Exit status, which the supervisor and the tests read:
/// - `0`: clean stop (`run` returned `Ok`, e.g. after SIGTERM/SIGINT), or `--help`/`--version`;
/// - `1`: runtime failure (`run` returned an error; it is logged with its whole chain);
/// - `2`: bad usage (clap's message) or bad configuration (`pepper-<stage>: <file>: <key> ...`
///   on stderr), before any device or IPC service is touched;
/// - `101`: a panic, which is a bug (Rust's own status).
pub fn run_stage<Cli, Config, LoadError>(
    stage: &str,
    paths: impl FnOnce(&Cli) -> (&std::path::Path, Option<&std::path::Path>),
    load_config: impl FnOnce(&std::path::Path) -> Result<Config, LoadError>,
    run: impl FnOnce(Cli, Config) -> anyhow::Result<()>,
) -> !
where
    Cli: clap::Parser,
    LoadError: std::fmt::Display,
{
    std::process::exit(stage_exit_status(
        stage,
        std::env::args_os(),
        paths,
        load_config,
        run,
    ))
}

/// [`run_stage`] up to the exit: the status it would exit with, for these arguments.
pub fn stage_exit_status<Cli, Config, LoadError, I, T>(
    stage: &str,
    args: I,
    paths: impl FnOnce(&Cli) -> (&std::path::Path, Option<&std::path::Path>),
    load_config: impl FnOnce(&std::path::Path) -> Result<Config, LoadError>,
    run: impl FnOnce(Cli, Config) -> anyhow::Result<()>,
) -> i32
where
    Cli: clap::Parser,
    LoadError: std::fmt::Display,
    I: IntoIterator<Item = T>,
    T: Into<std::ffi::OsString> + Clone,
{
    init_stage_logging();
    let cli = match Cli::try_parse_from(args) {
        Ok(cli) => cli,
        Err(e) => {
            // clap's own text and status: 0 for --help, 2 for a usage error.
            let _ = e.print();
            return e.exit_code();
        }
    };
    let (config, trace) = paths(&cli);
    let config = match load_config(config) {
        Ok(c) => c,
        Err(e) => {
            // A stage with a bad configuration must not touch any device.
            eprintln!("pepper-{stage}: {e}");
            return 2;
        }
    };
    let _trace = init_tracing(trace);
    match run(cli, config) {
        Ok(()) => 0,
        Err(e) => {
            log::error!("{e:#}");
            1
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn resident_size_is_readable() {
        assert!(super::resident_bytes() > 0);
    }

    /// A stage command line as the stages write theirs (`StageArgs` lives in config).
    #[derive(clap::Parser)]
    struct Cli {
        #[arg(long, default_value = "config/sim.toml")]
        config: std::path::PathBuf,
        #[arg(long)]
        trace: Option<std::path::PathBuf>,
    }

    fn status(args: &[&str], load: Result<u32, &str>, run: anyhow::Result<()>) -> (i32, bool) {
        let mut ran = false;
        let code = super::stage_exit_status(
            "test",
            std::iter::once("pepper-test").chain(args.iter().copied()),
            |cli: &Cli| (cli.config.as_path(), cli.trace.as_deref()),
            |path| {
                assert_eq!(path, std::path::Path::new("x.toml"));
                load
            },
            |_, config| {
                assert_eq!(config, 7);
                ran = true;
                run
            },
        );
        (code, ran)
    }

    #[test]
    fn exit_statuses_follow_the_contract() {
        assert_eq!(status(&["--config", "x.toml"], Ok(7), Ok(())), (0, true));
        assert_eq!(
            status(&["--config", "x.toml"], Ok(7), Err(anyhow::anyhow!("link lost"))),
            (1, true)
        );
        // A bad configuration stops the stage before its work starts.
        assert_eq!(
            status(&["--config", "x.toml"], Err("x.toml: unknown key"), Ok(())),
            (2, false)
        );
        assert_eq!(status(&["--no-such-flag"], Ok(7), Ok(())), (2, false));
        assert_eq!(status(&["--help"], Ok(7), Ok(())), (0, false));
    }
}
