//! `pepper calibrate collect`: drives the arm through calibration poses and records, for each,
//! the tool pose the controller reports and the board pose the camera measures.
//!
//! The arm is the real driver (`pepper_hwio::fr5::Fr5` over XML-RPC and the state stream), so
//! against the FR5 emulator this exercises the pose conventions on the wire. The board pose
//! comes from the simulator's truth ([`SimulatedCollector::observe`] at the pose the controller
//! reports, with the configured noise): there is no ArUco detector yet, so collecting on the
//! robot is refused (see docs/planning.md).

use crate::hand_eye::Observation;
use crate::hand_eye_sim::{default_base_T_board, SimNoise, SimulatedCollector};
use crate::pose;
use anyhow::Context;
use nalgebra::Isometry3;
use std::path::PathBuf;

/// An arm that can be moved to a tool pose and asked where it is.
pub trait CalibrationArm {
    /// Moves to `base_T_tool` (FR5 pose, mm and degrees); returns the tool pose the controller
    /// reports once the motion is done. `Err` when the pose cannot be reached (IK, fault).
    fn move_to(&mut self, base_T_tool: &[f64; 6]) -> anyhow::Result<[f64; 6]>;
}

/// What a collection produced.
#[derive(Debug, Clone)]
pub struct Collection {
    pub observations: Vec<Observation>,
    /// Candidate poses outside `arm.workspace_min_mm/max_mm` (never sent to the arm).
    pub outside_workspace: usize,
    /// Candidate poses the arm refused (unreachable, fault); the reasons, first few.
    pub refused: Vec<String>,
}

/// Up to this many candidates per wanted pose are tried before giving up.
const CANDIDATES_PER_POSE: usize = 4;

/// Drives `arm` through the collector's poses until `n` were reached; the observation of each is
/// taken at the pose the controller reported. Poses outside the workspace box are skipped
/// without moving.
pub fn collect_with_arm(
    arm: &mut dyn CalibrationArm,
    collector: &SimulatedCollector,
    n: usize,
    workspace_min_mm: [f64; 3],
    workspace_max_mm: [f64; 3],
) -> anyhow::Result<Collection> {
    let mut reached: Vec<Isometry3<f64>> = Vec::new();
    let mut outside_workspace = 0;
    let mut refused = Vec::new();
    for (i, candidate) in collector
        .calibration_poses(n * CANDIDATES_PER_POSE)
        .into_iter()
        .enumerate()
    {
        if reached.len() == n {
            break;
        }
        let t = candidate.translation.vector;
        if (0..3).any(|k| t[k] < workspace_min_mm[k] || t[k] > workspace_max_mm[k]) {
            outside_workspace += 1;
            continue;
        }
        let target = pose::isometry_to_fr5_pose(&candidate);
        match arm.move_to(&target) {
            Ok(reported) => {
                let at = pose::fr5_pose_to_isometry(&reported)
                    .with_context(|| format!("pose {i}: the controller reported {reported:?}"))?;
                eprintln!(
                    "pose {}/{n}: at ({:.1}, {:.1}, {:.1}) mm",
                    reached.len() + 1,
                    reported[0],
                    reported[1],
                    reported[2]
                );
                reached.push(at);
            }
            Err(e) => {
                if refused.len() < 5 {
                    refused.push(format!("pose {i}: {e:#}"));
                }
            }
        }
    }
    if reached.len() < n {
        anyhow::bail!(
            "only {} of {n} poses reached ({outside_workspace} outside the workspace, refused: {})",
            reached.len(),
            refused.join("; ")
        );
    }
    Ok(Collection {
        observations: collector.observe(&reached),
        outside_workspace,
        refused,
    })
}

/// The FR5 over the real driver.
pub struct Fr5CalibrationArm {
    arm: pepper_hwio::fr5::Fr5,
    motion_timeout: std::time::Duration,
    abort: std::sync::atomic::AtomicBool,
}

impl Fr5CalibrationArm {
    /// Connects and prepares the arm (enable, automatic mode, speed override).
    pub fn connect(cfg: &pepper_config::Config, speed_percent: f64) -> anyhow::Result<Self> {
        use pepper_hwio::pick::ArmPort;
        let settings = pepper_hwio::fr5::Fr5Settings::from_config(&cfg.arm);
        let mut arm = pepper_hwio::fr5::Fr5::new(&settings);
        let wait =
            std::time::Duration::from_millis(cfg.arm.link_loss_ms).max(std::time::Duration::from_secs(5));
        if !arm.stream().wait_fresh(wait) {
            anyhow::bail!(
                "FR5 controller {}:{}: no valid state frame within {wait:?}",
                cfg.arm.controller_host,
                cfg.arm.state_port
            );
        }
        arm.prepare(speed_percent)
            .with_context(|| format!("preparing the FR5 at {}", cfg.arm.controller_host))?;
        Ok(Self {
            arm,
            // A calibration move is at most a few hundred mm; generous for a loaded machine.
            motion_timeout: std::time::Duration::from_secs(120),
            abort: std::sync::atomic::AtomicBool::new(false),
        })
    }
}

impl CalibrationArm for Fr5CalibrationArm {
    fn move_to(&mut self, base_T_tool: &[f64; 6]) -> anyhow::Result<[f64; 6]> {
        use pepper_hwio::fr5::MotionEnd;
        use pepper_hwio::pick::ArmPort;
        self.arm.check_ready()?;
        let joints = self.arm.inverse_kin(base_T_tool)?;
        ArmPort::move_j(&mut self.arm, &joints, base_T_tool)?;
        match self.arm.wait_done(self.motion_timeout, &self.abort)? {
            MotionEnd::Done => {}
            other => anyhow::bail!("motion ended {other:?}"),
        }
        Ok(self.arm.tcp_pose()?)
    }
}

/// `pepper calibrate collect --config FILE --out FILE [--poses N] [noise]`
#[derive(Debug, Clone, clap::Args)]
pub struct CollectArgs {
    /// The configuration: the controller (`arm.*`, the emulator on loopback), the workspace,
    /// and the truth of the simulated board observations (`sim.tool_T_camera_true`, the
    /// simulator's camera mount).
    #[arg(long, value_name = "FILE", default_value = pepper_config::DEFAULT_CONFIG_PATH)]
    pub config: PathBuf,
    /// Where to write the observations (the input of `pepper calibrate hand-eye`).
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
    #[arg(long, default_value_t = 12)]
    pub poses: usize,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Speed override for the calibration moves, percent.
    #[arg(long, default_value_t = 30.0)]
    pub speed_percent: f64,
    #[arg(long, default_value_t = 0.0)]
    pub camera_noise_mm: f64,
    #[arg(long, default_value_t = 0.0)]
    pub camera_noise_deg: f64,
}

pub fn run_collect(args: &CollectArgs) -> anyhow::Result<Collection> {
    let cfg = pepper_config::load(&args.config)?;
    if !cfg.arm.controller_is_loopback() {
        anyhow::bail!(
            "arm.controller_host = {:?}: collecting needs the board pose, which only the simulator \
             provides so far (no ArUco detector yet); run it against the FR5 emulator on loopback",
            cfg.arm.controller_host
        );
    }
    if args.poses < 3 {
        anyhow::bail!("--poses must be at least 3; got {}", args.poses);
    }
    for (name, v) in [
        ("--camera-noise-mm", args.camera_noise_mm),
        ("--camera-noise-deg", args.camera_noise_deg),
    ] {
        if !(v.is_finite() && v >= 0.0) {
            anyhow::bail!("{name} must be a finite number >= 0; got {v}");
        }
    }
    if !(args.speed_percent.is_finite() && (1.0..=100.0).contains(&args.speed_percent)) {
        anyhow::bail!("--speed-percent must be 1 to 100; got {}", args.speed_percent);
    }
    let truth = pose::isometry_from_row_major(&cfg.sim.tool_T_camera_true)?;
    let noise = SimNoise {
        camera_translation_mm: args.camera_noise_mm,
        camera_rotation_deg: args.camera_noise_deg,
        ..Default::default()
    };
    let collector = SimulatedCollector::new(truth, default_base_T_board(&cfg)?, noise, args.seed);
    let mut arm = Fr5CalibrationArm::connect(&cfg, args.speed_percent)?;
    let collection = collect_with_arm(
        &mut arm,
        &collector,
        args.poses,
        cfg.arm.workspace_min_mm,
        cfg.arm.workspace_max_mm,
    )?;
    // Back to where picking starts.
    arm.move_to(&cfg.arm.initial_pose)
        .context("returning to arm.initial_pose")?;
    crate::hand_eye::write_observations(&args.out, &collection.observations)?;
    eprintln!(
        "wrote {} observations to {} ({} candidate poses outside the workspace, {} refused); \
         the truth is sim.tool_T_camera_true of {}",
        collection.observations.len(),
        args.out.display(),
        collection.outside_workspace,
        collection.refused.len(),
        args.config.display()
    );
    Ok(collection)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hand_eye::{calibrate, HandEyeMethod, TruthError};

    /// An arm that reaches everything within a radius of its base and reports exactly.
    struct ToyArm {
        reach_mm: f64,
        moves: Vec<[f64; 6]>,
    }

    impl CalibrationArm for ToyArm {
        fn move_to(&mut self, p: &[f64; 6]) -> anyhow::Result<[f64; 6]> {
            if (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() > self.reach_mm {
                anyhow::bail!("IK: unreachable");
            }
            self.moves.push(*p);
            Ok(*p)
        }
    }

    fn collector() -> SimulatedCollector {
        let cfg = pepper_config::Config::default();
        let truth = pose::isometry_from_row_major(&cfg.planning.tool_T_camera).unwrap();
        SimulatedCollector::new(truth, default_base_T_board(&cfg).unwrap(), SimNoise::default(), 5)
    }

    #[test]
    fn collected_poses_stay_in_the_workspace_and_recover_the_truth() {
        let c = collector();
        let mut arm = ToyArm {
            reach_mm: 10_000.0,
            moves: Vec::new(),
        };
        // A box that cuts off part of the candidates.
        let (lo, hi) = ([-400.0, -200.0, 300.0], [700.0, 900.0, 900.0]);
        let got = collect_with_arm(&mut arm, &c, 8, lo, hi).unwrap();
        assert_eq!(got.observations.len(), 8);
        assert_eq!(arm.moves.len(), 8, "nothing outside the box was sent");
        assert!(
            got.outside_workspace > 0,
            "the box should have cut some candidates"
        );
        for m in &arm.moves {
            assert!((0..3).all(|k| m[k] >= lo[k] && m[k] <= hi[k]), "{m:?}");
        }
        let s = calibrate(&got.observations, HandEyeMethod::Park).unwrap();
        let e = TruthError::between(&s.tool_T_camera, &c.true_tool_T_camera);
        // Through FR5 poses (degrees) and back: exact up to rounding.
        assert!(e.translation_mm < 1e-6 && e.rotation_deg < 1e-6, "{e:?}");
    }

    #[test]
    fn too_few_reachable_poses_is_a_clear_error() {
        let mut arm = ToyArm {
            reach_mm: 1.0,
            moves: Vec::new(),
        };
        let e = collect_with_arm(&mut arm, &collector(), 5, [-1e4; 3], [1e4; 3])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("only 0 of 5 poses reached") && e.contains("unreachable"),
            "{e}"
        );
    }

    #[test]
    fn a_real_controller_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let cfg = dir.path().join("c.toml");
        std::fs::write(&cfg, "[arm]\ncontroller_host = \"192.168.58.2\"\n").unwrap();
        let args = CollectArgs {
            config: cfg,
            out: dir.path().join("o.json"),
            poses: 5,
            seed: 1,
            speed_percent: 30.0,
            camera_noise_mm: 0.0,
            camera_noise_deg: 0.0,
        };
        let e = run_collect(&args).unwrap_err().to_string();
        assert!(e.contains("ArUco"), "{e}");
    }
}
