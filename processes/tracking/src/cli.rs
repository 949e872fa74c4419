//! `pepper track`: the offline tracker on MOTChallenge files.

use crate::mot::{read_mot, write_file};
use crate::offline::{format_results, track_mot_rows};
use anyhow::Context as _;
use pepper_config::{TrackingConfig, TrackingPreset};
use std::path::{Path, PathBuf};

/// Track MOTChallenge detections and write MOTChallenge results (image plane only), or, with
/// `--sequence`, run the full 3D path on a sequence directory and write per-frame tracks with
/// raw and smoothed picking points as CSV.
#[derive(Debug, Clone, clap::Args)]
#[command(group(clap::ArgGroup::new("input").required(true).multiple(true).args(["det", "sequence"])))]
pub struct TrackArgs {
    /// Detections in the MOTChallenge det format (frame,-1,x,y,w,h,conf,...; 1-based frames).
    /// With --sequence: instead of DIR/det/det.txt (or else DIR/gt/gt.txt).
    #[arg(long, value_name = "FILE")]
    pub det: Option<PathBuf>,
    /// A sequence directory (intrinsics.json, depth/NNNNNN.png, det/det.txt or gt/gt.txt), as
    /// `pepper sim sequence` writes it.
    #[arg(long, value_name = "DIR")]
    pub sequence: Option<PathBuf>,
    /// Where to write the results (frame,id,x,y,w,h,conf,-1,-1,-1; CSV with --sequence).
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
    /// Associate by IoU alone (the paper's baseline).
    #[arg(long)]
    pub iou_only: bool,
    /// Take the [tracking] section of this configuration file.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Use a named preset ("default" or "paper") instead of a configuration file.
    #[arg(long, value_name = "NAME", conflicts_with = "config")]
    pub preset: Option<TrackingPreset>,
    /// Ignore detections below this confidence (as written in the file).
    #[arg(long, value_name = "CONF")]
    pub min_confidence: Option<f64>,
}

/// The tracking section from a config file, or a preset, or the default preset.
pub fn tracking_config(
    config: Option<&Path>,
    preset: Option<TrackingPreset>,
) -> anyhow::Result<TrackingConfig> {
    match (config, preset) {
        (Some(_), Some(_)) => anyhow::bail!("give either a configuration file or a preset, not both"),
        (Some(path), None) => Ok(pepper_config::load(path)?.tracking),
        (None, Some(p)) => Ok(TrackingConfig::preset(p)),
        (None, None) => Ok(TrackingConfig::default()),
    }
}

/// The preset and association a run used, for its summary line.
fn method(cfg: &TrackingConfig) -> String {
    let assoc = if cfg.iou_only { ", IoU only" } else { "" };
    format!("preset {}{assoc}", cfg.preset)
}

/// Runs `pepper track`.
pub fn run_track(args: &TrackArgs) -> anyhow::Result<()> {
    let mut cfg = tracking_config(args.config.as_deref(), args.preset)?;
    if args.iou_only {
        cfg.iou_only = true;
    }
    if let Some(m) = args.min_confidence {
        anyhow::ensure!(m.is_finite(), "--min-confidence must be a finite number; got {m}");
    }
    if let Some(dir) = &args.sequence {
        anyhow::ensure!(
            args.min_confidence.is_none(),
            "--min-confidence applies to --det alone"
        );
        let (csv, s) = crate::sequence::track_sequence(dir, args.det.as_deref(), &cfg)
            .with_context(|| format!("tracking sequence {}", dir.display()))?;
        write_file(&args.out, &csv)?;
        eprintln!(
            "tracked {} frames of {} ({} without depth): {} tracks, {} rows -> {} ({})",
            s.frames,
            dir.display(),
            s.frames_without_depth,
            s.tracks_born,
            s.rows,
            args.out.display(),
            method(&cfg),
        );
        return Ok(());
    }
    let Some(det) = &args.det else {
        anyhow::bail!("give --det FILE or --sequence DIR");
    };
    let rows = read_mot(det)?;
    let (out, summary) = track_mot_rows(&rows, &cfg, args.min_confidence)
        .with_context(|| format!("tracking {}", det.display()))?;
    write_file(&args.out, &format_results(&out))?;
    eprintln!(
        "tracked {} frames, {} detections ({} below --min-confidence, {} malformed): {} tracks, {} result rows -> {} ({})",
        summary.frames,
        summary.detections,
        summary.detections_filtered,
        summary.detections_rejected,
        summary.tracks_born,
        summary.result_rows,
        args.out.display(),
        method(&cfg),
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Debug, Parser)]
    struct Cli {
        #[command(flatten)]
        track: TrackArgs,
    }

    /// A file in a folder of the test's own: tests run in parallel and each removes its folder.
    fn tmp(test: &str, name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("pepper-tracking-cli-{}-{test}", std::process::id()));
        std::fs::create_dir_all(&d).expect("tmp dir");
        d.join(name)
    }

    #[test]
    fn parses_flags_and_refuses_config_with_preset() {
        let c = Cli::try_parse_from([
            "t",
            "--det",
            "d.txt",
            "--out",
            "r.txt",
            "--iou-only",
            "--preset",
            "paper",
        ])
        .expect("parses");
        assert!(c.track.iou_only);
        assert_eq!(c.track.preset, Some(TrackingPreset::Paper));
        assert!(Cli::try_parse_from(["t", "--det", "d", "--out", "r", "--preset", "fast"]).is_err());
        assert!(Cli::try_parse_from([
            "t", "--det", "d", "--out", "r", "--preset", "paper", "--config", "c.toml"
        ])
        .is_err());
        assert!(Cli::try_parse_from(["t", "--out", "r"]).is_err());
        let c = Cli::try_parse_from(["t", "--sequence", "dir", "--out", "r.csv"]).expect("parses");
        assert_eq!(c.track.sequence, Some(PathBuf::from("dir")));
    }

    /// `--iou-only` takes effect: a crafted file where IoU alone and the fused cost pick
    /// different detections for the track (see `tracker::tests`), written differently.
    #[test]
    fn iou_only_flag_changes_the_association() {
        let det = tmp("iou-only", "crafted.txt");
        let mut text = String::new();
        for f in 1..=30 {
            text += &format!("{f},-1,80,80,40,40,0.9\n");
        }
        // a: on the track's center, larger (IoU 0.44); b: its size, 12 px off (IoU 0.54).
        text += "31,-1,70,70,60,60,0.9\n31,-1,92,80,40,40,0.9\n";
        std::fs::write(&det, text).expect("write");
        let run = |iou_only: bool| {
            let out = tmp("iou-only", if iou_only { "iou.txt" } else { "fusion.txt" });
            let args = TrackArgs {
                det: Some(det.clone()),
                sequence: None,
                out: out.clone(),
                iou_only,
                config: None,
                preset: Some(TrackingPreset::Default),
                min_confidence: None,
            };
            run_track(&args).expect("runs");
            let rows = read_mot(&out).expect("results");
            let last = rows.iter().find(|r| r.frame == 31 && r.id == 1).copied();
            (
                std::fs::read_to_string(&out).expect("written"),
                last.expect("track 1 in frame 31"),
            )
        };
        let (fusion, f31) = run(false);
        let (iou, i31) = run(true);
        assert_ne!(fusion, iou, "--iou-only must change the result");
        assert!(
            (f31.w_px - 60.0).abs() < 1e-6,
            "fusion took the box on the track: {f31:?}"
        );
        assert!(
            (i31.w_px - 40.0).abs() < 1e-6,
            "IoU alone took the shifted box: {i31:?}"
        );
        let _ = std::fs::remove_dir_all(det.parent().expect("dir"));
    }

    #[test]
    fn runs_end_to_end_on_files() {
        let det = tmp("end-to-end", "det.txt");
        let out = tmp("end-to-end", "res.txt");
        let mut text = String::new();
        for f in 1..=10 {
            text += &format!("{f},-1,{},10,20,20,0.9\n", 10 + f);
        }
        std::fs::write(&det, text).expect("write");
        let args = TrackArgs {
            det: Some(det.clone()),
            sequence: None,
            out: out.clone(),
            iou_only: false,
            config: None,
            preset: Some(TrackingPreset::Paper),
            min_confidence: None,
        };
        run_track(&args).expect("runs");
        let res = std::fs::read_to_string(&out).expect("written");
        assert_eq!(res.lines().count(), 10);
        // A malformed file fails with its line number.
        std::fs::write(&det, "1,-1,1,1,1,1\n2,-1,x\n").expect("write");
        let e = run_track(&args).expect_err("malformed");
        assert!(format!("{e:#}").contains("det.txt:2:"), "{e:#}");
        // A config file's tracking section is used.
        let cfg = tmp("end-to-end", "c.toml");
        std::fs::write(&cfg, "[tracking]\npreset = \"paper\"\nsmoothing_alpha = 7\n").expect("write");
        let e = tracking_config(Some(&cfg), None).expect_err("invalid");
        assert!(format!("{e:#}").contains("tracking.smoothing_alpha"), "{e:#}");
        let _ = std::fs::remove_dir_all(det.parent().expect("dir"));
    }
}
