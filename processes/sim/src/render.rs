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

struct StaticLayer {
    key: (u64, [u64; 12]),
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
    verts: Vec<ScreenVert>,
    noise_tile: Vec<i8>,
    /// Standard deviation of the color sensor noise (8-bit levels); 0 = off.
    pub color_noise_std: f32,
    noise_seed: u64,
    frame: u64,
    pub stats: RenderStats,
}

const TILE: usize = 256;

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
            verts: Vec::new(),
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
        if self.cache.as_ref().map(|c| c.key) != Some(key) {
            self.build_static_layer(world, base_T_camera, &camera_T_base, &cam, key);
            self.stats.static_layer_rebuilt = true;
        }
        if let Some(cache) = &self.cache {
            color_rgb8.copy_from_slice(&cache.color);
            self.inv_z.copy_from_slice(&cache.inv_z);
            self.ids.copy_from_slice(&cache.ids);
            self.spec.copy_from_slice(&cache.spec);
        }
        let win = Window::full(self.width, self.height);
        let mut verts = std::mem::take(&mut self.verts);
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
            let drawn = draw_part::<true>(world, pi, t, &camera_T_base, &cam, &win, &mut verts, &mut tgt);
            if drawn > 0 {
                self.stats.parts_drawn += 1;
                self.stats.triangles_drawn += drawn;
            }
        }
        self.verts = verts;
        self.add_color_noise(color_rgb8);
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
        let mut verts = std::mem::take(&mut self.verts);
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
            draw_part::<false>(world, pi, t, &camera_T_base, &cam, &win, &mut verts, &mut tgt);
        }
        self.verts = verts;
        // The cached static layer is unaffected: render() copies it over these buffers.
    }

    fn build_static_layer(
        &mut self,
        world: &World,
        base_T_camera: &Pose,
        camera_T_base: &Pose,
        cam: &Cam32,
        key: (u64, [u64; 12]),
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
        self.background(world, base_T_camera, &mut layer.color, &mut layer.inv_z);
        layer.ids.fill(0);
        layer.spec.fill(0);
        let win = Window::full(self.width, self.height);
        let mut verts = std::mem::take(&mut self.verts);
        for pi in 0..world.scene.parts.len() {
            if !matches!(world.scene.parts[pi].motion, Motion::Static) || world.part_hidden(pi) {
                continue;
            }
            let mut tgt = Target {
                width: self.width,
                color: &mut layer.color,
                inv_z: &mut layer.inv_z,
                ids: &mut layer.ids,
                spec: &mut layer.spec,
            };
            draw_part::<true>(world, pi, 0.0, camera_T_base, cam, &win, &mut verts, &mut tgt);
        }
        self.verts = verts;
        self.cache = Some(layer);
    }

    /// Ground plane, hedge and sky through the exact per-pixel rays.
    fn background(&self, world: &World, base_T_camera: &Pose, color: &mut [u8], inv_z: &mut [f32]) {
        let r = base_T_camera.r;
        let c = base_T_camera.t;
        let r32 = r.map(|row| row.map(|x| x as f32));
        let (cx, cy, cz) = (c[0] as f32, c[1] as f32, c[2] as f32);
        let gz = world.ground_z_mm as f32;
        let bn = world.backdrop_normal.map(|x| x as f32);
        let br = world.backdrop_right.map(|x| x as f32);
        let bd = world.backdrop_offset_mm as f32 - (bn[0] * cx + bn[1] * cy + bn[2] * cz);
        let btop = world.backdrop_top_z_mm as f32;
        let zen = world.light.sky_zenith_rgb;
        let hor = world.light.sky_horizon_rgb;
        let max_z = 50_000.0f32;
        for (i, ray) in self.rays.iter().enumerate() {
            let (x, y) = (ray[0], ray[1]);
            // Ray direction in the base frame for camera z = 1.
            let dx = r32[0][0] * x + r32[0][1] * y + r32[0][2];
            let dy = r32[1][0] * x + r32[1][1] * y + r32[1][2];
            let dz = r32[2][0] * x + r32[2][1] * y + r32[2][2];
            let mut best = max_z;
            let mut rgb = [0u8; 3];
            if dz < -1e-6 {
                let t = (gz - cz) / dz;
                if t > 0.0 && t < best {
                    best = t;
                    rgb = world.lit_ground.sample(cx + t * dx, cy + t * dy);
                }
            }
            let toward = bn[0] * dx + bn[1] * dy + bn[2] * dz;
            if toward > 1e-6 {
                let t = bd / toward;
                if t > 0.0 && t < best && cz + t * dz <= btop {
                    best = t;
                    let along = br[0] * (cx + t * dx) + br[1] * (cy + t * dy);
                    rgb = world.lit_hedge.sample(along, cz + t * dz);
                }
            }
            if best < max_z {
                inv_z[i] = 1.0 / best;
            } else {
                inv_z[i] = 0.0;
                let len = (dx * dx + dy * dy + dz * dz).sqrt();
                let e = (dz / len).clamp(0.0, 1.0).sqrt();
                rgb = [0, 1, 2].map(|k| (hor[k] + (zen[k] - hor[k]) * e) as u8);
            }
            color[i * 3..i * 3 + 3].copy_from_slice(&rgb);
        }
    }

    fn add_color_noise(&self, color: &mut [u8]) {
        if self.color_noise_std <= 0.0 || self.noise_tile.len() != TILE * TILE {
            return;
        }
        let h = mix64(self.noise_seed ^ self.frame.wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let offs = [
            (h & 0xFFFF) as usize,
            ((h >> 16) & 0xFFFF) as usize,
            ((h >> 32) & 0xFFFF) as usize,
        ];
        let oy = ((h >> 48) & 0xFF) as usize;
        let tile = &self.noise_tile;
        for y in 0..self.height {
            let trow = ((y + oy) & (TILE - 1)) * TILE;
            let row = &mut color[y * self.width * 3..(y + 1) * self.width * 3];
            for (x, px) in row.chunks_exact_mut(3).enumerate() {
                for k in 0..3 {
                    let n = tile[trow + ((x + offs[k]) & (TILE - 1))];
                    px[k] = px[k].saturating_add_signed(n);
                }
            }
        }
    }
}

/// Transforms, shades and rasterizes one part; returns the triangles drawn.
#[allow(clippy::too_many_arguments)]
fn draw_part<const COLOR: bool>(
    world: &World,
    pi: usize,
    t: f64,
    camera_T_base: &Pose,
    cam: &Cam32,
    win: &Window,
    verts: &mut Vec<ScreenVert>,
    tgt: &mut Target,
) -> u32 {
    let part = &world.scene.parts[pi];
    let base_T_part = world.part_pose(pi, t);
    let m = camera_T_base.compose(&base_T_part);
    // Cull by bounding sphere against the view and the window.
    let c = m.apply(part.center);
    let r = part.radius + 5.0;
    if c[2] + r < NEAR_MM as f64 {
        return 0;
    }
    if c[2] - r > NEAR_MM as f64 {
        let z = c[2] as f32;
        let rr = (r as f32) * 1.2;
        let (xn0, xn1) = ((c[0] as f32 - rr) / z, (c[0] as f32 + rr) / z);
        let (yn0, yn1) = ((c[1] as f32 - rr) / z, (c[1] as f32 + rr) / z);
        if xn1 < cam.x_lim[0] || xn0 > cam.x_lim[1] || yn1 < cam.y_lim[0] || yn0 > cam.y_lim[1] {
            return 0;
        }
        // Window test in pixels (the sphere's projection is within a few percent of this box).
        let (u0, v0) = cam.pixel(xn0.max(cam.x_lim[0]), yn0.max(cam.y_lim[0]));
        let (u1, v1) = cam.pixel(xn1.min(cam.x_lim[1]), yn1.min(cam.y_lim[1]));
        let pad = 0.06 * (u1 - u0).abs().max((v1 - v0).abs()) + 4.0;
        if u1 + pad < win.x0 as f32
            || u0 - pad > win.x1 as f32
            || v1 + pad < win.y0 as f32
            || v0 - pad > win.y1 as f32
        {
            return 0;
        }
    }
    let rm = m.r.map(|row| row.map(|x| x as f32));
    let tm = m.t.map(|x| x as f32);
    let vr = part.verts.start as usize..part.verts.end as usize;
    verts.clear();
    let albedo = part.albedo;
    let albedo_back = part.albedo_back;
    let (spec_k, shin) = (part.specular, part.shininess);
    let two_sided = part.two_sided;
    let exposure = world.light.exposure;
    let (sun, sky_top, sky_bottom) = (world.light.sun, world.light.sky_top, world.light.sky_bottom);
    let l = cam.light_dir;
    for (p, nrm) in world.scene.positions[vr.clone()]
        .iter()
        .zip(&world.scene.normals[vr])
    {
        let pc = [
            rm[0][0] * p[0] + rm[0][1] * p[1] + rm[0][2] * p[2] + tm[0],
            rm[1][0] * p[0] + rm[1][1] * p[1] + rm[1][2] * p[2] + tm[1],
            rm[2][0] * p[0] + rm[2][1] * p[1] + rm[2][2] * p[2] + tm[2],
        ];
        let mut sv = ScreenVert::default();
        if pc[2] >= NEAR_MM {
            let iz = 1.0 / pc[2];
            let (u, v) = cam.pixel(pc[0] * iz, pc[1] * iz);
            sv.x = u;
            sv.y = v;
            sv.iz = iz;
            sv.ok = true;
        }
        if COLOR && sv.ok {
            let n = [
                rm[0][0] * nrm[0] + rm[0][1] * nrm[1] + rm[0][2] * nrm[2],
                rm[1][0] * nrm[0] + rm[1][1] * nrm[1] + rm[1][2] * nrm[2],
                rm[2][0] * nrm[0] + rm[2][1] * nrm[1] + rm[2][2] * nrm[2],
            ];
            let inv_len = 1.0 / (pc[0] * pc[0] + pc[1] * pc[1] + pc[2] * pc[2]).sqrt();
            let to_cam = [-pc[0] * inv_len, -pc[1] * inv_len, -pc[2] * inv_len];
            sv.front = shade(
                albedo, n, to_cam, l, cam.up, sun, sky_top, sky_bottom, exposure, spec_k, shin, two_sided,
            );
            if two_sided {
                let nb = [-n[0], -n[1], -n[2]];
                sv.back = shade(
                    albedo_back,
                    nb,
                    to_cam,
                    l,
                    cam.up,
                    sun,
                    sky_top,
                    sky_bottom,
                    exposure,
                    spec_k,
                    shin,
                    true,
                );
            }
        }
        verts.push(sv);
    }
    let base = part.verts.start;
    let id = part.pixel_id;
    let mut drawn = 0;
    for tri in &world.scene.tris[part.tris.start as usize..part.tris.end as usize] {
        let a = &verts[(tri[0] - base) as usize];
        let b = &verts[(tri[1] - base) as usize];
        let c = &verts[(tri[2] - base) as usize];
        if !(a.ok && b.ok && c.ok) {
            continue;
        }
        let area2 = (b.x - a.x) * (c.y - a.y) - (c.x - a.x) * (b.y - a.y);
        if area2.abs() < 1e-4 {
            continue;
        }
        // area2 > 0: the face turns away from the camera (see module tests).
        let facing_away = area2 > 0.0;
        if facing_away && !two_sided {
            continue;
        }
        let (ca, cb, cc) = if facing_away {
            (a.back, b.back, c.back)
        } else {
            (a.front, b.front, c.front)
        };
        if facing_away {
            raster::<COLOR>(tgt, win, a, b, c, ca, cb, cc, area2, id);
        } else {
            raster::<COLOR>(tgt, win, a, c, b, ca, cc, cb, -area2, id);
        }
        drawn += 1;
    }
    drawn
}

/// Vertex shading in the camera frame: hemisphere sky + Lambert sun + Blinn-Phong highlight;
/// two-sided sheets (leaves) also let some sun through when lit from behind. Returns display
/// RGB and the highlight strength.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn shade(
    albedo: [f32; 3],
    n: [f32; 3],
    to_cam: [f32; 3],
    l: [f32; 3],
    up: [f32; 3],
    sun: [f32; 3],
    sky_top: [f32; 3],
    sky_bottom: [f32; 3],
    exposure: f32,
    spec_k: f32,
    shin: f32,
    translucent: bool,
) -> [f32; 4] {
    let ndl = n[0] * l[0] + n[1] * l[1] + n[2] * l[2];
    let lit = ndl.max(0.0) + if translucent { 0.3 * (-ndl).max(0.0) } else { 0.0 };
    let upness = 0.5 + 0.5 * (n[0] * up[0] + n[1] * up[1] + n[2] * up[2]);
    let mut s = 0.0;
    if spec_k > 0.0 && ndl > 0.0 {
        let h = [l[0] + to_cam[0], l[1] + to_cam[1], l[2] + to_cam[2]];
        let hl = (h[0] * h[0] + h[1] * h[1] + h[2] * h[2]).sqrt().max(1e-6);
        let ndh = ((n[0] * h[0] + n[1] * h[1] + n[2] * h[2]) / hl).max(0.0);
        s = spec_k * ndh.powf(shin);
    }
    let mut out = [0.0; 4];
    for k in 0..3 {
        let ambient = sky_top[k] * upness + sky_bottom[k] * (1.0 - upness);
        let lin = albedo[k] * (ambient + sun[k] * lit) + s * sun[k];
        out[k] = crate::light::to_display(lin * exposure);
    }
    out[3] = s;
    out
}

/// Fills one triangle (screen vertices with positive `area2` in this order) into the target.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn raster<const COLOR: bool>(
    tgt: &mut Target,
    win: &Window,
    a: &ScreenVert,
    b: &ScreenVert,
    c: &ScreenVert,
    ca: [f32; 4],
    cb: [f32; 4],
    cc: [f32; 4],
    area2: f32,
    id: u16,
) {
    let min_x = a.x.min(b.x).min(c.x).ceil().max(win.x0 as f32);
    let max_x = a.x.max(b.x).max(c.x).floor().min(win.x1 as f32 - 1.0);
    let min_y = a.y.min(b.y).min(c.y).ceil().max(win.y0 as f32);
    let max_y = a.y.max(b.y).max(c.y).floor().min(win.y1 as f32 - 1.0);
    if min_x > max_x || min_y > max_y {
        return;
    }
    let inv_area = 1.0 / area2;
    // Plane gradients of an attribute with values fa, fb, fc at a, b, c.
    let (e1x, e1y) = (b.x - a.x, b.y - a.y);
    let (e2x, e2y) = (c.x - a.x, c.y - a.y);
    let grad = |fa: f32, fb: f32, fc: f32| -> (f32, f32) {
        let (d1, d2) = (fb - fa, fc - fa);
        ((d1 * e2y - d2 * e1y) * inv_area, (d2 * e1x - d1 * e2x) * inv_area)
    };
    let (izx, izy) = grad(a.iz, b.iz, c.iz);
    let mut cgx = [0.0f32; 4];
    let mut cgy = [0.0f32; 4];
    if COLOR {
        for k in 0..4 {
            let (gx, gy) = grad(ca[k], cb[k], cc[k]);
            cgx[k] = gx;
            cgy[k] = gy;
        }
    }
    // Edges p->q with the inside on E >= 0: E(x, y) = A x + B y + C.
    let edges = [(a, b), (b, c), (c, a)].map(|(p, q)| {
        let ea = -(q.y - p.y);
        let eb = q.x - p.x;
        (ea, eb, -(ea * p.x + eb * p.y))
    });
    let w = tgt.width;
    let mut y = min_y;
    while y <= max_y {
        let mut lo = min_x;
        let mut hi = max_x;
        let mut empty = false;
        for &(ea, eb, ec) in &edges {
            let rest = eb * y + ec;
            if ea > 1e-9 {
                lo = lo.max((-rest / ea).ceil());
            } else if ea < -1e-9 {
                hi = hi.min((rest / -ea).floor());
            } else if rest < 0.0 {
                empty = true;
            }
        }
        if !empty && lo <= hi {
            let (dx0, dy0) = (lo - a.x, y - a.y);
            let mut iz = a.iz + izx * dx0 + izy * dy0;
            let mut col = [0.0f32; 4];
            if COLOR {
                for k in 0..4 {
                    col[k] = ca[k] + cgx[k] * dx0 + cgy[k] * dy0;
                }
            }
            let row = y as usize * w;
            let (x0, x1) = (lo as usize, hi as usize);
            for x in x0..=x1 {
                let i = row + x;
                if iz > tgt.inv_z[i] {
                    tgt.inv_z[i] = iz;
                    tgt.ids[i] = id;
                    if COLOR {
                        let px = &mut tgt.color[i * 3..i * 3 + 3];
                        px[0] = col[0] as u8;
                        px[1] = col[1] as u8;
                        px[2] = col[2] as u8;
                        tgt.spec[i] = (col[3] > SPECULAR_SPOT) as u8;
                    }
                }
                iz += izx;
                if COLOR {
                    for k in 0..4 {
                        col[k] += cgx[k];
                    }
                }
            }
        }
        y += 1.0;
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
