//! Daylight for the three shooting periods of the paper (morning 7-9 h, noon 11-13 h,
//! afternoon 15-17 h): a sun direction and color, sky ambient, and the camera's exposure.
//! Base frame: x to the right of the row, y away from the robot, z up.

use crate::math::{self, Vec3};
use pepper_config::Lighting;
use rand::Rng;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Light {
    /// Unit vector towards the sun.
    pub sun_dir: Vec3,
    /// Linear sun irradiance per channel (includes intensity).
    pub sun: [f32; 3],
    /// Sky light from above and from the horizon (hemisphere ambient).
    pub sky_top: [f32; 3],
    pub sky_bottom: [f32; 3],
    /// Linear-to-display gain before the gamma curve.
    pub exposure: f32,
    /// Sky colors for the background (display values 0-255) at the zenith and the horizon.
    pub sky_zenith_rgb: [f32; 3],
    pub sky_horizon_rgb: [f32; 3],
}

type Rgb = [f32; 3];
/// A row of [`PRESETS`].
type Preset = (Lighting, [f64; 2], Rgb, f32, Rgb, Rgb, Rgb, Rgb);

/// The nominal light of each period. Columns: the period; sun azimuth (from +x towards +y) and
/// elevation, deg; sun irradiance; exposure; sky light from above and from the horizon; sky
/// colors at the zenith and the horizon (display values 0-255).
#[rustfmt::skip]
const PRESETS: [Preset; 3] = [
    // Low sun from the left and slightly behind the robot: warm, long side light.
    (Lighting::Morning,   [200.0, 22.0], [1.05, 0.88, 0.70], 1.0,  [0.30, 0.34, 0.42], [0.16, 0.16, 0.14], [120.0, 160.0, 215.0], [225.0, 210.0, 195.0]),
    // High, white sun: strong top light, bright highlights on the fruit.
    (Lighting::Noon,      [250.0, 68.0], [1.15, 1.12, 1.05], 0.92, [0.34, 0.38, 0.45], [0.18, 0.18, 0.16], [95.0, 150.0, 225.0],  [200.0, 220.0, 240.0]),
    // Sun from the right and beyond the plants: backlit leaves, warmer and dimmer.
    (Lighting::Afternoon, [35.0, 28.0],  [1.0, 0.82, 0.62],  1.05, [0.28, 0.30, 0.38], [0.15, 0.14, 0.12], [110.0, 145.0, 200.0], [235.0, 205.0, 170.0]),
];

/// The row of [`PRESETS`] that holds a period (a `match`, so a new period cannot go without one).
fn preset_row(period: Lighting) -> usize {
    match period {
        Lighting::Morning => 0,
        Lighting::Noon => 1,
        Lighting::Afternoon => 2,
    }
}

fn sun_vector(azimuth_deg: f64, elevation_deg: f64) -> Vec3 {
    // Azimuth measured from +x towards +y.
    let (a, e) = (azimuth_deg.to_radians(), elevation_deg.to_radians());
    math::normalize([a.cos() * e.cos(), a.sin() * e.cos(), e.sin()])
}

impl Light {
    /// The nominal light of a period.
    pub fn nominal(period: Lighting) -> Self {
        let (_, [azimuth_deg, elevation_deg], sun, exposure, sky_top, sky_bottom, zenith, horizon) =
            PRESETS[preset_row(period)];
        Self {
            sun_dir: sun_vector(azimuth_deg, elevation_deg),
            sun,
            sky_top,
            sky_bottom,
            exposure,
            sky_zenith_rgb: zenith,
            sky_horizon_rgb: horizon,
        }
    }

    /// The period's light with the day-to-day variation of real shooting (sun position a few
    /// degrees off, thin clouds dimming the sun and raising the sky light).
    pub fn varied(period: Lighting, rng: &mut impl Rng) -> Self {
        let mut l = Self::nominal(period);
        let jitter_az: f64 = rng.random_range(-20.0..20.0);
        let jitter_el: f64 = rng.random_range(-6.0..6.0);
        let [x, y, z] = l.sun_dir;
        let az = y.atan2(x).to_degrees() + jitter_az;
        let el = (z.asin().to_degrees() + jitter_el).clamp(8.0, 85.0);
        l.sun_dir = sun_vector(az, el);
        let cloud: f32 = rng.random_range(0.0..0.45);
        for c in 0..3 {
            l.sun[c] *= 1.0 - cloud;
            l.sky_top[c] *= 1.0 + 0.8 * cloud;
        }
        l.exposure *= rng.random_range(0.9..1.12) * (1.0 + 0.5 * cloud);
        l
    }

    /// Display color (0-255, gamma 2.2) of a surface point: Lambert sun plus hemisphere sky,
    /// plus a Blinn-Phong highlight. Returns the color and the highlight's strength before
    /// tone mapping (the depth model turns strong highlights into holes).
    #[inline]
    pub fn shade(
        &self,
        albedo: [f32; 3],
        normal: [f32; 3],
        to_camera: [f32; 3],
        specular: f32,
        shininess: f32,
    ) -> ([f32; 3], f32) {
        let l = [
            self.sun_dir[0] as f32,
            self.sun_dir[1] as f32,
            self.sun_dir[2] as f32,
        ];
        let ndl = (normal[0] * l[0] + normal[1] * l[1] + normal[2] * l[2]).max(0.0);
        let up = 0.5 + 0.5 * normal[2];
        let mut spec = 0.0;
        if specular > 0.0 && ndl > 0.0 {
            let h = [l[0] + to_camera[0], l[1] + to_camera[1], l[2] + to_camera[2]];
            let hn = (h[0] * h[0] + h[1] * h[1] + h[2] * h[2]).sqrt().max(1e-6);
            let ndh = ((normal[0] * h[0] + normal[1] * h[1] + normal[2] * h[2]) / hn).max(0.0);
            spec = specular * ndh.powf(shininess);
        }
        let mut out = [0.0; 3];
        for c in 0..3 {
            let ambient = self.sky_top[c] * up + self.sky_bottom[c] * (1.0 - up);
            let lin = albedo[c] * (ambient + self.sun[c] * ndl) + spec * self.sun[c];
            out[c] = to_display(lin * self.exposure);
        }
        (out, spec)
    }
}

/// Linear to 8-bit display value with a soft shoulder, so highlights saturate gently.
#[inline]
pub fn to_display(lin: f32) -> f32 {
    let x = lin.max(0.0);
    let toned = x / (1.0 + 0.35 * x);
    255.0 * toned.powf(1.0 / 2.2).min(1.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn periods_differ_and_noon_sun_is_highest() {
        let m = Light::nominal(Lighting::Morning);
        let n = Light::nominal(Lighting::Noon);
        let a = Light::nominal(Lighting::Afternoon);
        assert!(n.sun_dir[2] > m.sun_dir[2] && n.sun_dir[2] > a.sun_dir[2]);
        assert!(
            m.sun_dir[0] < 0.0 && a.sun_dir[0] > 0.0,
            "morning from the left, afternoon from the right"
        );
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let v = Light::varied(Lighting::Noon, &mut rng);
        assert!((math::norm(v.sun_dir) - 1.0).abs() < 1e-9);
    }

    #[test]
    fn each_period_reads_its_own_row_of_the_table() {
        for (row, preset) in PRESETS.iter().enumerate() {
            assert_eq!(preset_row(preset.0), row, "{:?}", preset.0);
        }
    }

    #[test]
    fn lit_faces_are_brighter_and_highlights_report_strength() {
        let l = Light::nominal(Lighting::Noon);
        let s = l.sun_dir;
        let towards = [s[0] as f32, s[1] as f32, s[2] as f32];
        let away = [-towards[0], -towards[1], -towards[2]];
        let (lit, spec) = l.shade([0.2, 0.4, 0.1], towards, towards, 0.8, 30.0);
        let (dark, no_spec) = l.shade([0.2, 0.4, 0.1], away, towards, 0.8, 30.0);
        assert!(lit[1] > dark[1] + 30.0);
        assert!(spec > 0.7 && no_spec == 0.0);
        assert!(lit.iter().all(|c| *c <= 255.0));
    }
}
