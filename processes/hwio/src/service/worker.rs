//! The hardware worker: the thread that owns the FR5 driver, the board link and the pick
//! journal, runs each pick, and mirrors what it does into the status the arm state reads.

use super::*;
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
pub(super) struct OpenPick {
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

pub(super) struct Worker {
    pub(super) settings: HwioSettings,
    pub(super) cycle: PickCycle,
    pub(super) arm: Fr5,
    pub(super) link: Serial,
    pub(super) journal: PickJournal,
    pub(super) open: Option<OpenPick>,
    pub(super) jobs: Receiver<Job>,
    pub(super) events: Sender<Event>,
    pub(super) abort: Arc<AtomicBool>,
    pub(super) stop_generation: Arc<AtomicU64>,
    pub(super) status: Arc<Status>,
    pub(super) safe_stopped: bool,
    pub(super) controller_bad_since: Option<Instant>,
    pub(super) board_bad_since: Option<Instant>,
    pub(super) last_poll: Instant,
}

impl Worker {
    fn emit(&self, ev: Event) {
        let _ = self.events.send(ev);
    }

    pub(super) fn run(&mut self) {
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
