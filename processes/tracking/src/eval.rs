//! Scoring results against ground truth: CLEAR MOT (MOTA, ID switches), IDF1, the paper's
//! Table 3 / Table 4 figures, and the Kalman noise ratios of Tables 5 and 6.
//!
//! The matching follows py-motmetrics (`MOTAccumulator` with an IoU distance, `max_iou = 1 -
//! iou_threshold`) so that the figures agree with `tools/eval/motmetrics_score.py`:
//! per frame, an object keeps the hypothesis it was last matched to while their IoU passes the
//! threshold; the rest are matched by a global assignment on `1 - IoU`; a match to another
//! hypothesis than the object's last one is an ID switch. IDF1 takes the one-to-one assignment of
//! object ids to hypothesis ids that maximises the frames they are matched in (IDTP), with
//! `IDF1 = 2 IDTP / (gt boxes + hypothesis boxes)`.
//!
//! Paper-style figures (our definitions; the paper gives none):
//! - Table 3: each ground-truth object present in two consecutive frames is one *pair*; an *ID
//!   match* when it is matched in both frames to the same hypothesis id, otherwise an *ID
//!   switch* (a lost match counts, as the paper's 359 switches of 400 at theta = 0.9 imply);
//!   the *ID matching rate* is matches / pairs.
//! - Table 4: *association accuracy* = (matches - ID switches) / matches; *miss rate* = misses /
//!   ground-truth boxes.
//! - Rows of ground truth with a "consider" flag (7th column) of 0 are ignored.

use crate::assoc::{iou, Assigner, CostMatrix};
use crate::kalman::CenterKalman;
use crate::mot::{by_frame, MotRow};
use nalgebra::{Matrix2, Matrix4};
use std::collections::HashMap;

/// Scores of one sequence.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Scores {
    pub frames: u32,
    pub gt_boxes: u64,
    pub hyp_boxes: u64,
    pub matches: u64,
    pub misses: u64,
    pub false_positives: u64,
    pub id_switches: u64,
    /// Mean IoU of the matches.
    pub mean_iou: f64,
    pub mota: f64,
    pub idtp: u64,
    pub idf1: f64,
    /// Table 3.
    pub pairs: u64,
    pub pair_id_matches: u64,
    pub pair_id_switches: u64,
    pub id_matching_rate: f64,
    /// Table 4.
    pub association_accuracy: f64,
    pub miss_rate: f64,
    /// Distinct ids the hypotheses used.
    pub hyp_ids: u64,
    pub gt_ids: u64,
}

impl Scores {
    /// MOTA, IDF1 and the paper's rates from the counts (after counting, or after summing the
    /// counts of several sequences).
    pub fn finish_ratios(&mut self) {
        let s = self;
        s.mota = 1.0
            - ratio(
                (s.misses + s.false_positives + s.id_switches) as f64,
                s.gt_boxes as f64,
            );
        s.idf1 = ratio(2.0 * s.idtp as f64, (s.gt_boxes + s.hyp_boxes) as f64);
        s.id_matching_rate = ratio(s.pair_id_matches as f64, s.pairs as f64);
        s.association_accuracy = ratio(
            (s.matches - s.id_switches.min(s.matches)) as f64,
            s.matches as f64,
        );
        s.miss_rate = ratio(s.misses as f64, s.gt_boxes as f64);
    }
}

fn ratio(a: f64, b: f64) -> f64 {
    if b > 0.0 {
        a / b
    } else {
        0.0
    }
}

/// Scores `hyp` against `gt` with a match threshold `iou_threshold` (0.5 is standard).
pub fn score(gt: &[MotRow], hyp: &[MotRow], iou_threshold: f64) -> Scores {
    let gt: Vec<MotRow> = gt.iter().filter(|r| r.conf != 0.0).copied().collect();
    let gt_frames = by_frame(&gt);
    let hyp_frames = by_frame(hyp);
    let frames = gt_frames.len().max(hyp_frames.len());
    let empty = Vec::new();

    let mut s = Scores {
        frames: frames as u32,
        ..Default::default()
    };
    let mut last_match: HashMap<i64, i64> = HashMap::new();
    let mut prev_frame_match: HashMap<i64, i64> = HashMap::new();
    let mut iou_sum = 0.0;

    // Co-occurrence counts for IDF1.
    let mut gt_index: HashMap<i64, usize> = HashMap::new();
    let mut hyp_index: HashMap<i64, usize> = HashMap::new();
    let mut co: HashMap<(usize, usize), u64> = HashMap::new();

    let mut cost = CostMatrix::default();
    let mut assigner = Assigner::default();
    let mut pairs_out = Vec::new();
    for f in 0..frames {
        let g = gt_frames.get(f).unwrap_or(&empty);
        let h = hyp_frames.get(f).unwrap_or(&empty);
        s.gt_boxes += g.len() as u64;
        s.hyp_boxes += h.len() as u64;
        for r in g {
            let n = gt_index.len();
            gt_index.entry(r.id).or_insert(n);
        }
        for r in h {
            let n = hyp_index.len();
            hyp_index.entry(r.id).or_insert(n);
        }
        let ious: Vec<f64> = g
            .iter()
            .flat_map(|a| h.iter().map(move |b| iou(&a.pixel_box(), &b.pixel_box())))
            .collect();
        let ok = |i: usize, j: usize| ious[i * h.len() + j] >= iou_threshold;
        for (i, a) in g.iter().enumerate() {
            for (j, b) in h.iter().enumerate() {
                if ok(i, j) {
                    *co.entry((gt_index[&a.id], hyp_index[&b.id])).or_insert(0) += 1;
                }
            }
        }

        let mut g_used = vec![false; g.len()];
        let mut h_used = vec![false; h.len()];
        let mut frame_match: HashMap<i64, i64> = HashMap::new();
        // 1. Keep last correspondences that still hold.
        for (i, a) in g.iter().enumerate() {
            let Some(&prev) = last_match.get(&a.id) else {
                continue;
            };
            if let Some(j) = (0..h.len()).find(|&j| !h_used[j] && h[j].id == prev) {
                if ok(i, j) {
                    g_used[i] = true;
                    h_used[j] = true;
                    frame_match.insert(a.id, prev);
                    iou_sum += ious[i * h.len() + j];
                }
            }
        }
        // 2. Assign the rest globally on 1 - IoU.
        let gi: Vec<usize> = (0..g.len()).filter(|&i| !g_used[i]).collect();
        let hj: Vec<usize> = (0..h.len()).filter(|&j| !h_used[j]).collect();
        cost.reset(gi.len(), hj.len());
        for (r, &i) in gi.iter().enumerate() {
            for (c, &j) in hj.iter().enumerate() {
                if ok(i, j) {
                    cost.set(r, c, 1.0 - ious[i * h.len() + j]);
                }
            }
        }
        // The matrix holds finite costs only, which the solver cannot refuse.
        if assigner.solve(&cost, &mut pairs_out).is_err() {
            pairs_out.clear();
        }
        for &(r, c) in &pairs_out {
            let (i, j) = (gi[r], hj[c]);
            let (oid, hid) = (g[i].id, h[j].id);
            if last_match.get(&oid).is_some_and(|&p| p != hid) {
                s.id_switches += 1;
            }
            g_used[i] = true;
            h_used[j] = true;
            frame_match.insert(oid, hid);
            iou_sum += ious[i * h.len() + j];
        }
        for (&o, &hid) in &frame_match {
            last_match.insert(o, hid);
        }
        s.matches += frame_match.len() as u64;
        s.misses += g_used.iter().filter(|u| !**u).count() as u64;
        s.false_positives += h_used.iter().filter(|u| !**u).count() as u64;

        // Table 3 pairs: objects present in this and the previous frame.
        if f > 0 {
            let prev_ids: Vec<i64> = gt_frames
                .get(f - 1)
                .unwrap_or(&empty)
                .iter()
                .map(|r| r.id)
                .collect();
            for a in g {
                if !prev_ids.contains(&a.id) {
                    continue;
                }
                s.pairs += 1;
                match (prev_frame_match.get(&a.id), frame_match.get(&a.id)) {
                    (Some(p), Some(c)) if p == c => s.pair_id_matches += 1,
                    _ => s.pair_id_switches += 1,
                }
            }
        }
        prev_frame_match = frame_match;
    }

    // IDF1: best one-to-one id assignment by co-occurrence.
    let (ng, nh) = (gt_index.len(), hyp_index.len());
    if ng > 0 && nh > 0 {
        // A pure maximum-weight assignment (not the tracker's maximal-cardinality one): pairs
        // that never co-occur weigh 0.
        let mut w = vec![0.0; ng * nh];
        for (&(i, j), &n) in &co {
            w[i * nh + j] = n as f64;
        }
        if let Ok((rows, cols)) = lsap::solve(ng, nh, &w, true) {
            s.idtp = rows
                .into_iter()
                .zip(cols)
                .map(|(i, j)| co.get(&(i, j)).copied().unwrap_or(0))
                .sum();
        }
    }
    s.gt_ids = ng as u64;
    s.hyp_ids = nh as u64;
    s.mean_iou = ratio(iou_sum, s.matches as f64);
    s.finish_ratios();
    s
}

/// Noise suppression ratio `R_ns = sigma_kf / sigma_obs` and normalised residual
/// `R_nr = sigma_res / sigma_obs` (paper Eqs. 18-19) of the x coordinate of one track's
/// observed centers, filtered with `Q = q I4`, `R = r I2` and the paper's P0.
pub fn kalman_noise_ratios(observed_px: &[[f64; 2]], q: f64, r: f64) -> Option<(f64, f64)> {
    kalman_noise_ratios_with(
        observed_px,
        &(Matrix4::identity() * q),
        &(Matrix2::identity() * r),
    )
}

/// The filtered centers of one track's observed centers (the first is the first observation),
/// with the paper's P0.
pub fn kalman_filtered(observed_px: &[[f64; 2]], qm: &Matrix4<f64>, rm: &Matrix2<f64>) -> Vec<[f64; 2]> {
    let Some(&first) = observed_px.first() else {
        return Vec::new();
    };
    let mut k = CenterKalman::new(first, 10.0, 1000.0);
    let mut out = vec![first];
    for z in &observed_px[1..] {
        k.predict(1.0, qm);
        k.update(*z, rm);
        out.push(k.center_px());
    }
    out
}

/// [`kalman_noise_ratios`] with any `Q` and `R` (e.g. the box-height noise model's).
pub fn kalman_noise_ratios_with(
    observed_px: &[[f64; 2]],
    qm: &Matrix4<f64>,
    rm: &Matrix2<f64>,
) -> Option<(f64, f64)> {
    let filtered: Vec<f64> = kalman_filtered(observed_px, qm, rm)
        .iter()
        .map(|p| p[0])
        .collect();
    if filtered.is_empty() {
        return None;
    }
    let obs: Vec<f64> = observed_px.iter().map(|p| p[0]).collect();
    let res: Vec<f64> = obs.iter().zip(&filtered).map(|(o, f)| o - f).collect();
    let std = |v: &[f64]| {
        let m = v.iter().sum::<f64>() / v.len() as f64;
        (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64).sqrt()
    };
    let so = std(&obs);
    if so == 0.0 {
        return None;
    }
    Some((std(&filtered) / so, std(&res) / so))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(frame: u32, id: i64, x: f64) -> MotRow {
        MotRow {
            frame,
            id,
            x_px: x,
            y_px: 0.0,
            w_px: 10.0,
            h_px: 10.0,
            conf: 1.0,
        }
    }

    #[test]
    fn perfect_tracking_scores_one() {
        let gt: Vec<MotRow> = (1..=10).flat_map(|f| [row(f, 1, 0.0), row(f, 2, 50.0)]).collect();
        let hyp: Vec<MotRow> = gt.iter().map(|r| MotRow { id: r.id + 100, ..*r }).collect();
        let s = score(&gt, &hyp, 0.5);
        assert_eq!(
            (s.matches, s.misses, s.false_positives, s.id_switches),
            (20, 0, 0, 0)
        );
        assert_eq!((s.mota, s.idf1, s.id_matching_rate), (1.0, 1.0, 1.0));
        assert_eq!((s.pairs, s.pair_id_matches), (18, 18));
    }

    #[test]
    fn an_id_switch_is_counted_once_and_costs_idf1() {
        // Object 1 is tracked as 7 for frames 1-5 and as 8 for 6-10.
        let gt: Vec<MotRow> = (1..=10).map(|f| row(f, 1, 0.0)).collect();
        let hyp: Vec<MotRow> = (1..=10)
            .map(|f| row(f, if f <= 5 { 7 } else { 8 }, 1.0))
            .collect();
        let s = score(&gt, &hyp, 0.5);
        assert_eq!(s.id_switches, 1);
        assert_eq!((s.pairs, s.pair_id_switches), (9, 1));
        assert!((s.mota - 0.9).abs() < 1e-12);
        assert_eq!(s.idtp, 5);
        assert!((s.idf1 - 0.5).abs() < 1e-12);
        assert!((s.association_accuracy - 0.9).abs() < 1e-12);
    }

    #[test]
    fn misses_and_false_positives() {
        let gt: Vec<MotRow> = (1..=4).map(|f| row(f, 1, 0.0)).collect();
        // Frame 2 missed, frame 3 off by 8 px (IoU 2/18 < 0.5: a miss and a false positive).
        let hyp = vec![row(1, 5, 0.0), row(3, 5, 8.0), row(4, 5, 0.0)];
        let s = score(&gt, &hyp, 0.5);
        assert_eq!(
            (s.matches, s.misses, s.false_positives, s.id_switches),
            (2, 2, 1, 0)
        );
        assert_eq!(s.miss_rate, 0.5);
        // The gap breaks both pairs around it for Table 3, not the object's identity.
        assert_eq!((s.pairs, s.pair_id_matches, s.pair_id_switches), (3, 0, 3));
        // Ignored ground truth is not scored.
        let mut gt2 = gt.clone();
        gt2.push(MotRow {
            conf: 0.0,
            ..row(2, 9, 100.0)
        });
        assert_eq!(score(&gt2, &hyp, 0.5).gt_boxes, 4);
    }

    #[test]
    fn idf1_takes_the_heaviest_assignment() {
        // Object 1 is hypothesis 5 for 8 frames and 6 for 1; object 2 is hypothesis 5 once.
        let mut gt: Vec<MotRow> = (1..=9).map(|f| row(f, 1, 0.0)).collect();
        gt.push(row(10, 2, 100.0));
        let mut hyp: Vec<MotRow> = (1..=8).map(|f| row(f, 5, 0.0)).collect();
        hyp.push(row(9, 6, 0.0));
        hyp.push(row(10, 5, 100.0));
        let s = score(&gt, &hyp, 0.5);
        assert_eq!(s.idtp, 8);
    }

    #[test]
    fn swapped_ids_in_a_crossing_are_two_switches() {
        let mut gt = Vec::new();
        let mut hyp = Vec::new();
        for f in 1..=6u32 {
            gt.push(row(f, 1, f as f64 * 20.0));
            gt.push(row(f, 2, 200.0 - f as f64 * 20.0));
            let swap = f > 3;
            hyp.push(row(f, if swap { 11 } else { 10 }, f as f64 * 20.0));
            hyp.push(row(f, if swap { 10 } else { 11 }, 200.0 - f as f64 * 20.0));
        }
        let s = score(&gt, &hyp, 0.5);
        assert_eq!(s.id_switches, 2);
        // Co-occurrence, not the CLEAR match, counts for IDF1: both objects share frame 5.
        assert_eq!(s.idtp, 8);
    }

    #[test]
    fn kalman_ratios_follow_the_papers_trend_in_q() {
        // A nearly still center with detector jitter, as in the paper's 60-frame sequence.
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        let obs: Vec<[f64; 2]> = (0..60)
            .map(|t| {
                let x = 600.0 + 1.0 * (t as f64 / 9.0).sin() + rng.random_range(-3.0..3.0);
                [x, 300.0]
            })
            .collect();
        let (ns_low, nr_low) = kalman_noise_ratios(&obs, 0.001, 10.0).expect("varies");
        let (ns_high, nr_high) = kalman_noise_ratios(&obs, 10.0, 10.0).expect("varies");
        // More process noise: less smoothing (R_ns up), better fidelity (R_nr down).
        assert!(
            ns_low < ns_high && nr_low > nr_high,
            "{ns_low} {ns_high} {nr_low} {nr_high}"
        );
        assert!(ns_low < 0.6 && nr_low > 0.8, "{ns_low} {nr_low}");
        assert!(kalman_noise_ratios(&[[1.0, 1.0]; 5], 0.01, 1.0).is_none());
    }
}
