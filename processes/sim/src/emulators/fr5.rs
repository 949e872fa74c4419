//! An emulator of the Fairino FR5 controller (software v3.8.x) behind the real wire:
//! XML-RPC over HTTP on the command port and the 433-byte state stream, on loopback.
//!
//! It moves a kinematic FR5 ([`super::kinematics`]) with speed and acceleration limits,
//! stops within its deceleration on `StopMotion`, records every command with a time stamp,
//! and takes injected faults: a latched fault until `ResetAllError`, IK unreachable,
//! dropped connections, a frozen stream and corrupt frames. The true tool pose is readable
//! at any time (the camera renderer draws from it).
//!
//! Quirks kept from the real controller (as `fws.testing.FakeController` documents them):
//! getters answer 14 while faulted, unknown methods fault -506, a wrong arity faults -502,
//! the state stream serves one client (a second is accepted and never fed), and
//! `system.listMethods` powers the controller off (here: it stops answering for good).

use super::kinematics::{self, Joints6, Pose6};
use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use pepper_hwio::fr5::MoveL;
use pepper_hwio::state_stream::{encode_frame, StateFrame};
use pepper_hwio::xmlrpc::{self, Value};
use std::collections::VecDeque;
use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// The soft-limit fault the controller latches (main, sub).
pub const FAULT_SOFT_LIMIT: (i32, i32) = (1, 22);
/// Emulator-specific fault: a linear path left the reachable workspace mid-move.
pub const FAULT_PATH_UNREACHABLE: (i32, i32) = (9, 1);

/// Emulator settings. Speeds are at 100 % (`vel` x `SetSpeed` scale them down).
#[derive(Debug, Clone)]
pub struct Fr5EmulatorConfig {
    pub host: String,
    /// 0 = any free port (tests).
    pub rpc_port: u16,
    pub state_port: u16,
    /// Motion runs this many times faster than real time (durations divided by it).
    pub time_scale: f64,
    pub stream_hz: f64,
    /// Joint speed at 100 % (FR5 datasheet: 180 deg/s).
    pub max_joint_speed_deg_s: f64,
    pub joint_acc_deg_s2: f64,
    /// TCP speed at 100 % (FR5 datasheet: 1 m/s).
    pub max_linear_speed_mm_s: f64,
    pub linear_acc_mm_s2: f64,
    /// Deceleration used by `StopMotion` (both joint and Cartesian paths, per path unit).
    pub stop_decel_factor: f64,
    /// Where the arm starts (solved by IK).
    pub initial_pose: Pose6,
    /// Start enabled and in automatic mode (a real controller starts disabled, manual).
    pub start_enabled: bool,
}

impl Default for Fr5EmulatorConfig {
    fn default() -> Self {
        Self {
            host: "127.0.0.1".into(),
            rpc_port: 0,
            state_port: 0,
            time_scale: 1.0,
            stream_hz: 50.0,
            max_joint_speed_deg_s: 180.0,
            joint_acc_deg_s2: 80.0,
            max_linear_speed_mm_s: 1000.0,
            linear_acc_mm_s2: 500.0,
            stop_decel_factor: 2.0,
            initial_pose: [200.0, 300.0, 450.0, -90.0, 0.0, 0.0],
            start_enabled: false,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum EmulatorError {
    #[error("bind {what} {addr}: {source}")]
    Bind {
        what: &'static str,
        addr: String,
        source: std::io::Error,
    },
    #[error("the initial pose {0:?} has no IK solution")]
    InitialPoseUnreachable(Pose6),
    #[error("cannot start a thread: {0}")]
    Thread(std::io::Error),
}

/// One command as the emulator received it.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordedCommand {
    /// Since the emulator started (wall clock).
    pub at: Duration,
    pub method: String,
    pub params: Vec<Value>,
}

impl RecordedCommand {
    pub fn is_motion(&self) -> bool {
        is_motion_method(&self.method)
    }

    /// The Cartesian target of a MoveL, or the FK pose of a MoveJ target.
    pub fn motion_target(&self) -> Option<Pose6> {
        match self.method.as_str() {
            "MoveL" => self
                .params
                .first()
                .and_then(Value::as_array)
                .and_then(MoveL::from_wire)
                .map(|m| m.desc_pos),
            "MoveJ" => self
                .params
                .first()
                .and_then(Value::as_array)
                .and_then(numbers::<6>)
                .map(|j| kinematics::forward(&j)),
            _ => None,
        }
    }
}

pub fn is_motion_method(m: &str) -> bool {
    matches!(
        m,
        "MoveL" | "MoveJ" | "MoveC" | "MoveCart" | "StartJOG" | "ServoJ" | "ServoCart"
    )
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum PathKind {
    Joint {
        from: Joints6,
        to: Joints6,
    },
    Linear {
        from: Isometry3<f64>,
        to: Isometry3<f64>,
        seed_to: Joints6,
    },
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Motion {
    path: PathKind,
    /// Path length in path units (deg for joint moves, mm for linear moves).
    length: f64,
    v_max: f64,
    acc: f64,
    s: f64,
    v: f64,
    stopping: bool,
}

/// A snapshot of the emulated arm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmSnapshot {
    pub joints_deg: Joints6,
    pub tcp_pose: Pose6,
    pub moving: bool,
    pub error: (i32, i32),
    pub enabled: bool,
    pub automatic: bool,
    pub speed_percent: f64,
}

struct State {
    joints: Joints6,
    enabled: bool,
    automatic: bool,
    speed_percent: f64,
    error: (i32, i32),
    motion: Option<Motion>,
    queue: VecDeque<Motion>,
    record: Vec<RecordedCommand>,
    // Injected faults.
    ik_unreachable: bool,
    stream_frozen: bool,
    corrupt_frames: u32,
    powered_off: bool,
    frame_counter: u8,
    /// Completed stops: how far the arm travelled after StopMotion (path units).
    stop_distances: Vec<f64>,
    stop_started_at_s: Option<f64>,
}

struct Shared {
    cfg: Fr5EmulatorConfig,
    state: Mutex<State>,
    stop: AtomicBool,
    /// Bumped by `drop_connections`: every connection older than this closes.
    generation: AtomicU64,
    rpc_clients: AtomicUsize,
    max_rpc_clients: AtomicUsize,
    rpc_connections: AtomicU64,
    started: Instant,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// A read-only view of the true arm, cheap to clone (for the renderer and harvest physics).
#[derive(Clone)]
pub struct Fr5PoseHandle {
    shared: Arc<Shared>,
}

impl Fr5PoseHandle {
    /// `base_T_tool` as an isometry (mm).
    pub fn base_T_tool(&self) -> Isometry3<f64> {
        let j = self.shared.lock().joints;
        kinematics::forward_iso(&j)
    }

    /// `base_T_tool`, row-major 4x4 (mm).
    pub fn base_T_tool_row_major(&self) -> [f64; 16] {
        kinematics::iso_to_row_major(&self.base_T_tool())
    }

    pub fn snapshot(&self) -> ArmSnapshot {
        snapshot(&self.shared.lock())
    }
}

fn snapshot(s: &State) -> ArmSnapshot {
    ArmSnapshot {
        joints_deg: s.joints,
        tcp_pose: kinematics::forward(&s.joints),
        moving: s.motion.is_some() || !s.queue.is_empty(),
        error: s.error,
        enabled: s.enabled,
        automatic: s.automatic,
        speed_percent: s.speed_percent,
    }
}

/// The running emulator. Dropping it stops every thread and closes the ports.
pub struct Fr5Emulator {
    shared: Arc<Shared>,
    rpc_addr: SocketAddr,
    state_addr: SocketAddr,
    threads: Vec<JoinHandle<()>>,
}

impl Fr5Emulator {
    pub fn start(cfg: Fr5EmulatorConfig) -> Result<Self, EmulatorError> {
        let joints = kinematics::inverse(&cfg.initial_pose, &[90.0, -90.0, 90.0, -90.0, -90.0, 0.0])
            .ok_or(EmulatorError::InitialPoseUnreachable(cfg.initial_pose))?;
        let bind = |what: &'static str, port: u16| {
            let addr = format!("{}:{port}", cfg.host);
            TcpListener::bind(&addr).map_err(|source| EmulatorError::Bind { what, addr, source })
        };
        let rpc = bind("command port", cfg.rpc_port)?;
        let stream = bind("state port", cfg.state_port)?;
        let local = |l: &TcpListener, what: &'static str| {
            l.local_addr().map_err(|source| EmulatorError::Bind {
                what,
                addr: cfg.host.clone(),
                source,
            })
        };
        let rpc_addr = local(&rpc, "command port")?;
        let state_addr = local(&stream, "state port")?;
        for l in [&rpc, &stream] {
            l.set_nonblocking(true).map_err(|source| EmulatorError::Bind {
                what: "listener",
                addr: cfg.host.clone(),
                source,
            })?;
        }
        let enabled = cfg.start_enabled;
        let shared = Arc::new(Shared {
            cfg,
            state: Mutex::new(State {
                joints,
                enabled,
                automatic: enabled,
                speed_percent: 100.0,
                error: (0, 0),
                motion: None,
                queue: VecDeque::new(),
                record: Vec::new(),
                ik_unreachable: false,
                stream_frozen: false,
                corrupt_frames: 0,
                powered_off: false,
                frame_counter: 0,
                stop_distances: Vec::new(),
                stop_started_at_s: None,
            }),
            stop: AtomicBool::new(false),
            generation: AtomicU64::new(0),
            rpc_clients: AtomicUsize::new(0),
            max_rpc_clients: AtomicUsize::new(0),
            rpc_connections: AtomicU64::new(0),
            started: Instant::now(),
        });
        let mut threads = Vec::new();
        let spawn = |name: &str, f: Box<dyn FnOnce() + Send>| {
            std::thread::Builder::new()
                .name(name.into())
                .spawn(f)
                .map_err(EmulatorError::Thread)
        };
        let sh = shared.clone();
        threads.push(spawn("fr5emu-rpc", Box::new(move || rpc_accept(rpc, sh)))?);
        let sh = shared.clone();
        threads.push(spawn(
            "fr5emu-state",
            Box::new(move || stream_accept(stream, sh)),
        )?);
        let sh = shared.clone();
        threads.push(spawn("fr5emu-motion", Box::new(move || motion_loop(sh)))?);
        Ok(Self {
            shared,
            rpc_addr,
            state_addr,
            threads,
        })
    }

    pub fn rpc_addr(&self) -> SocketAddr {
        self.rpc_addr
    }

    pub fn state_addr(&self) -> SocketAddr {
        self.state_addr
    }

    pub fn pose_handle(&self) -> Fr5PoseHandle {
        Fr5PoseHandle {
            shared: self.shared.clone(),
        }
    }

    pub fn snapshot(&self) -> ArmSnapshot {
        snapshot(&self.shared.lock())
    }

    /// The true tool pose, row-major `base_T_tool` (mm).
    pub fn base_T_tool(&self) -> [f64; 16] {
        self.pose_handle().base_T_tool_row_major()
    }

    /// Every command received so far.
    pub fn commands(&self) -> Vec<RecordedCommand> {
        self.shared.lock().record.clone()
    }

    pub fn motion_commands(&self) -> Vec<RecordedCommand> {
        self.commands().into_iter().filter(|c| c.is_motion()).collect()
    }

    pub fn clear_record(&self) {
        self.shared.lock().record.clear();
    }

    /// Latches a fault (motion stops at once, as on an emergency fault) until ResetAllError.
    pub fn inject_fault(&self, main: i32, sub: i32) {
        let mut s = self.shared.lock();
        s.error = (main, sub);
        s.motion = None;
        s.queue.clear();
    }

    /// Every IK request answers 112 while set.
    pub fn set_ik_unreachable(&self, on: bool) {
        self.shared.lock().ik_unreachable = on;
    }

    /// Closes every open connection (command and stream) now.
    pub fn drop_connections(&self) {
        self.shared.generation.fetch_add(1, Ordering::SeqCst);
    }

    /// The stream stays connected but sends nothing while frozen.
    pub fn freeze_stream(&self, on: bool) {
        self.shared.lock().stream_frozen = on;
    }

    /// The next `n` frames go out with a wrong checksum.
    pub fn corrupt_next_frames(&self, n: u32) {
        self.shared.lock().corrupt_frames = n;
    }

    /// The controller goes away for good (a power cut): connections close, nothing answers.
    pub fn power_off(&self) {
        self.shared.lock().powered_off = true;
        self.shared.generation.fetch_add(1, Ordering::SeqCst);
    }

    /// Whether a forbidden introspection call powered the controller off.
    pub fn powered_off(&self) -> bool {
        self.shared.lock().powered_off
    }

    /// Most command connections open at once.
    pub fn max_concurrent_rpc_clients(&self) -> usize {
        self.shared.max_rpc_clients.load(Ordering::SeqCst)
    }

    pub fn rpc_connections(&self) -> u64 {
        self.shared.rpc_connections.load(Ordering::SeqCst)
    }

    /// Distances travelled after each StopMotion, in path units (deg or mm).
    pub fn stop_distances(&self) -> Vec<f64> {
        self.shared.lock().stop_distances.clone()
    }

    /// Places the arm (no motion), e.g. to start a test elsewhere.
    pub fn set_joints(&self, j: Joints6) {
        let mut s = self.shared.lock();
        s.joints = j;
        s.motion = None;
        s.queue.clear();
    }

    pub fn time_scale(&self) -> f64 {
        self.shared.cfg.time_scale
    }

    /// The instant `RecordedCommand::at` counts from (to time a command against an event
    /// in the same process).
    pub fn started_at(&self) -> Instant {
        self.shared.started
    }
}

impl Drop for Fr5Emulator {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        self.shared.generation.fetch_add(1, Ordering::SeqCst);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

// ------------------------------------------------------------------------------- motion

fn motion_loop(sh: Arc<Shared>) {
    let tick = Duration::from_millis(4);
    let mut last = Instant::now();
    while !sh.stop.load(Ordering::SeqCst) {
        std::thread::sleep(tick);
        let now = Instant::now();
        let dt = (now - last).as_secs_f64() * sh.cfg.time_scale;
        last = now;
        let mut s = sh.lock();
        step(&mut s, dt, &sh.cfg);
    }
}

fn path_pose(m: &Motion, seed: &Joints6) -> Option<Joints6> {
    let u = if m.length > 0.0 {
        (m.s / m.length).clamp(0.0, 1.0)
    } else {
        1.0
    };
    match m.path {
        PathKind::Joint { from, to } => {
            let mut q = [0.0; 6];
            for i in 0..6 {
                q[i] = from[i] + u * (to[i] - from[i]);
            }
            Some(q)
        }
        PathKind::Linear { from, to, seed_to } => {
            let p = from.translation.vector.lerp(&to.translation.vector, u);
            let r = from.rotation.slerp(&to.rotation, u);
            let iso = Isometry3::from_parts(p.into(), r);
            let target = kinematics::iso_to_pose(&iso);
            let seed = if u >= 1.0 { seed_to } else { *seed };
            kinematics::inverse(&target, &seed)
        }
    }
}

fn step(s: &mut State, dt: f64, cfg: &Fr5EmulatorConfig) {
    if s.motion.is_none() {
        s.motion = s.queue.pop_front();
    }
    let Some(mut m) = s.motion else { return };
    // Integrate the 1-D profile in small substeps; solve IK once at the end.
    let sub = 0.002;
    let mut left = dt;
    let mut finished = false;
    while left > 0.0 {
        let h = left.min(sub);
        left -= h;
        let remaining = m.length - m.s;
        if m.stopping {
            m.v = (m.v - m.acc * cfg.stop_decel_factor * h).max(0.0);
            if m.v <= 0.0 {
                finished = true;
                break;
            }
        } else {
            let v_brake = (2.0 * m.acc * remaining.max(0.0)).sqrt();
            let v_target = m.v_max.min(v_brake);
            m.v = if m.v < v_target {
                (m.v + m.acc * h).min(v_target)
            } else {
                v_target
            };
        }
        let ds = m.v * h;
        if !m.stopping && (remaining <= ds || remaining <= 1e-9) {
            m.s = m.length;
            finished = true;
            break;
        }
        m.s = (m.s + ds).min(m.length);
        if m.s >= m.length {
            finished = true;
            break;
        }
    }
    match path_pose(&m, &s.joints) {
        Some(q) if kinematics::within_limits(&q) => s.joints = q,
        _ => {
            s.error = FAULT_PATH_UNREACHABLE;
            s.motion = None;
            s.queue.clear();
            return;
        }
    }
    if finished {
        if m.stopping {
            if let Some(start) = s.stop_started_at_s.take() {
                s.stop_distances.push(m.s - start);
            }
            s.queue.clear();
        }
        s.motion = None;
    } else {
        s.motion = Some(m);
    }
}

fn speed_scale(s: &State, vel: f64) -> f64 {
    (vel.clamp(0.0, 100.0) / 100.0) * (s.speed_percent.clamp(0.0, 100.0) / 100.0)
}

fn queue_joint_move(s: &mut State, cfg: &Fr5EmulatorConfig, to: Joints6, vel: f64) -> i32 {
    if !kinematics::within_limits(&to) {
        s.error = FAULT_SOFT_LIMIT;
        return 0;
    }
    let from = s
        .queue
        .back()
        .map(end_joints)
        .unwrap_or_else(|| s.motion.as_ref().map(end_joints).unwrap_or(s.joints));
    let length = (0..6).map(|i| (to[i] - from[i]).abs()).fold(0.0, f64::max);
    let k = speed_scale(s, vel);
    s.queue.push_back(Motion {
        path: PathKind::Joint { from, to },
        length,
        v_max: cfg.max_joint_speed_deg_s * k,
        acc: cfg.joint_acc_deg_s2 * k.sqrt(),
        s: 0.0,
        v: 0.0,
        stopping: false,
    });
    0
}

fn end_joints(m: &Motion) -> Joints6 {
    match m.path {
        PathKind::Joint { to, .. } => to,
        PathKind::Linear { seed_to, .. } => seed_to,
    }
}

fn queue_linear_move(s: &mut State, cfg: &Fr5EmulatorConfig, m: &MoveL) -> i32 {
    let from_j = s
        .queue
        .back()
        .map(end_joints)
        .unwrap_or_else(|| s.motion.as_ref().map(end_joints).unwrap_or(s.joints));
    let Some(to_j) = kinematics::inverse(&m.desc_pos, &m.joint_pos) else {
        return pepper_hwio::fr5::ERR_IK_UNREACHABLE;
    };
    let from = kinematics::forward_iso(&from_j);
    let to = kinematics::pose_to_iso(&m.desc_pos);
    let dist = (to.translation.vector - from.translation.vector).norm();
    // Pure reorientation still takes time: 200 mm per radian.
    let rot = (to.rotation * from.rotation.inverse()).angle() * 200.0;
    let k = speed_scale(s, m.vel);
    s.queue.push_back(Motion {
        path: PathKind::Linear {
            from,
            to,
            seed_to: to_j,
        },
        length: dist.max(rot),
        v_max: cfg.max_linear_speed_mm_s * k,
        acc: cfg.linear_acc_mm_s2 * k.sqrt(),
        s: 0.0,
        v: 0.0,
        stopping: false,
    });
    0
}

// ---------------------------------------------------------------------------- XML-RPC

fn numbers<const N: usize>(a: &[Value]) -> Option<[f64; N]> {
    if a.len() != N {
        return None;
    }
    let mut out = [0.0; N];
    for (o, v) in out.iter_mut().zip(a) {
        *o = v.as_f64().filter(|x| x.is_finite())?;
    }
    Some(out)
}

enum Answer {
    Value(Value),
    Fault(i32, String),
    /// Close the connection without answering.
    Hang,
}

fn code(c: i32) -> Answer {
    Answer::Value(Value::Int(c))
}

fn with_code(c: i32, payload: &[f64]) -> Answer {
    let mut a = vec![Value::Int(c)];
    a.extend(payload.iter().map(|v| Value::Double(*v)));
    Answer::Value(Value::Array(a))
}

fn arity(method: &str, params: &[Value], n: usize) -> Result<(), Answer> {
    if params.len() == n {
        Ok(())
    } else {
        Err(Answer::Fault(
            pepper_hwio::fr5::FAULT_WRONG_ARITY,
            format!("{method} expects {n} parameters, got {}", params.len()),
        ))
    }
}

fn bad_param(method: &str, what: &str) -> Answer {
    Answer::Fault(pepper_hwio::fr5::FAULT_WRONG_ARITY, format!("{method}: {what}"))
}

fn dispatch(sh: &Shared, method: &str, params: &[Value]) -> Answer {
    match dispatch_inner(sh, method, params) {
        Ok(a) | Err(a) => a,
    }
}

fn dispatch_inner(sh: &Shared, method: &str, p: &[Value]) -> Result<Answer, Answer> {
    let cfg = &sh.cfg;
    let mut s = sh.lock();
    s.record.push(RecordedCommand {
        at: sh.started.elapsed(),
        method: method.into(),
        params: p.to_vec(),
    });
    if method.starts_with("system.") {
        // The real controller is reported to power off on introspection.
        s.powered_off = true;
        return Ok(Answer::Hang);
    }
    let faulted = s.error != (0, 0);
    let ready_for_motion = |s: &State| s.enabled && s.automatic && s.error == (0, 0);
    Ok(match method {
        "GetRobotErrorCode" => {
            arity(method, p, 0)?;
            Answer::Value(Value::Array(vec![
                Value::Int(0),
                Value::Int(s.error.0),
                Value::Int(s.error.1),
            ]))
        }
        "GetRobotMotionDone" => {
            arity(method, p, 0)?;
            let moving = s.motion.is_some() || !s.queue.is_empty();
            Answer::Value(Value::Array(vec![Value::Int(0), Value::Int(i32::from(!moving))]))
        }
        "GetActualJointPosDegree" => {
            arity(method, p, 1)?;
            if faulted {
                with_code(14, &[0.0; 6])
            } else {
                with_code(0, &s.joints)
            }
        }
        "GetActualTCPPose" => {
            arity(method, p, 1)?;
            if faulted {
                with_code(14, &[0.0; 6])
            } else {
                with_code(0, &kinematics::forward(&s.joints))
            }
        }
        "GetForwardKin" => {
            arity(method, p, 1)?;
            let j = p[0]
                .as_array()
                .and_then(numbers::<6>)
                .ok_or_else(|| bad_param(method, "expects 6 joint values"))?;
            with_code(0, &kinematics::forward(&j))
        }
        "GetInverseKin" => {
            arity(method, p, 3)?;
            let kind = p[0]
                .as_i32()
                .ok_or_else(|| bad_param(method, "type must be an int"))?;
            let pose = p[1]
                .as_array()
                .and_then(numbers::<6>)
                .ok_or_else(|| bad_param(method, "expects a 6-element pose"))?;
            let current = kinematics::forward_iso(&s.joints);
            let target = match kind {
                0 => pose,
                1 => {
                    let cur = kinematics::iso_to_pose(&current);
                    std::array::from_fn(|i| cur[i] + pose[i])
                }
                2 => kinematics::iso_to_pose(&(current * kinematics::pose_to_iso(&pose))),
                _ => return Err(bad_param(method, "type must be 0, 1 or 2")),
            };
            if s.ik_unreachable {
                with_code(pepper_hwio::fr5::ERR_IK_UNREACHABLE, &[0.0; 6])
            } else {
                match kinematics::inverse(&target, &s.joints) {
                    Some(j) => with_code(0, &j),
                    None => with_code(pepper_hwio::fr5::ERR_IK_UNREACHABLE, &[0.0; 6]),
                }
            }
        }
        "MoveL" => {
            arity(method, p, 1)?;
            let a = p[0]
                .as_array()
                .ok_or_else(|| bad_param(method, "expects one array"))?;
            if a.len() != 33 {
                return Err(bad_param(
                    method,
                    &format!("expects a 33-element array, got {}", a.len()),
                ));
            }
            let m =
                MoveL::from_wire(a).ok_or_else(|| bad_param(method, "array elements of the wrong type"))?;
            if !ready_for_motion(&s) {
                code(14)
            } else {
                code(queue_linear_move(&mut s, cfg, &m))
            }
        }
        "MoveJ" => {
            arity(method, p, 11)?;
            let j = p[0]
                .as_array()
                .and_then(numbers::<6>)
                .ok_or_else(|| bad_param(method, "joint_pos must be 6 numbers"))?;
            let vel = p[4]
                .as_f64()
                .ok_or_else(|| bad_param(method, "vel must be a number"))?;
            if !ready_for_motion(&s) {
                code(14)
            } else {
                code(queue_joint_move(&mut s, cfg, j, vel))
            }
        }
        "StopMotion" => {
            arity(method, p, 0)?;
            s.queue.clear();
            if let Some(m) = s.motion.as_mut() {
                if !m.stopping {
                    m.stopping = true;
                    let at = m.s;
                    s.stop_started_at_s = Some(at);
                }
            }
            code(0)
        }
        "ResetAllError" => {
            arity(method, p, 0)?;
            s.error = (0, 0);
            code(0)
        }
        "RobotEnable" => {
            arity(method, p, 1)?;
            let on = p[0]
                .as_i32()
                .ok_or_else(|| bad_param(method, "state must be 0 or 1"))?;
            s.enabled = on == 1;
            if !s.enabled {
                s.motion = None;
                s.queue.clear();
            }
            code(0)
        }
        "Mode" => {
            arity(method, p, 1)?;
            let m = p[0]
                .as_i32()
                .ok_or_else(|| bad_param(method, "state must be 0 or 1"))?;
            s.automatic = m == 0;
            code(0)
        }
        "SetSpeed" => {
            arity(method, p, 1)?;
            let v = p[0]
                .as_f64()
                .ok_or_else(|| bad_param(method, "vel must be a number"))?;
            if !(0.0..=100.0).contains(&v) {
                code(4)
            } else {
                s.speed_percent = v;
                code(0)
            }
        }
        "GetSoftwareVersion" => {
            arity(method, p, 0)?;
            Answer::Value(Value::Array(vec![
                Value::Int(0),
                Value::Str("FR5-emulator".into()),
                Value::Str("v3.8.5.1".into()),
                Value::Str("pepper-sim".into()),
            ]))
        }
        _ => Answer::Fault(
            pepper_hwio::fr5::FAULT_UNKNOWN_METHOD,
            format!("Method '{method}' not defined"),
        ),
    })
}

fn rpc_accept(l: TcpListener, sh: Arc<Shared>) {
    let mut handlers: Vec<JoinHandle<()>> = Vec::new();
    while !sh.stop.load(Ordering::SeqCst) {
        match l.accept() {
            Ok((conn, _)) => {
                let sh2 = sh.clone();
                sh.rpc_connections.fetch_add(1, Ordering::SeqCst);
                let n = sh.rpc_clients.fetch_add(1, Ordering::SeqCst) + 1;
                sh.max_rpc_clients.fetch_max(n, Ordering::SeqCst);
                match std::thread::Builder::new()
                    .name("fr5emu-conn".into())
                    .spawn(move || {
                        serve_rpc(conn, &sh2);
                        sh2.rpc_clients.fetch_sub(1, Ordering::SeqCst);
                    }) {
                    Ok(h) => handlers.push(h),
                    Err(e) => {
                        sh.rpc_clients.fetch_sub(1, Ordering::SeqCst);
                        log::error!("fr5 emulator: cannot serve a connection: {e}");
                    }
                }
                handlers.retain(|h| !h.is_finished());
            }
            Err(e) if e.kind() == ErrorKind::WouldBlock => std::thread::sleep(Duration::from_millis(5)),
            Err(e) => {
                log::warn!("fr5 emulator accept: {e}");
                std::thread::sleep(Duration::from_millis(20));
            }
        }
    }
    for h in handlers {
        let _ = h.join();
    }
}

fn find(h: &[u8], n: &[u8]) -> Option<usize> {
    h.windows(n.len()).position(|w| w == n)
}

/// Serves keep-alive HTTP POSTs on one connection.
fn serve_rpc(mut conn: TcpStream, sh: &Shared) {
    let gen = sh.generation.load(Ordering::SeqCst);
    let _ = conn.set_nonblocking(false);
    let _ = conn.set_read_timeout(Some(Duration::from_millis(20)));
    let _ = conn.set_nodelay(true);
    let mut buf: Vec<u8> = Vec::new();
    let mut chunk = [0u8; 8192];
    loop {
        if sh.stop.load(Ordering::SeqCst)
            || sh.generation.load(Ordering::SeqCst) != gen
            || sh.lock().powered_off
        {
            return;
        }
        // A complete request in the buffer?
        if let Some(he) = find(&buf, b"\r\n\r\n") {
            let head = String::from_utf8_lossy(&buf[..he]).to_string();
            let mut len = None;
            let mut close =
                head.starts_with("POST") && head.lines().next().is_some_and(|l| l.ends_with("HTTP/1.0"));
            for line in head.lines().skip(1) {
                if let Some((k, v)) = line.split_once(':') {
                    let k = k.trim().to_ascii_lowercase();
                    if k == "content-length" {
                        len = v.trim().parse::<usize>().ok();
                    } else if k == "connection" {
                        close = v.trim().eq_ignore_ascii_case("close");
                    }
                }
            }
            let Some(len) = len.filter(|l| *l <= xmlrpc::MAX_DOCUMENT_BYTES) else {
                let _ = conn
                    .write_all(b"HTTP/1.1 400 Bad Request\r\nContent-Length: 0\r\nConnection: close\r\n\r\n");
                return;
            };
            if buf.len() >= he + 4 + len {
                let body: Vec<u8> = buf[he + 4..he + 4 + len].to_vec();
                buf.drain(..he + 4 + len);
                let answer = match xmlrpc::decode_call(&body) {
                    Ok(call) => dispatch(sh, &call.method, &call.params),
                    Err(e) => Answer::Fault(-32700, format!("parse error: {e}")),
                };
                let doc = match answer {
                    Answer::Hang => return,
                    Answer::Value(v) => xmlrpc::encode_response(&v)
                        .unwrap_or_else(|e| xmlrpc::encode_fault(-32603, &e.to_string())),
                    Answer::Fault(c, m) => xmlrpc::encode_fault(c, &m),
                };
                let resp = format!(
                    "HTTP/1.1 200 OK\r\nContent-Type: text/xml\r\nContent-Length: {}\r\n{}\r\n{doc}",
                    doc.len(),
                    if close { "Connection: close\r\n" } else { "" }
                );
                if conn.write_all(resp.as_bytes()).is_err() || close {
                    return;
                }
                continue;
            }
        } else if buf.len() > 64 * 1024 {
            return;
        }
        match conn.read(&mut chunk) {
            Ok(0) => return,
            Ok(n) => buf.extend_from_slice(&chunk[..n]),
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {}
            Err(_) => return,
        }
    }
}

// ------------------------------------------------------------------------------ stream

fn stream_accept(l: TcpListener, sh: Arc<Shared>) {
    let busy = Arc::new(AtomicBool::new(false));
    let mut ignored: Vec<TcpStream> = Vec::new();
    let mut ignored_gen = sh.generation.load(Ordering::SeqCst);
    let mut handlers: Vec<JoinHandle<()>> = Vec::new();
    while !sh.stop.load(Ordering::SeqCst) {
        match l.accept() {
            Ok((conn, _)) => {
                if busy.load(Ordering::SeqCst) || sh.lock().powered_off {
                    // One client only: accepted at TCP level, never fed (as the controller).
                    ignored.push(conn);
                    continue;
                }
                busy.store(true, Ordering::SeqCst);
                let (sh2, busy2) = (sh.clone(), busy.clone());
                if let Ok(h) = std::thread::Builder::new()
                    .name("fr5emu-push".into())
                    .spawn(move || {
                        push_frames(conn, &sh2);
                        busy2.store(false, Ordering::SeqCst);
                    })
                {
                    handlers.push(h);
                } else {
                    busy.store(false, Ordering::SeqCst);
                }
                handlers.retain(|h| !h.is_finished());
            }
            Err(e) if e.kind() == ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(5));
            }
            Err(_) => std::thread::sleep(Duration::from_millis(20)),
        }
        // Ignored sockets close with a connection drop, like the others.
        let g = sh.generation.load(Ordering::SeqCst);
        if g != ignored_gen {
            ignored.clear();
            ignored_gen = g;
        }
    }
    for h in handlers {
        let _ = h.join();
    }
}

fn push_frames(mut conn: TcpStream, sh: &Shared) {
    let gen = sh.generation.load(Ordering::SeqCst);
    let period = Duration::from_secs_f64(1.0 / sh.cfg.stream_hz.clamp(1.0, 1000.0));
    let _ = conn.set_write_timeout(Some(Duration::from_millis(500)));
    let _ = conn.set_nodelay(true);
    let mut next = Instant::now();
    loop {
        if sh.stop.load(Ordering::SeqCst) || sh.generation.load(Ordering::SeqCst) != gen {
            let _ = conn.shutdown(std::net::Shutdown::Both);
            return;
        }
        let frame = {
            let mut s = sh.lock();
            if s.powered_off {
                return;
            }
            if s.stream_frozen {
                None
            } else {
                let corrupt = s.corrupt_frames > 0;
                if corrupt {
                    s.corrupt_frames -= 1;
                }
                let f = StateFrame {
                    counter: s.frame_counter,
                    program_state: if s.motion.is_some() { 2 } else { 1 },
                    joints_deg: s.joints,
                    tcp_pose: kinematics::forward(&s.joints),
                    joint_torque_nm: [0.0; 6],
                    force_torque: [0.0; 6],
                };
                s.frame_counter = s.frame_counter.wrapping_add(1);
                Some(encode_frame(&f, corrupt))
            }
        };
        if let Some(b) = frame {
            if conn.write_all(&b).is_err() {
                return;
            }
        }
        next += period;
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        } else {
            next = now;
        }
    }
}

/// The approach axis (tool +Z) of a pose, in the base frame.
pub fn approach_axis(p: &Pose6) -> Vector3<f64> {
    kinematics::pose_to_iso(p).rotation * Vector3::z()
}

/// Rotation of a pose (for callers that only need orientation).
pub fn rotation_of(p: &Pose6) -> UnitQuaternion<f64> {
    kinematics::pose_to_iso(p).rotation
}
