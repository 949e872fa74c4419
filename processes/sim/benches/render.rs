//! Render benchmark: 1280x720 color + aligned Z16 depth of the default field on one thread,
//! the reference renderer (the one before the fast path) and the fast path side by side in
//! one run. Run with `cargo bench -p pepper-sim --bench render` (add `taskset -c 0` to pin a
//! core; `FRAMES=N` sets the frames per case, default 120).
//!
//! Both paths render the same frames, interleaved frame by frame (so a change in the
//! machine's load hits both alike), for a still camera (the arm at a pose, wind moving the
//! plants) and a moving camera (a slow approach, so the static layer is redrawn every frame).
//! Figures are this thread's CPU time: on a loaded machine wall time includes waiting for a
//! core, thread CPU time is what one core spends on the frame.

use pepper_sim::cli::SimCamera;
use pepper_sim::math::{self, Pose};
use pepper_sim::render::RenderPath;
use pepper_sim::World;
use std::time::Instant;

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

/// Median, nearest rank (`pepper_shared_types::stats`, the project's one percentile).
fn p50(v: &[f64]) -> f64 {
    pepper_shared_types::stats::percentile(v, 50.0).unwrap_or(0.0)
}

fn cpu_ms() -> f64 {
    match nix::time::clock_gettime(nix::time::ClockId::CLOCK_THREAD_CPUTIME_ID) {
        Ok(t) => t.tv_sec() as f64 * 1e3 + t.tv_nsec() as f64 * 1e-6,
        Err(_) => 0.0,
    }
}

/// Thread CPU ms of one frame's render and depth noise, and the wall ms of both.
#[derive(Default)]
struct Times {
    render: Vec<f64>,
    noise: Vec<f64>,
    total: Vec<f64>,
    wall: Vec<f64>,
}

#[inline(never)]
fn frame(cam: &mut SimCamera, world: &World, color: &mut [u8], depth: &mut [u8], out: &mut Times) {
    let wall = Instant::now();
    let c0 = cpu_ms();
    let pose = world.state.base_T_camera();
    cam.renderer.render(world, &pose, world.state.time_s, color);
    let c1 = cpu_ms();
    let (w, h) = (cam.renderer.width(), cam.renderer.height());
    cam.noise.apply(
        &cam.renderer.inv_z,
        &cam.renderer.ids,
        &cam.renderer.spec,
        w,
        h,
        depth,
    );
    let c2 = cpu_ms();
    out.render.push(c1 - c0);
    out.noise.push(c2 - c1);
    out.total.push(c2 - c0);
    out.wall.push(wall.elapsed().as_secs_f64() * 1e3);
}

/// Separate symbols for the two cases, so that callgrind counts them apart.
#[inline(never)]
fn still_frame(cam: &mut SimCamera, world: &World, color: &mut [u8], depth: &mut [u8], out: &mut Times) {
    frame(cam, world, color, depth, out);
    std::hint::black_box("still");
}

#[inline(never)]
fn moving_frame(cam: &mut SimCamera, world: &World, color: &mut [u8], depth: &mut [u8], out: &mut Times) {
    frame(cam, world, color, depth, out);
    std::hint::black_box("moving");
}

fn row(name: &str, reference: &[f64], fast: &[f64]) {
    let (r, f) = (mean(reference), mean(fast));
    println!(
        "{name:<34} {r:8.2} {:8.2} {f:8.2} {:8.2} {:7.2}x",
        p50(reference),
        p50(fast),
        r / f
    );
}

fn fps_row(name: &str, reference: &[f64], fast: &[f64]) {
    let (r, f) = (1000.0 / mean(reference), 1000.0 / mean(fast));
    println!("{name:<34} {r:8.1} {:>8} {f:8.1} {:>8} {:7.2}x", "", "", f / r);
}

fn main() {
    let frames: usize = std::env::var("FRAMES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(120);
    let cfg = pepper_config::Config::default();
    let t0 = Instant::now();
    let mut world = World::from_config(&cfg).expect("world");
    println!(
        "world: {} plants, {} fruit, {} parts, {} triangles, generated in {:.0} ms",
        world.plants.len(),
        world.fruits.len(),
        world.scene.parts.iter().filter(|p| !p.removed).count(),
        world.scene.tris.len(),
        t0.elapsed().as_secs_f64() * 1e3
    );
    if let Ok(load) = std::fs::read_to_string("/proc/loadavg") {
        println!("load average at start: {}", load.trim());
    }
    let spec = pepper_sim::WorldSpec::from_config(&cfg).expect("spec");
    let mut cams = [RenderPath::Reference, RenderPath::Fast].map(|path| {
        let mut cam = SimCamera::new(spec.camera, &cfg.sim);
        cam.renderer.path = path;
        cam.noise.path = path;
        cam
    });
    let n = spec.camera.width as usize * spec.camera.height as usize;
    let mut color = vec![0u8; n * 3];
    let mut depth = vec![0u8; n * 2];
    // Warm up (and build the static layers: twice, since the fast path caches a pose's
    // layer from its second frame on).
    for cam in cams.iter_mut() {
        for _ in 0..2 {
            cam.render_into(&world, &mut color, &mut depth);
        }
    }

    // ONLY=reference or ONLY=fast renders one path (to profile or count instructions, e.g.
    // under `valgrind --tool=callgrind --toggle-collect=render::frame`).
    let only = std::env::var("ONLY").unwrap_or_default();
    let (skip, take) = match only.as_str() {
        "reference" => (0, 1),
        "fast" => (1, 1),
        _ => (0, 2),
    };
    let mut still = [Times::default(), Times::default()];
    for k in 0..frames {
        world.state.time_s = k as f64 / 30.0;
        for (cam, t) in cams.iter_mut().zip(still.iter_mut()).skip(skip).take(take) {
            still_frame(cam, &world, &mut color, &mut depth, t);
        }
    }
    let tris = cams[1].renderer.stats.triangles_drawn;

    let mut moving = [Times::default(), Times::default()];
    let base = world.state.base_T_tool;
    for k in 0..frames {
        world.state.time_s = k as f64 / 30.0;
        // A slow approach: 1 mm and 0.05 degree per frame.
        let step = Pose::new(math::rot_z((0.05 * k as f64).to_radians()), [0.0, k as f64, 0.0]);
        world.state.base_T_tool = step.compose(&base);
        for (cam, t) in cams.iter_mut().zip(moving.iter_mut()).skip(skip).take(take) {
            moving_frame(cam, &world, &mut color, &mut depth, t);
        }
    }
    world.state.base_T_tool = base;

    println!("swaying triangles drawn per frame: {tris}; {frames} frames per case");
    println!(
        "{:<34} {:>17} {:>17} {:>8}",
        "thread CPU per frame (ms)", "reference", "fast", "ratio"
    );
    println!("{:<34} {:>8} {:>8} {:>8} {:>8}", "", "mean", "p50", "mean", "p50");
    for (name, [r, f]) in [("still camera", &still), ("moving camera", &moving)] {
        row(&format!("{name}: render"), &r.render, &f.render);
        row(&format!("{name}: depth noise"), &r.noise, &f.noise);
        row(&format!("{name}: render + depth noise"), &r.total, &f.total);
        fps_row(&format!("{name}: FPS on one core"), &r.total, &f.total);
        row(&format!("{name}: wall (loaded)"), &r.wall, &f.wall);
    }

    let mut gt = Vec::new();
    for k in 0..frames.min(60) {
        world.state.time_s = k as f64 / 30.0;
        cams[1].render_into(&world, &mut color, &mut depth);
        let a = Instant::now();
        let t = cams[1].truth(&world, k as u64);
        std::hint::black_box(&t);
        gt.push(a.elapsed().as_secs_f64() * 1e3);
    }
    println!(
        "ground truth per frame: mean {:.2} ms, p50 {:.2} ms",
        mean(&gt),
        p50(&gt)
    );
}
