//! `pepper log`: prints one run of the harvest log as CSV or JSON.

use crate::harvest_log::{AttemptRecord, HarvestLog, RunInfo, PHASE_COLUMNS};
use anyhow::Context;
use serde::Serialize;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Output format of `pepper log`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum LogFormat {
    /// One line per attempt, with a header line.
    Csv,
    /// The run, its attempts, frozen targets and a summary.
    Json,
}

/// `pepper log [--run N] [--format csv|json] [--db PATH] [--list]`
#[derive(Debug, Clone, clap::Args)]
pub struct LogArgs {
    /// The run to print (default: the latest).
    #[arg(long, value_name = "N")]
    pub run: Option<i64>,
    #[arg(long, value_enum, default_value_t = LogFormat::Csv)]
    pub format: LogFormat,
    /// The harvest log (default: `planning.harvest_log_path` of the default configuration).
    #[arg(long, value_name = "PATH")]
    pub db: Option<PathBuf>,
    /// List the runs instead of printing one.
    #[arg(long)]
    pub list: bool,
}

/// Counts of outcomes in a run.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct RunSummary {
    pub attempts: usize,
    pub success: usize,
    pub failed: usize,
    pub aborted: usize,
    pub refused: usize,
    pub in_progress: usize,
    pub frozen_targets: usize,
}

fn summarize(attempts: &[AttemptRecord], frozen: usize) -> RunSummary {
    let mut s = RunSummary {
        attempts: attempts.len(),
        frozen_targets: frozen,
        ..Default::default()
    };
    for a in attempts {
        match a.outcome.as_deref() {
            Some("success") => s.success += 1,
            Some("failed") => s.failed += 1,
            Some("aborted") => s.aborted += 1,
            Some("refused") => s.refused += 1,
            _ => s.in_progress += 1,
        }
    }
    s
}

/// The default harvest log path (relative to the working directory).
pub fn default_db_path() -> PathBuf {
    pepper_config::PlanningConfig::default().harvest_log_path
}

/// Runs `pepper log`, printing to stdout.
pub fn run_log(args: &LogArgs) -> anyhow::Result<()> {
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    write_log(args, &mut out)?;
    out.flush().context("writing to stdout")?;
    Ok(())
}

/// `pepper log` into any writer.
pub fn write_log(args: &LogArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    let path = args.db.clone().unwrap_or_else(default_db_path);
    let log = HarvestLog::open_read_only(&path)?;
    if args.list {
        return write_run_list(&log, args.format, out);
    }
    let run = match args.run {
        Some(id) => log.run(id)?,
        None => log.latest_run()?,
    };
    let attempts = log.attempts(run.run_id)?;
    match args.format {
        LogFormat::Csv => write_csv(&attempts, out),
        LogFormat::Json => {
            let frozen = log.frozen(run.run_id)?;
            let doc = RunDocument {
                summary: summarize(&attempts, frozen.len()),
                db: log.path(),
                run: &run,
                attempts: &attempts,
                frozen_targets: &frozen,
            };
            serde_json::to_writer_pretty(&mut *out, &doc).context("writing JSON")?;
            writeln!(out)?;
            Ok(())
        }
    }
}

#[derive(Serialize)]
struct RunDocument<'a> {
    db: &'a Path,
    run: &'a RunInfo,
    summary: RunSummary,
    attempts: &'a [AttemptRecord],
    frozen_targets: &'a [crate::harvest_log::FrozenRecord],
}

fn write_run_list(log: &HarvestLog, format: LogFormat, out: &mut dyn Write) -> anyhow::Result<()> {
    let runs = log.runs()?;
    let mut rows = Vec::new();
    for r in &runs {
        let attempts = log.attempts(r.run_id)?;
        let frozen = log.frozen(r.run_id)?.len();
        rows.push((r, summarize(&attempts, frozen)));
    }
    match format {
        LogFormat::Json => {
            #[derive(Serialize)]
            struct Row<'a> {
                run_id: i64,
                started_unix_ms: i64,
                ended_unix_ms: Option<i64>,
                end_reason: &'a Option<String>,
                pick_order: &'a str,
                planning_starts: i64,
                summary: &'a RunSummary,
            }
            let list: Vec<Row> = rows
                .iter()
                .map(|(r, s)| Row {
                    run_id: r.run_id,
                    started_unix_ms: r.started_unix_ms,
                    ended_unix_ms: r.ended_unix_ms,
                    end_reason: &r.end_reason,
                    pick_order: &r.pick_order,
                    planning_starts: r.planning_starts,
                    summary: s,
                })
                .collect();
            serde_json::to_writer_pretty(&mut *out, &list).context("writing JSON")?;
            writeln!(out)?;
        }
        LogFormat::Csv => {
            writeln!(
                out,
                "run_id,started_unix_ms,ended_unix_ms,end_reason,pick_order,planning_starts,attempts,success,failed,aborted,refused,in_progress,frozen_targets"
            )?;
            for (r, s) in rows {
                writeln!(
                    out,
                    "{},{},{},{},{},{},{},{},{},{},{},{},{}",
                    r.run_id,
                    r.started_unix_ms,
                    opt(&r.ended_unix_ms),
                    csv_field(r.end_reason.as_deref().unwrap_or("")),
                    csv_field(&r.pick_order),
                    r.planning_starts,
                    s.attempts,
                    s.success,
                    s.failed,
                    s.aborted,
                    s.refused,
                    s.in_progress,
                    s.frozen_targets
                )?;
            }
        }
    }
    Ok(())
}

fn opt<T: std::fmt::Display>(v: &Option<T>) -> String {
    v.as_ref().map_or_else(String::new, |v| v.to_string())
}

/// RFC 4180 quoting where needed.
fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// The CSV header of the attempts.
pub fn csv_header() -> String {
    let mut h = vec![
        "run_id",
        "order_index",
        "attempt_id",
        "request_id",
        "track_id",
        "outcome",
        "reason",
        "target_x_mm",
        "target_y_mm",
        "target_z_mm",
        "camera_x_mm",
        "camera_y_mm",
        "camera_z_mm",
        "candidate_count",
        "earlier_interruptions",
        "requested_unix_ms",
        "finished_unix_ms",
    ];
    h.extend_from_slice(&PHASE_COLUMNS);
    h.join(",")
}

fn write_csv(attempts: &[AttemptRecord], out: &mut dyn Write) -> anyhow::Result<()> {
    writeln!(out, "{}", csv_header())?;
    for a in attempts {
        let mut f = vec![
            a.run_id.to_string(),
            a.order_index.to_string(),
            a.attempt_id.to_string(),
            a.request_id.to_string(),
            a.track_id.to_string(),
            a.outcome.clone().unwrap_or_default(),
            csv_field(a.reason.as_deref().unwrap_or("")),
        ];
        f.extend(a.target_base_mm.iter().map(|v| format!("{v:.3}")));
        f.extend(a.camera_point_mm.iter().map(|v| format!("{v:.3}")));
        f.push(a.candidate_count.to_string());
        f.push(a.earlier_interruptions.to_string());
        f.push(a.requested_unix_ms.to_string());
        f.push(opt(&a.finished_unix_ms));
        f.extend(
            a.phase_ms
                .iter()
                .map(|v| v.map_or_else(String::new, |v| format!("{v:.1}"))),
        );
        writeln!(out, "{}", f.join(","))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::freeze::{FreezeReason, FrozenTarget};
    use crate::harvest_log::RunMode;
    use crate::planner::{PickOrder, PickPlan, Settlement};
    use pepper_shared_types::{PickOutcome, PickRequest, FORMAT_VERSION, PICK_PHASES_TIMED};

    fn fill(path: &Path) -> (i64, i64) {
        let mut log = HarvestLog::open(path).unwrap();
        let first = log
            .start_session(RunMode::New, "a", PickOrder::DepthFirst)
            .unwrap()
            .run_id;
        let s = log
            .start_session(RunMode::New, "b", PickOrder::DepthFirst)
            .unwrap();
        for (i, outcome) in [PickOutcome::Success, PickOutcome::Aborted, PickOutcome::Failed]
            .into_iter()
            .enumerate()
        {
            let plan = PickPlan {
                request: PickRequest {
                    format_version: FORMAT_VERSION,
                    _pad: 0,
                    request_id: (u64::from(s.epoch) << 32) | (i as u64 + 1),
                    track_id: 40 + i as u64,
                    target_base_mm: [100.0 + i as f64, 700.0, 500.0],
                    requested_time_ns: 0,
                },
                order_index: i as u32 + 1,
                camera_point_mm: [0.0, 0.0, 350.0 + 10.0 * i as f64],
                candidate_count: 3 - i as u32,
                earlier_interruptions: 0,
            };
            log.record_request(s.run_id, &plan).unwrap();
            let freeze = (outcome != PickOutcome::Aborted).then_some(FrozenTarget {
                track_id: plan.request.track_id,
                position_base_mm: plan.request.target_base_mm,
                reason: if outcome == PickOutcome::Success {
                    FreezeReason::Picked
                } else {
                    FreezeReason::Failed
                },
            });
            log.record_outcome(
                s.run_id,
                &Settlement {
                    request_id: plan.request.request_id,
                    track_id: plan.request.track_id,
                    outcome,
                    reason: "stem missed, \"slipped\"".into(),
                    phase_duration_ns: [2_000_000; PICK_PHASES_TIMED],
                    freeze,
                    interruptions: 0,
                },
            )
            .unwrap();
        }
        (first, s.run_id)
    }

    fn output(args: LogArgs) -> String {
        let mut buf = Vec::new();
        write_log(&args, &mut buf).unwrap();
        String::from_utf8(buf).unwrap()
    }

    #[test]
    fn csv_of_the_latest_run() {
        let dir = tempfile::tempdir().unwrap();
        let db = dir.path().join("h.sqlite");
        let (_, latest) = fill(&db);
        let text = output(LogArgs {
            run: None,
            format: LogFormat::Csv,
            db: Some(db),
            list: false,
        });
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 4);
        assert_eq!(lines[0], csv_header());
        let cols = lines[0].split(',').count();
        assert!(lines[1].starts_with(&format!("{latest},1,")), "{}", lines[1]);
        assert!(
            lines[1].contains(",success,\"stem missed, \"\"slipped\"\"\","),
            "{}",
            lines[1]
        );
        assert!(lines[2].contains(",aborted,"));
        assert!(
            lines[3].ends_with(",2.0,2.0,2.0,2.0,2.0,2.0,2.0,2.0"),
            "{}",
            lines[3]
        );
        // The quoted reason holds one comma: one more split than columns.
        assert_eq!(lines[3].split(',').count(), cols + 1);
    }

    #[test]
    fn json_of_a_chosen_run_and_the_run_list() {
        let dir = tempfile::tempdir().unwrap();
        let db = dir.path().join("h.sqlite");
        let (first, latest) = fill(&db);
        let v: serde_json::Value = serde_json::from_str(&output(LogArgs {
            run: Some(latest),
            format: LogFormat::Json,
            db: Some(db.clone()),
            list: false,
        }))
        .unwrap();
        assert_eq!(v["run"]["run_id"], latest);
        assert_eq!(v["summary"]["success"], 1);
        assert_eq!(v["summary"]["aborted"], 1);
        assert_eq!(v["summary"]["frozen_targets"], 2);
        assert_eq!(v["attempts"].as_array().unwrap().len(), 3);
        assert_eq!(v["attempts"][0]["camera_point_mm"][2], 350.0);
        assert_eq!(v["frozen_targets"][1]["reason"], "failed");

        let empty: serde_json::Value = serde_json::from_str(&output(LogArgs {
            run: Some(first),
            format: LogFormat::Json,
            db: Some(db.clone()),
            list: false,
        }))
        .unwrap();
        assert_eq!(empty["run"]["end_reason"], "superseded");
        assert_eq!(empty["summary"]["attempts"], 0);

        let list = output(LogArgs {
            run: None,
            format: LogFormat::Csv,
            db: Some(db.clone()),
            list: true,
        });
        assert_eq!(list.lines().count(), 3);
        assert!(list
            .lines()
            .nth(2)
            .unwrap()
            .contains(",depth_first,1,3,1,1,1,0,0,2"));

        let mut buf = Vec::new();
        let e = write_log(
            &LogArgs {
                run: Some(999),
                format: LogFormat::Csv,
                db: Some(db),
                list: false,
            },
            &mut buf,
        )
        .unwrap_err();
        assert!(e.to_string().contains("run 999 does not exist"), "{e}");
    }

    #[test]
    fn args_parse_like_the_cli() {
        use clap::Parser;
        #[derive(Parser)]
        struct Cli {
            #[command(flatten)]
            log: LogArgs,
        }
        let c = Cli::try_parse_from(["log", "--run", "3", "--format", "json", "--db", "/x.sqlite"]).unwrap();
        assert_eq!(c.log.run, Some(3));
        assert_eq!(c.log.format, LogFormat::Json);
        assert_eq!(c.log.db.as_deref(), Some(Path::new("/x.sqlite")));
        assert!(Cli::try_parse_from(["log", "--format", "xml"]).is_err());
        let c = Cli::try_parse_from(["log"]).unwrap();
        assert_eq!(
            (c.log.run, c.log.format, c.log.list),
            (None, LogFormat::Csv, false)
        );
    }
}
