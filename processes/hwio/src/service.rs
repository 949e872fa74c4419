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
/// controller reported the motion done: the sample read first may have left the controller
/// while the arm still moved (in flight, or queued behind a busy reader). Two frames at the
/// FR5's 8 ms stream period.
pub const MOTION_END_SETTLE: Duration = Duration::from_millis(20);

impl Status {
    fn set_phase(&self, p: PickPhase) {
        self.phase.store(p as u32, Ordering::SeqCst);
    }

    fn motion_ended_now(&self) {
        self.moving.store(false, Ordering::SeqCst);
        *self.motion_ended.lock().unwrap_or_else(|p| p.into_inner()) = Some(Instant::now());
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

/// The driver with the worker's status mirrored: moving, fault codes, connection.
struct Observed<'a> {
    arm: &'a mut Fr5,
    status: &'a Status,
}

impl Observed<'_> {
    fn note<T>(&self, r: Result<T, Fr5Error>) -> Result<T, Fr5Error> {
        if let Err(Fr5Error::Faulted { main, sub }) = &r {
            self.status.error_main.store(*main, Ordering::SeqCst);
            self.status.error_sub.store(*sub, Ordering::SeqCst);
        }
        self.status
            .connected
            .store(self.arm.is_connected(), Ordering::SeqCst);
        r
    }
}

impl ArmPort for Observed<'_> {
    fn prepare(&mut self, speed_percent: f64) -> Result<(), Fr5Error> {
        let r = ArmPort::prepare(self.arm, speed_percent);
        self.note(r)
    }
    fn check_ready(&mut self) -> Result<(), Fr5Error> {
        let r = ArmPort::check_ready(self.arm);
        self.note(r)
    }
    fn inverse_kin(&mut self, pose: &Pose6) -> Result<Joints6, Fr5Error> {
        let r = ArmPort::inverse_kin(self.arm, pose);
        self.note(r)
    }
    fn move_j(&mut self, joints: &Joints6, pose: &Pose6) -> Result<(), Fr5Error> {
        self.status.moving.store(true, Ordering::SeqCst);
        let r = ArmPort::move_j(self.arm, joints, pose);
        self.note(r)
    }
    fn move_l(&mut self, joints: &Joints6, pose: &Pose6, blend_mm: f64) -> Result<(), Fr5Error> {
        self.status.moving.store(true, Ordering::SeqCst);
        let r = ArmPort::move_l(self.arm, joints, pose, blend_mm);
        self.note(r)
    }
    fn wait_done(&mut self, timeout: Duration, abort: &AtomicBool) -> Result<MotionEnd, Fr5Error> {
        let r = ArmPort::wait_done(self.arm, timeout, abort);
        self.status.motion_ended_now();
        self.note(r)
    }
    fn tcp_pose(&mut self) -> Result<Pose6, Fr5Error> {
        let r = ArmPort::tcp_pose(self.arm);
        self.note(r)
    }
    fn stop(&mut self) -> Result<(), Fr5Error> {
        let r = ArmPort::stop(self.arm);
        self.status.motion_ended_now();
        self.note(r)
    }
}

/// The board with its health mirrored.
struct ObservedBoard<'a> {
    link: &'a mut Serial,
    status: &'a Status,
}

impl ObservedBoard<'_> {
    fn note<T>(&self, r: Result<T, EffectorError>) -> Result<T, EffectorError> {
        let ok = match &r {
            Ok(_) | Err(EffectorError::Aborted { .. }) | Err(EffectorError::Refused { .. }) => true,
            Err(_) => false,
        };
        self.status.effector_ok.store(ok, Ordering::SeqCst);
        r
    }
}

impl GripperPort for ObservedBoard<'_> {
    fn open(&mut self, width_mm: f64, abort: &AtomicBool) -> Result<f64, EffectorError> {
        let r = GripperPort::open(self.link, width_mm, abort);
        self.note(r)
    }
    fn close(&mut self, abort: &AtomicBool) -> Result<CloseReport, EffectorError> {
        let r = GripperPort::close(self.link, abort);
        self.note(r)
    }
    fn release(&mut self, abort: &AtomicBool) -> Result<f64, EffectorError> {
        let r = GripperPort::release(self.link, abort);
        self.note(r)
    }
    fn stop(&mut self) -> Result<f64, EffectorError> {
        let r = GripperPort::stop(self.link);
        self.note(r)
    }
    fn status(&mut self) -> Result<EffectorStatus, EffectorError> {
        let r = GripperPort::status(self.link);
        self.note(r)
    }
}

/// A pick the worker has begun and not ended: answered (and journaled `finished`) only once
/// its fruit's fate is known.
struct OpenPick {
    request: PickRequest,
    state: Interrupted,
    phase_duration: [Duration; PICK_PHASES_TIMED],
}

impl OpenPick {
    fn new(request: PickRequest) -> Self {
        Self {
            request,
            state: Interrupted {
                request_id: request.request_id,
                target_mm: request.target_base_mm,
                last_phase: None,
                gripped: false,
                released: false,
                why: String::new(),
            },
            phase_duration: [Duration::ZERO; PICK_PHASES_TIMED],
        }
    }

    /// Follows the cycle's steps (the journal gets the same).
    fn observe(&mut self, step: CycleStep) {
        match step {
            CycleStep::Phase(PickPhase::Idle | PickPhase::SafeStop) => {}
            CycleStep::Phase(p) => self.state.last_phase = Some(p),
            CycleStep::Jaws { holding: true } => self.state.gripped = true,
            CycleStep::Jaws { holding: false } => self.state.released = true,
        }
    }
}

/// Journals a step of `request_id`; a failure is logged, not fatal (the arm is moving: stopping
/// it in the canopy for a journal line would be worse than a lost line).
fn journal_step(journal: &mut PickJournal, request_id: u64, step: CycleStep) {
    let r = match step {
        CycleStep::Phase(PickPhase::Idle | PickPhase::SafeStop) => Ok(()),
        CycleStep::Phase(p) => journal.phase(request_id, p),
        CycleStep::Jaws { holding } => journal.jaws(request_id, holding),
    };
    if let Err(e) = r {
        log::error!("pick journal {}: {e}", journal.path().display());
    }
}

struct Worker {
    settings: HwioSettings,
    cycle: PickCycle,
    arm: Fr5,
    link: Serial,
    journal: PickJournal,
    open: Option<OpenPick>,
    jobs: Receiver<Job>,
    events: Sender<Event>,
    abort: Arc<AtomicBool>,
    stop_generation: Arc<AtomicU64>,
    status: Arc<Status>,
    safe_stopped: bool,
    controller_bad_since: Option<Instant>,
    board_bad_since: Option<Instant>,
    last_poll: Instant,
}

impl Worker {
    fn emit(&self, ev: Event) {
        let _ = self.events.send(ev);
    }

    fn run(&mut self) {
        if let Err(why) = self.connect() {
            self.fatal(why);
            return;
        }
        self.take_over();
        self.emit(Event::Ready);
        loop {
            match self.jobs.recv_timeout(self.settings.idle_poll) {
                Ok(Job::Pick(req)) => self.pick(req),
                Ok(Job::SafeStop) => self.stop(),
                Ok(Job::Resume(generation)) => self.resume(generation),
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => {
                    // The process is stopping: leave the arm stopped (once is enough: a
                    // controller that went away with the graph would make a second stop wait
                    // out its timeouts).
                    if self.abort.load(Ordering::SeqCst) && !self.safe_stopped {
                        match self.safe_stop() {
                            Ok(()) => log::info!("stopping: arm StopMotion and end-effector STOP sent"),
                            Err(e) => log::error!("stopping: {e}"),
                        }
                    }
                    return;
                }
            }
            if self.last_poll.elapsed() >= self.settings.idle_poll {
                self.last_poll = Instant::now();
                if let Err(why) = self.housekeeping() {
                    self.fatal(why);
                    return;
                }
            }
        }
    }

    /// Waits for the state stream and a first answer from both ends.
    fn connect(&mut self) -> Result<(), String> {
        let s = &self.settings.fr5;
        let wait = self.settings.connect_timeout;
        if !self.arm.stream().wait_fresh(wait) {
            return Err(format!(
                "FR5 controller {}:{}: no valid state frame within {wait:?} ({})",
                s.host,
                s.state_port,
                self.arm
                    .stream()
                    .last_error()
                    .unwrap_or_else(|| "no error recorded".into())
            ));
        }
        let (main, sub) = self
            .arm
            .get_robot_error_code()
            .map_err(|e| format!("FR5 controller {}:{}: {e}", s.host, s.rpc_port))?;
        self.status.error_main.store(main, Ordering::SeqCst);
        self.status.error_sub.store(sub, Ordering::SeqCst);
        self.status.connected.store(true, Ordering::SeqCst);
        if main != 0 || sub != 0 {
            log::warn!(
                "the controller reports fault main={main} sub={sub}; motion is refused until it is reset"
            );
        }
        self.link
            .ping()
            .map_err(|e| format!("end-effector board {}: {e}", self.settings.effector.device))?;
        self.status.effector_ok.store(true, Ordering::SeqCst);
        self.status.set_phase(PickPhase::Idle);
        log::info!(
            "connected: FR5 controller {}:{} (state {}), end-effector {}",
            s.host,
            s.rpc_port,
            s.state_port,
            self.settings.effector.device
        );
        Ok(())
    }

    fn fatal(&mut self, why: String) {
        // Best effort: whichever end still answers gets its stop.
        let stopped = match self.safe_stop() {
            Ok(()) => "arm StopMotion and end-effector STOP sent".to_string(),
            Err(e) => e,
        };
        self.status.set_phase(PickPhase::SafeStop);
        self.emit(Event::Fatal(format!("{why}; {stopped}")));
    }

    fn safe_stop(&mut self) -> Result<(), String> {
        let mut arm = Observed {
            arm: &mut self.arm,
            status: &self.status,
        };
        let mut board = ObservedBoard {
            link: &mut self.link,
            status: &self.status,
        };
        safe_stop(&mut arm, &mut board)
    }

    /// What the last hwio left: a pick open in the journal, a fruit in the jaws, the arm away
    /// from the initial pose. With any of them hwio starts in the safe stop and says so; the
    /// next Resume recovers (finishing the pick, depositing the fruit, going home).
    fn take_over(&mut self) {
        let path = self.settings.journal_path.clone();
        let view = JournalView::read(&path).unwrap_or_else(|e| {
            log::error!(
                "pick journal {}: {e}: an interrupted pick cannot be finished",
                path.display()
            );
            JournalView::default()
        });
        if view.bad_lines > 0 {
            log::warn!(
                "pick journal {}: {} unreadable line(s) ignored",
                path.display(),
                view.bad_lines
            );
        }
        let open = view.open_picks();
        if let Some((last, older)) = open.split_last() {
            for p in older {
                // Only the latest pick can have its fruit in the jaws.
                let why = "interrupted; a later pick began after it";
                if let Err(e) =
                    self.journal
                        .finished(p.request_id, PickOutcome::Aborted, why, [0; PICK_PHASES_TIMED])
                {
                    log::error!("pick journal {}: {e}", path.display());
                }
                log::warn!("pick {}: {why}: closed as aborted", PickId(p.request_id));
            }
            let mut request: PickRequest = bytemuck::Zeroable::zeroed();
            request.format_version = FORMAT_VERSION;
            request.request_id = last.request_id;
            request.track_id = last.track_id;
            request.target_base_mm = last.target_base_mm;
            let mut o = OpenPick::new(request);
            o.state.last_phase = last.last_phase;
            o.state.gripped = last.gripped;
            o.state.released = last.released;
            o.state.why = "hwio restarted during the pick".into();
            self.open = Some(o);
        }
        let found = {
            let mut arm = Observed {
                arm: &mut self.arm,
                status: &self.status,
            };
            let mut board = ObservedBoard {
                link: &mut self.link,
                status: &self.status,
            };
            crate::recovery::look(&self.settings.geometry, &mut arm, &mut board)
        };
        let (described, away, holding) = match &found {
            Ok(f) => (
                f.describe(),
                f.from_home_mm > self.settings.home_tolerance_mm,
                f.board == BoardState::Holding,
            ),
            Err(e) => (format!("arm or jaws unreadable ({e})"), false, false),
        };
        if self.open.is_none() && !away && !holding {
            return;
        }
        let mut what = vec![described];
        if let Some(o) = &self.open {
            what.push(format!(
                "pick {} was interrupted in {}",
                PickId(o.request.request_id),
                o.state
                    .last_phase
                    .map_or("its acceptance", crate::journal::phase_word)
            ));
        }
        let then = format!(
            "{}returns to the initial pose at {:.0} %",
            if holding || self.open.is_some() {
                "finishes the pick, deposits any fruit in the jaws and "
            } else {
                ""
            },
            self.settings.recovery_speed_percent
        );
        self.safe_stopped = true;
        self.status.set_phase(PickPhase::SafeStop);
        if let Some(o) = &self.open {
            self.status
                .pick_request_id
                .store(o.request.request_id, Ordering::SeqCst);
        }
        if self.settings.recover_at_start {
            // A first start (of the robot, or after the supervisor died): no safety command
            // will come to end a stop, and the arm must not be left where it stands.
            log::warn!("on start: {}: the robot now {then}", what.join("; "));
            self.resume(self.stop_generation.load(Ordering::SeqCst));
        } else {
            // Restarted by the supervisor, which holds a SafeStop and sends Resume when the
            // graph is healthy.
            log::warn!(
                "on start: {}: the arm stays stopped until Resume, then {then}",
                what.join("; ")
            );
            self.abort.store(true, Ordering::SeqCst);
        }
    }

    /// Answers a pick: journaled `finished` first, then reported.
    fn finish(&mut self, request: PickRequest, report: PickReport) {
        let ns = report
            .phase_duration
            .map(|d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX));
        if let Err(e) = self
            .journal
            .finished(request.request_id, report.outcome, &report.reason, ns)
        {
            log::error!("pick journal {}: {e}", self.journal.path().display());
        }
        self.status.pick_request_id.store(0, Ordering::SeqCst);
        log::info!(
            "pick {} (track {}) at {:?} mm: {:?}, {}",
            request.request_id,
            request.track_id,
            request.target_base_mm,
            report.outcome,
            report.reason
        );
        self.emit(Event::PickDone {
            request,
            report: Box::new(report),
        });
    }

    fn pick(&mut self, req: PickRequest) {
        if self.safe_stopped || self.abort.load(Ordering::SeqCst) {
            let mut r = PickReport::refused(NotAccepted::SafeStopped.to_string());
            if !self.safe_stopped {
                // A stop raced this request: it ran no motion, and the stop job follows.
                r.reason = "safety stop".into();
            }
            log::info!("pick {} refused: {}", req.request_id, r.reason);
            self.emit(Event::PickDone {
                request: req,
                report: Box::new(r),
            });
            return;
        }
        // On disk before anything moves: without it, nothing could finish this pick later.
        if let Err(e) = self
            .journal
            .accepted(req.request_id, req.track_id, req.target_base_mm)
        {
            let why = format!("pick journal {}: {e}", self.journal.path().display());
            log::error!("pick {} refused: {why}", req.request_id);
            self.emit(Event::PickDone {
                request: req,
                report: Box::new(PickReport::refused(why)),
            });
            return;
        }
        self.status
            .pick_request_id
            .store(req.request_id, Ordering::SeqCst);
        let mut open = OpenPick::new(req);
        let status = self.status.clone();
        let rep = {
            let journal = &mut self.journal;
            let mut arm = Observed {
                arm: &mut self.arm,
                status: &self.status,
            };
            let mut board = ObservedBoard {
                link: &mut self.link,
                status: &self.status,
            };
            self.cycle.run_observed(
                &mut arm,
                &mut board,
                req.target_base_mm,
                &self.abort,
                &mut |step| {
                    journal_step(journal, req.request_id, step);
                    open.observe(step);
                    if let CycleStep::Phase(p) = step {
                        status.set_phase(p);
                    }
                },
            )
        };
        open.phase_duration = rep.phase_duration;
        if rep.outcome == PickOutcome::Aborted {
            // Stopped where it is (a safety command or a fault): picks are refused until a
            // Resume has brought the arm home.
            self.safe_stopped = true;
            self.abort.store(true, Ordering::SeqCst);
            self.status.set_phase(PickPhase::SafeStop);
            // Also a stop in the canopy: the journal must keep where the tool is, so that
            // the recovery (here or in the next hwio) backs out along the approach axis.
            if rep.may_hold_fruit() || crate::recovery::phase_in_canopy(rep.last_phase()) {
                open.state.why = rep.reason.clone();
                log::warn!(
                    "pick {} (track {}) interrupted ({}) in the canopy or with its fruit possibly \
                     in the jaws: answered once the recovery after Resume has finished it",
                    req.request_id,
                    req.track_id,
                    rep.reason
                );
                self.emit(Event::PickHeld {
                    request_id: req.request_id,
                    why: rep.reason.clone(),
                });
                self.open = Some(open);
                return;
            }
        } else {
            self.status.set_phase(PickPhase::Idle);
        }
        self.finish(req, rep);
    }

    fn stop(&mut self) {
        let r = self.safe_stop();
        self.safe_stopped = true;
        self.status.set_phase(PickPhase::SafeStop);
        self.emit(Event::Stopped(r));
    }

    fn resume(&mut self, generation: u64) {
        if !self.safe_stopped {
            // Nothing to resume from (e.g. the last command in the service's history).
            return;
        }
        if generation != self.stop_generation.load(Ordering::SeqCst) {
            // A newer stop overrides this resume.
            return;
        }
        self.abort.store(false, Ordering::SeqCst);
        // Guard against a stop that arrived between the check and the store.
        if generation != self.stop_generation.load(Ordering::SeqCst) {
            self.abort.store(true, Ordering::SeqCst);
            return;
        }
        match self.recover() {
            Ok(recovered) => {
                if let (Some(open), Some((outcome, reason))) = (self.open.take(), recovered.outcome) {
                    let mut report = PickReport::refused(reason);
                    report.outcome = outcome;
                    report.phase_duration = open.phase_duration;
                    report.gripped = open.state.gripped;
                    report.released = open.state.released || recovered.deposited;
                    self.finish(open.request, report);
                }
                self.safe_stopped = false;
                self.status.set_phase(PickPhase::Idle);
                self.emit(Event::Resumed);
            }
            Err(why) => {
                self.status.set_phase(PickPhase::SafeStop);
                self.safe_stopped = true;
                if generation == self.stop_generation.load(Ordering::SeqCst) {
                    // Stay stopped: picks are refused until the next Resume succeeds.
                    self.abort.store(true, Ordering::SeqCst);
                }
                self.emit(Event::ResumeFailed(why));
            }
        }
    }

    /// The recovery (crate::recovery) at the recovery speed: the open pick finished, a fruit in
    /// the jaws deposited, the arm at the initial pose; each step journaled under the open pick.
    fn recover(&mut self) -> Result<crate::recovery::Recovered, String> {
        self.status.set_phase(PickPhase::ReturnHome);
        let timeout = self
            .settings
            .pick
            .motion_timeout
            .div_f64(self.settings.pick.time_scale.max(1e-3))
            .max(Duration::from_millis(100));
        let s = RecoverySettings {
            speed_percent: self.settings.recovery_speed_percent,
            motion_timeout: timeout,
            arrival_tolerance_mm: self.settings.pick.arrival_tolerance_mm,
        };
        let snapshot = self.open.as_ref().map(|o| o.state.clone());
        let id = snapshot.as_ref().map(|i| i.request_id);
        let status = self.status.clone();
        let journal = &mut self.journal;
        let open = &mut self.open;
        let mut arm = Observed {
            arm: &mut self.arm,
            status: &self.status,
        };
        let mut board = ObservedBoard {
            link: &mut self.link,
            status: &self.status,
        };
        crate::recovery::recover(
            &self.settings.geometry,
            &s,
            &mut arm,
            &mut board,
            snapshot.as_ref(),
            &self.abort,
            &mut |step| {
                if let Some(id) = id {
                    journal_step(journal, id, step);
                }
                if let Some(o) = open.as_mut() {
                    o.observe(step);
                }
                if let CycleStep::Phase(p) = step {
                    status.set_phase(p);
                }
            },
        )
    }

    /// While idle: the fault code, the board heartbeat, and the link-loss clocks.
    fn housekeeping(&mut self) -> Result<(), String> {
        let now = Instant::now();
        let controller = match self.arm.get_robot_error_code() {
            Ok((main, sub)) => {
                self.status.error_main.store(main, Ordering::SeqCst);
                self.status.error_sub.store(sub, Ordering::SeqCst);
                if self.arm.stream().is_fresh() {
                    Ok(())
                } else {
                    Err("the state stream is stale".to_string())
                }
            }
            Err(e) => Err(e.to_string()),
        };
        self.status
            .connected
            .store(self.arm.is_connected(), Ordering::SeqCst);
        match controller {
            Ok(()) => self.controller_bad_since = None,
            Err(why) => {
                let since = *self.controller_bad_since.get_or_insert(now);
                if now.duration_since(since) >= self.settings.link_loss {
                    let s = &self.settings.fr5;
                    return Err(format!(
                        "lost the FR5 controller {}:{} for {:?}: {why}",
                        s.host,
                        s.rpc_port,
                        now.duration_since(since)
                    ));
                }
            }
        }
        match self.link.heartbeat_if_due() {
            Ok(()) => {
                self.board_bad_since = None;
                self.status.effector_ok.store(true, Ordering::SeqCst);
            }
            Err(e) => {
                self.status.effector_ok.store(false, Ordering::SeqCst);
                let since = *self.board_bad_since.get_or_insert(now);
                if now.duration_since(since) >= self.settings.link_loss {
                    return Err(format!(
                        "lost the end-effector board {}: {e}",
                        self.settings.effector.device
                    ));
                }
                log::warn!("end-effector heartbeat: {e}");
            }
        }
        Ok(())
    }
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
