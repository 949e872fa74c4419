//! Synthetic image-plane sequences with ground truth, for tests, evaluation and benchmarks.
//!
//! Targets move with a constant velocity plus a sway (plants in a breeze, a vibrating mount),
//! bounce off the image border, and are detected with a center and size jitter proportional to
//! the box size, missed detections and false positives. Everything is drawn from one seeded
//! ChaCha8 stream, so a seed names a sequence.

use crate::mot::MotRow;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// How a sequence is generated.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthParams {
    pub frames: u32,
    pub targets: usize,
    pub image_px: [f64; 2],
    /// Box heights are drawn uniformly from this range.
    pub height_px: [f64; 2],
    /// Width / height.
    pub aspect: f64,
    /// Speed (px per frame) drawn uniformly from this range, in a random direction.
    pub speed_px: [f64; 2],
    /// Sway amplitude in units of the box height, and its period range in frames.
    pub sway_per_height: f64,
    pub sway_period_frames: [f64; 2],
    /// Detection center noise std in units of the box height (each axis).
    pub jitter_per_height: f64,
    /// Detection width/height noise std as a fraction of the size.
    pub size_jitter: f64,
    pub miss_probability: f64,
    pub false_positives_per_frame: f64,
    pub seed: u64,
}

impl SynthParams {
    /// Peppers in a breeze seen by the harvester camera (1280x720): small boxes, slow sway, a few
    /// pixels of detector jitter.
    pub fn peppers(seed: u64) -> Self {
        Self {
            frames: 300,
            targets: 8,
            image_px: [1280.0, 720.0],
            height_px: [30.0, 60.0],
            aspect: 1.0,
            speed_px: [0.0, 0.5],
            sway_per_height: 0.15,
            sway_period_frames: [30.0, 90.0],
            jitter_per_height: 0.03,
            size_jitter: 0.05,
            miss_probability: 0.05,
            false_positives_per_frame: 0.1,
            seed,
        }
    }

    /// Peppers on a still day, the regime the paper's fixed `R = 1 px^2` was tuned for: sub-pixel
    /// detector jitter and a sway of a few pixels.
    pub fn peppers_calm(seed: u64) -> Self {
        Self {
            sway_per_height: 0.03,
            jitter_per_height: 0.01,
            size_jitter: 0.02,
            ..Self::peppers(seed)
        }
    }

    /// Pedestrian-like boxes (MOTChallenge scale) with noisy detections.
    pub fn pedestrians(seed: u64) -> Self {
        Self {
            frames: 300,
            targets: 15,
            image_px: [1920.0, 1080.0],
            height_px: [80.0, 300.0],
            aspect: 0.41,
            speed_px: [0.5, 4.0],
            sway_per_height: 0.0,
            sway_period_frames: [30.0, 60.0],
            jitter_per_height: 0.04,
            size_jitter: 0.05,
            miss_probability: 0.1,
            false_positives_per_frame: 0.5,
            seed,
        }
    }

    /// A dense cluster where boxes overlap often.
    pub fn cluster(seed: u64) -> Self {
        Self {
            frames: 300,
            targets: 12,
            image_px: [640.0, 480.0],
            height_px: [50.0, 80.0],
            aspect: 1.0,
            speed_px: [1.0, 3.0],
            sway_per_height: 0.05,
            sway_period_frames: [30.0, 60.0],
            jitter_per_height: 0.03,
            size_jitter: 0.05,
            miss_probability: 0.05,
            false_positives_per_frame: 0.1,
            seed,
        }
    }
}

/// Ground truth and detections of one sequence.
#[derive(Debug, Clone, Default)]
pub struct SynthSequence {
    pub frames: u32,
    /// `frame,id,x,y,w,h,1`.
    pub gt: Vec<MotRow>,
    /// `frame,-1,x,y,w,h,conf`.
    pub det: Vec<MotRow>,
}

#[derive(Debug, Clone)]
struct Target {
    pos: [f64; 2],
    vel: [f64; 2],
    h: f64,
    sway_amp: f64,
    sway_period: f64,
    sway_phase: f64,
    sway_dir: [f64; 2],
}

fn uniform(rng: &mut ChaCha8Rng, r: [f64; 2]) -> f64 {
    if r[1] > r[0] {
        rng.random_range(r[0]..r[1])
    } else {
        r[0]
    }
}

/// A normal draw by Box-Muller (one of the pair; the generator is not speed-critical).
pub(crate) fn normal(rng: &mut ChaCha8Rng, std: f64) -> f64 {
    if std <= 0.0 {
        return 0.0;
    }
    let u1: f64 = 1.0 - rng.random::<f64>(); // (0, 1]
    let u2: f64 = rng.random();
    std * (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// Generates a sequence of moving, swaying, jittered boxes.
pub fn generate(p: &SynthParams) -> SynthSequence {
    let mut rng = ChaCha8Rng::seed_from_u64(p.seed);
    let mut targets: Vec<Target> = (0..p.targets)
        .map(|_| {
            let h = uniform(&mut rng, p.height_px);
            let w = h * p.aspect;
            let angle = rng.random_range(0.0..std::f64::consts::TAU);
            let speed = uniform(&mut rng, p.speed_px);
            let sway_angle = rng.random_range(0.0..std::f64::consts::TAU);
            Target {
                pos: [
                    rng.random_range(w..(p.image_px[0] - w).max(w + 1.0)),
                    rng.random_range(h..(p.image_px[1] - h).max(h + 1.0)),
                ],
                vel: [speed * angle.cos(), speed * angle.sin()],
                h,
                sway_amp: p.sway_per_height * h,
                sway_period: uniform(&mut rng, p.sway_period_frames),
                sway_phase: rng.random_range(0.0..std::f64::consts::TAU),
                sway_dir: [sway_angle.cos(), sway_angle.sin()],
            }
        })
        .collect();
    let boxes: Vec<_> = targets.iter().map(|t| t.h).collect();
    let mut seq = SynthSequence {
        frames: p.frames,
        ..Default::default()
    };
    for f in 1..=p.frames {
        for (id, t) in targets.iter_mut().enumerate() {
            let h = boxes[id];
            let w = h * p.aspect;
            let s = t.sway_amp * (std::f64::consts::TAU * f as f64 / t.sway_period + t.sway_phase).sin();
            let c = [t.pos[0] + s * t.sway_dir[0], t.pos[1] + s * t.sway_dir[1]];
            seq.gt.push(MotRow {
                frame: f,
                id: id as i64 + 1,
                x_px: c[0] - w / 2.0,
                y_px: c[1] - h / 2.0,
                w_px: w,
                h_px: h,
                conf: 1.0,
            });
            if !rng.random_bool(p.miss_probability.clamp(0.0, 1.0)) {
                let dw = w * (1.0 + normal(&mut rng, p.size_jitter)).max(0.2);
                let dh = h * (1.0 + normal(&mut rng, p.size_jitter)).max(0.2);
                let dc = [
                    c[0] + normal(&mut rng, p.jitter_per_height * h),
                    c[1] + normal(&mut rng, p.jitter_per_height * h),
                ];
                seq.det.push(MotRow {
                    frame: f,
                    id: -1,
                    x_px: dc[0] - dw / 2.0,
                    y_px: dc[1] - dh / 2.0,
                    w_px: dw,
                    h_px: dh,
                    conf: rng.random_range(0.5..1.0),
                });
            }
            // Move, bouncing off the border.
            for a in 0..2 {
                let half = if a == 0 { w / 2.0 } else { h / 2.0 };
                t.pos[a] += t.vel[a];
                if t.pos[a] < half || t.pos[a] > p.image_px[a] - half {
                    t.vel[a] = -t.vel[a];
                    t.pos[a] = t.pos[a].clamp(half, p.image_px[a] - half);
                }
            }
        }
        // False positives: Poisson-ish by Bernoulli trials.
        let trials = (p.false_positives_per_frame * 4.0).ceil() as usize;
        for _ in 0..trials {
            if rng.random_bool((p.false_positives_per_frame / trials.max(1) as f64).clamp(0.0, 1.0)) {
                let h = uniform(&mut rng, p.height_px);
                let w = h * p.aspect;
                seq.det.push(MotRow {
                    frame: f,
                    id: -1,
                    x_px: rng.random_range(0.0..(p.image_px[0] - w).max(1.0)),
                    y_px: rng.random_range(0.0..(p.image_px[1] - h).max(1.0)),
                    w_px: w,
                    h_px: h,
                    conf: rng.random_range(0.3..0.7),
                });
            }
        }
    }
    seq
}

/// Pairs of targets on the same row walking into each other and through: the boxes overlap for
/// several frames, the case the motion cue exists for. The two rows are `offset_per_height`
/// box heights apart; pairs are stacked vertically.
pub fn crossing(
    pairs: usize,
    frames: u32,
    speed_px: f64,
    h_px: f64,
    offset_per_height: f64,
    jitter_per_height: f64,
    seed: u64,
) -> SynthSequence {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut seq = SynthSequence {
        frames,
        ..Default::default()
    };
    let w = h_px;
    let mid = frames as f64 / 2.0;
    for f in 1..=frames {
        for k in 0..pairs {
            let y = 60.0 + k as f64 * 2.5 * h_px;
            let center_x = 640.0;
            let offset = (f as f64 - mid) * speed_px;
            for (j, x) in [center_x + offset, center_x - offset].into_iter().enumerate() {
                let id = (2 * k + j) as i64 + 1;
                let half = 0.5 * offset_per_height * h_px;
                let yy = y + if j == 0 { half } else { -half };
                seq.gt.push(MotRow {
                    frame: f,
                    id,
                    x_px: x - w / 2.0,
                    y_px: yy - h_px / 2.0,
                    w_px: w,
                    h_px,
                    conf: 1.0,
                });
                let dc = [
                    x + normal(&mut rng, jitter_per_height * h_px),
                    yy + normal(&mut rng, jitter_per_height * h_px),
                ];
                seq.det.push(MotRow {
                    frame: f,
                    id: -1,
                    x_px: dc[0] - w / 2.0,
                    y_px: dc[1] - h_px / 2.0,
                    w_px: w,
                    h_px,
                    conf: 0.9,
                });
            }
        }
    }
    seq
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_sequence_and_boxes_stay_in_the_image() {
        let p = SynthParams::pedestrians(5);
        let a = generate(&p);
        let b = generate(&p);
        assert_eq!(a.gt, b.gt);
        assert_eq!(a.det, b.det);
        assert_eq!(a.gt.len(), (p.frames as usize) * p.targets);
        for r in &a.gt {
            let c = [r.x_px + r.w_px / 2.0, r.y_px + r.h_px / 2.0];
            assert!(c[0] >= 0.0 && c[0] <= p.image_px[0] && c[1] >= 0.0 && c[1] <= p.image_px[1]);
        }
        let c = generate(&SynthParams::pedestrians(6));
        assert_ne!(a.det, c.det);
    }

    #[test]
    fn crossing_boxes_overlap_in_the_middle() {
        let s = crossing(1, 41, 3.0, 40.0, 0.2, 0.0, 1);
        let at = |f: u32, id: i64| *s.gt.iter().find(|r| r.frame == f && r.id == id).expect("row");
        let overlap = crate::assoc::iou(&at(21, 1).pixel_box(), &at(21, 2).pixel_box());
        assert!(overlap > 0.5, "{overlap}");
        assert!(crate::assoc::iou(&at(1, 1).pixel_box(), &at(1, 2).pixel_box()) == 0.0);
    }
}
