//! Ground truth per frame and fruit, measured from the render: the junction box in pixels,
//! the junction's 3D point in camera and base frames, and how much of the box is covered.
//!
//! "Covered" follows the paper's visual assessment of the box (section 2.2): a box pixel is
//! covered when the nearest surface there is something other than the fruit itself (its body,
//! calyx, peduncle or its own twig) and lies nearer to the camera than the junction. Pixels
//! where the background or anything behind the junction shows are not covered.

use crate::camera::CameraModel;
use crate::math::{self, Pose, Vec3};
use crate::render::{depth_mm, Renderer, Window};
use crate::scene::{Owner, PartKind};
use crate::world::{OcclusionLevel, World};
use serde::Serialize;

/// A box in pixel coordinates (pixel centres at integers): `[x_min, y_min, x_max, y_max]`.
pub type BoxPx = [f64; 4];

/// Ground truth of one fruit in one frame.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FruitTruth {
    pub fruit_id: u32,
    pub plant: u32,
    /// Junction box, clipped to the image.
    pub box_px: BoxPx,
    /// The junction (on the fruit axis at the calyx base), camera frame and base frame, mm.
    pub junction_camera_mm: Vec3,
    pub junction_base_mm: Vec3,
    /// Share of the box (inside the image) covered by leaves, stems or other fruit.
    pub occlusion_fraction: f64,
    pub occlusion_level: OcclusionLevel,
    /// 1 - occlusion_fraction, scaled by the share of the box inside the image
    /// (MOTChallenge visibility).
    pub visibility: f64,
    /// Share of the unclipped box that lies inside the image.
    pub in_image_fraction: f64,
    pub harvested: bool,
}

/// Ground truth of one frame.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FrameTruth {
    pub frame: u64,
    pub time_s: f64,
    /// The true camera pose, row-major 4x4.
    pub base_T_camera: [f64; 16],
    /// Fruits whose junction box overlaps the image and is in front of the camera.
    pub fruits: Vec<FruitTruth>,
}

/// The junction box of a fruit at time `t`, unclipped; `None` when behind the camera.
pub fn junction_box(
    world: &World,
    fruit_index: usize,
    camera: &CameraModel,
    camera_T_base: &Pose,
    t: f64,
) -> Option<BoxPx> {
    let pose = world.fruit_pose(fruit_index, t);
    let mut b = [f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY];
    for p in world.fruits[fruit_index].junction_outline_rest() {
        let pc = camera_T_base.apply(pose.apply(p));
        if pc[2] < 50.0 {
            return None;
        }
        let [u, v] = camera.project(pc)?;
        b = [b[0].min(u), b[1].min(v), b[2].max(u), b[3].max(v)];
    }
    Some(b)
}

/// The box clipped to the image as a pixel window, and the share of the box inside.
pub fn box_window(b: &BoxPx, width: usize, height: usize) -> (Window, f64) {
    let x0 = b[0].ceil().max(0.0);
    let y0 = b[1].ceil().max(0.0);
    let x1 = (b[2].floor() + 1.0).min(width as f64);
    let y1 = (b[3].floor() + 1.0).min(height as f64);
    let full = ((b[2].floor() + 1.0 - b[0].ceil()) * (b[3].floor() + 1.0 - b[1].ceil())).max(1.0);
    if x0 >= x1 || y0 >= y1 {
        return (
            Window {
                x0: 0,
                y0: 0,
                x1: 0,
                y1: 0,
            },
            0.0,
        );
    }
    let inside = (x1 - x0) * (y1 - y0);
    (
        Window {
            x0: x0 as usize,
            y0: y0 as usize,
            x1: x1 as usize,
            y1: y1 as usize,
        },
        (inside / full).min(1.0),
    )
}

/// Pixel ids that count as the fruit itself.
pub fn self_ids(world: &World, fruit_index: usize) -> Vec<u16> {
    let f = &world.fruits[fruit_index];
    let mut ids: Vec<u16> = f.parts.iter().map(|p| world.scene.parts[*p].pixel_id).collect();
    if let Some(t) = f.twig_part {
        ids.push(world.scene.parts[t].pixel_id);
    }
    ids
}

/// Result of counting a window.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Coverage {
    pub pixels: usize,
    pub covered: usize,
    /// Pixel ids of the covering parts with their pixel counts.
    pub by_part: Vec<(u16, usize)>,
}

impl Coverage {
    pub fn fraction(&self) -> f64 {
        if self.pixels == 0 {
            0.0
        } else {
            self.covered as f64 / self.pixels as f64
        }
    }
}

/// Counts covered pixels of `window` in the renderer's id and depth buffers.
pub fn count_coverage(r: &Renderer, window: &Window, own: &[u16], junction_depth_mm: f64) -> Coverage {
    let mut c = Coverage::default();
    let w = r.width();
    let limit = junction_depth_mm as f32;
    for y in window.y0..window.y1 {
        for x in window.x0..window.x1 {
            let i = y * w + x;
            c.pixels += 1;
            let id = r.ids[i];
            if id == 0 || own.contains(&id) {
                continue;
            }
            if depth_mm(r.inv_z[i]) < limit {
                c.covered += 1;
                match c.by_part.iter_mut().find(|(p, _)| *p == id) {
                    Some(e) => e.1 += 1,
                    None => c.by_part.push((id, 1)),
                }
            }
        }
    }
    c
}

/// Measures one fruit in the renderer's current buffers (which must hold a render of the same
/// view and time). `None` when the junction is behind the camera or its box is off the image.
pub fn measure_fruit(
    world: &World,
    r: &Renderer,
    fruit_index: usize,
    base_T_camera: &Pose,
    t: f64,
) -> Option<(FruitTruth, Coverage)> {
    let camera_T_base = base_T_camera.inverse();
    let b = junction_box(world, fruit_index, &r.camera, &camera_T_base, t)?;
    let (win, inside) = box_window(&b, r.width(), r.height());
    if win.is_empty() {
        return None;
    }
    let f = &world.fruits[fruit_index];
    let j_base = world.fruit_pose(fruit_index, t).apply(f.junction_mm);
    let j_cam = camera_T_base.apply(j_base);
    let cov = count_coverage(r, &win, &self_ids(world, fruit_index), j_cam[2]);
    let frac = cov.fraction();
    let clipped = [
        b[0].max(0.0),
        b[1].max(0.0),
        b[2].min(r.width() as f64 - 1.0),
        b[3].min(r.height() as f64 - 1.0),
    ];
    Some((
        FruitTruth {
            fruit_id: f.id,
            plant: f.plant,
            box_px: clipped,
            junction_camera_mm: j_cam,
            junction_base_mm: j_base,
            occlusion_fraction: frac,
            occlusion_level: OcclusionLevel::from_fraction(frac),
            visibility: ((1.0 - frac) * inside).clamp(0.0, 1.0),
            in_image_fraction: inside,
            harvested: f.harvested,
        },
        cov,
    ))
}

/// Ground truth of every fruit that is not harvested, from the renderer's current buffers.
pub fn frame_truth(world: &World, r: &Renderer, base_T_camera: &Pose, t: f64, frame: u64) -> FrameTruth {
    let fruits = (0..world.fruits.len())
        .filter(|i| !world.fruits[*i].harvested)
        .filter_map(|i| measure_fruit(world, r, i, base_T_camera, t).map(|(ft, _)| ft))
        .collect();
    FrameTruth {
        frame,
        time_s: t,
        base_T_camera: base_T_camera.to_matrix(),
        fruits,
    }
}

/// Measures a fruit with a fresh id render of just its box (used while designing a world).
pub fn measure_fruit_fresh(
    world: &World,
    r: &mut Renderer,
    fruit_index: usize,
    base_T_camera: &Pose,
    t: f64,
    dilate_px: f64,
) -> Option<(f64, Coverage)> {
    let camera_T_base = base_T_camera.inverse();
    let mut b = junction_box(world, fruit_index, &r.camera, &camera_T_base, t)?;
    b = [
        b[0] - dilate_px,
        b[1] - dilate_px,
        b[2] + dilate_px,
        b[3] + dilate_px,
    ];
    let (win, _) = box_window(&b, r.width(), r.height());
    if win.is_empty() {
        return None;
    }
    r.render_ids(world, base_T_camera, t, win);
    let f = &world.fruits[fruit_index];
    let j_cam = camera_T_base.apply(world.fruit_pose(fruit_index, t).apply(f.junction_mm));
    let cov = count_coverage(r, &win, &self_ids(world, fruit_index), j_cam[2]);
    Some((cov.fraction(), cov))
}

/// What kind of thing a covering pixel id is, and whether it belongs to a fruit.
pub fn describe_part(world: &World, pixel_id: u16) -> Option<(PartKind, Option<u32>)> {
    let p = world.scene.part_by_pixel_id(pixel_id)?;
    let fruit = match p.owner {
        Owner::Fruit(i) => Some(i),
        Owner::Plant(_) => None,
    };
    Some((p.kind, fruit))
}

/// Camera-frame distance helper for tests: the depth of the junction now.
pub fn junction_depth_now(world: &World, fruit_index: usize, base_T_camera: &Pose) -> f64 {
    let j = world.junction_now(fruit_index);
    math::dot(
        math::sub(j, base_T_camera.t),
        base_T_camera.rotate([0.0, 0.0, 1.0]),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The paper's four levels, requested per fruit by the generator, measured back from a full
    /// render at the design view (not the generator's own windowed measurement).
    #[test]
    fn occlusion_levels_measured_from_renders_match_the_requested_level() {
        let mut per_level_requested = [0usize; 4];
        let mut per_level_matched = [0usize; 4];
        for seed in 1..=3 {
            let mut cfg = pepper_config::Config::default();
            cfg.camera.width = 640;
            cfg.camera.height = 360;
            cfg.sim.seed = seed;
            let world = World::from_config(&cfg).expect("world");
            let mut r = Renderer::new(world.spec.camera);
            let pose = world.spec.design_base_T_camera();
            let mut color = vec![0u8; r.width() * r.height() * 3];
            r.render(&world, &pose, 0.0, &mut color);
            let t = frame_truth(&world, &r, &pose, 0.0, 0);
            assert!(!t.fruits.is_empty());
            for ft in &t.fruits {
                let f = &world.fruits[ft.fruit_id as usize - 1];
                let want = f.requested_level.index();
                per_level_requested[want] += 1;
                if ft.occlusion_level == f.requested_level {
                    per_level_matched[want] += 1;
                }
            }
        }
        for l in 0..4 {
            assert!(
                per_level_requested[l] >= 2,
                "level {l} requested {per_level_requested:?}"
            );
            let rate = per_level_matched[l] as f64 / per_level_requested[l] as f64;
            assert!(
                rate >= 0.85,
                "level {l}: {per_level_matched:?} of {per_level_requested:?} measured as requested"
            );
        }
    }
}
