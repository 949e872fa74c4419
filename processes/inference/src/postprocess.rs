//! Decoding YOLOv8's raw output into frame-pixel detections.
//!
//! The output is `[1, 4 + nc, N]`: for each of the N anchors, the box centre, width and height
//! in input pixels, then one score per class (already sigmoid-ed, no objectness). The steps
//! mirror ultralytics' default `non_max_suppression` (best class per anchor, score strictly
//! above the threshold, class-wise greedy NMS in stable descending score order, at most 300
//! kept) and `scale_boxes` (remove the padding, divide by the gain, clip to the frame), so the
//! detections equal those of ultralytics' own predictor.

use crate::letterbox::Letterbox;
use pepper_shared_types::{Detection, DetectionList, PixelBox, MAX_DETECTIONS};

/// ultralytics' `max_det` default.
pub const MAX_DET: usize = 300;
/// ultralytics' `max_nms`: candidates beyond this many (by score) are not considered.
pub const MAX_NMS: usize = 30_000;

/// Thresholds of the decoding.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PostprocessParams {
    /// A box is a candidate when its best class score is strictly above this.
    pub confidence_threshold: f32,
    /// A box is suppressed when its IoU with a kept box of the same class is strictly above this.
    pub nms_iou_threshold: f32,
}

/// A decoded box in network-input pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Candidate {
    pub x_min: f32,
    pub y_min: f32,
    pub x_max: f32,
    pub y_max: f32,
    pub score: f32,
    pub class_id: u32,
}

impl Candidate {
    fn area(&self) -> f32 {
        (self.x_max - self.x_min) * (self.y_max - self.y_min)
    }

    /// IoU as torchvision's CPU kernel computes it.
    fn iou(&self, o: &Candidate) -> f32 {
        let w = (self.x_max.min(o.x_max) - self.x_min.max(o.x_min)).max(0.0);
        let h = (self.y_max.min(o.y_max) - self.y_min.max(o.y_min)).max(0.0);
        let inter = w * h;
        inter / (self.area() + o.area() - inter)
    }
}

/// The shape of a YOLOv8 detection output.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct OutputLayout {
    pub classes: usize,
    pub anchors: usize,
}

impl OutputLayout {
    pub fn len(&self) -> usize {
        (4 + self.classes) * self.anchors
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Reusable buffers for decoding, so that a frame allocates nothing once warmed up.
#[derive(Debug, Default)]
pub struct Postprocessor {
    candidates: Vec<Candidate>,
    kept: Vec<Candidate>,
    suppressed: Vec<bool>,
}

impl Postprocessor {
    /// Decodes `output` (laid out as `layout`) into `kept()`: boxes in input pixels, most
    /// confident first. Returns false when `output` does not have the layout's length.
    pub fn run(&mut self, output: &[f32], layout: OutputLayout, params: PostprocessParams) -> bool {
        self.candidates.clear();
        self.kept.clear();
        if output.len() != layout.len() || layout.classes == 0 {
            return false;
        }
        let n = layout.anchors;
        let row = |r: usize| &output[r * n..(r + 1) * n];
        let (cx, cy, w, h) = (row(0), row(1), row(2), row(3));
        for i in 0..n {
            let mut best = output[4 * n + i];
            let mut best_class = 0usize;
            for c in 1..layout.classes {
                let s = output[(4 + c) * n + i];
                if s > best {
                    best = s;
                    best_class = c;
                }
            }
            // NaN scores fail this comparison and are dropped, like in torch.
            // A negative size is not a box (a damaged model): kept, it would invert to
            // min > max and every consumer would reject the whole list (found by fuzzing).
            if best > params.confidence_threshold && w[i] >= 0.0 && h[i] >= 0.0 {
                let (half_w, half_h) = (w[i] / 2.0, h[i] / 2.0);
                let c = Candidate {
                    x_min: cx[i] - half_w,
                    y_min: cy[i] - half_h,
                    x_max: cx[i] + half_w,
                    y_max: cy[i] + half_h,
                    score: best,
                    class_id: best_class as u32,
                };
                if [c.x_min, c.y_min, c.x_max, c.y_max].iter().all(|v| v.is_finite()) {
                    self.candidates.push(c);
                }
            }
        }
        // Stable: equal scores keep anchor order, as torchvision's stable sort does.
        self.candidates.sort_by(|a, b| b.score.total_cmp(&a.score));
        self.candidates.truncate(MAX_NMS);
        self.suppressed.clear();
        self.suppressed.resize(self.candidates.len(), false);
        for i in 0..self.candidates.len() {
            if self.suppressed[i] {
                continue;
            }
            let keep = self.candidates[i];
            self.kept.push(keep);
            if self.kept.len() == MAX_DET {
                break;
            }
            for j in i + 1..self.candidates.len() {
                let other = &self.candidates[j];
                if !self.suppressed[j]
                    && other.class_id == keep.class_id
                    && keep.iou(other) > params.nms_iou_threshold
                {
                    self.suppressed[j] = true;
                }
            }
        }
        true
    }

    /// The boxes kept by the last [`Postprocessor::run`], most confident first.
    pub fn kept(&self) -> &[Candidate] {
        &self.kept
    }

    /// The kept boxes mapped into frame pixels, most confident first.
    pub fn frame_detections<'a>(&'a self, letterbox: &'a Letterbox) -> impl Iterator<Item = Detection> + 'a {
        self.kept.iter().map(move |c| Detection {
            bbox: PixelBox {
                x_min_px: letterbox.x_to_frame(c.x_min),
                y_min_px: letterbox.y_to_frame(c.y_min),
                x_max_px: letterbox.x_to_frame(c.x_max),
                y_max_px: letterbox.y_to_frame(c.y_max),
            },
            confidence: c.score.clamp(0.0, 1.0),
            class_id: c.class_id,
        })
    }

    /// Maps the kept boxes into frame pixels and writes the most confident
    /// [`MAX_DETECTIONS`] of them into `list` (which keeps its header fields).
    pub fn fill(&self, letterbox: &Letterbox, list: &mut DetectionList) {
        list.count = 0;
        for d in self.frame_detections(letterbox).take(MAX_DETECTIONS) {
            list.push(d);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Builds a `[1, 4 + nc, N]` tensor from (cx, cy, w, h, scores) anchors.
    fn tensor(anchors: &[(f32, f32, f32, f32, &[f32])]) -> (Vec<f32>, OutputLayout) {
        let nc = anchors[0].4.len();
        let n = anchors.len();
        let mut t = vec![0.0; (4 + nc) * n];
        for (i, (cx, cy, w, h, s)) in anchors.iter().enumerate() {
            t[i] = *cx;
            t[n + i] = *cy;
            t[2 * n + i] = *w;
            t[3 * n + i] = *h;
            for (c, v) in s.iter().enumerate() {
                t[(4 + c) * n + i] = *v;
            }
        }
        (
            t,
            OutputLayout {
                classes: nc,
                anchors: n,
            },
        )
    }

    const P: PostprocessParams = PostprocessParams {
        confidence_threshold: 0.25,
        nms_iou_threshold: 0.45,
    };

    #[test]
    fn threshold_is_strict_and_boxes_are_corners() {
        let (t, l) = tensor(&[
            (100.0, 50.0, 20.0, 10.0, &[0.9]),
            (300.0, 50.0, 20.0, 10.0, &[0.25]),
            (500.0, 50.0, 20.0, 10.0, &[0.2501]),
        ]);
        let mut p = Postprocessor::default();
        assert!(p.run(&t, l, P));
        let k = p.kept();
        assert_eq!(k.len(), 2);
        assert_eq!(
            (k[0].x_min, k[0].y_min, k[0].x_max, k[0].y_max),
            (90.0, 45.0, 110.0, 55.0)
        );
        assert_eq!(k[1].score, 0.2501);
    }

    #[test]
    fn nms_suppresses_overlaps_of_the_same_class_only() {
        let (t, l) = tensor(&[
            (100.0, 100.0, 40.0, 40.0, &[0.80, 0.10]),
            (104.0, 100.0, 40.0, 40.0, &[0.90, 0.05]), // IoU with the first: 36*40/(2*1600-1440) = 0.82
            (102.0, 100.0, 40.0, 40.0, &[0.10, 0.70]), // other class: survives
            (130.0, 100.0, 40.0, 40.0, &[0.60, 0.00]), // IoU with the second: 14/66 = 0.21: survives
        ]);
        let mut p = Postprocessor::default();
        assert!(p.run(&t, l, P));
        let got: Vec<(f32, u32)> = p.kept().iter().map(|c| (c.score, c.class_id)).collect();
        assert_eq!(got, vec![(0.90, 0), (0.70, 1), (0.60, 0)]);
    }

    #[test]
    fn iou_exactly_at_threshold_is_kept() {
        // Two 10x10 boxes offset so that IoU = 50/150 = 1/3.
        let params = PostprocessParams {
            confidence_threshold: 0.1,
            nms_iou_threshold: 1.0 / 3.0,
        };
        let (t, l) = tensor(&[(10.0, 10.0, 10.0, 10.0, &[0.9]), (15.0, 10.0, 10.0, 10.0, &[0.8])]);
        let mut p = Postprocessor::default();
        assert!(p.run(&t, l, params));
        assert_eq!(p.kept().len(), 2);
    }

    #[test]
    fn equal_scores_keep_anchor_order() {
        let (t, l) = tensor(&[(10.0, 10.0, 10.0, 10.0, &[0.5]), (11.0, 10.0, 10.0, 10.0, &[0.5])]);
        let mut p = Postprocessor::default();
        assert!(p.run(&t, l, P));
        assert_eq!(p.kept().len(), 1);
        assert_eq!(p.kept()[0].x_min, 5.0, "the first anchor wins the tie");
    }

    #[test]
    fn non_finite_values_never_become_detections() {
        let (t, l) = tensor(&[
            (f32::NAN, 10.0, 10.0, 10.0, &[0.9]),
            (10.0, 10.0, f32::INFINITY, 10.0, &[0.9]),
            (50.0, 10.0, 10.0, 10.0, &[f32::NAN]),
            (90.0, 10.0, 10.0, 10.0, &[0.7]),
        ]);
        let mut p = Postprocessor::default();
        assert!(p.run(&t, l, P));
        assert_eq!(p.kept().len(), 1);
        assert_eq!(p.kept()[0].score, 0.7);
    }

    #[test]
    fn negative_sizes_are_not_boxes_and_never_spoil_the_list() {
        // Fuzz regression: one inverted box made DetectionList::validate reject every box.
        let (t, l) = tensor(&[
            (100.0, 100.0, -20.0, 10.0, &[0.9]),
            (100.0, 100.0, 10.0, -0.5, &[0.9]),
            (300.0, 100.0, 20.0, 10.0, &[0.8]),
        ]);
        let mut p = Postprocessor::default();
        assert!(p.run(&t, l, P));
        assert_eq!(p.kept().len(), 1);
        assert_eq!(p.kept()[0].score, 0.8);
        let lb = Letterbox::new(640, 640, 640, 640).expect("geometry");
        let mut list = DetectionList::default();
        p.fill(&lb, &mut list);
        assert_eq!(list.validate(), Ok(()));
        assert_eq!(list.count, 1);
    }

    #[test]
    fn wrong_length_is_refused() {
        let (t, l) = tensor(&[(10.0, 10.0, 10.0, 10.0, &[0.9])]);
        let mut p = Postprocessor::default();
        assert!(!p.run(&t[1..], l, P));
        assert!(p.kept().is_empty());
    }

    #[test]
    fn fill_maps_to_frame_pixels_and_keeps_the_most_confident() {
        let lb = Letterbox::new(1280, 720, 640, 384).expect("geometry");
        // 100 well-separated boxes with rising scores; the list holds MAX_DETECTIONS.
        let anchors: Vec<(f32, f32, f32, f32, Vec<f32>)> = (0..100)
            .map(|i| {
                (
                    10.0 + 6.0 * i as f32,
                    100.0,
                    4.0,
                    4.0,
                    vec![0.3 + 0.006 * i as f32],
                )
            })
            .collect();
        let refs: Vec<(f32, f32, f32, f32, &[f32])> = anchors
            .iter()
            .map(|(a, b, c, d, s)| (*a, *b, *c, *d, s.as_slice()))
            .collect();
        let (t, l) = tensor(&refs);
        let mut p = Postprocessor::default();
        assert!(p.run(&t, l, P));
        assert_eq!(p.kept().len(), 100);
        let mut list = DetectionList {
            frame_sequence: 42,
            ..Default::default()
        };
        p.fill(&lb, &mut list);
        assert_eq!(list.count as usize, MAX_DETECTIONS);
        assert_eq!(list.frame_sequence, 42);
        assert_eq!(list.validate(), Ok(()));
        let top = list.as_slice()[0];
        assert!((top.confidence - (0.3 + 0.006 * 99.0)).abs() < 1e-6);
        // Anchor 99: centre x 604 in the input -> 1208 in the frame; y 100 - 12 pad -> 176.
        assert_eq!(top.bbox.center_px(), [1208.0, 176.0]);
        assert_eq!(top.bbox.width_px(), 8.0);
        assert!(list
            .as_slice()
            .windows(2)
            .all(|w| w[0].confidence >= w[1].confidence));
    }

    #[test]
    fn boxes_in_the_padding_are_clipped_to_the_frame() {
        let lb = Letterbox::new(1280, 720, 640, 384).expect("geometry");
        let (t, l) = tensor(&[(320.0, 6.0, 20.0, 12.0, &[0.9])]);
        let mut p = Postprocessor::default();
        assert!(p.run(&t, l, P));
        let mut list = DetectionList::default();
        p.fill(&lb, &mut list);
        let b = list.as_slice()[0].bbox;
        assert_eq!((b.y_min_px, b.y_max_px), (0.0, 0.0));
        assert_eq!((b.x_min_px, b.x_max_px), (620.0, 660.0));
    }
}
