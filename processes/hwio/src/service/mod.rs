//! The `pepper-hwio` process without its IPC: a worker thread owns the one controller
//! connection and the board link and runs picks, safety stops and the return home; the
//! process's main thread (main.rs) owns the iceoryx2 ports and talks to the worker through
//! [`Hwio`].
//!
//! Why a worker: a pick blocks for seconds on motions and actuations, while arm state must go
//! out at a steady rate and a safety stop must reach the arm at once. The main thread raises
//! the shared abort flag the moment a stop arrives; the worker's waits (motion polling,
//! actuator replies) check it every few milliseconds and send StopMotion / STOP on the same
//! connections (the controller's command port may not tolerate a second client).
//!
//! A controller or board that stays unreachable for `arm.link_loss_ms` is a lost link: the
//! worker tries the safe state and reports [`Event::Fatal`]; the process exits non-zero and
//! the supervisor restarts it.

use crate::effector::{BoardState, CloseReport, EffectorError, EffectorLink, EffectorStatus, LinkTimeouts};
use crate::fr5::{Fr5, Fr5Error, Fr5Settings, Joints6, MotionEnd, Pose6};
use crate::journal::{JournalView, PickJournal};
use crate::pick::{
    safe_stop, ArmPort, CycleStep, GripperPort, PickCycle, PickGeometry, PickReport, PickSettings,
};
use crate::recovery::{Interrupted, RecoverySettings};
use crate::state_stream::StateStreamView;
use nalgebra::{Rotation3, Translation3, UnitQuaternion};
use pepper_shared_types::{
    ArmState, PickId, PickOutcome, PickPhase, PickRequest, PickResult, Transform4, ARM_FLAG_CONNECTED,
    ARM_FLAG_EFFECTOR_OK, ARM_FLAG_FAULTED, ARM_FLAG_MOVING, ARM_FLAG_PICK_IN_PROGRESS,
    ARM_FLAG_STREAM_FRESH, FORMAT_VERSION, PICK_PHASES_TIMED,
};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicI32, AtomicU32, AtomicU64, Ordering};
use std::sync::mpsc::{channel, Receiver, RecvTimeoutError, Sender};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

mod worker;
use worker::Worker;

type Serial = EffectorLink<Box<dyn serialport::SerialPort>>;

/// Everything the worker needs, from the config.
#[derive(Debug, Clone)]
pub struct HwioSettings {
    pub fr5: Fr5Settings,
    pub effector: pepper_config::EffectorConfig,
    pub geometry: PickGeometry,
    pub pick: PickSettings,
    pub recovery_speed_percent: f64,
    /// Unreachable this long = lost link.
    pub link_loss: Duration,
    /// At start: how long to wait for the controller and the board.
    pub connect_timeout: Duration,
    /// Housekeeping (fault code, board heartbeat) while idle.
    pub idle_poll: Duration,
    /// The pick journal (docs/hwio.md).
    pub journal_path: PathBuf,
    /// Farther than this from the initial pose at start: the arm is brought home.
    pub home_tolerance_mm: f64,
    /// On a first start (not a restart by the supervisor) hwio recovers what it finds (an open
    /// pick, a fruit in the jaws, the arm away from home) at once instead of waiting for Resume.
    pub recover_at_start: bool,
}

impl HwioSettings {
    pub fn from_config(c: &pepper_config::Config) -> Self {
        let mut pick = PickSettings::from_config(c);
        // With the simulated world in the graph, the emulators run `sim.time_scale` times faster
        // than real time: report robot time and stretch the motion timeout accordingly.
        if c.supervisor.stages.iter().any(|s| s == "sim") {
            pick.time_scale = c.sim.time_scale;
        }
        Self {
            fr5: Fr5Settings::from_config(&c.arm),
            effector: c.effector.clone(),
            geometry: PickGeometry::from_config(&c.arm),
            pick,
            recovery_speed_percent: c.arm.recovery_speed_percent,
            link_loss: Duration::from_millis(c.arm.link_loss_ms),
            connect_timeout: Duration::from_millis(c.arm.connect_timeout_ms),
            idle_poll: Duration::from_millis(100),
            journal_path: c.pick_journal_path(),
            home_tolerance_mm: c.planning.home_tolerance_mm,
            recover_at_start: true,
        }
    }
}

/// What the main thread asks of the worker.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Job {
    Pick(PickRequest),
    SafeStop,
    /// Carries the stop generation it answers: a later stop overrides it.
    Resume(u64),
}

/// What the worker reports.
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    /// Controller and board answered; picks are accepted.
    Ready,
    PickDone {
        request: PickRequest,
        report: Box<PickReport>,
    },
    /// A stop interrupted the pick with its fruit possibly in the jaws: it stays open and is
    /// answered when the recovery after the next Resume has deposited the fruit.
    PickHeld {
        request_id: u64,
        why: String,
    },
    /// The safe stop was sent (arm StopMotion, board STOP).
    Stopped(Result<(), String>),
    /// Back at the initial pose after a resume.
    Resumed,
    ResumeFailed(String),
    /// A lost link: the process must exit non-zero.
    Fatal(String),
}

/// What the arm-state publisher reads while the worker is busy.
#[derive(Debug, Default)]
struct Status {
    phase: AtomicU32,
    pick_request_id: AtomicU64,
    error_main: AtomicI32,
    error_sub: AtomicI32,
    connected: AtomicBool,
    effector_ok: AtomicBool,
    moving: AtomicBool,
    /// When the controller last reported a motion done (or stopped).
    motion_ended: Mutex<Option<Instant>>,
}

/// A state-stream sample counts as the arm at rest only when received this long after the
/// controller reported the motion done: one received sooner may have left the controller while
/// the arm still moved (in flight, or queued behind a reader thread a loaded machine starved).
/// Whatever the stream's period (about 100 ms on the FR5, 20 ms from the emulator), a sample
/// received later left the controller after the arm stopped, unless delayed by more than this.
pub const MOTION_END_SETTLE: Duration = Duration::from_millis(50);

impl Status {
    fn set_phase(&self, p: PickPhase) {
        self.phase.store(p as u32, Ordering::SeqCst);
    }

    fn motion_ended_now(&self) {
        // The end first: a reader that sees `moving` cleared then finds this end, not the last
        // motion's.
        *self.motion_ended.lock().unwrap_or_else(|p| p.into_inner()) = Some(Instant::now());
        self.moving.store(false, Ordering::SeqCst);
    }

    /// Whether a pose received at `received` may be from a moving arm: the worker is moving
    /// it, or the sample is from before the motion's end had settled into the stream.
    fn moving_at(&self, received: Option<Instant>) -> bool {
        if self.moving.load(Ordering::SeqCst) {
            return true;
        }
        let ended = *self.motion_ended.lock().unwrap_or_else(|p| p.into_inner());
        matches!((received, ended), (Some(r), Some(e)) if r < e + MOTION_END_SETTLE)
    }
}

/// The row-major `base_T_tool` of a controller pose (x, y, z mm, rx, ry, rz deg,
/// R = Rz Ry Rx as the controller reports it).
pub fn pose_to_base_T_tool(p: &Pose6) -> Transform4 {
    let r = Rotation3::from_euler_angles(p[3].to_radians(), p[4].to_radians(), p[5].to_radians());
    let iso = nalgebra::Isometry3::from_parts(
        Translation3::new(p[0], p[1], p[2]),
        UnitQuaternion::from_rotation_matrix(&r),
    );
    let m = iso.to_homogeneous();
    let mut out = [0.0; 16];
    for r in 0..4 {
        for c in 0..4 {
            out[r * 4 + c] = m[(r, c)];
        }
    }
    out
}

/// The worker and the handles the main thread keeps.
pub struct Hwio {
    jobs: Option<Sender<Job>>,
    events: Receiver<Event>,
    abort: Arc<AtomicBool>,
    stop_generation: Arc<AtomicU64>,
    status: Arc<Status>,
    stream: StateStreamView,
    ready: bool,
    /// The request handed to the worker and not answered yet.
    busy: Option<u64>,
    thread: Option<std::thread::JoinHandle<()>>,
}

/// Why a request was not handed to the worker.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NotAccepted {
    #[error("hwio is still connecting to the controller and the board")]
    NotReady,
    #[error("a pick is in progress")]
    Busy,
    #[error("safe stop in effect: waiting for Resume")]
    SafeStopped,
}

impl Hwio {
    /// Starts the worker, which opens the board's serial device, connects to the controller
    /// and reports [`Event::Ready`] or [`Event::Fatal`].
    pub fn start(s: HwioSettings) -> Result<Self, std::io::Error> {
        let arm = Fr5::new(&s.fr5);
        let stream = arm.stream().view();
        let (jobs_tx, jobs_rx) = channel();
        let (events_tx, events_rx) = channel::<Event>();
        let abort = Arc::new(AtomicBool::new(false));
        let stop_generation = Arc::new(AtomicU64::new(0));
        let status = Arc::new(Status::default());
        let (abort2, generation2, status2) = (abort.clone(), stop_generation.clone(), status.clone());
        let body = move || {
            // The device may appear a little after us (the simulator links its pty at start).
            let journal = match PickJournal::open(&s.journal_path) {
                Ok(j) => j,
                Err(e) => {
                    let _ = events_tx.send(Event::Fatal(format!(
                        "pick journal {}: {e}",
                        s.journal_path.display()
                    )));
                    return;
                }
            };
            let link = match open_board(&s.effector, s.connect_timeout) {
                Ok(l) => l,
                Err(e) => {
                    let _ = events_tx.send(Event::Fatal(format!(
                        "end-effector board {}: {e}",
                        s.effector.device
                    )));
                    return;
                }
            };
            Worker {
                cycle: PickCycle::new(s.geometry.clone(), s.pick.clone()),
                settings: s,
                arm,
                link,
                journal,
                open: None,
                jobs: jobs_rx,
                events: events_tx,
                abort: abort2,
                stop_generation: generation2,
                status: status2,
                safe_stopped: false,
                controller_bad_since: None,
                board_bad_since: None,
                last_poll: Instant::now(),
            }
            .run()
        };
        let thread = std::thread::Builder::new()
            .name("hwio-worker".into())
            .spawn(body)?;
        Ok(Self {
            jobs: Some(jobs_tx),
            events: events_rx,
            abort,
            stop_generation,
            status,
            stream,
            ready: false,
            busy: None,
            thread: Some(thread),
        })
    }

    fn send(&self, job: Job) {
        if let Some(j) = &self.jobs {
            // A worker that is gone has reported Fatal or the process is stopping.
            let _ = j.send(job);
        }
    }

    /// A safety stop: raises the abort flag at once (a running pick stops within the worker's
    /// poll period), then queues the stop for an idle worker.
    pub fn safe_stop(&self) {
        self.stop_generation.fetch_add(1, Ordering::SeqCst);
        self.abort.store(true, Ordering::SeqCst);
        self.send(Job::SafeStop);
    }

    /// Back to the initial pose at the recovery speed, then picks are accepted again.
    pub fn resume(&self) {
        self.send(Job::Resume(self.stop_generation.load(Ordering::SeqCst)));
    }

    pub fn is_safe_stopped(&self) -> bool {
        self.abort.load(Ordering::SeqCst)
    }

    /// Hands a validated request to the worker, or says why not.
    pub fn submit(&mut self, request: PickRequest) -> Result<(), NotAccepted> {
        if !self.ready {
            return Err(NotAccepted::NotReady);
        }
        // Stopped first: a pick held open by a stop (its fruit in the jaws) keeps `busy`.
        if self.is_safe_stopped() {
            return Err(NotAccepted::SafeStopped);
        }
        if self.busy.is_some() {
            return Err(NotAccepted::Busy);
        }
        self.busy = Some(request.request_id);
        self.send(Job::Pick(request));
        Ok(())
    }

    /// The next worker event, if any.
    pub fn poll_event(&mut self) -> Option<Event> {
        let ev = match self.events.try_recv() {
            Ok(ev) => ev,
            Err(std::sync::mpsc::TryRecvError::Empty) => return None,
            Err(std::sync::mpsc::TryRecvError::Disconnected) => {
                // Reported once.
                self.thread.take()?;
                Event::Fatal("the hardware worker ended unexpectedly".into())
            }
        };
        match &ev {
            Event::Ready => self.ready = true,
            Event::PickDone { request, .. } if self.busy == Some(request.request_id) => self.busy = None,
            _ => {}
        }
        Some(ev)
    }

    /// The arm state now: pose from the state stream, phase and flags from the worker.
    pub fn arm_state(&self, time_ns: u64) -> ArmState {
        let st = &self.status;
        let sample = self.stream.latest();
        let fresh = self.stream.fresh().is_some();
        let (main, sub) = (
            st.error_main.load(Ordering::SeqCst),
            st.error_sub.load(Ordering::SeqCst),
        );
        // From the moment it is handed over, before the worker takes it: whoever reads this
        // arm state and then the journal finds every pick hwio will ever run for a request.
        let request_id = match st.pick_request_id.load(Ordering::SeqCst) {
            0 => self.busy.unwrap_or(0),
            id => id,
        };
        let mut flags = 0;
        for (on, f) in [
            (st.moving_at(sample.map(|s| s.received)), ARM_FLAG_MOVING),
            (main != 0 || sub != 0, ARM_FLAG_FAULTED),
            (st.connected.load(Ordering::SeqCst), ARM_FLAG_CONNECTED),
            (fresh, ARM_FLAG_STREAM_FRESH),
            (st.effector_ok.load(Ordering::SeqCst), ARM_FLAG_EFFECTOR_OK),
            (request_id != 0, ARM_FLAG_PICK_IN_PROGRESS),
        ] {
            if on {
                flags |= f;
            }
        }
        let (tcp_pose, joints_deg) = sample
            .map(|s| (s.frame.tcp_pose, s.frame.joints_deg))
            .unwrap_or(([0.0; 6], [0.0; 6]));
        let base_T_tool = if sample.is_some() {
            pose_to_base_T_tool(&tcp_pose)
        } else {
            pepper_shared_types::IDENTITY_TRANSFORM
        };
        let mut phase = PickPhase::from_u32(st.phase.load(Ordering::SeqCst)).unwrap_or(PickPhase::SafeStop);
        if phase == PickPhase::Idle && self.is_safe_stopped() {
            // The stop is in force from the moment it arrived, before the worker reports it.
            phase = PickPhase::SafeStop;
        }
        ArmState {
            format_version: FORMAT_VERSION,
            flags,
            time_ns,
            base_T_tool,
            tcp_pose,
            joints_deg,
            pick_request_id: request_id,
            phase: phase as u32,
            error_main: main as u32,
            error_sub: sub as u32,
            _pad: 0,
        }
    }

    /// Stops the worker: a running motion is stopped (as by a safety stop) before it ends.
    pub fn shutdown(&mut self, grace: Duration) {
        self.abort.store(true, Ordering::SeqCst);
        self.jobs = None;
        let end = Instant::now() + grace;
        while Instant::now() < end {
            match self.events.recv_timeout(Duration::from_millis(20)) {
                Err(RecvTimeoutError::Disconnected) => break,
                _ => continue,
            }
        }
        if let Some(t) = self.thread.take() {
            if t.is_finished() {
                let _ = t.join();
            } else {
                log::warn!("the hardware worker did not stop within {grace:?}");
            }
        }
    }
}

/// Opens the board's serial device, retrying while it does not exist yet.
fn open_board(c: &pepper_config::EffectorConfig, wait: Duration) -> Result<Serial, EffectorError> {
    let end = Instant::now() + wait;
    loop {
        match EffectorLink::open_serial(&c.device, c.baud, LinkTimeouts::from_config(c), c.max_width_mm) {
            Ok(l) => return Ok(l),
            Err(e) if Instant::now() >= end => return Err(e),
            Err(_) => std::thread::sleep(Duration::from_millis(100)),
        }
    }
}

/// The pick result message for a refusal that never reached the worker.
pub fn refusal(request: &PickRequest, reason: &str) -> PickResult {
    let mut r: PickResult = bytemuck::Zeroable::zeroed();
    r.format_version = FORMAT_VERSION;
    r.outcome = PickOutcome::Refused as u32;
    r.request_id = request.request_id;
    r.track_id = request.track_id;
    r.set_reason(reason);
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base_T_tool_matches_the_pose() {
        let t = pose_to_base_T_tool(&[10.0, 20.0, 30.0, -90.0, 0.0, 0.0]);
        assert!(pepper_shared_types::validate_transform(&t).is_ok());
        assert_eq!([t[3], t[7], t[11]], [10.0, 20.0, 30.0]);
        // rx = -90: tool Z (third column) points along base +Y.
        assert!((t[2]).abs() < 1e-12 && (t[6] - 1.0).abs() < 1e-12 && t[10].abs() < 1e-12);
    }

    #[test]
    fn refusals_name_the_request() {
        let req = PickRequest {
            format_version: FORMAT_VERSION,
            _pad: 0,
            request_id: 5,
            track_id: 6,
            target_base_mm: [0.0; 3],
            requested_time_ns: 0,
        };
        let r = refusal(&req, "busy");
        assert_eq!((r.request_id, r.track_id), (5, 6));
        assert_eq!(r.outcome, PickOutcome::Refused as u32);
        assert!(r.validate().is_ok());
    }

    #[test]
    fn a_stream_pose_from_before_the_motion_settled_counts_as_moving() {
        let st = Status::default();
        let before = Instant::now();
        // Never moved: any pose is at rest.
        assert!(!st.moving_at(Some(before)));
        st.moving.store(true, Ordering::SeqCst);
        assert!(st.moving_at(Some(before)), "the worker is moving the arm");
        st.motion_ended_now();
        let ended = Instant::now();
        assert!(st.moving_at(Some(before)), "a sample from before the end");
        assert!(
            st.moving_at(Some(ended)),
            "a sample possibly in flight at the end"
        );
        assert!(
            !st.moving_at(Some(ended + MOTION_END_SETTLE)),
            "a sample after the settle"
        );
        // No sample at all: the stream's freshness says so, not the moving flag.
        assert!(!st.moving_at(None));
    }
}
