//! Synthetic image-plane sequences with ground truth, for tests, evaluation and benchmarks.
//!
//! Targets move with a constant velocity plus a sway (plants in a breeze, a vibrating mount),
//! bounce off the image border, and are detected with a center and size jitter proportional to
//! the box size, missed detections and false positives. Everything is drawn from one seeded
//! ChaCha8 stream, so a seed names a sequence. The named scenarios are rows of one table,
//! [`SCENARIOS`].

use crate::mot::MotRow;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// How a sequence is generated: the columns of [`SCENARIOS`] plus its length and seed.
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
    /// In units of the box height.
    pub sway: Sway,
    /// Detection center noise std in units of the box height (each axis).
    pub jitter_per_height: f64,
    /// Detection width/height noise std as a fraction of the size.
    pub size_jitter: f64,
    pub miss_probability: f64,
    pub false_positives_per_frame: f64,
    pub seed: u64,
}

/// A periodic sway: amplitude (in the unit of the generator) and the range its period (frames)
/// is drawn from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sway {
    pub amplitude: f64,
    pub period_frames: [f64; 2],
}

/// One target's sway, drawn from a [`Sway`]: `amplitude * sin(2 pi t / period + phase)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct SwayPhase {
    pub period: f64,
    pub phase: f64,
}

impl SwayPhase {
    /// `(sin, cos)` of the sway's angle at frame `t`.
    pub fn at(&self, t: f64) -> (f64, f64) {
        (std::f64::consts::TAU * t / self.period + self.phase).sin_cos()
    }
}

/// The named image-plane scenarios of `pepper eval tracking`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scenario {
    /// Peppers in a breeze seen by the harvester camera: small boxes, slow sway, a few pixels
    /// of detector jitter.
    Peppers,
    /// The same peppers on a still day, the regime the paper's fixed `R = 1 px^2` was tuned
    /// for: sub-pixel detector jitter and a sway of a few pixels.
    PeppersCalm,
    /// A dense cluster where boxes overlap often.
    Cluster,
    /// Pedestrian-like boxes (MOTChallenge scale) with noisy detections.
    Pedestrians,
}

/// One row of [`SCENARIOS`], in the column order of its header.
type Row = (
    usize,
    [f64; 2],
    [f64; 2],
    f64,
    [f64; 2],
    f64,
    [f64; 2],
    f64,
    f64,
    f64,
    f64,
);

/// Every scenario, 300 frames each.
#[rustfmt::skip]
pub const SCENARIOS: [(Scenario, &str, Row); 4] = [
    //                                      targets image px       box h px     w/h  speed px/f  sway/h sway period f jitter/h size miss FP/frame
    (Scenario::Peppers,     "peppers",      (8,  [1280.0, 720.0], [30.0, 60.0], 1.0, [0.0, 0.5], 0.15, [30.0, 90.0], 0.03, 0.05, 0.05, 0.1)),
    (Scenario::PeppersCalm, "peppers-calm", (8,  [1280.0, 720.0], [30.0, 60.0], 1.0, [0.0, 0.5], 0.03, [30.0, 90.0], 0.01, 0.02, 0.05, 0.1)),
    (Scenario::Cluster,     "cluster",      (12, [640.0, 480.0], [50.0, 80.0], 1.0, [1.0, 3.0], 0.05, [30.0, 60.0], 0.03, 0.05, 0.05, 0.1)),
    (Scenario::Pedestrians, "pedestrians",  (15, [1920.0, 1080.0], [80.0, 300.0], 0.41, [0.5, 4.0], 0.0, [30.0, 60.0], 0.04, 0.05, 0.1, 0.5)),
];

impl Scenario {
    fn row(self) -> &'static (Scenario, &'static str, Row) {
        // Every variant has a row (the table test checks it); Peppers is the first.
        SCENARIOS.iter().find(|r| r.0 == self).unwrap_or(&SCENARIOS[0])
    }

    /// The short name (file and table names).
    pub fn name(self) -> &'static str {
        self.row().1
    }

    /// What the scenario is, for the report.
    pub fn description(self) -> &'static str {
        match self {
            Scenario::Peppers => {
                "8 peppers in a breeze, 1280x720, boxes 30-60 px, sway 0.15 h, jitter 0.03 h"
            }
            Scenario::PeppersCalm => {
                "the same peppers on a still day: sway 0.03 h, jitter 0.01 h (sub-pixel)"
            }
            Scenario::Cluster => "12 targets in 640x480 moving 1-3 px/frame: boxes overlap often",
            Scenario::Pedestrians => {
                "15 pedestrian boxes (MOTChallenge scale), 0.5-4 px/frame, 10% misses, 0.5 FP/frame"
            }
        }
    }

    /// The sequence of `seed`.
    pub fn params(self, seed: u64) -> SynthParams {
        let (targets, image_px, height_px, aspect, speed_px, sway, period, jitter, size, miss, fp) =
            self.row().2;
        SynthParams {
            frames: 300,
            targets,
            image_px,
            height_px,
            aspect,
            speed_px,
            sway: Sway {
                amplitude: sway,
                period_frames: period,
            },
            jitter_per_height: jitter,
            size_jitter: size,
            miss_probability: miss,
            false_positives_per_frame: fp,
            seed,
        }
    }
}

impl SynthParams {
    /// [`Scenario::Pedestrians`] (the benchmark's sequence).
    pub fn pedestrians(seed: u64) -> Self {
        Scenario::Pedestrians.params(seed)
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
    sway: SwayPhase,
    /// Unit vector the sway moves along.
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
                sway: SwayPhase {
                    period: uniform(&mut rng, p.sway.period_frames),
                    phase: rng.random_range(0.0..std::f64::consts::TAU),
                },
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
            let s = p.sway.amplitude * h * t.sway.at(f as f64).0;
            let c = [t.pos[0] + s * t.sway_dir[0], t.pos[1] + s * t.sway_dir[1]];
            seq.gt.push(MotRow::centered(f, id as i64 + 1, c, [w, h], 1.0));
            if !rng.random_bool(p.miss_probability.clamp(0.0, 1.0)) {
                let dw = w * (1.0 + normal(&mut rng, p.size_jitter)).max(0.2);
                let dh = h * (1.0 + normal(&mut rng, p.size_jitter)).max(0.2);
                let dc = [
                    c[0] + normal(&mut rng, p.jitter_per_height * h),
                    c[1] + normal(&mut rng, p.jitter_per_height * h),
                ];
                let conf = rng.random_range(0.5..1.0);
                seq.det.push(MotRow::centered(f, -1, dc, [dw, dh], conf));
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

/// The crossing scenario of `pepper eval tracking`: 4 pairs of 50 px boxes passing each other
/// at 10 px/frame, rows 0.2 box heights apart, 3 % jitter, 61 frames.
pub fn crossing_eval(seed: u64) -> SynthSequence {
    crossing(4, 61, 10.0, 50.0, 0.2, 0.03, seed)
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
                seq.gt.push(MotRow::centered(f, id, [x, yy], [w, h_px], 1.0));
                let dc = [
                    x + normal(&mut rng, jitter_per_height * h_px),
                    yy + normal(&mut rng, jitter_per_height * h_px),
                ];
                seq.det.push(MotRow::centered(f, -1, dc, [w, h_px], 0.9));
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
    fn every_scenario_has_one_row() {
        for (s, name, _) in SCENARIOS {
            assert_eq!(s.name(), name);
            assert_eq!(SCENARIOS.iter().filter(|r| r.0 == s).count(), 1, "{name}");
            assert_eq!(s.params(3).seed, 3);
        }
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
