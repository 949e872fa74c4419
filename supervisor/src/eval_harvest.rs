//! `pepper eval harvest`: complete closed-loop harvests of simulated plants through every
//! process (the same supervisor and graph as `pepper run`), scored against the simulator's own
//! ground truth, per occlusion level as in the paper's Table 7, with the time per fruit split as
//! in its Figure 17 and ablations on the same seeds.
//!
//! Ground truth comes from files the simulator writes beside the run (capture's per-frame
//! truth, pepper-sim's field events), never from pipeline messages. Scoring is plain code
//! ([`score_trial`]); the driver only runs trials and collects their files.

use crate::chaos::field_complete;
use crate::supervise::{run, RunOptions};
use anyhow::{anyhow, Context};
use pepper_planning::freeze::distance_mm;
use pepper_planning::harvest_log::{AttemptRecord, HarvestLog};
use pepper_shared_types::ipc::{create_named_node, MessageSubscriber};
use pepper_shared_types::{services, StageId, StageStats, TrackList};
use serde_json::{json, Value};
use std::collections::BTreeSet;
use std::io::BufRead;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The paper's Table 7 (none, light, moderate, heavy): count, detection correct rate, harvesting
/// success rate, plant damage rate, in percent.
pub const PAPER_TABLE7: [(&str, u32, f64, f64, f64); 4] = [
    ("none", 261, 91.57, 82.85, 11.11),
    ("light", 279, 80.29, 77.68, 34.48),
    ("moderate", 244, 72.13, 57.39, 51.49),
    ("heavy", 215, 46.51, 40.00, 75.00),
];
/// Figure 17, seconds: convergence, to the pre-picking point, cutting and gripping, depositing
/// and returning, total.
pub const PAPER_FIG17_S: [f64; 5] = [0.22, 1.95, 2.35, 5.28, 9.8];
pub const LEVELS: [&str; 4] = ["none", "light", "moderate", "heavy"];

/// A pick's target is taken to be the fruit whose junction lies within this of it.
pub const MATCH_RADIUS_MM: f64 = 40.0;
/// A fruit counts as present when at least this share of its junction box is in the first frame
/// (the dataset's labelling rule).
pub const MIN_IN_IMAGE: f64 = 0.6;

/// One configuration under test.
#[derive(Debug, Clone)]
pub struct Variant {
    pub name: &'static str,
    pub what: &'static str,
    /// `(section, key, value)` set over the base config.
    pub overrides: Vec<(&'static str, &'static str, toml::Value)>,
}

pub fn variants(ablations: bool) -> Vec<Variant> {
    let mut v = vec![Variant {
        name: "baseline",
        what: "config as shipped: fusion association, 3D filtering, depth-first",
        overrides: vec![],
    }];
    if ablations {
        v.push(Variant {
            name: "iou_only",
            what: "association by IoU alone (tracking.iou_only)",
            overrides: vec![("tracking", "iou_only", true.into())],
        });
        v.push(Variant {
            name: "no_3d_filter",
            what: "raw back-projected point: window 1, no rejection, no smoothing",
            overrides: vec![
                ("tracking", "window_len", 1i64.into()),
                ("tracking", "min_history", 1i64.into()),
                ("tracking", "smoothing_alpha", 1.0.into()),
            ],
        });
        v.push(Variant {
            name: "detection_order",
            what: "picking order by detection, not depth (planning.order)",
            overrides: vec![("planning", "order", "detection_order".into())],
        });
    }
    v
}

/// Options of one evaluation.
#[derive(Debug, Clone)]
pub struct EvalHarvestOptions {
    pub base_config: PathBuf,
    pub out: PathBuf,
    pub seeds: Vec<u64>,
    pub plants: u32,
    pub time_scale: f64,
    pub ablations: bool,
    /// A trial that has not finished its field by then is stopped and reported as such.
    pub trial_timeout: Duration,
}

// ---------------------------------------------------------------- scoring (plain code)

/// A fruit as the first frame's ground truth saw it.
#[derive(Debug, Clone, PartialEq)]
pub struct TruthFruit {
    pub fruit_id: u32,
    pub level: usize,
    pub junction_base_mm: [f64; 3],
}

/// What the field says happened to one fruit.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FieldOutcome {
    pub harvested: BTreeSet<u32>,
    pub damaged: BTreeSet<u32>,
}

/// One fruit's result.
#[derive(Debug, Clone, PartialEq)]
pub struct FruitResult {
    pub fruit_id: u32,
    pub level: usize,
    /// A pick was aimed at it (its track became stable and was planned), or it was picked.
    pub detected: bool,
    pub picked: bool,
    /// Picked, and the pick damaged the plant.
    pub damaging_pick: bool,
    /// Every pick aimed at it was refused by hwio before moving (out of the arm's reach or
    /// workspace): a detection the arm could not act on.
    pub out_of_reach: bool,
}

/// One successful pick's phase times in robot time, seconds: to the pre-picking point, cutting
/// and gripping, depositing and returning.
pub type CycleTimes = [f64; 3];

/// Scores one trial. The harvest log's phase times are robot time already: hwio stretches
/// what it measures by `sim.time_scale` when the emulators run faster than real.
pub fn score_trial(
    truth: &[TruthFruit],
    attempts: &[AttemptRecord],
    field: &FieldOutcome,
) -> (Vec<FruitResult>, Vec<CycleTimes>) {
    let mut aimed = BTreeSet::new();
    let mut moved_for = BTreeSet::new();
    for a in attempts {
        let nearest = truth
            .iter()
            .map(|f| (f.fruit_id, distance_mm(&f.junction_base_mm, &a.target_base_mm)))
            .filter(|(_, d)| *d <= MATCH_RADIUS_MM)
            .min_by(|x, y| x.1.total_cmp(&y.1));
        if let Some((id, _)) = nearest {
            aimed.insert(id);
            if a.outcome.as_deref() != Some("refused") {
                moved_for.insert(id);
            }
        }
    }
    let fruits = truth
        .iter()
        .map(|f| {
            let picked = field.harvested.contains(&f.fruit_id);
            FruitResult {
                fruit_id: f.fruit_id,
                level: f.level,
                detected: picked || aimed.contains(&f.fruit_id),
                picked,
                damaging_pick: picked && field.damaged.contains(&f.fruit_id),
                out_of_reach: !picked && aimed.contains(&f.fruit_id) && !moved_for.contains(&f.fruit_id),
            }
        })
        .collect();
    let ms =
        |a: &AttemptRecord, i: &[usize]| -> f64 { i.iter().map(|k| a.phase_ms[*k].unwrap_or(0.0)).sum() };
    let cycles = attempts
        .iter()
        .filter(|a| a.outcome.as_deref() == Some("success"))
        .map(|a| {
            // PHASE_COLUMNS: approach | opening, advance, cut_and_grip | retreat, unload,
            // release, return_home.
            [ms(a, &[0]), ms(a, &[1, 2, 3]), ms(a, &[4, 5, 6, 7])].map(|v| v / 1000.0)
        })
        .collect();
    (fruits, cycles)
}

/// A moved pick's target against the nearest true junction (first frame), base frame.
#[derive(Debug, Clone, PartialEq)]
pub struct AimError {
    pub success: bool,
    /// target - junction, mm (x lateral, y along the approach, z vertical at the default
    /// picking orientation).
    pub delta_mm: [f64; 3],
}

/// The aim of every pick that moved the arm (not refused), against the nearest junction.
pub fn aim_errors(truth: &[TruthFruit], attempts: &[AttemptRecord]) -> Vec<AimError> {
    attempts
        .iter()
        .filter(|a| matches!(a.outcome.as_deref(), Some("success" | "failed")))
        .filter_map(|a| {
            let f = truth.iter().min_by(|x, y| {
                distance_mm(&x.junction_base_mm, &a.target_base_mm)
                    .total_cmp(&distance_mm(&y.junction_base_mm, &a.target_base_mm))
            })?;
            Some(AimError {
                success: a.outcome.as_deref() == Some("success"),
                delta_mm: [0, 1, 2].map(|k| a.target_base_mm[k] - f.junction_base_mm[k]),
            })
        })
        .collect()
}

/// Per occlusion level and over all: counts and rates in percent (`None` with nothing to
/// divide by).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LevelRow {
    pub count: u32,
    pub detected: u32,
    pub picked: u32,
    pub damaging: u32,
    pub out_of_reach: u32,
}

impl LevelRow {
    fn pct(n: u32, d: u32) -> Option<f64> {
        (d > 0).then(|| 100.0 * f64::from(n) / f64::from(d))
    }
    pub fn detection_rate(&self) -> Option<f64> {
        Self::pct(self.detected, self.count)
    }
    pub fn success_rate(&self) -> Option<f64> {
        Self::pct(self.picked, self.detected)
    }
    /// Picked / detected fruit the arm could reach (hwio did not refuse every pick).
    pub fn reachable_success_rate(&self) -> Option<f64> {
        Self::pct(self.picked, self.detected.saturating_sub(self.out_of_reach))
    }
    pub fn damage_rate(&self) -> Option<f64> {
        Self::pct(self.damaging, self.picked)
    }
}

pub fn table(fruits: &[FruitResult]) -> [LevelRow; 4] {
    let mut rows: [LevelRow; 4] = Default::default();
    for f in fruits {
        let r = &mut rows[f.level.min(3)];
        r.count += 1;
        r.detected += u32::from(f.detected);
        r.picked += u32::from(f.picked);
        r.damaging += u32::from(f.damaging_pick);
        r.out_of_reach += u32::from(f.out_of_reach);
    }
    rows
}

/// Percentile (nearest rank) of unsorted values.
pub fn percentile(v: &[f64], p: f64) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let k = ((p / 100.0) * s.len() as f64).ceil().max(1.0) as usize - 1;
    Some(s[k.min(s.len() - 1)])
}

// ---------------------------------------------------------------- ground-truth files

fn level_index(name: &str) -> Option<usize> {
    LEVELS.iter().position(|l| *l == name)
}

/// The fruits of the first frame capture wrote to `sim.ground_truth_path` (the view from the
/// initial pose, where every pick is decided).
pub fn read_first_frame_truth(path: &Path) -> anyhow::Result<Vec<TruthFruit>> {
    let f = std::fs::File::open(path).with_context(|| format!("opening {}", path.display()))?;
    let mut line = String::new();
    std::io::BufReader::new(f)
        .read_line(&mut line)
        .with_context(|| format!("reading {}", path.display()))?;
    let v: Value = serde_json::from_str(&line).with_context(|| format!("{}: first line", path.display()))?;
    // capture wraps each frame's truth with its device time and sequence.
    let frame = v.get("truth").unwrap_or(&v);
    let fruits = frame["fruits"]
        .as_array()
        .ok_or_else(|| anyhow!("{}: no fruits in the first frame", path.display()))?;
    let mut out = Vec::new();
    for f in fruits {
        let in_image = f["in_image_fraction"].as_f64().unwrap_or(0.0);
        if in_image < MIN_IN_IMAGE || f["harvested"].as_bool().unwrap_or(false) {
            continue;
        }
        let id = f["fruit_id"]
            .as_u64()
            .ok_or_else(|| anyhow!("a fruit without fruit_id"))?;
        let level = f["occlusion_level"]
            .as_str()
            .and_then(level_index)
            .ok_or_else(|| anyhow!("fruit {id}: unknown occlusion_level"))?;
        let p = f["junction_base_mm"]
            .as_array()
            .filter(|a| a.len() == 3)
            .ok_or_else(|| anyhow!("fruit {id}: no junction_base_mm"))?;
        let p = [0, 1, 2].map(|k| p[k].as_f64().unwrap_or(f64::NAN));
        if p.iter().any(|x| !x.is_finite()) {
            return Err(anyhow!("fruit {id}: junction_base_mm is not three numbers"));
        }
        out.push(TruthFruit {
            fruit_id: u32::try_from(id).map_err(|_| anyhow!("fruit id {id} out of range"))?,
            level,
            junction_base_mm: p,
        });
    }
    Ok(out)
}

/// pepper-sim's field events (harvested, damaged); a missing file means none happened.
pub fn read_field_events(path: &Path) -> anyhow::Result<FieldOutcome> {
    let mut out = FieldOutcome::default();
    let Ok(text) = std::fs::read_to_string(path) else {
        return Ok(out);
    };
    for (n, line) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
        let v: Value = serde_json::from_str(line).with_context(|| format!("{}:{}", path.display(), n + 1))?;
        let id = v["fruit_id"].as_u64().and_then(|i| u32::try_from(i).ok());
        match (v["event"].as_str(), id) {
            (Some("harvested"), Some(id)) => {
                out.harvested.insert(id);
            }
            (Some("damaged"), Some(id)) => {
                out.damaged.insert(id);
            }
            _ => {}
        }
    }
    Ok(out)
}

// ---------------------------------------------------------------- the driver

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
    pub aim: Vec<AimError>,
    /// Frame capture to the track list published, ms, per list with tracks.
    pub capture_to_tracks_ms: Vec<f64>,
    /// Frame capture to planning having decided on the list (its latency statistic, measured
    /// from the frame's capture time), p50 of each one-second statistics window, ms.
    pub planning_p50_ms: Vec<f64>,
}

fn free_port() -> anyhow::Result<i64> {
    let l = std::net::TcpListener::bind("127.0.0.1:0").context("finding a free loopback port")?;
    Ok(i64::from(l.local_addr()?.port()))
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
    let (fruits, cycles) = score_trial(&truth, &attempts, &field);
    let aim = aim_errors(&truth, &attempts);
    // The per-frame truth is large and regenerable from the seed; the rest stays for audit.
    let _ = std::fs::remove_file(dir.join("truth.jsonl"));
    Ok(Trial {
        variant: variant.name.into(),
        seed,
        completed,
        wall_s,
        fruits,
        cycles,
        attempts: attempts.len(),
        aim,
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
    let variants = variants(opts.ablations);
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

// ---------------------------------------------------------------- the report

fn fmt_pct(v: Option<f64>) -> String {
    v.map(|x| format!("{x:.1}")).unwrap_or_else(|| "-".into())
}

fn rows_json(rows: &[LevelRow; 4]) -> Value {
    let all = total_row(rows);
    let mut m = serde_json::Map::new();
    for (name, r) in LEVELS
        .iter()
        .zip(rows.iter())
        .chain(std::iter::once((&"all", &all)))
    {
        m.insert(
            (*name).into(),
            json!({
                "count": r.count, "detected": r.detected, "picked": r.picked, "damaging_picks": r.damaging,
                "detection_rate_pct": r.detection_rate(), "success_rate_pct": r.success_rate(),
                "damage_rate_pct": r.damage_rate(), "out_of_reach": r.out_of_reach, "reachable_success_rate_pct": r.reachable_success_rate(),
            }),
        );
    }
    Value::Object(m)
}

fn total_row(rows: &[LevelRow; 4]) -> LevelRow {
    rows.iter().fold(LevelRow::default(), |a, r| LevelRow {
        count: a.count + r.count,
        detected: a.detected + r.detected,
        picked: a.picked + r.picked,
        damaging: a.damaging + r.damaging,
        out_of_reach: a.out_of_reach + r.out_of_reach,
    })
}

fn cycle_stats(cycles: &[CycleTimes]) -> [(Option<f64>, Option<f64>); 4] {
    let col = |k: usize| -> Vec<f64> {
        cycles
            .iter()
            .map(|c| if k < 3 { c[k] } else { c.iter().sum() })
            .collect()
    };
    [0, 1, 2, 3].map(|k| (percentile(&col(k), 50.0), percentile(&col(k), 95.0)))
}

fn write_report(opts: &EvalHarvestOptions, variants: &[Variant], trials: &[Trial]) -> anyhow::Result<()> {
    let mut md = String::new();
    let mut js = serde_json::Map::new();
    md.push_str("# Simulated harvest: the paper's Table 7 and Figure 17\n\n");
    md.push_str(&format!(
        "`pepper eval harvest`: {} plant(s) per trial, seeds {:?}, arm and end-effector time scale {} \
         (motion {}x faster than real; cycle times below are robot time: hwio stretches what it \
         measures by the scale). \
         Every trial ran the whole process graph of `{}` under the supervisor.\n\n",
        opts.plants,
        opts.seeds,
        opts.time_scale,
        opts.time_scale,
        opts.base_config.display()
    ));
    md.push_str(
        "Definitions: a fruit is *present* when at least 60% of its junction box is in the first \
         frame (occlusion level measured from that render); *detected* when a pick was aimed at it \
         (target within 40 mm of its junction) or it was picked; *harvesting success* = picked / \
         detected; *plant damage* = damaging successful picks / successful picks (the harvest \
         physics' damage events). *Out of reach*: detected fruit whose every pick hwio refused before \
         moving (outside the arm's reach or the configured workspace); they count against success, \
         as in the paper.\n\n",
    );
    let mut bars: Vec<(String, [Option<f64>; 4])> = Vec::new();
    for v in variants {
        let ts: Vec<&Trial> = trials.iter().filter(|t| t.variant == v.name).collect();
        let fruits: Vec<FruitResult> = ts.iter().flat_map(|t| t.fruits.clone()).collect();
        let cycles: Vec<CycleTimes> = ts.iter().flat_map(|t| t.cycles.clone()).collect();
        let rows = table(&fruits);
        let all = total_row(&rows);
        let unfinished = ts.iter().filter(|t| !t.completed).count();
        md.push_str(&format!("## {} — {}\n\n", v.name, v.what));
        if unfinished > 0 {
            md.push_str(&format!(
                "**{unfinished} of {} trials did not finish their field within the timeout.**\n\n",
                ts.len()
            ));
        }
        md.push_str("| occlusion | count | detection correct (%) | harvesting success (%) | plant damage (%) | out of reach | success, reachable (%) | paper count | paper det. | paper succ. | paper dmg. |\n");
        md.push_str("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |\n");
        for (i, r) in rows.iter().enumerate() {
            let p = PAPER_TABLE7[i];
            md.push_str(&format!(
                "| {} | {} | {} | {} | {} | {} | {} | {} | {:.2} | {:.2} | {:.2} |\n",
                LEVELS[i],
                r.count,
                fmt_pct(r.detection_rate()),
                fmt_pct(r.success_rate()),
                fmt_pct(r.damage_rate()),
                r.out_of_reach,
                fmt_pct(r.reachable_success_rate()),
                p.1,
                p.2,
                p.3,
                p.4
            ));
        }
        md.push_str(&format!(
            "| all | {} | {} | {} | {} | {} | {} | 999 | 72.63 | 64.34 | 56.85 |\n\n",
            all.count,
            fmt_pct(all.detection_rate()),
            fmt_pct(all.success_rate()),
            fmt_pct(all.damage_rate()),
            all.out_of_reach,
            fmt_pct(all.reachable_success_rate())
        ));
        let cs = cycle_stats(&cycles);
        md.push_str(&format!(
            "Time per successful fruit, robot time, {} picks (p50 / p95, s; paper in brackets). \
             Coordinate convergence is not timed here: see `pepper eval tracking` (time to stable, paper 0.22 s).\n\n",
            cycles.len()
        ));
        md.push_str("| phase | p50 (s) | p95 (s) | paper (s) |\n| --- | ---: | ---: | ---: |\n");
        for (k, name) in [
            "move to the pre-picking point",
            "cutting and gripping",
            "depositing and returning",
            "total (without convergence)",
        ]
        .iter()
        .enumerate()
        {
            md.push_str(&format!(
                "| {name} | {} | {} | {:.2} |\n",
                cs[k].0.map(|x| format!("{x:.2}")).unwrap_or_else(|| "-".into()),
                cs[k].1.map(|x| format!("{x:.2}")).unwrap_or_else(|| "-".into()),
                PAPER_FIG17_S[k + 1]
            ));
        }
        md.push('\n');
        let lat: Vec<f64> = ts.iter().flat_map(|t| t.capture_to_tracks_ms.clone()).collect();
        let plan: Vec<f64> = ts.iter().flat_map(|t| t.planning_p50_ms.clone()).collect();
        let (l50, l95, p50) = (
            percentile(&lat, 50.0),
            percentile(&lat, 95.0),
            percentile(&plan, 50.0),
        );
        let ms = |v: Option<f64>| v.map(|x| format!("{x:.1}")).unwrap_or_else(|| "-".into());
        md.push_str(&format!(
            "Pipeline latency (wall time, not scaled): frame capture to published tracks p50 {} ms, p95 {} ms \
             ({} track lists); frame capture to planning's decision on that list (planning's latency \
             statistic, the moment a pick request can go out) p50 {} ms (median of its one-second p50s).\n\n",
            ms(l50),
            ms(l95),
            lat.len(),
            ms(p50),
        ));
        let aims: Vec<&AimError> = ts.iter().flat_map(|t| t.aim.iter()).collect();
        let aim_row = |ok: bool| -> (usize, [Option<f64>; 5]) {
            let sel: Vec<&&AimError> = aims.iter().filter(|a| a.success == ok).collect();
            let col = |k: usize| -> Vec<f64> { sel.iter().map(|a| a.delta_mm[k]).collect() };
            let norm: Vec<f64> = sel
                .iter()
                .map(|a| a.delta_mm.iter().map(|d| d * d).sum::<f64>().sqrt())
                .collect();
            (
                sel.len(),
                [
                    percentile(&col(0), 50.0),
                    percentile(&col(1), 50.0),
                    percentile(&col(2), 50.0),
                    percentile(&norm, 50.0),
                    percentile(&norm, 95.0),
                ],
            )
        };
        md.push_str(
            "Aim of the picks that moved the arm, target minus the nearest true junction (first frame; base \
             frame, mm; y is the approach axis: the jaws close on what is within +-10 mm along it, +-9.5 mm \
             across (x) and +-8 mm vertically (z)):\n\n| picks | n | median x | median y | median z | median distance | p95 distance |\n| --- | ---: | ---: | ---: | ---: | ---: | ---: |\n",
        );
        for (name, ok) in [("successful", true), ("failed", false)] {
            let (n, r) = aim_row(ok);
            md.push_str(&format!(
                "| {name} | {n} | {} | {} | {} | {} | {} |\n",
                ms(r[0]),
                ms(r[1]),
                ms(r[2]),
                ms(r[3]),
                ms(r[4])
            ));
        }
        md.push('\n');
        bars.push((v.name.to_string(), [0, 1, 2, 3].map(|i| rows[i].success_rate())));
        js.insert(
            v.name.into(),
            json!({
                "what": v.what,
                "trials": ts.iter().map(|t| json!({
                    "seed": t.seed, "completed": t.completed, "wall_s": t.wall_s,
                    "fruit": t.fruits.len(), "attempts": t.attempts,
                    "picked": t.fruits.iter().filter(|f| f.picked).count(),
                })).collect::<Vec<_>>(),
                "table7": rows_json(&rows),
                "pipeline_ms": {
                    "capture_to_tracks": {"p50": l50, "p95": l95, "lists": lat.len()},
                    "capture_to_planning_decision_p50": p50,
                },
                "cycle_s": {
                    "picks": cycles.len(),
                    "to_pre_picking_point": {"p50": cs[0].0, "p95": cs[0].1},
                    "cutting_gripping": {"p50": cs[1].0, "p95": cs[1].1},
                    "depositing_returning": {"p50": cs[2].0, "p95": cs[2].1},
                    "total": {"p50": cs[3].0, "p95": cs[3].1},
                },
            }),
        );
    }
    md.push_str(
        "`success-by-level.png`: harvesting success per occlusion level (none, light, moderate, heavy \
         left to right), one bar per variant in the order above (blue, red, green, purple), grey: the paper.\n",
    );
    let report = json!({
        "plants_per_trial": opts.plants, "seeds": opts.seeds, "time_scale": opts.time_scale,
        "config": opts.base_config.display().to_string(), "variants": Value::Object(js),
        "paper": {"table7": PAPER_TABLE7.iter().map(|p| json!({"level": p.0, "count": p.1, "detection_pct": p.2, "success_pct": p.3, "damage_pct": p.4})).collect::<Vec<_>>(), "fig17_s": PAPER_FIG17_S},
    });
    std::fs::write(opts.out.join("report.md"), &md)?;
    std::fs::write(
        opts.out.join("report.json"),
        serde_json::to_string_pretty(&report)?,
    )?;
    bar_chart(&bars)
        .save(opts.out.join("success-by-level.png"))
        .context("writing success-by-level.png")?;
    eprintln!("report: {}", opts.out.join("report.md").display());
    Ok(())
}

/// Grouped bars (0-100 %) per occlusion level; the paper's success rate in grey first.
pub fn bar_chart(series: &[(String, [Option<f64>; 4])]) -> image::RgbImage {
    let colours: [[u8; 3]; 5] = [
        [31, 119, 180],
        [214, 39, 40],
        [44, 160, 44],
        [148, 103, 189],
        [255, 127, 14],
    ];
    let (w, h, margin) = (640u32, 240u32, 10u32);
    let mut img = image::RgbImage::from_pixel(w, h, image::Rgb([255, 255, 255]));
    let per_group = series.len() as u32 + 1;
    let group_w = (w - 2 * margin) / 4;
    let bar_w = (group_w.saturating_sub(10) / per_group).max(1);
    for g in 0..4u32 {
        let x0 = margin + g * group_w;
        let mut values = vec![(Some(PAPER_TABLE7[g as usize].3), [170u8, 170, 170])];
        values.extend(
            series
                .iter()
                .enumerate()
                .map(|(i, s)| (s.1[g as usize], colours[i % colours.len()])),
        );
        for (b, (v, c)) in values.iter().enumerate() {
            let Some(v) = v else { continue };
            let bh = ((v.clamp(0.0, 100.0) / 100.0) * f64::from(h - 2 * margin)) as u32;
            for x in x0 + b as u32 * bar_w..x0 + (b as u32 + 1) * bar_w - 1 {
                for y in h - margin - bh..h - margin {
                    img.put_pixel(x, y, image::Rgb(*c));
                }
            }
        }
    }
    for x in margin..w - margin {
        img.put_pixel(x, h - margin, image::Rgb([0, 0, 0]));
    }
    img
}

#[cfg(test)]
mod tests {
    use super::*;

    fn attempt(target: [f64; 3], outcome: &str, phase_ms: [f64; 8]) -> AttemptRecord {
        AttemptRecord {
            attempt_id: 1,
            run_id: 1,
            request_id: 1,
            track_id: 1,
            order_index: 0,
            target_base_mm: target,
            camera_point_mm: [0.0; 3],
            candidate_count: 1,
            earlier_interruptions: 0,
            requested_unix_ms: 0,
            finished_unix_ms: Some(1),
            outcome: Some(outcome.into()),
            reason: None,
            phase_ms: phase_ms.map(Some),
        }
    }

    fn fruit(id: u32, level: usize, x: f64) -> TruthFruit {
        TruthFruit {
            fruit_id: id,
            level,
            junction_base_mm: [x, 800.0, 400.0],
        }
    }

    #[test]
    fn fruits_are_detected_by_aim_and_picked_by_the_field() {
        let truth = [
            fruit(1, 0, 0.0),
            fruit(2, 1, 100.0),
            fruit(3, 3, 200.0),
            fruit(4, 2, 300.0),
        ];
        let attempts = [
            attempt([5.0, 800.0, 405.0], "success", [100.0; 8]),
            attempt([110.0, 790.0, 400.0], "failed", [100.0; 8]),
            // Aimed between fruits, nearer none than 40 mm: no detection credited.
            attempt([250.0, 800.0, 400.0], "failed", [100.0; 8]),
            attempt([300.0, 800.0, 400.0], "refused", [0.0; 8]),
        ];
        let field = FieldOutcome {
            harvested: [1].into(),
            damaged: [1, 2].into(),
        };
        let (fruits, cycles) = score_trial(&truth, &attempts, &field);
        let rows = table(&fruits);
        let row = |count, detected, picked, damaging, out_of_reach| LevelRow {
            count,
            detected,
            picked,
            damaging,
            out_of_reach,
        };
        assert_eq!(rows[0], row(1, 1, 1, 1, 0));
        // Damage on a failed pick is not a damaging *successful* pick.
        assert_eq!(rows[1], row(1, 1, 0, 0, 0));
        assert_eq!(rows[3], row(1, 0, 0, 0, 0));
        // Aimed at, but hwio refused every pick: detected, out of reach.
        assert_eq!(rows[2], row(1, 1, 0, 0, 1));
        assert_eq!(rows[2].success_rate(), Some(0.0));
        assert_eq!(rows[2].reachable_success_rate(), None);
        assert_eq!(rows[1].success_rate(), Some(0.0));
        assert_eq!(rows[3].success_rate(), None);
        // One successful cycle; phases grouped 1 | 3 | 4, in seconds.
        assert_eq!(cycles, vec![[0.1, 0.3, 0.4]]);
    }

    #[test]
    fn a_fruit_picked_by_a_neighbours_pick_counts_as_detected() {
        let truth = [fruit(1, 0, 0.0), fruit(2, 0, 30.0)];
        let attempts = [attempt([0.0, 800.0, 400.0], "success", [0.0; 8])];
        let field = FieldOutcome {
            harvested: [2].into(),
            damaged: BTreeSet::new(),
        };
        let (fruits, _) = score_trial(&truth, &attempts, &field);
        assert!(fruits.iter().all(|f| f.detected));
        assert_eq!(fruits.iter().filter(|f| f.picked).count(), 1);
    }

    #[test]
    fn truth_files_are_read_and_bad_ones_refused() {
        let dir = std::env::temp_dir().join(format!("pepper-eval-harvest-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let t = dir.join("truth.jsonl");
        std::fs::write(
            &t,
            r#"{"frame":1,"fruits":[{"fruit_id":3,"junction_base_mm":[1.0,2.0,3.0],"occlusion_level":"moderate","in_image_fraction":1.0,"harvested":false},{"fruit_id":4,"junction_base_mm":[1.0,2.0,3.0],"occlusion_level":"none","in_image_fraction":0.2,"harvested":false}]}
{"device_time_ns":1,"sequence":1,"truth":{"frame":2,"fruits":[]}}
"#,
        )
        .unwrap();
        let f = read_first_frame_truth(&t).unwrap();
        assert_eq!(
            f,
            vec![TruthFruit {
                fruit_id: 3,
                level: 2,
                junction_base_mm: [1.0, 2.0, 3.0]
            }]
        );
        std::fs::write(&t, r#"{"frame":1,"fruits":[{"fruit_id":3,"junction_base_mm":[1.0],"occlusion_level":"none","in_image_fraction":1.0}]}"#).unwrap();
        assert!(read_first_frame_truth(&t).is_err());
        std::fs::write(&t, "not json").unwrap();
        assert!(read_first_frame_truth(&t).is_err());
        let e = dir.join("events.jsonl");
        std::fs::write(
            &e,
            "{\"event\":\"harvested\",\"fruit_id\":3,\"world_time_s\":1.0}\n{\"event\":\"damaged\",\"fruit_id\":5,\"world_time_s\":1.0}\n",
        )
        .unwrap();
        let ev = read_field_events(&e).unwrap();
        assert_eq!(ev.harvested, [3].into());
        assert_eq!(ev.damaged, [5].into());
        assert_eq!(
            read_field_events(&dir.join("none.jsonl")).unwrap(),
            FieldOutcome::default()
        );
        std::fs::write(&e, "{oops\n").unwrap();
        assert!(read_field_events(&e).is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn aim_is_measured_to_the_nearest_junction_for_picks_that_moved() {
        let truth = [fruit(1, 0, 0.0), fruit(2, 0, 100.0)];
        let attempts = [
            attempt([95.0, 803.0, 400.0], "failed", [0.0; 8]),
            attempt([2.0, 800.0, 399.0], "success", [0.0; 8]),
            attempt([500.0, 800.0, 400.0], "refused", [0.0; 8]),
        ];
        let aim = aim_errors(&truth, &attempts);
        assert_eq!(
            aim,
            vec![
                AimError {
                    success: false,
                    delta_mm: [-5.0, 3.0, 0.0]
                },
                AimError {
                    success: true,
                    delta_mm: [2.0, 0.0, -1.0]
                },
            ]
        );
    }

    #[test]
    fn percentiles_are_nearest_rank() {
        let v = [5.0, 1.0, 3.0, 2.0, 4.0];
        assert_eq!(percentile(&v, 50.0), Some(3.0));
        assert_eq!(percentile(&v, 95.0), Some(5.0));
        assert_eq!(percentile(&[], 50.0), None);
    }
}
