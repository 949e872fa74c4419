//! Scoring, plain code: the simulator's ground-truth files read, and a trial's harvest log
//! scored against them per fruit and per occlusion level.

use super::{LEVELS, MATCH_RADIUS_MM, MIN_IN_IMAGE};
use anyhow::{anyhow, Context};
use pepper_planning::freeze::distance_mm;
use pepper_planning::harvest_log::AttemptRecord;
use serde_json::Value;
use std::collections::{BTreeMap, BTreeSet};
use std::io::BufRead;
use std::path::Path;

/// A fruit as the first frame's ground truth saw it.
#[derive(Debug, Clone, PartialEq)]
pub struct TruthFruit {
    pub fruit_id: u32,
    pub level: usize,
    pub junction_base_mm: [f64; 3],
}

/// One damage event of the field: which part of the end-effector struck which plant element,
/// in which stage of the pick, during the pick at `target`.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub struct DamageCause {
    pub target: Option<u32>,
    pub part: String,
    pub element: String,
    pub stage: String,
}

/// What the field says happened.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FieldOutcome {
    /// Cut and released into the basket.
    pub harvested: BTreeSet<u32>,
    /// Cut and lost (partial grip, released away from the basket).
    pub dropped: BTreeSet<u32>,
    /// Targets of picks that damaged the plant.
    pub damaged: BTreeSet<u32>,
    pub causes: Vec<DamageCause>,
    pub pushes: u32,
    pub leaves_bent: u32,
    pub missed_closes: u32,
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
    /// A pick aimed at it moved the arm and damaged the plant (picked or not).
    pub damaged: bool,
    /// Cut but lost.
    pub dropped: bool,
    /// Planning found it out of the arm's reach (frozen `unreachable`, never requested), or every
    /// pick aimed at it was refused by hwio before moving: a detection the arm could not act on.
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
    unreachable_mm: &[[f64; 3]],
    field: &FieldOutcome,
) -> (Vec<FruitResult>, Vec<CycleTimes>) {
    let nearest = |target: &[f64; 3]| {
        truth
            .iter()
            .map(|f| (f.fruit_id, distance_mm(&f.junction_base_mm, target)))
            .filter(|(_, d)| *d <= MATCH_RADIUS_MM)
            .min_by(|x, y| x.1.total_cmp(&y.1))
            .map(|(id, _)| id)
    };
    let mut aimed = BTreeSet::new();
    let mut moved_for = BTreeSet::new();
    for a in attempts {
        if let Some(id) = nearest(&a.target_base_mm) {
            aimed.insert(id);
            if a.outcome.as_deref() != Some("refused") {
                moved_for.insert(id);
            }
        }
    }
    // Detected and planned, but out of reach: aimed at without a request.
    aimed.extend(unreachable_mm.iter().filter_map(nearest));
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
                damaged: field.damaged.contains(&f.fruit_id),
                dropped: field.dropped.contains(&f.fruit_id),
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
    /// Fruit whose picks (any outcome) damaged the plant.
    pub damaged: u32,
    pub dropped: u32,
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
    /// Damaged / detected fruit the arm moved for.
    pub fn damage_rate_any_pick(&self) -> Option<f64> {
        Self::pct(self.damaged, self.detected.saturating_sub(self.out_of_reach))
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
        r.damaged += u32::from(f.damaged);
        r.dropped += u32::from(f.dropped);
    }
    rows
}

/// Damage causes per occlusion level of the pick's target (index 4: no target known), as
/// `(part, element, stage) -> events`.
pub fn causes_by_level(
    truth: &[TruthFruit],
    causes: &[DamageCause],
) -> [BTreeMap<(String, String, String), u32>; 5] {
    let mut out: [BTreeMap<(String, String, String), u32>; 5] = Default::default();
    for c in causes {
        let level = c
            .target
            .and_then(|t| truth.iter().find(|f| f.fruit_id == t))
            .map(|f| f.level.min(3))
            .unwrap_or(4);
        *out[level]
            .entry((c.part.clone(), c.element.clone(), c.stage.clone()))
            .or_insert(0) += 1;
    }
    out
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

/// pepper-sim's field events (docs/sim.md, "Field events"); a missing file means none happened.
pub fn read_field_events(path: &Path) -> anyhow::Result<FieldOutcome> {
    let mut out = FieldOutcome::default();
    let Ok(text) = std::fs::read_to_string(path) else {
        return Ok(out);
    };
    let id_of = |v: &Value, key: &str| v[key].as_u64().and_then(|i| u32::try_from(i).ok());
    for (n, line) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
        let v: Value = serde_json::from_str(line).with_context(|| format!("{}:{}", path.display(), n + 1))?;
        match v["event"].as_str() {
            Some("harvested") => {
                if let Some(id) = id_of(&v, "fruit_id") {
                    out.harvested.insert(id);
                }
            }
            Some("dropped") => {
                if let Some(id) = id_of(&v, "fruit_id") {
                    out.dropped.insert(id);
                }
            }
            Some("damaged") => {
                let target = id_of(&v, "target_fruit_id");
                if let Some(id) = target {
                    out.damaged.insert(id);
                }
                let s = |k: &str| v[k].as_str().unwrap_or("unknown").to_string();
                out.causes.push(DamageCause {
                    target,
                    part: s("part"),
                    element: s("element"),
                    stage: s("stage"),
                });
            }
            Some("pushed") => out.pushes += 1,
            Some("leaf_bent") => out.leaves_bent += 1,
            Some("missed") => out.missed_closes += 1,
            _ => {}
        }
    }
    Ok(out)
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
            ..Default::default()
        };
        let (fruits, cycles) = score_trial(&truth, &attempts, &[], &field);
        let rows = table(&fruits);
        let row = |count, detected, picked, damaging, out_of_reach, damaged| LevelRow {
            count,
            detected,
            picked,
            damaging,
            out_of_reach,
            damaged,
            dropped: 0,
        };
        assert_eq!(rows[0], row(1, 1, 1, 1, 0, 1));
        // Damage on a failed pick is not a damaging *successful* pick, but it is damage.
        assert_eq!(rows[1], row(1, 1, 0, 0, 0, 1));
        assert_eq!(rows[1].damage_rate_any_pick(), Some(100.0));
        assert_eq!(rows[3], row(1, 0, 0, 0, 0, 0));
        // Aimed at, but hwio refused every pick: detected, out of reach.
        assert_eq!(rows[2], row(1, 1, 0, 0, 1, 0));
        assert_eq!(rows[2].success_rate(), Some(0.0));
        assert_eq!(rows[2].reachable_success_rate(), None);
        assert_eq!(rows[1].success_rate(), Some(0.0));
        assert_eq!(rows[3].success_rate(), None);
        // One successful cycle; phases grouped 1 | 3 | 4, in seconds.
        assert_eq!(cycles, vec![[0.1, 0.3, 0.4]]);
        // Planning froze the heavy one as out of reach: detected, out of reach, not a pick.
        let (fruits, cycles) = score_trial(&truth, &attempts, &[[198.0, 801.0, 400.0]], &field);
        assert_eq!(table(&fruits)[3], row(1, 1, 0, 0, 1, 0));
        assert_eq!(cycles.len(), 1);
    }

    #[test]
    fn a_fruit_picked_by_a_neighbours_pick_counts_as_detected() {
        let truth = [fruit(1, 0, 0.0), fruit(2, 0, 30.0)];
        let attempts = [attempt([0.0, 800.0, 400.0], "success", [0.0; 8])];
        let field = FieldOutcome {
            harvested: [2].into(),
            ..Default::default()
        };
        let (fruits, _) = score_trial(&truth, &attempts, &[], &field);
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
            concat!(
                "{\"event\":\"harvested\",\"fruit_id\":3,\"world_time_s\":1.0}\n",
                "{\"event\":\"dropped\",\"fruit_id\":4,\"cause\":\"partial_grip\",\"world_time_s\":1.0}\n",
                "{\"event\":\"damaged\",\"target_fruit_id\":5,\"part\":\"camera\",\"element\":\"main_stem\",",
                "\"plant\":0,\"struck_fruit_id\":null,\"penetration_mm\":7.5,\"stage\":\"approach\",",
                "\"point_base_mm\":[1.0,2.0,3.0],\"world_time_s\":1.0}\n",
                "{\"event\":\"pushed\",\"target_fruit_id\":5,\"part\":\"jaws\",\"pushed_fruit_id\":6,\"penetration_mm\":2.0,",
                "\"delta_base_mm\":[2.0,0.0,0.0],\"stage\":\"approach\",\"world_time_s\":1.0}\n",
            ),
        )
        .unwrap();
        let ev = read_field_events(&e).unwrap();
        assert_eq!(ev.harvested, [3].into());
        assert_eq!(ev.dropped, [4].into());
        assert_eq!(ev.damaged, [5].into());
        assert_eq!(ev.pushes, 1);
        assert_eq!(
            ev.causes,
            vec![DamageCause {
                target: Some(5),
                part: "camera".into(),
                element: "main_stem".into(),
                stage: "approach".into()
            }]
        );
        let truth = [fruit(5, 2, 0.0)];
        let by = causes_by_level(&truth, &ev.causes);
        assert_eq!(by[2].values().sum::<u32>(), 1);
        assert!(by[4].is_empty());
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
}
