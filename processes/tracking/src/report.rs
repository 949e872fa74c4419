//! `pepper eval tracking`: the paper's tracking experiments (Tables 3-6 and the 3D stage) on
//! synthetic sequences with ground truth, for the `paper` and `default` presets side by side,
//! written as a Markdown report plus the MOTChallenge files of Table 4 for py-motmetrics.

use crate::depth::DepthInput;
use crate::eval::{kalman_filtered, kalman_noise_ratios, kalman_noise_ratios_with, score, Scores};
use crate::mot::{write_file, MotRow};
use crate::offline::{format_results, track_mot_rows};
#[cfg(test)]
use crate::synth::crossing;
use crate::synth::{crossing_eval, generate, normal, Scenario, SynthParams, SynthSequence, SCENARIOS};
use crate::synth3d::{Frame3d, Scene3d, Scene3dParams};
use crate::tracker::{noise_matrices, Tracker};
use anyhow::Context as _;
use pepper_config::{JunctionDepth, TrackingConfig, TrackingPreset};
use pepper_report::figures::{Curve, LineLook, LinePanels, Panel};
use pepper_shared_types::stats::percentile_sorted;
use rand::SeedableRng;
use std::fmt::Write as _;
use std::path::PathBuf;

/// Camera rate of the 3D scenes, for times in seconds.
pub const FPS: f64 = 30.0;

/// Run the paper's tracking experiments and write the report.
#[derive(Debug, Clone, clap::Args)]
pub struct EvalTrackingArgs {
    /// Directory for report.md and the MOTChallenge files.
    #[arg(long, value_name = "DIR", default_value = "target/eval/tracking")]
    pub out: PathBuf,
    /// Seeds per scenario (each seed is a different sequence).
    #[arg(long, default_value_t = 3)]
    pub seeds: u64,
    /// Frames per sequence (the paper's Table 4 has 300).
    #[arg(long, default_value_t = 300)]
    pub frames: u32,
}

fn preset_cfg(p: TrackingPreset, iou_only: bool) -> TrackingConfig {
    let mut c = TrackingConfig::preset(p);
    c.iou_only = iou_only;
    c
}

fn add(a: &mut Scores, b: &Scores) {
    a.frames += b.frames;
    a.gt_boxes += b.gt_boxes;
    a.hyp_boxes += b.hyp_boxes;
    a.matches += b.matches;
    a.misses += b.misses;
    a.false_positives += b.false_positives;
    a.id_switches += b.id_switches;
    a.idtp += b.idtp;
    a.pairs += b.pairs;
    a.pair_id_matches += b.pair_id_matches;
    a.pair_id_switches += b.pair_id_switches;
}

/// Sums of several sequences' scores, with the ratios recomputed from the sums.
fn total(parts: &[Scores]) -> Scores {
    let mut t = Scores::default();
    for p in parts {
        add(&mut t, p);
    }
    t.finish_ratios();
    t
}

fn run_scored(seqs: &[SynthSequence], cfg: &TrackingConfig) -> anyhow::Result<(Scores, Vec<Vec<MotRow>>)> {
    let mut parts = Vec::new();
    let mut results = Vec::new();
    for s in seqs {
        let (res, _) = track_mot_rows(&s.det, cfg, None)?;
        parts.push(score(&s.gt, &res, 0.5));
        results.push(res);
    }
    Ok((total(&parts), results))
}

/// The scenarios of Table 4: the table of [`crate::synth::SCENARIOS`] with `crossing` after
/// `cluster`.
pub fn scenarios(seeds: u64, frames: u32) -> Vec<(&'static str, &'static str, Vec<SynthSequence>)> {
    let mut out: Vec<_> = SCENARIOS
        .iter()
        .map(|&(s, name, _)| {
            let seqs = (0..seeds)
                .map(|seed| {
                    generate(&SynthParams {
                        frames,
                        ..s.params(seed)
                    })
                })
                .collect();
            (name, s.description(), seqs)
        })
        .collect();
    out.insert(
        3,
        (
            "crossing",
            "4 pairs of 50 px boxes passing each other at 10 px/frame, rows 0.2 h apart: the boxes \
             overlap for ~8 frames",
            (0..seeds).map(crossing_eval).collect(),
        ),
    );
    out
}

/// Paper Table 3 (theta, pairs, ID matches, ID switches, rate %).
pub const PAPER_TABLE3: [(f64, u32, u32, u32, f64); 5] = [
    (0.1, 400, 400, 0, 100.0),
    (0.3, 400, 400, 0, 100.0),
    (0.5, 400, 376, 24, 94.0),
    (0.7, 400, 260, 140, 65.0),
    (0.9, 400, 41, 359, 10.25),
];
/// Paper Table 5 (q, R_ns, R_nr) with R = 10 I2.
pub const PAPER_TABLE5: [(f64, f64, f64); 5] = [
    (0.001, 0.2437, 0.9344),
    (0.01, 0.4658, 0.7680),
    (0.1, 0.6198, 0.7289),
    (1.0, 0.7271, 0.5417),
    (10.0, 0.7728, 0.3864),
];
/// Paper Table 6 (r, R_ns, R_nr) with Q = 0.01 I4.
pub const PAPER_TABLE6: [(f64, f64, f64); 5] = [
    (0.1, 0.7769, 0.5478),
    (1.0, 0.5155, 0.7338),
    (5.0, 0.8843, 0.6074),
    (10.0, 0.7101, 0.6972),
    (50.0, 0.5585, 0.7842),
];

/// The paper's 60-frame breeze sequence, synthesised: a junction swaying a few pixels with
/// detector jitter; the x coordinate is what Tables 5 and 6 score.
pub fn breeze_track(seed: u64) -> Vec<[f64; 2]> {
    breeze_track_frames(seed, 60)
}

/// [`breeze_track`] of any length.
pub fn breeze_track_frames(seed: u64, frames: usize) -> Vec<[f64; 2]> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..frames)
        .map(|t| {
            let t = t as f64;
            let sway = (t / 9.0).sin() + 0.3 * (t / 3.7).sin();
            [
                640.0 + sway + normal(&mut rng, 2.5),
                360.0 + 0.5 * sway + normal(&mut rng, 2.5),
            ]
        })
        .collect()
}

/// Statistics of one 3D variant (raw, 3-sigma mean, smoothed).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PointStats {
    pub samples: u64,
    pub mean_mm: f64,
    pub p95_mm: f64,
    pub max_mm: f64,
    /// RMS of the frame-to-frame change of the error vector, mm: how far the target handed to
    /// the arm jumps between frames beyond the junction's own motion.
    pub jitter_mm: f64,
}

fn point_stats(errors: &mut [f64], jumps: &[f64]) -> PointStats {
    if errors.is_empty() {
        return PointStats::default();
    }
    errors.sort_by(f64::total_cmp);
    let n = errors.len();
    PointStats {
        samples: n as u64,
        mean_mm: errors.iter().sum::<f64>() / n as f64,
        p95_mm: percentile_sorted(errors, 95.0).unwrap_or(0.0),
        max_mm: errors[n - 1],
        jitter_mm: if jumps.is_empty() {
            0.0
        } else {
            (jumps.iter().map(|j| j * j).sum::<f64>() / jumps.len() as f64).sqrt()
        },
    }
}

/// The 3D stage against ground truth.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Point3dReport {
    pub raw: PointStats,
    pub three_sigma: PointStats,
    pub smoothed: PointStats,
    /// Smoothed error over the frames a track is flagged stable (what planning may act on).
    pub stable: PointStats,
    /// Time from a track's first detection to its first stable frame, s (median, max), and
    /// the tracks that became stable of those seen.
    pub to_stable_median_s: f64,
    pub to_stable_max_s: f64,
    pub tracks_stable: u32,
    pub tracks: u32,
    pub frames_with_outlier_rejected: u64,
}

/// Per track: its target, first frame, first stable frame, and the previous error vector of
/// each estimate.
type TrackSeen = (usize, u32, Option<u32>, [Option<[f64; 3]>; 4]);

/// Ratios of one noise setting on one track.
type RatioFn<'a> = &'a dyn Fn(&[[f64; 2]]) -> Option<(f64, f64)>;

/// Steps a fresh tracker with depth through `frames` frames of the scene `params` describes,
/// showing each frame and the tracker after its step to `visit`.
fn replay_scene(
    cfg: &TrackingConfig,
    params: Scene3dParams,
    frames: u32,
    mut visit: impl FnMut(u32, &Tracker, &Frame3d, &Scene3dParams),
) -> anyhow::Result<()> {
    let mut scene = Scene3d::new(params);
    let (w, h) = (scene.params.width_px, scene.params.height_px);
    let mut tracker = Tracker::new(cfg, 1)?;
    let mut f = Frame3d::default();
    for frame in 0..frames {
        scene.next_frame(&mut f);
        let plane = crate::depth::DepthPlane::new(w, h, &f.depth_z16)?;
        let depth = DepthInput::new(plane, scene.intrinsics, 0.001)?;
        tracker.step(&f.detections, 1.0, Some(&depth))?;
        visit(frame, &tracker, &f, &scene.params);
    }
    Ok(())
}

/// Runs the tracker with depth on synthetic 3D scenes and scores its picking points.
pub fn evaluate_3d(cfg: &TrackingConfig, seeds: u64, frames: u32) -> anyhow::Result<Point3dReport> {
    let dist = |a: [f64; 3], b: [f64; 3]| {
        ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
    };
    let mut errs: [Vec<f64>; 4] = Default::default();
    let mut jumps: [Vec<f64>; 4] = Default::default();
    let mut to_stable = Vec::new();
    let mut rep = Point3dReport::default();
    for seed in 0..seeds {
        // Per track id: target, first frame, stable-at frame, previous error vectors.
        let mut info: std::collections::HashMap<u64, TrackSeen> = Default::default();
        replay_scene(
            cfg,
            Scene3dParams::peppers(seed),
            frames,
            |frame, tracker, f, _| {
                for t in tracker.tracks() {
                    let Some(di) = t.detection_index else { continue };
                    let target = f.detection_target[di];
                    let e = info.entry(t.id).or_insert((target, frame, None, [None; 4]));
                    let truth = f.truth_mm[target];
                    let stable = t.points.is_stable();
                    if stable && e.2.is_none() {
                        e.2 = Some(frame);
                    }
                    if t.last_point.rejected > 0 {
                        rep.frames_with_outlier_rejected += 1;
                    }
                    let est = [
                        t.last_point.raw_mm,
                        t.last_point.filtered_mm,
                        t.points.smoothed_mm(),
                        if stable { t.points.smoothed_mm() } else { None },
                    ];
                    for k in 0..4 {
                        let Some(p) = est[k] else {
                            e.3[k] = None;
                            continue;
                        };
                        let ev = [p[0] - truth[0], p[1] - truth[1], p[2] - truth[2]];
                        errs[k].push(dist(p, truth));
                        if let Some(prev) = e.3[k] {
                            jumps[k].push(dist(ev, prev));
                        }
                        e.3[k] = Some(ev);
                    }
                }
            },
        )?;
        for (_, first, stable_at, _) in info.values() {
            rep.tracks += 1;
            if let Some(s) = stable_at {
                rep.tracks_stable += 1;
                to_stable.push((s - first + 1) as f64 / FPS);
            }
        }
    }
    let [e0, e1, e2, e3] = &mut errs;
    rep.raw = point_stats(e0, &jumps[0]);
    rep.three_sigma = point_stats(e1, &jumps[1]);
    rep.smoothed = point_stats(e2, &jumps[2]);
    rep.stable = point_stats(e3, &jumps[3]);
    to_stable.sort_by(f64::total_cmp);
    if !to_stable.is_empty() {
        rep.to_stable_median_s = percentile_sorted(&to_stable, 50.0).unwrap_or(0.0);
        rep.to_stable_max_s = to_stable[to_stable.len() - 1];
    }
    Ok(rep)
}

/// The jaws' capture box of the simulated end-effector, camera frame (mm): 25 mm opening less
/// a 6 mm peduncle across, the jaw half height, the depth tolerance (tools/tracking).
pub const CAPTURE_BOX_MM: [f64; 3] = [9.5, 8.0, 10.0];

/// Names of the occlusion levels of [`Scene3dParams::behind_leaves`].
pub const OCCLUSION_LEVELS: [&str; 4] = ["none", "light", "moderate", "heavy"];

/// Stable picking points per occlusion level: (points, inside the capture box, median error
/// mm, mean point confidence).
pub type OcclusionRow = (u64, u64, f64, f64);

/// Runs the tracker on scenes with leaves in front of the junctions and scores the stable
/// smoothed points per occlusion level.
pub fn evaluate_occlusion(
    cfg: &TrackingConfig,
    seeds: u64,
    frames: u32,
) -> anyhow::Result<[OcclusionRow; 4]> {
    let mut errs: [Vec<f64>; 4] = Default::default();
    let mut inside = [0u64; 4];
    let mut conf = [0.0f64; 4];
    for seed in 0..seeds {
        replay_scene(
            cfg,
            Scene3dParams::behind_leaves(seed),
            frames,
            |_, tracker, f, params| {
                for t in tracker.tracks() {
                    let (Some(di), Some(p)) = (t.detection_index, t.points.smoothed_mm()) else {
                        continue;
                    };
                    if !t.points.is_stable() {
                        continue;
                    }
                    let target = f.detection_target[di];
                    let level = params.level_of(target);
                    let e = [0, 1, 2].map(|a| p[a] - f.truth_mm[target][a]);
                    errs[level].push((e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt());
                    inside[level] += u64::from((0..3).all(|a| e[a].abs() < CAPTURE_BOX_MM[a]));
                    conf[level] += t.points.confidence();
                }
            },
        )?;
    }
    Ok([0, 1, 2, 3].map(|l| {
        let n = errs[l].len();
        errs[l].sort_by(f64::total_cmp);
        let median = percentile_sorted(&errs[l], 50.0).unwrap_or(0.0);
        (n as u64, inside[l], median, conf[l] / n.max(1) as f64)
    }))
}

fn pct(x: f64) -> String {
    format!("{:.2}", 100.0 * x)
}

/// A file of the report: path relative to the output directory, contents.
pub type ReportFile = (String, Vec<u8>);

/// Builds the report; `progress` gets one line per experiment. Returns the Markdown and the
/// MOTChallenge files (relative path, text) of Table 4.
pub fn build_report(
    seeds: u64,
    frames: u32,
    mut progress: impl FnMut(&str),
) -> anyhow::Result<(String, Vec<ReportFile>)> {
    let seeds = seeds.max(1);
    let mut md = String::new();
    let mut files = Vec::new();
    let presets = [TrackingPreset::Paper, TrackingPreset::Default];
    writeln!(
        md,
        "# Tracking evaluation (`pepper eval tracking --seeds {seeds}`)\n\n\
         Synthetic sequences with ground truth (`processes/tracking/src/synth.rs`, `synth3d.rs`), \
         {seeds} seed(s) per scenario, summed. Scored at IoU 0.5 against ground truth with the \
         py-motmetrics matching rules (`eval.rs`). `paper` is the paper's exact setting, \
         `default` the shipped one (box-size noise model, predicted box, IoU gate 0.3, one global \
         assignment with IoU recovery, confirmation after 2 hits, base-frame state, junction \
         depth behind the occluder, MAD outlier rule, K = 5).\n"
    )?;

    // Table 3.
    writeln!(
        md,
        "## Table 3: IoU threshold theta\n\n\
         A *pair* is a ground-truth object present in two consecutive frames; an *ID match* when it \
         is matched to the same track id in both, an *ID switch* otherwise (a lost match counts, as \
         the paper's 359 of 400 at theta = 0.9 imply). The gate theta replaces each preset's own."
    )?;
    for (scenario, params) in [
        ("peppers in a breeze", Scenario::Peppers),
        ("peppers on a still day", Scenario::PeppersCalm),
    ] {
        progress(&format!("table 3: {scenario}"));
        let seqs: Vec<SynthSequence> = (0..seeds)
            .map(|s| {
                generate(&SynthParams {
                    frames,
                    ..params.params(s)
                })
            })
            .collect();
        writeln!(
            md,
            "\n### {scenario}\n\n\
             | theta | paper: pairs | paper: ID matches | paper: switches | paper: rate % | method | pairs | ID matches | switches | rate % | IDF1 |\n\
             |---|---|---|---|---|---|---|---|---|---|---|"
        )?;
        for (theta, pp, pm, ps, pr) in PAPER_TABLE3 {
            let rows = [
                (TrackingPreset::Paper, true),
                (TrackingPreset::Paper, false),
                (TrackingPreset::Default, false),
            ];
            for (k, (p, iou_only)) in rows.iter().enumerate() {
                let mut cfg = preset_cfg(*p, *iou_only);
                cfg.iou_gate = theta;
                let (s, _) = run_scored(&seqs, &cfg)?;
                let paper_cols = if k == 0 {
                    format!("{theta} | {pp} | {pm} | {ps} | {pr}")
                } else {
                    " | | | | ".to_string()
                };
                writeln!(
                    md,
                    "| {paper_cols} | {p}, {} | {} | {} | {} | {} | {:.3} |",
                    if *iou_only { "IoU only" } else { "fusion" },
                    s.pairs,
                    s.pair_id_matches,
                    s.pair_id_switches,
                    pct(s.id_matching_rate),
                    s.idf1
                )?;
            }
        }
    }

    // Table 4.
    writeln!(
        md,
        "\n## Table 4: IoU-only vs. fusion\n\n\
         Paper (300 annotated frames): IoU-only (theta = 0.5): 40 ID switches, association accuracy \
         84.47 %, miss rate 19.5 %; fusion: 18, 92.48 %, 22.67 %.\n\n\
         *ID switches* are CLEAR-MOT switches; *association accuracy* = (matches - switches) / \
         matches; *miss rate* = misses / ground-truth boxes. MOTA and IDF1 as py-motmetrics defines \
         them; the sequences and results are written under `mot/` for \
         `tools/eval/motmetrics_score.py`.\n\n\
         | scenario | method | gt boxes | ID switches | assoc. acc. % | miss rate % | MOTA | IDF1 |\n\
         |---|---|---|---|---|---|---|---|"
    )?;
    for (name, _, seqs) in scenarios(seeds, frames) {
        progress(&format!("table 4: {name}"));
        for (si, s) in seqs.iter().enumerate() {
            files.push((format!("mot/{name}-{si}/gt.txt"), gt_text(&s.gt).into_bytes()));
            files.push((format!("mot/{name}-{si}/det.txt"), gt_text(&s.det).into_bytes()));
        }
        for p in presets {
            for iou_only in [true, false] {
                let cfg = preset_cfg(p, iou_only);
                let (s, results) = run_scored(&seqs, &cfg)?;
                let method = format!("{p}, {}", if iou_only { "IoU only" } else { "fusion" });
                for (si, r) in results.iter().enumerate() {
                    let tag = format!("{p}-{}", if iou_only { "iou" } else { "fusion" });
                    files.push((
                        format!("mot/{name}-{si}/{tag}.txt"),
                        format_results(r).into_bytes(),
                    ));
                }
                writeln!(
                    md,
                    "| {name} | {method} | {} | {} | {} | {} | {:.3} | {:.3} |",
                    s.gt_boxes,
                    s.id_switches,
                    pct(s.association_accuracy),
                    pct(s.miss_rate),
                    s.mota,
                    s.idf1
                )?;
            }
        }
    }
    writeln!(md, "\nScenarios:\n")?;
    for (name, what, _) in scenarios(1, 10) {
        writeln!(md, "- `{name}`: {what}")?;
    }

    // Tables 5 and 6.
    progress("tables 5 and 6: Kalman q and r");
    let tracks: Vec<Vec<[f64; 2]>> = (0..seeds).map(breeze_track).collect();
    let mean_ratios = |f: RatioFn<'_>| {
        let v: Vec<(f64, f64)> = tracks.iter().filter_map(|t| f(t)).collect();
        let n = v.len().max(1) as f64;
        (
            v.iter().map(|x| x.0).sum::<f64>() / n,
            v.iter().map(|x| x.1).sum::<f64>() / n,
        )
    };
    writeln!(
        md,
        "\n## Tables 5 and 6: Kalman noise (60-frame breeze track, x coordinate)\n\n\
         R_ns = sigma_kf / sigma_obs (lower: smoother), R_nr = sigma_res / sigma_obs (Eqs. 18-19); \
         mean over {seeds} synthetic tracks (a sway of about 1 px under a detector jitter of 2.5 px std: the paper's ratios say its track was noise-dominated).\n\n\
         | q (R = 10 I2) | paper R_ns | paper R_nr | R_ns | R_nr |\n|---|---|---|---|---|"
    )?;
    for (q, pns, pnr) in PAPER_TABLE5 {
        let (ns, nr) = mean_ratios(&|t| kalman_noise_ratios(t, q, 10.0));
        writeln!(md, "| {q} | {pns} | {pnr} | {ns:.4} | {nr:.4} |")?;
    }
    writeln!(
        md,
        "\n| r (Q = 0.01 I4) | paper R_ns | paper R_nr | R_ns | R_nr |\n|---|---|---|---|---|"
    )?;
    for (r, pns, pnr) in PAPER_TABLE6 {
        let (ns, nr) = mean_ratios(&|t| kalman_noise_ratios(t, 0.01, r));
        writeln!(md, "| {r} | {pns} | {pnr} | {ns:.4} | {nr:.4} |")?;
    }
    let def = TrackingConfig::preset(TrackingPreset::Default);
    for h in [30.0, 60.0] {
        let (q, r) = noise_matrices(&def.kalman, h, 1.0);
        let (ns, nr) = mean_ratios(&|t| kalman_noise_ratios_with(t, &q, &r));
        writeln!(
            md,
            "| default preset, box height {h} px (R = {:.2} I2) | | | {ns:.4} | {nr:.4} |",
            r[(0, 0)]
        )?;
    }

    // Figures 10 and 11 (pepper_report: axes, units, legends; PNG and SVG).
    let figure = |stem: &str, fig: &LinePanels, files: &mut Vec<(String, Vec<u8>)>| -> anyhow::Result<()> {
        let (png, svg) = pepper_report::figures::render(fig)?;
        files.push((format!("{stem}.png"), png));
        files.push((format!("{stem}.svg"), svg.into_bytes()));
        Ok(())
    };
    let frames_of =
        |v: &[f64]| -> Vec<(f64, f64)> { v.iter().enumerate().map(|(i, y)| (i as f64, *y)).collect() };
    let obs_x: Vec<f64> = tracks[0].iter().map(|p| p[0]).collect();
    let mut panels = Vec::new();
    for (i, (q, _, _)) in PAPER_TABLE5.iter().enumerate() {
        let f = kalman_filtered(
            &tracks[0],
            &(nalgebra::Matrix4::identity() * *q),
            &(nalgebra::Matrix2::identity() * 10.0),
        );
        let fx: Vec<f64> = f.iter().map(|p| p[0]).collect();
        panels.push(Panel {
            note: format!("q = {q}"),
            y_label: "x (px)".into(),
            series: vec![
                Curve {
                    name: "observed".into(),
                    points: frames_of(&obs_x),
                    look: LineLook::Observed,
                },
                Curve {
                    name: format!("Kalman, Q = {q} I4"),
                    points: frames_of(&fx),
                    look: LineLook::Line(i),
                },
            ],
        });
    }
    let fig10 = LinePanels {
        title: "Figure 10: Kalman filter under different process noise (R = 10 I2)".into(),
        x_label: "frame".into(),
        panels,
        panel_height_px: 130,
        width_px: 860,
    };
    figure("figure10", &fig10, &mut files)?;
    let long = breeze_track_frames(0, 300);
    let f11 = kalman_filtered(
        &long,
        &(nalgebra::Matrix4::identity() * 0.01),
        &nalgebra::Matrix2::identity(),
    );
    let axis = |v: &[[f64; 2]], k: usize| -> Vec<f64> { v.iter().map(|p| p[k]).collect() };
    let fig11 = LinePanels {
        title: "Figure 11: observed and Kalman-filtered track (Q = 0.01 I4, R = I2)".into(),
        x_label: "frame".into(),
        panels: ["x (px)", "y (px)"]
            .iter()
            .enumerate()
            .map(|(k, label)| Panel {
                note: String::new(),
                y_label: (*label).into(),
                series: vec![
                    Curve {
                        name: "observed".into(),
                        points: frames_of(&axis(&long, k)),
                        look: LineLook::Observed,
                    },
                    Curve {
                        name: "Kalman-filtered".into(),
                        points: frames_of(&axis(&f11, k)),
                        look: LineLook::Line(1),
                    },
                ],
            })
            .collect(),
        panel_height_px: 190,
        width_px: 860,
    };
    figure("figure11", &fig11, &mut files)?;
    writeln!(
        md,
        "\n![Figure 10](figure10.png)\n\n*Figure 10 (`figure10.png`, `figure10.svg`)*: the image-plane x \
         coordinate of the 60-frame track (grey) and its Kalman estimate for q = 0.001, 0.01, 0.1, 1, 10 \
         (top to bottom; R = 10 I2), against the frame number.\n\n![Figure 11](figure11.png)\n\n*Figure 11 \
         (`figure11.png`, `figure11.svg`)*: x (top) and y (bottom) in image pixels over 300 frames, \
         observed (grey) and filtered with Q = 0.01 I4, R = I2."
    )?;

    // The 3D stage.
    writeln!(
        md,
        "\n## The 3D stage: picking points against ground truth\n\n\
         6 junctions at 0.35-0.8 m swaying 6 mm, 640x480, depth noise 6 mm x z^2 (z in m), 10 % \
         holes, 8 % of frames per target with the whole patch 40-250 mm too near (a leaf in \
         front), 1 px detector jitter, 5 % misses; {frames} frames at {FPS} FPS per seed. Error = \
         distance to the true junction; jitter = RMS of the frame-to-frame change of the error \
         vector. *stable* is the smoothed point over the frames the track is flagged stable. \
         The paper reports 0.22 s of coordinate convergence (Figure 17).\n\n\
         | preset | stage | samples | mean mm | p95 mm | max mm | jitter mm |\n|---|---|---|---|---|---|---|"
    )?;
    let mut stable_lines = String::new();
    for p in presets {
        progress(&format!("3D stage: {p}"));
        let r = evaluate_3d(&TrackingConfig::preset(p), seeds, frames)?;
        for (name, s) in [
            ("raw back-projection", r.raw),
            ("after outlier rejection (mean of inliers)", r.three_sigma),
            ("after exponential smoothing", r.smoothed),
            ("smoothed, while flagged stable", r.stable),
        ] {
            writeln!(
                md,
                "| {p} | {name} | {} | {:.2} | {:.2} | {:.2} | {:.2} |",
                s.samples, s.mean_mm, s.p95_mm, s.max_mm, s.jitter_mm
            )?;
        }
        writeln!(
            stable_lines,
            "| {p} | {} of {} | {:.3} | {:.3} |",
            r.tracks_stable, r.tracks, r.to_stable_median_s, r.to_stable_max_s
        )?;
    }
    writeln!(
        md,
        "\n| preset | tracks stable | first detection to stable, median s | max s |\n|---|---|---|---|\n{stable_lines}"
    )?;

    // Picking points behind leaves.
    writeln!(
        md,
        "\n## Picking points behind leaves\n\n\
         The same scenes with a leaf 40 mm in front of each junction covering 0, 15, 40 or 70 % of its \
         patch from one side (two junctions per level, no whole-patch outliers). Stable smoothed \
         points inside the jaws' capture box (|x| < {}, |y| < {}, |z| < {} mm, camera frame). \
         `center median` is the paper's depth at the box center (the default preset before it \
         looked past the leaf).\n\n\
         | preset | junction depth | level | stable points | inside the capture box % | median error mm | mean confidence |\n\
         |---|---|---|---|---|---|---|",
        CAPTURE_BOX_MM[0], CAPTURE_BOX_MM[1], CAPTURE_BOX_MM[2]
    )?;
    for (p, depth) in [
        (TrackingPreset::Paper, JunctionDepth::CenterMedian),
        (TrackingPreset::Default, JunctionDepth::CenterMedian),
        (TrackingPreset::Default, JunctionDepth::BehindOccluder),
    ] {
        progress(&format!("behind leaves: {p}, {depth:?}"));
        let cfg = TrackingConfig {
            junction_depth: depth,
            ..TrackingConfig::preset(p)
        };
        let rows = evaluate_occlusion(&cfg, seeds, frames)?;
        let name = match depth {
            JunctionDepth::CenterMedian => "center median",
            JunctionDepth::BehindOccluder => "behind occluder",
        };
        for (level, (n, ok, median, conf)) in OCCLUSION_LEVELS.iter().zip(rows) {
            writeln!(
                md,
                "| {p} | {name} | {level} | {n} | {} | {median:.1} | {conf:.2} |",
                pct(ok as f64 / n.max(1) as f64)
            )?;
        }
    }
    Ok((md, files))
}

/// Ground truth or detections as MOTChallenge text (`frame,id,x,y,w,h,conf,-1,-1,-1`).
fn gt_text(rows: &[MotRow]) -> String {
    let mut s = String::new();
    for r in rows {
        let _ = writeln!(
            s,
            "{},{},{:.3},{:.3},{:.3},{:.3},{:.4},-1,-1,-1",
            r.frame, r.id, r.x_px, r.y_px, r.w_px, r.h_px, r.conf
        );
    }
    s
}

/// Runs `pepper eval tracking`.
pub fn run_eval_tracking(args: &EvalTrackingArgs) -> anyhow::Result<()> {
    anyhow::ensure!(args.seeds >= 1, "--seeds must be at least 1");
    anyhow::ensure!(args.frames >= 10, "--frames must be at least 10");
    let start = std::time::Instant::now();
    let (md, files) = build_report(args.seeds, args.frames, |line| {
        eprintln!("[{:6.1} s] {line}", start.elapsed().as_secs_f64())
    })?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    for (rel, text) in &files {
        let path = args.out.join(rel);
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))?;
    }
    let report = args.out.join("report.md");
    write_file(&report, &md)?;
    eprintln!(
        "wrote {} and {} MOTChallenge files in {:.1} s",
        report.display(),
        files.len(),
        start.elapsed().as_secs_f64()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_3d_stage_beats_raw_back_projection() {
        let r = evaluate_3d(&TrackingConfig::preset(TrackingPreset::Default), 1, 120).expect("runs");
        assert!(r.tracks >= 6 && r.tracks_stable >= 6, "{r:?}");
        assert!(r.raw.samples > 500);
        // Outlier rejection and smoothing cut the error tail and the jitter.
        assert!(r.smoothed.p95_mm < r.raw.p95_mm, "{r:?}");
        assert!(r.smoothed.jitter_mm < 0.5 * r.raw.jitter_mm, "{r:?}");
        assert!(r.stable.max_mm < 15.0, "{r:?}");
        assert!(r.to_stable_median_s > 0.0 && r.to_stable_median_s < 1.0);
    }

    #[test]
    fn report_has_every_table() {
        let (md, files) = build_report(1, 40, |_| {}).expect("builds");
        for t in [
            "Table 3",
            "Table 4",
            "Tables 5 and 6",
            "The 3D stage",
            "Picking points behind leaves",
            "| 0.9 | 400 | 41 |",
        ] {
            assert!(md.contains(t), "{t}");
        }
        assert!(files.iter().any(|(p, _)| p == "mot/peppers-0/gt.txt"));
        assert!(files
            .iter()
            .any(|(p, _)| p == "mot/crossing-0/default-fusion.txt"));
    }
}

#[cfg(test)]
mod occlusion_tests {
    use super::*;

    /// The default preset's junction depth keeps heavily covered junctions inside the jaws
    /// where the center median reads the leaf.
    #[test]
    fn looking_past_the_leaf_keeps_covered_junctions_in_reach() {
        let run = |depth| {
            let cfg = TrackingConfig {
                junction_depth: depth,
                ..TrackingConfig::preset(TrackingPreset::Default)
            };
            evaluate_occlusion(&cfg, 1, 90).expect("runs")
        };
        let old = run(JunctionDepth::CenterMedian);
        let new = run(JunctionDepth::BehindOccluder);
        let share = |r: &OcclusionRow| r.1 as f64 / r.0.max(1) as f64;
        assert!(share(&old[3]) < 0.2, "center median, heavy: {old:?}");
        assert!(share(&new[3]) > 0.8, "behind occluder, heavy: {new:?}");
        for l in 0..3 {
            assert!(
                share(&new[l]) >= share(&old[l]) - 0.02,
                "level {l}: {old:?} vs {new:?}"
            );
        }
        // Confidence falls with the share of the fruit that shows.
        assert!(new[0].3 > new[3].3 + 0.2, "{new:?}");
    }
}

#[cfg(test)]
mod crossing_tests {
    use super::*;

    #[test]
    fn default_keeps_identities_through_crossings_where_iou_only_swaps() {
        let seqs: Vec<SynthSequence> = (0..3)
            .map(|s| crossing(4, 61, 10.0, 50.0, 0.2, 0.03, s))
            .collect();
        let score_of = |p, iou_only| run_scored(&seqs, &preset_cfg(p, iou_only)).expect("runs").0;
        let paper_iou = score_of(TrackingPreset::Paper, true);
        let default_iou = score_of(TrackingPreset::Default, true);
        let default = score_of(TrackingPreset::Default, false);
        assert!(
            paper_iou.id_switches > 10 && paper_iou.idf1 < 0.8,
            "{paper_iou:?}"
        );
        assert_eq!(default.id_switches, 0, "{default:?}");
        assert!(
            default.idf1 > 0.99 && default.idf1 >= default_iou.idf1,
            "{default:?}"
        );
    }

    #[test]
    fn default_is_at_least_as_good_as_iou_only_on_every_scenario() {
        for (name, _, seqs) in scenarios(1, 150) {
            let score_of = |p, iou_only| run_scored(&seqs, &preset_cfg(p, iou_only)).expect("runs").0;
            let default = score_of(TrackingPreset::Default, false);
            for (p, iou_only) in [(TrackingPreset::Paper, true), (TrackingPreset::Default, true)] {
                let other = score_of(p, iou_only);
                assert!(
                    default.idf1 >= other.idf1 - 0.005,
                    "{name}: default {:.3} < {p} IoU-only {:.3}",
                    default.idf1,
                    other.idf1
                );
            }
            // The plain IoU tracker of tools/eval/reference_tracker.py (gate 0.3, coasting 5
            // frames), the baseline of the real-sequence evaluation in docs/tracking.md.
            let plain = TrackingConfig {
                iou_gate: 0.3,
                max_frames_missing: 5,
                ..preset_cfg(TrackingPreset::Paper, true)
            };
            let plain = run_scored(&seqs, &plain).expect("runs").0;
            assert!(
                default.idf1 >= plain.idf1 - 0.005,
                "{name}: default {:.3} < plain IoU {:.3}",
                default.idf1,
                plain.idf1
            );
        }
    }
}
