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

mod motion;
mod rpc;
mod stream;

use super::kinematics::{self, Joints6, Pose6, Tool};
use motion::{motion_loop, Motion};
use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use pepper_hwio::fr5::MoveL;
use pepper_hwio::state_stream::{encode_frame, StateFrame};
use pepper_hwio::xmlrpc::{self, Value};
use rpc::{numbers, rpc_accept};
use std::collections::VecDeque;
use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use stream::stream_accept;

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
    /// Where the arm starts (a TCP pose, solved by IK).
    pub initial_pose: Pose6,
    /// The active tool coordinate system: every pose on the wire is a TCP pose.
    pub tool: Tool,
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
            tool: Tool::new(pepper_config::ArmConfig::default().tcp_in_flange_mm),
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
    /// The tool the controller worked with (a MoveJ's joints mean this TCP pose).
    pub tool: Tool,
}

impl RecordedCommand {
    pub fn is_motion(&self) -> bool {
        is_motion_method(&self.method)
    }

    /// The Cartesian target of a MoveL, or the TCP pose of a MoveJ target.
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
                .map(|j| self.tool.tcp_pose(&j)),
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

impl State {
    /// A controller standing at `joints`, no motion, no fault injected.
    fn at(joints: Joints6, enabled: bool, speed_percent: f64) -> Self {
        State {
            joints,
            enabled,
            automatic: enabled,
            speed_percent,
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
        }
    }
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
    /// `base_T_tool` (the TCP) as an isometry (mm).
    pub fn base_T_tool(&self) -> Isometry3<f64> {
        let j = self.shared.lock().joints;
        self.shared.cfg.tool.tcp_iso(&j)
    }

    /// The joints now, degrees.
    pub fn joints(&self) -> Joints6 {
        self.shared.lock().joints
    }

    /// The tool the controller works with.
    pub fn tool(&self) -> Tool {
        self.shared.cfg.tool
    }

    /// `base_T_tool`, row-major 4x4 (mm).
    pub fn base_T_tool_row_major(&self) -> [f64; 16] {
        kinematics::iso_to_row_major(&self.base_T_tool())
    }

    pub fn snapshot(&self) -> ArmSnapshot {
        snapshot(&self.shared.lock(), &self.shared.cfg.tool)
    }
}

fn snapshot(s: &State, tool: &Tool) -> ArmSnapshot {
    ArmSnapshot {
        joints_deg: s.joints,
        tcp_pose: tool.tcp_pose(&s.joints),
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
        let joints = cfg
            .tool
            .inverse(&cfg.initial_pose, &[90.0, -90.0, 90.0, -90.0, -90.0, 0.0])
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
            state: Mutex::new(State::at(joints, enabled, 100.0)),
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
        snapshot(&self.shared.lock(), &self.shared.cfg.tool)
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

/// The approach axis (tool +Z) of a pose, in the base frame.
pub fn approach_axis(p: &Pose6) -> Vector3<f64> {
    kinematics::pose_to_iso(p).rotation * Vector3::z()
}

/// Rotation of a pose (for callers that only need orientation).
pub fn rotation_of(p: &Pose6) -> UnitQuaternion<f64> {
    kinematics::pose_to_iso(p).rotation
}
