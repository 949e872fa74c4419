//! The body of the `pepper-planning` loop without the IPC ports: it holds the one pick in flight,
//! watches for a missing or lost hwio pick server, turns every way a pick can end (result,
//! malformed result, lost server, timeout) into one committed outcome, and reports what happened
//! as events for the process to log and count.
//!
//! The pick service is behind [`PickLink`] so that these rules are unit-tested here with a fake
//! link; `main.rs` implements it over `RequestClient<PickRequest, PickResult>`.

use crate::harvest_log::{RunInfo, RunMode};
use crate::planner::{PlannerError, PlannerState, Settlement, UnreachableTarget};
use crate::session::{PlanningSession, SessionError, SessionStep};
use bytemuck::Zeroable;
use pepper_shared_types::{
    ArmState, PickOutcome, PickRequest, PickResult, RejectReason, TrackList, FORMAT_VERSION,
};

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

/// Planning session + the pick in flight.
pub struct PlanningDriver<P> {
    session: PlanningSession,
    in_flight: Option<(PickRequest, P)>,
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
        Self {
            session,
            in_flight: None,
            retry_ns: retry_ms.saturating_mul(1_000_000),
            missing_since_ns: None,
            next_check_ns: 0,
            last_missing_log_ns: 0,
            counters: DriverCounters::default(),
            events: Vec::new(),
        }
    }

    pub fn session(&self) -> &PlanningSession {
        &self.session
    }

    pub fn counters(&self) -> &DriverCounters {
        &self.counters
    }

    /// The request in flight, if any.
    pub fn in_flight(&self) -> Option<&PickRequest> {
        self.in_flight.as_ref().map(|(r, _)| r)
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
        // Only an idle planner can pick; it waits for a server before it looks at the list, so
        // that a missing hwio neither burns retries nor lets the task "complete" unpicked.
        if self.session.planner().state() == PlannerState::Idle && !self.server_ready(link, now_ns) {
            return Ok(());
        }
        let step = match self.session.on_track_list(list, now_ns) {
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
                self.in_flight = Some((request, p));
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

    /// Polls the pick in flight and its deadline. Call every loop iteration.
    pub fn poll(&mut self, link: &mut impl PickLink<Pending = P>, now_ns: u64) -> Result<(), SessionError> {
        if let Some((request, pending)) = &self.in_flight {
            let request = *request;
            let mut response = link.receive(pending);
            if matches!(response, Ok(None)) && !link.is_connected(pending) {
                // Look once more: the server may have answered and let go in between.
                response = link.receive(pending);
                if matches!(response, Ok(None)) {
                    self.counters.picks_lost += 1;
                    self.server_lost(now_ns);
                    let r = local_result(
                        &request,
                        PickOutcome::Aborted,
                        "hwio pick server went away before the result",
                    );
                    return self.settle(&r, now_ns);
                }
            }
            match response {
                Ok(Some(r)) if r.request_id != request.request_id => {
                    self.events.push(DriverEvent::Unexpected(format!(
                        "result for request {:#x} while {:#x} is in flight",
                        r.request_id, request.request_id
                    )));
                }
                Ok(Some(r)) => match r.validate() {
                    Ok(()) => return self.settle(&r, now_ns),
                    Err(reason) => {
                        // hwio's answer to this very request, unreadable: the pick's end is
                        // unknown, which is what aborted means.
                        self.events.push(DriverEvent::Rejected {
                            what: "pick result",
                            reason,
                        });
                        self.counters.picks_lost += 1;
                        let why = format!("unreadable pick result ({})", reason.as_str());
                        return self.settle(&local_result(&request, PickOutcome::Aborted, &why), now_ns);
                    }
                },
                Ok(None) => {}
                Err(e) => self
                    .events
                    .push(DriverEvent::Unexpected(format!("pick response: {e}"))),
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
        _dir: tempfile::TempDir,
    }

    impl Rig {
        fn new(servers: usize) -> Self {
            let dir = tempfile::tempdir().unwrap();
            let log = HarvestLog::open(&dir.path().join("h.sqlite")).unwrap();
            let mut s = settings();
            s.aborted_retries = 0;
            s.pick_result_timeout_ns = 5_000_000_000;
            let session = PlanningSession::start(log, s, RunMode::New, "test").unwrap();
            Self {
                driver: PlanningDriver::new(session, 1_000),
                link: FakeLink {
                    servers,
                    ..Default::default()
                },
                now: 1_000_000_000,
                seq: 0,
                _dir: dir,
            }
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
    fn a_server_lost_during_the_pick_settles_it_as_aborted() {
        let mut rig = Rig::new(1);
        while rig.link.sent.is_empty() {
            rig.frame(&FRUITS);
        }
        let req = rig.link.sent[0];
        rig.link.servers = 0;
        rig.link.disconnected.borrow_mut().push(req.request_id);
        let ev = rig.frame(&FRUITS);
        assert!(
            ev.iter()
                .any(|e| matches!(e, DriverEvent::Settled(s) if s.outcome == PickOutcome::Aborted)),
            "{ev:?}"
        );
        assert!(ev.iter().any(|e| matches!(e, DriverEvent::ServerMissing { .. })));
        assert_eq!(rig.outcomes()[0].1, "aborted");
        assert!(rig.outcomes()[0].2.contains("went away"));
        // With no retries the fruit is frozen: it is never requested again.
        rig.link.servers = 1;
        for _ in 0..100 {
            rig.frame(&FRUITS);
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
        // An unreadable answer to this request: rejected and the pick aborted.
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
        assert_eq!(rig.outcomes()[0].1, "aborted");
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
    fn a_pick_without_result_times_out_as_aborted() {
        let mut rig = Rig::new(1);
        while rig.link.sent.is_empty() {
            rig.frame(&FRUITS);
        }
        rig.now += 6_000_000_000;
        rig.frame(&FRUITS);
        let o = rig.outcomes();
        assert_eq!(o[0].1, "aborted");
        assert!(o[0].2.contains("no pick result within"), "{o:?}");
        assert!(rig.driver.in_flight().is_none());
    }
}
