//! Constant-velocity Kalman filter of a box center (paper 2.4.2, Eqs. 7-17).
//!
//! State `[x, y, vx, vy]` in pixels and pixels per time unit; the time unit is whatever the
//! caller measures `dt` in. The tracker uses frames (`dt = 1` between consecutive frames), which
//! is the unit the paper's `Q = 0.01 I4` and `P0 = diag(10, 10, 1000, 1000)` make sense in.

use nalgebra::{Matrix2, Matrix2x4, Matrix4, Matrix4x2, Vector2, Vector4};

/// The observation matrix H of Eq. 10: the filter observes the center, not the velocity.
pub fn observation_matrix() -> Matrix2x4<f64> {
    Matrix2x4::new(
        1.0, 0.0, 0.0, 0.0, //
        0.0, 1.0, 0.0, 0.0,
    )
}

/// The transition matrix F of Eq. 10 for a step of `dt`.
pub fn transition_matrix(dt: f64) -> Matrix4<f64> {
    Matrix4::new(
        1.0, 0.0, dt, 0.0, //
        0.0, 1.0, 0.0, dt, //
        0.0, 0.0, 1.0, 0.0, //
        0.0, 0.0, 0.0, 1.0,
    )
}

/// Filter of one track's center.
#[derive(Debug, Clone, PartialEq)]
pub struct CenterKalman {
    /// Posterior (after `update`) or prior (after `predict`) state.
    pub x: Vector4<f64>,
    /// Its covariance.
    pub p: Matrix4<f64>,
}

/// The innovation of one measurement against the current (predicted) state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Innovation {
    /// `y = z - H x`.
    pub y: Vector2<f64>,
    /// `S = H P H^T + R`.
    pub s: Matrix2<f64>,
}

impl CenterKalman {
    /// Eq. 16-17: the first detection's center with zero velocity, `P0 = diag(p0_pos, p0_pos,
    /// p0_vel, p0_vel)`.
    pub fn new(center_px: [f64; 2], p0_position: f64, p0_velocity: f64) -> Self {
        Self {
            x: Vector4::new(center_px[0], center_px[1], 0.0, 0.0),
            p: Matrix4::from_diagonal(&Vector4::new(p0_position, p0_position, p0_velocity, p0_velocity)),
        }
    }

    pub fn center_px(&self) -> [f64; 2] {
        [self.x[0], self.x[1]]
    }

    pub fn velocity(&self) -> [f64; 2] {
        [self.x[2], self.x[3]]
    }

    /// Eqs. 11-12: `x = F x`, `P = F P F^T + Q`.
    pub fn predict(&mut self, dt: f64, q: &Matrix4<f64>) {
        let f = transition_matrix(dt);
        self.x = f * self.x;
        self.p = f * self.p * f.transpose() + q;
    }

    /// The innovation of measurement `z` with measurement noise `r`.
    pub fn innovation(&self, z: [f64; 2], r: &Matrix2<f64>) -> Innovation {
        let h = observation_matrix();
        let y = Vector2::new(z[0], z[1]) - h * self.x;
        let s = h * self.p * h.transpose() + r;
        Innovation { y, s }
    }

    /// The predicted center's covariance projected to the measurement space plus `r`, inverted;
    /// `None` when singular (only possible with a degenerate `r`).
    pub fn innovation_inverse(&self, r: &Matrix2<f64>) -> Option<Matrix2<f64>> {
        let h = observation_matrix();
        (h * self.p * h.transpose() + r).try_inverse()
    }

    /// Eq. 5: the squared Mahalanobis distance `y^T S^-1 y` of `z`; infinite when `S` is singular.
    pub fn mahalanobis_sq(&self, z: [f64; 2], r: &Matrix2<f64>) -> f64 {
        let inn = self.innovation(z, r);
        match inn.s.try_inverse() {
            Some(s_inv) => (inn.y.transpose() * s_inv * inn.y)[(0, 0)],
            None => f64::INFINITY,
        }
    }

    /// Eqs. 13-15. The covariance uses the Joseph form `(I-KH) P (I-KH)^T + K R K^T`, equal to
    /// Eq. 15 for the optimal gain but symmetric and positive definite under rounding, which
    /// matters for tracks that live for hours. Returns false (state unchanged) when `S` is
    /// singular.
    pub fn update(&mut self, z: [f64; 2], r: &Matrix2<f64>) -> bool {
        let h = observation_matrix();
        let inn = self.innovation(z, r);
        let Some(s_inv) = inn.s.try_inverse() else {
            return false;
        };
        let k: Matrix4x2<f64> = self.p * h.transpose() * s_inv;
        self.x += k * inn.y;
        let i_kh = Matrix4::identity() - k * h;
        self.p = i_kh * self.p * i_kh.transpose() + k * r * k.transpose();
        true
    }
}

/// Squared Mahalanobis distance with a precomputed `S^-1` (the association loop's hot path).
pub fn mahalanobis_sq_with(s_inv: &Matrix2<f64>, predicted_center: [f64; 2], z: [f64; 2]) -> f64 {
    let dx = z[0] - predicted_center[0];
    let dy = z[1] - predicted_center[1];
    dx * (s_inv[(0, 0)] * dx + s_inv[(0, 1)] * dy) + dy * (s_inv[(1, 0)] * dx + s_inv[(1, 1)] * dy)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn paper_q() -> Matrix4<f64> {
        Matrix4::identity() * 0.01
    }
    fn paper_r() -> Matrix2<f64> {
        Matrix2::identity()
    }

    #[test]
    fn initial_state_is_first_detection_with_zero_velocity() {
        let k = CenterKalman::new([100.0, 50.0], 10.0, 1000.0);
        assert_eq!(k.x, Vector4::new(100.0, 50.0, 0.0, 0.0));
        assert_eq!(
            k.p,
            Matrix4::from_diagonal(&Vector4::new(10.0, 10.0, 1000.0, 1000.0))
        );
    }

    #[test]
    fn predict_moves_by_velocity_times_dt_and_grows_covariance() {
        let mut k = CenterKalman::new([0.0, 0.0], 10.0, 1000.0);
        k.x[2] = 3.0;
        k.x[3] = -2.0;
        k.predict(2.0, &paper_q());
        assert_eq!(k.center_px(), [6.0, -4.0]);
        // P = F P0 F^T + Q: position variance gains dt^2 * velocity variance.
        assert!((k.p[(0, 0)] - (10.0 + 4.0 * 1000.0 + 0.01)).abs() < 1e-9);
        assert!((k.p[(0, 2)] - 2000.0).abs() < 1e-9);
        assert!((k.p[(2, 2)] - 1000.01).abs() < 1e-9);
    }

    #[test]
    fn update_pulls_towards_measurement_by_gain() {
        let mut k = CenterKalman::new([0.0, 0.0], 10.0, 1000.0);
        // Scalar check on x: gain = P / (P + R) = 10 / 11 without a predict.
        assert!(k.update([11.0, 0.0], &paper_r()));
        assert!((k.x[0] - 10.0).abs() < 1e-9, "{}", k.x[0]);
        assert!((k.p[(0, 0)] - 10.0 / 11.0).abs() < 1e-9);
        assert_eq!(k.x[1], 0.0);
    }

    #[test]
    fn converges_to_constant_velocity_and_smooths_noise() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let (vx, vy) = (2.0, -1.0);
        let truth = |t: f64| [100.0 + vx * t, 200.0 + vy * t];
        let mut k = CenterKalman::new(truth(0.0), 10.0, 1000.0);
        let mut err_obs = 0.0;
        let mut err_kf = 0.0;
        for t in 1..300 {
            let t = t as f64;
            k.predict(1.0, &paper_q());
            let g = truth(t);
            let z = [
                g[0] + rng.random_range(-2.0..2.0),
                g[1] + rng.random_range(-2.0..2.0),
            ];
            k.update(z, &paper_r());
            if t > 50.0 {
                err_obs += (z[0] - g[0]).powi(2);
                err_kf += (k.x[0] - g[0]).powi(2);
            }
        }
        assert!(
            (k.x[2] - vx).abs() < 0.3 && (k.x[3] - vy).abs() < 0.3,
            "{:?}",
            k.x
        );
        assert!(err_kf < 0.5 * err_obs, "filtered {err_kf} vs observed {err_obs}");
    }

    #[test]
    fn mahalanobis_matches_closed_form_and_fast_path() {
        let mut k = CenterKalman::new([0.0, 0.0], 10.0, 1000.0);
        k.predict(1.0, &paper_q());
        let r = paper_r();
        // S is diagonal here: p(0,0) + 1 on both axes.
        let s = k.p[(0, 0)] + 1.0;
        let z = [30.0, -40.0];
        let d2 = k.mahalanobis_sq(z, &r);
        assert!((d2 - (900.0 + 1600.0) / s).abs() < 1e-9);
        let s_inv = k.innovation_inverse(&r).expect("invertible");
        assert!((mahalanobis_sq_with(&s_inv, k.center_px(), z) - d2).abs() < 1e-9);
    }

    #[test]
    fn covariance_stays_symmetric_positive_definite() {
        let mut k = CenterKalman::new([0.0, 0.0], 10.0, 1000.0);
        for i in 0..10_000 {
            k.predict(1.0, &paper_q());
            k.update([i as f64 * 0.5, 0.0], &paper_r());
        }
        assert!((k.p - k.p.transpose()).abs().max() < 1e-9);
        assert!(k.p.cholesky().is_some());
    }

    #[test]
    fn singular_noise_is_refused_not_propagated() {
        let mut k = CenterKalman::new([0.0, 0.0], 0.0, 0.0);
        let zero = Matrix2::zeros();
        assert!(!k.update([1.0, 1.0], &zero));
        assert_eq!(k.center_px(), [0.0, 0.0]);
        assert_eq!(k.mahalanobis_sq([1.0, 1.0], &zero), f64::INFINITY);
    }
}
