//! `pepper eval harvest`: complete closed-loop harvests of simulated plants through every
//! process (the same supervisor and graph as `pepper run`), scored against the simulator's own
//! ground truth, per occlusion level as in the paper's Table 7, with the time per fruit split as
//! in its Figure 17 and ablations on the same seeds.
//!
//! Ground truth comes from files the simulator writes beside the run (capture's per-frame
//! truth, pepper-sim's field events), never from pipeline messages. Scoring is plain code
//! ([`score_trial`]); the driver only runs trials and collects their files.
//!
//! `trial.rs` runs the trials (configs, the process graph, the files it leaves), `score.rs`
//! turns those files into per-fruit results, `report.rs` writes the tables, JSON and chart.

mod report;
mod score;
mod trial;

pub use report::bar_chart;
pub use score::*;
pub use trial::{run_eval_harvest, Trial};

use std::path::PathBuf;
use std::time::Duration;

/// The paper's Table 7 (none, light, moderate, heavy): count, detection correct rate, harvesting
/// success rate, plant damage rate, in percent.
pub const PAPER_TABLE7: [(&str, u32, f64, f64, f64); 4] = [
    ("none", 261, 91.57, 82.85, 11.11),
    ("light", 279, 80.29, 77.68, 34.48),
    ("moderate", 244, 72.13, 57.39, 51.49),
    ("heavy", 215, 46.51, 40.00, 75.00),
];
/// Figure 17, seconds: convergence, to the pre-picking point, cutting and gripping, depositing
/// and returning, total.
pub const PAPER_FIG17_S: [f64; 5] = [0.22, 1.95, 2.35, 5.28, 9.8];
pub const LEVELS: [&str; 4] = ["none", "light", "moderate", "heavy"];

/// A pick's target is taken to be the fruit whose junction lies within this of it.
pub const MATCH_RADIUS_MM: f64 = 40.0;
/// A fruit counts as present when at least this share of its junction box is in the first frame
/// (the dataset's labelling rule).
pub const MIN_IN_IMAGE: f64 = 0.6;

/// One configuration under test.
#[derive(Debug, Clone)]
pub struct Variant {
    pub name: &'static str,
    pub what: &'static str,
    /// `(section, key, value)` set over the base config.
    pub overrides: Vec<(&'static str, &'static str, toml::Value)>,
}

pub fn variants(ablations: bool) -> Vec<Variant> {
    let mut v = vec![Variant {
        name: "baseline",
        what: "config as shipped: fusion association, 3D filtering, depth-first",
        overrides: vec![],
    }];
    if ablations {
        v.push(Variant {
            name: "iou_only",
            what: "association by IoU alone (tracking.iou_only)",
            overrides: vec![("tracking", "iou_only", true.into())],
        });
        v.push(Variant {
            name: "no_3d_filter",
            what: "raw back-projected point: window 1, no rejection, no smoothing",
            overrides: vec![
                ("tracking", "window_len", 1i64.into()),
                ("tracking", "min_history", 1i64.into()),
                ("tracking", "smoothing_alpha", 1.0.into()),
            ],
        });
        v.push(Variant {
            name: "paper_cycle",
            what: "the paper's cycle: every leg stops, jaws open at P, release above the basket centre",
            overrides: vec![
                ("arm", "open_during_approach", false.into()),
                ("arm", "retreat_blend_mm", 0.0.into()),
                ("arm", "unload_radius_mm", 0.0.into()),
            ],
        });
        v.push(Variant {
            name: "detection_order",
            what: "picking order by detection, not depth (planning.order)",
            overrides: vec![("planning", "order", "detection_order".into())],
        });
    }
    v
}

/// Options of one evaluation.
#[derive(Debug, Clone)]
pub struct EvalHarvestOptions {
    pub base_config: PathBuf,
    pub out: PathBuf,
    pub seeds: Vec<u64>,
    pub plants: u32,
    pub time_scale: f64,
    pub ablations: bool,
    /// Only these variants (by name), when given.
    pub only: Vec<String>,
    /// A trial that has not finished its field by then is stopped and reported as such.
    pub trial_timeout: Duration,
}
