//! `pepper eval harvest --quick`, as CI runs it: one simulated plant harvested through every
//! process, scored against the simulator's ground truth, reported as Markdown, JSON and PNG.

use pepper_test_fixture::*;
use std::process::Command;

#[test]
fn quick_harvest_evaluation_writes_a_report_that_agrees_with_the_field() {
    let out = fresh_temp_dir("eval-harvest");
    let status = Command::new(binary("pepper"))
        .args(["eval", "harvest", "--quick", "--trial-timeout-s", "1500", "--out"])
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
    // Ground truth, counted independently of the report: the fruit of the first frame that
    // scoring used, and the field's own events.
    let dir = out.join("trials/baseline-seed1");
    let first: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("truth.first.json")).expect("first frame"))
            .expect("first frame json");
    let frame = first.get("truth").unwrap_or(&first);
    let present: std::collections::BTreeSet<u64> = frame["fruits"]
        .as_array()
        .expect("fruits")
        .iter()
        .filter(|f| f["in_image_fraction"].as_f64().unwrap_or(0.0) >= 0.6)
        .filter_map(|f| f["fruit_id"].as_u64())
        .collect();
    let events: Vec<serde_json::Value> = std::fs::read_to_string(dir.join("truth.events.jsonl"))
        .expect("events")
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| serde_json::from_str(l).expect("event json"))
        .collect();
    let harvested: std::collections::BTreeSet<u64> = events
        .iter()
        .filter(|e| e["event"] == "harvested")
        .filter_map(|e| e["fruit_id"].as_u64())
        .collect();
    assert_eq!(
        picked,
        harvested.intersection(&present).count() as u64,
        "every picked fruit is a harvest event of a fruit in view: {harvested:?} {present:?}"
    );
    assert_eq!(trial["harvested_in_field"].as_u64(), Some(harvested.len() as u64));
    // Every damage event says what hit what.
    for e in events.iter().filter(|e| e["event"] == "damaged") {
        for k in ["part", "element", "stage", "penetration_mm", "world_time_s"] {
            assert!(!e[k].is_null(), "{k} in {e}");
        }
    }
    let damaged_targets: std::collections::BTreeSet<u64> = events
        .iter()
        .filter(|e| e["event"] == "damaged")
        .filter_map(|e| e["target_fruit_id"].as_u64())
        .filter(|id| present.contains(id))
        .collect();
    assert_eq!(
        all["damaged_any_pick"].as_u64(),
        Some(damaged_targets.len() as u64),
        "{all}"
    );
    // Every damage event of the field is in the report's causes, once.
    let damage_events = events.iter().filter(|e| e["event"] == "damaged").count() as u64;
    let in_causes: u64 = base["damage_causes"]
        .as_array()
        .expect("damage_causes")
        .iter()
        .map(|c| c["events"].as_u64().expect("events"))
        .sum();
    assert_eq!(in_causes, damage_events, "{}", base["damage_causes"]);
    // The default layout puts the plants where the arm picks: no detected fruit refused as
    // out of reach (issue 14), counted in the report.
    assert_eq!(all["out_of_reach"].as_u64(), Some(0), "{all}");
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
