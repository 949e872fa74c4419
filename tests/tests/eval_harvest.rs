//! `pepper eval harvest --quick`, as CI runs it: one simulated plant harvested through every
//! process, scored against the simulator's ground truth, reported as Markdown, JSON and PNG.

use pepper_test_fixture::*;
use std::process::Command;

#[test]
fn quick_harvest_evaluation_writes_a_report_that_agrees_with_the_field() {
    let out = fresh_temp_dir("eval-harvest");
    let status = Command::new(binary("pepper"))
        .args(["eval", "harvest", "--quick", "--trial-timeout-s", "300", "--out"])
        .arg(&out)
        .current_dir(repo_root())
        .status()
        .expect("pepper eval harvest runs");
    assert!(status.success(), "pepper eval harvest --quick failed");
    let md = std::fs::read_to_string(out.join("report.md")).expect("report.md");
    assert!(
        md.contains("| none |") && md.contains("82.85"),
        "Table 7 beside the paper's: {md}"
    );
    assert!(out.join("success-by-level.png").exists());
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).expect("report.json"))
            .expect("json");
    let base = &report["variants"]["baseline"];
    let trial = &base["trials"][0];
    assert_eq!(trial["completed"], true, "the field was finished: {trial}");
    let all = &base["table7"]["all"];
    let count = all["count"].as_u64().expect("count");
    let picked = all["picked"].as_u64().expect("picked");
    assert!(count >= 1, "fruit in view: {all}");
    assert!(picked >= 1, "at least one fruit in the basket: {all}");
    // Ground truth: the field's own harvest events, counted independently of the report.
    let events =
        std::fs::read_to_string(out.join("trials/baseline-seed1/truth.events.jsonl")).expect("events");
    let harvested = events.lines().filter(|l| l.contains("\"harvested\"")).count() as u64;
    assert_eq!(
        picked, harvested,
        "every picked fruit is a harvest event of the field"
    );
    // Successful picks in the harvest log are the picks the report times.
    let picks = base["cycle_s"]["picks"].as_u64().expect("picks");
    assert_eq!(picks, picked, "one timed cycle per fruit in the basket");
    let total = base["cycle_s"]["total"]["p50"].as_f64().expect("total time");
    assert!(
        total > 1.0 && total < 60.0,
        "a cycle in robot seconds, not scaled wall time: {total}"
    );
    let _ = std::fs::remove_dir_all(&out);
}
