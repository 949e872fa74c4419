//! The trial runner: one config per trial, the whole graph under the supervisor until the
//! field is done, then the files it left collected and scored.

use super::report::write_report;
use super::score::{aim_errors, causes_by_level, read_field_events, read_first_frame_truth, score_trial};
use super::{variants, AimError, CycleTimes, EvalHarvestOptions, FruitResult, Variant};
use crate::chaos::field_complete;
use crate::supervise::{run, RunOptions};
use anyhow::{anyhow, Context};
use pepper_planning::harvest_log::HarvestLog;
use pepper_shared_types::ipc::{create_named_node, MessageSubscriber};
use pepper_shared_types::{services, StageId, StageStats, TrackList};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// One finished trial.
#[derive(Debug, Clone)]
pub struct Trial {
    pub variant: String,
    pub seed: u64,
    pub completed: bool,
    pub wall_s: f64,
    pub fruits: Vec<FruitResult>,
    pub cycles: Vec<CycleTimes>,
    pub attempts: usize,
    /// Picks hwio refused before any motion.
    pub refused: usize,
    /// Targets planning froze as out of the arm's reach (never requested).
    pub unreachable: usize,
    pub aim: Vec<AimError>,
    /// Frame capture to the track list published, ms, per list with tracks.
    pub capture_to_tracks_ms: Vec<f64>,
    /// Damage events of the field by the target's level (see [`causes_by_level`]).
    pub causes: [BTreeMap<(String, String, String), u32>; 5],
    /// Every fruit the field put in the basket (counted or not: a fruit outside the first
    /// frame's truth can still be harvested), and the other contact outcomes.
    pub harvested_in_field: usize,
    pub pushes: u32,
    pub leaves_bent: u32,
    pub missed_closes: u32,
    /// Frame capture to planning having decided on the list (its latency statistic, measured
    /// from the frame's capture time), p50 of each one-second statistics window, ms.
    pub planning_p50_ms: Vec<f64>,
}

fn free_port() -> anyhow::Result<i64> {
    let port = pepper_sim::emulators::free_loopback_port().context("finding a free loopback port")?;
    Ok(i64::from(port))
}

fn set(cfg: &mut toml::Table, section: &str, key: &str, v: toml::Value) -> anyhow::Result<()> {
    cfg.entry(section)
        .or_insert_with(|| toml::Value::Table(Default::default()))
        .as_table_mut()
        .ok_or_else(|| anyhow!("[{section}] is not a table in the base config"))?
        .insert(key.into(), v);
    Ok(())
}

/// Writes the trial's config: the base config, the variant, and what trials must not share.
fn trial_config(
    opts: &EvalHarvestOptions,
    base: &toml::Table,
    variant: &Variant,
    seed: u64,
    dir: &Path,
    n: usize,
) -> anyhow::Result<PathBuf> {
    let mut cfg = base.clone();
    let ns = format!("eval{}t{n}", std::process::id());
    set(&mut cfg, "ipc", "namespace", ns.into())?;
    set(&mut cfg, "arm", "rpc_port", free_port()?.into())?;
    set(&mut cfg, "arm", "state_port", free_port()?.into())?;
    let s = |p: &Path| toml::Value::from(p.display().to_string());
    set(&mut cfg, "effector", "device", s(&dir.join("effector")))?;
    set(
        &mut cfg,
        "planning",
        "harvest_log_path",
        s(&dir.join("harvest.sqlite")),
    )?;
    set(&mut cfg, "sim", "ground_truth_path", s(&dir.join("truth.jsonl")))?;
    set(
        &mut cfg,
        "sim",
        "seed",
        i64::try_from(seed).unwrap_or(i64::MAX).into(),
    )?;
    set(&mut cfg, "sim", "plants", i64::from(opts.plants).into())?;
    set(
        &mut cfg,
        "sim",
        "plants_per_row",
        i64::from(opts.plants.min(3)).into(),
    )?;
    set(&mut cfg, "sim", "time_scale", opts.time_scale.into())?;
    set(&mut cfg, "operator", "enabled", false.into())?;
    for (section, key, v) in &variant.overrides {
        set(&mut cfg, section, key, v.clone())?;
    }
    let path = dir.join("config.toml");
    std::fs::write(&path, toml::to_string(&cfg)?).with_context(|| format!("writing {}", path.display()))?;
    Ok(path)
}

/// Runs one harvest until planning ends the field or the timeout, then stops the graph.
fn run_trial(
    opts: &EvalHarvestOptions,
    base: &toml::Table,
    variant: &Variant,
    seed: u64,
    n: usize,
    progress: &mut dyn FnMut(&str),
) -> anyhow::Result<Trial> {
    let dir = opts
        .out
        .join("trials")
        .join(format!("{}-seed{seed}", variant.name));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let cfg_path = trial_config(opts, base, variant, seed, &dir, n)?;
    let config = pepper_config::load(&cfg_path).map_err(|e| anyhow!("{}: {e}", cfg_path.display()))?;
    let db = dir.join("harvest.sqlite");
    let stop = Arc::new(AtomicBool::new(false));
    let run_opts = RunOptions {
        config_path: cfg_path.clone(),
        duration: None,
        stop: Some(stop.clone()),
        events: None,
    };
    let cfg = config.clone();
    let t0 = Instant::now();
    let supervisor = std::thread::Builder::new()
        .name("supervisor".into())
        .spawn(move || run(&cfg, &run_opts))
        .context("starting the supervisor thread")?;
    let ns = config.ipc.namespace.clone();
    let node = create_named_node("pepper-eval")?;
    let tracks = MessageSubscriber::<TrackList>::new(&node, &services::tracks(&ns))?;
    let planning_stats =
        MessageSubscriber::<StageStats>::new(&node, &services::stats(&ns, StageId::Planning))?;
    let mut capture_to_tracks_ms = Vec::new();
    let mut planning_p50_ms = Vec::new();
    let mut completed = false;
    let mut last_note = Instant::now();
    let mut last_log_check = Instant::now();
    while t0.elapsed() < opts.trial_timeout && !supervisor.is_finished() {
        let _ = tracks.wait(Duration::from_millis(50));
        while let Ok(Some(l)) = tracks.receive() {
            if l.count > 0 && l.frame_capture_time_ns > 0 && l.published_time_ns >= l.frame_capture_time_ns {
                capture_to_tracks_ms.push((l.published_time_ns - l.frame_capture_time_ns) as f64 / 1e6);
            }
        }
        while let Ok(Some(st)) = planning_stats.receive() {
            if st.samples_in > 0 && st.latency_p50_us.is_finite() {
                planning_p50_ms.push(st.latency_p50_us / 1e3);
            }
        }
        if last_log_check.elapsed() < Duration::from_millis(500) {
            continue;
        }
        last_log_check = Instant::now();
        if field_complete(&config) {
            completed = true;
            break;
        }
        if last_note.elapsed() > Duration::from_secs(10) {
            last_note = Instant::now();
            let a = HarvestLog::open_read_only(&db)
                .and_then(|log| log.latest_run().and_then(|r| log.attempts(r.run_id)))
                .unwrap_or_default();
            let ok = a
                .iter()
                .filter(|a| a.outcome.as_deref() == Some("success"))
                .count();
            progress(&format!(
                "  {} seed {seed}: {:.0} s, {} picks tried, {ok} in the basket",
                variant.name,
                t0.elapsed().as_secs_f64(),
                a.len()
            ));
        }
    }
    stop.store(true, Ordering::Relaxed);
    let summary = supervisor
        .join()
        .map_err(|_| anyhow!("the supervisor thread panicked"))?;
    let wall_s = t0.elapsed().as_secs_f64();
    summary.map_err(|e| anyhow!("{} seed {seed}: supervisor: {e}", variant.name))?;
    let log = HarvestLog::open_read_only(&db).map_err(|e| anyhow!("{}: {e}", db.display()))?;
    let run = log.latest_run().map_err(|e| anyhow!("{}: {e}", db.display()))?;
    let attempts = log
        .attempts(run.run_id)
        .map_err(|e| anyhow!("{}: {e}", db.display()))?;
    let truth = read_first_frame_truth(&dir.join("truth.jsonl"))?;
    let field = read_field_events(&dir.join("truth.events.jsonl"))?;
    let unreachable: Vec<[f64; 3]> = log
        .frozen(run.run_id)
        .map_err(|e| anyhow!("{}: {e}", db.display()))?
        .into_iter()
        .filter(|f| f.reason == "unreachable")
        .map(|f| f.position_base_mm)
        .collect();
    let refused = attempts
        .iter()
        .filter(|a| a.outcome.as_deref() == Some("refused"))
        .count();
    let (fruits, cycles) = score_trial(&truth, &attempts, &unreachable, &field);
    let aim = aim_errors(&truth, &attempts);
    let causes = causes_by_level(&truth, &field.causes);
    // The per-frame truth is large and regenerable from the seed; its first frame (what the
    // scoring used) and the rest stay for audit.
    let truth_path = dir.join("truth.jsonl");
    if let Ok(text) = std::fs::read_to_string(&truth_path) {
        if let Some(first) = text.lines().next() {
            let _ = std::fs::write(dir.join("truth.first.json"), first);
        }
    }
    let _ = std::fs::remove_file(&truth_path);
    Ok(Trial {
        variant: variant.name.into(),
        seed,
        completed,
        wall_s,
        fruits,
        cycles,
        attempts: attempts.len(),
        refused,
        unreachable: unreachable.len(),
        aim,
        causes,
        harvested_in_field: field.harvested.len(),
        pushes: field.pushes,
        leaves_bent: field.leaves_bent,
        missed_closes: field.missed_closes,
        capture_to_tracks_ms,
        planning_p50_ms,
    })
}

/// Runs every variant on every seed and writes the report under `opts.out`.
pub fn run_eval_harvest(opts: &EvalHarvestOptions) -> anyhow::Result<Vec<Trial>> {
    if opts.seeds.is_empty() {
        return Err(anyhow!("no seeds"));
    }
    if !(opts.time_scale.is_finite() && opts.time_scale >= 1.0) {
        return Err(anyhow!(
            "--time-scale must be at least 1; got {}",
            opts.time_scale
        ));
    }
    let text = std::fs::read_to_string(&opts.base_config)
        .with_context(|| format!("reading {}", opts.base_config.display()))?;
    let base: toml::Table = text
        .parse()
        .with_context(|| format!("parsing {}", opts.base_config.display()))?;
    // Fail on a bad base config before the first trial starts anything.
    pepper_config::load(&opts.base_config).map_err(|e| anyhow!("{}: {e}", opts.base_config.display()))?;
    std::fs::create_dir_all(&opts.out).with_context(|| format!("creating {}", opts.out.display()))?;
    let mut variants = variants(opts.ablations || !opts.only.is_empty());
    if !opts.only.is_empty() {
        if let Some(bad) = opts
            .only
            .iter()
            .find(|n| !variants.iter().any(|v| v.name == n.as_str()))
        {
            let known: Vec<&str> = variants.iter().map(|v| v.name).collect();
            return Err(anyhow!("--variants: unknown variant {bad:?} (known: {known:?})"));
        }
        variants.retain(|v| opts.only.iter().any(|n| n == v.name));
    }
    let total = variants.len() * opts.seeds.len();
    let started = Instant::now();
    let mut trials = Vec::new();
    let mut say = |s: &str| eprintln!("{s}");
    for v in &variants {
        for seed in &opts.seeds {
            let n = trials.len();
            let t = match run_trial(opts, &base, v, *seed, n, &mut say) {
                Ok(t) => t,
                Err(e) => {
                    // Keep what finished: a long evaluation is not thrown away for one trial.
                    if !trials.is_empty() {
                        write_report(opts, &variants, &trials)?;
                    }
                    return Err(e.context(format!("trial {} ({} seed {seed})", n + 1, v.name)));
                }
            };
            let done = n + 1;
            let (fruit, ok) = trials
                .iter()
                .chain(std::iter::once(&t))
                .fold((0, 0), |(f, p), t: &Trial| {
                    (
                        f + t.fruits.len(),
                        p + t.fruits.iter().filter(|f| f.picked).count(),
                    )
                });
            let per = started.elapsed().as_secs_f64() / done as f64;
            say(&format!(
                "trial {done}/{total} ({} seed {seed}): {} fruit, {} picked{}; so far {ok}/{fruit} fruit picked; about {:.0} s left",
                v.name,
                t.fruits.len(),
                t.fruits.iter().filter(|f| f.picked).count(),
                if t.completed { "" } else { ", field NOT finished (timeout)" },
                per * (total - done) as f64
            ));
            trials.push(t);
        }
    }
    write_report(opts, &variants, &trials)?;
    Ok(trials)
}
