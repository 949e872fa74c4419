//! The XML-RPC command port: connections, the HTTP framing, and method dispatch with the
//! controller's fault codes.

use super::motion::{queue_joint_move, queue_linear_move};
use super::*;

pub(super) fn numbers<const N: usize>(a: &[Value]) -> Option<[f64; N]> {
    if a.len() != N {
        return None;
    }
    let mut out = [0.0; N];
    for (o, v) in out.iter_mut().zip(a) {
        *o = v.as_f64().filter(|x| x.is_finite())?;
    }
    Some(out)
}

pub(super) enum Answer {
    Value(Value),
    Fault(i32, String),
    /// Close the connection without answering.
    Hang,
}

pub(super) fn code(c: i32) -> Answer {
    Answer::Value(Value::Int(c))
}

pub(super) fn with_code(c: i32, payload: &[f64]) -> Answer {
    let mut a = vec![Value::Int(c)];
    a.extend(payload.iter().map(|v| Value::Double(*v)));
    Answer::Value(Value::Array(a))
}

pub(super) fn arity(method: &str, params: &[Value], n: usize) -> Result<(), Answer> {
    if params.len() == n {
        Ok(())
    } else {
        Err(Answer::Fault(
            pepper_hwio::fr5::FAULT_WRONG_ARITY,
            format!("{method} expects {n} parameters, got {}", params.len()),
        ))
    }
}

pub(super) fn bad_param(method: &str, what: &str) -> Answer {
    Answer::Fault(pepper_hwio::fr5::FAULT_WRONG_ARITY, format!("{method}: {what}"))
}

/// A getter's answer: code 14 and zeros while faulted (as the real controller answers), else 0
/// and the value.
fn getter_answer(faulted: bool, value: &[f64; 6]) -> Answer {
    if faulted {
        with_code(14, &[0.0; 6])
    } else {
        with_code(0, value)
    }
}

/// Parameter `i` (present: the arity is checked first) as an int; `what` says what it must be.
fn int_at(method: &str, p: &[Value], i: usize, what: &str) -> Result<i32, Answer> {
    p[i].as_i32().ok_or_else(|| bad_param(method, what))
}

/// Parameter `i` as a number.
fn number_at(method: &str, p: &[Value], i: usize, what: &str) -> Result<f64, Answer> {
    p[i].as_f64().ok_or_else(|| bad_param(method, what))
}

/// Parameter `i` as an array of six finite numbers (joints or a pose).
fn six_at(method: &str, p: &[Value], i: usize, what: &str) -> Result<[f64; 6], Answer> {
    p[i].as_array()
        .and_then(numbers::<6>)
        .ok_or_else(|| bad_param(method, what))
}

pub(super) fn dispatch(sh: &Shared, method: &str, params: &[Value]) -> Answer {
    match dispatch_inner(sh, method, params) {
        Ok(a) | Err(a) => a,
    }
}

pub(super) fn dispatch_inner(sh: &Shared, method: &str, p: &[Value]) -> Result<Answer, Answer> {
    let cfg = &sh.cfg;
    let mut s = sh.lock();
    s.record.push(RecordedCommand {
        at: sh.started.elapsed(),
        method: method.into(),
        params: p.to_vec(),
        tool: cfg.tool,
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
            getter_answer(faulted, &s.joints)
        }
        "GetActualTCPPose" => {
            arity(method, p, 1)?;
            getter_answer(faulted, &cfg.tool.tcp_pose(&s.joints))
        }
        "GetForwardKin" => {
            arity(method, p, 1)?;
            let j = six_at(method, p, 0, "expects 6 joint values")?;
            with_code(0, &cfg.tool.tcp_pose(&j))
        }
        "GetInverseKin" => {
            arity(method, p, 3)?;
            let kind = int_at(method, p, 0, "type must be an int")?;
            let pose = six_at(method, p, 1, "expects a 6-element pose")?;
            let current = cfg.tool.tcp_iso(&s.joints);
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
                match cfg.tool.inverse(&target, &s.joints) {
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
            let j = six_at(method, p, 0, "joint_pos must be 6 numbers")?;
            let vel = number_at(method, p, 4, "vel must be a number")?;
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
            let on = int_at(method, p, 0, "state must be 0 or 1")?;
            s.enabled = on == 1;
            if !s.enabled {
                s.motion = None;
                s.queue.clear();
            }
            code(0)
        }
        "Mode" => {
            arity(method, p, 1)?;
            let m = int_at(method, p, 0, "state must be 0 or 1")?;
            s.automatic = m == 0;
            code(0)
        }
        "SetSpeed" => {
            arity(method, p, 1)?;
            let v = number_at(method, p, 0, "vel must be a number")?;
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

pub(super) fn rpc_accept(l: TcpListener, sh: Arc<Shared>) {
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

pub(super) fn find(h: &[u8], n: &[u8]) -> Option<usize> {
    h.windows(n.len()).position(|w| w == n)
}

/// Serves keep-alive HTTP POSTs on one connection.
pub(super) fn serve_rpc(mut conn: TcpStream, sh: &Shared) {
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
