//! The whole simulated harvest through every process, as `pepper run --config config/sim.toml`
//! runs it: pepper-sim (world + FR5 and STM32 emulators), capture (sim backend), inference (the
//! committed detector), tracking, planning and hwio. Ground truth comes from the world itself
//! (its harvested mask over iceoryx2, the test's only window into the simulator), never from
//! the pipeline: every pick the harvest log calls a success must have taken a real fruit off
//! the plant, and no fruit may be attempted twice.
//!
//! Needs `cargo build --workspace --bins` first (scripts/test.sh does it).

use pepper_planning::harvest_log::{AttemptRecord, HarvestLog};
use pepper_shared_types::ipc::{create_named_node, init_logging, MessageSubscriber};
use pepper_shared_types::SimWorldState;
use pepper_test_fixture::*;
use std::time::{Duration, Instant};

/// The latest run's attempts in the harvest log, and the world's harvested count.
fn tally(db: &std::path::Path, world: &Option<SimWorldState>) -> (Vec<AttemptRecord>, usize) {
    let attempts = HarvestLog::open_read_only(db)
        .and_then(|log| log.latest_run().and_then(|run| log.attempts(run.run_id)))
        .unwrap_or_default();
    let harvested = world
        .map(|w| (1..=w.fruit_count).filter(|id| w.is_harvested(*id)).count())
        .unwrap_or(0);
    (attempts, harvested)
}

#[test]
fn simulated_harvest_picks_real_fruit_through_every_process() {
    init_logging();
    let ns = unique_namespace("harvest");
    let dir = fresh_temp_dir("harvest");
    let db = dir.join("harvest.sqlite");
    // The shipped sim.toml; a smaller field and a faster arm keep the run short.
    let cfg_path = ShippedConfig::with_namespace(&ns, &dir)
        .set("sim", "plants", 1i64)
        .set("sim", "plants_per_row", 1i64)
        .set("sim", "min_fruit_per_plant", 4i64)
        .set("sim", "max_fruit_per_plant", 4i64)
        .set("sim", "time_scale", 8.0)
        .set("supervisor", "startup_timeout_ms", 60_000i64)
        .write_in(&dir);

    let node = create_named_node("harvesttest").expect("node");
    let world = MessageSubscriber::<SimWorldState>::new(&node, &pepper_shared_types::sim_world(&ns))
        .expect("world state");
    let mut run = Spawned::pepper_run(&cfg_path);
    run.wait_for_text("all stages healthy", "stages healthy");

    // Until the field is done (planning ends the run) or a generous deadline.
    let deadline = Instant::now() + Duration::from_secs(600);
    let mut last_world = None;
    let mut complete = false;
    while Instant::now() < deadline && !complete {
        while let Ok(Some(w)) = world.receive() {
            last_world = Some(w);
        }
        while let Some(line) = run.try_line() {
            complete |= line.contains("harvest task complete");
        }
        let _ = world.wait(Duration::from_millis(200));
    }
    let (attempts, harvested) = tally(&db, &last_world);
    let wins: Vec<_> = attempts
        .iter()
        .filter(|a| a.outcome.as_deref() == Some("success"))
        .collect();
    let (ok, all) = (wins.len(), attempts.len());
    let status = run.stop_with(nix::sys::signal::Signal::SIGINT);

    assert!(
        complete,
        "planning never finished the field: {:?}",
        &run.seen[run.seen.len().saturating_sub(40)..]
    );
    assert!(ok >= 1, "no successful pick ({all} attempts)");
    assert_eq!(
        harvested, ok,
        "every success in the harvest log took exactly one real fruit off the plant"
    );
    // No fruit twice: successes are distinct positions (the freeze), and the world agrees.
    let log = HarvestLog::open_read_only(&db).expect("log");
    let attempts = log
        .attempts(log.latest_run().expect("run").run_id)
        .expect("attempts");
    let wins: Vec<_> = attempts
        .iter()
        .filter(|a| a.outcome.as_deref() == Some("success"))
        .collect();
    for (i, a) in wins.iter().enumerate() {
        for b in &wins[..i] {
            let d: f64 = (0..3)
                .map(|k| (a.target_base_mm[k] - b.target_base_mm[k]).powi(2))
                .sum::<f64>()
                .sqrt();
            assert!(d > 20.0, "two successful picks at one spot: {a:?} {b:?}");
        }
    }
    assert!(status.success(), "pepper run stops cleanly");
    let _ = std::fs::remove_dir_all(&dir);
}
