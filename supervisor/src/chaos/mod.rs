//! `pepper chaos`: runs the process graph of a config under the supervisor (in this process) and
//! kills its stages at random moments chosen from a seed: SIGKILL, including in the middle of a
//! pick, one SIGSTOP (a hang), and the simulated world when it is in the graph. It measures how
//! long each stage takes to be healthy again and how long the arm takes to be stopped, and
//! checks the harvest log for duplicate picks and lost records.
//!
//! Time to arm stop: from the kill to the controller acknowledging the supervisor's own
//! StopMotion (hwio down), or to hwio reporting the safe-stop phase in its arm state (hwio up;
//! hwio sends StopMotion before it reports the phase).
//!
//! This file is the runner (the blows, the watch on the graph); `report.rs` holds the figures,
//! the harvest-log audit and their JSON and text.

mod report;

pub use report::ChaosReport;
use report::LogSnapshot;

use crate::safety::{SafetyEvent, StopPath};
use crate::supervise::{run, RunEvent, RunOptions, RunSummary, SupervisorError};
use anyhow::{anyhow, Context};
use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use pepper_config::Config;
use pepper_shared_types::ipc::{create_named_node, MessageSubscriber};
use pepper_shared_types::time::monotonic_ns;
use pepper_shared_types::{ArmState, PickPhase, StageId};
use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{channel, Receiver, RecvTimeoutError};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Options of one chaos run.
#[derive(Debug, Clone)]
pub struct ChaosOptions {
    pub config_path: PathBuf,
    pub seed: u64,
    pub kills: u32,
    /// Quiet time between recovering from one kill and the next, drawn uniformly.
    pub min_gap: Duration,
    pub max_gap: Duration,
    /// How long a killed stage may take to be healthy again (and the arm to resume).
    pub recover_timeout: Duration,
    /// After the last blow, how long to wait for planning to finish the field (`None`: stop
    /// right after the blows).
    pub finish_timeout: Option<Duration>,
}

/// How one stage was hurt.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Blow {
    Kill,
    Stop,
}

/// One round.
#[derive(Debug, Clone)]
pub struct Round {
    pub stage: StageId,
    pub blow: Blow,
    pub mid_pick: bool,
    /// Kill to healthy again; `None`: not back within the timeout.
    pub restart: Option<Duration>,
    /// Kill to arm stopped, and how; `None` when no stop was issued (or none was seen).
    pub arm_stop: Option<(Duration, StopPath)>,
    pub stop_issued: bool,
}

/// splitmix64: a seeded, dependency-free generator (the same seed gives the same chaos).
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: u64) -> u64 {
        if n == 0 {
            0
        } else {
            self.next() % n
        }
    }
    fn between(&mut self, a: Duration, b: Duration) -> Duration {
        let (a, b) = (a.as_millis() as u64, b.as_millis() as u64);
        Duration::from_millis(a + self.below(b.saturating_sub(a) + 1))
    }
}

/// What the driver knows of the graph, from the supervisor's events and hwio's arm state.
struct Watch {
    events: Receiver<RunEvent>,
    pids: HashMap<StageId, u32>,
    healthy: HashMap<StageId, bool>,
    log: Vec<RunEvent>,
    arm: Option<MessageSubscriber<ArmState>>,
    latest_arm: Option<ArmState>,
    /// (monotonic ns, phase) of every arm state seen.
    arm_history: Vec<(u64, u32)>,
    ended: bool,
}

impl Watch {
    fn pump(&mut self, wait: Duration) {
        let deadline = Instant::now() + wait;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.events.recv_timeout(left.min(Duration::from_millis(5))) {
                Ok(ev) => {
                    match &ev {
                        RunEvent::Started { stage, pid, .. } => {
                            self.pids.insert(*stage, *pid);
                            self.healthy.insert(*stage, false);
                        }
                        RunEvent::Healthy { stage, .. } => {
                            self.healthy.insert(*stage, true);
                        }
                        RunEvent::Failed { stage, .. } => {
                            self.healthy.insert(*stage, false);
                        }
                        RunEvent::Safety(_) => {}
                    }
                    self.log.push(ev);
                }
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => {
                    self.ended = true;
                    return;
                }
            }
            if let Some(sub) = &self.arm {
                while let Ok(Some(a)) = sub.receive() {
                    if a.validate().is_ok() {
                        self.arm_history.push((a.time_ns, a.phase));
                        self.latest_arm = Some(a);
                    }
                }
            }
            if Instant::now() >= deadline {
                return;
            }
        }
    }

    fn all_healthy(&self, stages: &[StageId]) -> bool {
        stages
            .iter()
            .all(|s| self.healthy.get(s).copied().unwrap_or(false))
    }

    /// A pick whose cycle is under way (a phase past Idle): a pick hwio accepts and refuses at
    /// once (out of reach) never moves the arm, so a blow then is no mid-pick blow.
    fn picking(&self) -> bool {
        self.latest_arm.as_ref().is_some_and(|a| {
            crate::safety::pick_in_progress(a) && PickPhase::from_u32(a.phase) != Some(PickPhase::Idle)
        })
    }

    /// Waits until `pred` holds (pumping events), up to `timeout`.
    fn until(&mut self, timeout: Duration, mut pred: impl FnMut(&Watch) -> bool) -> bool {
        let deadline = Instant::now() + timeout;
        while Instant::now() < deadline {
            if pred(self) {
                return true;
            }
            if self.ended {
                return false;
            }
            self.pump(Duration::from_millis(20));
        }
        pred(self)
    }
}

/// Runs the chaos and returns its figures. The graph is stopped at the end.
pub fn run_chaos(config: &Config, opts: &ChaosOptions) -> anyhow::Result<ChaosReport> {
    let stages: Vec<StageId> = config
        .supervisor
        .stages
        .iter()
        .filter_map(|s| StageId::from_name(s))
        // The supervisor skips a disabled page; there is nothing to wait for or to kill.
        .filter(|s| *s != StageId::Operator || config.operator.enabled)
        .collect();
    if stages.is_empty() {
        return Err(anyhow!("the config names no stages"));
    }
    let (tx, rx) = channel();
    let stop = Arc::new(AtomicBool::new(false));
    let run_opts = RunOptions {
        config_path: opts.config_path.clone(),
        duration: None,
        stop: Some(stop.clone()),
        events: Some(tx),
    };
    let cfg = config.clone();
    let supervisor = std::thread::Builder::new()
        .name("supervisor".into())
        .spawn(move || run(&cfg, &run_opts))
        .context("starting the supervisor thread")?;
    let node = create_named_node("pepper-chaos")?;
    let arm = if stages.contains(&StageId::Hwio) {
        Some(MessageSubscriber::<ArmState>::new(
            &node,
            &pepper_shared_types::arm_state(&config.ipc.namespace),
        )?)
    } else {
        None
    };
    let mut watch = Watch {
        events: rx,
        pids: HashMap::new(),
        healthy: HashMap::new(),
        log: Vec::new(),
        arm,
        latest_arm: None,
        arm_history: Vec::new(),
        ended: false,
    };
    let mut report = ChaosReport {
        seed: opts.seed,
        stages: config.supervisor.stages.clone(),
        ..Default::default()
    };
    let outcome = drive(config, opts, &stages, &mut watch, &mut report);
    stop.store(true, Ordering::Relaxed);
    // Drain so the supervisor never blocks on a full channel while it shuts down.
    while !watch.ended {
        watch.pump(Duration::from_millis(50));
    }
    let summary: Result<RunSummary, SupervisorError> = supervisor
        .join()
        .map_err(|_| anyhow!("the supervisor thread panicked"))?;
    outcome?;
    let summary = summary?;
    report.restarts = summary.restarts.iter().map(|(_, n)| n).sum();
    report.safe_stops = summary.safe_stops;
    Ok(report)
}

fn drive(
    config: &Config,
    opts: &ChaosOptions,
    stages: &[StageId],
    watch: &mut Watch,
    report: &mut ChaosReport,
) -> anyhow::Result<()> {
    let mut rng = Rng(opts.seed);
    let has_hwio = stages.contains(&StageId::Hwio);
    let has_sim = stages.contains(&StageId::Sim);
    log::info!(
        "chaos: seed {}, {} blows on {:?}",
        opts.seed,
        opts.kills,
        config.supervisor.stages
    );
    if !watch.until(opts.recover_timeout, |w| w.all_healthy(stages)) {
        return Err(anyhow!("the graph never became healthy"));
    }
    let mut log_snapshot = LogSnapshot::default();
    let sigstop_round = opts.kills / 2;
    let sim_round = if has_sim { Some(opts.kills / 3) } else { None };
    let mut picks_happen = true;
    let hangable: Vec<StageId> = stages.iter().copied().filter(|s| *s != StageId::Sim).collect();
    for round in 0..opts.kills {
        let gap = rng.between(opts.min_gap, opts.max_gap);
        watch.pump(gap);
        // Half the kills wait for a pick in progress (when there is an arm to pick with; a graph
        // that never picked in 20 s is not waited for again).
        let want_pick = has_hwio && rng.below(2) == 0;
        if want_pick && picks_happen && !watch.until(Duration::from_secs(20), |w| w.picking()) {
            log::info!("chaos: no pick started within 20 s; not waiting for picks any more");
            picks_happen = false;
        }
        let (stage, blow) = if Some(round) == sim_round {
            (StageId::Sim, Blow::Kill)
        } else if round == sigstop_round && !hangable.is_empty() {
            (hangable[rng.below(hangable.len() as u64) as usize], Blow::Stop)
        } else {
            (stages[rng.below(stages.len() as u64) as usize], Blow::Kill)
        };
        let Some(&pid) = watch.pids.get(&stage) else {
            return Err(anyhow!("no pid known for {}", stage.name()));
        };
        let mid_pick = watch.picking();
        let log_index = watch.log.len();
        let kill_at = Instant::now();
        let kill_ns = monotonic_ns();
        let sig = match blow {
            Blow::Kill => Signal::SIGKILL,
            Blow::Stop => Signal::SIGSTOP,
        };
        kill(Pid::from_raw(pid as i32), sig).with_context(|| format!("{sig:?} to {}", stage.name()))?;
        log::info!(
            "chaos round {}: {sig:?} to {} (pid {pid}){}",
            round + 1,
            stage.name(),
            if mid_pick { " during a pick" } else { "" }
        );
        let back = watch.until(opts.recover_timeout, |w| {
            w.healthy.get(&stage).copied().unwrap_or(false) && w.pids.get(&stage) != Some(&pid)
        });
        let restart = if back {
            watch.log[log_index..].iter().find_map(|e| match e {
                RunEvent::Healthy { stage: s, pid: p, at } if *s == stage && *p != pid => {
                    Some(at.duration_since(kill_at))
                }
                _ => None,
            })
        } else {
            None
        };
        // Resume comes once everything is healthy again; wait for it so the next blow lands
        // on a running harvest.
        let stop_issued = |w: &Watch| {
            w.log[log_index..]
                .iter()
                .any(|e| matches!(e, RunEvent::Safety(SafetyEvent::StopIssued { .. })))
        };
        watch.pump(Duration::from_millis(50));
        let issued = stop_issued(watch);
        if issued {
            watch.until(opts.recover_timeout, |w| {
                w.log[log_index..]
                    .iter()
                    .any(|e| matches!(e, RunEvent::Safety(SafetyEvent::Resumed { .. })))
            });
        }
        watch.until(opts.recover_timeout, |w| w.all_healthy(stages));
        let arm_stop = if issued {
            arm_stop_time(watch, log_index, kill_at, kill_ns)
        } else {
            None
        };
        report.rounds.push(Round {
            stage,
            blow,
            mid_pick,
            restart,
            arm_stop,
            stop_issued: issued,
        });
        if watch.ended {
            return Err(anyhow!("the supervisor ended during the chaos"));
        }
        log_snapshot.update(config);
    }
    if let Some(t) = opts
        .finish_timeout
        .filter(|_| stages.contains(&StageId::Planning))
    {
        log::info!(
            "chaos: blows done; waiting up to {} s for the field to be finished",
            t.as_secs()
        );
        let deadline = Instant::now() + t;
        let mut done = false;
        while !done && Instant::now() < deadline && !watch.ended {
            watch.pump(Duration::from_millis(500));
            done = field_complete(config);
        }
        report.harvest_completed = Some(done);
    }
    watch.pump(Duration::from_millis(200));
    log_snapshot.update(config);
    log_snapshot.finish(config, report);
    Ok(())
}

/// The harvest log's latest run was ended by planning as complete.
pub(crate) fn field_complete(config: &Config) -> bool {
    pepper_planning::harvest_log::HarvestLog::open_read_only(&config.planning.harvest_log_path)
        .and_then(|l| l.latest_run())
        .map(|r| r.end_reason.as_deref() == Some("complete"))
        .unwrap_or(false)
}

/// Kill to arm stopped for the round whose events start at `log_index`.
fn arm_stop_time(
    watch: &Watch,
    log_index: usize,
    kill_at: Instant,
    kill_ns: u64,
) -> Option<(Duration, StopPath)> {
    let (path, issued_at) = watch.log[log_index..].iter().find_map(|e| match e {
        RunEvent::Safety(SafetyEvent::StopIssued { path, at, .. }) => Some((*path, *at)),
        _ => None,
    })?;
    match path {
        StopPath::Direct => watch.log[log_index..].iter().find_map(|e| match e {
            RunEvent::Safety(SafetyEvent::DirectStopDone { report, .. }) => report
                .arm_stop
                .as_ref()
                .ok()
                .map(|d| (issued_at.duration_since(kill_at) + *d, StopPath::Direct)),
            _ => None,
        }),
        StopPath::Hwio => watch
            .arm_history
            .iter()
            .find(|(t, phase)| *t >= kill_ns && *phase == PickPhase::SafeStop as u32)
            .map(|(t, _)| (Duration::from_nanos(t - kill_ns), StopPath::Hwio)),
        StopPath::NoArm => Some((issued_at.duration_since(kill_at), StopPath::NoArm)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_chaos() {
        let mut a = Rng(42);
        let mut b = Rng(42);
        let xs: Vec<u64> = (0..8).map(|_| a.below(6)).collect();
        let ys: Vec<u64> = (0..8).map(|_| b.below(6)).collect();
        assert_eq!(xs, ys);
        assert!(xs.iter().all(|x| *x < 6));
        let mut c = Rng(43);
        assert_ne!(xs, (0..8).map(|_| c.below(6)).collect::<Vec<_>>());
        let d = Rng(1).between(Duration::from_millis(100), Duration::from_millis(200));
        assert!(d >= Duration::from_millis(100) && d <= Duration::from_millis(200));
    }
}
