//! The safe state: when a stage that moves or commands the arm dies or hangs, when any stage dies
//! while a pick is in progress, or when a stage stops beating, the arm gets `StopMotion` and the
//! end-effector a stop (keeping its grip). hwio does that on a [`SafetyCommand`]; if hwio itself
//! is dead or hung, the supervisor opens its own connection to the controller (only then: the
//! controller may not tolerate two command clients). The run resumes (SafetyCommand `Resume`:
//! hwio returns home at reduced speed) only once every stage is healthy again.

use pepper_config::Config;
use pepper_shared_types::ipc::{IpcError, MessagePublisher, MessageSubscriber, Svc};
use pepper_shared_types::time::monotonic_ns;
use pepper_shared_types::{
    ArmState, PickPhase, SafetyCommand, SafetyCommandKind, StageId, ARM_FLAG_CONNECTED, ARM_FLAG_EFFECTOR_OK,
    ARM_FLAG_FAULTED, ARM_FLAG_PICK_IN_PROGRESS, ARM_FLAG_STREAM_FRESH, FORMAT_VERSION,
};
use std::sync::mpsc::{channel, Receiver, TryRecvError};
use std::time::{Duration, Instant};

/// How a stage failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FailureKind {
    /// The process ended (crash, SIGKILL, exit).
    Died,
    /// It stopped beating (hung, SIGSTOP) and was killed.
    Hung,
    /// It never beat after its start.
    StartupTimeout,
}

/// Stages whose loss leaves the arm without a sane commander: hwio drives it, planning tells it
/// where, sim is the (simulated) hardware itself.
pub fn is_motion_critical(stage: StageId) -> bool {
    matches!(stage, StageId::Hwio | StageId::Planning | StageId::Sim)
}

/// Whether hwio's latest arm state says a pick is under way.
pub fn pick_in_progress(arm: &ArmState) -> bool {
    use PickPhase::*;
    arm.flags & ARM_FLAG_PICK_IN_PROGRESS != 0
        || arm.pick_request_id != 0
        || PickPhase::from_u32(arm.phase).is_some_and(|p| {
            matches!(
                p,
                MoveToApproach | Opening | Advance | CutAndGrip | Retreat | MoveToUnload | Release
            )
        })
}

/// A pick, or the arm doing anything but waiting at home (returning home after a stop,
/// standing in the safe stop): a failure now also stops it.
pub fn arm_busy(arm: &ArmState) -> bool {
    pick_in_progress(arm) || PickPhase::from_u32(arm.phase) != Some(PickPhase::Idle)
}

/// hwio reports its hardware fit to move: controller connected, state stream fresh, end-effector
/// link up, no controller fault.
pub fn hardware_ready(arm: &ArmState) -> bool {
    let want = ARM_FLAG_CONNECTED | ARM_FLAG_STREAM_FRESH | ARM_FLAG_EFFECTOR_OK;
    arm.flags & want == want && arm.flags & ARM_FLAG_FAULTED == 0
}

/// An arm state older than this says nothing about the hardware now.
const ARM_STATE_FRESH: Duration = Duration::from_secs(1);

/// The rule: does this failure put the arm into the safe state? (`arm_busy`: a pick in
/// progress, or the arm anywhere but idle at home.)
pub fn needs_safe_stop(stage: StageId, kind: FailureKind, arm_busy: bool) -> bool {
    if is_auxiliary(stage) {
        return false;
    }
    is_motion_critical(stage) || kind == FailureKind::Hung || arm_busy
}

/// Stages outside the pipeline: the operator page. Their failures never stop the arm, never
/// hold a resume and never end the run; they are restarted, that is all.
pub fn is_auxiliary(stage: StageId) -> bool {
    stage == StageId::Operator
}

/// Which way a stop went out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopPath {
    /// A SafetyCommand to a live hwio.
    Hwio,
    /// The supervisor's own controller connection (hwio dead or hung).
    Direct,
    /// Published only: no hwio in this graph.
    NoArm,
}

/// What the direct stop thread reports.
#[derive(Debug, Clone)]
pub struct DirectStopReport {
    /// From the trigger to the controller's answer to StopMotion.
    pub arm_stop: Result<Duration, String>,
    /// The end-effector stop (keep the grip), best effort.
    pub effector_stop: Result<(), String>,
}

/// Attempts of the direct StopMotion before giving up (the controller may be rebooting).
const DIRECT_STOP_ATTEMPTS: u32 = 3;

/// Sends StopMotion over a fresh XML-RPC connection, then the end-effector stop; the
/// connection is closed when this returns.
pub fn direct_stop(config: &Config, trigger: Instant) -> DirectStopReport {
    let arm = &config.arm;
    let timeout = Duration::from_millis(arm.call_timeout_ms);
    let mut last_err = String::new();
    let mut arm_stop = Err(String::new());
    for attempt in 1..=DIRECT_STOP_ATTEMPTS {
        let mut rpc = pepper_hwio::rpc::RpcClient::new(&arm.controller_host, arm.rpc_port, timeout);
        match rpc.call("StopMotion", &[], true) {
            Ok(_) => {
                arm_stop = Ok(trigger.elapsed());
                break;
            }
            Err(e) => {
                last_err = format!("attempt {attempt}: {e}");
                std::thread::sleep(Duration::from_millis(50));
            }
        }
    }
    if arm_stop.is_err() {
        arm_stop = Err(last_err);
    }
    let effector_stop = pepper_hwio::effector::EffectorLink::open_from_config(&config.effector)
        .map_err(|e| e.to_string())
        .and_then(|mut link| link.stop().map(|_| ()).map_err(|e| e.to_string()));
    DirectStopReport {
        arm_stop,
        effector_stop,
    }
}

/// The supervisor's safe-state controller.
pub struct SafeState {
    config: Config,
    commands: MessagePublisher<SafetyCommand>,
    arm_states: MessageSubscriber<ArmState>,
    latest_arm: Option<(ArmState, Instant)>,
    sequence: u64,
    /// Why the arm is stopped, since when; `None` while running normally.
    active: Option<(String, Instant)>,
    /// A direct stop in flight: hwio must not be restarted until it has closed its connection.
    direct: Option<Receiver<DirectStopReport>>,
    /// Every stage healthy since then (resume waits a settle time).
    healthy_since: Option<Instant>,
    resume_settle: Duration,
    hwio_supervised: bool,
    /// The command in force (re-sent to a restarted hwio).
    last_command: Option<SafetyCommand>,
}

/// What one poll of the safe state produced.
#[derive(Debug, Clone)]
pub enum SafetyEvent {
    /// A stop was issued (`reason`), by `path`.
    StopIssued {
        reason: String,
        path: StopPath,
        at: Instant,
    },
    /// The direct stop finished.
    DirectStopDone { report: DirectStopReport, at: Instant },
    /// Resume sent.
    Resumed { stopped_for: Duration, at: Instant },
}

impl SafeState {
    pub fn new(node: &iceoryx2::prelude::Node<Svc>, config: &Config) -> Result<Self, IpcError> {
        let ns = &config.ipc.namespace;
        Ok(Self {
            config: config.clone(),
            commands: MessagePublisher::new(node, &pepper_shared_types::safety(ns))?,
            arm_states: MessageSubscriber::new(node, &pepper_shared_types::arm_state(ns))?,
            latest_arm: None,
            sequence: 0,
            active: None,
            direct: None,
            healthy_since: None,
            resume_settle: Duration::from_millis(config.supervisor.resume_settle_ms),
            hwio_supervised: config.supervisor.stages.iter().any(|s| s == "hwio"),
            last_command: None,
        })
    }

    /// Reads hwio's arm state (newest valid one wins).
    pub fn poll_arm_state(&mut self) {
        while let Ok(Some(a)) = self.arm_states.receive() {
            if a.validate().is_ok() {
                self.latest_arm = Some((a, Instant::now()));
            }
        }
    }

    /// The newest valid arm state, if hwio published one.
    pub fn latest_arm(&self) -> Option<ArmState> {
        self.latest_arm.as_ref().map(|(a, _)| *a)
    }

    /// A command the operator asked for (through the page): published like the supervisor's own,
    /// without taking part in the supervisor's stop-and-resume.
    pub fn publish_operator(&mut self, kind: SafetyCommandKind, why: &str) {
        log::warn!("operator: {kind:?} ({why})");
        self.publish(kind);
    }

    /// Whether the newest arm state says a pick is under way.
    pub fn pick_in_progress(&self) -> bool {
        self.latest_arm.as_ref().is_some_and(|(a, _)| pick_in_progress(a))
    }

    /// With hwio in the graph: a fresh arm state says its hardware is fit to move. Resume waits
    /// for this too (a restarted simulated world brings a new board the old link cannot use).
    fn hardware_ok(&self, now: Instant) -> bool {
        !self.hwio_supervised
            || self
                .latest_arm
                .as_ref()
                .is_some_and(|(a, at)| now.duration_since(*at) <= ARM_STATE_FRESH && hardware_ready(a))
    }

    /// Whether the newest arm state says the arm is not simply waiting at home.
    pub fn arm_busy(&self) -> bool {
        self.latest_arm.as_ref().is_some_and(|(a, _)| arm_busy(a))
    }

    pub fn is_stopped(&self) -> bool {
        self.active.is_some()
    }

    /// A direct stop is using the controller connection: hwio must wait.
    pub fn holds_controller(&self) -> bool {
        self.direct.is_some()
    }

    fn publish(&mut self, kind: SafetyCommandKind) {
        self.sequence += 1;
        let cmd = SafetyCommand {
            format_version: FORMAT_VERSION,
            kind: kind as u32,
            sequence: self.sequence,
            issued_time_ns: monotonic_ns(),
        };
        if let Err(e) = self.commands.publish(&cmd) {
            log::error!("safety command {kind:?} not published: {e}");
        }
        self.last_command = Some(cmd);
    }

    /// A stage became healthy. A restarted hwio gets the SafeStop in force again (same
    /// sequence): it must know it is in the safe state before the Resume comes.
    pub fn stage_healthy(&mut self, stage: StageId) {
        if stage != StageId::Hwio || self.active.is_none() {
            return;
        }
        if let Some(cmd) = &self.last_command {
            if let Err(e) = self.commands.publish(cmd) {
                log::warn!("safety command not re-sent: {e}");
            }
        }
    }

    /// Puts the arm into the safe state. `hwio_alive`: a healthy hwio process is there to act on
    /// the SafetyCommand; otherwise (and with hwio in the graph) the supervisor stops the arm itself.
    pub fn stop(&mut self, reason: &str, hwio_alive: bool, trigger: Instant) -> SafetyEvent {
        self.publish(SafetyCommandKind::SafeStop);
        let path = if !self.hwio_supervised {
            StopPath::NoArm
        } else if hwio_alive {
            StopPath::Hwio
        } else {
            StopPath::Direct
        };
        if path == StopPath::Direct && self.direct.is_none() {
            let (tx, rx) = channel();
            let config = self.config.clone();
            let spawned = std::thread::Builder::new()
                .name("direct-stop".into())
                .spawn(move || {
                    let _ = tx.send(direct_stop(&config, trigger));
                });
            match spawned {
                Ok(_) => self.direct = Some(rx),
                Err(e) => log::error!("cannot start the direct stop: {e}"),
            }
        }
        log::warn!(
            "SAFE STOP ({reason}): {}",
            match path {
                StopPath::Hwio => "SafetyCommand to hwio",
                StopPath::Direct =>
                    "hwio is down: StopMotion over the supervisor's own controller connection",
                StopPath::NoArm => "no hwio in this graph: SafetyCommand published only",
            }
        );
        if self.active.is_none() {
            self.active = Some((reason.to_string(), trigger));
        }
        self.healthy_since = None;
        SafetyEvent::StopIssued {
            reason: reason.into(),
            path,
            at: trigger,
        }
    }

    /// Collects the direct stop's result and sends Resume once every stage has been healthy for
    /// the settle time.
    pub fn poll(&mut self, all_healthy: bool, now: Instant) -> Vec<SafetyEvent> {
        let mut events = Vec::new();
        if let Some(rx) = &self.direct {
            match rx.try_recv() {
                Ok(report) => {
                    match &report.arm_stop {
                        Ok(d) => log::warn!(
                            "StopMotion acknowledged by the controller {:.1} ms after the failure was detected",
                            d.as_secs_f64() * 1e3
                        ),
                        Err(e) => log::error!("direct StopMotion failed: {e}"),
                    }
                    if let Err(e) = &report.effector_stop {
                        log::warn!("end-effector stop not sent: {e}");
                    }
                    events.push(SafetyEvent::DirectStopDone { report, at: now });
                    self.direct = None;
                }
                Err(TryRecvError::Empty) => {}
                Err(TryRecvError::Disconnected) => self.direct = None,
            }
        }
        if !all_healthy || (self.active.is_some() && !self.hardware_ok(now)) {
            self.healthy_since = None;
            return events;
        }
        let since = *self.healthy_since.get_or_insert(now);
        if let Some((reason, stopped_at)) = &self.active {
            if self.direct.is_none() && now.duration_since(since) >= self.resume_settle {
                let stopped_for = now.duration_since(*stopped_at);
                log::info!(
                    "every stage healthy again: Resume after {:.2} s stopped ({reason})",
                    stopped_for.as_secs_f64()
                );
                self.publish(SafetyCommandKind::Resume);
                self.active = None;
                events.push(SafetyEvent::Resumed { stopped_for, at: now });
            }
        }
        events
    }

    /// Waits (bounded) for a direct stop in flight: at shutdown or escalation the supervisor must
    /// not exit before the arm got its stop.
    pub fn finish(&mut self, timeout: Duration) -> Option<DirectStopReport> {
        let rx = self.direct.take()?;
        rx.recv_timeout(timeout).ok()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bytemuck::Zeroable;

    fn arm(phase: PickPhase, request: u64, flags: u32) -> ArmState {
        let mut a = ArmState::zeroed();
        a.format_version = FORMAT_VERSION;
        a.phase = phase as u32;
        a.pick_request_id = request;
        a.flags = flags;
        a
    }

    #[test]
    fn pick_in_progress_from_phase_request_or_flag() {
        assert!(!pick_in_progress(&arm(PickPhase::Idle, 0, 0)));
        assert!(pick_in_progress(&arm(PickPhase::Advance, 7, 0)));
        assert!(pick_in_progress(&arm(PickPhase::Idle, 7, 0)));
        assert!(pick_in_progress(&arm(
            PickPhase::Idle,
            0,
            ARM_FLAG_PICK_IN_PROGRESS
        )));
        assert!(
            !pick_in_progress(&arm(PickPhase::ReturnHome, 0, 0)),
            "recovery is no pick"
        );
        assert!(arm_busy(&arm(PickPhase::ReturnHome, 0, 0)));
        assert!(arm_busy(&arm(PickPhase::SafeStop, 0, 0)));
        assert!(!arm_busy(&arm(PickPhase::Idle, 0, 0)));
    }

    #[test]
    fn hardware_ready_needs_connection_stream_board_and_no_fault() {
        let all = ARM_FLAG_CONNECTED | ARM_FLAG_STREAM_FRESH | ARM_FLAG_EFFECTOR_OK;
        assert!(hardware_ready(&arm(PickPhase::SafeStop, 0, all)));
        assert!(!hardware_ready(&arm(
            PickPhase::SafeStop,
            0,
            all & !ARM_FLAG_EFFECTOR_OK
        )));
        assert!(!hardware_ready(&arm(
            PickPhase::SafeStop,
            0,
            all & !ARM_FLAG_STREAM_FRESH
        )));
        assert!(!hardware_ready(&arm(
            PickPhase::SafeStop,
            0,
            all | ARM_FLAG_FAULTED
        )));
    }

    #[test]
    fn safe_stop_rule() {
        use FailureKind::*;
        for s in [StageId::Hwio, StageId::Planning, StageId::Sim] {
            assert!(needs_safe_stop(s, Died, false), "{s:?} dying stops the arm");
        }
        for s in [
            StageId::Capture,
            StageId::Inference,
            StageId::Tracking,
            StageId::Probe,
        ] {
            assert!(
                !needs_safe_stop(s, Died, false),
                "{s:?} dying while idle does not"
            );
            assert!(needs_safe_stop(s, Died, true), "{s:?} dying mid-pick does");
            assert!(
                needs_safe_stop(s, Hung, false),
                "{s:?} hanging (lost heartbeats) does"
            );
            assert!(!needs_safe_stop(s, StartupTimeout, false));
        }
        for kind in [Died, Hung, StartupTimeout] {
            for busy in [false, true] {
                assert!(
                    !needs_safe_stop(StageId::Operator, kind, busy),
                    "the operator page never stops the arm ({kind:?}, busy {busy})"
                );
            }
        }
    }
}
