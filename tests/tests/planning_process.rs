//! The real `pepper-planning` binary against a scripted world: this test publishes track lists
//! and arm states over iceoryx2 (a publisher thread) and plays hwio's pick server itself.
//!
//! Needs `cargo build -p pepper-planning -p pepper-supervisor --bins` first.

use nix::sys::signal::Signal;
use pepper_hwio::journal::PickJournal;
use pepper_planning::harvest_log::HarvestLog;
use pepper_planning::pose;
use pepper_shared_types::ipc::{create_named_node, MessagePublisher, RequestServer};
use pepper_shared_types::time::monotonic_ns;
use pepper_shared_types::*;
use pepper_test_fixture::{
    empty_track_list, fresh_temp_dir, stable_track, unique_namespace, write_config_in, Spawned, GENEROUS,
    READY_ARM_FLAGS,
};
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

const READY: u32 = READY_ARM_FLAGS;

#[derive(Debug, Clone, Copy, PartialEq)]
enum Fate {
    Success,
    Failed,
    /// planning is SIGKILLed while this pick is in flight; the fruit stays on the plant.
    KillPlanning,
}

#[derive(Debug, Clone, Copy)]
struct Fruit {
    name: char,
    camera_mm: [f64; 3],
    fate: Fate,
}

/// What the publisher thread shows planning.
#[derive(Debug, Default)]
struct World {
    /// (fruit index, camera point) of the fruits still on the plant.
    on_plant: Vec<(usize, [f64; 3])>,
    /// The arm is away on a pick.
    in_motion: bool,
    /// Tracking epoch: the high bits of every track id (a tracking restart renumbers tracks).
    epoch: u64,
    /// Publish one malformed track list next.
    send_garbage: bool,
}

fn fruit(name: char, camera_mm: [f64; 3], fate: Fate) -> Fruit {
    Fruit {
        name,
        camera_mm,
        fate,
    }
}

/// Every fruit on the plant, tracking in epoch 1.
fn world_of(fruits: &[Fruit]) -> Arc<Mutex<World>> {
    Arc::new(Mutex::new(World {
        on_plant: fruits.iter().enumerate().map(|(i, f)| (i, f.camera_mm)).collect(),
        epoch: 1,
        ..Default::default()
    }))
}

fn config(test: &str, ns: &str) -> (PathBuf, PathBuf) {
    // The log's directory does not exist yet: planning creates it (owner-only).
    let dir = fresh_temp_dir(test).join("db");
    let db = dir.join("harvest.sqlite");
    let toml = format!(
        "[ipc]\nnamespace = \"{ns}\"\n\n[planning]\nharvest_log_path = \"{}\"\naborted_retries = 0\n\
         pick_server_retry_ms = 100\nframes_without_targets_to_finish = 20\n",
        db.display()
    );
    (write_config_in(dir.parent().expect("the test's dir"), &toml), db)
}

fn home() -> [f64; 6] {
    pepper_config::Config::default().arm.initial_pose
}

/// Where a camera-frame point is in the base frame with the arm at home (the test's truth).
fn base_of(camera_mm: &[f64; 3]) -> [f64; 3] {
    let cfg = pepper_config::Config::default();
    let base_T_tool = pose::fr5_pose_to_isometry(&cfg.arm.initial_pose).unwrap();
    let tool_T_camera = pose::isometry_from_row_major(&cfg.planning.tool_T_camera).unwrap();
    pose::transform_point(&pose::base_T_camera(&base_T_tool, &tool_T_camera), camera_mm)
}

fn arm_state(in_motion: bool) -> ArmState {
    let mut p = home();
    let (flags, phase) = if in_motion {
        p[2] += 80.0;
        (
            READY | ARM_FLAG_MOVING | ARM_FLAG_PICK_IN_PROGRESS,
            PickPhase::MoveToApproach,
        )
    } else {
        (READY, PickPhase::Idle)
    };
    let t = pose::fr5_pose_to_isometry(&p).unwrap();
    pepper_test_fixture::arm_state(monotonic_ns(), pose::isometry_to_row_major(&t), p, flags, phase)
}

fn track_list(world: &World, sequence: u64) -> TrackList {
    // No pose in the frame: planning must place it with the arm state x tool_T_camera.
    let mut l = empty_track_list(sequence, monotonic_ns(), monotonic_ns());
    if world.in_motion {
        l.frame_flags |= FRAME_FLAG_ARM_IN_MOTION;
    }
    for (i, p) in &world.on_plant {
        l.push(stable_track((world.epoch << 32) | (*i as u64 + 1), *p));
    }
    l
}

/// Publishes the world at 30 Hz (and arm states at about 100 Hz) until `stop`.
fn spawn_publisher(
    ns: String,
    world: Arc<Mutex<World>>,
    stop: Arc<AtomicBool>,
) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        ipc::init_logging();
        let node = create_named_node("planningtestworld").expect("node");
        let tracks = MessagePublisher::<TrackList>::new(&node, &tracks(&ns)).expect("tracks");
        let arm = MessagePublisher::<ArmState>::new(&node, &arm_state_service(&ns)).expect("arm");
        let mut sequence = 0u64;
        let mut tick = 0u64;
        while !stop.load(Ordering::Relaxed) {
            tick += 1;
            let (state, list) = {
                let mut w = world.lock().expect("world");
                let list = tick.is_multiple_of(3).then(|| {
                    sequence += 1;
                    let mut list = track_list(&w, sequence);
                    if std::mem::take(&mut w.send_garbage) {
                        list.format_version = 0;
                    }
                    list
                });
                (arm_state(w.in_motion), list)
            };
            arm.publish(&state).expect("arm state");
            if let Some(list) = list {
                tracks.publish(&list).expect("track list");
            }
            std::thread::sleep(Duration::from_millis(11));
        }
    })
}

fn arm_state_service(ns: &str) -> String {
    pepper_shared_types::arm_state(ns)
}

/// Starts planning; returns it with its harvest-log line (new or resumed run).
fn spawn_planning(config: &Path) -> (Spawned, String) {
    let mut p = Spawned::stage("pepper-planning", config);
    let line = p.wait_for_text("the harvest log opened", "harvest log");
    (p, line)
}

fn result(req: &PickRequest, outcome: PickOutcome, reason: &str) -> PickResult {
    let mut r: PickResult = bytemuck_zeroed();
    r.format_version = FORMAT_VERSION;
    r.outcome = outcome as u32;
    r.request_id = req.request_id;
    r.track_id = req.track_id;
    r.phase_duration_ns = [100_000_000; PICK_PHASES_TIMED];
    r.set_reason(reason);
    r
}

/// The fruit a request aims at: the base-frame target must be that fruit's true position.
fn fruit_of(fruits: &[Fruit], req: &PickRequest) -> usize {
    let (d, i) = fruits
        .iter()
        .enumerate()
        .map(|(i, f)| {
            let b = base_of(&f.camera_mm);
            let d = (0..3)
                .map(|k| (b[k] - req.target_base_mm[k]).powi(2))
                .sum::<f64>()
                .sqrt();
            (d, i)
        })
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .expect("fruits");
    assert!(d < 1.0, "request {req:?} is {d:.2} mm from the nearest fruit");
    i
}

/// (request id, outcome, reason) of every attempt of the latest run, read-only.
fn attempts(db: &Path) -> Vec<(u64, Option<String>, Option<String>)> {
    let log = HarvestLog::open_read_only(db).expect("harvest log");
    let run = log.latest_run().expect("a run");
    log.attempts(run.run_id)
        .expect("attempts")
        .into_iter()
        .map(|a| (a.request_id, a.outcome, a.reason))
        .collect()
}

/// The end the test's hwio journals for the pick planning never heard back about.
const CAME_HOME_EMPTY: &str = "stopped; the arm came home with the fruit on the plant";

#[test]
fn picks_depth_first_one_at_a_time_and_survives_sigkill() {
    let ns = unique_namespace("planproc");
    let (config, db) = config("planproc", &ns);
    let fruits = [
        fruit('A', [30.0, -20.0, 480.0], Fate::Success),
        fruit('B', [-40.0, 10.0, 400.0], Fate::Failed),
        fruit('C', [0.0, 0.0, 520.0], Fate::Success),
        fruit('D', [60.0, 30.0, 350.0], Fate::Success),
        fruit('E', [-70.0, -30.0, 440.0], Fate::KillPlanning),
    ];
    let world = world_of(&fruits);
    ipc::init_logging();
    let node = create_named_node("planningtesthwio").expect("node");
    let server = RequestServer::<PickRequest, PickResult>::new(&node, &pick(&ns)).expect("server");
    let stop = Arc::new(AtomicBool::new(false));
    let publisher = spawn_publisher(ns.clone(), world.clone(), stop.clone());

    let (mut planning, line) = spawn_planning(&config);
    assert!(line.contains("new run 1"), "{line}");
    // Planning is subscribed now (it opened its ports before the log).
    world.lock().expect("world").send_garbage = true;
    planning.wait_for("the malformed track list rejected", GENEROUS, |l| {
        l.contains("rejected track list: wrong_format_version")
    });

    let mut requested: Vec<char> = Vec::new();
    let mut sent: Vec<PickRequest> = Vec::new();
    let mut killed_request = None;
    let mut journal: Option<PickJournal> = None;
    let deadline = Instant::now() + GENEROUS * 2;
    let mut completed = false;
    while Instant::now() < deadline && !completed {
        std::thread::sleep(Duration::from_millis(20));
        let Some(active) = server.receive().expect("receive") else {
            completed = HarvestLog::open_read_only(&db)
                .and_then(|l| l.latest_run())
                .is_ok_and(|r| r.end_reason.as_deref() == Some("complete"));
            continue;
        };
        let req = *active.payload();
        req.validate().expect("a valid request");
        // Like hwio, the test journals each pick it takes (planning created the directory).
        let journal = journal.get_or_insert_with(|| {
            PickJournal::open(&db.with_file_name("pick-journal.jsonl")).expect("journal")
        });
        journal
            .accepted(req.request_id, req.track_id, req.target_base_mm)
            .expect("journal");
        // Each earlier outcome is committed before this request was chosen; this one is logged.
        let log = attempts(&db);
        for earlier in &sent {
            let row = log
                .iter()
                .find(|a| a.0 == earlier.request_id)
                .expect("earlier attempt logged");
            assert!(
                row.1.is_some(),
                "request {} sent before {} was committed",
                pepper_shared_types::PickId(req.request_id),
                pepper_shared_types::PickId(earlier.request_id)
            );
        }
        let row = log
            .iter()
            .find(|a| a.0 == req.request_id)
            .expect("request logged before it is sent");
        assert_eq!(row.1, None, "in flight");
        sent.push(req);
        let i = fruit_of(&fruits, &req);
        requested.push(fruits[i].name);
        world.lock().expect("world").in_motion = true;
        // Hold the pick a while: no second request may arrive meanwhile.
        let held = Instant::now();
        while held.elapsed() < Duration::from_millis(600) {
            assert!(
                server.receive().expect("receive").is_none(),
                "a second request while one is in flight"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
        match fruits[i].fate {
            Fate::Success | Fate::Failed => {
                let (outcome, why) = if fruits[i].fate == Fate::Success {
                    (PickOutcome::Success, "in the basket")
                } else {
                    (PickOutcome::Failed, "missed the peduncle")
                };
                {
                    let mut w = world.lock().expect("world");
                    if outcome == PickOutcome::Success {
                        w.on_plant.retain(|(j, _)| *j != i);
                    }
                    w.in_motion = false;
                }
                journal
                    .finished(req.request_id, outcome, why, [1_000_000; PICK_PHASES_TIMED])
                    .expect("journal");
                server
                    .respond(&active, &result(&req, outcome, why))
                    .expect("respond");
                drop(active);
            }
            Fate::KillPlanning => {
                planning.signal(Signal::SIGKILL);
                planning.wait_exit(GENEROUS);
                drop(active);
                killed_request = Some(req);
                {
                    // The arm comes home with the fruit still on the plant, and tracking
                    // restarts too: every track id changes.
                    let mut w = world.lock().expect("world");
                    w.in_motion = false;
                    w.epoch += 1;
                }
                // hwio's end of the pick, which planning never heard.
                journal
                    .finished(
                        req.request_id,
                        PickOutcome::Aborted,
                        CAME_HOME_EMPTY,
                        [0; PICK_PHASES_TIMED],
                    )
                    .expect("journal");
                let line;
                (planning, line) = spawn_planning(&config);
                assert!(line.contains("resumed run 1"), "{line}");
                assert!(line.contains("1 pick(s) left in flight"), "{line}");
            }
        }
    }
    assert!(completed, "the run did not complete; requested {requested:?}");
    planning.wait_for_text("the completion line", "harvest task complete");

    // Depth first (D 350, B 400, E 440, A 480, C 520 mm), each fruit once: B failed and E was
    // in flight at the SIGKILL; neither is tried again, under new track ids too.
    assert_eq!(requested, vec!['D', 'B', 'E', 'A', 'C']);
    let log = attempts(&db);
    let outcomes: Vec<_> = log.iter().map(|a| a.1.clone().unwrap_or_default()).collect();
    assert_eq!(outcomes, ["success", "failed", "aborted", "success", "success"]);
    let killed = killed_request.expect("the kill happened");
    let row = log
        .iter()
        .find(|a| a.0 == killed.request_id)
        .expect("the killed pick");
    assert_eq!(
        row.2.as_deref(),
        Some(CAME_HOME_EMPTY),
        "settled from the journal"
    );
    assert_eq!(
        std::fs::metadata(&db).expect("db").permissions().mode() & 0o777,
        0o600,
        "the harvest log is owner-only"
    );
    for side in ["harvest.sqlite-wal", "harvest.sqlite-shm"] {
        let p = db.with_file_name(side);
        if let Ok(m) = std::fs::metadata(&p) {
            assert_eq!(m.permissions().mode() & 0o777, 0o600, "{}", p.display());
        }
    }
    let dir_mode = std::fs::metadata(db.parent().expect("dir"))
        .expect("dir")
        .permissions()
        .mode();
    assert_eq!(
        dir_mode & 0o777,
        0o700,
        "the log's directory, created by planning, is owner-only"
    );
    let read = HarvestLog::open_read_only(&db).expect("log");
    assert_eq!(read.integrity_check().expect("check"), "ok");

    assert!(planning.stop_with(Signal::SIGTERM).success(), "exit 0 on SIGTERM");
    stop.store(true, Ordering::Relaxed);
    publisher.join().expect("publisher");
}

#[test]
fn a_missing_or_lost_hwio_server_holds_picking_and_the_lost_pick_is_settled_from_the_journal() {
    let ns = unique_namespace("planlost");
    let (config, db) = config("planlost", &ns);
    let fruits = [
        fruit('A', [0.0, 0.0, 420.0], Fate::Success),
        fruit('B', [50.0, 0.0, 470.0], Fate::Success),
    ];
    let world = world_of(&fruits);
    let stop = Arc::new(AtomicBool::new(false));
    let publisher = spawn_publisher(ns.clone(), world.clone(), stop.clone());
    let (mut planning, _) = spawn_planning(&config);
    planning.wait_for_text("the missing server line", "no hwio pick server");

    ipc::init_logging();
    let node = create_named_node("planningtesthwio2").expect("node");
    let receive = |server: &RequestServer<PickRequest, PickResult>| {
        let deadline = Instant::now() + GENEROUS;
        loop {
            if let Some(a) = server.receive().expect("receive") {
                return a;
            }
            assert!(Instant::now() < deadline, "no pick request");
            std::thread::sleep(Duration::from_millis(20));
        }
    };
    // The server appears: planning picks the nearest fruit.
    let server = RequestServer::<PickRequest, PickResult>::new(&node, &pick(&ns)).expect("server");
    let first = receive(&server);
    let req = *first.payload();
    assert_eq!(fruits[fruit_of(&fruits, &req)].name, 'A');
    // Like hwio, the test journals the pick it took (planning created the directory).
    let mut journal = PickJournal::open(&db.with_file_name("pick-journal.jsonl")).expect("journal");
    journal
        .accepted(req.request_id, req.track_id, req.target_base_mm)
        .expect("journal");
    // The server goes away mid-pick without answering: planning waits for the journal.
    drop(first);
    drop(server);
    planning.wait_for_text(
        "the wait on the journal",
        "its end is read from hwio's pick journal",
    );
    journal
        .finished(
            req.request_id,
            PickOutcome::Aborted,
            CAME_HOME_EMPTY,
            [0; PICK_PHASES_TIMED],
        )
        .expect("journal");
    planning.wait_for("the lost pick settled", GENEROUS, |l| {
        l.contains(&format!("pick {} ", pepper_shared_types::PickId(req.request_id)))
            && l.contains(&format!("aborted ({CAME_HOME_EMPTY})"))
    });
    planning.wait_for_text("the missing server line", "no hwio pick server");
    // It comes back: the next fruit, never the lost one again (no retries configured).
    let server = RequestServer::<PickRequest, PickResult>::new(&node, &pick(&ns)).expect("server");
    let second = receive(&server);
    let req2 = *second.payload();
    assert_eq!(fruits[fruit_of(&fruits, &req2)].name, 'B');
    server
        .respond(&second, &result(&req2, PickOutcome::Success, "in the basket"))
        .expect("respond");
    drop(second);
    planning.wait_for("the committed outcome", GENEROUS, |l| {
        l.contains(&format!("pick {}", pepper_shared_types::PickId(req2.request_id))) && l.contains("success")
    });
    let log = attempts(&db);
    assert_eq!(log.len(), 2);
    assert_eq!(log[0].1.as_deref(), Some("aborted"));
    assert_eq!(log[1].1.as_deref(), Some("success"));

    assert!(planning.stop_with(Signal::SIGTERM).success());
    stop.store(true, Ordering::Relaxed);
    publisher.join().expect("publisher");
}
