//! The Fairino FR5 driver: typed XML-RPC commands (controller software v3.8.x) and the
//! state stream, with the motion interlocks.
//!
//! Every command answers an error code (0 = success), alone or as the first element of an
//! array. Getters answer 14 while the controller is faulted; `GetInverseKin` answers 112
//! for an unreachable target; an unknown method is fault -506, a wrong arity -502.
//! No motion command leaves this driver while the controller reports a fault or the state
//! stream is stale. `system.*` introspection is never sent (it is reported to power off a
//! real controller).

use crate::rpc::{RpcClient, RpcError};
use crate::state_stream::{StateSample, StateStream, StreamStats};
use crate::xmlrpc::Value;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Controller error code: command refused because the controller is faulted.
pub const ERR_FAULTED: i32 = 14;
/// Controller error code: no inverse-kinematics solution.
pub const ERR_IK_UNREACHABLE: i32 = 112;
/// XML-RPC fault: no such method.
pub const FAULT_UNKNOWN_METHOD: i32 = -506;
/// XML-RPC fault: wrong number of parameters.
pub const FAULT_WRONG_ARITY: i32 = -502;

/// A pose: x, y, z mm, rx, ry, rz deg (Fairino's fixed-axis XYZ Euler angles).
pub type Pose6 = [f64; 6];
pub type Joints6 = [f64; 6];

#[derive(Debug, thiserror::Error)]
pub enum Fr5Error {
    #[error(transparent)]
    Rpc(RpcError),
    #[error("{method}: no such method on this controller (fault -506: {message})")]
    UnknownMethod { method: String, message: String },
    #[error("{method}: wrong number of parameters (fault -502: {message})")]
    WrongArity { method: String, message: String },
    #[error("{method}: controller refused: it is faulted (error 14)")]
    ControllerFaulted { method: String },
    #[error("{method}: target unreachable (error 112)")]
    IkUnreachable { method: String },
    #[error("{method}: controller error {code}")]
    Code { method: String, code: i32 },
    #[error("{method}: unexpected answer: {what}")]
    BadAnswer { method: String, what: String },
    #[error("motion refused: the controller reports fault main={main} sub={sub}")]
    Faulted { main: i32, sub: i32 },
    #[error("motion refused: the state stream is stale ({0})")]
    StreamStale(String),
    #[error("invalid argument: {0}")]
    InvalidArgument(String),
    #[error("motion not done within {0:?}")]
    MotionTimeout(Duration),
    #[error("aborted by a safety stop")]
    Aborted,
}

impl Fr5Error {
    /// True when the error came from the transport (the controller may be unreachable).
    pub fn is_transport(&self) -> bool {
        matches!(self, Fr5Error::Rpc(RpcError::Transport { .. }))
    }
}

impl From<RpcError> for Fr5Error {
    fn from(e: RpcError) -> Self {
        match e {
            RpcError::Fault {
                method,
                code: FAULT_UNKNOWN_METHOD,
                message,
            } => Fr5Error::UnknownMethod { method, message },
            RpcError::Fault {
                method,
                code: FAULT_WRONG_ARITY,
                message,
            } => Fr5Error::WrongArity { method, message },
            other => Fr5Error::Rpc(other),
        }
    }
}

fn code_error(method: &str, code: i32) -> Fr5Error {
    match code {
        ERR_FAULTED => Fr5Error::ControllerFaulted {
            method: method.into(),
        },
        ERR_IK_UNREACHABLE => Fr5Error::IkUnreachable {
            method: method.into(),
        },
        c => Fr5Error::Code {
            method: method.into(),
            code: c,
        },
    }
}

/// Splits an answer into its error code and payload, mapping non-zero codes to errors.
pub fn check_answer(method: &str, v: Value) -> Result<Vec<Value>, Fr5Error> {
    let bad = |what: String| Fr5Error::BadAnswer {
        method: method.into(),
        what,
    };
    match v {
        Value::Int(0) => Ok(Vec::new()),
        Value::Int(c) => Err(code_error(method, c)),
        Value::Array(mut items) => {
            if items.is_empty() {
                return Err(bad("empty array".into()));
            }
            let code = items[0]
                .as_i32()
                .ok_or_else(|| bad(format!("error code is a {}", items[0].type_name())))?;
            if code != 0 {
                return Err(code_error(method, code));
            }
            items.remove(0);
            Ok(items)
        }
        other => Err(bad(format!("a {}", other.type_name()))),
    }
}

/// The six finite numbers of a pose or joint answer's payload.
pub fn six(method: &str, payload: &[Value]) -> Result<[f64; 6], Fr5Error> {
    if payload.len() < 6 {
        return Err(Fr5Error::BadAnswer {
            method: method.into(),
            what: format!("{} values, expected 6", payload.len()),
        });
    }
    let mut out = [0.0; 6];
    for (i, v) in payload[..6].iter().enumerate() {
        out[i] = v
            .as_f64()
            .filter(|x| x.is_finite())
            .ok_or_else(|| Fr5Error::BadAnswer {
                method: method.into(),
                what: format!("element {i} is not a finite number"),
            })?;
    }
    Ok(out)
}

/// `GetRobotErrorCode`'s payload: `(main, sub)`.
pub fn error_code_payload(p: &[Value]) -> Result<(i32, i32), Fr5Error> {
    match p {
        [m, s, ..] => match (m.as_i32(), s.as_i32()) {
            (Some(m), Some(s)) => Ok((m, s)),
            _ => Err(Fr5Error::BadAnswer {
                method: "GetRobotErrorCode".into(),
                what: "main/sub are not ints".into(),
            }),
        },
        _ => Err(Fr5Error::BadAnswer {
            method: "GetRobotErrorCode".into(),
            what: format!("{} values, expected 2", p.len()),
        }),
    }
}

/// `GetRobotMotionDone`'s payload: 1 when the motion has finished.
pub fn motion_done_payload(p: &[Value]) -> Result<bool, Fr5Error> {
    match p.first().and_then(Value::as_i32) {
        Some(0) => Ok(false),
        Some(1) => Ok(true),
        _ => Err(Fr5Error::BadAnswer {
            method: "GetRobotMotionDone".into(),
            what: "expected [0, 0|1]".into(),
        }),
    }
}

fn finite(what: &str, v: &[f64]) -> Result<(), Fr5Error> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(Fr5Error::InvalidArgument(format!("{what} is not finite")))
    }
}

/// `GetInverseKin` reference: absolute base-frame pose, relative in base, relative in tool.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(i32)]
pub enum IkKind {
    Absolute = 0,
    RelativeBase = 1,
    RelativeTool = 2,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(i32)]
pub enum RobotMode {
    Automatic = 0,
    Manual = 1,
}

/// The largest MoveL smoothing radius the SDK documents (`blendR` 0-1000 mm).
pub const MOVEL_BLEND_R_MAX_MM: f64 = 1000.0;
/// The largest MoveJ smoothing time the SDK documents (`blendT` 0-500 ms).
pub const MOVEJ_BLEND_T_MAX_MS: f64 = 500.0;

/// Every field of the 33-element MoveL array, in wire order.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MoveL {
    /// An IK solution for `desc_pos` (from `GetInverseKin`).
    pub joint_pos: Joints6,
    pub desc_pos: Pose6,
    pub tool: i32,
    pub user: i32,
    /// Percent of the maximum speed.
    pub vel: f64,
    pub acc: f64,
    pub ovl: f64,
    /// Blend radius mm; -1 blocks inside the controller until the move ends (never used:
    /// it would hold the one command connection and make a stop impossible).
    pub blend_r: f64,
    pub blend_mode: i32,
    pub exaxis_pos: [f64; 4],
    pub search: i32,
    pub offset_flag: i32,
    pub offset_pos: [f64; 6],
    pub oacc: f64,
    /// 0 = vel/acc in percent.
    pub vel_acc_param_mode: i32,
}

impl MoveL {
    pub fn new(joint_pos: Joints6, desc_pos: Pose6, vel: f64) -> Self {
        Self {
            joint_pos,
            desc_pos,
            tool: 0,
            user: 0,
            vel,
            acc: 0.0,
            ovl: 100.0,
            blend_r: 0.0,
            blend_mode: 0,
            exaxis_pos: [0.0; 4],
            search: 0,
            offset_flag: 0,
            offset_pos: [0.0; 6],
            oacc: 100.0,
            vel_acc_param_mode: 0,
        }
    }

    /// The one flat 33-element array the controller expects.
    pub fn to_wire(&self) -> Value {
        let mut a = Vec::with_capacity(33);
        a.extend(self.joint_pos.iter().map(|v| Value::Double(*v)));
        a.extend(self.desc_pos.iter().map(|v| Value::Double(*v)));
        a.push(Value::Int(self.tool));
        a.push(Value::Int(self.user));
        a.push(Value::Double(self.vel));
        a.push(Value::Double(self.acc));
        a.push(Value::Double(self.ovl));
        a.push(Value::Double(self.blend_r));
        a.push(Value::Int(self.blend_mode));
        a.extend(self.exaxis_pos.iter().map(|v| Value::Double(*v)));
        a.push(Value::Int(self.search));
        a.push(Value::Int(self.offset_flag));
        a.extend(self.offset_pos.iter().map(|v| Value::Double(*v)));
        a.push(Value::Double(self.oacc));
        a.push(Value::Int(self.vel_acc_param_mode));
        Value::Array(a)
    }

    /// Parses the wire array (the emulator's side).
    pub fn from_wire(v: &[Value]) -> Option<Self> {
        if v.len() != 33 {
            return None;
        }
        let f = |i: usize| v[i].as_f64().filter(|x| x.is_finite());
        let n = |i: usize| v[i].as_i32().or_else(|| v[i].as_f64().map(|x| x as i32));
        let arr = |s: usize, out: &mut [f64]| -> Option<()> {
            for (k, o) in out.iter_mut().enumerate() {
                *o = f(s + k)?;
            }
            Some(())
        };
        let mut m = MoveL::new([0.0; 6], [0.0; 6], 0.0);
        arr(0, &mut m.joint_pos)?;
        arr(6, &mut m.desc_pos)?;
        m.tool = n(12)?;
        m.user = n(13)?;
        m.vel = f(14)?;
        m.acc = f(15)?;
        m.ovl = f(16)?;
        m.blend_r = f(17)?;
        m.blend_mode = n(18)?;
        arr(19, &mut m.exaxis_pos)?;
        m.search = n(23)?;
        m.offset_flag = n(24)?;
        arr(25, &mut m.offset_pos)?;
        m.oacc = f(31)?;
        m.vel_acc_param_mode = n(32)?;
        Some(m)
    }
}

/// MoveJ's 11 wire parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MoveJ {
    pub joint_pos: Joints6,
    /// The forward-kinematics pose of `joint_pos`.
    pub desc_pos: Pose6,
    pub tool: i32,
    pub user: i32,
    pub vel: f64,
    pub acc: f64,
    pub ovl: f64,
    pub exaxis_pos: [f64; 4],
    /// Smoothing time into the next queued move, ms: 0-500 (the SDK's `blendT`; a time, not
    /// a radius). -1 blocks inside the controller until the move ends (never sent, as
    /// `blendR < 0`). 0 stops at the target.
    pub blend_t: f64,
    pub offset_flag: i32,
    pub offset_pos: [f64; 6],
}

impl MoveJ {
    pub fn new(joint_pos: Joints6, desc_pos: Pose6, vel: f64) -> Self {
        Self {
            joint_pos,
            desc_pos,
            tool: 0,
            user: 0,
            vel,
            acc: 0.0,
            ovl: 100.0,
            exaxis_pos: [0.0; 4],
            blend_t: 0.0,
            offset_flag: 0,
            offset_pos: [0.0; 6],
        }
    }

    pub fn to_wire(&self) -> Vec<Value> {
        vec![
            Value::doubles(&self.joint_pos),
            Value::doubles(&self.desc_pos),
            Value::Int(self.tool),
            Value::Int(self.user),
            Value::Double(self.vel),
            Value::Double(self.acc),
            Value::Double(self.ovl),
            Value::doubles(&self.exaxis_pos),
            Value::Double(self.blend_t),
            Value::Int(self.offset_flag),
            Value::doubles(&self.offset_pos),
        ]
    }
}

/// Whether a move ended or was cut short.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MotionEnd {
    Done,
    Aborted,
}

/// Connection settings of the driver.
#[derive(Debug, Clone)]
pub struct Fr5Settings {
    pub host: String,
    pub rpc_port: u16,
    pub state_port: u16,
    pub call_timeout: Duration,
    pub stream_stale: Duration,
}

impl Fr5Settings {
    pub fn from_config(c: &pepper_config::ArmConfig) -> Self {
        Self {
            host: c.controller_host.clone(),
            rpc_port: c.rpc_port,
            state_port: c.state_port,
            call_timeout: Duration::from_millis(c.call_timeout_ms),
            stream_stale: Duration::from_millis(c.stream_stale_ms),
        }
    }
}

/// The FR5 driver: one command connection and the state stream.
pub struct Fr5 {
    rpc: RpcClient,
    stream: StateStream,
    /// Motion commands sent (for diagnostics).
    motions_sent: u64,
}

impl Fr5 {
    /// Starts the state stream reader and prepares the command connection (connected on the
    /// first call).
    pub fn new(s: &Fr5Settings) -> Self {
        Self {
            rpc: RpcClient::new(&s.host, s.rpc_port, s.call_timeout),
            stream: StateStream::start(&s.host, s.state_port, s.stream_stale),
            motions_sent: 0,
        }
    }

    pub fn stream(&self) -> &StateStream {
        &self.stream
    }

    pub fn stream_stats(&self) -> StreamStats {
        self.stream.stats()
    }

    pub fn rpc_stats(&self) -> crate::http::HttpStats {
        self.rpc.stats()
    }

    pub fn is_connected(&self) -> bool {
        self.rpc.is_connected()
    }

    pub fn motions_sent(&self) -> u64 {
        self.motions_sent
    }

    /// A raw call with the error-code convention applied (for bring-up tools and tests).
    pub fn call(&mut self, method: &str, params: &[Value], idempotent: bool) -> Result<Vec<Value>, Fr5Error> {
        let v = self.rpc.call(method, params, idempotent)?;
        check_answer(method, v)
    }

    // ------------------------------------------------------------------ getters

    pub fn get_inverse_kin(
        &mut self,
        kind: IkKind,
        desc_pos: &Pose6,
        config: i32,
    ) -> Result<Joints6, Fr5Error> {
        finite("desc_pos", desc_pos)?;
        let p = self.call(
            "GetInverseKin",
            &[
                Value::Int(kind as i32),
                Value::doubles(desc_pos),
                Value::Int(config),
            ],
            true,
        )?;
        six("GetInverseKin", &p)
    }

    pub fn get_forward_kin(&mut self, joints: &Joints6) -> Result<Pose6, Fr5Error> {
        finite("joints", joints)?;
        let p = self.call("GetForwardKin", &[Value::doubles(joints)], true)?;
        six("GetForwardKin", &p)
    }

    /// `flag`: 0 = blocking, 1 = non-blocking (the SDK's meaning).
    pub fn get_actual_tcp_pose(&mut self, flag: i32) -> Result<Pose6, Fr5Error> {
        let p = self.call("GetActualTCPPose", &[Value::Int(flag)], true)?;
        six("GetActualTCPPose", &p)
    }

    pub fn get_actual_joint_pos_degree(&mut self, flag: i32) -> Result<Joints6, Fr5Error> {
        let p = self.call("GetActualJointPosDegree", &[Value::Int(flag)], true)?;
        six("GetActualJointPosDegree", &p)
    }

    /// `(main, sub)`; `(0, 0)` = no fault.
    pub fn get_robot_error_code(&mut self) -> Result<(i32, i32), Fr5Error> {
        let p = self.call("GetRobotErrorCode", &[], true)?;
        error_code_payload(&p)
    }

    pub fn get_robot_motion_done(&mut self) -> Result<bool, Fr5Error> {
        let p = self.call("GetRobotMotionDone", &[], true)?;
        motion_done_payload(&p)
    }

    // ------------------------------------------------------------- state changes

    /// Stops MoveL/MoveJ within the controller's deceleration. Never gated: a stop always
    /// goes out, and is repeated after a lost connection (it is idempotent).
    pub fn stop_motion(&mut self) -> Result<(), Fr5Error> {
        self.call("StopMotion", &[], true).map(|_| ())
    }

    pub fn reset_all_error(&mut self) -> Result<(), Fr5Error> {
        self.call("ResetAllError", &[], true).map(|_| ())
    }

    pub fn robot_enable(&mut self, on: bool) -> Result<(), Fr5Error> {
        self.call("RobotEnable", &[Value::Int(i32::from(on))], true)
            .map(|_| ())
    }

    pub fn mode(&mut self, mode: RobotMode) -> Result<(), Fr5Error> {
        self.call("Mode", &[Value::Int(mode as i32)], true).map(|_| ())
    }

    /// Global speed override, 1-100 percent.
    pub fn set_speed(&mut self, percent: i32) -> Result<(), Fr5Error> {
        if !(1..=100).contains(&percent) {
            return Err(Fr5Error::InvalidArgument(format!(
                "speed {percent}% outside 1-100"
            )));
        }
        self.call("SetSpeed", &[Value::Int(percent)], true).map(|_| ())
    }

    // -------------------------------------------------------------------- motion

    /// The interlock in front of every motion command: a fresh state stream and no fault.
    pub fn check_motion_allowed(&mut self) -> Result<StateSample, Fr5Error> {
        let sample = match self.stream.fresh() {
            Some(s) => s,
            None => {
                let why = match self.stream.latest() {
                    Some(s) => format!(
                        "last valid frame {} ms ago, limit {} ms",
                        s.received.elapsed().as_millis(),
                        self.stream.stale_after().as_millis()
                    ),
                    None => "no valid frame received yet".into(),
                };
                return Err(Fr5Error::StreamStale(why));
            }
        };
        let (main, sub) = self.get_robot_error_code()?;
        if main != 0 || sub != 0 {
            return Err(Fr5Error::Faulted { main, sub });
        }
        Ok(sample)
    }

    fn check_speed(vel: f64) -> Result<(), Fr5Error> {
        if vel.is_finite() && vel > 0.0 && vel <= 100.0 {
            Ok(())
        } else {
            Err(Fr5Error::InvalidArgument(format!("vel {vel} outside (0, 100]")))
        }
    }

    /// Linear move (non-blocking: poll [`Fr5::wait_motion_done`]).
    pub fn move_l(&mut self, m: &MoveL) -> Result<(), Fr5Error> {
        finite("joint_pos", &m.joint_pos)?;
        finite("desc_pos", &m.desc_pos)?;
        Self::check_speed(m.vel)?;
        if m.blend_r < 0.0 {
            return Err(Fr5Error::InvalidArgument(
                "blendR < 0 blocks the controller's command channel".into(),
            ));
        }
        // The SDK's range for the smoothing radius.
        if !(m.blend_r.is_finite() && m.blend_r <= MOVEL_BLEND_R_MAX_MM) {
            return Err(Fr5Error::InvalidArgument(format!(
                "blendR {} outside [0, {MOVEL_BLEND_R_MAX_MM}] mm",
                m.blend_r
            )));
        }
        self.check_motion_allowed()?;
        self.motions_sent += 1;
        // Not idempotent: a lost answer is reported, never re-sent.
        let v = self.rpc.call("MoveL", &[m.to_wire()], false)?;
        check_answer("MoveL", v).map(|_| ())
    }

    /// Joint move (non-blocking).
    pub fn move_j(&mut self, m: &MoveJ) -> Result<(), Fr5Error> {
        finite("joint_pos", &m.joint_pos)?;
        finite("desc_pos", &m.desc_pos)?;
        Self::check_speed(m.vel)?;
        // Never -1 (blocks the one command connection); the SDK's smoothing range otherwise.
        if !(m.blend_t.is_finite() && (0.0..=MOVEJ_BLEND_T_MAX_MS).contains(&m.blend_t)) {
            return Err(Fr5Error::InvalidArgument(format!(
                "blendT {} outside [0, {MOVEJ_BLEND_T_MAX_MS}] ms",
                m.blend_t
            )));
        }
        self.check_motion_allowed()?;
        self.motions_sent += 1;
        let v = self.rpc.call("MoveJ", &m.to_wire(), false)?;
        check_answer("MoveJ", v).map(|_| ())
    }

    /// Polls until the controller reports the motion done. Stops the arm and returns an
    /// error on a fault, a stale stream or the timeout; returns `Aborted` (after StopMotion)
    /// when `abort` is raised.
    pub fn wait_motion_done(&mut self, timeout: Duration, abort: &AtomicBool) -> Result<MotionEnd, Fr5Error> {
        let end = Instant::now() + timeout;
        // Let the controller register the new motion before the first poll.
        std::thread::sleep(Duration::from_millis(10));
        loop {
            if abort.load(Ordering::SeqCst) {
                self.stop_motion()?;
                return Ok(MotionEnd::Aborted);
            }
            if !self.stream.is_fresh() {
                let _ = self.stop_motion();
                return Err(Fr5Error::StreamStale("stream went stale during motion".into()));
            }
            let (main, sub) = self.get_robot_error_code()?;
            if main != 0 || sub != 0 {
                return Err(Fr5Error::Faulted { main, sub });
            }
            if self.get_robot_motion_done()? {
                return Ok(MotionEnd::Done);
            }
            if Instant::now() >= end {
                let _ = self.stop_motion();
                return Err(Fr5Error::MotionTimeout(timeout));
            }
            // Poll the controller every 15 ms, the abort flag every 3 ms: a safety stop goes
            // out within a few ms of being raised.
            for _ in 0..5 {
                if abort.load(Ordering::SeqCst) {
                    break;
                }
                std::thread::sleep(Duration::from_millis(3));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn movel_wire_layout_is_33_flat_elements() {
        let mut m = MoveL::new(
            [1.0, 2.0, 3.0, 4.0, 5.0, 6.0],
            [10.0, 20.0, 30.0, -90.0, 0.5, 7.0],
            30.0,
        );
        m.tool = 1;
        m.user = 2;
        m.acc = 40.0;
        m.blend_mode = 1;
        m.exaxis_pos = [0.1, 0.2, 0.3, 0.4];
        m.offset_pos = [9.0; 6];
        let w = m.to_wire();
        let a = w.as_array().unwrap();
        assert_eq!(a.len(), 33);
        assert_eq!(a[0], Value::Double(1.0));
        assert_eq!(a[6], Value::Double(10.0));
        assert_eq!(a[12], Value::Int(1)); // tool
        assert_eq!(a[13], Value::Int(2)); // user
        assert_eq!(a[14], Value::Double(30.0)); // vel
        assert_eq!(a[15], Value::Double(40.0)); // acc
        assert_eq!(a[16], Value::Double(100.0)); // ovl
        assert_eq!(a[17], Value::Double(0.0)); // blendR
        assert_eq!(a[18], Value::Int(1)); // blendMode
        assert_eq!(a[19], Value::Double(0.1)); // exaxis_pos[0]
        assert_eq!(a[23], Value::Int(0)); // search
        assert_eq!(a[24], Value::Int(0)); // offset_flag
        assert_eq!(a[25], Value::Double(9.0)); // offset_pos[0]
        assert_eq!(a[31], Value::Double(100.0)); // oacc
        assert_eq!(a[32], Value::Int(0)); // velAccParamMode
        assert_eq!(MoveL::from_wire(a), Some(m));
        assert_eq!(MoveL::from_wire(&a[..32]), None);
    }

    #[test]
    fn answers_map_to_typed_errors() {
        assert!(check_answer("X", Value::Int(0)).unwrap().is_empty());
        assert!(matches!(
            check_answer("X", Value::Int(14)),
            Err(Fr5Error::ControllerFaulted { .. })
        ));
        let a = Value::Array(vec![Value::Int(112), Value::Double(0.0)]);
        assert!(matches!(
            check_answer("GetInverseKin", a),
            Err(Fr5Error::IkUnreachable { .. })
        ));
        assert!(matches!(
            check_answer("X", Value::Int(3)),
            Err(Fr5Error::Code { code: 3, .. })
        ));
        assert!(matches!(
            check_answer("X", Value::Array(vec![])),
            Err(Fr5Error::BadAnswer { .. })
        ));
        assert!(matches!(
            check_answer("X", Value::Array(vec![Value::Str("0".into())])),
            Err(Fr5Error::BadAnswer { .. })
        ));
        assert!(matches!(
            check_answer("X", Value::Bool(true)),
            Err(Fr5Error::BadAnswer { .. })
        ));
        let ok = check_answer("X", Value::Array(vec![Value::Int(0), Value::Int(5)])).unwrap();
        assert_eq!(ok, vec![Value::Int(5)]);
        assert!(matches!(
            six("X", &vec![Value::Double(1.0); 5]),
            Err(Fr5Error::BadAnswer { .. })
        ));
        let mut v = vec![Value::Double(1.0); 6];
        v[2] = Value::Str("x".into());
        assert!(matches!(six("X", &v), Err(Fr5Error::BadAnswer { .. })));
        let f: Fr5Error = RpcError::Fault {
            method: "GetDO".into(),
            code: -506,
            message: "no".into(),
        }
        .into();
        assert!(matches!(f, Fr5Error::UnknownMethod { .. }));
        let f: Fr5Error = RpcError::Fault {
            method: "MoveL".into(),
            code: -502,
            message: "no".into(),
        }
        .into();
        assert!(matches!(f, Fr5Error::WrongArity { .. }));
    }
}
