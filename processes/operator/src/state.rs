//! The page's state document (`GET /api/state`): what the IPC loop last saw, as JSON. Plain
//! code over message values, unit-tested without IPC.

use crate::render::TrackLook;
use pepper_planning::harvest_log::{AttemptRecord, HarvestLog};
use pepper_shared_types::{
    ArmState, DetectionList, OperatorMode, PickPhase, SafetyCommand, SafetyCommandKind, StageId, StageState,
    StageStats, SupervisorStatus, Track, TrackId, TrackList, TrackState, TRACK_FLAG_HAS_SMOOTHED_POINT,
};
use serde_json::{json, Value};
use std::collections::{BTreeMap, HashSet, VecDeque};
use std::time::{Duration, Instant};

/// Attempts of the current run shown on the page (newest first).
pub const LOG_ROWS: usize = 25;
/// The outcomes the harvest log records, in the order the page shows them.
pub const OUTCOMES: [&str; 4] = ["success", "failed", "aborted", "refused"];

/// The harvest log's view of the current run.
#[derive(Default)]
pub struct HarvestView {
    pub run_id: Option<i64>,
    pub attempts: Vec<AttemptRecord>,
    pub picked: HashSet<u64>,
    pub frozen: HashSet<u64>,
    pub error: Option<String>,
}

/// Reads the newest run of the harvest log (read-only; reopened after an error).
pub fn read_harvest(log: &mut Option<HarvestLog>, path: &std::path::Path) -> HarvestView {
    if log.is_none() {
        match HarvestLog::open_read_only(path) {
            Ok(l) => *log = Some(l),
            Err(e) => {
                return HarvestView {
                    error: Some(e.to_string()),
                    ..Default::default()
                }
            }
        }
    }
    let Some(l) = log.as_ref() else {
        return HarvestView::default();
    };
    let result = l.latest_run().and_then(|run| {
        let attempts = l.attempts(run.run_id)?;
        let frozen = l.frozen(run.run_id)?;
        Ok((run.run_id, attempts, frozen))
    });
    match result {
        Ok((run_id, attempts, frozen)) => HarvestView {
            run_id: Some(run_id),
            picked: attempts
                .iter()
                .filter(|a| a.outcome.as_deref() == Some("success"))
                .map(|a| a.track_id)
                .collect(),
            frozen: frozen.iter().map(|f| f.track_id).collect(),
            attempts,
            error: None,
        },
        Err(e) => {
            // Reopen next time (the file may have been replaced).
            *log = None;
            HarvestView {
                error: Some(e.to_string()),
                ..Default::default()
            }
        }
    }
}

/// The newest of everything, as the IPC loop holds it.
#[derive(Default)]
pub struct Inputs {
    pub tracks: Option<TrackList>,
    pub detections: Option<DetectionList>,
    pub arm: Option<(ArmState, Instant)>,
    pub status: Option<SupervisorStatus>,
    /// The newest statistics of each stage.
    pub stats: BTreeMap<String, StageStats>,
    /// Sequence, width, height and when the newest image pair was made.
    pub frame: Option<(u64, u32, u32, Instant)>,
    /// Near and far of the depth image's colour scale, mm.
    pub depth_range_mm: Option<(f64, f64)>,
    pub harvest: HarvestView,
    /// Safety commands seen on the service (newest last).
    pub safety_log: VecDeque<Value>,
    /// The answers of the supervisor to the last button presses.
    pub images_encoded: u64,
    pub encode_ms_last: f64,
    /// The supervisor's link is up (the control service has a server).
    pub control_link: bool,
}

impl Inputs {
    /// The operator mode the supervisor published (running before the first status).
    pub fn mode(&self) -> OperatorMode {
        self.status
            .as_ref()
            .and_then(|s| OperatorMode::from_u32(s.operator_mode))
            .unwrap_or(OperatorMode::Running)
    }

    pub fn note_safety(&mut self, cmd: &SafetyCommand) {
        let kind = if cmd.kind == SafetyCommandKind::Resume as u32 {
            "Resume"
        } else {
            "SafeStop"
        };
        self.safety_log
            .push_back(json!({"kind": kind, "sequence": cmd.sequence, "issued_time_ns": cmd.issued_time_ns}));
        while self.safety_log.len() > 8 {
            self.safety_log.pop_front();
        }
    }
}

pub fn look_of(t: &Track, h: &HarvestView) -> TrackLook {
    TrackLook::of(t, h.picked.contains(&t.track_id), h.frozen.contains(&t.track_id))
}

pub fn phase_name(p: u32) -> &'static str {
    match PickPhase::from_u32(p) {
        Some(PickPhase::Idle) => "idle",
        Some(PickPhase::MoveToApproach) => "move to approach",
        Some(PickPhase::Opening) => "opening",
        Some(PickPhase::Advance) => "advance",
        Some(PickPhase::CutAndGrip) => "cut and grip",
        Some(PickPhase::Retreat) => "retreat",
        Some(PickPhase::MoveToUnload) => "move to unload",
        Some(PickPhase::Release) => "release",
        Some(PickPhase::ReturnHome) => "return home",
        Some(PickPhase::SafeStop) => "safe stop",
        None => "?",
    }
}

fn arm_json(arm: &ArmState, age: Duration) -> Value {
    use pepper_shared_types::*;
    let flag_names = [
        (ARM_FLAG_MOVING, "moving"),
        (ARM_FLAG_FAULTED, "faulted"),
        (ARM_FLAG_CONNECTED, "connected"),
        (ARM_FLAG_STREAM_FRESH, "stream fresh"),
        (ARM_FLAG_EFFECTOR_OK, "effector ok"),
        (ARM_FLAG_PICK_IN_PROGRESS, "pick in progress"),
    ];
    let flags: Vec<&str> = flag_names
        .iter()
        .filter(|(f, _)| arm.flags & f != 0)
        .map(|(_, n)| *n)
        .collect();
    json!({
        "phase": phase_name(arm.phase),
        "flags": flags,
        "tcp_pose": arm.tcp_pose,
        "pick_request_id": arm.pick_request_id,
        "error": [arm.error_main, arm.error_sub],
        "age_ms": age.as_secs_f64() * 1e3,
    })
}

fn status_json(s: &SupervisorStatus) -> Value {
    let stages: Vec<Value> = s
        .as_slice()
        .iter()
        .map(|st| {
            json!({
                "stage": StageId::from_u32(st.stage).map(StageId::name).unwrap_or("?"),
                "state": StageState::from_u32(st.state).map(StageState::name).unwrap_or("?"),
                "pid": st.pid,
                "restarts": st.restarts,
                "last_exit": st.last_exit_text(),
            })
        })
        .collect();
    json!({
        "supervisor_pid": s.supervisor_pid,
        "all_healthy": s.all_healthy == 1,
        "uptime_s": s.uptime_ns as f64 * 1e-9,
        "stages": stages,
    })
}

fn stats_json(name: &str, s: &StageStats) -> Value {
    json!({
        "stage": name, "pid": s.pid, "restarts": s.restarts,
        "loop_rate_hz": s.loop_rate_hz, "latency_p50_us": s.latency_p50_us,
        "latency_p99_us": s.latency_p99_us, "latency_max_us": s.latency_max_us,
        "samples_in": s.samples_in, "samples_out": s.samples_out,
        "samples_dropped": s.samples_dropped, "samples_rejected": s.samples_rejected,
        "cpu_user_s": s.cpu_user_s, "cpu_sys_s": s.cpu_sys_s, "rss_bytes": s.rss_bytes,
    })
}

fn attempt_json(a: &AttemptRecord) -> Value {
    let total_ms: f64 = a.phase_ms.iter().flatten().sum();
    json!({
        "order": a.order_index,
        "track_id": TrackId(a.track_id).to_string(),
        "outcome": a.outcome.as_deref().unwrap_or("in progress"),
        "reason": a.reason,
        "target_base_mm": a.target_base_mm,
        "cycle_s": if a.outcome.is_some() { json!(total_ms / 1e3) } else { Value::Null },
    })
}

/// The harvest log's attempts of the run counted per outcome (and per failure reason).
pub fn outcome_counts(attempts: &[AttemptRecord]) -> Value {
    let mut by_outcome: Vec<Value> = OUTCOMES
        .iter()
        .map(|o| json!({"outcome": o, "count": attempts.iter().filter(|a| a.outcome.as_deref() == Some(*o)).count()}))
        .collect();
    by_outcome.push(
        json!({"outcome": "in progress", "count": attempts.iter().filter(|a| a.outcome.is_none()).count()}),
    );
    let mut reasons: BTreeMap<String, usize> = BTreeMap::new();
    for a in attempts
        .iter()
        .filter(|a| a.outcome.as_deref().is_some_and(|o| o != "success"))
    {
        *reasons
            .entry(a.reason.clone().unwrap_or_else(|| "(none)".into()))
            .or_insert(0) += 1;
    }
    json!({"by_outcome": by_outcome, "by_reason": reasons})
}

/// The page's state document. `stages` lists the configured stages in config order.
pub fn state_json(i: &Inputs, stages: &[String], now: Instant) -> Value {
    let tracks = i.tracks.as_ref().map(|t| {
        let rows: Vec<Value> = t
            .as_slice()
            .iter()
            .map(|tr| {
                let p = tr.point_smoothed_camera_mm;
                json!({
                    "id": TrackId(tr.track_id).to_string(),
                    "track_id": tr.track_id,
                    "look": look_of(tr, &i.harvest).name(),
                    "state": if TrackState::from_u32(tr.state) == Some(TrackState::Missing) { "missing" } else { "tracked" },
                    "stable": tr.is_stable(),
                    "bbox_px": [tr.bbox.x_min_px, tr.bbox.y_min_px, tr.bbox.x_max_px, tr.bbox.y_max_px],
                    "point_camera_mm": if tr.flags & TRACK_FLAG_HAS_SMOOTHED_POINT != 0 { json!(p) } else { Value::Null },
                    "confidence": tr.confidence,
                    "age_frames": tr.age_frames,
                    "frames_missing": tr.frames_missing,
                })
            })
            .collect();
        json!({"frame_sequence": t.frame_sequence, "count": t.count, "rows": rows})
    });
    let h = &i.harvest;
    let count = |o: Option<&str>| h.attempts.iter().filter(|a| a.outcome.as_deref() == o).count();
    let recent: Vec<Value> = h.attempts.iter().rev().take(LOG_ROWS).map(attempt_json).collect();
    let stage_rows: Vec<Value> = stages
        .iter()
        .map(|name| match i.stats.get(name) {
            Some(s) => stats_json(name, s),
            None => json!({"stage": name, "pid": null}),
        })
        .collect();
    json!({
        "operator": {"mode": i.mode().name(), "images_encoded": i.images_encoded, "encode_ms_last": i.encode_ms_last,
                     "control_link": i.control_link,
                     "safety_commands": i.safety_log.iter().collect::<Vec<_>>()},
        "supervisor": i.status.as_ref().map(status_json),
        "stages": stage_rows,
        "arm": i.arm.as_ref().map(|(a, at)| arm_json(a, now.duration_since(*at))),
        "tracks": tracks,
        "detections": i.detections.as_ref().map(|d| json!({"frame_sequence": d.frame_sequence, "count": d.count})),
        "frame": i.frame.map(|(seq, w, hh, at)| json!({"sequence": seq, "width": w, "height": hh,
                                                      "age_ms": now.duration_since(at).as_secs_f64() * 1e3})),
        "depth_range_mm": i.depth_range_mm.map(|(n, f)| json!([n, f])),
        "harvest": {
            "run_id": h.run_id,
            "error": h.error,
            "attempts": h.attempts.len(),
            "success": count(Some("success")),
            "failed": count(Some("failed")),
            "aborted": count(Some("aborted")),
            "refused": count(Some("refused")),
            "in_progress": count(None),
            "counts": outcome_counts(&h.attempts),
            "recent": recent,
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn attempt(outcome: Option<&str>, reason: Option<&str>) -> AttemptRecord {
        AttemptRecord {
            attempt_id: 1,
            run_id: 1,
            request_id: 1,
            track_id: (3u64 << 32) | 9,
            order_index: 0,
            target_base_mm: [0.0; 3],
            camera_point_mm: [0.0; 3],
            candidate_count: 1,
            earlier_interruptions: 0,
            requested_unix_ms: 0,
            finished_unix_ms: None,
            outcome: outcome.map(String::from),
            reason: reason.map(String::from),
            phase_ms: [None; 8],
        }
    }

    #[test]
    fn state_document_carries_tracks_with_their_log_state() {
        let mut i = Inputs::default();
        let mut list = TrackList::default();
        for id in [1u64, 2, 3] {
            list.push(Track {
                track_id: (7u64 << 32) | id,
                flags: pepper_shared_types::TRACK_FLAG_STABLE,
                ..Default::default()
            });
        }
        i.tracks = Some(list);
        i.harvest.picked.insert((7u64 << 32) | 1);
        i.harvest.frozen.insert((7u64 << 32) | 2);
        let v = state_json(&i, &["capture".to_string()], Instant::now());
        let rows = v["tracks"]["rows"].as_array().expect("rows");
        let looks: Vec<&str> = rows.iter().map(|r| r["look"].as_str().unwrap_or("")).collect();
        assert_eq!(looks, vec!["picked", "frozen", "stable"]);
        assert_eq!(
            rows[0]["id"],
            json!(TrackId((7u64 << 32) | 1).to_string()),
            "one way to print an id"
        );
        assert_eq!(v["arm"], Value::Null);
        assert_eq!(v["harvest"]["attempts"], json!(0));
        assert_eq!(v["operator"]["mode"], json!("running"));
        assert_eq!(v["stages"][0], json!({"stage": "capture", "pid": null}));
    }

    #[test]
    fn outcomes_are_counted_with_the_reasons_of_the_failures() {
        let a = [
            attempt(Some("success"), None),
            attempt(Some("success"), None),
            attempt(Some("failed"), Some("missed the junction")),
            attempt(Some("aborted"), Some("safe stop")),
            attempt(Some("failed"), Some("missed the junction")),
            attempt(None, None),
        ];
        let c = outcome_counts(&a);
        let by: Vec<(String, u64)> = c["by_outcome"]
            .as_array()
            .expect("rows")
            .iter()
            .map(|r| {
                (
                    r["outcome"].as_str().unwrap_or("").to_string(),
                    r["count"].as_u64().unwrap_or(99),
                )
            })
            .collect();
        assert_eq!(
            by,
            vec![
                ("success".into(), 2),
                ("failed".into(), 2),
                ("aborted".into(), 1),
                ("refused".into(), 0),
                ("in progress".into(), 1)
            ]
        );
        assert_eq!(c["by_reason"]["missed the junction"], json!(2));
        assert_eq!(c["by_reason"]["safe stop"], json!(1));
    }
}
