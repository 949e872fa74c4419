//! A simulated calibration collector: given the true `tool_T_camera`, a board pose and noise,
//! it plans arm poses that look at the board and produces the observations a real collector
//! would record (the tool pose the arm reports, the board pose the camera measures), so the
//! whole calibration loop can be run and checked against the truth without hardware.

use crate::hand_eye::Observation;
use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::PathBuf;

/// Standard deviations of the measurement noise (per axis for translations; the rotation
/// noise is a rotation vector with this deviation per component).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SimNoise {
    /// Error of the tool pose the controller reports, mm.
    pub arm_translation_mm: f64,
    pub arm_rotation_deg: f64,
    /// Error of the board pose estimated from the image, mm.
    pub camera_translation_mm: f64,
    pub camera_rotation_deg: f64,
}

/// The simulated setup.
#[derive(Debug, Clone)]
pub struct SimulatedCollector {
    pub true_tool_T_camera: Isometry3<f64>,
    pub base_T_board: Isometry3<f64>,
    pub noise: SimNoise,
    pub seed: u64,
    /// Camera-to-board distances, mm.
    pub distance_mm: (f64, f64),
    /// Largest angle between the viewing direction and the board normal.
    pub max_tilt_deg: f64,
    /// Largest roll about the viewing direction.
    pub max_roll_deg: f64,
}

fn gaussian(rng: &mut ChaCha8Rng, sigma: f64) -> f64 {
    if sigma == 0.0 {
        return 0.0;
    }
    // Box-Muller; 1 - u keeps the logarithm finite.
    let u1: f64 = 1.0 - rng.random::<f64>();
    let u2: f64 = rng.random::<f64>();
    sigma * (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

fn perturbation(rng: &mut ChaCha8Rng, translation_mm: f64, rotation_deg: f64) -> Isometry3<f64> {
    let t = Vector3::new(
        gaussian(rng, translation_mm),
        gaussian(rng, translation_mm),
        gaussian(rng, translation_mm),
    );
    let r = Vector3::new(
        gaussian(rng, rotation_deg),
        gaussian(rng, rotation_deg),
        gaussian(rng, rotation_deg),
    ) * (std::f64::consts::PI / 180.0);
    Isometry3::from_parts(Translation3::from(t), UnitQuaternion::from_scaled_axis(r))
}

/// A camera pose at `eye` whose Z axis points at `target`, rolled about that axis.
fn look_at(eye: &Point3<f64>, target: &Point3<f64>, roll_rad: f64) -> Isometry3<f64> {
    let z = (target - eye).normalize();
    // Any helper not parallel to z gives some x; the roll then makes it arbitrary anyway.
    let helper = if z.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let y = z.cross(&helper).normalize();
    let x = y.cross(&z);
    let r = Rotation3::from_basis_unchecked(&[x, y, z])
        * Rotation3::from_axis_angle(&Vector3::z_axis(), roll_rad);
    Isometry3::from_parts(
        Translation3::from(eye.coords),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

impl SimulatedCollector {
    pub fn new(
        true_tool_T_camera: Isometry3<f64>,
        base_T_board: Isometry3<f64>,
        noise: SimNoise,
        seed: u64,
    ) -> Self {
        Self {
            true_tool_T_camera,
            base_T_board,
            noise,
            seed,
            distance_mm: (350.0, 550.0),
            max_tilt_deg: 35.0,
            max_roll_deg: 40.0,
        }
    }

    /// Tool poses (`base_T_tool`) from which the camera sees the board from varied directions.
    pub fn calibration_poses(&self, n: usize) -> Vec<Isometry3<f64>> {
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        let camera_T_tool = self.true_tool_T_camera.inverse();
        (0..n)
            .map(|_| {
                let tilt = rng.random_range(0.0..self.max_tilt_deg).to_radians();
                let azimuth = rng.random_range(0.0..std::f64::consts::TAU);
                let d = rng.random_range(self.distance_mm.0..self.distance_mm.1);
                // Viewing direction in the board frame: within the cone around the board +Z.
                let dir = Vector3::new(tilt.sin() * azimuth.cos(), tilt.sin() * azimuth.sin(), tilt.cos());
                let eye_board = Point3::from(dir * d);
                // Aim near the board centre, not always exactly at it.
                let aim_board =
                    Point3::new(rng.random_range(-30.0..30.0), rng.random_range(-30.0..30.0), 0.0);
                let roll = rng
                    .random_range(-self.max_roll_deg..self.max_roll_deg)
                    .to_radians();
                let board_T_camera = look_at(&eye_board, &aim_board, roll);
                self.base_T_board * board_T_camera * camera_T_tool
            })
            .collect()
    }

    /// What the arm reports and the camera measures at each commanded tool pose.
    pub fn observe(&self, commanded_base_T_tool: &[Isometry3<f64>]) -> Vec<Observation> {
        // Noise from its own stream, so the same poses can be observed with other noise.
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed ^ 0x9E37_79B9_7F4A_7C15);
        commanded_base_T_tool
            .iter()
            .map(|base_T_tool| {
                let base_T_camera = base_T_tool * self.true_tool_T_camera;
                let camera_T_target = base_T_camera.inverse() * self.base_T_board;
                let arm = perturbation(
                    &mut rng,
                    self.noise.arm_translation_mm,
                    self.noise.arm_rotation_deg,
                );
                let cam = perturbation(
                    &mut rng,
                    self.noise.camera_translation_mm,
                    self.noise.camera_rotation_deg,
                );
                Observation {
                    base_T_tool: base_T_tool * arm,
                    camera_T_target: camera_T_target * cam,
                }
            })
            .collect()
    }

    /// Poses and observations in one go.
    pub fn collect(&self, n: usize) -> Vec<Observation> {
        self.observe(&self.calibration_poses(n))
    }
}

/// A board 450 mm in front of the camera at the default initial pose, facing it.
pub fn default_base_T_board(cfg: &pepper_config::Config) -> anyhow::Result<Isometry3<f64>> {
    let home = crate::pose::fr5_pose_to_isometry(&cfg.arm.initial_pose)?;
    let tool_T_camera = crate::pose::isometry_from_row_major(&cfg.sim.tool_T_camera_true)?;
    let base_T_camera = home * tool_T_camera;
    // Board frame: origin on the optical axis, Z towards the camera, X along the camera's X.
    let camera_T_board = Isometry3::from_parts(
        Translation3::new(0.0, 0.0, 450.0),
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
    );
    Ok(base_T_camera * camera_T_board)
}

/// `pepper calibrate simulate`: writes simulated observations for `pepper calibrate hand-eye`.
/// The truth is `sim.tool_T_camera_true` of the configuration (the simulator's camera mount).
#[derive(Debug, Clone, clap::Args)]
pub struct CalibrateSimArgs {
    /// Where to write the observations (OpenCV names, metres).
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
    /// The configuration whose `sim.tool_T_camera_true` is the truth (default: built-in).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    #[arg(long, default_value_t = 15)]
    pub poses: usize,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    #[arg(long, default_value_t = 0.0)]
    pub arm_noise_mm: f64,
    #[arg(long, default_value_t = 0.0)]
    pub arm_noise_deg: f64,
    #[arg(long, default_value_t = 0.0)]
    pub camera_noise_mm: f64,
    #[arg(long, default_value_t = 0.0)]
    pub camera_noise_deg: f64,
}

pub fn run_calibrate_sim(args: &CalibrateSimArgs) -> anyhow::Result<()> {
    let cfg = match &args.config {
        Some(p) => pepper_config::load(p)?,
        None => pepper_config::Config::default(),
    };
    let noise = SimNoise {
        arm_translation_mm: args.arm_noise_mm,
        arm_rotation_deg: args.arm_noise_deg,
        camera_translation_mm: args.camera_noise_mm,
        camera_rotation_deg: args.camera_noise_deg,
    };
    for (name, v) in [
        ("--arm-noise-mm", noise.arm_translation_mm),
        ("--arm-noise-deg", noise.arm_rotation_deg),
        ("--camera-noise-mm", noise.camera_translation_mm),
        ("--camera-noise-deg", noise.camera_rotation_deg),
    ] {
        if !(v.is_finite() && v >= 0.0) {
            anyhow::bail!("{name} must be a finite number >= 0; got {v}");
        }
    }
    let truth = crate::pose::isometry_from_row_major(&cfg.sim.tool_T_camera_true)?;
    let collector = SimulatedCollector::new(truth, default_base_T_board(&cfg)?, noise, args.seed);
    let obs = collector.collect(args.poses);
    crate::hand_eye::write_observations(&args.out, &obs)?;
    eprintln!(
        "wrote {} simulated observations to {} (truth: sim.tool_T_camera_true)",
        obs.len(),
        args.out.display()
    );
    Ok(())
}
