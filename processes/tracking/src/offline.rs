//! The offline tracker: MOTChallenge detections in, MOTChallenge results out (image plane only).

use crate::mot::{by_frame, to_detection, write_result_line, MotRow};
use crate::tracker::{Tracker, TrackerError};
use pepper_config::TrackingConfig;
use pepper_shared_types::{Detection, TrackState};

/// What a run saw.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct OfflineSummary {
    pub frames: u32,
    pub detections: u64,
    /// Below `min_confidence`.
    pub detections_filtered: u64,
    /// Refused by the tracker as malformed.
    pub detections_rejected: u64,
    pub result_rows: u64,
    pub tracks_born: u64,
}

/// Tracks every frame `1..=last` of `rows` (frames without a row have no detections) and returns
/// the result rows, by frame: one per track matched in a frame, with the track's filtered box
/// and the matched detection's confidence as written in the file. Tracks that are only
/// predicted in a frame, and tracks that die before they are confirmed (`min_hits`), are not
/// written (a standard evaluator would count them as false positives). Offline nothing forces
/// an answer before confirmation, so a confirmed track is written from its first match on.
pub fn track_mot_rows(
    rows: &[MotRow],
    cfg: &TrackingConfig,
    min_confidence: Option<f64>,
) -> Result<(Vec<MotRow>, OfflineSummary), TrackerError> {
    let mut tracker = Tracker::new(cfg, 0)?;
    let frames = by_frame(rows);
    let mut out = Vec::new();
    let mut summary = OfflineSummary {
        frames: frames.len() as u32,
        ..Default::default()
    };
    let mut kept: Vec<MotRow> = Vec::new();
    let mut dets: Vec<Detection> = Vec::new();
    // Rows of tracks not yet confirmed, written once they are (at most min_hits - 1 each).
    let mut tentative: Vec<MotRow> = Vec::new();
    for (i, frame_rows) in frames.iter().enumerate() {
        kept.clear();
        kept.extend(
            frame_rows
                .iter()
                .filter(|r| min_confidence.is_none_or(|m| r.conf >= m)),
        );
        summary.detections += frame_rows.len() as u64;
        summary.detections_filtered += (frame_rows.len() - kept.len()) as u64;
        dets.clear();
        dets.extend(kept.iter().map(to_detection));
        let st = tracker.step(&dets, 1.0, None)?;
        summary.detections_rejected += u64::from(st.detections_rejected);
        summary.tracks_born += u64::from(st.born);
        for t in tracker.tracks() {
            if t.state != TrackState::Tracked {
                continue;
            }
            let Some(di) = t.detection_index else { continue };
            if t.confirmed && tentative.iter().any(|r| r.id == t.id as i64) {
                out.extend(tentative.iter().filter(|r| r.id == t.id as i64));
                tentative.retain(|r| r.id != t.id as i64);
            }
            let b = t.bbox();
            let target = if t.confirmed { &mut out } else { &mut tentative };
            target.push(MotRow {
                frame: i as u32 + 1,
                id: t.id as i64,
                x_px: b.x_min_px as f64,
                y_px: b.y_min_px as f64,
                w_px: b.width_px() as f64,
                h_px: b.height_px() as f64,
                conf: kept[di].conf,
            });
        }
        // A track that is gone, or missed before it was confirmed, is never written.
        tentative.retain(|r| {
            tracker
                .tracks()
                .iter()
                .any(|t| t.id as i64 == r.id && t.detection_index.is_some())
        });
    }
    // Stable: rows written late keep their frame order.
    out.sort_by_key(|r| r.frame);
    summary.result_rows = out.len() as u64;
    Ok((out, summary))
}

/// Result rows as MOTChallenge text.
pub fn format_results(rows: &[MotRow]) -> String {
    let mut s = String::with_capacity(rows.len() * 48);
    for r in rows {
        write_result_line(&mut s, r.frame, r.id.max(0) as u64, &r.pixel_box(), r.conf);
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mot::parse_mot;
    use pepper_config::TrackingPreset;
    use std::path::Path;

    #[test]
    fn two_boxes_keep_two_ids_through_a_gap() {
        let mut text = String::new();
        for f in 1..=20u32 {
            if f == 10 {
                continue; // a frame with no detections
            }
            let x = 100.0 + f as f64;
            text += &format!("{f},-1,{x},50,40,80,0.9\n{f},-1,400,50,40,80,0.8\n");
            if f == 5 {
                text += "5,-1,800,300,40,80,0.9\n"; // a one-frame false positive
            }
        }
        text += "21,-1,400,50,40,80,0.1\n";
        let rows = parse_mot(&text, Path::new("det.txt")).expect("valid");
        let cfg = TrackingConfig::preset(TrackingPreset::Default);
        let (out, summary) = track_mot_rows(&rows, &cfg, Some(0.5)).expect("runs");
        assert_eq!(summary.frames, 21);
        assert_eq!(summary.detections_filtered, 1);
        assert_eq!(summary.tracks_born, 3);
        // 19 frames of each box: a track is written from its first match once confirmed.
        assert_eq!(out.len(), 38);
        assert!(out.windows(2).all(|w| w[0].frame <= w[1].frame));
        let ids: std::collections::BTreeSet<i64> = out.iter().map(|r| r.id).collect();
        assert_eq!(ids.len(), 2);
        assert!(out.iter().all(|r| r.frame != 10 && r.frame != 21));
        // The one-frame track was never confirmed, so never written.
        assert!(out.iter().all(|r| r.x_px < 700.0));
        // The confidence written is the file's.
        assert!(out.iter().any(|r| r.conf == 0.8));
        let text = format_results(&out);
        let back = parse_mot(&text, Path::new("res.txt")).expect("parses");
        assert_eq!(back.len(), out.len());
        assert!(text.lines().all(|l| l.ends_with(",-1,-1,-1")));
    }
}
