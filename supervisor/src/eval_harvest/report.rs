//! The report: Table 7 and Figure 17 beside the paper's, as markdown, JSON and a bar chart.

use super::score::{table, AimError, CycleTimes, FruitResult, LevelRow};
use super::trial::Trial;
use super::{EvalHarvestOptions, Variant, LEVELS, PAPER_FIG17_S, PAPER_TABLE7};
use anyhow::Context;
use pepper_shared_types::stats::percentile;
use serde_json::{json, Value};
use std::collections::BTreeMap;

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
                "damaged_any_pick": r.damaged, "damage_rate_any_pick_pct": r.damage_rate_any_pick(), "dropped": r.dropped,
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
        damaged: a.damaged + r.damaged,
        dropped: a.dropped + r.dropped,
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

pub(super) fn write_report(
    opts: &EvalHarvestOptions,
    variants: &[Variant],
    trials: &[Trial],
) -> anyhow::Result<()> {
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
         physics' damage events, from contact geometry: docs/sim.md \"Contact physics\"); *picked* = \
         released into the basket (a cut fruit that fell is lost, not picked). *Out of reach*: detected fruit that planning found out of the arm's \
         reach (frozen, never requested) or whose every pick hwio refused before moving; they count \
         against success, as in the paper.\n\n",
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
        let mut causes: [BTreeMap<(String, String, String), u32>; 5] = Default::default();
        for t in &ts {
            for (l, m) in t.causes.iter().enumerate() {
                for (k, n) in m {
                    *causes[l].entry(k.clone()).or_insert(0) += n;
                }
            }
        }
        let sum = |f: &dyn Fn(&Trial) -> u32| -> u32 { ts.iter().map(|t| f(t)).sum() };
        md.push_str(&format!(
            "Plant damage as an outcome of contact (no rate in the physics): fruit whose picks damaged the plant, \
             and what struck what. Field totals: {} pushes, {} leaves bent aside, {} closes on no junction, {} \
             cut fruit lost (partial grip or released away).\n\n\
             | occlusion | damaged / moved-for fruit | damage, any pick (%) | paper dmg. (%) | causes: part > element (stage) x events |\n\
             | --- | ---: | ---: | ---: | --- |\n",
            sum(&|t| t.pushes),
            sum(&|t| t.leaves_bent),
            sum(&|t| t.missed_closes),
            all.dropped,
        ));
        let cause_text = |m: &BTreeMap<(String, String, String), u32>| -> String {
            let mut v: Vec<(&(String, String, String), &u32)> = m.iter().collect();
            v.sort_by(|a, b| b.1.cmp(a.1).then(a.0.cmp(b.0)));
            if v.is_empty() {
                return "-".into();
            }
            v.iter()
                .map(|((p, e, st), n)| format!("{p} > {e} ({st}) x{n}"))
                .collect::<Vec<_>>()
                .join(", ")
        };
        for (i, r) in rows.iter().enumerate() {
            md.push_str(&format!(
                "| {} | {} / {} | {} | {:.2} | {} |\n",
                LEVELS[i],
                r.damaged,
                r.detected.saturating_sub(r.out_of_reach),
                fmt_pct(r.damage_rate_any_pick()),
                PAPER_TABLE7[i].4,
                cause_text(&causes[i])
            ));
        }
        if !causes[4].is_empty() {
            md.push_str(&format!(
                "| no target | - | - | - | {} |\n",
                cause_text(&causes[4])
            ));
        }
        md.push('\n');
        let causes_json: Vec<Value> = causes
            .iter()
            .enumerate()
            .flat_map(|(l, m)| {
                m.iter().map(move |((p, e, st), n)| {
                    json!({"level": LEVELS.get(l).copied().unwrap_or("no_target"), "part": p, "element": e, "stage": st, "events": n})
                })
            })
            .collect();
        md.push_str(&format!(
            "Picks hwio refused before any motion: {}; targets planning froze as out of the arm's reach \
             (never requested): {}.\n\n",
            ts.iter().map(|t| t.refused).sum::<usize>(),
            ts.iter().map(|t| t.unreachable).sum::<usize>()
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
                    "fruit": t.fruits.len(), "attempts": t.attempts, "refused": t.refused, "unreachable": t.unreachable,
                    "picked": t.fruits.iter().filter(|f| f.picked).count(),
                    "picked_fruit_ids": t.fruits.iter().filter(|f| f.picked).map(|f| f.fruit_id).collect::<Vec<_>>(),
                    "harvested_in_field": t.harvested_in_field,
                })).collect::<Vec<_>>(),
                "damage_causes": causes_json,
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
