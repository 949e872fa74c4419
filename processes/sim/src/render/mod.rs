//! Software rasterizer: color (RGB8), camera depth and a part-id buffer in one pass, with a
//! z-buffer. Triangles are projected through the lens model vertex by vertex (the meshes are
//! fine enough that edges stay within a fraction of a pixel of the true distorted curves); the
//! ground, the hedge and the sky are computed per pixel through the exact per-pixel rays.
//!
//! Speed: the background and every part that does not move in the wind (pots, stems,
//! branches, twigs) form a static layer that is cached per camera pose; a frame copies it and
//! draws only the swaying parts (leaves, fruit). Triangles are scanned row by row between
//! their edges (no per-pixel inside tests outside the span), attributes are plane equations
//! stepped per pixel, and nothing is allocated per frame.

use crate::camera::CameraModel;
use crate::math::{self, Pose};
use crate::scene::Motion;
use crate::wind::mix64;
use crate::world::World;

mod fast;
mod reference;
use reference::draw_part;

/// Triangles with a vertex nearer than this are dropped (the camera is inside them).
pub const NEAR_MM: f32 = 30.0;
/// A pixel whose highlight strength exceeds this is a specular spot (for the depth model).
pub const SPECULAR_SPOT: f32 = 0.3;

/// A pixel rectangle `[x0, x1) x [y0, y1)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Window {
    pub x0: usize,
    pub y0: usize,
    pub x1: usize,
    pub y1: usize,
}

impl Window {
    pub fn full(w: usize, h: usize) -> Self {
        Self {
            x0: 0,
            y0: 0,
            x1: w,
            y1: h,
        }
    }
    pub fn is_empty(&self) -> bool {
        self.x0 >= self.x1 || self.y0 >= self.y1
    }
}

#[derive(Debug, Clone, Copy, Default)]
struct ScreenVert {
    x: f32,
    y: f32,
    iz: f32,
    ok: bool,
    front: [f32; 4],
    back: [f32; 4],
}

/// Counters of the last render (for benchmarks).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RenderStats {
    pub parts_drawn: u32,
    pub triangles_drawn: u32,
    pub static_layer_rebuilt: bool,
}

/// The static layer's identity: the world's static version and the camera pose's bits.
type StaticKey = (u64, [u64; 12]);

struct StaticLayer {
    key: StaticKey,
    color: Vec<u8>,
    inv_z: Vec<f32>,
    ids: Vec<u16>,
    spec: Vec<u8>,
}

struct Target<'a> {
    width: usize,
    color: &'a mut [u8],
    inv_z: &'a mut [f32],
    ids: &'a mut [u16],
    spec: &'a mut [u8],
}

/// Per-frame camera data in f32.
#[derive(Clone, Copy)]
struct Cam32 {
    fx: f32,
    fy: f32,
    cx: f32,
    cy: f32,
    k: [f32; 5],
    /// Ideal normalised limits of the view (with margin), for culling.
    x_lim: [f32; 2],
    y_lim: [f32; 2],
    light_dir: [f32; 3],
    up: [f32; 3],
}

/// r^2 beyond which the radial polynomial is frozen: far outside the view the polynomial
/// folds back, and a triangle with one vertex there would be smeared over the image.
pub const DISTORTION_R2_LIMIT: f32 = 1.2;

impl Cam32 {
    #[inline(always)]
    fn pixel(&self, x: f32, y: f32) -> (f32, f32) {
        let [k1, k2, p1, p2, k3] = self.k;
        let r2 = x * x + y * y;
        let rc = r2.min(DISTORTION_R2_LIMIT);
        let radial = 1.0 + rc * (k1 + rc * (k2 + rc * k3));
        let xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
        let yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
        (self.fx * xd + self.cx, self.fy * yd + self.cy)
    }
}

pub struct Renderer {
    pub camera: CameraModel,
    width: usize,
    height: usize,
    rays: Vec<[f32; 2]>,
    /// 1 / camera z (1/mm) of the nearest surface per pixel; 0 where nothing (sky).
    pub inv_z: Vec<f32>,
    /// Pixel id of the nearest part (0 = background).
    pub ids: Vec<u16>,
    /// 1 where the pixel is a specular highlight.
    pub spec: Vec<u8>,
    cache: Option<StaticLayer>,
    /// Static-layer key of the previous frame (the fast path caches from a pose's second frame).
    last_key: Option<StaticKey>,
    scratch: Scratch,
    /// Which implementation draws (both give the same pictures; see render/tests.rs).
    pub path: RenderPath,
    noise_tile: Vec<i8>,
    /// Standard deviation of the color sensor noise (8-bit levels); 0 = off.
    pub color_noise_std: f32,
    noise_seed: u64,
    frame: u64,
    pub stats: RenderStats,
}

const TILE: usize = 256;

/// The renderer's implementations: `Fast` everywhere (capture, datasets, sequences);
/// `Reference` is the renderer before the fast path, kept as the tests' oracle and the
/// benchmark's baseline.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum RenderPath {
    Reference,
    #[default]
    Fast,
}

/// Working memory reused from frame to frame.
#[derive(Default)]
struct Scratch {
    verts: Vec<ScreenVert>,
    fast_verts: Vec<fast::FastVert>,
    background: fast::BackgroundScratch,
    grain: Vec<i8>,
}

impl Renderer {
    pub fn new(camera: CameraModel) -> Self {
        let (width, height) = (camera.width as usize, camera.height as usize);
        let n = width * height;
        Self {
            camera,
            width,
            height,
            rays: camera.ray_table(),
            inv_z: vec![0.0; n],
            ids: vec![0; n],
            spec: vec![0; n],
            cache: None,
            last_key: None,
            scratch: Scratch::default(),
            path: RenderPath::default(),
            noise_tile: Vec::new(),
            color_noise_std: 0.0,
            noise_seed: 0,
            frame: 0,
            stats: RenderStats::default(),
        }
    }

    /// Sensor noise for the color image, seeded so that runs repeat.
    pub fn set_color_noise(&mut self, std_levels: f32, seed: u64) {
        self.color_noise_std = std_levels;
        self.noise_seed = seed;
        self.noise_tile = (0..TILE * TILE)
            .map(|i| {
                // Sum of four uniforms: close enough to Gaussian for sensor grain.
                let h = mix64(seed ^ (i as u64).wrapping_mul(0x2545_F491_4F6C_DD1D));
                let s: f32 = (0..4)
                    .map(|k| ((h >> (16 * k)) & 0xFFFF) as f32 / 65535.0 - 0.5)
                    .sum();
                (s * std_levels * 1.732).round().clamp(-127.0, 127.0) as i8
            })
            .collect();
    }

    pub fn width(&self) -> usize {
        self.width
    }
    pub fn height(&self) -> usize {
        self.height
    }

    /// Forgets the static layer (after the scene was edited in place).
    pub fn invalidate(&mut self) {
        self.cache = None;
    }

    fn cam32(&self, camera_T_base: &Pose, world: &World) -> Cam32 {
        let c = &self.camera;
        let margin = 0.08;
        let x_lim = [
            ((-c.cx - 0.5) / c.fx - margin) as f32,
            ((c.width as f64 - c.cx + 0.5) / c.fx + margin) as f32,
        ];
        let y_lim = [
            ((-c.cy - 0.5) / c.fy - margin) as f32,
            ((c.height as f64 - c.cy + 0.5) / c.fy + margin) as f32,
        ];
        let l = camera_T_base.rotate(world.light.sun_dir);
        let up = camera_T_base.rotate([0.0, 0.0, 1.0]);
        Cam32 {
            fx: c.fx as f32,
            fy: c.fy as f32,
            cx: c.cx as f32,
            cy: c.cy as f32,
            k: c.coeffs.map(|k| k as f32),
            x_lim,
            y_lim,
            light_dir: [l[0] as f32, l[1] as f32, l[2] as f32],
            up: [up[0] as f32, up[1] as f32, up[2] as f32],
        }
    }

    /// Renders color, depth and ids of the world at time `t` seen from `base_T_camera`.
    /// `color_rgb8` is `width * height * 3` bytes.
    pub fn render(&mut self, world: &World, base_T_camera: &Pose, t: f64, color_rgb8: &mut [u8]) {
        let n = self.width * self.height;
        debug_assert_eq!(color_rgb8.len(), n * 3);
        let camera_T_base = base_T_camera.inverse();
        let cam = self.cam32(&camera_T_base, world);
        let mut key_pose = [0u64; 12];
        for (k, v) in base_T_camera.to_matrix()[..12].iter().enumerate() {
            key_pose[k] = v.to_bits();
        }
        let key = (world.static_version, key_pose);
        self.stats = RenderStats::default();
        let path = self.path;
        let cached = self.cache.as_ref().map(|c| c.key) == Some(key);
        // The fast path draws the static layer straight into the frame while the camera moves
        // (a cache that is never reused only costs its copy) and caches it from the second
        // frame at one pose on; the reference caches every pose.
        let direct = path == RenderPath::Fast && !cached && self.last_key != Some(key);
        self.last_key = Some(key);
        if direct {
            let mut tgt = Target {
                width: self.width,
                color: &mut color_rgb8[..],
                inv_z: &mut self.inv_z,
                ids: &mut self.ids,
                spec: &mut self.spec,
            };
            draw_static_layer(
                path,
                &self.rays,
                &mut self.scratch,
                world,
                base_T_camera,
                &camera_T_base,
                &cam,
                &mut tgt,
            );
            self.stats.static_layer_rebuilt = true;
        } else {
            if !cached {
                self.build_static_layer(world, base_T_camera, &camera_T_base, &cam, key);
                self.stats.static_layer_rebuilt = true;
            }
            if let Some(cache) = &self.cache {
                color_rgb8.copy_from_slice(&cache.color);
                self.inv_z.copy_from_slice(&cache.inv_z);
                self.ids.copy_from_slice(&cache.ids);
                self.spec.copy_from_slice(&cache.spec);
            }
        }
        let win = Window::full(self.width, self.height);
        for pi in 0..world.scene.parts.len() {
            if matches!(world.scene.parts[pi].motion, Motion::Static) || world.part_hidden(pi) {
                continue;
            }
            let mut tgt = Target {
                width: self.width,
                color: &mut color_rgb8[..],
                inv_z: &mut self.inv_z,
                ids: &mut self.ids,
                spec: &mut self.spec,
            };
            let drawn = match path {
                RenderPath::Reference => draw_part::<true>(
                    world,
                    pi,
                    t,
                    &camera_T_base,
                    &cam,
                    &win,
                    &mut self.scratch.verts,
                    &mut tgt,
                ),
                RenderPath::Fast => fast::draw_part(
                    world,
                    pi,
                    t,
                    &camera_T_base,
                    &cam,
                    &win,
                    &mut self.scratch.fast_verts,
                    &mut tgt,
                ),
            };
            if drawn > 0 {
                self.stats.parts_drawn += 1;
                self.stats.triangles_drawn += drawn;
            }
        }
        match path {
            RenderPath::Reference => reference::add_color_noise(self, color_rgb8),
            RenderPath::Fast => {
                let mut pattern = std::mem::take(&mut self.scratch.grain);
                fast::add_color_noise(self, color_rgb8, &mut pattern);
                self.scratch.grain = pattern;
            }
        }
        self.frame += 1;
    }

    /// Depth and ids only (no color, no cache) inside `window`; pixels outside are untouched.
    /// Used to measure occlusion while designing a world and for ground truth.
    pub fn render_ids(&mut self, world: &World, base_T_camera: &Pose, t: f64, window: Window) {
        let win = Window {
            x0: window.x0.min(self.width),
            y0: window.y0.min(self.height),
            x1: window.x1.min(self.width),
            y1: window.y1.min(self.height),
        };
        if win.is_empty() {
            return;
        }
        for y in win.y0..win.y1 {
            let row = y * self.width;
            self.inv_z[row + win.x0..row + win.x1].fill(0.0);
            self.ids[row + win.x0..row + win.x1].fill(0);
            self.spec[row + win.x0..row + win.x1].fill(0);
        }
        let camera_T_base = base_T_camera.inverse();
        let cam = self.cam32(&camera_T_base, world);
        let verts = &mut self.scratch.verts;
        for pi in 0..world.scene.parts.len() {
            if world.part_hidden(pi) {
                continue;
            }
            let mut tgt = Target {
                width: self.width,
                color: &mut [],
                inv_z: &mut self.inv_z,
                ids: &mut self.ids,
                spec: &mut self.spec,
            };
            draw_part::<false>(world, pi, t, &camera_T_base, &cam, &win, verts, &mut tgt);
        }
        // The cached static layer is unaffected: render() copies it over these buffers.
    }

    fn build_static_layer(
        &mut self,
        world: &World,
        base_T_camera: &Pose,
        camera_T_base: &Pose,
        cam: &Cam32,
        key: StaticKey,
    ) {
        let n = self.width * self.height;
        let mut layer = match self.cache.take() {
            Some(l) if l.color.len() == n * 3 => l,
            _ => StaticLayer {
                key,
                color: vec![0; n * 3],
                inv_z: vec![0.0; n],
                ids: vec![0; n],
                spec: vec![0; n],
            },
        };
        layer.key = key;
        let mut tgt = Target {
            width: self.width,
            color: &mut layer.color,
            inv_z: &mut layer.inv_z,
            ids: &mut layer.ids,
            spec: &mut layer.spec,
        };
        draw_static_layer(
            self.path,
            &self.rays,
            &mut self.scratch,
            world,
            base_T_camera,
            camera_T_base,
            cam,
            &mut tgt,
        );
        self.cache = Some(layer);
    }
}

/// Background, then every static part (pots, stems, branches), over the whole target.
#[allow(clippy::too_many_arguments)]
fn draw_static_layer(
    path: RenderPath,
    rays: &[[f32; 2]],
    scratch: &mut Scratch,
    world: &World,
    base_T_camera: &Pose,
    camera_T_base: &Pose,
    cam: &Cam32,
    tgt: &mut Target,
) {
    match path {
        RenderPath::Reference => reference::background(rays, world, base_T_camera, tgt.color, tgt.inv_z),
        RenderPath::Fast => fast::background(
            rays,
            tgt.width,
            world,
            base_T_camera,
            tgt.color,
            tgt.inv_z,
            &mut scratch.background,
        ),
    }
    tgt.ids.fill(0);
    tgt.spec.fill(0);
    let win = Window::full(tgt.width, tgt.inv_z.len() / tgt.width.max(1));
    for pi in 0..world.scene.parts.len() {
        if !matches!(world.scene.parts[pi].motion, Motion::Static) || world.part_hidden(pi) {
            continue;
        }
        match path {
            RenderPath::Reference => {
                draw_part::<true>(world, pi, 0.0, camera_T_base, cam, &win, &mut scratch.verts, tgt);
            }
            RenderPath::Fast => {
                fast::draw_part(
                    world,
                    pi,
                    0.0,
                    camera_T_base,
                    cam,
                    &win,
                    &mut scratch.fast_verts,
                    tgt,
                );
            }
        }
    }
}

/// Camera depth in mm from a `1/z` buffer value (0 = nothing there).
#[inline]
pub fn depth_mm(inv_z: f32) -> f32 {
    if inv_z > 0.0 {
        1.0 / inv_z
    } else {
        0.0
    }
}

/// A convenience: the base-frame point seen at pixel (u, v) with camera depth z.
pub fn pixel_to_base(camera: &CameraModel, base_T_camera: &Pose, u: f64, v: f64, z_mm: f64) -> math::Vec3 {
    base_T_camera.apply(camera.back_project(u, v, z_mm))
}

#[cfg(test)]
mod tests;
