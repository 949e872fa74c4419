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
use crate::planner::{PlannerError, PlannerState, Settlement, UnreachableTarget};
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
    /// A target out of the arm's reach: frozen in the harvest log, never requested.
    Unreachable(UnreachableTarget),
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
        let step = self.session.on_track_list(list, now_ns);
        for reason in self.session.take_rejected_tracks() {
            self.events.push(DriverEvent::Rejected {
                what: "track",
                reason,
            });
        }
        let step = match step {
            Ok(s) => s,
            Err(e) => return self.input_error(e),
        };
        for u in self.session.take_unreachable() {
            self.events.push(DriverEvent::Unreachable(u));
        }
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
mod tests;
