//! The pick cycle (paper 2.6, Figures 14-15): initial pose -> approach point P -> "in
//! position" (open to 25 mm) -> advance along the approach axis to the gripping point ->
//! "arrived" (close = cut and grip) -> retreat to P -> unload point (150 mm above the basket
//! centre) -> release -> initial pose.
//!
//! Frames: the target and every waypoint are in the robot base frame (mm). The approach
//! offset is in the tool frame at the picking orientation (tool +Z = approach axis): with the
//! paper's [0, -20, -100], P lies 100 mm before the target along the approach axis and 20 mm
//! toward tool -Y. The gripping point is the target itself (our targets are junctions, not
//! box centroids), so the advance runs from P straight to the junction.
//!
//! Before any motion the target and every waypoint are checked against the workspace box and
//! the controller's IK: a pick that fails is refused with a reason, and the arm does not move.

use crate::effector::{CloseReport, EffectorError, EffectorLink, EffectorStatus};
use crate::fr5::{Fr5, Fr5Error, IkKind, Joints6, MotionEnd, MoveJ, MoveL, Pose6, RobotMode};
use nalgebra::{Isometry3, Rotation3, Translation3, UnitQuaternion, Vector3};
use pepper_shared_types::{PickOutcome, PickPhase, PICK_PHASES_TIMED};
use std::io::{Read, Write};
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

/// The arm as the pick cycle needs it (implemented by [`Fr5`]; tests may mock it).
pub trait ArmPort {
    /// Enable, automatic mode, speed override.
    fn prepare(&mut self, speed_percent: f64) -> Result<(), Fr5Error>;
    /// The motion interlock: fresh state stream, no fault.
    fn check_ready(&mut self) -> Result<(), Fr5Error>;
    fn inverse_kin(&mut self, pose: &Pose6) -> Result<Joints6, Fr5Error>;
    fn move_j(&mut self, joints: &Joints6, pose: &Pose6) -> Result<(), Fr5Error>;
    /// A straight move; with `blend_mm` > 0 the controller rounds the corner into the next
    /// queued move within that distance of `pose` instead of stopping there.
    fn move_l(&mut self, joints: &Joints6, pose: &Pose6, blend_mm: f64) -> Result<(), Fr5Error>;
    fn wait_done(&mut self, timeout: Duration, abort: &AtomicBool) -> Result<MotionEnd, Fr5Error>;
    fn tcp_pose(&mut self) -> Result<Pose6, Fr5Error>;
    fn stop(&mut self) -> Result<(), Fr5Error>;
}

/// The end-effector as the pick cycle needs it.
pub trait GripperPort {
    fn open(&mut self, width_mm: f64, abort: &AtomicBool) -> Result<f64, EffectorError>;
    fn close(&mut self, abort: &AtomicBool) -> Result<CloseReport, EffectorError>;
    fn release(&mut self, abort: &AtomicBool) -> Result<f64, EffectorError>;
    fn stop(&mut self) -> Result<f64, EffectorError>;
    /// Width, state (e.g. `HOLDING`) and fault of the board.
    fn status(&mut self) -> Result<EffectorStatus, EffectorError>;
}

/// What the cycle tells its observer as it goes (hwio journals each before going on).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CycleStep {
    /// A phase begins.
    Phase(PickPhase),
    /// The jaws now hold a fruit (a close that gripped) or let it go (a release).
    Jaws { holding: bool },
}

impl ArmPort for Fr5 {
    fn prepare(&mut self, speed_percent: f64) -> Result<(), Fr5Error> {
        self.robot_enable(true)?;
        self.mode(RobotMode::Automatic)?;
        self.set_speed(speed_percent.round().clamp(1.0, 100.0) as i32)
    }
    fn check_ready(&mut self) -> Result<(), Fr5Error> {
        self.check_motion_allowed().map(|_| ())
    }
    fn inverse_kin(&mut self, pose: &Pose6) -> Result<Joints6, Fr5Error> {
        self.get_inverse_kin(IkKind::Absolute, pose, -1)
    }
    fn move_j(&mut self, joints: &Joints6, pose: &Pose6) -> Result<(), Fr5Error> {
        // Full speed within the global override set by `prepare`.
        Fr5::move_j(self, &MoveJ::new(*joints, *pose, 100.0))
    }
    fn move_l(&mut self, joints: &Joints6, pose: &Pose6, blend_mm: f64) -> Result<(), Fr5Error> {
        let mut m = MoveL::new(*joints, *pose, 100.0);
        m.blend_r = blend_mm.max(0.0);
        Fr5::move_l(self, &m)
    }
    fn wait_done(&mut self, timeout: Duration, abort: &AtomicBool) -> Result<MotionEnd, Fr5Error> {
        self.wait_motion_done(timeout, abort)
    }
    fn tcp_pose(&mut self) -> Result<Pose6, Fr5Error> {
        self.get_actual_tcp_pose(1)
    }
    fn stop(&mut self) -> Result<(), Fr5Error> {
        self.stop_motion()
    }
}

impl<T: Read + Write> GripperPort for EffectorLink<T> {
    fn open(&mut self, width_mm: f64, abort: &AtomicBool) -> Result<f64, EffectorError> {
        EffectorLink::open(self, width_mm, Some(abort))
    }
    fn close(&mut self, abort: &AtomicBool) -> Result<CloseReport, EffectorError> {
        EffectorLink::close(self, Some(abort))
    }
    fn release(&mut self, abort: &AtomicBool) -> Result<f64, EffectorError> {
        EffectorLink::release(self, Some(abort))
    }
    fn stop(&mut self) -> Result<f64, EffectorError> {
        EffectorLink::stop(self)
    }
    fn status(&mut self) -> Result<EffectorStatus, EffectorError> {
        EffectorLink::status(self)
    }
}

/// Why a pick was refused before any motion.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Refusal {
    #[error("target is not finite")]
    NonFinite,
    #[error("{which} ({x:.1}, {y:.1}, {z:.1}) mm lies outside the workspace box")]
    OutsideWorkspace {
        which: &'static str,
        x: f64,
        y: f64,
        z: f64,
    },
    #[error("{which} is unreachable (IK error 112)")]
    Unreachable { which: &'static str },
    #[error("{which}: IK failed: {why}")]
    IkFailed { which: &'static str, why: String },
    #[error("arm not ready: {0}")]
    NotReady(String),
}

/// The geometry of one pick, from the config.
#[derive(Debug, Clone, PartialEq)]
pub struct PickGeometry {
    pub orientation_deg: [f64; 3],
    pub approach_offset_mm: [f64; 3],
    pub initial_pose: Pose6,
    pub basket_center_mm: [f64; 3],
    pub unload_height_mm: f64,
    /// Release anywhere within this of the basket's axis (the point on the way home), mm.
    pub unload_radius_mm: f64,
    pub workspace_min_mm: [f64; 3],
    pub workspace_max_mm: [f64; 3],
}

/// The waypoints of a pick, base frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PickPlan {
    pub target_mm: [f64; 3],
    /// Approach point P.
    pub approach: Pose6,
    /// The gripping point (the junction, at the picking orientation).
    pub grip: Pose6,
    pub unload: Pose6,
    pub home: Pose6,
}

impl PickPlan {
    pub fn waypoints(&self) -> [(&'static str, Pose6); 4] {
        [
            ("approach point P", self.approach),
            ("gripping point", self.grip),
            ("unload point", self.unload),
            ("initial pose", self.home),
        ]
    }
}

fn iso(p: &Pose6) -> Isometry3<f64> {
    let r = Rotation3::from_euler_angles(p[3].to_radians(), p[4].to_radians(), p[5].to_radians());
    Isometry3::from_parts(
        Translation3::new(p[0], p[1], p[2]),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

impl PickGeometry {
    pub fn from_config(a: &pepper_config::ArmConfig) -> Self {
        Self {
            orientation_deg: a.picking_orientation_deg,
            approach_offset_mm: a.approach_offset_mm,
            initial_pose: a.initial_pose,
            basket_center_mm: a.basket_center_mm,
            unload_height_mm: a.unload_height_above_basket_mm,
            unload_radius_mm: a.unload_radius_mm,
            workspace_min_mm: a.workspace_min_mm,
            workspace_max_mm: a.workspace_max_mm,
        }
    }

    pub fn inside(&self, p: &[f64]) -> bool {
        (0..3)
            .all(|i| p[i].is_finite() && p[i] >= self.workspace_min_mm[i] && p[i] <= self.workspace_max_mm[i])
    }

    fn check(&self, which: &'static str, p: &[f64]) -> Result<(), Refusal> {
        if self.inside(p) {
            Ok(())
        } else {
            Err(Refusal::OutsideWorkspace {
                which,
                x: p[0],
                y: p[1],
                z: p[2],
            })
        }
    }

    /// Waypoints for a target; refuses a target or waypoint outside the workspace box.
    pub fn plan(&self, target_mm: [f64; 3]) -> Result<PickPlan, Refusal> {
        if !target_mm.iter().all(|v| v.is_finite()) {
            return Err(Refusal::NonFinite);
        }
        self.check("target", &target_mm)?;
        let [rx, ry, rz] = self.orientation_deg;
        let grip = [target_mm[0], target_mm[1], target_mm[2], rx, ry, rz];
        let t = iso(&grip);
        let o = self.approach_offset_mm;
        let p = t * nalgebra::Point3::new(o[0], o[1], o[2]);
        let approach = [p.x, p.y, p.z, rx, ry, rz];
        let u = self.unload_point(&[p.x, p.y, p.z]);
        let unload = [u[0], u[1], u[2], rx, ry, rz];
        let plan = PickPlan {
            target_mm,
            approach,
            grip,
            unload,
            home: self.initial_pose,
        };
        for (which, w) in plan.waypoints() {
            self.check(which, &w)?;
        }
        Ok(plan)
    }

    /// The release point on the way home from P: of the centre and 16 points on the rim of the
    /// release disc (`unload_radius_mm` around the basket axis, `unload_height_mm` above its
    /// centre), the one with the shortest path P -> it -> the initial pose.
    pub fn unload_point(&self, approach_mm: &[f64; 3]) -> [f64; 3] {
        let c = self.basket_center_mm;
        let centre = [c[0], c[1], c[2] + self.unload_height_mm];
        let home = [self.initial_pose[0], self.initial_pose[1], self.initial_pose[2]];
        let d = |a: &[f64; 3], b: &[f64; 3]| {
            ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
        };
        let r = self.unload_radius_mm;
        let rim = (0..16).filter(|_| r > 0.0).map(|k| {
            let a = f64::from(k) * std::f64::consts::TAU / 16.0;
            [centre[0] + r * a.cos(), centre[1] + r * a.sin(), centre[2]]
        });
        std::iter::once(centre)
            .chain(rim)
            .map(|u| (d(approach_mm, &u) + d(&u, &home), u))
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .map_or(centre, |(_, u)| u)
    }

    /// The unload point above the basket centre, at the picking orientation (recovery's: it
    /// has no P to choose a point on the way from).
    pub fn unload_pose(&self) -> Pose6 {
        let [rx, ry, rz] = self.orientation_deg;
        let c = self.basket_center_mm;
        [c[0], c[1], c[2] + self.unload_height_mm, rx, ry, rz]
    }

    /// The approach axis (tool +Z) in the base frame.
    pub fn approach_axis(&self) -> Vector3<f64> {
        let [rx, ry, rz] = self.orientation_deg;
        iso(&[0.0, 0.0, 0.0, rx, ry, rz]).rotation * Vector3::z()
    }
}

/// Settings of the cycle beyond the geometry.
#[derive(Debug, Clone)]
pub struct PickSettings {
    pub open_width_mm: f64,
    /// Open the jaws while the arm moves to P (`arm.open_during_approach`).
    pub open_during_approach: bool,
    /// The retreat blends into the next move within this of P, mm (`arm.retreat_blend_mm`).
    pub retreat_blend_mm: f64,
    pub speed_percent: f64,
    pub motion_timeout: Duration,
    /// A move ends within this distance of its target, or the pick aborts.
    pub arrival_tolerance_mm: f64,
    /// Wall time is multiplied by this for the reported robot time (the emulator's
    /// `time_scale`; 1 on a real robot).
    pub time_scale: f64,
}

impl PickSettings {
    pub fn from_config(c: &pepper_config::Config) -> Self {
        Self {
            open_width_mm: c.effector.open_width_mm,
            open_during_approach: c.arm.open_during_approach,
            retreat_blend_mm: c.arm.retreat_blend_mm,
            speed_percent: c.arm.speed_percent,
            motion_timeout: Duration::from_millis(c.arm.motion_timeout_ms),
            arrival_tolerance_mm: 3.0,
            time_scale: 1.0,
        }
    }
}

/// How a pick went.
#[derive(Debug, Clone, PartialEq)]
pub struct PickReport {
    pub outcome: PickOutcome,
    pub reason: String,
    /// Robot time per phase, indexed `PickPhase as usize - 1`.
    pub phase_duration: [Duration; PICK_PHASES_TIMED],
    pub phases: Vec<PickPhase>,
    pub plan: Option<PickPlan>,
    /// A close gripped a fruit during this pick.
    pub gripped: bool,
    /// The gripped fruit was released (at the unload point).
    pub released: bool,
}

impl PickReport {
    fn new() -> Self {
        Self {
            outcome: PickOutcome::Refused,
            reason: String::new(),
            phase_duration: [Duration::ZERO; PICK_PHASES_TIMED],
            phases: Vec::new(),
            plan: None,
            gripped: false,
            released: false,
        }
    }

    /// The last phase that began (the safe stop aside).
    pub fn last_phase(&self) -> Option<PickPhase> {
        self.phases
            .iter()
            .rev()
            .copied()
            .find(|p| *p != PickPhase::SafeStop)
    }

    /// Whether the jaws may hold this pick's fruit: it was gripped and not released, or the
    /// cycle stopped during the close (the cut may be half done).
    pub fn may_hold_fruit(&self) -> bool {
        (self.gripped && !self.released) || self.last_phase() == Some(PickPhase::CutAndGrip)
    }

    /// A pick refused before any motion.
    pub fn refused(reason: impl Into<String>) -> Self {
        let mut r = Self::new();
        r.reason = reason.into();
        r
    }

    /// The paper's Figure 17 grouping, seconds: (to the pre-picking point, cutting and
    /// gripping, depositing and returning).
    pub fn paper_groups_s(&self) -> (f64, f64, f64) {
        let d = |p: PickPhase| self.phase_duration[p as usize - 1].as_secs_f64();
        (
            d(PickPhase::MoveToApproach),
            d(PickPhase::Opening) + d(PickPhase::Advance) + d(PickPhase::CutAndGrip),
            d(PickPhase::Retreat)
                + d(PickPhase::MoveToUnload)
                + d(PickPhase::Release)
                + d(PickPhase::ReturnHome),
        )
    }

    /// The wire message for this report.
    pub fn to_result(&self, request_id: u64, track_id: u64) -> pepper_shared_types::PickResult {
        let mut r: pepper_shared_types::PickResult = bytemuck::Zeroable::zeroed();
        r.format_version = pepper_shared_types::FORMAT_VERSION;
        r.outcome = self.outcome as u32;
        r.request_id = request_id;
        r.track_id = track_id;
        for (o, d) in r.phase_duration_ns.iter_mut().zip(self.phase_duration) {
            *o = u64::try_from(d.as_nanos()).unwrap_or(u64::MAX);
        }
        r.set_reason(&self.reason);
        r
    }
}

enum Stop {
    Aborted(String),
}

/// Runs picks.
pub struct PickCycle {
    pub geometry: PickGeometry,
    pub settings: PickSettings,
}

/// Distance between the positions of two poses, mm.
pub fn dist(a: &Pose6, b: &Pose6) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

impl PickCycle {
    pub fn new(geometry: PickGeometry, settings: PickSettings) -> Self {
        Self { geometry, settings }
    }

    /// Checks a target without moving: workspace box, readiness, IK of every waypoint.
    /// Returns the plan and the joint solutions (P, grip, unload, home).
    pub fn check(
        &self,
        arm: &mut dyn ArmPort,
        target_mm: [f64; 3],
    ) -> Result<(PickPlan, [Joints6; 4]), Refusal> {
        let plan = self.geometry.plan(target_mm)?;
        arm.check_ready().map_err(|e| Refusal::NotReady(e.to_string()))?;
        let mut sol = [[0.0; 6]; 4];
        for (k, (which, w)) in plan.waypoints().into_iter().enumerate() {
            sol[k] = arm.inverse_kin(&w).map_err(|e| match e {
                Fr5Error::IkUnreachable { .. } => Refusal::Unreachable { which },
                other => Refusal::IkFailed {
                    which,
                    why: other.to_string(),
                },
            })?;
        }
        Ok((plan, sol))
    }

    /// One pick. `on_phase` hears every phase change (for the arm-state publisher).
    pub fn run(
        &self,
        arm: &mut dyn ArmPort,
        gripper: &mut dyn GripperPort,
        target_mm: [f64; 3],
        abort: &AtomicBool,
        on_phase: &mut dyn FnMut(PickPhase),
    ) -> PickReport {
        self.run_observed(arm, gripper, target_mm, abort, &mut |step| {
            if let CycleStep::Phase(p) = step {
                on_phase(p)
            }
        })
    }

    /// One pick; `on_step` hears every phase change and every change of what the jaws hold,
    /// before the cycle goes on.
    pub fn run_observed(
        &self,
        arm: &mut dyn ArmPort,
        gripper: &mut dyn GripperPort,
        target_mm: [f64; 3],
        abort: &AtomicBool,
        on_step: &mut dyn FnMut(CycleStep),
    ) -> PickReport {
        let mut rep = PickReport::new();
        let (plan, sol) = match self.check(arm, target_mm) {
            Ok(x) => x,
            Err(r) => {
                rep.reason = r.to_string();
                return rep;
            }
        };
        rep.plan = Some(plan);
        if let Err(e) = arm.prepare(self.settings.speed_percent) {
            rep.reason = format!("arm not ready: {e}");
            return rep;
        }
        match self.sequence(arm, gripper, &plan, &sol, abort, on_step, &mut rep) {
            Ok(gripped) => {
                rep.outcome = if gripped {
                    PickOutcome::Success
                } else {
                    PickOutcome::Failed
                };
                if rep.reason.is_empty() {
                    rep.reason = if gripped {
                        "in the basket".into()
                    } else {
                        "jaws closed on nothing".into()
                    };
                }
            }
            Err(Stop::Aborted(why)) => {
                // Stop the arm and the jaws (keeping any grip) before reporting.
                let _ = safe_stop(arm, gripper);
                on_step(CycleStep::Phase(PickPhase::SafeStop));
                rep.phases.push(PickPhase::SafeStop);
                rep.outcome = PickOutcome::Aborted;
                rep.reason = why;
            }
        }
        rep
    }

    #[allow(clippy::too_many_arguments)]
    fn sequence(
        &self,
        arm: &mut dyn ArmPort,
        gripper: &mut dyn GripperPort,
        plan: &PickPlan,
        sol: &[Joints6; 4],
        abort: &AtomicBool,
        on_step: &mut dyn FnMut(CycleStep),
        rep: &mut PickReport,
    ) -> Result<bool, Stop> {
        let scale = self.settings.time_scale;
        let timed = |rep: &mut PickReport,
                     phase: PickPhase,
                     on_step: &mut dyn FnMut(CycleStep),
                     f: &mut dyn FnMut() -> Result<(), Stop>| {
            on_step(CycleStep::Phase(phase));
            rep.phases.push(phase);
            let t0 = Instant::now();
            let r = f();
            rep.phase_duration[phase as usize - 1] += t0.elapsed().mul_f64(scale);
            r
        };
        let timeout = self
            .settings
            .motion_timeout
            .div_f64(scale.max(1e-3))
            .max(Duration::from_millis(100));
        let tol = self.settings.arrival_tolerance_mm;
        // A move is sent, then waited for and its arrival confirmed; between the two the jaws may
        // open, or a blended next move be queued.
        let send = |arm: &mut dyn ArmPort,
                    linear: bool,
                    j: &Joints6,
                    p: &Pose6,
                    blend_mm: f64,
                    which: &str|
         -> Result<(), Stop> {
            if abort.load(std::sync::atomic::Ordering::SeqCst) {
                return Err(Stop::Aborted("safety stop".into()));
            }
            let sent = if linear {
                arm.move_l(j, p, blend_mm)
            } else {
                arm.move_j(j, p)
            };
            sent.map_err(|e| Stop::Aborted(format!("{which}: {e}")))
        };
        let arrive = |arm: &mut dyn ArmPort, p: &Pose6, which: &str| -> Result<(), Stop> {
            match arm.wait_done(timeout, abort) {
                Ok(MotionEnd::Done) => {}
                Ok(MotionEnd::Aborted) => return Err(Stop::Aborted("safety stop".into())),
                Err(e) => return Err(Stop::Aborted(format!("{which}: {e}"))),
            }
            let at = arm
                .tcp_pose()
                .map_err(|e| Stop::Aborted(format!("{which}: {e}")))?;
            let off = dist(&at, p);
            if off > tol {
                return Err(Stop::Aborted(format!(
                    "{which}: stopped {off:.1} mm from the target"
                )));
            }
            Ok(())
        };
        let go = |arm: &mut dyn ArmPort, linear: bool, j: &Joints6, p: &Pose6, which: &str| {
            send(arm, linear, j, p, 0.0, which)?;
            arrive(arm, p, which)
        };
        let eff = |e: EffectorError| match e {
            EffectorError::Aborted { .. } => Stop::Aborted("safety stop".into()),
            other => Stop::Aborted(format!("end-effector: {other}")),
        };

        let open_width_mm = self.settings.open_width_mm;
        if self.settings.open_during_approach {
            // The jaws open while the arm moves: P is clear of the plant, and nothing before the
            // advance needs them closed. The move counts as done once both are.
            timed(rep, PickPhase::MoveToApproach, on_step, &mut || {
                send(arm, false, &sol[0], &plan.approach, 0.0, "to P")?;
                gripper.open(open_width_mm, abort).map(|_| ()).map_err(eff)?;
                arrive(arm, &plan.approach, "to P")
            })?;
        } else {
            timed(rep, PickPhase::MoveToApproach, on_step, &mut || {
                go(arm, false, &sol[0], &plan.approach, "to P")
            })?;
            // "Arm in position": open.
            timed(rep, PickPhase::Opening, on_step, &mut || {
                gripper.open(open_width_mm, abort).map(|_| ()).map_err(eff)
            })?;
        }
        timed(rep, PickPhase::Advance, on_step, &mut || {
            go(arm, true, &sol[1], &plan.grip, "advance")
        })?;
        // "Arm arrived": close = cut and grip.
        let mut gripped = false;
        timed(rep, PickPhase::CutAndGrip, on_step, &mut || {
            gripped = gripper.close(abort).map_err(eff)?.gripped;
            Ok(())
        })?;
        if gripped {
            rep.gripped = true;
            on_step(CycleStep::Jaws { holding: true });
        }
        // After the retreat: to the basket with a fruit, else straight home.
        let (next_phase, next_j, next_p, next_which) = if gripped {
            (PickPhase::MoveToUnload, &sol[2], &plan.unload, "to unload")
        } else {
            (PickPhase::ReturnHome, &sol[3], &plan.home, "home")
        };
        let blend_mm = self.settings.retreat_blend_mm;
        if blend_mm > 0.0 {
            // The retreat rounds the corner at P into the joint move after it: both are queued
            // at once, and only the last is waited for. The retreat ends (for the phase times,
            // the arm state and the journal) where the jaws have left the plant: as far from the
            // junction as the handover point, `blend_mm` before P, read off the controller.
            let out_mm = dist(&plan.approach, &plan.grip) - blend_mm - tol;
            timed(rep, PickPhase::Retreat, on_step, &mut || {
                send(arm, true, &sol[0], &plan.approach, blend_mm, "retreat")?;
                send(arm, false, next_j, next_p, 0.0, next_which)?;
                let end = Instant::now() + timeout;
                loop {
                    if abort.load(std::sync::atomic::Ordering::SeqCst) {
                        return Err(Stop::Aborted("safety stop".into()));
                    }
                    let at = arm
                        .tcp_pose()
                        .map_err(|e| Stop::Aborted(format!("retreat: {e}")))?;
                    if dist(&at, &plan.grip) >= out_mm {
                        return Ok(());
                    }
                    if Instant::now() >= end {
                        return Err(Stop::Aborted(
                            "retreat: the jaws did not leave the plant in time".into(),
                        ));
                    }
                    std::thread::sleep(Duration::from_millis(5));
                }
            })?;
            timed(rep, next_phase, on_step, &mut || arrive(arm, next_p, next_which))?;
        } else {
            timed(rep, PickPhase::Retreat, on_step, &mut || {
                go(arm, true, &sol[0], &plan.approach, "retreat")
            })?;
            timed(rep, next_phase, on_step, &mut || {
                go(arm, false, next_j, next_p, next_which)
            })?;
        }
        if gripped {
            timed(rep, PickPhase::Release, on_step, &mut || {
                gripper.release(abort).map(|_| ()).map_err(eff)
            })?;
            rep.released = true;
            on_step(CycleStep::Jaws { holding: false });
            timed(rep, PickPhase::ReturnHome, on_step, &mut || {
                go(arm, false, &sol[3], &plan.home, "home")
            })?;
        }
        on_step(CycleStep::Phase(PickPhase::Idle));
        Ok(gripped)
    }
}

/// The safe stop: StopMotion to the arm and stop (keeping any grip) to the end-effector.
/// Both are attempted even when one fails.
pub fn safe_stop(arm: &mut dyn ArmPort, gripper: &mut dyn GripperPort) -> Result<(), String> {
    let a = arm.stop();
    let g = gripper.stop();
    match (a, g) {
        (Ok(()), Ok(_)) => Ok(()),
        (a, g) => Err(format!(
            "safe stop incomplete: arm {}, end-effector {}",
            a.map(|_| "stopped".to_string()).unwrap_or_else(|e| e.to_string()),
            g.map(|_| "stopped".to_string()).unwrap_or_else(|e| e.to_string())
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn geometry() -> PickGeometry {
        PickGeometry::from_config(&pepper_config::ArmConfig::default())
    }

    #[test]
    fn waypoints_follow_the_paper() {
        let g = geometry();
        let plan = g.plan([150.0, 600.0, 400.0]).unwrap();
        // Default orientation points the tool along base +Y; tool -Y is base +Z.
        let axis = g.approach_axis();
        assert!((axis - Vector3::new(0.0, 1.0, 0.0)).norm() < 1e-9, "{axis}");
        let p = plan.approach;
        assert!((p[0] - 150.0).abs() < 1e-9);
        assert!(
            (p[1] - 500.0).abs() < 1e-9,
            "100 mm back along the approach axis: {p:?}"
        );
        assert!((p[2] - 420.0).abs() < 1e-9, "20 mm toward tool -Y (up): {p:?}");
        assert_eq!(&plan.grip[..3], &[150.0, 600.0, 400.0]);
        // The release point: on the disc above the basket, the one on the way home.
        let u = plan.unload;
        let off = ((u[0] + 200.0).powi(2) + (u[1] - 280.0).powi(2)).sqrt();
        assert!(
            (off - g.unload_radius_mm).abs() < 1e-9 && (u[2] - 350.0).abs() < 1e-9,
            "{u:?}"
        );
        let d = |a: &[f64], b: &[f64]| {
            ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
        };
        let via = |x: &[f64]| d(&p, x) + d(x, &g.initial_pose);
        assert!(
            via(&u) < via(&[-200.0, 280.0, 350.0]) - 0.5 * g.unload_radius_mm,
            "shorter than via the centre: {u:?}"
        );
        assert_eq!(&u[3..], &plan.grip[3..]);
        assert_eq!(plan.home, g.initial_pose);
        // Radius 0: above the centre, as the paper.
        let centre_only = PickGeometry {
            unload_radius_mm: 0.0,
            ..g
        };
        let plan = centre_only.plan([150.0, 600.0, 400.0]).unwrap();
        assert_eq!(&plan.unload[..3], &[-200.0, 280.0, 350.0]);
    }

    #[test]
    fn out_of_box_targets_are_refused() {
        let g = geometry();
        assert!(matches!(
            g.plan([5000.0, 600.0, 400.0]),
            Err(Refusal::OutsideWorkspace { which: "target", .. })
        ));
        assert!(matches!(
            g.plan([f64::NAN, 600.0, 400.0]),
            Err(Refusal::NonFinite)
        ));
        // Inside, but P falls outside (the box starts at y = -200).
        assert!(matches!(
            g.plan([0.0, -150.0, 400.0]),
            Err(Refusal::OutsideWorkspace {
                which: "approach point P",
                ..
            })
        ));
    }

    /// An arm that records what it is asked; it must never move for a refused pick.
    #[derive(Default)]
    struct MockArm {
        moves: usize,
        unreachable: bool,
    }

    impl ArmPort for MockArm {
        fn prepare(&mut self, _: f64) -> Result<(), Fr5Error> {
            Ok(())
        }
        fn check_ready(&mut self) -> Result<(), Fr5Error> {
            Ok(())
        }
        fn inverse_kin(&mut self, _: &Pose6) -> Result<Joints6, Fr5Error> {
            if self.unreachable {
                Err(Fr5Error::IkUnreachable {
                    method: "GetInverseKin".into(),
                })
            } else {
                Ok([0.0; 6])
            }
        }
        fn move_j(&mut self, _: &Joints6, _: &Pose6) -> Result<(), Fr5Error> {
            self.moves += 1;
            Ok(())
        }
        fn move_l(&mut self, _: &Joints6, _: &Pose6, _: f64) -> Result<(), Fr5Error> {
            self.moves += 1;
            Ok(())
        }
        fn wait_done(&mut self, _: Duration, _: &AtomicBool) -> Result<MotionEnd, Fr5Error> {
            Ok(MotionEnd::Done)
        }
        fn tcp_pose(&mut self) -> Result<Pose6, Fr5Error> {
            Ok([0.0; 6])
        }
        fn stop(&mut self) -> Result<(), Fr5Error> {
            Ok(())
        }
    }

    struct NoGripper;
    impl GripperPort for NoGripper {
        fn open(&mut self, _: f64, _: &AtomicBool) -> Result<f64, EffectorError> {
            panic!("must not open")
        }
        fn close(&mut self, _: &AtomicBool) -> Result<CloseReport, EffectorError> {
            panic!("must not close")
        }
        fn release(&mut self, _: &AtomicBool) -> Result<f64, EffectorError> {
            panic!("must not release")
        }
        fn stop(&mut self) -> Result<f64, EffectorError> {
            Ok(0.0)
        }
        fn status(&mut self) -> Result<EffectorStatus, EffectorError> {
            panic!("must not be asked")
        }
    }

    /// An arm and jaws that log what they are asked, in order; the arm arrives where it was sent.
    #[derive(Default)]
    struct Scripted {
        log: std::rc::Rc<std::cell::RefCell<Vec<String>>>,
        at: Pose6,
    }

    struct ScriptedJaws(std::rc::Rc<std::cell::RefCell<Vec<String>>>);

    impl ArmPort for Scripted {
        fn prepare(&mut self, _: f64) -> Result<(), Fr5Error> {
            Ok(())
        }
        fn check_ready(&mut self) -> Result<(), Fr5Error> {
            Ok(())
        }
        fn inverse_kin(&mut self, _: &Pose6) -> Result<Joints6, Fr5Error> {
            Ok([0.0; 6])
        }
        fn move_j(&mut self, _: &Joints6, p: &Pose6) -> Result<(), Fr5Error> {
            self.at = *p;
            self.log.borrow_mut().push("MoveJ".into());
            Ok(())
        }
        fn move_l(&mut self, _: &Joints6, p: &Pose6, blend_mm: f64) -> Result<(), Fr5Error> {
            self.at = *p;
            self.log.borrow_mut().push(format!("MoveL blend {blend_mm}"));
            Ok(())
        }
        fn wait_done(&mut self, _: Duration, _: &AtomicBool) -> Result<MotionEnd, Fr5Error> {
            self.log.borrow_mut().push("wait".into());
            Ok(MotionEnd::Done)
        }
        fn tcp_pose(&mut self) -> Result<Pose6, Fr5Error> {
            Ok(self.at)
        }
        fn stop(&mut self) -> Result<(), Fr5Error> {
            Ok(())
        }
    }

    impl GripperPort for ScriptedJaws {
        fn open(&mut self, _: f64, _: &AtomicBool) -> Result<f64, EffectorError> {
            self.0.borrow_mut().push("open".into());
            Ok(25.0)
        }
        fn close(&mut self, _: &AtomicBool) -> Result<CloseReport, EffectorError> {
            self.0.borrow_mut().push("close".into());
            Ok(CloseReport {
                width_mm: 8.0,
                gripped: true,
            })
        }
        fn release(&mut self, _: &AtomicBool) -> Result<f64, EffectorError> {
            self.0.borrow_mut().push("release".into());
            Ok(25.0)
        }
        fn stop(&mut self) -> Result<f64, EffectorError> {
            Ok(0.0)
        }
        fn status(&mut self) -> Result<EffectorStatus, EffectorError> {
            panic!("must not be asked")
        }
    }

    fn scripted_cycle(settings: PickSettings) -> (Vec<String>, PickReport) {
        let cycle = PickCycle::new(geometry(), settings);
        let mut arm = Scripted::default();
        let mut jaws = ScriptedJaws(arm.log.clone());
        let abort = AtomicBool::new(false);
        let r = cycle.run(&mut arm, &mut jaws, [150.0, 600.0, 400.0], &abort, &mut |_| {});
        assert_eq!(r.outcome, PickOutcome::Success, "{}", r.reason);
        let log = arm.log.borrow().clone();
        (log, r)
    }

    #[test]
    fn the_jaws_open_on_the_way_to_p_and_the_retreat_blends_into_the_move_to_the_basket() {
        let settings = PickSettings::from_config(&pepper_config::Config::default());
        assert!(settings.open_during_approach && settings.retreat_blend_mm > 0.0);
        let (log, r) = scripted_cycle(settings.clone());
        let expect = [
            "MoveJ",
            "open",
            "wait", // to P, opening meanwhile
            "MoveL blend 0",
            "wait",
            "close", // advance, cut and grip
            "MoveL blend 40",
            "MoveJ",
            "wait", // retreat rounded into the move to the basket
            "release",
            "MoveJ",
            "wait", // home
        ];
        assert_eq!(log, expect);
        use PickPhase::*;
        assert_eq!(
            r.phases,
            [
                MoveToApproach,
                Advance,
                CutAndGrip,
                Retreat,
                MoveToUnload,
                Release,
                ReturnHome
            ]
        );
        // The paper's cycle: every move stops, the jaws open at P.
        let paper = PickSettings {
            open_during_approach: false,
            retreat_blend_mm: 0.0,
            ..settings
        };
        let (log, r) = scripted_cycle(paper);
        let expect = [
            "MoveJ",
            "wait",
            "open",
            "MoveL blend 0",
            "wait",
            "close",
            "MoveL blend 0",
            "wait",
            "MoveJ",
            "wait",
            "release",
            "MoveJ",
            "wait",
        ];
        assert_eq!(log, expect);
        assert!(r.phases.contains(&PickPhase::Opening) && r.phases.contains(&PickPhase::MoveToUnload));
    }

    #[test]
    fn refused_picks_never_move() {
        let cycle = PickCycle::new(
            geometry(),
            PickSettings::from_config(&pepper_config::Config::default()),
        );
        let abort = AtomicBool::new(false);
        let mut arm = MockArm::default();
        let r = cycle.run(&mut arm, &mut NoGripper, [5000.0, 0.0, 0.0], &abort, &mut |_| {});
        assert_eq!(r.outcome, PickOutcome::Refused);
        assert!(r.reason.contains("outside the workspace"), "{}", r.reason);
        arm.unreachable = true;
        let r = cycle.run(
            &mut arm,
            &mut NoGripper,
            [150.0, 600.0, 400.0],
            &abort,
            &mut |_| {},
        );
        assert_eq!(r.outcome, PickOutcome::Refused);
        assert!(r.reason.contains("unreachable"), "{}", r.reason);
        assert_eq!(arm.moves, 0);
        let res = r.to_result(7, 9);
        assert_eq!(res.outcome, PickOutcome::Refused as u32);
        assert!(res.reason_text().contains("unreachable"));
        assert!(res.validate().is_ok());
    }
}
