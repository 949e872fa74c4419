//! The cross-check of docs/tracking.md, as a test CI runs: py-motmetrics 1.4.0 (the reference
//! implementation of CLEAR-MOT and IDF1, from `tools/requirements-ci.txt`) scores the same
//! MOTChallenge files as our scorer (`eval.rs`), through the same script a person runs
//! (`tools/eval/motmetrics_score.py`), and must print the same MOTA, IDF1 and ID switches on
//! every scenario of Table 4 and every method.

use pepper_config::{TrackingConfig, TrackingPreset};
use pepper_tracking::eval::score;
use pepper_tracking::mot::{parse_mot, MotRow};
use pepper_tracking::offline::{format_results, track_mot_rows};
use pepper_tracking::report::scenarios;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;
use std::process::Command;

const FRAMES: u32 = 60;

/// Ground truth as `pepper eval tracking` writes it.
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

#[test]
fn py_motmetrics_agrees_with_our_scorer_on_every_scenario_and_method() {
    let Some(python) = pepper_test_fixture::prereq::venv_python("motmetrics cross-check", &["motmetrics"])
    else {
        return;
    };
    let root = pepper_test_fixture::repo_root();
    let dir = std::env::temp_dir().join(format!("pepper-motmetrics-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);

    // Our figures, from the files as written (3 decimals), so both scorers read the same boxes.
    let mut ours: BTreeMap<(String, String), (f64, f64, u64)> = BTreeMap::new();
    for (name, _, seqs) in scenarios(1, FRAMES) {
        let s = &seqs[0];
        let seq_dir = dir.join("mot").join(format!("{name}-0"));
        std::fs::create_dir_all(&seq_dir).expect("temp dir");
        let gt_txt = gt_text(&s.gt);
        std::fs::write(seq_dir.join("gt.txt"), &gt_txt).expect("write gt");
        let gt = parse_mot(&gt_txt, Path::new("gt.txt")).expect("our gt parses");
        for preset in [TrackingPreset::Paper, TrackingPreset::Default] {
            for iou_only in [true, false] {
                let mut cfg = TrackingConfig::preset(preset);
                cfg.iou_only = iou_only;
                let (res, _) = track_mot_rows(&s.det, &cfg, None).expect("tracks");
                let tag = format!("{preset}-{}", if iou_only { "iou" } else { "fusion" });
                let text = format_results(&res);
                std::fs::write(seq_dir.join(format!("{tag}.txt")), &text).expect("write results");
                let hyp = parse_mot(&text, Path::new("res.txt")).expect("our results parse");
                let sc = score(&gt, &hyp, 0.5);
                ours.insert((name.to_string(), tag), (sc.mota, sc.idf1, sc.id_switches));
            }
        }
    }

    let out = Command::new(&python)
        .arg(root.join("tools/eval/motmetrics_score.py"))
        .arg(&dir)
        .output()
        .expect("run motmetrics_score.py");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "motmetrics_score.py failed: {}\n{stdout}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut theirs: BTreeMap<(String, String), (f64, f64, u64)> = BTreeMap::new();
    for line in stdout.lines().skip(2) {
        let cells: Vec<&str> = line.trim_matches('|').split('|').map(str::trim).collect();
        let [scenario, method, mota, idf1, switches] = cells[..] else {
            panic!("unexpected line {line:?} in\n{stdout}");
        };
        let num = |t: &str| t.parse::<f64>().unwrap_or_else(|_| panic!("{t:?} in {line:?}"));
        theirs.insert(
            (scenario.to_string(), method.to_string()),
            (num(mota), num(idf1), num(switches) as u64),
        );
    }
    let _ = std::fs::remove_dir_all(&dir);

    assert_eq!(
        ours.keys().collect::<Vec<_>>(),
        theirs.keys().collect::<Vec<_>>(),
        "both score every scenario and method"
    );
    assert!(ours.len() >= 20, "{} rows", ours.len());
    // Not a vacuous agreement: some methods do lose identities on these sequences.
    assert!(ours.values().any(|v| v.2 > 0), "{ours:?}");
    for (key, (mota, idf1, switches)) in &ours {
        let (m, i, s) = theirs[key];
        // motmetrics_score.py prints 3 decimals.
        assert!(
            (mota - m).abs() <= 5e-4 + 1e-9 && (idf1 - i).abs() <= 5e-4 + 1e-9 && *switches == s,
            "{key:?}: ours MOTA {mota:.4} IDF1 {idf1:.4} switches {switches}, py-motmetrics {m} {i} {s}"
        );
    }
    eprintln!("py-motmetrics agrees on {} rows:\n{stdout}", ours.len());
}
