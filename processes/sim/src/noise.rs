//! The D435i depth model applied to a clean render.
//!
//! - Range: no depth nearer than `min_depth_m` (the stereo min-Z) or beyond `max_depth_m`.
//! - Gaussian error with the stereo RMS `sigma(Z) = Z^2 * subpixel / (f * B)` (Z, B in mm,
//!   f = depth imager focal in px): with B = 50 mm, subpixel 0.08, f = 400 px that is 1 mm
//!   at 0.5 m and 4 mm at 1 m. Per pixel independent; quantised to 1 mm (Z16, scale 0.001).
//! - Occlusion edges: pixels within `edge_band_px` of a depth step larger than
//!   `edge_step_mm` lose their depth with probability `edge_hole_rate`; of those that keep
//!   it, a share `flying_pixel_rate` becomes a flying pixel somewhere between the near and
//!   the far side.
//! - Specular spots on the glossy fruit lose their depth with probability
//!   `specular_hole_rate`.
//! - Gross outliers (a wrong stereo match, paper Figure 12): square patches of side
//!   `outlier_patch_px` pushed 10-40 % nearer or farther; patches start so that the share of
//!   affected pixels is `outlier_rate`.

use crate::render::{depth_mm, RenderPath};
use pepper_config::DepthNoiseConfig;

/// What the noise model did to one frame (for tests and statistics).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct NoiseStats {
    /// Pixels with clean depth inside the range.
    pub valid_in: u64,
    pub range_holes: u64,
    pub edge_pixels: u64,
    pub edge_holes: u64,
    pub flying_pixels: u64,
    pub specular_pixels: u64,
    pub specular_holes: u64,
    pub outlier_pixels: u64,
}

/// A small fast generator (wyrand); quality is ample for sensor noise.
#[derive(Debug, Clone)]
struct FastRng(u64);

impl FastRng {
    #[inline(always)]
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0xA076_1D64_78BD_642F);
        let t = (self.0 as u128).wrapping_mul((self.0 ^ 0xE703_7ED1_A0B4_28DB) as u128);
        ((t >> 64) as u64) ^ (t as u64)
    }
}

/// Valid pixels to pass before the next outlier patch starts, for a per-pixel rate `p`:
/// `floor(ln U / ln(1 - p))`, geometric like the gap between successes of Bernoulli trials.
fn geometric_skip(rng: &mut FastRng, p: f64) -> u64 {
    if p <= 0.0 {
        return u64::MAX;
    }
    if p >= 1.0 {
        return 0;
    }
    // U in (0, 1]: never ln 0.
    let u = ((rng.next() >> 11) + 1) as f64 / (1u64 << 53) as f64;
    let k = (u.ln() / (-p).ln_1p()).floor();
    if k >= u64::MAX as f64 {
        u64::MAX
    } else {
        k as u64
    }
}

/// Pixels per block of the Gaussian pass (a power of two; tables are whole blocks).
const GAUSS_BLOCK: usize = 64;

/// Depth plus Gaussian error (`g` standard normal samples, sigma = `k_sigma` z^2), rounded
/// to Z16 where the clean depth is in range and 0 elsewhere, written little-endian into `out`
/// (up to one block); returns the counts of pixels with depth and in range. Fixed-size blocks
/// and no short-circuit logic, so that it compiles to vector code.
#[inline(always)]
fn noisy_block(
    depth: &[f32],
    g: &[f32; GAUSS_BLOCK],
    k_sigma: f32,
    zmin: f32,
    zmax: f32,
    out: &mut [u8],
) -> (u64, u64) {
    let mut z = [0.0f32; GAUSS_BLOCK];
    z[..depth.len()].copy_from_slice(depth);
    let mut z16 = [0u16; GAUSS_BLOCK];
    let (mut seen, mut valid) = (0u32, 0u32);
    for j in 0..GAUSS_BLOCK {
        let zj = z[j];
        let some = zj > 0.0;
        let ok = some & (zj >= zmin) & (zj <= zmax);
        let v = round_to_u16(zj + g[j] * k_sigma * zj * zj);
        seen += some as u32;
        valid += ok as u32;
        z16[j] = if ok { v.to_le() } else { 0 };
    }
    out.copy_from_slice(&bytemuck::cast_slice::<u16, u8>(&z16)[..2 * depth.len()]);
    (seen as u64, valid as u64)
}

/// Round to the nearest mm (ties to even) and saturate to Z16: adding 2^23 leaves the integer
/// in the low mantissa bits, which vectorises where a float-to-int conversion does not.
// Not `clamp`: `max` first maps NaN to 0 (a hole), where `clamp` would keep the NaN.
#[allow(clippy::manual_clamp)]
#[inline(always)]
fn round_to_u16(v: f32) -> u16 {
    (v.max(0.0).min(65535.0) + 8_388_608.0).to_bits() as u16
}

/// Standard normal quantile (Acklam's rational approximation, |error| < 1.2e-9).
fn normal_quantile(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969683028665376e1,
        2.209460984245205e2,
        -2.759285104469687e2,
        1.383_577_518_672_69e2,
        -3.066479806614716e1,
        2.506628277459239,
    ];
    const B: [f64; 5] = [
        -5.447609879822406e1,
        1.615858368580409e2,
        -1.556989798598866e2,
        6.680131188771972e1,
        -1.328068155288572e1,
    ];
    const C: [f64; 6] = [
        -7.784894002430293e-3,
        -3.223964580411365e-1,
        -2.400758277161838,
        -2.549732539343734,
        4.374664141464968,
        2.938163982698783,
    ];
    const D: [f64; 4] = [
        7.784695709041462e-3,
        3.224671290700398e-1,
        2.445134137142996,
        3.754408661907416,
    ];
    let plow = 0.02425;
    if p < plow {
        let q = (-2.0 * p.ln()).sqrt();
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    } else if p <= 1.0 - plow {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    } else {
        -normal_quantile(1.0 - p)
    }
}

const NORMAL_BITS: u32 = 16;

pub struct DepthNoise {
    pub config: DepthNoiseConfig,
    /// `Fast` everywhere; `Reference` is the model before the fast pass (the benchmark's
    /// baseline and the tests' comparison).
    pub path: RenderPath,
    rng: FastRng,
    /// Standard normal values at the centres of 2^16 equal-probability bins.
    normal: Vec<f32>,
    depth: Vec<f32>,
    edge: Vec<u8>,
    grown: Vec<u8>,
    /// Standard normal samples of the fast Gaussian pass.
    gauss: Vec<f32>,
    events: Vec<(usize, f32)>,
}

impl DepthNoise {
    pub fn new(config: DepthNoiseConfig, seed: u64) -> Self {
        let n = 1usize << NORMAL_BITS;
        let normal = (0..n)
            .map(|i| normal_quantile((i as f64 + 0.5) / n as f64) as f32)
            .collect();
        Self {
            config,
            path: RenderPath::default(),
            rng: FastRng(seed ^ 0x6E6F_6973_6521),
            normal,
            depth: Vec::new(),
            edge: Vec::new(),
            grown: Vec::new(),
            gauss: Vec::new(),
            events: Vec::new(),
        }
    }

    /// The stereo RMS depth error at camera depth `z_mm`.
    pub fn sigma_mm(&self, z_mm: f64) -> f64 {
        let c = &self.config;
        z_mm * z_mm * c.subpixel / (c.depth_focal_px * c.baseline_mm)
    }

    /// Writes little-endian Z16 (mm) into `out_z16` from a clean `1/z` buffer, the part ids
    /// and the specular flags of the same render.
    pub fn apply(
        &mut self,
        inv_z: &[f32],
        ids: &[u16],
        spec: &[u8],
        width: usize,
        height: usize,
        out_z16: &mut [u8],
    ) -> NoiseStats {
        match self.path {
            RenderPath::Reference => self.apply_reference(inv_z, ids, spec, width, height, out_z16),
            RenderPath::Fast => self.apply_fast(inv_z, spec, width, height, out_z16),
        }
    }

    /// The model as first written: one generator draw per decision.
    fn apply_reference(
        &mut self,
        inv_z: &[f32],
        ids: &[u16],
        spec: &[u8],
        width: usize,
        height: usize,
        out_z16: &mut [u8],
    ) -> NoiseStats {
        let n = width * height;
        debug_assert!(inv_z.len() == n && ids.len() == n && spec.len() == n && out_z16.len() == 2 * n);
        let mut stats = NoiseStats::default();
        self.depth.resize(n, 0.0);
        for (d, iz) in self.depth.iter_mut().zip(inv_z) {
            *d = depth_mm(*iz);
        }
        let cfg = self.config.clone();
        if !cfg.enabled {
            for (i, d) in self.depth.iter().enumerate() {
                let v = d.round().clamp(0.0, 65535.0) as u16;
                out_z16[2 * i..2 * i + 2].copy_from_slice(&v.to_le_bytes());
            }
            return stats;
        }
        self.mark_edges_reference(width, height, cfg.edge_step_mm as f32, cfg.edge_band_px);
        let (zmin, zmax) = (
            (cfg.min_depth_m * 1000.0) as f32,
            (cfg.max_depth_m * 1000.0) as f32,
        );
        let k_sigma = (cfg.subpixel / (cfg.depth_focal_px * cfg.baseline_mm)) as f32;
        let p32 = |p: f64| (p.clamp(0.0, 1.0) * 4_294_967_295.0) as u64;
        let edge_hole = p32(cfg.edge_hole_rate);
        let flying = p32(cfg.flying_pixel_rate);
        let spec_hole = p32(cfg.specular_hole_rate);
        let patch = cfg.outlier_patch_px.max(1) as usize;
        let event = p32(cfg.outlier_rate / (patch * patch) as f64);
        self.events.clear();
        let normal = &self.normal;
        for y in 0..height {
            for x in 0..width {
                let i = y * width + x;
                let z = self.depth[i];
                let mut out = 0.0f32;
                if z > 0.0 {
                    if z < zmin || z > zmax {
                        stats.range_holes += 1;
                    } else {
                        stats.valid_in += 1;
                        let r = self.rng.next();
                        let g = normal[(r >> (64 - NORMAL_BITS)) as usize];
                        let u1 = r & 0xFFFF_FFFF;
                        out = z + g * k_sigma * z * z;
                        if self.edge[i] != 0 {
                            stats.edge_pixels += 1;
                            if u1 < edge_hole {
                                stats.edge_holes += 1;
                                out = 0.0;
                            } else {
                                let r2 = self.rng.next();
                                if (r2 & 0xFFFF_FFFF) < flying {
                                    stats.flying_pixels += 1;
                                    out = self.flying_depth(
                                        i,
                                        x,
                                        y,
                                        width,
                                        height,
                                        (r2 >> 40) as f32 / (1u64 << 24) as f32,
                                    );
                                }
                            }
                        } else if spec[i] != 0 {
                            stats.specular_pixels += 1;
                            if u1 < spec_hole {
                                stats.specular_holes += 1;
                                out = 0.0;
                            }
                        }
                        if event > 0 {
                            let r3 = self.rng.next();
                            if (r3 & 0xFFFF_FFFF) < event {
                                let mag = 0.1 + 0.3 * ((r3 >> 40) & 0xFFFF) as f32 / 65535.0;
                                let sign = if (r3 >> 63) != 0 { 1.0 } else { -1.0 };
                                self.events.push((i, 1.0 + sign * mag));
                            }
                        }
                        let _ = ids;
                    }
                }
                let v = out.round().clamp(0.0, 65535.0) as u16;
                out_z16[2 * i..2 * i + 2].copy_from_slice(&v.to_le_bytes());
            }
        }
        // Outlier patches: every pixel of the patch that has depth takes the wrong match.
        for k in 0..self.events.len() {
            let (i, factor) = self.events[k];
            let (x0, y0) = (i % width, i / width);
            for y in y0..(y0 + patch).min(height) {
                for x in x0..(x0 + patch).min(width) {
                    let j = y * width + x;
                    let cur = u16::from_le_bytes([out_z16[2 * j], out_z16[2 * j + 1]]);
                    if cur == 0 {
                        continue;
                    }
                    let v = (self.depth[j] * factor).round().clamp(1.0, 65535.0) as u16;
                    out_z16[2 * j..2 * j + 2].copy_from_slice(&v.to_le_bytes());
                    stats.outlier_pixels += 1;
                }
            }
        }
        stats
    }

    /// The same model in cheaper steps (statistically the same, not draw for draw):
    ///
    /// 1. The Gaussian error of every pixel comes from a table of standard normal samples
    ///    (drawn once, twice as long as a frame), read in order from a random start per frame:
    ///    no two pixels of a frame share a sample, and frames read different samples. This
    ///    pass has no branch and no generator draw, streams through memory, and the compiler
    ///    vectorises it.
    /// 2. Only edge and specular pixels (a few percent) draw from the generator, with the
    ///    reference's decisions: edge hole, else maybe a flying pixel; specular hole.
    /// 3. Outlier patches start after geometric skips over the frame (the gap between
    ///    successes of Bernoulli trials of rate p), kept where the pixel has in-range depth:
    ///    the same process as the reference's one trial per valid pixel, without a draw each.
    fn apply_fast(
        &mut self,
        inv_z: &[f32],
        spec: &[u8],
        width: usize,
        height: usize,
        out_z16: &mut [u8],
    ) -> NoiseStats {
        let n = width * height;
        debug_assert!(inv_z.len() == n && spec.len() == n && out_z16.len() == 2 * n);
        let mut stats = NoiseStats::default();
        if !self.config.enabled {
            self.depth.resize(n, 0.0);
            for (d, iz) in self.depth.iter_mut().zip(inv_z) {
                *d = depth_mm(*iz);
            }
            let (z, g) = (&self.depth, &[0.0f32; GAUSS_BLOCK]);
            for (k, o) in out_z16.chunks_mut(2 * GAUSS_BLOCK).enumerate() {
                let d = &z[k * GAUSS_BLOCK..(k * GAUSS_BLOCK + o.len() / 2)];
                noisy_block(d, g, 0.0, 0.0, f32::INFINITY, o);
            }
            return stats;
        }
        let cfg = &self.config;
        let (zmin, zmax) = (
            (cfg.min_depth_m * 1000.0) as f32,
            (cfg.max_depth_m * 1000.0) as f32,
        );
        let p32 = |p: f64| (p.clamp(0.0, 1.0) * 4_294_967_295.0) as u64;
        let edge_hole = p32(cfg.edge_hole_rate);
        let flying = p32(cfg.flying_pixel_rate);
        let spec_hole = p32(cfg.specular_hole_rate);
        let patch = cfg.outlier_patch_px.max(1) as usize;
        let event_rate = (cfg.outlier_rate / (patch * patch) as f64).clamp(0.0, 1.0);
        // 1. Clean depth, edges, Gaussian error, range limits.
        self.fill_gauss_table(n);
        let start = self.rng.next() as usize % (self.gauss.len() / 2);
        let (with_depth, valid) = self.vector_passes(inv_z, width, height, start, out_z16);
        stats.valid_in = valid;
        stats.range_holes = with_depth - valid;

        // 2. Edge and specular pixels.
        let in_range = |z: f32| z > 0.0 && z >= zmin && z <= zmax;
        let edge = std::mem::take(&mut self.edge);
        let rates = [edge_hole, flying, spec_hole];
        let word = |b: &[u8]| bytemuck::pod_read_unaligned::<u64>(b);
        for (w, (e8, s8)) in edge.chunks_exact(8).zip(spec.chunks_exact(8)).enumerate() {
            if word(e8) | word(s8) != 0 {
                for i in w * 8..w * 8 + 8 {
                    self.edge_or_specular(
                        i,
                        &edge,
                        spec,
                        (width, height),
                        in_range,
                        rates,
                        &mut stats,
                        out_z16,
                    );
                }
            }
        }
        for i in n - n % 8..n {
            self.edge_or_specular(
                i,
                &edge,
                spec,
                (width, height),
                in_range,
                rates,
                &mut stats,
                out_z16,
            );
        }
        self.edge = edge;

        // 3. Outlier patches.
        self.events.clear();
        let mut i = geometric_skip(&mut self.rng, event_rate);
        while i < n as u64 {
            if in_range(self.depth[i as usize]) {
                let r3 = self.rng.next();
                let mag = 0.1 + 0.3 * ((r3 >> 40) & 0xFFFF) as f32 / 65535.0;
                let sign = if (r3 >> 63) != 0 { 1.0 } else { -1.0 };
                self.events.push((i as usize, 1.0 + sign * mag));
            }
            i = i
                .saturating_add(1)
                .saturating_add(geometric_skip(&mut self.rng, event_rate));
        }
        stats.outlier_pixels = self.apply_outliers(patch, width, height, out_z16);
        stats
    }

    /// The passes over every pixel: clean depth, edge marks, Gaussian error and range limits
    /// (from the Gaussian table at `start`). Returns the counts of pixels with depth and in
    /// range. Compiled for AVX2 where the CPU has it (no FMA: the same values).
    fn vector_passes(
        &mut self,
        inv_z: &[f32],
        w: usize,
        h: usize,
        start: usize,
        out: &mut [u8],
    ) -> (u64, u64) {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2 (checked just above).
            return unsafe { self.vector_passes_avx2(inv_z, w, h, start, out) };
        }
        self.vector_passes_any(inv_z, w, h, start, out)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn vector_passes_avx2(
        &mut self,
        inv_z: &[f32],
        w: usize,
        h: usize,
        start: usize,
        out: &mut [u8],
    ) -> (u64, u64) {
        self.vector_passes_any(inv_z, w, h, start, out)
    }

    #[inline(always)]
    fn vector_passes_any(
        &mut self,
        inv_z: &[f32],
        w: usize,
        h: usize,
        start: usize,
        out: &mut [u8],
    ) -> (u64, u64) {
        self.depth.resize(w * h, 0.0);
        for (d, iz) in self.depth.iter_mut().zip(inv_z) {
            *d = depth_mm(*iz);
        }
        let cfg = &self.config;
        let (zmin, zmax) = (
            (cfg.min_depth_m * 1000.0) as f32,
            (cfg.max_depth_m * 1000.0) as f32,
        );
        let k_sigma = (cfg.subpixel / (cfg.depth_focal_px * cfg.baseline_mm)) as f32;
        let (step, band) = (cfg.edge_step_mm as f32, cfg.edge_band_px);
        self.mark_edges_fast(w, h, step, band);
        let (mut with_depth, mut valid) = (0u64, 0u64);
        for (k, o) in out.chunks_mut(2 * GAUSS_BLOCK).enumerate() {
            let d = &self.depth[k * GAUSS_BLOCK..(k * GAUSS_BLOCK + o.len() / 2)];
            let g = self.gauss[start + k * GAUSS_BLOCK..][..GAUSS_BLOCK]
                .try_into()
                .unwrap_or(&[0.0; GAUSS_BLOCK]);
            let (seen, ok) = noisy_block(d, g, k_sigma, zmin, zmax, o);
            with_depth += seen;
            valid += ok;
        }
        (with_depth, valid)
    }

    /// The reference's decisions at one pixel that is an edge or specular pixel (or neither:
    /// then nothing), on top of the Gaussian pass's output.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn edge_or_specular(
        &mut self,
        i: usize,
        edge: &[u8],
        spec: &[u8],
        (width, height): (usize, usize),
        in_range: impl Fn(f32) -> bool,
        [edge_hole, flying, spec_hole]: [u64; 3],
        stats: &mut NoiseStats,
        out_z16: &mut [u8],
    ) {
        let (is_edge, is_spec) = (edge[i] != 0, spec[i] != 0);
        if !(is_edge || is_spec) || !in_range(self.depth[i]) {
            return;
        }
        let u1 = self.rng.next() & 0xFFFF_FFFF;
        let mut set = |v: u16| out_z16[2 * i..2 * i + 2].copy_from_slice(&v.to_le_bytes());
        if is_edge {
            stats.edge_pixels += 1;
            if u1 < edge_hole {
                stats.edge_holes += 1;
                set(0);
            } else {
                let r2 = self.rng.next();
                if (r2 & 0xFFFF_FFFF) < flying {
                    stats.flying_pixels += 1;
                    let u = (r2 >> 40) as f32 / (1u64 << 24) as f32;
                    let (x, y) = (i % width, i / width);
                    set(round_to_u16(self.flying_depth(i, x, y, width, height, u)));
                }
            }
        } else {
            stats.specular_pixels += 1;
            if u1 < spec_hole {
                stats.specular_holes += 1;
                set(0);
            }
        }
    }

    /// Standard normal samples for the Gaussian pass: at least twice the frame, so that a
    /// frame read from any start below half the table stays inside it (drawn once per size).
    fn fill_gauss_table(&mut self, n: usize) {
        let len = (2 * n.div_ceil(GAUSS_BLOCK) * GAUSS_BLOCK).max(1 << NORMAL_BITS);
        if self.gauss.len() >= len {
            return;
        }
        self.gauss = (0..len)
            .map(|_| self.normal[(self.rng.next() >> (64 - NORMAL_BITS)) as usize])
            .collect();
    }

    /// Outlier patches: every pixel of the patch that has depth takes the wrong match.
    fn apply_outliers(&self, patch: usize, width: usize, height: usize, out_z16: &mut [u8]) -> u64 {
        let mut count = 0;
        for &(i, factor) in &self.events {
            let (x0, y0) = (i % width, i / width);
            for y in y0..(y0 + patch).min(height) {
                for x in x0..(x0 + patch).min(width) {
                    let j = y * width + x;
                    if out_z16[2 * j] == 0 && out_z16[2 * j + 1] == 0 {
                        continue;
                    }
                    let v = round_to_u16(self.depth[j] * factor).max(1);
                    out_z16[2 * j..2 * j + 2].copy_from_slice(&v.to_le_bytes());
                    count += 1;
                }
            }
        }
        count
    }

    /// `mark_edges_reference` in passes the compiler vectorises: a pixel is an edge pixel when
    /// a step lies between it and a 4-neighbour, then the band grows one pixel per pass.
    #[inline(always)]
    fn mark_edges_fast(&mut self, w: usize, h: usize, step: f32, band: u32) {
        let n = w * h;
        self.edge.clear();
        self.edge.resize(n, 0);
        if band == 0 || w == 0 || h == 0 {
            return;
        }
        let is_step = |a: f32, b: f32| -> u8 { (((a > 0.0) != (b > 0.0)) | ((a - b).abs() > step)) as u8 };
        let d = &self.depth;
        for (dr, er) in d.chunks_exact(w).zip(self.edge.chunks_exact_mut(w)) {
            if w < 2 {
                continue;
            }
            er[0] = is_step(dr[0], dr[1]);
            er[w - 1] = is_step(dr[w - 2], dr[w - 1]);
            let (a, b, c) = (&dr[..w - 2], &dr[1..w - 1], &dr[2..]);
            for (x, e) in er[1..w - 1].iter_mut().enumerate() {
                *e = is_step(a[x], b[x]) | is_step(b[x], c[x]);
            }
        }
        for y in 0..h - 1 {
            let (d0, d1) = (&d[y * w..(y + 1) * w], &d[(y + 1) * w..(y + 2) * w]);
            let (top, bottom) = self.edge[y * w..(y + 2) * w].split_at_mut(w);
            for (((a, b), et), eb) in d0.iter().zip(d1).zip(top.iter_mut()).zip(bottom.iter_mut()) {
                let s = is_step(*a, *b);
                *et |= s;
                *eb |= s;
            }
        }
        for _ in 1..band {
            self.grown.clear();
            self.grown.extend_from_slice(&self.edge);
            let prev = &self.grown;
            for y in 0..h {
                let row = y * w;
                let er = &mut self.edge[row..row + w];
                let pr = &prev[row..row + w];
                if y > 0 {
                    for (e, p) in er.iter_mut().zip(&prev[row - w..row]) {
                        *e |= p;
                    }
                }
                if y + 1 < h {
                    for (e, p) in er.iter_mut().zip(&prev[row + w..row + 2 * w]) {
                        *e |= p;
                    }
                }
                for (e, p) in er[1..].iter_mut().zip(pr) {
                    *e |= p;
                }
                for (e, p) in er.iter_mut().zip(&pr[1..]) {
                    *e |= p;
                }
            }
        }
    }

    /// A depth between the nearest and farthest valid 4-neighbour (a flying pixel).
    fn flying_depth(&self, i: usize, x: usize, y: usize, w: usize, h: usize, u: f32) -> f32 {
        let mut lo = self.depth[i];
        let mut hi = self.depth[i];
        let mut look = |j: usize| {
            let d = self.depth[j];
            if d > 0.0 {
                lo = lo.min(d);
                hi = hi.max(d);
            }
        };
        if x > 0 {
            look(i - 1);
        }
        if x + 1 < w {
            look(i + 1);
        }
        if y > 0 {
            look(i - w);
        }
        if y + 1 < h {
            look(i + w);
        }
        lo + (0.2 + 0.6 * u) * (hi - lo)
    }

    /// Marks pixels within `band` of a depth step (or of the edge of a surface against
    /// nothing, such as a leaf against the sky).
    fn mark_edges_reference(&mut self, w: usize, h: usize, step: f32, band: u32) {
        let n = w * h;
        self.edge.clear();
        self.edge.resize(n, 0);
        if band == 0 {
            return;
        }
        let d = &self.depth;
        let is_step = |a: f32, b: f32| -> bool { (a > 0.0) != (b > 0.0) || (a - b).abs() > step };
        for y in 0..h {
            let row = y * w;
            for x in 0..w {
                let i = row + x;
                if x + 1 < w && is_step(d[i], d[i + 1]) {
                    self.edge[i] = 1;
                    self.edge[i + 1] = 1;
                }
                if y + 1 < h && is_step(d[i], d[i + w]) {
                    self.edge[i] = 1;
                    self.edge[i + w] = 1;
                }
            }
        }
        for _ in 1..band {
            let prev = self.edge.clone();
            for y in 0..h {
                for x in 0..w {
                    let i = y * w + x;
                    if prev[i] != 0 {
                        continue;
                    }
                    let near = (x > 0 && prev[i - 1] != 0)
                        || (x + 1 < w && prev[i + 1] != 0)
                        || (y > 0 && prev[i - w] != 0)
                        || (y + 1 < h && prev[i + w] != 0);
                    if near {
                        self.edge[i] = 1;
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plane(z: f32, w: usize, h: usize) -> (Vec<f32>, Vec<u16>, Vec<u8>) {
        (vec![1.0 / z; w * h], vec![1; w * h], vec![0; w * h])
    }

    fn z16(out: &[u8]) -> Vec<u16> {
        out.chunks_exact(2)
            .map(|c| u16::from_le_bytes([c[0], c[1]]))
            .collect()
    }

    #[test]
    fn quantile_is_accurate() {
        assert!(normal_quantile(0.5).abs() < 1e-9);
        assert!((normal_quantile(0.975) - 1.959964).abs() < 1e-5);
        assert!((normal_quantile(0.001) + 3.090232).abs() < 1e-5);
    }

    #[test]
    fn measured_rms_matches_the_stereo_formula_at_half_and_one_metre() {
        let cfg = DepthNoiseConfig {
            outlier_rate: 0.0,
            ..Default::default()
        };
        let mut noise = DepthNoise::new(cfg, 7);
        let (w, h) = (640, 360);
        for z in [500.0f32, 1000.0] {
            let (iz, ids, spec) = plane(z, w, h);
            let mut out = vec![0u8; w * h * 2];
            noise.apply(&iz, &ids, &spec, w, h, &mut out);
            // Skip the image border: edge marking treats the frame edge as nothing.
            let vals = z16(&out);
            let mut sum2 = 0.0;
            let mut count = 0.0;
            for y in 2..h - 2 {
                for x in 2..w - 2 {
                    let v = vals[y * w + x] as f64;
                    sum2 += (v - z as f64).powi(2);
                    count += 1.0;
                }
            }
            let rms = (sum2 / count).sqrt();
            let want = noise.sigma_mm(z as f64);
            // Quantisation to 1 mm adds 1/12 mm^2 of variance.
            let want_q = (want * want + 1.0 / 12.0).sqrt();
            assert!(
                (rms - want_q).abs() / want_q < 0.10,
                "z {z}: rms {rms:.3} vs formula {want:.3}"
            );
            assert!(
                (rms - want).abs() / want < 0.10,
                "z {z}: rms {rms:.3} vs formula {want:.3}"
            );
        }
        let n = DepthNoise::new(DepthNoiseConfig::default(), 1);
        assert!((n.sigma_mm(500.0) - 1.0).abs() < 1e-9 && (n.sigma_mm(1000.0) - 4.0).abs() < 1e-9);
    }

    #[test]
    fn hole_flying_and_outlier_rates_match_their_settings() {
        let cfg = DepthNoiseConfig {
            edge_hole_rate: 0.4,
            specular_hole_rate: 0.7,
            flying_pixel_rate: 0.25,
            outlier_rate: 0.004,
            edge_band_px: 1,
            ..Default::default()
        };
        let (w, h) = (800, 600);
        // Vertical stripes alternating 600 / 900 mm: many edges. A specular square in the middle.
        let mut iz = vec![0.0f32; w * h];
        let mut spec = vec![0u8; w * h];
        for y in 0..h {
            for x in 0..w {
                let z = if (x / 20) % 2 == 0 { 600.0 } else { 900.0 };
                iz[y * w + x] = 1.0 / z;
                if (200..400).contains(&x) && (200..400).contains(&y) && x % 20 > 2 && x % 20 < 17 {
                    spec[y * w + x] = 1;
                }
            }
        }
        let ids = vec![1u16; w * h];
        let mut noise = DepthNoise::new(cfg.clone(), 11);
        let mut out = vec![0u8; w * h * 2];
        let s = noise.apply(&iz, &ids, &spec, w, h, &mut out);
        let rate = |a: u64, b: u64| a as f64 / b as f64;
        assert!(s.edge_pixels > 10_000 && s.specular_pixels > 10_000, "{s:?}");
        assert!((rate(s.edge_holes, s.edge_pixels) - 0.4).abs() < 0.02, "{s:?}");
        assert!(
            (rate(s.specular_holes, s.specular_pixels) - 0.7).abs() < 0.02,
            "{s:?}"
        );
        assert!(
            (rate(s.flying_pixels, s.edge_pixels - s.edge_holes) - 0.25).abs() < 0.02,
            "{s:?}"
        );
        // Outlier patches land on pixels that kept depth; the share of valid pixels affected
        // is the setting minus the holes' share, within sampling error.
        let valid_out = z16(&out).iter().filter(|v| **v != 0).count() as u64;
        let outlier_share = rate(s.outlier_pixels, valid_out);
        assert!(
            (outlier_share - 0.004).abs() < 0.0012,
            "outliers {outlier_share} {s:?}"
        );
        // Holes are really zero in the output, and flying pixels lie between the two sides.
        let vals = z16(&out);
        let zeros = vals.iter().filter(|v| **v == 0).count() as u64;
        assert_eq!(zeros, s.edge_holes + s.specular_holes);
        let between = vals.iter().filter(|v| **v > 640 && **v < 860).count() as u64;
        assert!(
            between as f64 >= 0.8 * s.flying_pixels as f64,
            "{between} vs {}",
            s.flying_pixels
        );
    }

    #[test]
    fn range_limits_and_disabled_model() {
        let (w, h) = (64, 64);
        let mut noise = DepthNoise::new(DepthNoiseConfig::default(), 3);
        for (z, valid) in [(150.0f32, false), (7000.0, false), (800.0, true)] {
            let (iz, ids, spec) = plane(z, w, h);
            let mut out = vec![0u8; w * h * 2];
            let s = noise.apply(&iz, &ids, &spec, w, h, &mut out);
            let centre = z16(&out)[32 * w + 32];
            assert_eq!(centre != 0, valid, "z {z}: {s:?}");
        }
        let off = DepthNoiseConfig {
            enabled: false,
            ..Default::default()
        };
        let mut clean = DepthNoise::new(off, 3);
        let (iz, ids, spec) = plane(777.0, w, h);
        let mut out = vec![0u8; w * h * 2];
        clean.apply(&iz, &ids, &spec, w, h, &mut out);
        assert!(z16(&out).iter().all(|v| *v == 777));
    }
}
