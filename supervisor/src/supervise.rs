//! `pepper run`: the supervision loop.

use crate::child::{describe_exit, stage_binary, StageChild};
use crate::operator::OperatorDesk;
use crate::safety::{is_auxiliary, needs_safe_stop, FailureKind, SafeState, SafetyEvent};
use crate::systemd::SystemdNotifier;
use iceoryx2::prelude::{CallbackProgression, SignalHandlingMode, WaitSetBuilder};
use iceoryx2::waitset::WaitSetRunResult;
use pepper_config::Config;
use pepper_shared_types::ipc::{
    cleanup_dead_nodes, create_named_node, HeartbeatListener, MessagePublisher, MessageSubscriber, Svc,
};
use pepper_shared_types::time::monotonic_ns;
use pepper_shared_types::{
    Heartbeat, StageId, StageState, StageStatus, SupervisorStatus, FORMAT_VERSION, MAX_SUPERVISED_STAGES,
};
use std::collections::VecDeque;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::Sender;
use std::sync::Arc;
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
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    pub config_path: PathBuf,
    /// Stop by itself after this long (demos and tests); `None` runs until SIGTERM/SIGINT.
    pub duration: Option<Duration>,
    /// Set from another thread to stop the run (the chaos driver).
    pub stop: Option<Arc<AtomicBool>>,
    /// Receives what happens, stamped with the supervisor's clock (the chaos driver).
    pub events: Option<Sender<RunEvent>>,
}

/// What the supervisor saw and did, for drivers that measure it.
#[derive(Debug, Clone)]
pub enum RunEvent {
    Started {
        stage: StageId,
        pid: u32,
        at: Instant,
    },
    Healthy {
        stage: StageId,
        pid: u32,
        at: Instant,
    },
    Failed {
        stage: StageId,
        pid: u32,
        kind: FailureKind,
        reason: String,
        at: Instant,
    },
    Safety(SafetyEvent),
}

/// What happened during a run.
#[derive(Debug, Default, Clone)]
pub struct RunSummary {
    pub restarts: Vec<(String, u32)>,
    pub stale_nodes_removed: u64,
    pub safe_stops: u32,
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
    /// Silence past this is a hang: `heartbeat_deadline_ms`, or the tighter
    /// `motion_heartbeat_deadline_ms` of a stage that commands the arm.
    deadline: Duration,
    /// Past the deadline, a stage the kernel shows waiting for a CPU or the disk gets this much longer
    /// (`motion_starved_grace_ms` for a motion stage, none for the others).
    starved_grace: Duration,
    /// The main thread's scheduler counters at the last beat (motion stages only).
    sched_at_beat: Option<crate::sched::SchedSample>,
    /// Silent past the deadline but starved: judged again on every pass.
    starved_since: Option<Instant>,
    last_beat: Option<Instant>,
    healthy: bool,
    restarts: u32,
    window: RestartWindow,
    backoff: Backoff,
    next_start: Option<Instant>,
    last_exit: String,
    /// Outside the pipeline (the operator page): restarted, never critical.
    auxiliary: bool,
}

/// A stage failure found in one pass of the loop (the process is already killed and reaped).
struct Failure {
    index: usize,
    stage: StageId,
    kind: FailureKind,
    reason: String,
}

fn emit(opts: &RunOptions, event: RunEvent) {
    if let Some(tx) = &opts.events {
        let _ = tx.send(event);
    }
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
    let startup = Duration::from_millis(sup.startup_timeout_ms);
    let grace = Duration::from_millis(sup.stop_grace_ms);
    if sup.stages.len() > MAX_SUPERVISED_STAGES {
        return Err(SupervisorError::Setup(format!(
            "at most {MAX_SUPERVISED_STAGES} stages can be supervised"
        )));
    }
    // The heartbeat event services are created here, before any stage runs, so that they carry
    // the liveness deadline and the notifier-dead event.
    let mut listeners = Vec::new();
    let mut slots = Vec::new();
    for name in &sup.stages {
        let stage = StageId::from_name(name)
            .ok_or_else(|| SupervisorError::Setup(format!("unknown stage {name}")))?;
        if stage == StageId::Operator && !config.operator.enabled {
            log::info!("operator page off (operator.enabled = false)");
            continue;
        }
        let binary = stage_binary(name).map_err(SupervisorError::Setup)?;
        let deadline = Duration::from_millis(sup.heartbeat_deadline_ms_of(name));
        listeners.push(HeartbeatListener::new(&node, &ns, stage, deadline)?);
        slots.push(Slot {
            name: name.clone(),
            stage,
            binary,
            args: vec!["--config".into(), config_arg.clone()],
            child: None,
            heartbeats: MessageSubscriber::new(&node, &pepper_shared_types::heartbeat(&ns, stage))?,
            deadline,
            starved_grace: if sup.is_motion_stage(name) {
                Duration::from_millis(sup.motion_starved_grace_ms)
            } else {
                Duration::ZERO
            },
            sched_at_beat: None,
            starved_since: None,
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
            auxiliary: is_auxiliary(stage),
        });
    }
    let waitset = WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
        .create::<Svc>()
        .map_err(|e| SupervisorError::Setup(format!("iceoryx2 waitset: {e:?}")))?;
    let mut guards = Vec::new();
    for (l, slot) in listeners.iter().zip(&slots) {
        // The WaitSet wakes us when a stage's heartbeat event has been silent for its deadline.
        guards.push(
            waitset
                .attach_deadline(l.listener(), slot.deadline)
                .map_err(|e| SupervisorError::Setup(format!("iceoryx2 waitset deadline: {e:?}")))?,
        );
    }
    let mut safety = SafeState::new(&node, config)?;
    // The page's buttons: answered here, a few per pass, never waited on.
    let mut desk = OperatorDesk::new(&node, &ns)?;
    let status_pub =
        MessagePublisher::<SupervisorStatus>::new(&node, &pepper_shared_types::supervisor_status(&ns))?;
    let mut systemd = SystemdNotifier::from_env();
    let began = Instant::now();
    let mut last_status = began - STATUS_PERIOD;
    let mut all_healthy_logged = false;
    let outcome = loop {
        if node.wait(Duration::ZERO).is_err() {
            log::info!("termination requested: stopping all stages");
            break Ok(());
        }
        if opts.stop.as_ref().is_some_and(|s| s.load(Ordering::Relaxed)) {
            log::info!("stop requested: stopping all stages");
            break Ok(());
        }
        if opts.duration.is_some_and(|d| began.elapsed() >= d) {
            log::info!("run duration reached: stopping all stages");
            break Ok(());
        }
        let mut missed = vec![false; slots.len()];
        let waited = waitset.wait_and_process_once_with_timeout(
            |id| {
                for (i, g) in guards.iter().enumerate() {
                    if id.has_missed_deadline(g) {
                        missed[i] = true;
                    }
                }
                CallbackProgression::Continue
            },
            POLL,
        );
        match waited {
            Ok(WaitSetRunResult::TerminationRequest) => {
                log::info!("termination requested: stopping all stages");
                break Ok(());
            }
            Ok(_) => {}
            Err(e) => {
                log::warn!("waitset: {e:?}");
                std::thread::sleep(POLL);
            }
        }
        let now = Instant::now();
        safety.poll_arm_state();
        for (l, slot) in listeners.iter().zip(&slots) {
            match l.drain() {
                Ok((_, dead)) if dead > 0 => {
                    log::info!("iceoryx2 reports the heartbeat notifier of {} dead", slot.name)
                }
                Ok(_) => {}
                Err(e) => log::warn!("heartbeat events of {}: {e}", slot.name),
            }
        }
        let mut failures = Vec::new();
        for (i, slot) in slots.iter_mut().enumerate() {
            let was_healthy = slot.healthy;
            if let Some(f) = check_slot(slot, i, now, missed[i], startup, opts) {
                failures.push(f);
            } else if slot.healthy && !was_healthy {
                safety.stage_healthy(slot.stage);
            }
        }
        // The stop goes out before any cleanup or restart bookkeeping.
        if !failures.is_empty() {
            let picking = safety.pick_in_progress();
            let busy = safety.arm_busy();
            let reasons: Vec<String> = failures
                .iter()
                .filter(|f| needs_safe_stop(f.stage, f.kind, busy))
                .map(|f| {
                    let mid = match (picking, busy) {
                        (true, _) => " during a pick",
                        (false, true) => " while the arm was busy",
                        _ => "",
                    };
                    format!("{} {}{mid}", f.stage.name(), f.reason)
                })
                .collect();
            if !reasons.is_empty() {
                let hwio_running = slots
                    .iter()
                    .any(|s| s.stage == StageId::Hwio && s.child.is_some());
                let ev = safety.stop(&reasons.join("; "), hwio_running, now);
                summary.safe_stops += 1;
                emit(opts, RunEvent::Safety(ev));
            }
        }
        let mut escalation = None;
        for f in failures {
            if let Err(e) = after_failure(&mut slots[f.index], now) {
                escalation = Some(e);
                break;
            }
        }
        if let Some(e) = escalation {
            let hwio_running = slots
                .iter()
                .any(|s| s.stage == StageId::Hwio && s.child.is_some());
            let ev = safety.stop(&format!("escalation: {e}"), hwio_running, now);
            emit(opts, RunEvent::Safety(ev));
            summary.safe_stops += 1;
            break Err(e);
        }
        let hold_hwio = safety.holds_controller();
        for slot in &mut slots {
            if slot.stage == StageId::Hwio && hold_hwio {
                // The supervisor's own stop connection is open: one controller client at a time.
                continue;
            }
            start_if_due(slot, now, opts);
        }
        // The operator page's health is its own: its absence never holds the harvest.
        let healthy = slots.iter().filter(|s| !s.auxiliary).all(|s| s.healthy);
        desk.on_arm_state(&mut safety);
        desk.poll(&mut safety, healthy);
        // While the operator holds the arm stopped, the supervisor's own resume waits.
        for ev in safety.poll(healthy && !desk.holds(), now) {
            emit(opts, RunEvent::Safety(ev));
        }
        if healthy && !all_healthy_logged {
            log::info!(
                "all {} stages healthy after {:.2} s",
                slots.iter().filter(|s| !s.auxiliary).count(),
                began.elapsed().as_secs_f64()
            );
            systemd.ready();
        }
        all_healthy_logged = healthy;
        // The loop running is the supervisor being healthy: stage failures are its job.
        systemd.watchdog(now);
        systemd.status(&summary_line(&slots, safety.is_stopped()));
        if now.duration_since(last_status) >= STATUS_PERIOD {
            last_status = now;
            let mut status = status_message(&slots, began, healthy);
            status.operator_mode = desk.mode() as u32;
            if let Err(e) = status_pub.publish(&status) {
                log::warn!("status not published: {e}");
            }
        }
    };
    systemd.stopping();
    if slots.iter().any(|s| s.stage == StageId::Hwio) {
        // The arm is stopped before its driver is: hwio gets the SafetyCommand, then SIGTERM.
        let hwio_running = slots
            .iter()
            .any(|s| s.stage == StageId::Hwio && s.child.is_some());
        if !safety.is_stopped() {
            let ev = safety.stop("supervisor shutting down", hwio_running, Instant::now());
            emit(opts, RunEvent::Safety(ev));
        }
        if let Some(report) = safety.finish(Duration::from_millis(config.arm.call_timeout_ms * 4)) {
            emit(
                opts,
                RunEvent::Safety(SafetyEvent::DirectStopDone {
                    report,
                    at: Instant::now(),
                }),
            );
        }
    }
    drop(guards);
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
fn summary_line(slots: &[Slot], safe_stopped: bool) -> String {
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
    if safe_stopped {
        line.push_str("; arm in safe stop");
    }
    line
}

fn status_message(slots: &[Slot], began: Instant, all_healthy: bool) -> SupervisorStatus {
    let mut msg = SupervisorStatus {
        format_version: FORMAT_VERSION,
        count: slots.len() as u32,
        supervisor_pid: std::process::id(),
        all_healthy: all_healthy as u32,
        operator_mode: 0,
        _pad: 0,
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

/// Reads the stage's heartbeats and decides whether it failed: exited, stopped beating past the
/// deadline (`missed_deadline`, from the WaitSet), or never beat within the startup timeout.
/// A failed stage is killed (its whole process group) and reaped here.
fn check_slot(
    slot: &mut Slot,
    index: usize,
    now: Instant,
    missed_deadline: bool,
    startup: Duration,
    opts: &RunOptions,
) -> Option<Failure> {
    // Heartbeats count only from the process we started (a stale one from before a restart
    // must not make a hung stage look alive).
    let pid = slot.child.as_ref().map(|c| c.pid());
    let mut beat_now = false;
    while let Ok(Some(hb)) = slot.heartbeats.receive() {
        if hb.validate().is_ok() && Some(hb.pid) == pid {
            if !slot.healthy {
                log::info!("{} healthy (pid {})", slot.name, hb.pid);
                emit(
                    opts,
                    RunEvent::Healthy {
                        stage: slot.stage,
                        pid: hb.pid,
                        at: now,
                    },
                );
            }
            slot.last_beat = Some(now);
            slot.healthy = true;
            beat_now = true;
        }
    }
    if beat_now {
        if let Some(since) = slot.starved_since.take() {
            log::info!(
                "{} beat again after about {} ms starved: not hung",
                slot.name,
                slot.deadline.as_millis() + now.duration_since(since).as_millis()
            );
        }
        if !slot.starved_grace.is_zero() {
            slot.sched_at_beat = pid.and_then(crate::sched::sample);
        }
    }
    let deadline = slot.deadline;
    let confirmed_silent = (missed_deadline || slot.starved_since.is_some())
        && !beat_now
        && !beat_within(slot, now, deadline)
        && !starved_grace(slot, now, pid);
    let child = slot.child.as_mut()?;
    let (kind, reason) = if let Some(status) = child.try_wait() {
        (FailureKind::Died, describe_exit(status))
    } else if slot.healthy && confirmed_silent {
        (
            FailureKind::Hung,
            format!("no heartbeat for {} ms (hung)", deadline.as_millis()),
        )
    } else if !slot.healthy && now.duration_since(child.started) > startup {
        (
            FailureKind::StartupTimeout,
            format!(
                "no heartbeat within the startup timeout of {} ms",
                startup.as_millis()
            ),
        )
    } else {
        return None;
    };
    let mut child = slot.child.take()?;
    let ran_for = child.started.elapsed();
    let pid = child.pid();
    // How long the silence really was, and what the kernel says the stage did meanwhile (read
    // before the kill): for the false-alarm figures in docs/results.md.
    let silence = match (kind, slot.last_beat) {
        (FailureKind::Hung, Some(t)) => {
            let sched = match (slot.sched_at_beat, crate::sched::sample(pid)) {
                (Some(a), Some(b)) => format!(
                    ", {}, state {}",
                    crate::sched::describe(a, b),
                    crate::sched::state(pid).unwrap_or('?')
                ),
                _ => String::new(),
            };
            format!(
                "; last beat seen {} ms ago{sched}",
                now.duration_since(t).as_millis()
            )
        }
        _ => String::new(),
    };
    child.kill();
    log::warn!("{} (pid {pid}) failed: {reason}{silence}", slot.name);
    if ran_for > Duration::from_secs(30) {
        slot.backoff.reset();
    }
    slot.healthy = false;
    slot.last_beat = None;
    slot.sched_at_beat = None;
    slot.starved_since = None;
    slot.last_exit = reason.clone();
    emit(
        opts,
        RunEvent::Failed {
            stage: slot.stage,
            pid,
            kind,
            reason: reason.clone(),
            at: now,
        },
    );
    Some(Failure {
        index,
        stage: slot.stage,
        kind,
        reason,
    })
}

/// Whether a stage silent past its deadline is still within its grace because the kernel shows
/// it waiting for a CPU or the disk since its last beat (crate::sched). Stopped, asleep and spinning stages
/// get none, and nobody gets more than `starved_grace` past the deadline.
fn starved_grace(slot: &mut Slot, now: Instant, pid: Option<u32>) -> bool {
    let (Some(at_beat), Some(last), Some(pid)) = (slot.sched_at_beat, slot.last_beat, pid) else {
        return false;
    };
    let silence = now.duration_since(last);
    if slot.starved_grace.is_zero() || silence >= slot.deadline + slot.starved_grace {
        return false;
    }
    // The state first: a stage seen asleep has had any run-queue wait before it counted by then
    // (the kernel counts a wait when it ends), so a wait that ended between the two reads is
    // never missed.
    let Some(state) = crate::sched::state(pid) else {
        return false;
    };
    let Some(sample) = crate::sched::sample(pid) else {
        return false;
    };
    if !crate::sched::starved(at_beat, sample, state, silence) {
        return false;
    }
    if slot.starved_since.is_none() {
        slot.starved_since = Some(now);
        log::warn!(
            "{}: no heartbeat for {} ms, but waiting for the machine ({}, state {state}): not hung yet",
            slot.name,
            silence.as_millis(),
            crate::sched::describe(at_beat, sample)
        );
    }
    true
}

/// Whether a heartbeat message came within `deadline`. The WaitSet's deadline wakes the loop;
/// this confirms it (a notification lost on the event path must not kill a beating stage).
fn beat_within(slot: &Slot, now: Instant, deadline: Duration) -> bool {
    let recent = slot.last_beat.is_some_and(|t| now.duration_since(t) <= deadline);
    if recent {
        log::warn!(
            "{}: heartbeat event deadline missed but a heartbeat message came {} ms ago",
            slot.name,
            slot.last_beat
                .map(|t| now.duration_since(t).as_millis())
                .unwrap_or(0)
        );
    }
    recent
}

/// Frees the dead process's iceoryx2 resources and schedules the restart (or escalates).
fn after_failure(slot: &mut Slot, now: Instant) -> Result<(), SupervisorError> {
    // The dead process's node still holds its ports: free them so the restarted stage and its
    // peers reattach cleanly (this also makes iceoryx2 emit the notifier-dead event).
    match cleanup_dead_nodes() {
        Ok(n) if n > 0 => log::info!("removed {n} stale iceoryx2 node(s) after {} died", slot.name),
        Ok(_) => {}
        Err(e) => log::warn!("dead-node cleanup failed: {e}"),
    }
    if !slot.window.allow(now) && !slot.auxiliary {
        return Err(SupervisorError::RestartLimit {
            stage: slot.name.clone(),
            restarts: slot.window.count(),
            window_s: slot.window.window.as_secs(),
            last_exit: slot.last_exit.clone(),
        });
    }
    let delay = slot.backoff.next_delay();
    log::info!("restarting {} in {} ms", slot.name, delay.as_millis());
    slot.next_start = Some(now + delay);
    Ok(())
}

fn start_if_due(slot: &mut Slot, now: Instant, opts: &RunOptions) {
    if slot.child.is_some() || slot.next_start.is_none_or(|t| now < t) {
        return;
    }
    slot.next_start = None;
    let restarts = if slot.last_exit.is_empty() {
        0
    } else {
        slot.restarts + 1
    };
    match StageChild::spawn(&slot.name, &slot.binary, &slot.args, restarts) {
        Ok(child) => {
            log::info!("started {} (pid {})", slot.name, child.pid());
            emit(
                opts,
                RunEvent::Started {
                    stage: slot.stage,
                    pid: child.pid(),
                    at: now,
                },
            );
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
