//! Eye-in-hand calibration (paper 2.5): solve `A X = X B` for `X = tool_T_camera`.
//!
//! Input conventions and names are OpenCV's `calibrateHandEye`: per pose, `R_gripper2base`,
//! `t_gripper2base` (the tool pose in the base frame, `base_T_tool`) and `R_target2cam`,
//! `t_target2cam` (the board pose in the camera frame, `camera_T_target`); translations in
//! metres. The result `R_cam2gripper`, `t_cam2gripper` is `tool_T_camera`.
//!
//! For every pair of poses `i < j`: `A = base_T_tool_j^-1 * base_T_tool_i` (tool motion),
//! `B = camera_T_target_j * camera_T_target_i^-1` (camera motion), and `A X = X B` because the
//! board stays put in the base frame. All pairs are used, not only consecutive ones, so that
//! the result does not depend on the order of the poses.
//!
//! Rotation by one of three methods; translation for all of them by linear least squares on
//! `(R_A - I) t_X = R_X t_B - t_A`:
//! - Tsai-Lenz (1989): modified Rodrigues vectors, `skew(P_A + P_B) P_X' = P_B - P_A`. Unstable
//!   when the rotation of X is near 180 degrees (not the case for a camera beside the tool).
//! - Park-Martin (1994): log-map axis vectors `alpha = R_X beta`; `R_X` is the orthogonal
//!   Procrustes solution of `M = sum beta alpha^T`, computed by SVD with a determinant
//!   correction (equal to their `(M^T M)^-1/2 M^T` when `M` has full rank, and defined also for
//!   motions about only two distinct axes).
//! - Horaud-Dornaika (1995), the linear quaternion form: `q_A q_X = q_X q_B`, so `q_X` is the
//!   eigenvector of the smallest eigenvalue of `sum (L(q_A) - R(q_B))^T (L(q_A) - R(q_B))`.

use crate::pose::{self, orthonormality_deviation, ORTHONORMAL_TOLERANCE};
use nalgebra::{
    Isometry3, Matrix3, Matrix4, Quaternion, Rotation3, Translation3, UnitQuaternion, Vector3, Vector4,
};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Fewest pose pairs (observations) accepted.
pub const MIN_POSES: usize = 3;
/// A motion whose rotation is smaller than this has no usable axis.
pub const MIN_MOTION_ROTATION_DEG: f64 = 2.0;
/// The rotation axes of the motions must spread at least this much (else they are parallel).
pub const MIN_AXIS_SEPARATION_DEG: f64 = 5.0;

/// A solver.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum HandEyeMethod {
    Tsai,
    Park,
    Horaud,
}

impl HandEyeMethod {
    pub const ALL: [HandEyeMethod; 3] = [HandEyeMethod::Tsai, HandEyeMethod::Park, HandEyeMethod::Horaud];

    pub fn as_str(self) -> &'static str {
        match self {
            HandEyeMethod::Tsai => "tsai",
            HandEyeMethod::Park => "park",
            HandEyeMethod::Horaud => "horaud",
        }
    }
}

/// Why calibration cannot run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum HandEyeError {
    #[error("{found} poses given; hand-eye calibration needs at least {MIN_POSES}")]
    TooFewPoses { found: usize },
    #[error("pose {index}: {field} is not a rotation: {why}")]
    NotARotation {
        index: usize,
        field: &'static str,
        why: String,
    },
    #[error("pose {index}: {field} contains a non-finite number")]
    NonFinite { index: usize, field: &'static str },
    #[error(
        "degenerate motions: {why}; rotate the tool about at least two clearly different axes \
         (more than {MIN_AXIS_SEPARATION_DEG} degrees apart, each motion over {MIN_MOTION_ROTATION_DEG} degrees)"
    )]
    Degenerate { why: String },
    #[error("the {method} solver found no solution: {why}")]
    NoSolution { method: &'static str, why: String },
}

/// One observation: the tool pose and the board pose in the camera, mm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation {
    pub base_T_tool: Isometry3<f64>,
    pub camera_T_target: Isometry3<f64>,
}

/// A 3-vector as OpenCV writes it: `[x, y, z]` or a column `[[x], [y], [z]]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Vec3Json {
    Flat([f64; 3]),
    Column([[f64; 1]; 3]),
}

impl Vec3Json {
    pub fn get(&self) -> [f64; 3] {
        match self {
            Vec3Json::Flat(v) => *v,
            Vec3Json::Column(c) => [c[0][0], c[1][0], c[2][0]],
        }
    }
}

/// One pose pair in OpenCV's names; translations in metres.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PosePairJson {
    #[serde(rename = "R_gripper2base")]
    pub r_gripper2base: [[f64; 3]; 3],
    #[serde(rename = "t_gripper2base")]
    pub t_gripper2base: Vec3Json,
    #[serde(rename = "R_target2cam")]
    pub r_target2cam: [[f64; 3]; 3],
    #[serde(rename = "t_target2cam")]
    pub t_target2cam: Vec3Json,
}

/// The input file: a list of pose pairs, or an object holding it under `poses`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(untagged)]
pub enum HandEyeInputJson {
    List(Vec<PosePairJson>),
    Object { poses: Vec<PosePairJson> },
}

impl HandEyeInputJson {
    pub fn poses(&self) -> &[PosePairJson] {
        match self {
            HandEyeInputJson::List(p) => p,
            HandEyeInputJson::Object { poses } => poses,
        }
    }
}

/// Residual statistics.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Residuals {
    /// Motion pairs the residuals are taken over.
    pub pairs: usize,
    /// `A X` against `X B`, rotation, degrees.
    pub rotation_deg_rms: f64,
    pub rotation_deg_max: f64,
    /// `A X` against `X B`, translation, mm.
    pub translation_mm_rms: f64,
    pub translation_mm_max: f64,
    /// The board pose in the base frame from each observation (`base_T_tool X camera_T_target`)
    /// against their mean: how well the poses agree in the frame that matters for picking.
    pub board_spread_mm_rms: f64,
    pub board_spread_mm_max: f64,
    pub board_spread_deg_max: f64,
}

/// A calibration result.
#[derive(Debug, Clone, PartialEq)]
pub struct HandEyeSolution {
    pub method: HandEyeMethod,
    /// mm.
    pub tool_T_camera: Isometry3<f64>,
    pub residuals: Residuals,
}

/// The output file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HandEyeOutputJson {
    pub method: HandEyeMethod,
    pub poses: usize,
    #[serde(rename = "R_cam2gripper")]
    pub r_cam2gripper: [[f64; 3]; 3],
    /// Metres.
    #[serde(rename = "t_cam2gripper")]
    pub t_cam2gripper: [f64; 3],
    /// The same, row-major 4x4 in mm: the value for `planning.tool_T_camera`.
    #[serde(rename = "tool_T_camera")]
    pub tool_T_camera: [f64; 16],
    pub residuals: Residuals,
    /// With `--truth-config`: the distance of the result from the known transform.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error_vs_truth: Option<TruthError>,
}

/// How far a calibration is from the true `tool_T_camera` (simulated runs, where it is known).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TruthError {
    pub translation_mm: f64,
    pub rotation_deg: f64,
}

impl TruthError {
    pub fn between(x: &Isometry3<f64>, truth: &Isometry3<f64>) -> Self {
        Self {
            translation_mm: (x.translation.vector - truth.translation.vector).norm(),
            rotation_deg: x.rotation.angle_to(&truth.rotation).to_degrees(),
        }
    }
}

fn rows(m: &Matrix3<f64>) -> [[f64; 3]; 3] {
    [
        [m[(0, 0)], m[(0, 1)], m[(0, 2)]],
        [m[(1, 0)], m[(1, 1)], m[(1, 2)]],
        [m[(2, 0)], m[(2, 1)], m[(2, 2)]],
    ]
}

fn from_rows(r: &[[f64; 3]; 3]) -> Matrix3<f64> {
    Matrix3::new(
        r[0][0], r[0][1], r[0][2], r[1][0], r[1][1], r[1][2], r[2][0], r[2][1], r[2][2],
    )
}

fn checked_rotation(
    index: usize,
    field: &'static str,
    r: &[[f64; 3]; 3],
) -> Result<Rotation3<f64>, HandEyeError> {
    let m = from_rows(r);
    if m.iter().any(|v| !v.is_finite()) {
        return Err(HandEyeError::NonFinite { index, field });
    }
    let deviation = orthonormality_deviation(&m);
    if deviation > ORTHONORMAL_TOLERANCE {
        return Err(HandEyeError::NotARotation {
            index,
            field,
            why: format!("|R^T R - I| = {deviation:.2e}, allowed {ORTHONORMAL_TOLERANCE:.0e}"),
        });
    }
    pose::rotation_from_matrix(&m).map_err(|e| HandEyeError::NotARotation {
        index,
        field,
        why: e.to_string(),
    })
}

fn checked_translation_m(
    index: usize,
    field: &'static str,
    t: &Vec3Json,
) -> Result<Vector3<f64>, HandEyeError> {
    let t = t.get();
    if t.iter().any(|v| !v.is_finite()) {
        return Err(HandEyeError::NonFinite { index, field });
    }
    Ok(Vector3::new(t[0], t[1], t[2]))
}

/// Observations (mm) from OpenCV-style pose pairs (m), validated.
pub fn observations_from_json(poses: &[PosePairJson]) -> Result<Vec<Observation>, HandEyeError> {
    poses
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let rg = checked_rotation(i, "R_gripper2base", &p.r_gripper2base)?;
            let tg = checked_translation_m(i, "t_gripper2base", &p.t_gripper2base)? * 1000.0;
            let rc = checked_rotation(i, "R_target2cam", &p.r_target2cam)?;
            let tc = checked_translation_m(i, "t_target2cam", &p.t_target2cam)? * 1000.0;
            Ok(Observation {
                base_T_tool: Isometry3::from_parts(
                    Translation3::from(tg),
                    UnitQuaternion::from_rotation_matrix(&rg),
                ),
                camera_T_target: Isometry3::from_parts(
                    Translation3::from(tc),
                    UnitQuaternion::from_rotation_matrix(&rc),
                ),
            })
        })
        .collect()
}

/// OpenCV-style pose pairs (m) of observations (mm).
pub fn observations_to_json(obs: &[Observation]) -> Vec<PosePairJson> {
    obs.iter()
        .map(|o| PosePairJson {
            r_gripper2base: rows(o.base_T_tool.rotation.to_rotation_matrix().matrix()),
            t_gripper2base: Vec3Json::Flat((o.base_T_tool.translation.vector / 1000.0).into()),
            r_target2cam: rows(o.camera_T_target.rotation.to_rotation_matrix().matrix()),
            t_target2cam: Vec3Json::Flat((o.camera_T_target.translation.vector / 1000.0).into()),
        })
        .collect()
}

/// Writes observations as the OpenCV-style input file of `pepper calibrate hand-eye`.
pub fn write_observations(path: &Path, obs: &[Observation]) -> anyhow::Result<()> {
    use anyhow::Context;
    let text =
        serde_json::to_string_pretty(&observations_to_json(obs)).context("serialising observations")?;
    std::fs::write(path, text + "\n").with_context(|| format!("{}: cannot write", path.display()))
}

/// One relative motion pair.
#[derive(Debug, Clone, Copy)]
struct Motion {
    a: Isometry3<f64>,
    b: Isometry3<f64>,
}

fn motions(obs: &[Observation]) -> Vec<Motion> {
    let mut out = Vec::new();
    for i in 0..obs.len() {
        for j in (i + 1)..obs.len() {
            out.push(Motion {
                a: obs[j].base_T_tool.inverse() * obs[i].base_T_tool,
                b: obs[j].camera_T_target * obs[i].camera_T_target.inverse(),
            });
        }
    }
    out
}

/// Rejects motion sets whose rotation axes cannot determine X.
fn check_motions(motions: &[Motion]) -> Result<(), HandEyeError> {
    let axes: Vec<Vector3<f64>> = motions
        .iter()
        .filter_map(|m| m.a.rotation.axis_angle())
        .filter(|(_, angle)| angle.to_degrees() >= MIN_MOTION_ROTATION_DEG)
        .map(|(axis, _)| axis.into_inner())
        .collect();
    if axes.len() < 2 {
        return Err(HandEyeError::Degenerate {
            why: format!(
                "only {} of {} motions rotate the tool by {MIN_MOTION_ROTATION_DEG} degrees or more",
                axes.len(),
                motions.len()
            ),
        });
    }
    // Largest angle between two axis lines (an axis and its negation are the same line).
    let mut widest_deg: f64 = 0.0;
    for (i, a) in axes.iter().enumerate() {
        for b in &axes[i + 1..] {
            let s = a.cross(b).norm().clamp(0.0, 1.0);
            widest_deg = widest_deg.max(s.asin().to_degrees());
        }
    }
    if widest_deg < MIN_AXIS_SEPARATION_DEG {
        return Err(HandEyeError::Degenerate {
            why: format!("the rotation axes are parallel (at most {widest_deg:.2} degrees apart)"),
        });
    }
    Ok(())
}

fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Least squares for a stack of 3x3 blocks: minimises `sum |M_k x - y_k|^2`.
fn least_squares(
    blocks: &[(Matrix3<f64>, Vector3<f64>)],
    method: &'static str,
) -> Result<Vector3<f64>, HandEyeError> {
    let mut ata = Matrix3::zeros();
    let mut atb = Vector3::zeros();
    for (m, y) in blocks {
        ata += m.transpose() * m;
        atb += m.transpose() * y;
    }
    ata.try_inverse()
        .map(|inv| inv * atb)
        .ok_or_else(|| HandEyeError::NoSolution {
            method,
            why: "the normal equations are singular".into(),
        })
}

fn rotation_tsai(motions: &[Motion]) -> Result<Rotation3<f64>, HandEyeError> {
    // Modified Rodrigues vector 2 sin(theta/2) n.
    let p = |q: &UnitQuaternion<f64>| -> Vector3<f64> {
        q.axis_angle().map_or_else(Vector3::zeros, |(axis, angle)| {
            axis.into_inner() * (2.0 * (angle / 2.0).sin())
        })
    };
    let blocks: Vec<_> = motions
        .iter()
        .map(|m| {
            let pa = p(&m.a.rotation);
            let pb = p(&m.b.rotation);
            (skew(&(pa + pb)), pb - pa)
        })
        .collect();
    let px_prime = least_squares(&blocks, "tsai")?;
    let px = px_prime * (2.0 / (1.0 + px_prime.norm_squared()).sqrt());
    let n2 = px.norm_squared();
    let r = Matrix3::identity() * (1.0 - n2 / 2.0)
        + (px * px.transpose() + skew(&px) * (4.0 - n2).max(0.0).sqrt()) * 0.5;
    pose::rotation_from_matrix(&r).map_err(|e| HandEyeError::NoSolution {
        method: "tsai",
        why: e.to_string(),
    })
}

fn rotation_park(motions: &[Motion]) -> Result<Rotation3<f64>, HandEyeError> {
    let mut m = Matrix3::zeros();
    for mo in motions {
        let alpha = mo.a.rotation.scaled_axis();
        let beta = mo.b.rotation.scaled_axis();
        m += beta * alpha.transpose();
    }
    // R = argmin sum |R beta - alpha|^2 = V diag(1, 1, det(V U^T)) U^T with M = U S V^T.
    let svd = m.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Err(HandEyeError::NoSolution {
            method: "park",
            why: "SVD did not converge".into(),
        });
    };
    let v = v_t.transpose();
    let d = (v * u.transpose()).determinant().signum();
    let r = v * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * u.transpose();
    Ok(Rotation3::from_matrix_unchecked(r))
}

/// `q * p` as a matrix acting on `p` (`[w, x, y, z]` order).
fn quat_left(q: &Quaternion<f64>) -> Matrix4<f64> {
    let (w, x, y, z) = (q.w, q.i, q.j, q.k);
    Matrix4::new(w, -x, -y, -z, x, w, -z, y, y, z, w, -x, z, -y, x, w)
}

/// `p * q` as a matrix acting on `p` (`[w, x, y, z]` order).
fn quat_right(q: &Quaternion<f64>) -> Matrix4<f64> {
    let (w, x, y, z) = (q.w, q.i, q.j, q.k);
    Matrix4::new(w, -x, -y, -z, x, w, z, -y, y, -z, w, x, z, y, -x, w)
}

fn rotation_horaud(motions: &[Motion]) -> Result<Rotation3<f64>, HandEyeError> {
    // q and -q are the same rotation; A and B have the same angle, so pick w >= 0 for both.
    let canonical = |q: &UnitQuaternion<f64>| {
        let q = q.into_inner();
        if q.w < 0.0 {
            -q
        } else {
            q
        }
    };
    let mut s = Matrix4::zeros();
    for m in motions {
        let d = quat_left(&canonical(&m.a.rotation)) - quat_right(&canonical(&m.b.rotation));
        s += d.transpose() * d;
    }
    let eig = s.symmetric_eigen();
    let (i_min, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))
        .ok_or_else(|| HandEyeError::NoSolution {
            method: "horaud",
            why: "no eigenvalues".into(),
        })?;
    let v: Vector4<f64> = eig.eigenvectors.column(i_min).into_owned();
    let q = Quaternion::new(v[0], v[1], v[2], v[3]);
    let unit = q.norm() > 0.5; // also false for NaN
    if !unit {
        return Err(HandEyeError::NoSolution {
            method: "horaud",
            why: "eigenvector is not a unit quaternion".into(),
        });
    }
    Ok(UnitQuaternion::from_quaternion(q).to_rotation_matrix())
}

fn translation(
    motions: &[Motion],
    r_x: &Rotation3<f64>,
    method: &'static str,
) -> Result<Vector3<f64>, HandEyeError> {
    let blocks: Vec<_> = motions
        .iter()
        .map(|m| {
            let ra = m.a.rotation.to_rotation_matrix().into_inner();
            (
                ra - Matrix3::identity(),
                r_x * m.b.translation.vector - m.a.translation.vector,
            )
        })
        .collect();
    least_squares(&blocks, method)
}

fn rms(v: &[f64]) -> f64 {
    if v.is_empty() {
        0.0
    } else {
        (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt()
    }
}

fn max(v: &[f64]) -> f64 {
    v.iter().copied().fold(0.0, f64::max)
}

/// Residuals of a candidate `tool_T_camera` on a set of observations.
pub fn residuals(obs: &[Observation], x: &Isometry3<f64>) -> Residuals {
    let ms = motions(obs);
    let mut rot = Vec::new();
    let mut tra = Vec::new();
    for m in &ms {
        let ax = m.a * x;
        let xb = x * m.b;
        rot.push(ax.rotation.angle_to(&xb.rotation).to_degrees());
        tra.push((ax.translation.vector - xb.translation.vector).norm());
    }
    let boards: Vec<Isometry3<f64>> = obs
        .iter()
        .map(|o| o.base_T_tool * x * o.camera_T_target)
        .collect();
    let n = boards.len().max(1) as f64;
    let mean_t = boards.iter().map(|b| b.translation.vector).sum::<Vector3<f64>>() / n;
    let spread_mm: Vec<f64> = boards
        .iter()
        .map(|b| (b.translation.vector - mean_t).norm())
        .collect();
    let first = boards
        .first()
        .map(|b| b.rotation)
        .unwrap_or_else(UnitQuaternion::identity);
    let mut spread_deg: f64 = 0.0;
    for b in &boards {
        spread_deg = spread_deg.max(b.rotation.angle_to(&first).to_degrees());
    }
    Residuals {
        pairs: ms.len(),
        rotation_deg_rms: rms(&rot),
        rotation_deg_max: max(&rot),
        translation_mm_rms: rms(&tra),
        translation_mm_max: max(&tra),
        board_spread_mm_rms: rms(&spread_mm),
        board_spread_mm_max: max(&spread_mm),
        board_spread_deg_max: spread_deg,
    }
}

/// Solves `A X = X B` for `X = tool_T_camera` (mm).
pub fn calibrate(obs: &[Observation], method: HandEyeMethod) -> Result<HandEyeSolution, HandEyeError> {
    if obs.len() < MIN_POSES {
        return Err(HandEyeError::TooFewPoses { found: obs.len() });
    }
    let ms = motions(obs);
    check_motions(&ms)?;
    let r = match method {
        HandEyeMethod::Tsai => rotation_tsai(&ms)?,
        HandEyeMethod::Park => rotation_park(&ms)?,
        HandEyeMethod::Horaud => rotation_horaud(&ms)?,
    };
    let t = translation(&ms, &r, method.as_str())?;
    let x = Isometry3::from_parts(Translation3::from(t), UnitQuaternion::from_rotation_matrix(&r));
    Ok(HandEyeSolution {
        method,
        tool_T_camera: x,
        residuals: residuals(obs, &x),
    })
}

impl HandEyeSolution {
    pub fn to_json(&self, poses: usize) -> HandEyeOutputJson {
        HandEyeOutputJson {
            method: self.method,
            poses,
            r_cam2gripper: rows(self.tool_T_camera.rotation.to_rotation_matrix().matrix()),
            t_cam2gripper: (self.tool_T_camera.translation.vector / 1000.0).into(),
            tool_T_camera: pose::isometry_to_row_major(&self.tool_T_camera),
            residuals: self.residuals,
            error_vs_truth: None,
        }
    }
}

/// `pepper calibrate hand-eye --input FILE --method tsai|park|horaud [--out FILE]`
#[derive(Debug, Clone, clap::Args)]
pub struct HandEyeArgs {
    /// Pose pairs in OpenCV's names (R_gripper2base, t_gripper2base, R_target2cam,
    /// t_target2cam; metres).
    #[arg(long, value_name = "FILE")]
    pub input: PathBuf,
    #[arg(long, value_enum, default_value_t = HandEyeMethod::Park)]
    pub method: HandEyeMethod,
    /// Where to write the result (default: stdout).
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
    /// A configuration whose `sim.tool_T_camera_true` is the truth (the one given to
    /// `pepper calibrate simulate`): the error of the result against it is reported.
    #[arg(long, value_name = "FILE")]
    pub truth_config: Option<PathBuf>,
}

/// Reads, solves and writes; the solution is returned for callers that want it.
pub fn run_hand_eye(args: &HandEyeArgs) -> anyhow::Result<HandEyeOutputJson> {
    use anyhow::Context;
    let text = std::fs::read_to_string(&args.input)
        .with_context(|| format!("{}: cannot read", args.input.display()))?;
    let input: HandEyeInputJson = serde_json::from_str(&text).with_context(|| {
        format!(
            "{}: expected a list of pose pairs with R_gripper2base, t_gripper2base, R_target2cam, t_target2cam",
            args.input.display()
        )
    })?;
    let obs = observations_from_json(input.poses()).with_context(|| args.input.display().to_string())?;
    let solution = calibrate(&obs, args.method).with_context(|| args.input.display().to_string())?;
    let mut out = solution.to_json(obs.len());
    if let Some(p) = &args.truth_config {
        let cfg = pepper_config::load(p)?;
        let truth = pose::isometry_from_row_major(&cfg.sim.tool_T_camera_true)
            .with_context(|| format!("{}: sim.tool_T_camera_true", p.display()))?;
        let e = TruthError::between(&solution.tool_T_camera, &truth);
        eprintln!(
            "{:?} from {} poses: {:.3} mm, {:.4} deg from the true tool_T_camera of {}",
            args.method,
            obs.len(),
            e.translation_mm,
            e.rotation_deg,
            p.display()
        );
        out.error_vs_truth = Some(e);
    }
    let text = serde_json::to_string_pretty(&out).context("serialising the result")? + "\n";
    match &args.out {
        Some(p) => std::fs::write(p, text).with_context(|| format!("{}: cannot write", p.display()))?,
        None => {
            use std::io::Write;
            let mut o = std::io::stdout().lock();
            o.write_all(text.as_bytes()).context("writing to stdout")?;
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hand_eye_sim::{default_base_T_board, CalibrateSimArgs, SimNoise, SimulatedCollector};

    fn truth() -> Isometry3<f64> {
        // A camera beside the flange, turned about 90 degrees and slightly tilted.
        pose::fr5_pose_to_isometry(&[32.0, -61.0, 44.0, 5.0, -3.0, 92.0]).unwrap()
    }

    fn board() -> Isometry3<f64> {
        default_base_T_board(&pepper_config::Config::default()).unwrap()
    }

    fn errors(x: &Isometry3<f64>, truth: &Isometry3<f64>) -> (f64, f64) {
        (
            (x.translation.vector - truth.translation.vector).norm(),
            x.rotation.angle_to(&truth.rotation).to_degrees(),
        )
    }

    #[test]
    fn noise_free_poses_give_back_the_true_transform_with_every_method() {
        let obs = SimulatedCollector::new(truth(), board(), SimNoise::default(), 7).collect(12);
        for method in HandEyeMethod::ALL {
            let s = calibrate(&obs, method).unwrap();
            let (mm, deg) = errors(&s.tool_T_camera, &truth());
            assert!(mm < 1.0 && deg < 0.1, "{method:?}: {mm} mm, {deg} deg");
            // Without noise the solution is exact up to rounding.
            assert!(mm < 1e-6 && deg < 1e-6, "{method:?}: {mm:e} mm, {deg:e} deg");
            assert!(s.residuals.translation_mm_max < 1e-6 && s.residuals.rotation_deg_max < 1e-6);
            assert!(s.residuals.board_spread_mm_max < 1e-6);
            assert_eq!(s.residuals.pairs, 66);
        }
    }

    #[test]
    fn three_poses_suffice_without_noise() {
        let obs = SimulatedCollector::new(truth(), board(), SimNoise::default(), 3).collect(3);
        for method in HandEyeMethod::ALL {
            let (mm, deg) = errors(&calibrate(&obs, method).unwrap().tool_T_camera, &truth());
            assert!(mm < 1e-6 && deg < 1e-6, "{method:?}: {mm:e} mm, {deg:e} deg");
        }
    }

    #[test]
    fn noisy_poses_report_their_error_and_stay_close() {
        // Roughly an FR5 (repeatability 0.02 mm) and an ArUco board seen by a D435i.
        let noise = SimNoise {
            arm_translation_mm: 0.05,
            arm_rotation_deg: 0.01,
            camera_translation_mm: 0.5,
            camera_rotation_deg: 0.1,
        };
        let mut worst: (f64, f64) = (0.0, 0.0);
        for seed in 1..=5 {
            let obs = SimulatedCollector::new(truth(), board(), noise, seed).collect(20);
            for method in HandEyeMethod::ALL {
                let s = calibrate(&obs, method).unwrap();
                let (mm, deg) = errors(&s.tool_T_camera, &truth());
                eprintln!(
                    "seed {seed} {:>6}: error {mm:.3} mm {deg:.4} deg; residual AX-XB rms {:.3} mm {:.4} deg, board spread rms {:.3} mm",
                    method.as_str(),
                    s.residuals.translation_mm_rms,
                    s.residuals.rotation_deg_rms,
                    s.residuals.board_spread_mm_rms
                );
                worst = (worst.0.max(mm), worst.1.max(deg));
                // The noise shows in the residuals ...
                assert!(s.residuals.translation_mm_rms > 0.05, "{:?}", s.residuals);
                assert!(s.residuals.rotation_deg_rms > 0.01, "{:?}", s.residuals);
                // ... at about its own size (0.5 mm per axis on the board: under 3 mm spread).
                assert!(s.residuals.board_spread_mm_rms < 3.0, "{:?}", s.residuals);
                // The estimate is much better than one observation.
                assert!(
                    mm < 3.0 && deg < 0.3,
                    "{method:?} seed {seed}: {mm} mm, {deg} deg"
                );
            }
        }
        eprintln!(
            "worst over 5 seeds x 3 methods: {:.3} mm, {:.4} deg",
            worst.0, worst.1
        );
    }

    #[test]
    fn too_few_poses_are_refused() {
        let obs = SimulatedCollector::new(truth(), board(), SimNoise::default(), 1).collect(2);
        let e = calibrate(&obs, HandEyeMethod::Park).unwrap_err();
        assert_eq!(e, HandEyeError::TooFewPoses { found: 2 });
        assert!(e.to_string().contains("at least 3"));
    }

    #[test]
    fn parallel_rotation_axes_and_pure_translations_are_refused() {
        let c = SimulatedCollector::new(truth(), board(), SimNoise::default(), 1);
        let start = c.calibration_poses(1)[0];
        // Rotations about the tool Z axis only (plus translations): every axis is parallel.
        let about_z: Vec<Isometry3<f64>> = (0..6)
            .map(|i| {
                start
                    * Isometry3::new(
                        Vector3::new(10.0 * i as f64, -5.0 * i as f64, 3.0),
                        Vector3::z() * (8.0 * i as f64).to_radians(),
                    )
            })
            .collect();
        for method in HandEyeMethod::ALL {
            let e = calibrate(&c.observe(&about_z), method).unwrap_err();
            assert!(
                matches!(&e, HandEyeError::Degenerate { why } if why.contains("parallel")),
                "{e}"
            );
        }
        let shifted: Vec<Isometry3<f64>> = (0..5)
            .map(|i| start * Isometry3::translation(20.0 * i as f64, 0.0, 0.0))
            .collect();
        let e = calibrate(&c.observe(&shifted), HandEyeMethod::Tsai).unwrap_err();
        assert!(
            matches!(&e, HandEyeError::Degenerate { why } if why.contains("only 0")),
            "{e}"
        );
    }

    fn json_pose(r_g: [[f64; 3]; 3]) -> serde_json::Value {
        serde_json::json!({
            "R_gripper2base": r_g,
            "t_gripper2base": [[0.1], [0.2], [0.3]],
            "R_target2cam": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            "t_target2cam": [0.0, 0.0, 0.5],
        })
    }

    #[test]
    fn input_json_forms_and_bad_rotations() {
        let id = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        let list = serde_json::json!([json_pose(id), json_pose(id)]);
        let parsed: HandEyeInputJson = serde_json::from_value(list).unwrap();
        let obs = observations_from_json(parsed.poses()).unwrap();
        assert_eq!(
            obs[0].base_T_tool.translation.vector,
            Vector3::new(100.0, 200.0, 300.0),
            "m -> mm"
        );
        let object = serde_json::json!({ "poses": [json_pose(id)] });
        let parsed: HandEyeInputJson = serde_json::from_value(object).unwrap();
        assert_eq!(parsed.poses().len(), 1);

        let scaled = [[1.1, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        let parsed: HandEyeInputJson =
            serde_json::from_value(serde_json::json!([json_pose(id), json_pose(scaled)])).unwrap();
        let e = observations_from_json(parsed.poses()).unwrap_err();
        assert!(
            matches!(
                &e,
                HandEyeError::NotARotation {
                    index: 1,
                    field: "R_gripper2base",
                    ..
                }
            ),
            "{e}"
        );
        assert!(e.to_string().contains("pose 1"), "{e}");
        let mirror = [[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        let parsed: HandEyeInputJson =
            serde_json::from_value(serde_json::json!([json_pose(mirror)])).unwrap();
        let e = observations_from_json(parsed.poses()).unwrap_err();
        assert!(e.to_string().contains("reflection"), "{e}");

        let mut typo = json_pose(id);
        typo["R_gripper2bas"] = typo["R_gripper2base"].clone();
        assert!(serde_json::from_value::<HandEyeInputJson>(serde_json::json!([typo])).is_err());
    }

    #[test]
    fn simulate_then_calibrate_from_the_command_line_types() {
        use clap::Parser;
        #[derive(Parser)]
        struct Cli {
            #[command(subcommand)]
            cmd: Cmd,
        }
        #[derive(clap::Subcommand)]
        enum Cmd {
            Simulate(CalibrateSimArgs),
            HandEye(HandEyeArgs),
        }
        let dir = tempfile::tempdir().unwrap();
        let obs_path = dir.path().join("obs.json");
        let out_path = dir.path().join("he.json");
        // An empty config is the defaults: the truth `simulate` used without --config.
        let truth_path = dir.path().join("truth.toml");
        std::fs::write(&truth_path, "").unwrap();
        let o = obs_path.to_str().unwrap();
        let Cmd::Simulate(sim) = Cli::try_parse_from([
            "c",
            "simulate",
            "--out",
            o,
            "--poses",
            "10",
            "--camera-noise-mm",
            "0.3",
        ])
        .unwrap()
        .cmd
        else {
            panic!()
        };
        crate::hand_eye_sim::run_calibrate_sim(&sim).unwrap();
        let Cmd::HandEye(he) = Cli::try_parse_from([
            "c",
            "hand-eye",
            "--input",
            o,
            "--method",
            "horaud",
            "--out",
            out_path.to_str().unwrap(),
            "--truth-config",
            truth_path.to_str().unwrap(),
        ])
        .unwrap()
        .cmd
        else {
            panic!()
        };
        let result = run_hand_eye(&he).unwrap();
        let written: HandEyeOutputJson =
            serde_json::from_str(&std::fs::read_to_string(&out_path).unwrap()).unwrap();
        // serde_json's float parsing may differ in the last bit.
        assert!(written
            .tool_T_camera
            .iter()
            .zip(result.tool_T_camera)
            .all(|(a, b)| (a - b).abs() < 1e-12));
        assert_eq!(written.method, HandEyeMethod::Horaud);
        assert_eq!(written.poses, 10);
        // The truth is the default sim.tool_T_camera_true: (1.2, -61.5, 42) mm, 0.4 deg about x.
        let x = pose::isometry_from_row_major(&written.tool_T_camera).unwrap();
        let truth =
            pose::isometry_from_row_major(&pepper_config::SimConfig::default().tool_T_camera_true).unwrap();
        let (mm, deg) = errors(&x, &truth);
        assert!(mm < 2.0 && deg < 0.5, "{mm} mm {deg} deg");
        let reported = written.error_vs_truth.expect("error against the truth");
        assert!((reported.translation_mm - mm).abs() < 1e-6 && (reported.rotation_deg - deg).abs() < 1e-6);
        assert!(
            (written.t_cam2gripper[1] - x.translation.y / 1000.0).abs() < 1e-12,
            "metres"
        );
        // The result can be pasted into the config as is.
        let toml = format!(
            "[planning]\ntool_T_camera = {:?}\n",
            written.tool_T_camera.to_vec()
        );
        pepper_config::Config::from_toml_str(&toml, Path::new("he.toml")).unwrap();

        let bad = HandEyeArgs {
            input: dir.path().join("missing.json"),
            method: HandEyeMethod::Park,
            out: None,
            truth_config: None,
        };
        assert!(run_hand_eye(&bad)
            .unwrap_err()
            .to_string()
            .contains("missing.json"));
    }
}
