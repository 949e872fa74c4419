//! The fast path of the renderer: the same pictures as render/reference.rs (the tests in
//! render/tests.rs hold it to that), computed in a shape the compiler can vectorise.
//!
//! - Background: one branch-free pass per row computes both ray-plane hits, the texel index
//!   and the sky gradient for every pixel (plain f32 arithmetic in the reference's order, so
//!   the values are bit-identical); a second, scalar pass only looks the colors up.
//! - Color grain: the noise of a pixel depends on `x mod 256`, so each row's noise pattern is
//!   built once (768 bytes) and added to the row's five 256-pixel blocks with saturating byte
//!   arithmetic.

use super::{reference, Cam32, Renderer, ScreenVert, Target, Window, NEAR_MM, SPECULAR_SPOT, TILE};
use crate::math::Pose;
use crate::wind::mix64;
use crate::world::World;

/// Per-row scratch of the background pass (no allocation per frame).
#[derive(Default)]
pub(super) struct BackgroundScratch {
    /// What the pixel sees: `SKY`, or `GROUND | texel` or `HEDGE | texel`.
    code: Vec<u32>,
    /// Sky gradient position (0 horizon, 1 zenith) where the pixel sees the sky.
    sky: Vec<f32>,
}

const SKY: u32 = 0;
const GROUND: u32 = 1 << 30;
const HEDGE: u32 = 2 << 30;
const TEXEL: u32 = (1 << 30) - 1;

/// 1.5 * 2^23: adding it to an |x| < 2^22 rounds x to an integer (the sum's ulp is 1) and
/// leaves that integer in the sum's low mantissa bits.
const ROUNDER: f32 = 12_582_912.0;

/// `floor(v) as i32` for |v| < 2^22 in float additions and bit operations only: no libm call
/// and no float-to-int conversion, so that it vectorises (texel coordinates are far smaller).
#[inline(always)]
fn floor_i32(v: f32) -> i32 {
    let r = (v + ROUNDER) - ROUNDER;
    let f = r - if r > v { 1.0 } else { 0.0 };
    ((f + ROUNDER).to_bits() as i32).wrapping_sub(ROUNDER.to_bits() as i32)
}

/// Ground plane, hedge and sky through the exact per-pixel rays (same values as
/// `reference::background`).
pub(super) fn background(
    rays: &[[f32; 2]],
    width: usize,
    world: &World,
    base_T_camera: &Pose,
    color: &mut [u8],
    inv_z: &mut [f32],
    scratch: &mut BackgroundScratch,
) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked just above).
        unsafe { background_avx2(rays, width, world, base_T_camera, color, inv_z, scratch) };
        return;
    }
    background_any(rays, width, world, base_T_camera, color, inv_z, scratch);
}

/// `background_any` compiled with 8-wide vectors. Without FMA, so every value stays the same.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn background_avx2(
    rays: &[[f32; 2]],
    width: usize,
    world: &World,
    base_T_camera: &Pose,
    color: &mut [u8],
    inv_z: &mut [f32],
    scratch: &mut BackgroundScratch,
) {
    background_any(rays, width, world, base_T_camera, color, inv_z, scratch);
}

/// The background pass, portable (the compiler vectorises it with the target's baseline).
#[inline(always)]
pub(super) fn background_any(
    rays: &[[f32; 2]],
    width: usize,
    world: &World,
    base_T_camera: &Pose,
    color: &mut [u8],
    inv_z: &mut [f32],
    scratch: &mut BackgroundScratch,
) {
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
    let ground = &world.lit_ground;
    let hedge = &world.lit_hedge;
    let (g_inv, g_mask, g_side) = (ground.inv_texel_mm, ground.side as i32 - 1, ground.side as i32);
    let (h_inv, h_mask, h_side) = (hedge.inv_texel_mm, hedge.side as i32 - 1, hedge.side as i32);
    let max_z = 50_000.0f32;
    scratch.code.resize(width, 0);
    scratch.sky.resize(width, 0.0);
    for ((row_rays, row_iz), row_rgb) in rays
        .chunks_exact(width)
        .zip(inv_z.chunks_exact_mut(width))
        .zip(color.chunks_exact_mut(width * 3))
    {
        // Pass 1: branch-free, vectorised.
        for (((ray, iz), code), sky) in row_rays
            .iter()
            .zip(row_iz.iter_mut())
            .zip(scratch.code.iter_mut())
            .zip(scratch.sky.iter_mut())
        {
            let (x, y) = (ray[0], ray[1]);
            let dx = r32[0][0] * x + r32[0][1] * y + r32[0][2];
            let dy = r32[1][0] * x + r32[1][1] * y + r32[1][2];
            let dz = r32[2][0] * x + r32[2][1] * y + r32[2][2];
            let tg = (gz - cz) / dz;
            let g_ok = dz < -1e-6 && tg > 0.0 && tg < max_z;
            let best_g = if g_ok { tg } else { max_z };
            let toward = bn[0] * dx + bn[1] * dy + bn[2] * dz;
            let th = bd / toward;
            let hz = cz + th * dz;
            let h_ok = toward > 1e-6 && th > 0.0 && th < best_g && hz <= btop;
            let best = if h_ok { th } else { best_g };
            let gtx = floor_i32((cx + tg * dx) * g_inv) & g_mask;
            let gty = floor_i32((cy + tg * dy) * g_inv) & g_mask;
            let along = br[0] * (cx + th * dx) + br[1] * (cy + th * dy);
            let htx = floor_i32(along * h_inv) & h_mask;
            let hty = floor_i32(hz * h_inv) & h_mask;
            let g_code = GROUND | (gty * g_side + gtx) as u32;
            let h_code = HEDGE | (hty * h_side + htx) as u32;
            *code = if h_ok {
                h_code
            } else if g_ok {
                g_code
            } else {
                SKY
            };
            let hit = best < max_z;
            *iz = if hit { 1.0 / best } else { 0.0 };
            let len = (dx * dx + dy * dy + dz * dz).sqrt();
            *sky = (dz / len).clamp(0.0, 1.0).sqrt();
        }
        // Pass 2: color lookups.
        for ((px, code), e) in row_rgb
            .chunks_exact_mut(3)
            .zip(scratch.code.iter())
            .zip(scratch.sky.iter())
        {
            let rgb = match code & !TEXEL {
                GROUND => ground.rgb[(code & TEXEL) as usize],
                HEDGE => hedge.rgb[(code & TEXEL) as usize],
                _ => [0, 1, 2].map(|k| (hor[k] + (zen[k] - hor[k]) * e) as u8),
            };
            px.copy_from_slice(&rgb);
        }
    }
}

/// Color grain, the same values as `reference::add_color_noise`.
pub(super) fn add_color_noise(r: &Renderer, color: &mut [u8], pattern: &mut Vec<i8>) {
    if r.color_noise_std <= 0.0 || r.noise_tile.len() != TILE * TILE {
        return;
    }
    let h = mix64(r.noise_seed ^ r.frame.wrapping_mul(0x9E37_79B9_7F4A_7C15));
    let offs = [
        (h & 0xFFFF) as usize,
        ((h >> 16) & 0xFFFF) as usize,
        ((h >> 32) & 0xFFFF) as usize,
    ];
    let oy = ((h >> 48) & 0xFF) as usize;
    let tile = &r.noise_tile;
    pattern.resize(TILE * 3, 0);
    for y in 0..r.height {
        let trow = &tile[((y + oy) & (TILE - 1)) * TILE..][..TILE];
        for (x, p) in pattern.chunks_exact_mut(3).enumerate() {
            for k in 0..3 {
                p[k] = trow[(x + offs[k]) & (TILE - 1)];
            }
        }
        let row = &mut color[y * r.width * 3..(y + 1) * r.width * 3];
        for block in row.chunks_mut(TILE * 3) {
            for (px, n) in block.iter_mut().zip(pattern.iter()) {
                // u8 + i8 saturating, as a saturating i8 add around 128 (one vector op).
                *px = (((*px ^ 0x80) as i8).saturating_add(*n) as u8) ^ 0x80;
            }
        }
    }
}

/// A vertex of the part being drawn: its pixel position, its camera-frame position and its
/// part-frame normal, kept until a visible triangle needs its shade (computed once, on first
/// use).
#[derive(Clone, Copy, Default)]
pub(super) struct FastVert {
    sv: ScreenVert,
    pc: [f32; 3],
    n: [f32; 3],
    shaded: bool,
}

/// `v.floor()` without a libm call on baseline x86-64, exactly (|v| >= 2^22 is integral,
/// NaN and infinities pass through).
#[inline(always)]
fn floor_f(v: f32) -> f32 {
    if v.abs() < 4_194_304.0 {
        let r = (v + ROUNDER) - ROUNDER;
        r - if r > v { 1.0 } else { 0.0 }
    } else {
        v
    }
}

#[inline(always)]
fn ceil_f(v: f32) -> f32 {
    -floor_f(-v)
}

/// `reference::draw_part` with the same vertex values, shading only the vertices of
/// triangles that face the camera and touch the window, and the fast rasterizer.
#[allow(clippy::too_many_arguments)]
pub(super) fn draw_part(
    world: &World,
    pi: usize,
    t: f64,
    camera_T_base: &Pose,
    cam: &Cam32,
    win: &Window,
    verts: &mut Vec<FastVert>,
    tgt: &mut Target,
) -> u32 {
    let part = &world.scene.parts[pi];
    let base_T_part = world.part_pose(pi, t);
    let m = camera_T_base.compose(&base_T_part);
    if reference::culled(part, &m, cam, win) {
        return 0;
    }
    let rm = m.r.map(|row| row.map(|x| x as f32));
    let tm = m.t.map(|x| x as f32);
    let vr = part.verts.start as usize..part.verts.end as usize;
    verts.clear();
    let light = &world.light;
    let shade_of = |v: &FastVert, back: bool| -> [f32; 4] {
        let to_cam = {
            let pc = v.pc;
            let inv_len = 1.0 / (pc[0] * pc[0] + pc[1] * pc[1] + pc[2] * pc[2]).sqrt();
            [-pc[0] * inv_len, -pc[1] * inv_len, -pc[2] * inv_len]
        };
        let nrm = v.n;
        let n = [
            rm[0][0] * nrm[0] + rm[0][1] * nrm[1] + rm[0][2] * nrm[2],
            rm[1][0] * nrm[0] + rm[1][1] * nrm[1] + rm[1][2] * nrm[2],
            rm[2][0] * nrm[0] + rm[2][1] * nrm[1] + rm[2][2] * nrm[2],
        ];
        let (albedo, n) = if back {
            (part.albedo_back, [-n[0], -n[1], -n[2]])
        } else {
            (part.albedo, n)
        };
        reference::shade(
            albedo,
            n,
            to_cam,
            cam.light_dir,
            cam.up,
            light.sun,
            light.sky_top,
            light.sky_bottom,
            light.exposure,
            part.specular,
            part.shininess,
            back || part.two_sided,
        )
    };
    for (p, nrm) in world.scene.positions[vr.clone()]
        .iter()
        .zip(&world.scene.normals[vr])
    {
        let pc = [
            rm[0][0] * p[0] + rm[0][1] * p[1] + rm[0][2] * p[2] + tm[0],
            rm[1][0] * p[0] + rm[1][1] * p[1] + rm[1][2] * p[2] + tm[1],
            rm[2][0] * p[0] + rm[2][1] * p[1] + rm[2][2] * p[2] + tm[2],
        ];
        let mut v = FastVert {
            pc,
            n: *nrm,
            ..Default::default()
        };
        if pc[2] >= NEAR_MM {
            let iz = 1.0 / pc[2];
            let (u, w) = cam.pixel(pc[0] * iz, pc[1] * iz);
            v.sv.x = u;
            v.sv.y = w;
            v.sv.iz = iz;
            v.sv.ok = true;
        }
        verts.push(v);
    }
    let base = part.verts.start;
    let id = part.pixel_id;
    let two_sided = part.two_sided;
    let (wx0, wx1, wy0, wy1) = (
        win.x0 as f32,
        win.x1 as f32 - 1.0,
        win.y0 as f32,
        win.y1 as f32 - 1.0,
    );
    let mut drawn = 0;
    for tri in &world.scene.tris[part.tris.start as usize..part.tris.end as usize] {
        let (ia, ib, ic) = (
            (tri[0] - base) as usize,
            (tri[1] - base) as usize,
            (tri[2] - base) as usize,
        );
        let (a, b, c) = (&verts[ia].sv, &verts[ib].sv, &verts[ic].sv);
        if !(a.ok && b.ok && c.ok) {
            continue;
        }
        let area2 = (b.x - a.x) * (c.y - a.y) - (c.x - a.x) * (b.y - a.y);
        if area2.abs() < 1e-4 {
            continue;
        }
        // area2 > 0: the face turns away from the camera.
        let facing_away = area2 > 0.0;
        if facing_away && !two_sided {
            continue;
        }
        drawn += 1;
        // No pixel centre of the window inside the triangle's box: nothing to draw or shade.
        if ceil_f(a.x.min(b.x).min(c.x)).max(wx0) > floor_f(a.x.max(b.x).max(c.x)).min(wx1)
            || ceil_f(a.y.min(b.y).min(c.y)).max(wy0) > floor_f(a.y.max(b.y).max(c.y)).min(wy1)
        {
            continue;
        }
        let (a, b, c) = (verts[ia].sv, verts[ib].sv, verts[ic].sv);
        let mut cols = [[0.0f32; 4]; 3];
        if tgt.color.is_empty() {
            // Depth and ids only.
        } else {
            for (k, vi) in [ia, ib, ic].into_iter().enumerate() {
                let v = &mut verts[vi];
                if !v.shaded {
                    v.sv.front = shade_of(v, false);
                    if two_sided {
                        v.sv.back = shade_of(v, true);
                    }
                    v.shaded = true;
                }
                cols[k] = if facing_away { v.sv.back } else { v.sv.front };
            }
        }
        let [ca, cb, cc] = cols;
        if tgt.color.is_empty() {
            if facing_away {
                raster::<false>(tgt, win, &a, &b, &c, ca, cb, cc, area2, id);
            } else {
                raster::<false>(tgt, win, &a, &c, &b, ca, cc, cb, -area2, id);
            }
        } else if facing_away {
            raster::<true>(tgt, win, &a, &b, &c, ca, cb, cc, area2, id);
        } else {
            raster::<true>(tgt, win, &a, &c, &b, ca, cc, cb, -area2, id);
        }
    }
    drawn
}

/// `reference::raster` with exact floor/ceil that need no libm call and rows scanned as
/// slices (no bounds check per pixel); the same coverage and the same stepped values.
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
    let min_x = ceil_f(a.x.min(b.x).min(c.x)).max(win.x0 as f32);
    let max_x = floor_f(a.x.max(b.x).max(c.x)).min(win.x1 as f32 - 1.0);
    let min_y = ceil_f(a.y.min(b.y).min(c.y)).max(win.y0 as f32);
    let max_y = floor_f(a.y.max(b.y).max(c.y)).min(win.y1 as f32 - 1.0);
    if min_x > max_x || min_y > max_y {
        return;
    }
    let inv_area = 1.0 / area2;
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
                lo = lo.max(ceil_f(-rest / ea));
            } else if ea < -1e-9 {
                hi = hi.min(floor_f(rest / -ea));
            } else if rest < 0.0 {
                empty = true;
            }
        }
        if !empty && lo <= hi {
            let (dx0, dy0) = (lo - a.x, y - a.y);
            let mut iz = a.iz + izx * dx0 + izy * dy0;
            let row = y as usize * w;
            let (x0, x1) = (row + lo as usize, row + hi as usize + 1);
            let zs = &mut tgt.inv_z[x0..x1];
            let ids = &mut tgt.ids[x0..x1];
            if COLOR {
                let mut col = [0.0f32; 4];
                for k in 0..4 {
                    col[k] = ca[k] + cgx[k] * dx0 + cgy[k] * dy0;
                }
                let px = &mut tgt.color[3 * x0..3 * x1];
                let sp = &mut tgt.spec[x0..x1];
                // Branch-free depth test: which surface wins flips often along a row.
                for (((z, pid), rgb), s) in zs.iter_mut().zip(ids).zip(px.chunks_exact_mut(3)).zip(sp) {
                    let near = iz > *z;
                    *z = if near { iz } else { *z };
                    *pid = if near { id } else { *pid };
                    rgb[0] = if near { col[0] as u8 } else { rgb[0] };
                    rgb[1] = if near { col[1] as u8 } else { rgb[1] };
                    rgb[2] = if near { col[2] as u8 } else { rgb[2] };
                    *s = if near { (col[3] > SPECULAR_SPOT) as u8 } else { *s };
                    iz += izx;
                    for k in 0..4 {
                        col[k] += cgx[k];
                    }
                }
            } else {
                for (z, pid) in zs.iter_mut().zip(ids) {
                    if iz > *z {
                        *z = iz;
                        *pid = id;
                    }
                    iz += izx;
                }
            }
        }
        y += 1.0;
    }
}
