//! `pepper run`: the supervision loop.

use crate::child::{describe_exit, stage_binary, StageChild};
use crate::systemd::SystemdNotifier;
use pepper_config::Config;
use pepper_shared_types::ipc::{cleanup_dead_nodes, create_named_node, MessagePublisher, MessageSubscriber};
use pepper_shared_types::time::monotonic_ns;
use pepper_shared_types::{
    Heartbeat, StageId, StageState, StageStatus, SupervisorStatus, FORMAT_VERSION, MAX_SUPERVISED_STAGES,
};
use std::collections::VecDeque;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// How long the loop sleeps between checks: bounds how fast a death is noticed.
const POLL: Duration = Duration::from_millis(10);
/// How often the supervisor publishes its status.
const STATUS_PERIOD: Duration = Duration::from_millis(500);

#[derive(Debug, thiserror::Error)]
pub enum SupervisorError {
    #[error("{0}")]
    Setup(String),
    #[error("stage {stage} restarted {restarts} times within {window_s} s: giving up ({last_exit})")]
    RestartLimit {
        stage: String,
        restarts: u32,
        window_s: u64,
        last_exit: String,
    },
    #[error(transparent)]
    Ipc(#[from] pepper_shared_types::ipc::IpcError),
}

/// Options of one run.
#[derive(Debug, Clone)]
pub struct RunOptions {
    pub config_path: PathBuf,
    /// Stop by itself after this long (demos and tests); `None` runs until SIGTERM/SIGINT.
    pub duration: Option<Duration>,
}

/// What happened during a run.
#[derive(Debug, Default, Clone)]
pub struct RunSummary {
    pub restarts: Vec<(String, u32)>,
    pub stale_nodes_removed: u64,
}

/// Restart backoff: doubles from `initial` up to `max` with every consecutive failure.
#[derive(Debug, Clone, PartialEq)]
pub struct Backoff {
    initial: Duration,
    max: Duration,
    next: Duration,
}

impl Backoff {
    pub fn new(initial: Duration, max: Duration) -> Self {
        Self {
            initial,
            max,
            next: initial,
        }
    }
    /// The delay before the next restart; doubles the one after.
    pub fn next_delay(&mut self) -> Duration {
        let d = self.next;
        self.next = (self.next * 2).min(self.max);
        d
    }
    /// A stage that ran healthy for a while starts from the initial delay again.
    pub fn reset(&mut self) {
        self.next = self.initial;
    }
}

/// Counts restarts within a sliding window.
#[derive(Debug, Clone)]
pub struct RestartWindow {
    window: Duration,
    max: u32,
    times: VecDeque<Instant>,
}

impl RestartWindow {
    pub fn new(max: u32, window: Duration) -> Self {
        Self {
            window,
            max,
            times: VecDeque::new(),
        }
    }
    /// Records a restart at `now`; false when that exceeds the limit.
    pub fn allow(&mut self, now: Instant) -> bool {
        while self
            .times
            .front()
            .is_some_and(|t| now.duration_since(*t) > self.window)
        {
            self.times.pop_front();
        }
        self.times.push_back(now);
        self.times.len() as u32 <= self.max
    }
    pub fn count(&self) -> u32 {
        self.times.len() as u32
    }
}

struct Slot {
    name: String,
    stage: StageId,
    binary: PathBuf,
    args: Vec<String>,
    child: Option<StageChild>,
    heartbeats: MessageSubscriber<Heartbeat>,
    last_beat: Option<Instant>,
    healthy: bool,
    restarts: u32,
    window: RestartWindow,
    backoff: Backoff,
    next_start: Option<Instant>,
    last_exit: String,
}

/// Runs the process graph until told to stop.
pub fn run(config: &Config, opts: &RunOptions) -> Result<RunSummary, SupervisorError> {
    let ns = config.ipc.namespace.clone();
    let sup = &config.supervisor;
    let mut summary = RunSummary {
        stale_nodes_removed: cleanup_dead_nodes()?,
        ..Default::default()
    };
    if summary.stale_nodes_removed > 0 {
        log::info!(
            "removed {} stale iceoryx2 node(s) left by killed processes",
            summary.stale_nodes_removed
        );
    }
    let node = create_named_node("supervisor")?;
    let config_arg = opts.config_path.display().to_string();
    let mut slots = Vec::new();
    for name in &sup.stages {
        let stage = StageId::from_name(name)
            .ok_or_else(|| SupervisorError::Setup(format!("unknown stage {name}")))?;
        let binary = stage_binary(name).map_err(SupervisorError::Setup)?;
        slots.push(Slot {
            name: name.clone(),
            stage,
            binary,
            args: vec!["--config".into(), config_arg.clone()],
            child: None,
            heartbeats: MessageSubscriber::new(&node, &pepper_shared_types::heartbeat(&ns, stage))?,
            last_beat: None,
            healthy: false,
            restarts: 0,
            window: RestartWindow::new(sup.max_restarts, Duration::from_secs(sup.restart_window_s)),
            backoff: Backoff::new(
                Duration::from_millis(sup.restart_backoff_initial_ms),
                Duration::from_millis(sup.restart_backoff_max_ms),
            ),
            next_start: Some(Instant::now()),
            last_exit: String::new(),
        });
    }
    let deadline = Duration::from_millis(sup.heartbeat_deadline_ms);
    let startup = Duration::from_millis(sup.startup_timeout_ms);
    let grace = Duration::from_millis(sup.stop_grace_ms);
    if slots.len() > MAX_SUPERVISED_STAGES {
        return Err(SupervisorError::Setup(format!(
            "at most {MAX_SUPERVISED_STAGES} stages can be supervised"
        )));
    }
    let status_pub =
        MessagePublisher::<SupervisorStatus>::new(&node, &pepper_shared_types::supervisor_status(&ns))?;
    let mut systemd = SystemdNotifier::from_env();
    let began = Instant::now();
    let mut last_status = began - STATUS_PERIOD;
    let mut all_healthy_logged = false;
    let outcome = loop {
        if node.wait(POLL).is_err() {
            log::info!("termination requested: stopping all stages");
            break Ok(());
        }
        if opts.duration.is_some_and(|d| began.elapsed() >= d) {
            log::info!("run duration reached: stopping all stages");
            break Ok(());
        }
        let now = Instant::now();
        let mut failure = None;
        for slot in &mut slots {
            if let Err(e) = supervise_slot(slot, now, deadline, startup) {
                failure = Some(e);
                break;
            }
        }
        if let Some(e) = failure {
            break Err(e);
        }
        let healthy = slots.iter().all(|s| s.healthy);
        if healthy && !all_healthy_logged {
            log::info!(
                "all {} stages healthy after {:.2} s",
                slots.len(),
                began.elapsed().as_secs_f64()
            );
            systemd.ready();
        }
        all_healthy_logged = healthy;
        // The loop running is the supervisor being healthy: stage failures are its job.
        systemd.watchdog(now);
        systemd.status(&summary_line(&slots));
        if now.duration_since(last_status) >= STATUS_PERIOD {
            last_status = now;
            let status = status_message(&slots, began, healthy);
            if let Err(e) = status_pub.publish(&status) {
                log::warn!("status not published: {e}");
            }
        }
    };
    systemd.stopping();
    for slot in slots.iter_mut().rev() {
        if let Some(mut child) = slot.child.take() {
            if let Some(status) = child.stop(grace) {
                log::info!("{} {}", slot.name, describe_exit(status));
            }
        }
        summary.restarts.push((slot.name.clone(), slot.restarts));
    }
    let _ = cleanup_dead_nodes();
    outcome.map(|()| summary)
}

fn slot_state(slot: &Slot) -> StageState {
    match (&slot.child, slot.healthy) {
        (Some(_), true) => StageState::Healthy,
        (Some(_), false) => StageState::Starting,
        (None, _) if slot.next_start.is_some() => StageState::Restarting,
        (None, _) => StageState::Stopped,
    }
}

/// One line for systemd's STATUS=: "6/6 healthy" or which stages are not.
fn summary_line(slots: &[Slot]) -> String {
    let healthy = slots.iter().filter(|s| s.healthy).count();
    let mut line = format!("{healthy}/{} stages healthy", slots.len());
    let others: Vec<String> = slots
        .iter()
        .filter(|s| !s.healthy)
        .map(|s| format!("{} {}", s.name, slot_state(s).name()))
        .collect();
    if !others.is_empty() {
        line.push_str(": ");
        line.push_str(&others.join(", "));
    }
    line
}

fn status_message(slots: &[Slot], began: Instant, all_healthy: bool) -> SupervisorStatus {
    let mut msg = SupervisorStatus {
        format_version: FORMAT_VERSION,
        count: slots.len() as u32,
        supervisor_pid: std::process::id(),
        all_healthy: all_healthy as u32,
        time_ns: monotonic_ns(),
        uptime_ns: began.elapsed().as_nanos() as u64,
        stages: [pepper_shared_types::bytemuck_zeroed(); MAX_SUPERVISED_STAGES],
    };
    for (row, slot) in msg.stages.iter_mut().zip(slots) {
        *row = StageStatus {
            stage: slot.stage as u32,
            state: slot_state(slot) as u32,
            pid: slot.child.as_ref().map(|c| c.pid()).unwrap_or(0),
            restarts: slot.restarts,
            last_exit: [0; pepper_shared_types::EXIT_REASON_LEN],
        };
        row.set_last_exit(&slot.last_exit);
    }
    msg
}

fn supervise_slot(
    slot: &mut Slot,
    now: Instant,
    deadline: Duration,
    startup: Duration,
) -> Result<(), SupervisorError> {
    // Heartbeats count only from the process we started (a stale one from before a restart
    // must not make a hung stage look alive).
    let pid = slot.child.as_ref().map(|c| c.pid());
    while let Ok(Some(hb)) = slot.heartbeats.receive() {
        if hb.validate().is_ok() && Some(hb.pid) == pid {
            if !slot.healthy {
                log::info!("{} healthy (pid {})", slot.name, hb.pid);
            }
            slot.last_beat = Some(now);
            slot.healthy = true;
        }
    }
    let mut failed = None;
    if let Some(child) = slot.child.as_mut() {
        if let Some(status) = child.try_wait() {
            failed = Some(describe_exit(status));
        } else if slot.healthy && slot.last_beat.is_some_and(|t| now.duration_since(t) > deadline) {
            failed = Some(format!("no heartbeat for {} ms (hung)", deadline.as_millis()));
        } else if !slot.healthy && now.duration_since(child.started) > startup {
            failed = Some(format!(
                "no heartbeat within the startup timeout of {} ms",
                startup.as_millis()
            ));
        }
    }
    if let Some(reason) = failed {
        if let Some(mut child) = slot.child.take() {
            let ran_for = child.started.elapsed();
            child.kill();
            log::warn!("{} (pid {}) failed: {reason}", slot.name, child.pid());
            if ran_for > Duration::from_secs(30) {
                slot.backoff.reset();
            }
        }
        // The dead process's iceoryx2 node still holds its ports: free them so the restarted
        // stage and its peers reattach cleanly.
        match cleanup_dead_nodes() {
            Ok(n) if n > 0 => log::info!("removed {n} stale iceoryx2 node(s) after {} died", slot.name),
            Ok(_) => {}
            Err(e) => log::warn!("dead-node cleanup failed: {e}"),
        }
        slot.healthy = false;
        slot.last_beat = None;
        slot.last_exit = reason.clone();
        if !slot.window.allow(now) {
            return Err(SupervisorError::RestartLimit {
                stage: slot.name.clone(),
                restarts: slot.window.count(),
                window_s: slot.window.window.as_secs(),
                last_exit: reason,
            });
        }
        let delay = slot.backoff.next_delay();
        log::info!("restarting {} in {} ms", slot.name, delay.as_millis());
        slot.next_start = Some(now + delay);
    }
    if slot.child.is_none() && slot.next_start.is_some_and(|t| now >= t) {
        slot.next_start = None;
        let restarts = if slot.last_exit.is_empty() {
            0
        } else {
            slot.restarts + 1
        };
        match StageChild::spawn(&slot.name, &slot.binary, &slot.args, restarts) {
            Ok(child) => {
                log::info!("started {} (pid {})", slot.name, child.pid());
                slot.restarts = restarts;
                slot.child = Some(child);
            }
            Err(e) => {
                log::error!("cannot start {}: {e}", slot.name);
                slot.last_exit = format!("spawn failed: {e}");
                slot.next_start = Some(now + slot.backoff.next_delay());
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn backoff_doubles_to_cap_and_resets() {
        let mut b = Backoff::new(Duration::from_millis(100), Duration::from_millis(500));
        let d: Vec<u128> = (0..5).map(|_| b.next_delay().as_millis()).collect();
        assert_eq!(d, vec![100, 200, 400, 500, 500]);
        b.reset();
        assert_eq!(b.next_delay().as_millis(), 100);
    }

    #[test]
    fn restart_window_limits_and_forgets() {
        let mut w = RestartWindow::new(2, Duration::from_secs(10));
        let t0 = Instant::now();
        assert!(w.allow(t0));
        assert!(w.allow(t0 + Duration::from_secs(1)));
        assert!(
            !w.allow(t0 + Duration::from_secs(2)),
            "third restart within 10 s exceeds 2"
        );
        assert!(
            w.allow(t0 + Duration::from_secs(30)),
            "old restarts leave the window"
        );
    }
}
