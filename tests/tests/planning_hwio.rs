//! pepper-planning and pepper-hwio together on the emulators: the FR5 controller over loopback
//! XML-RPC and its state stream, the STM32 board over a pty, and the harvest physics deciding
//! what each close does. The test plays tracking only (stable tracks of the true junctions, seen
//! from the initial pose); everything from the pick request to the harvest log is the real code.
//!
//! Needs `cargo build -p pepper-planning -p pepper-hwio -p pepper-supervisor --bins` first.

use nix::sys::signal::Signal;
use pepper_hwio::journal::JournalView;
use pepper_planning::harvest_log::HarvestLog;
use pepper_planning::pose;
use pepper_shared_types::ipc::{create_named_node, MessagePublisher};
use pepper_shared_types::time::monotonic_ns;
use pepper_shared_types::*;
use pepper_sim::emulators::{EmulatorRig, HarvestPhysics, Junction};
use pepper_test_fixture::{
    fresh_temp_dir, junction, loopback_arm_toml, start_emulators, unique_namespace, write_config_in,
    EmulatorSetup, Spawned, GENEROUS,
};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Camera-frame point of a base-frame point with the arm at the initial pose.
fn camera_of(cfg: &pepper_config::Config, base_mm: &[f64; 3]) -> [f64; 3] {
    let home = pose::fr5_pose_to_isometry(&cfg.arm.initial_pose).expect("home");
    let tool_T_camera = pose::isometry_from_row_major(&cfg.planning.tool_T_camera).expect("hand-eye");
    pose::transform_point(&pose::base_T_camera(&home, &tool_T_camera).inverse(), base_mm)
}

/// The emulators, a config for hwio and planning, and tracking's part (a publisher thread).
struct Setup {
    rig: EmulatorRig,
    junctions: Vec<Junction>,
    config: std::path::PathBuf,
    db: std::path::PathBuf,
    stop: Arc<AtomicBool>,
    publisher: std::thread::JoinHandle<()>,
}

impl Setup {
    fn start(test: &str) -> Self {
        let ns = unique_namespace(test);
        let dir = fresh_temp_dir(&format!("{test}-run"));
        let db = dir.join("harvest.sqlite");
        let device = dir.join("effector");
        let time_scale = 8.0;

        // Three junctions in front of the camera at different depths (camera Z 310, 360, 420 mm),
        // and a fourth inside the workspace box but beyond the arm's reach.
        let junctions = vec![
            junction(1, [150.0, 700.0, 420.0]),
            junction(2, [300.0, 650.0, 330.0]),
            junction(3, [220.0, 760.0, 380.0]),
            junction(4, [650.0, 720.0, 860.0]),
        ];
        // No pushes or damage (the setup's default): every well-aimed close harvests, so the
        // outcome is deterministic.
        let rig = start_emulators(&EmulatorSetup {
            time_scale,
            junctions: junctions.clone(),
            ..EmulatorSetup::at(&device)
        });
        let toml = format!("[ipc]\nnamespace = \"{ns}\"\n\n")
            + &loopback_arm_toml(rig.fr5.rpc_addr().port(), rig.fr5.state_addr().port())
            + &format!(
                "\n[effector]\ndevice = \"{}\"\n\n[sim]\ntime_scale = {time_scale}\n\n\
                 [planning]\nharvest_log_path = \"{}\"\npick_result_timeout_ms = 600000\n\n[supervisor]\nstages = [\"sim\", \"hwio\", \"planning\"]\n",
                device.display(),
                db.display()
            );
        let config = write_config_in(&dir, &toml);
        let cfg = pepper_config::load(&config).expect("valid config");

        // Tracking's part: the unharvested junctions as stable tracks, 30 times a second.
        let stop = Arc::new(AtomicBool::new(false));
        let publisher = {
            let (stop, physics, ns, cfg) = (stop.clone(), rig.physics.clone(), ns.clone(), cfg.clone());
            std::thread::spawn(move || {
                ipc::init_logging();
                let node = create_named_node("planhwiotracks").expect("node");
                let tracks = MessagePublisher::<TrackList>::new(&node, &tracks(&ns)).expect("tracks");
                let mut sequence = 0;
                while !stop.load(Ordering::Relaxed) {
                    sequence += 1;
                    let now = monotonic_ns();
                    let mut list = pepper_test_fixture::empty_track_list(sequence, now, now);
                    let left: Vec<Junction> = {
                        let p: std::sync::MutexGuard<'_, HarvestPhysics> = physics.lock().expect("physics");
                        p.field()
                            .junctions()
                            .into_iter()
                            .filter(|j| !j.harvested)
                            .collect()
                    };
                    for j in left {
                        list.push(pepper_test_fixture::stable_track(
                            (1 << 32) | j.fruit_id,
                            camera_of(&cfg, &j.position_base_mm),
                        ));
                    }
                    tracks.publish(&list).expect("publish");
                    std::thread::sleep(Duration::from_millis(33));
                }
            })
        };
        Setup {
            rig,
            junctions,
            config,
            db,
            stop,
            publisher,
        }
    }

    fn spawn(&self, binary: &str, ready: &str) -> Spawned {
        let mut p = Spawned::stage(binary, &self.config);
        p.wait_for_text(ready, ready);
        p
    }

    /// hwio's pick journal, where the config puts it.
    fn journal(&self) -> std::path::PathBuf {
        pepper_config::load(&self.config)
            .expect("config")
            .pick_journal_path()
    }

    fn finish(self) {
        self.stop.store(true, Ordering::Relaxed);
        self.publisher.join().expect("publisher");
    }
}

#[test]
fn planning_and_hwio_pick_every_reachable_fruit_depth_first_on_the_emulators() {
    let setup = Setup::start("planhwio");
    let (rig, junctions, db) = (&setup.rig, &setup.junctions, &setup.db);
    let mut hwio = setup.spawn("pepper-hwio", "ready for picks");
    let mut planning = setup.spawn("pepper-planning", "new run 1");
    let deadline = Instant::now() + GENEROUS * 2;
    let completed = loop {
        let done = HarvestLog::open_read_only(db)
            .and_then(|l| l.latest_run())
            .is_ok_and(|r| r.end_reason.as_deref() == Some("complete"));
        if done || Instant::now() > deadline {
            break done;
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    planning.drain(Duration::from_millis(200));
    hwio.drain(Duration::from_millis(200));
    assert!(completed, "the run did not complete");

    let log = HarvestLog::open_read_only(db).expect("log");
    let run = log.latest_run().expect("run");
    let attempts = log.attempts(run.run_id).expect("attempts");
    let picked: Vec<u64> = attempts.iter().map(|a| a.track_id & 0xffff_ffff).collect();
    assert_eq!(
        picked,
        vec![2, 1, 3],
        "camera depth 310, 360, 420 mm: nearest first, each once; the one out of reach never"
    );
    let frozen = log.frozen(run.run_id).expect("frozen");
    let out_of_reach: Vec<u64> = frozen
        .iter()
        .filter(|f| f.reason == "unreachable")
        .map(|f| f.track_id & 0xffff_ffff)
        .collect();
    assert_eq!(out_of_reach, vec![4], "logged once as unreachable: {frozen:?}");
    for a in &attempts {
        assert_eq!(a.outcome.as_deref(), Some("success"), "{a:?}");
        let truth = junctions[(a.track_id & 0xffff_ffff) as usize - 1].position_base_mm;
        let err = (0..3)
            .map(|k| (a.target_base_mm[k] - truth[k]).powi(2))
            .sum::<f64>()
            .sqrt();
        assert!(
            err < 0.5,
            "target {:?} is {err:.3} mm from the junction {truth:?}",
            a.target_base_mm
        );
        // The robot time of every phase came back through hwio into the log: opening is part
        // of the move to P (the defaults).
        let ms: Vec<f64> = a.phase_ms.iter().map(|p| p.expect("timed")).collect();
        assert!([0, 2, 3, 4, 5, 6, 7].iter().all(|&k| ms[k] > 0.0), "{a:?}");
        assert_eq!(ms[1], 0.0, "{a:?}");
    }
    let physics = rig.physics.lock().expect("physics");
    assert!(
        physics
            .field()
            .junctions()
            .iter()
            .all(|j| j.harvested == (j.fruit_id != 4)),
        "every reachable fruit in the basket, the other on the plant"
    );
    drop(physics);

    assert!(planning.stop_with(Signal::SIGTERM).success());
    assert!(hwio.stop_with(Signal::SIGTERM).success());
    setup.finish();
}

/// Waits until hwio's pick journal shows the first pick with a fruit in the jaws; returns its
/// request id.
fn wait_for_a_held_fruit(journal: &std::path::Path) -> u64 {
    pepper_test_fixture::wait_for_some("a fruit held in the jaws (hwio's pick journal)", 5, || {
        let view = JournalView::read(journal).ok()?;
        view.open_picks()
            .into_iter()
            .find(|p| p.holding)
            .map(|p| p.request_id)
    })
}

/// The run ends complete in the log (or the deadline passes).
fn wait_complete(db: &std::path::Path) -> bool {
    let deadline = Instant::now() + GENEROUS * 2;
    loop {
        let done = HarvestLog::open_read_only(db)
            .and_then(|l| l.latest_run())
            .is_ok_and(|r| r.end_reason.as_deref() == Some("complete"));
        if done || Instant::now() > deadline {
            return done;
        }
        std::thread::sleep(Duration::from_millis(200));
    }
}

/// Every fruit off the plant once, and the log's successes are exactly those fruit.
fn assert_count_matches_the_field(setup: &Setup) -> Vec<pepper_planning::harvest_log::AttemptRecord> {
    let log = HarvestLog::open_read_only(&setup.db).expect("log");
    let attempts = log
        .attempts(log.latest_run().expect("run").run_id)
        .expect("attempts");
    let mut picked: Vec<u64> = attempts
        .iter()
        .filter(|a| a.outcome.as_deref() == Some("success"))
        .map(|a| a.track_id & 0xffff_ffff)
        .collect();
    picked.sort_unstable();
    let physics = setup.rig.physics.lock().expect("physics");
    let mut off_the_plant: Vec<u64> = physics
        .field()
        .junctions()
        .iter()
        .filter(|j| j.harvested)
        .map(|j| j.fruit_id)
        .collect();
    off_the_plant.sort_unstable();
    assert_eq!(
        picked, off_the_plant,
        "log successes == fruit taken off the plant: {attempts:?}"
    );
    assert_eq!(picked, vec![1, 2, 3], "every fruit, each once: {attempts:?}");
    assert!(
        attempts.iter().all(|a| a.outcome.is_some()),
        "no attempt left open: {attempts:?}"
    );
    attempts
}

/// Issue 17: planning SIGKILLed after hwio cut and gripped a fruit and before it committed the
/// result. hwio finishes the pick on its own (it needs nothing from planning), journals the
/// success, and the next planning process settles the open attempt from the journal as that
/// success before it picks anything else.
#[test]
fn a_planning_killed_before_it_commits_finds_the_success_in_hwios_journal() {
    let setup = Setup::start("planhwioplankill");
    let journal = setup.journal();
    let mut hwio = setup.spawn("pepper-hwio", "ready for picks");
    let mut planning = setup.spawn("pepper-planning", "new run 1");
    let id = wait_for_a_held_fruit(&journal);
    planning.signal(Signal::SIGKILL);
    planning.wait_exit(GENEROUS);
    // hwio goes on: the fruit is deposited and the success journaled with nobody waiting.
    let end = pepper_test_fixture::wait_for_some("hwio's end of the pick", 20, || {
        JournalView::read(&journal)
            .ok()?
            .get(id)
            .and_then(|p| p.finished.clone())
    });
    assert_eq!(end.outcome, PickOutcome::Success, "{end:?}");
    {
        let log = HarvestLog::open_read_only(&setup.db).expect("log");
        let attempts = log.attempts(1).expect("attempts");
        let open = attempts
            .iter()
            .find(|a| a.request_id == id)
            .expect("logged before sent");
        assert_eq!(open.outcome, None, "planning died before the commit");
    }
    let mut planning = setup.spawn("pepper-planning", "resumed run 1");
    planning.wait_for("the settled pick", GENEROUS, |l| {
        l.contains(&format!("pick {} ", PickId(id))) && l.contains("success (in the basket)")
    });
    assert!(wait_complete(&setup.db), "the run did not complete");
    let attempts = assert_count_matches_the_field(&setup);
    assert_eq!(
        attempts.len(),
        3,
        "no second attempt at the fruit in the jaws: {attempts:?}"
    );
    let settled = attempts.iter().find(|a| a.request_id == id).expect("attempt");
    // Every phase took robot time but the opening (the jaws open on the way to P).
    assert!(
        settled
            .phase_ms
            .iter()
            .enumerate()
            .all(|(k, p)| p.is_some_and(|ms| (k == 1) == (ms == 0.0))),
        "the phase times came from the journal: {settled:?}"
    );
    assert!(planning.stop_with(Signal::SIGTERM).success());
    assert!(hwio.stop_with(Signal::SIGTERM).success());
    setup.finish();
}

/// hwio SIGKILLed with a fruit in the jaws: planning waits for the pick's end instead of calling
/// it aborted, the next hwio finds the open pick in its journal, deposits the fruit at the
/// recovery speed, goes home and journals the success, and planning settles it from there.
#[test]
fn a_sigkilled_hwio_with_a_fruit_in_the_jaws_is_finished_by_the_next_hwio() {
    let setup = Setup::start("planhwiokill");
    let journal = setup.journal();
    let mut hwio = setup.spawn("pepper-hwio", "ready for picks");
    let mut planning = setup.spawn("pepper-planning", "new run 1");
    let id = wait_for_a_held_fruit(&journal);
    hwio.signal(Signal::SIGKILL);
    hwio.wait_exit(GENEROUS);
    let view = JournalView::read(&journal).expect("journal");
    assert!(
        view.get(id).is_some_and(|p| p.finished.is_none()),
        "the pick was open at the kill"
    );
    // The client sees the dead server by itself and waits on the journal: no "aborted".
    planning.wait_for("the wait on the journal", GENEROUS, |l| {
        l.contains(&format!("pick {}:", PickId(id))) && l.contains("read from hwio's pick journal")
    });
    let mut hwio = Spawned::stage("pepper-hwio", &setup.config);
    hwio.wait_for_text("the take-over", "on start:");
    hwio.wait_for_text("the deposit", "a fruit is in the jaws: depositing it");
    planning.wait_for("the settled pick", GENEROUS, |l| {
        l.contains(&format!("pick {} ", PickId(id))) && l.contains("success (in the basket (recovered after")
    });
    assert!(wait_complete(&setup.db), "the run did not complete");
    let attempts = assert_count_matches_the_field(&setup);
    assert_eq!(attempts.len(), 3, "{attempts:?}");
    assert!(!planning.saw("aborted"), "nothing was called aborted");
    assert!(planning.stop_with(Signal::SIGTERM).success());
    assert!(hwio.stop_with(Signal::SIGTERM).success());
    setup.finish();
}
