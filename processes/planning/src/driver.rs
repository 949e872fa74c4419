//! The body of the `pepper-planning` loop without the IPC ports: it holds the one pick in flight,
//! watches for a missing or lost hwio pick server, turns every way a pick can end (result,
//! malformed result, lost server, timeout) into one committed outcome, and reports what happened
//! as events for the process to log and count.
//!
//! A pick whose result never comes (the server went away, the answer was unreadable) and the
//! attempts an earlier planning process left open are settled from hwio's pick journal
//! ([`crate::settle`]); nothing new is picked before those left open are settled.
//!
//! The pick service is behind [`PickLink`] so that these rules are unit-tested here with a fake
//! link; `main.rs` implements it over `RequestClient<PickRequest, PickResult>`.

use crate::harvest_log::{AttemptRecord, RunInfo, RunMode};
use crate::planner::{PlannerError, PlannerState, Settlement};
use crate::session::{PlanningSession, SessionError, SessionStep};
use crate::settle::{verdict, Verdict};
use bytemuck::Zeroable;
use pepper_hwio::journal::JournalView;
use pepper_shared_types::{
    ArmState, PickId, PickOutcome, PickRequest, PickResult, RejectReason, TrackList,
    ARM_FLAG_PICK_IN_PROGRESS, FORMAT_VERSION,
};
use std::path::PathBuf;

/// Which run a starting planning process works on (docs/planning.md, "Runs"): `--new-run`
/// starts a new one; a restart by the supervisor (`restarts > 0`) always continues the latest,
/// even a completed one, so a fruit that failed is not tried again; a first start continues the
/// latest run while it is open (planning, or the whole robot, died mid-task) and starts a new
/// run after a completed or superseded one.
pub fn choose_run_mode(new_run: bool, restarts: u32, latest: Option<&RunInfo>) -> RunMode {
    if new_run {
        RunMode::New
    } else if restarts > 0 || latest.is_some_and(|r| r.ended_unix_ms.is_none()) {
        RunMode::ResumeLatest
    } else {
        RunMode::New
    }
}

/// While the pick server stays missing, the log line is repeated at this period.
const STILL_MISSING_LOG_NS: u64 = 30_000_000_000;
/// While something waits on hwio's pick journal, it is read at most this often.
const JOURNAL_READ_NS: u64 = 100_000_000;
/// A wait on the journal is reported again at this period.
const STILL_WAITING_LOG_NS: u64 = 10_000_000_000;

/// The client side of the pick service.
pub trait PickLink {
    /// A sent request whose response may still come.
    type Pending;
    /// Servers attached now.
    fn server_count(&self) -> usize;
    /// Sends a request; `Err` says why it could not be sent.
    fn send(&mut self, request: &PickRequest) -> Result<Self::Pending, String>;
    /// How many servers received `pending`'s request.
    fn receivers(&self, pending: &Self::Pending) -> usize;
    /// The response to `pending`, if one arrived.
    fn receive(&mut self, pending: &Self::Pending) -> Result<Option<PickResult>, String>;
    /// False once the server dropped the request (answered or not) or went away.
    fn is_connected(&self, pending: &Self::Pending) -> bool;
}

/// What happened, for the process to log and count.
#[derive(Debug, Clone, PartialEq)]
pub enum DriverEvent {
    /// A request went to hwio (it is in the harvest log with no outcome yet).
    Sent(PickRequest),
    /// A pick ended and its outcome (and freeze) is committed to the harvest log.
    Settled(Settlement),
    /// No hwio pick server is attached: nothing is picked until one is.
    ServerMissing {
        since_ns: u64,
        retry_ms: u64,
        first: bool,
    },
    /// A pick server is attached again.
    ServerBack { missing_for_ns: u64 },
    /// A sample was dropped (count it with `StageRuntime::reject`).
    Rejected {
        what: &'static str,
        reason: RejectReason,
    },
    /// A result that does not belong to the pick in flight (ignored).
    Unexpected(String),
    /// The task is complete; the run is ended in the log.
    Completed,
    /// A pick's end is awaited from hwio's pick journal (said when the wait begins and every
    /// 10 s while it lasts).
    AwaitingJournal { request_id: u64, why: String },
}

/// Counters for the stage statistics.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DriverCounters {
    pub picks_sent: u64,
    pub outcomes_committed: u64,
    /// Picks settled as aborted because the server went away or answered garbage.
    pub picks_lost: u64,
    pub server_missing_checks: u64,
}

/// The pick in flight: `pending` is None once the link lost it (its end then comes from the
/// journal).
struct InFlight<P> {
    request: PickRequest,
    pending: Option<P>,
    lost_since_ns: u64,
    last_wait_log_ns: Option<u64>,
}

/// An attempt an earlier planning process left without a known outcome.
struct Earlier {
    attempt: AttemptRecord,
    /// NULL in the log: settled before anything else. (`unknown` ones only get a better
    /// answer if the journal has one.)
    must_settle: bool,
    last_wait_log_ns: Option<u64>,
}

/// Planning session + the pick in flight.
pub struct PlanningDriver<P> {
    session: PlanningSession,
    in_flight: Option<InFlight<P>>,
    earlier: Vec<Earlier>,
    /// When this driver first ran (the earlier attempts were lost then).
    started_ns: Option<u64>,
    journal_path: Option<PathBuf>,
    /// The journal as last read: (when, what).
    journal: Option<(u64, Result<JournalView, String>)>,
    /// Time of hwio's latest arm state without a pick in progress.
    idle_arm_ns: Option<u64>,
    retry_ns: u64,
    /// When the server was first found missing (None while one is attached).
    missing_since_ns: Option<u64>,
    next_check_ns: u64,
    last_missing_log_ns: u64,
    counters: DriverCounters,
    events: Vec<DriverEvent>,
}

fn local_result(request: &PickRequest, outcome: PickOutcome, reason: &str) -> PickResult {
    let mut r = PickResult::zeroed();
    r.format_version = FORMAT_VERSION;
    r.outcome = outcome as u32;
    r.request_id = request.request_id;
    r.track_id = request.track_id;
    r.set_reason(reason);
    r
}

impl<P> PlanningDriver<P> {
    /// `retry_ms` is `planning.pick_server_retry_ms`.
    pub fn new(session: PlanningSession, retry_ms: u64) -> Self {
        let earlier = session
            .info()
            .unsettled
            .iter()
            .map(|a| Earlier {
                attempt: a.clone(),
                must_settle: a.outcome.is_none(),
                last_wait_log_ns: None,
            })
            .collect();
        Self {
            session,
            in_flight: None,
            earlier,
            started_ns: None,
            journal_path: None,
            journal: None,
            idle_arm_ns: None,
            retry_ns: retry_ms.saturating_mul(1_000_000),
            missing_since_ns: None,
            next_check_ns: 0,
            last_missing_log_ns: 0,
            counters: DriverCounters::default(),
            events: Vec::new(),
        }
    }

    /// hwio's pick journal (`arm.pick_journal_path`); without one it reads as empty.
    pub fn with_journal(mut self, path: PathBuf) -> Self {
        self.journal_path = Some(path);
        self
    }

    pub fn session(&self) -> &PlanningSession {
        &self.session
    }

    /// Attempts left open by an earlier planning process that are not settled yet.
    pub fn open_earlier(&self) -> usize {
        self.earlier.iter().filter(|e| e.must_settle).count()
    }

    pub fn counters(&self) -> &DriverCounters {
        &self.counters
    }

    /// The request in flight, if any.
    pub fn in_flight(&self) -> Option<&PickRequest> {
        self.in_flight.as_ref().map(|f| &f.request)
    }

    /// Events since the last call.
    pub fn take_events(&mut self) -> Vec<DriverEvent> {
        std::mem::take(&mut self.events)
    }

    fn input_error(&mut self, e: SessionError) -> Result<(), SessionError> {
        match e {
            SessionError::Input(PlannerError::Rejected { what, reason }) => {
                self.events.push(DriverEvent::Rejected { what, reason });
                Ok(())
            }
            SessionError::Input(other) => {
                self.events.push(DriverEvent::Unexpected(other.to_string()));
                Ok(())
            }
            fatal @ SessionError::Log(_) => Err(fatal),
        }
    }

    pub fn on_arm_state(&mut self, s: &ArmState) -> Result<(), SessionError> {
        if s.validate().is_ok() && s.pick_request_id == 0 && s.flags & ARM_FLAG_PICK_IN_PROGRESS == 0 {
            self.idle_arm_ns = Some(self.idle_arm_ns.map_or(s.time_ns, |t| t.max(s.time_ns)));
        }
        match self.session.on_arm_state(s) {
            Ok(()) => Ok(()),
            Err(e) => self.input_error(e),
        }
    }

    /// Whether a pick server is attached; checks at most once per retry period while it is
    /// missing.
    fn server_ready(&mut self, link: &impl PickLink<Pending = P>, now_ns: u64) -> bool {
        if self.missing_since_ns.is_some() && now_ns < self.next_check_ns {
            return false;
        }
        if link.server_count() > 0 {
            if let Some(since) = self.missing_since_ns.take() {
                self.events.push(DriverEvent::ServerBack {
                    missing_for_ns: now_ns.saturating_sub(since),
                });
            }
            return true;
        }
        self.counters.server_missing_checks += 1;
        self.server_lost(now_ns);
        false
    }

    fn server_lost(&mut self, now_ns: u64) {
        self.next_check_ns = now_ns.saturating_add(self.retry_ns);
        let first = self.missing_since_ns.is_none();
        let since_ns = *self.missing_since_ns.get_or_insert(now_ns);
        if first || now_ns.saturating_sub(self.last_missing_log_ns) >= STILL_MISSING_LOG_NS {
            self.last_missing_log_ns = now_ns;
            self.events.push(DriverEvent::ServerMissing {
                since_ns,
                retry_ms: self.retry_ns / 1_000_000,
                first,
            });
        }
    }

    /// Feeds a track list; may send a pick through `link`.
    pub fn on_track_list(
        &mut self,
        link: &mut impl PickLink<Pending = P>,
        list: &TrackList,
        now_ns: u64,
    ) -> Result<(), SessionError> {
        if let Err(reason) = list.validate() {
            self.events.push(DriverEvent::Rejected {
                what: "track list",
                reason,
            });
            return Ok(());
        }
        // Nothing new before the picks an earlier planning left open are settled: their fruit
        // may still be on the plant, or in the basket.
        if self.open_earlier() > 0 {
            return Ok(());
        }
        // Only an idle planner can pick; it waits for a server before it looks at the list, so
        // that a missing hwio neither burns retries nor lets the task "complete" unpicked.
        if self.session.planner().state() == PlannerState::Idle && !self.server_ready(link, now_ns) {
            return Ok(());
        }
        let step = match self.session.on_track_list(list, now_ns) {
            Ok(s) => s,
            Err(e) => return self.input_error(e),
        };
        match step {
            SessionStep::Wait(_) => Ok(()),
            SessionStep::Completed => {
                self.events.push(DriverEvent::Completed);
                Ok(())
            }
            SessionStep::SendPick(request) => self.send(link, request, now_ns),
        }
    }

    fn send(
        &mut self,
        link: &mut impl PickLink<Pending = P>,
        request: PickRequest,
        now_ns: u64,
    ) -> Result<(), SessionError> {
        let failure = match link.send(&request) {
            Ok(p) if link.receivers(&p) > 0 => {
                self.counters.picks_sent += 1;
                self.in_flight = Some(InFlight {
                    request,
                    pending: Some(p),
                    lost_since_ns: now_ns,
                    last_wait_log_ns: None,
                });
                self.events.push(DriverEvent::Sent(request));
                return Ok(());
            }
            Ok(_) => {
                // The server went away between the check and the send.
                self.server_lost(now_ns);
                "not delivered: no hwio pick server received the request".to_string()
            }
            Err(e) => format!("not sent: {e}"),
        };
        // Nothing moved: the attempt (already logged) ends as refused, like hwio refusing it.
        self.settle(&local_result(&request, PickOutcome::Refused, &failure), now_ns)
    }

    fn settle(&mut self, r: &PickResult, now_ns: u64) -> Result<(), SessionError> {
        match self.session.on_pick_result(r, now_ns) {
            Ok(s) => {
                self.in_flight = None;
                self.counters.outcomes_committed += 1;
                self.events.push(DriverEvent::Settled(s));
                Ok(())
            }
            Err(e) => self.input_error(e),
        }
    }

    /// The journal, read again when the last read is older than [`JOURNAL_READ_NS`].
    fn journal_now(&mut self, now_ns: u64) -> Result<&JournalView, &str> {
        let fresh = self
            .journal
            .as_ref()
            .is_some_and(|(at, _)| now_ns.saturating_sub(*at) < JOURNAL_READ_NS);
        if !fresh {
            let read = match &self.journal_path {
                Some(p) => JournalView::read(p).map_err(|e| format!("{}: {e}", p.display())),
                None => Ok(JournalView::default()),
            };
            self.journal = Some((now_ns, read));
        }
        match &self.journal {
            Some((_, Ok(j))) => Ok(j),
            Some((_, Err(e))) => Err(e.as_str()),
            None => Err("not read"),
        }
    }

    fn wait_event(&mut self, request_id: u64, why: String, last_log: &mut Option<u64>, now_ns: u64) {
        if last_log.is_none_or(|t| now_ns.saturating_sub(t) >= STILL_WAITING_LOG_NS) {
            *last_log = Some(now_ns);
            self.events.push(DriverEvent::AwaitingJournal { request_id, why });
        }
    }

    /// Settles what an earlier planning process left open, from the journal.
    fn settle_earlier_attempts(&mut self, now_ns: u64) -> Result<(), SessionError> {
        if self.earlier.is_empty() {
            return Ok(());
        }
        let since = *self.started_ns.get_or_insert(now_ns);
        let give_up = self.session.planner().settings().pick_result_timeout_ns;
        let idle = self.idle_arm_ns;
        let mut earlier = std::mem::take(&mut self.earlier);
        let mut result = Ok(());
        earlier.retain_mut(|e| {
            if result.is_err() {
                return true;
            }
            let id = e.attempt.request_id;
            let v = verdict(self.journal_now(now_ns), id, since, idle, now_ns, give_up);
            match v {
                Verdict::Settle {
                    outcome,
                    reason,
                    phase_duration_ns,
                } if e.must_settle || outcome != PickOutcome::Unknown && outcome != PickOutcome::Refused => {
                    match self
                        .session
                        .settle_earlier(&e.attempt, outcome, reason, phase_duration_ns, now_ns)
                    {
                        Ok(s) => {
                            self.counters.outcomes_committed += 1;
                            self.events.push(DriverEvent::Settled(s));
                            false
                        }
                        Err(err) => {
                            result = Err(err);
                            true
                        }
                    }
                }
                // An `unknown` attempt keeps its verdict unless the journal has the end.
                Verdict::Settle { .. } => false,
                Verdict::Wait(_) if !e.must_settle => true,
                Verdict::Wait(why) => {
                    let mut last = e.last_wait_log_ns;
                    self.wait_event(id, why, &mut last, now_ns);
                    e.last_wait_log_ns = last;
                    true
                }
            }
        });
        // `unknown` ones are looked at once (at start) and then left as they are.
        earlier.retain(|e| e.must_settle);
        self.earlier = earlier;
        result
    }

    /// Polls the pick in flight and its deadline, and settles what waits on the journal. Call
    /// every loop iteration.
    pub fn poll(&mut self, link: &mut impl PickLink<Pending = P>, now_ns: u64) -> Result<(), SessionError> {
        self.settle_earlier_attempts(now_ns)?;
        if let Some(mut f) = self.in_flight.take() {
            let request = f.request;
            if let Some(pending) = &f.pending {
                let mut response = link.receive(pending);
                let mut lost = None;
                if matches!(response, Ok(None)) && !link.is_connected(pending) {
                    // Look once more: the server may have answered and let go in between.
                    response = link.receive(pending);
                    if matches!(response, Ok(None)) {
                        self.counters.picks_lost += 1;
                        self.server_lost(now_ns);
                        lost = Some("hwio's pick server went away before the result".to_string());
                    }
                }
                match response {
                    Ok(Some(r)) if r.request_id != request.request_id => {
                        self.events.push(DriverEvent::Unexpected(format!(
                            "result for request {} while {} is in flight",
                            PickId(r.request_id),
                            PickId(request.request_id)
                        )));
                    }
                    Ok(Some(r)) => match r.validate() {
                        Ok(()) => return self.settle(&r, now_ns),
                        Err(reason) => {
                            // hwio's answer to this very request, unreadable: its journal
                            // has the end.
                            self.events.push(DriverEvent::Rejected {
                                what: "pick result",
                                reason,
                            });
                            self.counters.picks_lost += 1;
                            lost = Some(format!("unreadable pick result ({})", reason.as_str()));
                        }
                    },
                    Ok(None) => {}
                    Err(e) => self
                        .events
                        .push(DriverEvent::Unexpected(format!("pick response: {e}"))),
                }
                if let Some(why) = lost {
                    f.pending = None;
                    f.lost_since_ns = now_ns;
                    self.events.push(DriverEvent::AwaitingJournal {
                        request_id: request.request_id,
                        why: format!("{why}: its end is read from hwio's pick journal"),
                    });
                    f.last_wait_log_ns = Some(now_ns);
                }
            }
            let deadline_passed = matches!(
                self.session.planner().state(),
                PlannerState::PickOutstanding { sent_ns, .. }
                    if now_ns.saturating_sub(sent_ns) >= self.session.planner().settings().pick_result_timeout_ns
            );
            // A pick open in hwio's journal is being finished: the deadline does not make it
            // `unknown` (settle.rs).
            let open_in_journal = (f.pending.is_none() || deadline_passed)
                && self
                    .journal_now(now_ns)
                    .ok()
                    .and_then(|j| j.get(request.request_id))
                    .is_some_and(|p| p.finished.is_none());
            if f.pending.is_none() || deadline_passed {
                // The planner's own deadline decides `unknown`; the journal decides the rest.
                let idle = self.idle_arm_ns;
                match verdict(
                    self.journal_now(now_ns),
                    request.request_id,
                    f.lost_since_ns,
                    idle,
                    now_ns,
                    u64::MAX,
                ) {
                    Verdict::Settle {
                        outcome,
                        reason,
                        phase_duration_ns,
                    } if f.pending.is_none() || outcome != PickOutcome::Refused => {
                        let mut r = local_result(&request, outcome, &reason);
                        r.phase_duration_ns = phase_duration_ns;
                        return self.settle(&r, now_ns);
                    }
                    Verdict::Settle { .. } => {}
                    Verdict::Wait(why) => {
                        if f.pending.is_none() || open_in_journal {
                            let mut last = f.last_wait_log_ns;
                            self.wait_event(request.request_id, why, &mut last, now_ns);
                            f.last_wait_log_ns = last;
                        }
                    }
                }
            }
            self.in_flight = Some(f);
            if open_in_journal {
                return Ok(());
            }
        }
        if let Some(s) = self.session.on_tick(now_ns)? {
            // Timed out; a late response to it is dropped with the pending request.
            self.in_flight = None;
            self.counters.outcomes_committed += 1;
            self.events.push(DriverEvent::Settled(s));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::harvest_log::HarvestLog;
    use crate::testkit::*;
    use pepper_hwio::journal::PickJournal;
    use pepper_shared_types::{PickPhase, PICK_PHASES_TIMED};
    use std::cell::RefCell;
    use std::collections::VecDeque;
    use std::rc::Rc;

    /// A fake pick service: requests are recorded; responses and server presence are scripted.
    #[derive(Default)]
    struct FakeLink {
        servers: usize,
        sent: Vec<PickRequest>,
        /// Responses per request id.
        responses: Rc<RefCell<std::collections::HashMap<u64, VecDeque<PickResult>>>>,
        disconnected: Rc<RefCell<Vec<u64>>>,
        fail_send: bool,
    }

    impl PickLink for FakeLink {
        type Pending = (u64, usize);
        fn server_count(&self) -> usize {
            self.servers
        }
        fn send(&mut self, r: &PickRequest) -> Result<(u64, usize), String> {
            if self.fail_send {
                return Err("exceeds max active requests".into());
            }
            self.sent.push(*r);
            Ok((r.request_id, self.servers))
        }
        fn receivers(&self, p: &(u64, usize)) -> usize {
            p.1
        }
        fn receive(&mut self, p: &(u64, usize)) -> Result<Option<PickResult>, String> {
            Ok(self
                .responses
                .borrow_mut()
                .get_mut(&p.0)
                .and_then(VecDeque::pop_front))
        }
        fn is_connected(&self, p: &(u64, usize)) -> bool {
            !self.disconnected.borrow().contains(&p.0)
        }
    }

    impl FakeLink {
        fn answer(&self, req: &PickRequest, outcome: PickOutcome) {
            self.responses
                .borrow_mut()
                .entry(req.request_id)
                .or_default()
                .push_back(pick_result(req, outcome, "fake"));
        }
    }

    const FRAME_NS: u64 = 33_000_000;

    struct Rig {
        driver: PlanningDriver<(u64, usize)>,
        link: FakeLink,
        now: u64,
        seq: u64,
        /// hwio's pick journal, written by the test in hwio's place.
        journal: PickJournal,
        dir: tempfile::TempDir,
    }

    fn start_driver(dir: &std::path::Path, mode: RunMode) -> PlanningDriver<(u64, usize)> {
        let log = HarvestLog::open(&dir.join("h.sqlite")).unwrap();
        let mut s = settings();
        s.aborted_retries = 0;
        s.pick_result_timeout_ns = 5_000_000_000;
        let session = PlanningSession::start(log, s, mode, "test").unwrap();
        PlanningDriver::new(session, 1_000).with_journal(dir.join("pick-journal.jsonl"))
    }

    impl Rig {
        fn new(servers: usize) -> Self {
            let dir = tempfile::tempdir().unwrap();
            Self {
                driver: start_driver(dir.path(), RunMode::New),
                link: FakeLink {
                    servers,
                    ..Default::default()
                },
                now: 1_000_000_000,
                seq: 0,
                journal: PickJournal::open(&dir.path().join("pick-journal.jsonl")).unwrap(),
                dir,
            }
        }

        /// hwio took `req` and got as far as a fruit in the jaws.
        fn journal_holding(&mut self, req: &PickRequest) {
            self.journal
                .accepted(req.request_id, req.track_id, req.target_base_mm)
                .unwrap();
            self.journal.phase(req.request_id, PickPhase::CutAndGrip).unwrap();
            self.journal.jaws(req.request_id, true).unwrap();
        }

        fn journal_end(&mut self, req: &PickRequest, outcome: PickOutcome, why: &str) {
            self.journal
                .finished(req.request_id, outcome, why, [2_000_000; PICK_PHASES_TIMED])
                .unwrap();
        }

        /// Frames until an outcome is committed (or `n` frames pass); the events seen.
        fn frames_until_settled(&mut self, fruits: &[(u64, [f64; 3])], n: usize) -> Vec<DriverEvent> {
            let mut all = Vec::new();
            for _ in 0..n {
                let ev = self.frame(fruits);
                let done = ev.iter().any(|e| matches!(e, DriverEvent::Settled(_)));
                all.extend(ev);
                if done {
                    break;
                }
            }
            all
        }

        /// One frame at home with the given fruits (camera frame), then a poll.
        fn frame(&mut self, fruits: &[(u64, [f64; 3])]) -> Vec<DriverEvent> {
            self.now += FRAME_NS;
            self.seq += 1;
            self.driver.on_arm_state(&home_state(self.now)).unwrap();
            let tracks: Vec<_> = fruits.iter().map(|(id, p)| track(*id, *p, true)).collect();
            let l = track_list(self.seq, self.now, &tracks);
            self.driver
                .on_track_list(&mut self.link, &l, self.now + 1)
                .unwrap();
            self.driver.poll(&mut self.link, self.now + 2).unwrap();
            self.driver.take_events()
        }

        fn outcomes(&self) -> Vec<(u64, String, String)> {
            let log = self.driver.session().log();
            log.attempts(self.driver.session().run_id())
                .unwrap()
                .into_iter()
                .map(|a| {
                    (
                        a.track_id,
                        a.outcome.unwrap_or_default(),
                        a.reason.unwrap_or_default(),
                    )
                })
                .collect()
        }
    }

    const FRUITS: [(u64, [f64; 3]); 3] = [
        (1, [0.0, 0.0, 500.0]),
        (2, [60.0, 0.0, 400.0]),
        (3, [-60.0, 0.0, 450.0]),
    ];

    #[test]
    fn picks_one_at_a_time_in_depth_order_and_commits_each_outcome() {
        let mut rig = Rig::new(1);
        let mut on_plant: Vec<_> = FRUITS.to_vec();
        for _ in 0..200 {
            let ev = rig.frame(&on_plant);
            if ev.contains(&DriverEvent::Completed) {
                break;
            }
            if let Some(req) = rig.driver.in_flight().copied() {
                assert_eq!(rig.link.sent.len() as u64, rig.driver.counters().picks_sent);
                // While it is in flight, frames bring no second request.
                rig.frame(&on_plant);
                assert_eq!(rig.link.sent.last(), Some(&req));
                rig.link.answer(&req, PickOutcome::Success);
                on_plant.retain(|(id, _)| *id != req.track_id);
            }
        }
        let ids: Vec<u64> = rig.link.sent.iter().map(|r| r.track_id).collect();
        assert_eq!(ids, vec![2, 3, 1], "nearest camera depth first");
        let outcomes = rig.outcomes();
        assert!(outcomes.iter().all(|(_, o, _)| o == "success"), "{outcomes:?}");
        assert!(rig.driver.session().planner().is_complete());
        assert_eq!(rig.driver.counters().outcomes_committed, 3);
    }

    #[test]
    fn a_missing_server_holds_planning_and_is_logged_once() {
        let mut rig = Rig::new(0);
        let mut missing = 0;
        for _ in 0..100 {
            for e in rig.frame(&FRUITS) {
                if let DriverEvent::ServerMissing { first, retry_ms, .. } = e {
                    assert_eq!(retry_ms, 1_000);
                    missing += 1;
                    assert!(first || missing > 1);
                }
            }
        }
        assert_eq!(missing, 1, "one line, not one per frame");
        assert!(rig.link.sent.is_empty());
        assert!(
            !rig.driver.session().planner().is_complete(),
            "no completion without hwio"
        );
        // 100 frames of 33 ms with a 1 s retry period: a handful of checks, not 100.
        assert!(rig.driver.counters().server_missing_checks <= 5);
        rig.link.servers = 1;
        let mut back = false;
        for _ in 0..60 {
            back |= rig
                .frame(&FRUITS)
                .iter()
                .any(|e| matches!(e, DriverEvent::ServerBack { .. }));
            if !rig.link.sent.is_empty() {
                break;
            }
        }
        assert!(back);
        assert_eq!(rig.link.sent.len(), 1);
    }

    #[test]
    fn a_server_lost_during_the_pick_is_settled_from_hwios_journal() {
        let mut rig = Rig::new(1);
        while rig.link.sent.is_empty() {
            rig.frame(&FRUITS);
        }
        let req = rig.link.sent[0];
        rig.journal_holding(&req);
        rig.link.servers = 0;
        rig.link.disconnected.borrow_mut().push(req.request_id);
        // Lost, and open in the journal: waited for, said so, never called aborted, and not
        // timed out either (the next hwio finishes it).
        let ev = rig.frames_until_settled(&FRUITS, 400);
        assert!(!ev.iter().any(|e| matches!(e, DriverEvent::Settled(_))), "{ev:?}");
        assert!(
            ev.iter()
                .any(|e| matches!(e, DriverEvent::AwaitingJournal { request_id, why }
                if *request_id == req.request_id && why.contains("holding a fruit"))),
            "{ev:?}"
        );
        assert!(rig.driver.in_flight().is_some());
        // The next hwio deposits the fruit and journals the success.
        rig.link.servers = 1;
        rig.journal_end(
            &req,
            PickOutcome::Success,
            "in the basket (recovered after: hwio restarted)",
        );
        let ev = rig.frames_until_settled(&FRUITS, 10);
        assert!(
            ev.iter()
                .any(|e| matches!(e, DriverEvent::Settled(s) if s.outcome == PickOutcome::Success)),
            "{ev:?}"
        );
        assert_eq!(rig.outcomes()[0].1, "success");
        assert!(rig.outcomes()[0].2.contains("recovered after"));
        let log = rig.driver.session().log();
        let a = &log.attempts(rig.driver.session().run_id()).unwrap()[0];
        assert_eq!(
            a.phase_ms,
            [Some(2.0); PICK_PHASES_TIMED],
            "phase times from the journal"
        );
        // The fruit is frozen: never requested again.
        let on_plant: Vec<_> = FRUITS
            .iter()
            .copied()
            .filter(|(id, _)| *id != req.track_id)
            .collect();
        for _ in 0..100 {
            rig.frame(&on_plant);
            if let Some(r) = rig.driver.in_flight().copied() {
                rig.link.answer(&r, PickOutcome::Success);
            }
        }
        let n = rig
            .link
            .sent
            .iter()
            .filter(|r| r.track_id == req.track_id)
            .count();
        assert_eq!(n, 1);
    }

    #[test]
    fn a_lost_request_hwio_never_journaled_is_refused_once_hwio_is_seen_idle() {
        let mut rig = Rig::new(1);
        while rig.link.sent.is_empty() {
            rig.frame(&FRUITS);
        }
        let req = rig.link.sent[0];
        rig.link.disconnected.borrow_mut().push(req.request_id);
        // Frames bring idle arm states (hwio read its queue and never took the request).
        let ev = rig.frames_until_settled(&FRUITS, 100);
        assert!(
            ev.iter()
                .any(|e| matches!(e, DriverEvent::Settled(s) if s.outcome == PickOutcome::Refused)),
            "{ev:?}"
        );
        assert_eq!(rig.outcomes()[0].2, crate::settle::NEVER_REACHED_HWIO);
    }

    #[test]
    fn attempts_an_earlier_planning_left_open_are_settled_before_anything_is_picked() {
        let mut rig = Rig::new(1);
        while rig.link.sent.is_empty() {
            rig.frame(&FRUITS);
        }
        let req = rig.link.sent[0];
        rig.journal_holding(&req);
        // Planning dies with the pick in flight; hwio finishes it meanwhile.
        rig.driver = start_driver(rig.dir.path(), RunMode::ResumeLatest);
        assert_eq!(rig.driver.open_earlier(), 1);
        let sent_before = rig.link.sent.len();
        for _ in 0..30 {
            rig.frame(&FRUITS);
        }
        assert_eq!(
            rig.link.sent.len(),
            sent_before,
            "nothing new while the old pick is open"
        );
        assert_eq!(rig.driver.open_earlier(), 1);
        rig.journal_end(&req, PickOutcome::Success, "in the basket");
        let ev = rig.frames_until_settled(&FRUITS, 10);
        assert!(
            ev.iter().any(|e| matches!(e, DriverEvent::Settled(s)
                if s.request_id == req.request_id && s.outcome == PickOutcome::Success)),
            "{ev:?}"
        );
        assert_eq!(rig.driver.open_earlier(), 0);
        // Then picking goes on, without the picked fruit.
        for _ in 0..10 {
            rig.frame(&FRUITS);
        }
        let next = rig.link.sent[sent_before..].first().expect("picking resumed");
        assert_ne!(next.track_id, req.track_id);
    }

    #[test]
    fn an_answer_then_disconnect_is_not_mistaken_for_a_loss() {
        let mut rig = Rig::new(1);
        while rig.link.sent.is_empty() {
            rig.frame(&FRUITS);
        }
        let req = rig.link.sent[0];
        rig.link.answer(&req, PickOutcome::Failed);
        rig.link.disconnected.borrow_mut().push(req.request_id);
        rig.frame(&FRUITS);
        assert_eq!(rig.outcomes()[0].1, "failed");
        assert_eq!(rig.driver.counters().picks_lost, 0);
    }

    #[test]
    fn garbage_results_wrong_ids_and_send_failures_are_handled() {
        let mut rig = Rig::new(1);
        while rig.link.sent.is_empty() {
            rig.frame(&FRUITS);
        }
        let req = rig.link.sent[0];
        // A result for another request is ignored, the pick stays in flight.
        let mut other = pick_result(&req, PickOutcome::Success, "x");
        other.request_id ^= 0xff;
        rig.link
            .responses
            .borrow_mut()
            .entry(req.request_id)
            .or_default()
            .push_back(other);
        let ev = rig.frame(&FRUITS);
        assert!(
            ev.iter().any(|e| matches!(e, DriverEvent::Unexpected(_))),
            "{ev:?}"
        );
        assert!(rig.driver.in_flight().is_some());
        // An unreadable answer to this request: rejected, and the end read from the journal.
        rig.journal_holding(&req);
        rig.journal_end(&req, PickOutcome::Failed, "missed the peduncle");
        let mut bad = pick_result(&req, PickOutcome::Success, "x");
        bad.outcome = 77;
        rig.link
            .responses
            .borrow_mut()
            .entry(req.request_id)
            .or_default()
            .push_back(bad);
        let ev = rig.frame(&FRUITS);
        assert!(ev.contains(&DriverEvent::Rejected {
            what: "pick result",
            reason: RejectReason::UnknownEnumValue
        }));
        rig.frames_until_settled(&FRUITS, 10);
        assert_eq!(rig.outcomes()[0].1, "failed");
        assert_eq!(rig.outcomes()[0].2, "missed the peduncle");
        // A send that fails ends the attempt as refused, and nothing is in flight.
        rig.link.fail_send = true;
        let mut refused = false;
        for _ in 0..60 {
            rig.frame(&FRUITS);
            refused |= rig
                .outcomes()
                .iter()
                .any(|(_, o, why)| o == "refused" && why.contains("not sent"));
            if refused {
                break;
            }
        }
        assert!(refused, "{:?}", rig.outcomes());
        assert!(rig.driver.in_flight().is_none());
        // A bad track list is rejected, not fatal.
        let bad = TrackList {
            format_version: 0,
            ..Default::default()
        };
        rig.driver.on_track_list(&mut rig.link, &bad, rig.now).unwrap();
        assert!(rig.driver.take_events().contains(&DriverEvent::Rejected {
            what: "track list",
            reason: RejectReason::WrongFormatVersion
        }));
    }

    #[test]
    fn run_mode_resumes_open_runs_and_restarts() {
        let run = |ended: Option<i64>| RunInfo {
            run_id: 1,
            started_unix_ms: 0,
            ended_unix_ms: ended,
            end_reason: ended.map(|_| "complete".to_string()),
            pick_order: "depth_first".into(),
            planning_starts: 1,
            config_snapshot: String::new(),
        };
        let open = run(None);
        let done = run(Some(5));
        assert_eq!(choose_run_mode(false, 0, None), RunMode::New);
        assert_eq!(choose_run_mode(false, 0, Some(&open)), RunMode::ResumeLatest);
        assert_eq!(choose_run_mode(false, 0, Some(&done)), RunMode::New);
        assert_eq!(choose_run_mode(false, 3, Some(&done)), RunMode::ResumeLatest);
        assert_eq!(choose_run_mode(true, 3, Some(&open)), RunMode::New);
    }

    #[test]
    fn a_pick_without_result_times_out_as_unknown_unless_hwio_journaled_it() {
        let mut rig = Rig::new(1);
        while rig.link.sent.is_empty() {
            rig.frame(&FRUITS);
        }
        rig.now += 6_000_000_000;
        rig.frame(&FRUITS);
        let o = rig.outcomes();
        assert_eq!(o[0].1, "unknown", "nobody can tell: never `aborted`");
        assert!(o[0].2.contains("no pick result within"), "{o:?}");
        assert!(rig.driver.in_flight().is_none());
        // A pick open in the journal at the deadline is waited for instead.
        let mut rig = Rig::new(1);
        while rig.link.sent.is_empty() {
            rig.frame(&FRUITS);
        }
        let req = rig.link.sent[0];
        rig.journal_holding(&req);
        rig.now += 6_000_000_000;
        let ev = rig.frames_until_settled(&FRUITS, 5);
        assert!(!ev.iter().any(|e| matches!(e, DriverEvent::Settled(_))), "{ev:?}");
        rig.journal_end(&req, PickOutcome::Success, "in the basket");
        rig.frames_until_settled(&FRUITS, 10);
        assert_eq!(rig.outcomes()[0].1, "success");
    }
}
