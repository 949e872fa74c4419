//! The reference renderer: the per-pixel background, the rasterizer and the color grain
//! exactly as they were before the fast path (render/fast.rs). Kept for two reasons: the
//! render benchmark shows old and new side by side, and the unit tests use it as the oracle
//! that the fast path must match. `Renderer::render_ids` (world design, ground truth) draws
//! with this rasterizer, so designed worlds do not depend on the path.

use super::{Cam32, Renderer, ScreenVert, Target, Window, NEAR_MM, SPECULAR_SPOT, TILE};
use crate::math::Pose;
use crate::scene::Part;
use crate::wind::mix64;
use crate::world::World;

/// Ground plane, hedge and sky through the exact per-pixel rays.
pub(super) fn background(
    rays: &[[f32; 2]],
    world: &World,
    base_T_camera: &Pose,
    color: &mut [u8],
    inv_z: &mut [f32],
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
    let max_z = 50_000.0f32;
    for (i, ray) in rays.iter().enumerate() {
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

pub(super) fn add_color_noise(r: &Renderer, color: &mut [u8]) {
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
    for y in 0..r.height {
        let trow = ((y + oy) & (TILE - 1)) * TILE;
        let row = &mut color[y * r.width * 3..(y + 1) * r.width * 3];
        for (x, px) in row.chunks_exact_mut(3).enumerate() {
            for k in 0..3 {
                let n = tile[trow + ((x + offs[k]) & (TILE - 1))];
                px[k] = px[k].saturating_add_signed(n);
            }
        }
    }
}

/// Cull by bounding sphere against the view and the window (`m` is camera_T_part).
pub(super) fn culled(part: &Part, m: &Pose, cam: &Cam32, win: &Window) -> bool {
    let c = m.apply(part.center);
    let r = part.radius + 5.0;
    if c[2] + r < NEAR_MM as f64 {
        return true;
    }
    if c[2] - r > NEAR_MM as f64 {
        let z = c[2] as f32;
        let rr = (r as f32) * 1.2;
        let (xn0, xn1) = ((c[0] as f32 - rr) / z, (c[0] as f32 + rr) / z);
        let (yn0, yn1) = ((c[1] as f32 - rr) / z, (c[1] as f32 + rr) / z);
        if xn1 < cam.x_lim[0] || xn0 > cam.x_lim[1] || yn1 < cam.y_lim[0] || yn0 > cam.y_lim[1] {
            return true;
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
            return true;
        }
    }
    false
}

/// Transforms, shades and rasterizes one part; returns the triangles drawn.
#[allow(clippy::too_many_arguments)]
pub(super) fn draw_part<const COLOR: bool>(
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
    if culled(part, &m, cam, win) {
        return 0;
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
pub(super) fn shade(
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
