//! The fast path against the reference renderer (the oracle) on a moving-camera sequence.

use super::*;
use crate::noise::DepthNoise;
use crate::truth::frame_truth;

fn world(seed: u64) -> World {
    let mut cfg = pepper_config::Config::default();
    cfg.camera.width = 640;
    cfg.camera.height = 360;
    cfg.sim.seed = seed;
    World::from_config(&cfg).expect("world")
}

/// Frames of a slow approach with wind, a pause at one pose (so the fast path's cache is
/// built and reused) and a turn: the poses a capture sees while the arm works.
fn poses(world: &World) -> Vec<(Pose, f64)> {
    let base = world.state.base_T_camera();
    let mut out = Vec::new();
    for k in 0..10 {
        let kf = k as f64;
        let step = if (4..7).contains(&k) {
            Pose::new(math::rot_z(0.2f64.to_radians()), [0.0, 4.0, -2.0])
        } else {
            Pose::new(
                math::rot_z((0.05 * kf).to_radians()),
                [3.0 * kf, 1.0 * kf, -2.0 * kf],
            )
        };
        out.push((step.compose(&base), kf / 30.0));
    }
    out
}

#[derive(Debug, Default)]
struct Diff {
    pixels: usize,
    ids_differ: usize,
    depth_differ: usize,
    depth_worst_mm: f32,
    color_differ: usize,
    color_worst: u8,
    spec_differ: usize,
}

fn compare(a: &Renderer, ca: &[u8], b: &Renderer, cb: &[u8], d: &mut Diff) {
    d.pixels += a.ids.len();
    for i in 0..a.ids.len() {
        d.ids_differ += (a.ids[i] != b.ids[i]) as usize;
        d.spec_differ += (a.spec[i] != b.spec[i]) as usize;
        let (za, zb) = (depth_mm(a.inv_z[i]), depth_mm(b.inv_z[i]));
        if (za > 0.0) != (zb > 0.0) {
            d.depth_differ += 1;
        } else if za > 0.0 {
            let e = (za - zb).abs();
            d.depth_worst_mm = d.depth_worst_mm.max(e);
            d.depth_differ += (e > 0.0) as usize;
        }
        let px = (0..3)
            .map(|k| ca[3 * i + k].abs_diff(cb[3 * i + k]))
            .max()
            .unwrap_or(0);
        d.color_differ += (px > 0) as usize;
        d.color_worst = d.color_worst.max(px);
    }
}

#[test]
fn fast_path_draws_what_the_reference_draws_while_the_camera_moves() {
    for seed in [1, 7] {
        let world = world(seed);
        let mut reference = Renderer::new(world.spec.camera);
        reference.path = RenderPath::Reference;
        let mut fast = Renderer::new(world.spec.camera);
        assert_eq!(fast.path, RenderPath::Fast, "fast is the default");
        for r in [&mut reference, &mut fast] {
            r.set_color_noise(2.0, 99);
        }
        let n = reference.width() * reference.height();
        let (mut ca, mut cb) = (vec![0u8; 3 * n], vec![0u8; 3 * n]);
        let mut diff = Diff::default();
        let mut rebuilt = 0;
        for (pose, t) in poses(&world) {
            reference.render(&world, &pose, t, &mut ca);
            fast.render(&world, &pose, t, &mut cb);
            rebuilt += fast.stats.static_layer_rebuilt as u32;
            assert_eq!(reference.stats.triangles_drawn, fast.stats.triangles_drawn);
            compare(&reference, &ca, &fast, &cb, &mut diff);
            // Ground truth is measured from the buffers: it must not depend on the path.
            let ta = frame_truth(&world, &reference, &pose, t, 0);
            let tb = frame_truth(&world, &fast, &pose, t, 0);
            assert_eq!(ta, tb, "seed {seed}, t {t}");
        }
        // Three frames at one pose: drawn directly, then cached, then reused.
        assert_eq!(rebuilt, 9, "seed {seed}");
        // The fast path computes the same values in the same order: every buffer is
        // bit-identical (so ground truth, datasets and designed worlds do not depend on it).
        assert!(diff.pixels > 0);
        assert_eq!(
            (
                diff.ids_differ,
                diff.depth_differ,
                diff.spec_differ,
                diff.color_differ
            ),
            (0, 0, 0, 0),
            "seed {seed}: {diff:?}"
        );
    }
}

#[test]
fn fast_depth_noise_keeps_the_reference_statistics_on_a_render() {
    let world = world(3);
    let mut r = Renderer::new(world.spec.camera);
    let pose = world.state.base_T_camera();
    let n = r.width() * r.height();
    let mut color = vec![0u8; 3 * n];
    r.render(&world, &pose, 0.0, &mut color);
    let cfg = pepper_config::DepthNoiseConfig {
        outlier_rate: 0.01,
        ..Default::default()
    };
    let mut sums = [crate::noise::NoiseStats::default(); 2];
    for (k, path) in [RenderPath::Reference, RenderPath::Fast].into_iter().enumerate() {
        let mut noise = DepthNoise::new(cfg.clone(), 5);
        noise.path = path;
        let mut out = vec![0u8; 2 * n];
        for _ in 0..6 {
            let s = noise.apply(&r.inv_z, &r.ids, &r.spec, r.width(), r.height(), &mut out);
            let t = &mut sums[k];
            t.valid_in += s.valid_in;
            t.range_holes += s.range_holes;
            t.edge_pixels += s.edge_pixels;
            t.edge_holes += s.edge_holes;
            t.flying_pixels += s.flying_pixels;
            t.specular_pixels += s.specular_pixels;
            t.specular_holes += s.specular_holes;
            t.outlier_pixels += s.outlier_pixels;
        }
    }
    let [a, b] = sums;
    // Deterministic parts are equal: which pixels are valid, at an edge, specular.
    assert_eq!(
        (a.valid_in, a.range_holes, a.edge_pixels, a.specular_pixels),
        (b.valid_in, b.range_holes, b.edge_pixels, b.specular_pixels)
    );
    assert!(a.edge_pixels > 5_000 && a.specular_pixels > 200, "{a:?}");
    let rate = |x: u64, of: u64| x as f64 / of.max(1) as f64;
    let close = |x: f64, y: f64, tol: f64| (x - y).abs() <= tol;
    assert!(close(
        rate(a.edge_holes, a.edge_pixels),
        rate(b.edge_holes, b.edge_pixels),
        0.02
    ));
    assert!(close(
        rate(a.specular_holes, a.specular_pixels),
        rate(b.specular_holes, b.specular_pixels),
        0.06
    ));
    assert!(close(
        rate(a.flying_pixels, a.edge_pixels - a.edge_holes),
        rate(b.flying_pixels, b.edge_pixels - b.edge_holes),
        0.02
    ));
    let (oa, ob) = (
        rate(a.outlier_pixels, a.valid_in),
        rate(b.outlier_pixels, b.valid_in),
    );
    assert!(close(oa, ob, 0.3 * oa), "outliers {oa} vs {ob}");
}

#[test]
fn background_is_the_same_with_and_without_avx2() {
    let world = world(2);
    let r = Renderer::new(world.spec.camera);
    let pose = world.state.base_T_camera();
    let n = r.width() * r.height();
    let mut out = [
        (vec![0u8; 3 * n], vec![0.0f32; n]),
        (vec![0u8; 3 * n], vec![0.0f32; n]),
    ];
    let mut scratch = fast::BackgroundScratch::default();
    let [(ca, za), (cb, zb)] = &mut out;
    // The dispatcher takes the AVX2 build where the CPU has it; the portable build is the same
    // arithmetic compiled for the baseline.
    fast::background(&r.rays, r.width(), &world, &pose, ca, za, &mut scratch);
    fast::background_any(&r.rays, r.width(), &world, &pose, cb, zb, &mut scratch);
    assert!(ca == cb && za.iter().zip(zb.iter()).all(|(a, b)| a.to_bits() == b.to_bits()));
    assert!(za.iter().any(|z| *z > 0.0) && za.contains(&0.0), "ground and sky");
}
