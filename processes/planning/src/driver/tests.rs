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
    // A send that fails ends the attempt as refused, and nothing is in flight. (Failing
    // from before the settlement: the next pick may go out in the same frame.)
    rig.link.fail_send = true;
    rig.frames_until_settled(&FRUITS, 10);
    assert_eq!(rig.outcomes()[0].1, "failed");
    assert_eq!(rig.outcomes()[0].2, "missed the peduncle");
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
