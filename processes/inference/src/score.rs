//! Average precision as ultralytics' validator computes it (`DetectionValidator` with
//! `match_predictions` and `ap_per_class`), so that label files written by `pepper detect`
//! are scored by the same method as the model card (docs/detector.md).
//!
//! - Per image, predictions in descending confidence take, one by one, the untaken truth of
//!   their class with the highest IoU; a take at IoU >= t is a true positive (ultralytics
//!   8.4.190's `match_predictions`, the version that evaluated the shipped model).
//! - Over the data set, per class present in the truth: predictions sorted by confidence
//!   (stable), cumulative TP and FP, recall = TP / truths, precision = TP / (TP + FP); AP is
//!   COCO's 101-point interpolation of the precision envelope, integrated with the trapezoid
//!   rule (`compute_ap`), precision 0 beyond the highest recall reached. mAP50 is the mean AP at IoU 0.5 over those classes.
//!
//! Coordinates may be normalised or in pixels: IoU does not change when an axis is scaled.

use std::collections::BTreeMap;
use std::path::Path;

/// One box: class, corners, and (for predictions) the confidence.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScoredBox {
    pub class_id: u32,
    pub x_min: f64,
    pub y_min: f64,
    pub x_max: f64,
    pub y_max: f64,
    pub confidence: f64,
}

impl ScoredBox {
    /// From a YOLO label line's centre, width and height.
    pub fn from_cxcywh(class_id: u32, cx: f64, cy: f64, w: f64, h: f64, confidence: f64) -> Self {
        Self {
            class_id,
            x_min: cx - w / 2.0,
            y_min: cy - h / 2.0,
            x_max: cx + w / 2.0,
            y_max: cy + h / 2.0,
            confidence,
        }
    }

    fn area(&self) -> f64 {
        (self.x_max - self.x_min).max(0.0) * (self.y_max - self.y_min).max(0.0)
    }

    /// IoU as ultralytics' `box_iou` (eps 1e-7 in the denominator).
    pub fn iou(&self, o: &ScoredBox) -> f64 {
        let w = (self.x_max.min(o.x_max) - self.x_min.max(o.x_min)).max(0.0);
        let h = (self.y_max.min(o.y_max) - self.y_min.max(o.y_min)).max(0.0);
        let inter = w * h;
        inter / (self.area() + o.area() - inter + 1e-7)
    }
}

/// Which predictions of one image are true positives at `iou_threshold` (indices as given;
/// pass predictions in descending confidence, as detectors and label files list them).
/// ultralytics 8.4's greedy matching: each prediction in turn takes the truth of the same class
/// with the highest IoU among those not yet taken (the first on ties); it is a true positive,
/// and the truth taken, when that IoU reaches the threshold.
pub fn match_predictions(truth: &[ScoredBox], predictions: &[ScoredBox], iou_threshold: f64) -> Vec<bool> {
    let mut correct = vec![false; predictions.len()];
    let mut taken = vec![false; truth.len()];
    for (pi, p) in predictions.iter().enumerate() {
        let mut best: Option<(usize, f64)> = None;
        for (ti, t) in truth.iter().enumerate() {
            // Taken truths and other classes count as IoU 0, as the masked matrix has them.
            let iou = if taken[ti] || t.class_id != p.class_id {
                0.0
            } else {
                t.iou(p)
            };
            if best.is_none_or(|(_, b)| iou > b) {
                best = Some((ti, iou));
            }
        }
        if let Some((ti, iou)) = best {
            if iou >= iou_threshold {
                correct[pi] = true;
                taken[ti] = true;
            }
        }
    }
    correct
}

/// COCO's 101-point interpolated AP of one precision-recall curve (ultralytics 8.4's
/// `compute_ap`): the curve gets the sentinels (0, 1) in front and (last recall, 0), (1, 0)
/// behind, so precision is 0 beyond the highest recall reached.
pub fn compute_ap(recall: &[f64], precision: &[f64]) -> f64 {
    let mut mrec = Vec::with_capacity(recall.len() + 3);
    mrec.push(0.0);
    mrec.extend_from_slice(recall);
    mrec.push(recall.last().copied().unwrap_or(1.0));
    mrec.push(1.0);
    let mut mpre = Vec::with_capacity(precision.len() + 3);
    mpre.push(1.0);
    mpre.extend_from_slice(precision);
    mpre.push(0.0);
    mpre.push(0.0);
    // Precision envelope: the running maximum from the right.
    for i in (0..mpre.len() - 1).rev() {
        mpre[i] = mpre[i].max(mpre[i + 1]);
    }
    let xs: Vec<f64> = (0..101).map(|i| i as f64 / 100.0).collect();
    let ys: Vec<f64> = xs.iter().map(|&x| interp(x, &mrec, &mpre)).collect();
    xs.windows(2)
        .zip(ys.windows(2))
        .map(|(x, y)| (x[1] - x[0]) * (y[0] + y[1]) / 2.0)
        .sum()
}

/// numpy's `interp` on increasing `xp` (with repeats: the last of equal points wins on the
/// right, as numpy's binary search gives it).
fn interp(x: f64, xp: &[f64], fp: &[f64]) -> f64 {
    let n = xp.len();
    if n == 0 {
        return 0.0;
    }
    if x < xp[0] {
        return fp[0];
    }
    if x >= xp[n - 1] {
        return fp[n - 1];
    }
    // The last j with xp[j] <= x.
    let j = xp.partition_point(|&v| v <= x) - 1;
    let (x0, x1) = (xp[j], xp[j + 1]);
    if x1 == x0 {
        return fp[j];
    }
    let slope = (fp[j + 1] - fp[j]) / (x1 - x0);
    slope * (x - x0) + fp[j]
}

/// What the scorer found over a data set.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ApReport {
    /// Mean AP at IoU 0.5 over the classes present in the truth.
    pub map50: f64,
    /// AP at IoU 0.5 per class id present in the truth.
    pub ap50_by_class: BTreeMap<u32, f64>,
    pub images: usize,
    pub truths: usize,
    pub predictions: usize,
}

/// Accumulates images, then scores them.
#[derive(Debug, Default)]
pub struct ApScorer {
    /// (confidence, class, true positive at 0.5) of every prediction.
    predictions: Vec<(f64, u32, bool)>,
    truths_by_class: BTreeMap<u32, usize>,
    images: usize,
}

impl ApScorer {
    /// One image's truth and predictions; predictions in descending confidence order are
    /// matched as given (sort them first otherwise: see [`sort_by_confidence`]).
    pub fn add_image(&mut self, truth: &[ScoredBox], predictions: &[ScoredBox]) {
        self.images += 1;
        for t in truth {
            *self.truths_by_class.entry(t.class_id).or_insert(0) += 1;
        }
        let tp = match_predictions(truth, predictions, 0.5);
        self.predictions.extend(
            predictions
                .iter()
                .zip(tp)
                .map(|(p, tp)| (p.confidence, p.class_id, tp)),
        );
    }

    pub fn report(&self) -> ApReport {
        let mut order: Vec<usize> = (0..self.predictions.len()).collect();
        // Stable descending (numpy's argsort of -conf, as ap_per_class does it, is a
        // quicksort: only exact ties may differ).
        order.sort_by(|&a, &b| self.predictions[b].0.total_cmp(&self.predictions[a].0));
        let mut ap50_by_class = BTreeMap::new();
        for (&class, &n_truth) in &self.truths_by_class {
            let (mut tp, mut fp) = (0.0f64, 0.0f64);
            let mut recall = Vec::new();
            let mut precision = Vec::new();
            for &i in &order {
                let (_, c, is_tp) = self.predictions[i];
                if c != class {
                    continue;
                }
                if is_tp {
                    tp += 1.0;
                } else {
                    fp += 1.0;
                }
                recall.push(tp / (n_truth as f64 + 1e-16));
                precision.push(tp / (tp + fp));
            }
            // ultralytics leaves AP at 0 for a class without predictions.
            let ap = if recall.is_empty() {
                0.0
            } else {
                compute_ap(&recall, &precision)
            };
            ap50_by_class.insert(class, ap);
        }
        let map50 = if ap50_by_class.is_empty() {
            0.0
        } else {
            ap50_by_class.values().sum::<f64>() / ap50_by_class.len() as f64
        };
        ApReport {
            map50,
            ap50_by_class,
            images: self.images,
            truths: self.truths_by_class.values().sum(),
            predictions: self.predictions.len(),
        }
    }
}

/// Sorts predictions by descending confidence, keeping the given order among equals.
pub fn sort_by_confidence(predictions: &mut [ScoredBox]) {
    predictions.sort_by(|a, b| b.confidence.total_cmp(&a.confidence));
}

/// Parses a YOLO label file: `class cx cy w h` per line, with an optional sixth field, the
/// confidence (ultralytics' `save_conf`). Truth files have no confidence (1 is used).
pub fn parse_labels(text: &str) -> Result<Vec<ScoredBox>, String> {
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let fields: Vec<&str> = line.split_whitespace().collect();
        if fields.is_empty() {
            continue;
        }
        if fields.len() != 5 && fields.len() != 6 {
            return Err(format!(
                "line {}: {} fields, expected 5 or 6",
                n + 1,
                fields.len()
            ));
        }
        let class_id: u32 = fields[0]
            .parse()
            .map_err(|_| format!("line {}: class '{}' is not a class index", n + 1, fields[0]))?;
        let mut v = [0f64; 5];
        for (slot, f) in v.iter_mut().zip(&fields[1..]) {
            *slot = f
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| format!("line {}: '{f}' is not a number", n + 1))?;
        }
        let conf = if fields.len() == 6 { v[4] } else { 1.0 };
        out.push(ScoredBox::from_cxcywh(class_id, v[0], v[1], v[2], v[3], conf));
    }
    Ok(out)
}

/// Scores a folder of predicted label files against a folder of truth label files, pairing
/// them by file name: every truth file is an image (a missing prediction file means no
/// detections); prediction files without a truth file are an error (wrong folder?).
pub fn score_label_dirs(truth_dir: &Path, predicted_dir: &Path) -> Result<ApReport, String> {
    let list = |dir: &Path| -> Result<BTreeMap<String, std::path::PathBuf>, String> {
        let rd = std::fs::read_dir(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
        let mut m = BTreeMap::new();
        for e in rd.flatten() {
            let p = e.path();
            if p.extension().is_some_and(|x| x == "txt") {
                if let Some(name) = p.file_name().and_then(|n| n.to_str()) {
                    m.insert(name.to_string(), p.clone());
                }
            }
        }
        Ok(m)
    };
    let truth_files = list(truth_dir)?;
    let pred_files = list(predicted_dir)?;
    if let Some(extra) = pred_files.keys().find(|k| !truth_files.contains_key(*k)) {
        return Err(format!(
            "{} has predictions for {extra} but {} has no truth for it",
            predicted_dir.display(),
            truth_dir.display()
        ));
    }
    let read = |p: &Path| -> Result<Vec<ScoredBox>, String> {
        let text = std::fs::read_to_string(p).map_err(|e| format!("{}: {e}", p.display()))?;
        parse_labels(&text).map_err(|e| format!("{}: {e}", p.display()))
    };
    let mut scorer = ApScorer::default();
    for (name, tp) in &truth_files {
        let truth = read(tp)?;
        let mut preds = match pred_files.get(name) {
            Some(pp) => read(pp)?,
            None => Vec::new(),
        };
        sort_by_confidence(&mut preds);
        scorer.add_image(&truth, &preds);
    }
    Ok(scorer.report())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn b(x0: f64, y0: f64, x1: f64, y1: f64, conf: f64) -> ScoredBox {
        ScoredBox {
            class_id: 0,
            x_min: x0,
            y_min: y0,
            x_max: x1,
            y_max: y1,
            confidence: conf,
        }
    }

    #[test]
    fn perfect_detections_score_0995_and_none_zero() {
        let truth = [b(0.0, 0.0, 10.0, 10.0, 1.0), b(20.0, 20.0, 30.0, 30.0, 1.0)];
        let mut s = ApScorer::default();
        s.add_image(&truth, &truth);
        // 0.995, not 1: the last grid point (recall 1.0) reads the appended 0 precision, as in
        // ultralytics.
        assert!((s.report().map50 - 0.995).abs() < 1e-12, "{:?}", s.report());
        let mut s = ApScorer::default();
        s.add_image(&truth, &[]);
        assert_eq!(s.report().map50, 0.0);
    }

    #[test]
    fn a_duplicate_is_a_false_positive_and_the_more_confident_prediction_takes_the_truth() {
        let truth = [b(0.0, 0.0, 10.0, 10.0, 1.0)];
        // Prediction 0 (more confident) overlaps less than prediction 1, and still takes it.
        let preds = [b(1.0, 0.0, 10.0, 10.0, 0.9), b(0.0, 0.0, 10.0, 10.0, 0.8)];
        assert_eq!(match_predictions(&truth, &preds, 0.5), vec![true, false]);
        // Each prediction takes its best untaken truth: the second one falls back to the other.
        let two = [b(0.0, 0.0, 10.0, 10.0, 1.0), b(2.0, 0.0, 12.0, 10.0, 1.0)];
        let preds = [b(1.0, 0.0, 11.0, 10.0, 0.9), b(0.0, 0.0, 10.0, 10.0, 0.8)];
        assert_eq!(match_predictions(&two, &preds, 0.5), vec![true, true]);
        // A best truth below the threshold leaves the prediction false and the truth free.
        let preds = [b(7.0, 0.0, 17.0, 10.0, 0.9), b(2.0, 0.0, 12.0, 10.0, 0.8)];
        assert_eq!(match_predictions(&two, &preds, 0.5), vec![false, true]);
        // Below the threshold nothing matches; another class never matches.
        assert_eq!(
            match_predictions(&truth, &[b(6.0, 0.0, 16.0, 10.0, 0.9)], 0.5),
            vec![false]
        );
        let mut other = b(0.0, 0.0, 10.0, 10.0, 0.9);
        other.class_id = 1;
        assert_eq!(match_predictions(&truth, &[other], 0.5), vec![false]);
        // IoU exactly at the threshold counts (>=): [0,10] x [0,10] against [0,20] x [0,10]
        // is 0.5 up to the 1e-7 eps, so use a box a hair larger than half.
        assert_eq!(
            match_predictions(&truth, &[b(0.0, 0.0, 19.999, 10.0, 0.9)], 0.5),
            vec![true]
        );
    }

    #[test]
    fn ap_is_the_101_point_envelope_integrated_by_trapezoids() {
        // Hand-computed: TP, FP, TP over 2 truths -> recall [0.5, 0.5, 1], precision
        // [1, 0.5, 2/3]; with the ends, mrec [0, 0.5, 0.5, 1, 1] and the envelope
        // [1, 1, 2/3, 2/3, 0]. numpy's interp takes the right-most of repeated points, so on
        // the grid x = 0, 0.01, ..., 1 the curve is 1 below 0.5, 2/3 from 0.5 and 0 at 1.
        let ap = compute_ap(&[0.5, 0.5, 1.0], &[1.0, 0.5, 2.0 / 3.0]);
        // Trapezoids of width 0.01: 49 at 1, one from 1 to 2/3, 49 at 2/3, one from 2/3 to 0.
        let want = 0.49 + (1.0 + 2.0 / 3.0) / 2.0 * 0.01 + 49.0 * 0.01 * 2.0 / 3.0 + 0.01 / 3.0;
        assert!((ap - want).abs() < 1e-12, "{ap} vs {want}");
        // One TP of one truth: precision 1 to recall 1, the last trapezoid falls to 0.
        assert!((compute_ap(&[1.0], &[1.0]) - 0.995).abs() < 1e-12);
        // A curve that stops short of recall 1 has precision 0 beyond it (values from
        // ultralytics 8.4.190's compute_ap): 49 trapezoids at 1 and one down to 0.
        assert!((compute_ap(&[0.5], &[1.0]) - 0.495).abs() < 1e-12);
        assert!((compute_ap(&[0.25, 0.5], &[1.0, 0.5]) - 0.435).abs() < 1e-12);
    }

    #[test]
    fn ranking_over_images_decides_the_curve() {
        // Image 1: a confident FP; image 2: a less confident TP. One truth in all.
        let mut s = ApScorer::default();
        s.add_image(&[], &[b(0.0, 0.0, 1.0, 1.0, 0.9)]);
        s.add_image(&[b(0.0, 0.0, 10.0, 10.0, 1.0)], &[b(0.0, 0.0, 10.0, 10.0, 0.5)]);
        let r = s.report();
        // Sorted: FP (r 0, p 0), TP (r 1, p 0.5): envelope 0.5 up to recall 1.
        let want = compute_ap(&[0.0, 1.0], &[0.0, 0.5]);
        assert!((r.map50 - want).abs() < 1e-12);
        assert!((want - 0.4975).abs() < 1e-12, "{want}");
        assert_eq!((r.images, r.truths, r.predictions), (2, 1, 2));
    }

    #[test]
    fn label_files_parse_with_and_without_confidence_and_bad_lines_are_named() {
        let v = parse_labels("0 0.5 0.5 0.2 0.1 0.75\n\n1 0.1 0.2 0.02 0.04\n").expect("parse");
        assert_eq!(v.len(), 2);
        assert!((v[0].x_min - 0.4).abs() < 1e-12 && (v[0].confidence - 0.75).abs() < 1e-12);
        assert_eq!((v[1].class_id, v[1].confidence), (1, 1.0));
        assert!(parse_labels("0 0.5 0.5\n").expect_err("short").contains("line 1"));
        assert!(parse_labels("x 0.5 0.5 0.1 0.1\n").is_err());
        assert!(parse_labels("0 0.5 nan 0.1 0.1\n").is_err());
    }
}
