//! Render benchmark: 1280x720 color + aligned Z16 depth of the default field on one thread.
//! Run with `cargo bench -p pepper-sim --bench render` (add `taskset -c 0` to pin a core).
//! Prints frames per second for a still camera (the arm at a pose, wind moving the plants),
//! a moving camera (the static layer rebuilt every frame) and the parts on their own.

use pepper_sim::cli::SimCamera;
use pepper_sim::math::{self, Pose};
use pepper_sim::truth;
use pepper_sim::World;
use std::time::Instant;

/// Mean, p50 and p95 (nearest rank, `pepper_shared_types::stats`), ms.
fn stats(ms: Vec<f64>) -> (f64, f64, f64) {
    use pepper_shared_types::stats::percentile;
    let mean = ms.iter().sum::<f64>() / ms.len() as f64;
    let at = |p| percentile(&ms, p).unwrap_or(f64::NAN);
    (mean, at(50.0), at(95.0))
}

/// CPU time of this thread, ms: on a loaded machine wall time includes waiting for a core,
/// thread CPU time is what one core spends on the frame.
fn cpu_ms() -> f64 {
    match nix::time::clock_gettime(nix::time::ClockId::CLOCK_THREAD_CPUTIME_ID) {
        Ok(t) => t.tv_sec() as f64 * 1e3 + t.tv_nsec() as f64 * 1e-6,
        Err(_) => 0.0,
    }
}

fn report(name: &str, ms: Vec<f64>) {
    let (mean, p50, p95) = stats(ms);
    println!(
        "{name:<44} mean {mean:6.2} ms  p50 {p50:6.2} ms  p95 {p95:6.2} ms  = {:6.1} FPS (mean)",
        1000.0 / mean
    );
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
    let spec = pepper_sim::WorldSpec::from_config(&cfg).expect("spec");
    let mut cam = SimCamera::new(spec.camera, &cfg.sim);
    let n = 1280 * 720;
    let mut color = vec![0u8; n * 3];
    let mut depth = vec![0u8; n * 2];
    // Warm up (and build the static layer).
    cam.render_into(&world, &mut color, &mut depth);

    let mut full = Vec::new();
    let mut full_cpu = Vec::new();
    let mut render_only = Vec::new();
    let mut noise_only = Vec::new();
    let mut tris = 0;
    for k in 0..frames {
        world.state.time_s = k as f64 / 30.0;
        let a = Instant::now();
        let cpu0 = cpu_ms();
        let pose = world.state.base_T_camera();
        cam.renderer.render(&world, &pose, world.state.time_s, &mut color);
        let b = Instant::now();
        cam.noise.apply(
            &cam.renderer.inv_z,
            &cam.renderer.ids,
            &cam.renderer.spec,
            1280,
            720,
            &mut depth,
        );
        let c = Instant::now();
        tris = cam.renderer.stats.triangles_drawn;
        render_only.push((b - a).as_secs_f64() * 1e3);
        noise_only.push((c - b).as_secs_f64() * 1e3);
        full.push((c - a).as_secs_f64() * 1e3);
        full_cpu.push(cpu_ms() - cpu0);
    }
    println!("swaying triangles drawn per frame: {tris}");
    report("still camera: render + depth noise (wall)", full);
    report("still camera: render + depth noise (thread CPU)", full_cpu);
    report("still camera: render (color, depth, ids)", render_only);
    report("depth noise model", noise_only);

    let mut moving = Vec::new();
    let mut moving_cpu = Vec::new();
    let base = world.state.base_T_tool;
    for k in 0..frames {
        world.state.time_s = k as f64 / 30.0;
        // A slow approach: 1 mm and 0.05 degree per frame.
        let step = Pose::new(math::rot_z((0.05 * k as f64).to_radians()), [0.0, k as f64, 0.0]);
        world.state.base_T_tool = step.compose(&base);
        let a = Instant::now();
        let cpu0 = cpu_ms();
        cam.render_into(&world, &mut color, &mut depth);
        moving.push(a.elapsed().as_secs_f64() * 1e3);
        moving_cpu.push(cpu_ms() - cpu0);
    }
    report("moving camera: render + depth noise (wall)", moving);
    report("moving camera: render + depth noise (thread CPU)", moving_cpu);

    world.state.base_T_tool = base;
    let mut gt = Vec::new();
    for k in 0..frames.min(60) {
        world.state.time_s = k as f64 / 30.0;
        cam.render_into(&world, &mut color, &mut depth);
        let a = Instant::now();
        let t = cam.truth(&world, k as u64);
        std::hint::black_box(&t);
        gt.push(a.elapsed().as_secs_f64() * 1e3);
    }
    report("ground truth per frame", gt);
    let _ = truth::box_window;
}
