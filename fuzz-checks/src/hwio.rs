//! The arm's and the board's wire formats: XML-RPC and the HTTP under it, the FR5's answers
//! to its getters, the 8083 state frames, and the STM32 serial lines and link.

use crate::input::Input;
use pepper_hwio::effector::link::{EffectorLink, LinkTimeouts};
use pepper_hwio::effector::protocol::{
    decode_command, decode_reply, encode_command, encode_reply, LineSplitter, Reply, MAX_LINE, MAX_WIDTH_MM,
};
use pepper_hwio::fr5::{check_answer, error_code_payload, motion_done_payload, six};
use pepper_hwio::http::{read_response, HttpError, MAX_BODY_BYTES};
use pepper_hwio::state_stream::{decode_frame, encode_frame, FrameDecoder, FRAME_LEN};
use pepper_hwio::xmlrpc::{decode_call, decode_response, encode_call, encode_response, Response, Value};
use std::io::{Cursor, ErrorKind, Read, Write};
use std::time::{Duration, Instant};

/// Whether a value survives encoding (doubles must be finite, XML text must be representable).
fn encodable(v: &Value) -> bool {
    match v {
        Value::Double(d) => d.is_finite(),
        Value::Str(s) => xml_text_ok(s),
        Value::Array(items) => items.iter().all(encodable),
        Value::Struct(m) => m.iter().all(|(k, v)| xml_text_ok(k) && encodable(v)),
        Value::Int(_) | Value::Bool(_) => true,
    }
}

/// Characters XML 1.0 can carry in text.
fn xml_text_ok(s: &str) -> bool {
    s.chars().all(
        |c| matches!(c, '\t' | '\n' | '\r' | '\u{20}'..='\u{D7FF}' | '\u{E000}'..='\u{FFFD}' | '\u{10000}'..),
    )
}

/// A controller's methodResponse: decodes to a clear error or a value that re-encodes to a
/// document decoding to the same value.
pub fn xmlrpc_response(data: &[u8]) {
    if let Ok(Response::Value(v)) = decode_response(data) {
        if encodable(&v) {
            let doc = encode_response(&v).expect("an encodable value encodes");
            let again = decode_response(doc.as_bytes()).expect("our own encoding decodes");
            assert_eq!(again, Response::Value(v), "round trip of {doc}");
        }
    }
}

/// A methodCall (the emulator's side, and anything that speaks to it).
pub fn xmlrpc_call(data: &[u8]) {
    if let Ok(call) = decode_call(data) {
        assert!(!call.method.is_empty());
        if call.params.iter().all(encodable) && xml_text_ok(&call.method) && call.method.trim() == call.method
        {
            let doc = encode_call(&call.method, &call.params).expect("encodable call");
            assert_eq!(
                decode_call(doc.as_bytes()).expect("our own encoding decodes"),
                call
            );
        }
    }
}

/// One HTTP response from the controller's port 20003, as the client reads it.
pub fn http_response(data: &[u8]) {
    let mut c = Cursor::new(data);
    let deadline = Instant::now() + Duration::from_secs(5);
    match read_response(&mut c, deadline) {
        Ok((body, _keep)) => {
            assert!(body.len() <= MAX_BODY_BYTES, "body of {} bytes", body.len());
            assert!(body.len() <= data.len());
        }
        Err(HttpError::TooLarge(n)) => assert!(n > MAX_BODY_BYTES),
        Err(_) => {}
    }
}

/// The answer of every getter the driver uses, from the XML-RPC document up: error-code
/// convention, six-number poses and joints, error codes, motion done.
pub fn fr5_answer(data: &[u8]) {
    let Ok(Response::Value(v)) = decode_response(data) else {
        return;
    };
    let Ok(payload) = check_answer("GetActualTCPPose", v) else {
        return;
    };
    if let Ok(p) = six("GetActualTCPPose", &payload) {
        assert!(p.iter().all(|x| x.is_finite()), "{p:?}");
    }
    let _ = error_code_payload(&payload);
    let _ = motion_done_payload(&payload);
}

/// A burst of bytes from port 8083: a single 433-byte frame and the resynchronising stream
/// decoder, which must find the same frames however the bytes are split into reads.
pub fn state_frames(data: &[u8]) {
    let mut inp = Input::new(data);
    let split_seed = inp.u8();
    let stream = inp.rest();
    if stream.len() >= FRAME_LEN {
        let mut one = [0u8; FRAME_LEN];
        one.copy_from_slice(&stream[..FRAME_LEN]);
        if let Ok(f) = decode_frame(&one) {
            assert!(f.joints_deg.iter().chain(&f.tcp_pose).all(|x| x.is_finite()));
            // Torque travels in milli-N·m: re-encoding rounds, so compare the rest exactly.
            let back = decode_frame(&encode_frame(&f, false)).expect("our own encoding decodes");
            assert_eq!(
                (back.counter, back.joints_deg, back.tcp_pose),
                (f.counter, f.joints_deg, f.tcp_pose)
            );
        }
    }
    let whole = decode_stream(stream, &[stream.len().max(1)]);
    let mut cuts = Vec::new();
    let mut x = u32::from(split_seed) | 1;
    for _ in 0..16 {
        x ^= x << 13;
        x ^= x >> 17;
        x ^= x << 5;
        cuts.push((x % 700) as usize + 1);
    }
    let chunked = decode_stream(stream, &cuts);
    assert_eq!(whole, chunked, "frames depend on how the bytes were split");
}

fn decode_stream(stream: &[u8], chunk_sizes: &[usize]) -> Vec<(u8, bool, [u64; 12])> {
    let mut d = FrameDecoder::default();
    let mut out = Vec::new();
    let mut rest = stream;
    let mut i = 0;
    while !rest.is_empty() {
        let n = chunk_sizes[i % chunk_sizes.len()].min(rest.len());
        i += 1;
        d.push(&rest[..n]);
        rest = &rest[n..];
        while let Some(f) = d.next_frame() {
            let mut bits = [0u64; 12];
            for (b, v) in bits
                .iter_mut()
                .zip(f.frame.joints_deg.iter().chain(&f.frame.tcp_pose))
            {
                *b = v.to_bits();
            }
            out.push((f.frame.counter, f.advanced, bits));
        }
    }
    let s = d.stats;
    assert_eq!(s.frames_ok as usize, out.len());
    out
}

/// Lines from the STM32 (replies) and to it (commands, the emulator's side), and the splitter
/// that cuts the serial byte stream into lines.
pub fn stm32_lines(data: &[u8]) {
    let mut lines = Vec::new();
    let mut split = LineSplitter::default();
    split.push(data, |l| lines.push(l.to_vec()));
    for l in &lines {
        assert!(
            l.len() <= MAX_LINE + 1,
            "a line of {} bytes passed the splitter",
            l.len()
        );
    }
    for line in lines.iter().map(Vec::as_slice).chain([data]) {
        if let Ok((seq, r)) = decode_reply(line) {
            check_reply(&r);
            // Widths travel with one decimal: the first re-encoding rounds, then it is exact.
            let (s1, r1) = decode_reply(encode_reply(seq, &r).as_bytes()).expect("our own encoding decodes");
            assert_eq!(s1, seq);
            let (s2, r2) = decode_reply(encode_reply(s1, &r1).as_bytes()).expect("our own encoding decodes");
            assert_eq!((s2, &r2), (s1, &r1));
        }
        if let Ok((seq, c)) = decode_command(line) {
            assert_ne!(seq, 0);
            let (s1, c1) =
                decode_command(encode_command(seq, &c).as_bytes()).expect("our own encoding decodes");
            assert_eq!((s1, c1.verb()), (seq, c.verb()));
        }
    }
}

fn check_reply(r: &Reply) {
    let w = match r {
        Reply::Done { width_mm, .. } | Reply::Status { width_mm, .. } => *width_mm,
        _ => return,
    };
    assert!(w.is_finite() && (0.0..=MAX_WIDTH_MM).contains(&w), "width {w}");
}

/// A serial port that answers with the fuzz input: segment 0 is there before the first
/// command, segment k arrives after the k-th command; once all is read the port fails, so
/// a run ends at once instead of waiting out every timeout.
struct ScriptedPort {
    segments: Vec<Vec<u8>>,
    unlocked: usize,
    read_pos: (usize, usize),
    written: usize,
}

impl Read for ScriptedPort {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let (seg, off) = self.read_pos;
        if seg >= self.segments.len() {
            return Err(std::io::Error::new(ErrorKind::BrokenPipe, "script ended"));
        }
        if seg > self.unlocked {
            return Err(std::io::Error::new(ErrorKind::TimedOut, "no byte yet"));
        }
        let s = &self.segments[seg];
        let n = (s.len() - off).min(buf.len()).min(7);
        buf[..n].copy_from_slice(&s[off..off + n]);
        self.read_pos = if off + n >= s.len() {
            (seg + 1, 0)
        } else {
            (seg, off + n)
        };
        if n == 0 {
            return Err(std::io::Error::new(ErrorKind::TimedOut, "no byte yet"));
        }
        Ok(n)
    }
}

impl Write for ScriptedPort {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.written += buf.len();
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.unlocked += 1;
        Ok(())
    }
}

/// The host side of the board link driven through a script of commands against replies from
/// the input (segments split at 0xFF): whatever arrives, every call returns, and what it
/// reports is in range.
pub fn effector_link(data: &[u8]) {
    let mut inp = Input::new(data);
    let ops: Vec<u8> = inp.bytes(4).to_vec();
    let segments: Vec<Vec<u8>> = inp
        .rest()
        .split(|b| *b == 0xFF)
        .map(<[u8]>::to_vec)
        .take(12)
        .collect();
    let port = ScriptedPort {
        segments,
        unlocked: 0,
        read_pos: (0, 0),
        written: 0,
    };
    let timeouts = LinkTimeouts {
        reply: Duration::from_millis(2),
        actuation: Duration::from_millis(3),
        heartbeat: Duration::from_millis(1),
    };
    let max_width_mm = 60.0;
    let mut link = EffectorLink::new(port, timeouts, max_width_mm);
    for op in ops {
        match op % 8 {
            0 => {
                if let Ok(w) = link.open(f64::from(op / 8) * 2.0, None) {
                    assert!(
                        w.is_finite() && (0.0..=MAX_WIDTH_MM).contains(&w),
                        "open reached {w}"
                    );
                }
            }
            1 => {
                if let Ok(r) = link.close(None) {
                    assert!(r.width_mm.is_finite() && r.width_mm >= 0.0, "{r:?}");
                }
            }
            2 => {
                let _ = link.release(None);
            }
            3 => {
                let _ = link.stop();
            }
            4 => {
                if let Ok(s) = link.status() {
                    assert!(s.width_mm.is_finite() && s.width_mm >= 0.0, "{s:?}");
                }
            }
            5 => {
                let _ = link.ping();
            }
            6 => {
                let _ = link.reset();
            }
            _ => {
                let _ = link.heartbeat_if_due();
            }
        }
    }
    let s = link.stats();
    assert!(s.replies_ok <= s.sent * 2, "{s:?}");
}
