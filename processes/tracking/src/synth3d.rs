//! Synthetic scenes with depth for the 3D stage: stem junctions at known camera-frame points,
//! swaying in a breeze, seen through a pinhole camera with D435i-like depth noise, holes and
//! gross outliers (a leaf or a flying pixel in front of the stem), and detected with jittered
//! boxes. One frame is rendered at a time into caller-owned buffers.

use crate::camera::project_point_px;
use crate::synth::{normal, Sway, SwayPhase};
use pepper_shared_types::{Detection, Intrinsics, PixelBox};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// How a 3D scene is generated.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene3dParams {
    pub targets: usize,
    pub width_px: u32,
    pub height_px: u32,
    /// Junction depths are drawn from this range, mm.
    pub depth_mm: [f64; 2],
    /// Sway amplitude (mm; full in x, half in y, a fifth in z).
    pub sway: Sway,
    /// Depth noise std at 1 m, mm; it grows with the square of the depth (stereo).
    pub depth_noise_at_1m_mm: f64,
    /// Probability that a depth pixel on a target reads 0.
    pub hole_probability: f64,
    /// Probability per target and frame that the whole patch reads too near by 40-250 mm.
    pub outlier_probability: f64,
    /// Detection center noise std, px, and miss probability.
    pub jitter_px: f64,
    pub miss_probability: f64,
    /// Half side of a target's depth patch and detection box, px.
    pub half_box_px: f64,
    /// Background depth, mm.
    pub background_mm: u16,
    /// A leaf in front of target `i` covers this share of its patch from the left, the
    /// center included once it is over one half (cycled over the targets; 0: no leaf).
    pub leaf_cover: [f64; 4],
    /// How far in front of the junction the leaf is, mm.
    pub leaf_in_front_mm: f64,
    pub seed: u64,
}

impl Scene3dParams {
    /// Peppers at the harvester's working distance (the paper's 0.35-0.8 m), 640x480.
    pub fn peppers(seed: u64) -> Self {
        Self {
            targets: 6,
            width_px: 640,
            height_px: 480,
            depth_mm: [350.0, 800.0],
            sway: Sway {
                amplitude: 6.0,
                period_frames: [45.0, 120.0],
            },
            depth_noise_at_1m_mm: 6.0,
            hole_probability: 0.1,
            outlier_probability: 0.08,
            jitter_px: 1.0,
            miss_probability: 0.05,
            half_box_px: 14.0,
            background_mm: 1500,
            leaf_cover: [0.0; 4],
            leaf_in_front_mm: 40.0,
            seed,
        }
    }

    /// The same peppers behind leaves: two targets per occlusion level of the paper (none,
    /// light, moderate, heavy: 0, 15, 40 and 70 % of the patch covered), the leaf 40 mm in
    /// front, no whole-patch outliers.
    pub fn behind_leaves(seed: u64) -> Self {
        Self {
            targets: 8,
            outlier_probability: 0.0,
            leaf_cover: [0.0, 0.15, 0.4, 0.7],
            ..Self::peppers(seed)
        }
    }

    /// The occlusion level of target `i` (0 none .. 3 heavy).
    pub fn level_of(&self, i: usize) -> usize {
        i % 4
    }
}

/// A D435i color stream at 640x480 (no distortion: the synthetic image is ideal).
pub fn intrinsics_640x480() -> Intrinsics {
    Intrinsics::pinhole([612.0, 611.0], [321.0, 238.5])
}

#[derive(Debug, Clone)]
struct Junction {
    rest_mm: [f64; 3],
    sway: SwayPhase,
}

/// One frame's truth and observations.
#[derive(Debug, Clone, Default)]
pub struct Frame3d {
    /// Each target's junction, camera frame, mm.
    pub truth_mm: Vec<[f64; 3]>,
    pub detections: Vec<Detection>,
    /// The target of each detection.
    pub detection_target: Vec<usize>,
    /// Z16 little-endian, 1 mm per unit.
    pub depth_z16: Vec<u8>,
}

/// A scene, rendered frame by frame.
#[derive(Debug)]
pub struct Scene3d {
    pub params: Scene3dParams,
    pub intrinsics: Intrinsics,
    junctions: Vec<Junction>,
    rng: ChaCha8Rng,
    frame: u64,
}

impl Scene3d {
    pub fn new(params: Scene3dParams) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(params.seed);
        let k = intrinsics_640x480();
        let margin = 3.0 * params.half_box_px;
        // Junctions on a jittered grid so that their boxes do not overlap (the 3D table
        // measures depth filtering, not association).
        let cols = (params.targets as f64).sqrt().ceil().max(1.0) as usize;
        let rows = params.targets.div_ceil(cols);
        let cell = [
            (params.width_px as f64 - 2.0 * margin) / cols as f64,
            (params.height_px as f64 - 2.0 * margin) / rows as f64,
        ];
        let junctions = (0..params.targets)
            .map(|i| {
                let (c, r) = (i % cols, i / cols);
                let u = margin + cell[0] * (c as f64 + rng.random_range(0.3..0.7));
                let v = margin + cell[1] * (r as f64 + rng.random_range(0.3..0.7));
                let z = rng.random_range(params.depth_mm[0]..params.depth_mm[1]);
                Junction {
                    rest_mm: [(u - k.cx_px) * z / k.fx_px, (v - k.cy_px) * z / k.fy_px, z],
                    sway: SwayPhase {
                        period: rng.random_range(params.sway.period_frames[0]..params.sway.period_frames[1]),
                        phase: rng.random_range(0.0..std::f64::consts::TAU),
                    },
                }
            })
            .collect();
        Self {
            params,
            intrinsics: k,
            junctions,
            rng,
            frame: 0,
        }
    }

    /// Renders the next frame into `out` (buffers reused).
    pub fn next_frame(&mut self, out: &mut Frame3d) {
        let p = &self.params;
        let (w, h) = (p.width_px as usize, p.height_px as usize);
        let t = self.frame as f64;
        self.frame += 1;
        out.truth_mm.clear();
        out.detections.clear();
        out.detection_target.clear();
        out.depth_z16.clear();
        out.depth_z16.resize(w * h * 2, 0);
        for px in out.depth_z16.chunks_exact_mut(2) {
            px.copy_from_slice(&p.background_mm.to_le_bytes());
        }
        for (i, j) in self.junctions.iter().enumerate() {
            let (s, c) = j.sway.at(t);
            let a = p.sway.amplitude;
            let truth = [
                j.rest_mm[0] + a * s,
                j.rest_mm[1] + 0.5 * a * c,
                j.rest_mm[2] + 0.2 * a * s,
            ];
            out.truth_mm.push(truth);
            let Some(uv) = project_point_px(&self.intrinsics, truth) else {
                continue;
            };
            // The patch: the stem surface at the junction's depth.
            let sigma = p.depth_noise_at_1m_mm * (truth[2] / 1000.0).powi(2);
            let offset = if self.rng.random_bool(p.outlier_probability) {
                -self.rng.random_range(40.0..250.0)
            } else {
                0.0
            };
            let hb = p.half_box_px;
            let leaf_right = uv[0] - hb + 2.0 * hb * p.leaf_cover[i % 4];
            let (x0, x1) = ((uv[0] - hb).max(0.0) as usize, ((uv[0] + hb) as usize).min(w - 1));
            let (y0, y1) = ((uv[1] - hb).max(0.0) as usize, ((uv[1] + hb) as usize).min(h - 1));
            for y in y0..=y1 {
                for x in x0..=x1 {
                    let leaf = if p.leaf_cover[i % 4] > 0.0 && (x as f64) < leaf_right {
                        p.leaf_in_front_mm
                    } else {
                        0.0
                    };
                    let v = if self.rng.random_bool(p.hole_probability) {
                        0
                    } else {
                        (truth[2] + offset - leaf + normal(&mut self.rng, sigma))
                            .round()
                            .clamp(1.0, 65535.0) as u16
                    };
                    let k = (y * w + x) * 2;
                    out.depth_z16[k..k + 2].copy_from_slice(&v.to_le_bytes());
                }
            }
            if self.rng.random_bool(p.miss_probability) {
                continue;
            }
            let (cx, cy) = (
                uv[0] + normal(&mut self.rng, p.jitter_px),
                uv[1] + normal(&mut self.rng, p.jitter_px),
            );
            let half = hb * (1.0 + normal(&mut self.rng, 0.03));
            out.detections.push(Detection {
                bbox: PixelBox::around([cx, cy], [half, half]),
                confidence: 0.9,
                class_id: 0,
            });
            out.detection_target.push(i);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn detections_sit_on_the_projected_truth_and_the_patch_has_its_depth() {
        let mut p = Scene3dParams::peppers(3);
        p.jitter_px = 0.0;
        p.miss_probability = 0.0;
        p.outlier_probability = 0.0;
        p.hole_probability = 0.0;
        let mut s = Scene3d::new(p);
        let mut f = Frame3d::default();
        s.next_frame(&mut f);
        assert_eq!(f.detections.len(), 6);
        for (d, &t) in f.detections.iter().zip(&f.detection_target) {
            let c = d.bbox.center_px();
            let uv = project_point_px(&s.intrinsics, f.truth_mm[t]).expect("in front");
            assert!((c[0] as f64 - uv[0]).abs() < 1e-3 && (c[1] as f64 - uv[1]).abs() < 1e-3);
            let (x, y) = (uv[0].round() as usize, uv[1].round() as usize);
            let k = (y * 640 + x) * 2;
            let z = u16::from_le_bytes([f.depth_z16[k], f.depth_z16[k + 1]]) as f64;
            assert!((z - f.truth_mm[t][2]).abs() < 10.0, "{z} {:?}", f.truth_mm[t]);
        }
    }
}
