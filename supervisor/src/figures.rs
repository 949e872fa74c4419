//! The figures of `pepper eval harvest` and `pepper chaos`, drawn with `pepper_report`
//! (PNG and SVG, axes with units, legends), beside the paper's values where it has them.

use crate::chaos::ChaosReport;
use pepper_report::figures::{write, GroupedBars, Histogram, StackedBars};
use pepper_report::{FigureError, Written};
use pepper_shared_types::StageId;
use std::path::Path;

/// Table 7 as grouped bars: harvesting success per occlusion level, the paper's next to each
/// variant's (`None`: no fruit of that level in the trials).
pub fn table7(
    out: &Path,
    paper_success_pct: [f64; 4],
    variants: &[(String, [Option<f64>; 4])],
) -> Result<Written, FigureError> {
    let mut groups = vec![(
        "paper (Table 7)".to_string(),
        paper_success_pct.map(Some).to_vec(),
    )];
    groups.extend(variants.iter().map(|(name, v)| (name.clone(), v.to_vec())));
    write(
        &out.join("success-by-level"),
        &GroupedBars {
            title: "Table 7: harvesting success by occlusion level".into(),
            x_label: "occlusion level".into(),
            y_label: "harvesting success (%)".into(),
            categories: crate::eval_harvest::LEVELS
                .iter()
                .map(|s| s.to_string())
                .collect(),
            groups,
            y_max: Some(100.0),
            paper_groups: vec![0],
        },
    )
}

/// Figure 17 as stacked bars: the median time of each phase of a pick cycle, the paper's
/// beside each variant's. `phases_s`: to the pre-picking point, cutting and gripping,
/// depositing and returning.
pub fn figure17(
    out: &Path,
    paper_phases_s: [f64; 3],
    variants: &[(String, [Option<f64>; 3])],
) -> Result<Written, FigureError> {
    let mut bars = vec!["paper (Figure 17)".to_string()];
    bars.extend(variants.iter().map(|(n, _)| n.clone()));
    let names = [
        "to the pre-picking point",
        "cutting and gripping",
        "depositing and returning",
    ];
    let components = names
        .iter()
        .enumerate()
        .map(|(k, name)| {
            let mut v = vec![paper_phases_s[k]];
            v.extend(variants.iter().map(|(_, p)| p[k].unwrap_or(0.0)));
            (name.to_string(), v)
        })
        .collect();
    write(
        &out.join("cycle-phases"),
        &StackedBars {
            title: "Figure 17: pick cycle time by phase (median)".into(),
            x_label: "system".into(),
            y_label: "time (s)".into(),
            bars,
            components,
        },
    )
}

/// Table 7 and Figure 17 of an `eval harvest` report folder, from its `report.json` (so the
/// figures of a finished evaluation can be redrawn without running it again).
pub fn from_report(dir: &Path) -> anyhow::Result<Vec<Written>> {
    use anyhow::Context;
    let path = dir.join("report.json");
    let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let report: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    let variants = report["variants"]
        .as_object()
        .ok_or_else(|| anyhow::anyhow!("{}: no variants", path.display()))?;
    let mut success = Vec::new();
    let mut phases = Vec::new();
    for (name, v) in variants {
        let level = |l: &str| v["table7"][l]["success_rate_pct"].as_f64();
        let levels = crate::eval_harvest::LEVELS;
        success.push((
            name.clone(),
            [
                level(levels[0]),
                level(levels[1]),
                level(levels[2]),
                level(levels[3]),
            ],
        ));
        let p50 = |k: &str| v["cycle_s"][k]["p50"].as_f64();
        phases.push((
            name.clone(),
            [
                p50("to_pre_picking_point"),
                p50("cutting_gripping"),
                p50("depositing_returning"),
            ],
        ));
    }
    let paper = crate::eval_harvest::PAPER_TABLE7;
    let fig17 = crate::eval_harvest::PAPER_FIG17_S;
    Ok(vec![
        table7(dir, [paper[0].3, paper[1].3, paper[2].3, paper[3].3], &success)?,
        figure17(dir, [fig17[1], fig17[2], fig17[3]], &phases)?,
    ])
}

/// The histograms of a chaos run: kill to healthy again per stage, and kill to arm stopped
/// (with the 100 ms target). Returns the files written (none for an empty sample).
pub fn chaos(out: &Path, report: &ChaosReport) -> Result<Vec<Written>, FigureError> {
    let mut written = Vec::new();
    let mut by_stage: Vec<(String, Vec<f64>)> = Vec::new();
    for r in &report.rounds {
        let Some(d) = r.restart else { continue };
        let name = r.stage.name().to_string();
        match by_stage.iter_mut().find(|(n, _)| *n == name) {
            Some((_, v)) => v.push(d.as_secs_f64() * 1e3),
            None => by_stage.push((name, vec![d.as_secs_f64() * 1e3])),
        }
    }
    if !by_stage.is_empty() {
        written.push(write(
            &out.join("chaos-restart"),
            &Histogram {
                title: format!("Restart time after a blow (chaos seed {})", report.seed),
                x_label: "kill to healthy again (ms)".into(),
                y_label: "blows".into(),
                samples: by_stage,
                bins: 20,
                markers: vec![],
            },
        )?);
    }
    let stops: Vec<f64> = report
        .stop_times()
        .iter()
        .map(|d| d.as_secs_f64() * 1e3)
        .collect();
    if !stops.is_empty() {
        let sim_excluded = report.rounds.iter().any(|r| r.stage == StageId::Sim);
        written.push(write(
            &out.join("chaos-arm-stop"),
            &Histogram {
                title: format!(
                    "Arm stop after a blow (chaos seed {}{})",
                    report.seed,
                    if sim_excluded {
                        ", world kills left out"
                    } else {
                        ""
                    }
                ),
                x_label: "kill to StopMotion at the controller (ms)".into(),
                y_label: "blows".into(),
                samples: vec![("arm stop".into(), stops)],
                bins: 20,
                markers: vec![("target 100 ms".into(), 100.0)],
            },
        )?);
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::chaos::{Blow, Round};
    use crate::safety::StopPath;
    use std::time::Duration;

    fn dir(name: &str) -> std::path::PathBuf {
        let d = std::env::temp_dir().join(format!("pepper-sup-figures-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    fn svg(w: &Written) -> String {
        std::fs::read_to_string(&w.svg).expect("svg")
    }

    #[test]
    fn table7_and_figure17_carry_the_papers_values_axes_and_legend() {
        let d = dir("t7");
        let w = table7(
            &d,
            [82.85, 77.68, 57.39, 40.0],
            &[("baseline".into(), [Some(90.0), Some(75.0), None, Some(20.0)])],
        )
        .expect("table 7");
        let s = svg(&w);
        for t in [
            "harvesting success (%)",
            "occlusion level",
            "paper (Table 7)",
            "baseline",
            "heavy",
        ] {
            assert!(s.contains(t), "{t} missing");
        }
        assert!(w.png.is_file());
        let w = figure17(
            &d,
            [1.95, 2.35, 5.28],
            &[("baseline".into(), [Some(3.0), Some(1.5), Some(4.0)])],
        )
        .expect("figure 17");
        let s = svg(&w);
        for t in [
            "time (s)",
            "paper (Figure 17)",
            "to the pre-picking point",
            "depositing and returning",
            "9.6",
            "8.5",
        ] {
            assert!(s.contains(t), "{t} missing");
        }
    }

    #[test]
    fn a_report_folder_is_redrawn_from_its_json() {
        let d = dir("report");
        std::fs::create_dir_all(&d).expect("dir");
        let v = serde_json::json!({"variants": {"baseline": {
            "table7": {"none": {"success_rate_pct": 90.0}, "light": {"success_rate_pct": 70.0},
                       "moderate": {"success_rate_pct": null}, "heavy": {"success_rate_pct": 10.0}},
            "cycle_s": {"to_pre_picking_point": {"p50": 2.0}, "cutting_gripping": {"p50": 2.5},
                        "depositing_returning": {"p50": 6.0}}}}});
        std::fs::write(d.join("report.json"), v.to_string()).expect("write");
        let w = from_report(&d).expect("figures");
        assert_eq!(w.len(), 2);
        assert!(
            svg(&w[0]).contains("baseline") && svg(&w[1]).contains("10.5"),
            "{}",
            svg(&w[1])
        );
        assert!(from_report(&dir("missing")).is_err());
    }

    #[test]
    fn chaos_histograms_per_stage_and_for_the_arm_stop() {
        let round = |stage, ms: u64, stop: Option<u64>| Round {
            stage,
            blow: Blow::Kill,
            mid_pick: false,
            restart: Some(Duration::from_millis(ms)),
            arm_stop: stop.map(|s| (Duration::from_millis(s), StopPath::Hwio)),
            stop_issued: stop.is_some(),
        };
        let report = ChaosReport {
            seed: 3,
            rounds: vec![
                round(StageId::Capture, 400, None),
                round(StageId::Hwio, 900, Some(12)),
                round(StageId::Capture, 500, None),
                round(StageId::Planning, 700, Some(30)),
            ],
            ..Default::default()
        };
        let w = chaos(&dir("chaos"), &report).expect("chaos figures");
        assert_eq!(w.len(), 2);
        let s = svg(&w[0]);
        for t in [
            "kill to healthy again (ms)",
            "capture (n = 2)",
            "hwio (n = 1)",
            "planning (n = 1)",
        ] {
            assert!(s.contains(t), "{t} missing");
        }
        let s = svg(&w[1]);
        for t in [
            "kill to StopMotion at the controller (ms)",
            "arm stop (n = 2)",
            "target 100 ms",
        ] {
            assert!(s.contains(t), "{t} missing");
        }
        assert!(chaos(&dir("none"), &ChaosReport::default())
            .expect("empty")
            .is_empty());
    }
}
