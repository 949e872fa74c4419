//! Light breeze: every swaying thing (a fruit on its peduncle, a leaf on its petiole) follows a
//! slow, smooth displacement of a few millimetres, a deterministic function of world time so
//! that two processes built from the same seed see the same field. Optional gusts multiply the
//! amplitude for a second or two at random moments.

use crate::math::Vec3;
use std::f64::consts::TAU;

/// Wind parameters of the field.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Wind {
    /// Peak displacement of a fruit's junction (leaves swing somewhat more, see `gain`).
    pub amplitude_mm: f64,
    pub gusts: bool,
    pub seed: u64,
}

/// Random phases and frequencies of one swaying thing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Channel {
    /// Main sway direction (unit, mostly horizontal) and a secondary one.
    pub dir_a: Vec3,
    pub dir_b: Vec3,
    pub freq_hz: [f64; 3],
    pub phase: [f64; 3],
}

/// A cheap 64-bit mix (SplitMix64 finaliser), for deterministic per-window randomness.
pub fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

fn unit(h: u64) -> f64 {
    (h >> 11) as f64 / (1u64 << 53) as f64
}

/// Length of the windows in which at most one gust starts.
const GUST_WINDOW_S: f64 = 8.0;

impl Wind {
    /// Amplitude multiplier at time `t`: 1 in calm air, up to about 4 during a gust.
    pub fn gust_gain(&self, t: f64) -> f64 {
        if !self.gusts {
            return 1.0;
        }
        let mut gain: f64 = 1.0;
        let w = (t / GUST_WINDOW_S).floor() as i64;
        // A gust that started in the previous window may still be blowing.
        for k in [w - 1, w] {
            let h = mix64(self.seed ^ (k as u64).wrapping_mul(0xA24B_AED4_963E_E407));
            if unit(h) < 0.35 {
                continue; // no gust in this window
            }
            let start = k as f64 * GUST_WINDOW_S + unit(mix64(h)) * GUST_WINDOW_S;
            let duration = 1.0 + 2.0 * unit(mix64(h ^ 1));
            let strength = 2.0 + 2.0 * unit(mix64(h ^ 2));
            let x = (t - start) / duration;
            if (0.0..1.0).contains(&x) {
                let envelope = 0.5 - 0.5 * (std::f64::consts::TAU * x).cos();
                gain = gain.max(1.0 + (strength - 1.0) * envelope);
            }
        }
        gain
    }

    /// Displacement (mm, base frame) of a thing on `channel` at time `t`, before its gain.
    pub fn displacement(&self, channel: &Channel, t: f64) -> Vec3 {
        if self.amplitude_mm == 0.0 {
            return [0.0; 3];
        }
        let g = self.gust_gain(t) * self.amplitude_mm;
        let s = |i: usize| (std::f64::consts::TAU * channel.freq_hz[i] * t + channel.phase[i]).sin();
        let a = g * (0.7 * s(0) + 0.3 * s(1));
        let b = g * 0.35 * s(2);
        [
            channel.dir_a[0] * a + channel.dir_b[0] * b,
            channel.dir_a[1] * a + channel.dir_b[1] * b,
            channel.dir_a[2] * a + channel.dir_b[2] * b,
        ]
    }
}

impl Channel {
    /// A channel from random numbers in [0, 1): slow sway (0.25-1.2 Hz), mostly along the row
    /// (base x) with some motion towards and away from the camera.
    pub fn from_unit_randoms(r: [f64; 7]) -> Self {
        let yaw = (r[0] - 0.5) * 1.2; // within about +-35 deg of the row direction
        let dir_a = [yaw.cos(), yaw.sin(), 0.0];
        let dir_b = [-yaw.sin() * 0.8, yaw.cos() * 0.8, 0.6];
        let n = (dir_b[0] * dir_b[0] + dir_b[1] * dir_b[1] + dir_b[2] * dir_b[2]).sqrt();
        Self {
            dir_a,
            dir_b: [dir_b[0] / n, dir_b[1] / n, dir_b[2] / n],
            freq_hz: [0.25 + 0.35 * r[1], 0.6 + 0.6 * r[2], 0.3 + 0.5 * r[3]],
            phase: [r[4] * TAU, r[5] * TAU, r[6] * TAU],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chan() -> Channel {
        Channel::from_unit_randoms([0.3, 0.5, 0.2, 0.7, 0.1, 0.9, 0.4])
    }

    #[test]
    fn sway_is_a_few_mm_and_slow() {
        let w = Wind {
            amplitude_mm: 3.0,
            gusts: false,
            seed: 1,
        };
        let c = chan();
        let mut peak: f64 = 0.0;
        let mut max_step: f64 = 0.0;
        let mut prev = w.displacement(&c, 0.0);
        for i in 1..3000 {
            let d = w.displacement(&c, i as f64 / 30.0);
            let m = crate::math::norm(d);
            peak = peak.max(m);
            max_step = max_step.max(crate::math::norm(crate::math::sub(d, prev)));
            prev = d;
        }
        assert!(peak > 1.5 && peak <= 3.0 * 1.07, "peak {peak}");
        // Slow: well under a millimetre between frames at 30 FPS.
        assert!(max_step < 0.8, "step {max_step}");
        let calm = Wind {
            amplitude_mm: 0.0,
            ..w
        };
        assert_eq!(calm.displacement(&c, 5.0), [0.0; 3]);
    }

    #[test]
    fn gusts_come_and_go_deterministically() {
        let w = Wind {
            amplitude_mm: 3.0,
            gusts: true,
            seed: 42,
        };
        let gains: Vec<f64> = (0..2400).map(|i| w.gust_gain(i as f64 * 0.05)).collect();
        let gusty = gains.iter().filter(|g| **g > 1.5).count();
        assert!(gusty > 0, "some gusts in two minutes");
        assert!(gusty < gains.len() / 2, "mostly calm");
        assert!(gains.iter().all(|g| *g >= 1.0 && *g <= 4.0));
        let again: Vec<f64> = (0..2400).map(|i| w.gust_gain(i as f64 * 0.05)).collect();
        assert_eq!(gains, again);
    }
}
