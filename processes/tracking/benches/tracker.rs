//! Per-frame cost of association + Kalman filtering (no 3D stage) for 10, 50 and 200 targets,
//! with the default and the paper preset side by side. Target: under 20 us for 10 targets.
//!
//! With `PEPPER_BENCH_MOT=FILE` (MOTChallenge detections) also the whole offline tracker on
//! that file, for the side-by-side with the Python reference (`tools/eval/reference_tracker.py
//! FILE OUT --mode paper --repeat N` on the same file; docs/tracking.md).

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use pepper_config::{TrackingConfig, TrackingPreset};
use pepper_shared_types::Detection;
use pepper_tracking::mot::{by_frame, to_detection};
use pepper_tracking::synth::{generate, SynthParams};
use pepper_tracking::tracker::Tracker;
use std::hint::black_box;

fn frames_of(targets: usize) -> Vec<Vec<Detection>> {
    let mut p = SynthParams::pedestrians(7);
    p.targets = targets;
    p.frames = 200;
    // Room for 200 targets without a crowd where every box overlaps.
    p.image_px = [4000.0, 3000.0];
    p.height_px = [40.0, 120.0];
    let seq = generate(&p);
    by_frame(&seq.det)
        .iter()
        .map(|rows| rows.iter().map(to_detection).collect())
        .collect()
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("tracker_step");
    for targets in [10usize, 50, 200] {
        let frames = frames_of(targets);
        for preset in TrackingPreset::ALL {
            let cfg = TrackingConfig::preset(preset);
            g.bench_with_input(BenchmarkId::new(preset.name(), targets), &frames, |b, frames| {
                // Warm the tracker up to a steady state, then time steps through the sequence.
                let mut tracker = Tracker::new(&cfg, 1).expect("valid preset");
                for f in &frames[..20] {
                    let _ = tracker.step(f, 1.0, None);
                }
                let mut i = 20;
                b.iter(|| {
                    let st = tracker.step(black_box(&frames[i]), 1.0, None);
                    i = if i + 1 == frames.len() { 20 } else { i + 1 };
                    black_box(st)
                });
            });
        }
    }
    g.finish();
    let Ok(path) = std::env::var("PEPPER_BENCH_MOT") else {
        return;
    };
    let rows = match pepper_tracking::mot::read_mot(std::path::Path::new(&path)) {
        Ok(rows) => rows,
        Err(e) => panic!("PEPPER_BENCH_MOT: {e}"),
    };
    let mut g = c.benchmark_group("offline_file");
    for preset in TrackingPreset::ALL {
        let cfg = TrackingConfig::preset(preset);
        g.bench_function(preset.name(), |b| {
            b.iter(|| pepper_tracking::offline::track_mot_rows(black_box(&rows), &cfg, None).map(|r| r.1))
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
