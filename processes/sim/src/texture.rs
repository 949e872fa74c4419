//! Procedural textures for the ground and the backdrop (value noise, generated once per world)
//! and their lit display versions (computed once per light, so the per-pixel background is a
//! table lookup).

use crate::light::{to_display, Light};
use crate::math::Vec3;
use crate::wind::mix64;

/// A square, tiling albedo texture.
#[derive(Debug, Clone, PartialEq)]
pub struct Texture {
    /// Side in texels, a power of two.
    pub side: usize,
    pub texel_mm: f64,
    /// Linear albedo per texel, row-major.
    pub albedo: Vec<[f32; 3]>,
}

fn lattice(seed: u64, x: i64, y: i64) -> f32 {
    let h =
        mix64(seed ^ (x as u64).wrapping_mul(0x9E37_79B9) ^ (y as u64).wrapping_mul(0x85EB_CA77_C2B2_AE63));
    (h >> 40) as f32 / (1u64 << 24) as f32
}

/// Smooth value noise in [0, 1) with period `period` lattice cells (tiles seamlessly).
fn value_noise(seed: u64, x: f32, y: f32, period: i64) -> f32 {
    let (xi, yi) = (x.floor(), y.floor());
    let (fx, fy) = (x - xi, y - yi);
    let (sx, sy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
    let (x0, y0) = ((xi as i64).rem_euclid(period), (yi as i64).rem_euclid(period));
    let (x1, y1) = ((x0 + 1) % period, (y0 + 1) % period);
    let a = lattice(seed, x0, y0);
    let b = lattice(seed, x1, y0);
    let c = lattice(seed, x0, y1);
    let d = lattice(seed, x1, y1);
    let top = a + (b - a) * sx;
    let bottom = c + (d - c) * sx;
    top + (bottom - top) * sy
}

/// Fractal noise: `octaves` of value noise, each twice as fine.
fn fbm(seed: u64, u: f32, v: f32, base_period: i64, octaves: u32) -> f32 {
    let (mut sum, mut amp, mut norm) = (0.0, 1.0, 0.0);
    for o in 0..octaves {
        let p = base_period << o;
        let f = p as f32;
        sum += amp * value_noise(seed.wrapping_add(o as u64), u * f, v * f, p);
        norm += amp;
        amp *= 0.5;
    }
    sum / norm
}

impl Texture {
    /// Soil and gravel: brown-grey with speckles.
    pub fn ground(seed: u64) -> Self {
        let side = 512;
        let mut albedo = Vec::with_capacity(side * side);
        for y in 0..side {
            for x in 0..side {
                let (u, v) = (x as f32 / side as f32, y as f32 / side as f32);
                let n = fbm(seed, u, v, 8, 5);
                let speck = lattice(seed ^ 77, x as i64, y as i64);
                let base = 0.10 + 0.12 * n + if speck > 0.93 { 0.08 } else { 0.0 };
                albedo.push([base * 1.05, base * 0.95, base * 0.80]);
            }
        }
        Self {
            side,
            texel_mm: 4.0,
            albedo,
        }
    }

    /// A distant hedge: dark greens in leafy blobs with gaps.
    pub fn hedge(seed: u64) -> Self {
        let side = 512;
        let mut albedo = Vec::with_capacity(side * side);
        for y in 0..side {
            for x in 0..side {
                let (u, v) = (x as f32 / side as f32, y as f32 / side as f32);
                let leafy = fbm(seed, u, v, 32, 3);
                let big = fbm(seed ^ 5, u, v, 4, 2);
                let g = 0.04 + 0.12 * leafy * leafy + 0.05 * big;
                let dark = if leafy < 0.3 { 0.5 } else { 1.0 };
                albedo.push([g * 0.55 * dark, g * dark, g * 0.35 * dark]);
            }
        }
        Self {
            side,
            texel_mm: 6.0,
            albedo,
        }
    }

    /// Display colors of this texture on a surface with `normal` under `light`.
    pub fn lit(&self, light: &Light, normal: Vec3) -> LitTexture {
        let n = [normal[0] as f32, normal[1] as f32, normal[2] as f32];
        let l = light.sun_dir;
        let ndl = (n[0] * l[0] as f32 + n[1] * l[1] as f32 + n[2] * l[2] as f32).max(0.0);
        let up = 0.5 + 0.5 * n[2];
        let mut gain = [0.0f32; 3];
        for (c, g) in gain.iter_mut().enumerate() {
            *g = (light.sky_top[c] * up + light.sky_bottom[c] * (1.0 - up) + light.sun[c] * ndl)
                * light.exposure;
        }
        let rgb = self
            .albedo
            .iter()
            .map(|a| {
                [
                    to_display(a[0] * gain[0]) as u8,
                    to_display(a[1] * gain[1]) as u8,
                    to_display(a[2] * gain[2]) as u8,
                ]
            })
            .collect();
        LitTexture {
            side: self.side,
            inv_texel_mm: (1.0 / self.texel_mm) as f32,
            rgb,
        }
    }
}

/// A texture's display colors under one light.
#[derive(Debug, Clone, PartialEq)]
pub struct LitTexture {
    pub side: usize,
    pub inv_texel_mm: f32,
    pub rgb: Vec<[u8; 3]>,
}

impl LitTexture {
    /// Nearest texel at surface coordinates (mm), tiling.
    #[inline]
    pub fn sample(&self, u_mm: f32, v_mm: f32) -> [u8; 3] {
        let mask = self.side as i64 - 1;
        let x = ((u_mm * self.inv_texel_mm).floor() as i64) & mask;
        let y = ((v_mm * self.inv_texel_mm).floor() as i64) & mask;
        self.rgb[y as usize * self.side + x as usize]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pepper_config::Lighting;

    #[test]
    fn textures_vary_tile_and_light_up() {
        let g = Texture::ground(3);
        let mean: f32 = g.albedo.iter().map(|a| a[1]).sum::<f32>() / g.albedo.len() as f32;
        let var: f32 = g.albedo.iter().map(|a| (a[1] - mean).powi(2)).sum::<f32>() / g.albedo.len() as f32;
        assert!(var > 1e-5, "texture is not flat");
        let lit = g.lit(&Light::nominal(Lighting::Noon), [0.0, 0.0, 1.0]);
        let side_mm = (g.side as f64 * g.texel_mm) as f32;
        assert_eq!(lit.sample(10.0, 20.0), lit.sample(10.0 + side_mm, 20.0 - side_mm));
        let dark = g.lit(&Light::nominal(Lighting::Noon), [0.0, 0.0, -1.0]);
        let sum = |t: &LitTexture| t.rgb.iter().map(|p| p[1] as u64).sum::<u64>();
        assert!(sum(&lit) > sum(&dark));
        let h = Texture::hedge(3);
        assert!(
            h.albedo.iter().all(|a| a[1] >= a[0] && a[1] >= a[2]),
            "hedge is green"
        );
    }
}
