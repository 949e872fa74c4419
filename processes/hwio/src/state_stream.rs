//! The FR5 real-time state stream (TCP port 8083, controller software v3.8.x).
//!
//! Layout (433 bytes, little-endian; see docs/hwio.md):
//! `0x5A 0x5A`, frame counter (u8), data length (u16 = 426), program state (u8), ...,
//! joints deg at 8 (6 x f64), TCP pose at 56 (x, y, z mm, rx, ry, rz deg; 6 x f64), joint
//! torque at 108 (milli-N·m), loaded program at 156 (20 bytes), force/torque at 184,
//! checksum at 431 (u16 = sum of bytes 0..431, wrapping). A frame with a bad checksum or
//! length is counted and dropped, never used.

use std::io::{ErrorKind, Read};
use std::net::{Shutdown, TcpStream, ToSocketAddrs};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

pub const FRAME_LEN: usize = 433;
pub const DATA_LEN: u16 = 426;
pub const HEADER: [u8; 2] = [0x5A, 0x5A];
pub const COUNTER_OFF: usize = 2;
pub const LENGTH_OFF: usize = 3;
pub const PROGRAM_STATE_OFF: usize = 5;
pub const JOINTS_OFF: usize = 8;
pub const TCP_OFF: usize = 56;
pub const TORQUE_OFF: usize = 108;
pub const PROGRAM_OFF: usize = 156;
pub const PROGRAM_LEN: usize = 20;
pub const FT_OFF: usize = 184;
pub const CHECKSUM_OFF: usize = 5 + DATA_LEN as usize;
/// The frame carries joint torque in milli-N·m (the RPC reports N·m).
pub const TORQUE_SCALE: f64 = 1000.0;

/// One decoded state frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StateFrame {
    pub counter: u8,
    pub program_state: u8,
    pub joints_deg: [f64; 6],
    /// x, y, z mm, rx, ry, rz deg in the base frame.
    pub tcp_pose: [f64; 6],
    /// N·m (converted from the frame's milli-N·m).
    pub joint_torque_nm: [f64; 6],
    pub force_torque: [f64; 6],
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    #[error("frame does not start with 0x5A5A")]
    BadHeader,
    #[error("declared data length {0}, expected {DATA_LEN}")]
    BadLength(u16),
    #[error("checksum 0x{got:04x}, computed 0x{computed:04x}")]
    BadChecksum { got: u16, computed: u16 },
    #[error("non-finite joint or pose value")]
    NonFinite,
}

pub fn checksum(bytes: &[u8]) -> u16 {
    bytes.iter().fold(0u16, |a, b| a.wrapping_add(u16::from(*b)))
}

fn read6(buf: &[u8; FRAME_LEN], off: usize) -> [f64; 6] {
    let mut out = [0.0; 6];
    for (i, v) in out.iter_mut().enumerate() {
        let mut b = [0u8; 8];
        b.copy_from_slice(&buf[off + 8 * i..off + 8 * i + 8]);
        *v = f64::from_le_bytes(b);
    }
    out
}

fn write6(buf: &mut [u8; FRAME_LEN], off: usize, v: &[f64; 6]) {
    for (i, x) in v.iter().enumerate() {
        buf[off + 8 * i..off + 8 * i + 8].copy_from_slice(&x.to_le_bytes());
    }
}

/// Decodes one 433-byte frame.
pub fn decode_frame(buf: &[u8; FRAME_LEN]) -> Result<StateFrame, FrameError> {
    if buf[..2] != HEADER {
        return Err(FrameError::BadHeader);
    }
    let len = u16::from_le_bytes([buf[LENGTH_OFF], buf[LENGTH_OFF + 1]]);
    if len != DATA_LEN {
        return Err(FrameError::BadLength(len));
    }
    let got = u16::from_le_bytes([buf[CHECKSUM_OFF], buf[CHECKSUM_OFF + 1]]);
    let computed = checksum(&buf[..CHECKSUM_OFF]);
    if got != computed {
        return Err(FrameError::BadChecksum { got, computed });
    }
    let joints_deg = read6(buf, JOINTS_OFF);
    let tcp_pose = read6(buf, TCP_OFF);
    if !joints_deg.iter().chain(tcp_pose.iter()).all(|v| v.is_finite()) {
        return Err(FrameError::NonFinite);
    }
    let mut torque = read6(buf, TORQUE_OFF);
    for t in &mut torque {
        *t /= TORQUE_SCALE;
    }
    Ok(StateFrame {
        counter: buf[COUNTER_OFF],
        program_state: buf[PROGRAM_STATE_OFF],
        joints_deg,
        tcp_pose,
        joint_torque_nm: torque,
        force_torque: read6(buf, FT_OFF),
    })
}

/// Encodes a frame (the emulator's side); `corrupt` makes the checksum wrong on purpose.
pub fn encode_frame(f: &StateFrame, corrupt: bool) -> [u8; FRAME_LEN] {
    let mut buf = [0u8; FRAME_LEN];
    buf[..2].copy_from_slice(&HEADER);
    buf[COUNTER_OFF] = f.counter;
    buf[LENGTH_OFF..LENGTH_OFF + 2].copy_from_slice(&DATA_LEN.to_le_bytes());
    buf[PROGRAM_STATE_OFF] = f.program_state;
    write6(&mut buf, JOINTS_OFF, &f.joints_deg);
    write6(&mut buf, TCP_OFF, &f.tcp_pose);
    let mut torque = f.joint_torque_nm;
    for t in &mut torque {
        *t *= TORQUE_SCALE;
    }
    write6(&mut buf, TORQUE_OFF, &torque);
    write6(&mut buf, FT_OFF, &f.force_torque);
    let mut sum = checksum(&buf[..CHECKSUM_OFF]);
    if corrupt {
        sum = sum.wrapping_add(1);
    }
    buf[CHECKSUM_OFF..].copy_from_slice(&sum.to_le_bytes());
    buf
}

/// Counters of the stream decoder.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StreamStats {
    pub frames_ok: u64,
    pub bad_checksum: u64,
    pub bad_length: u64,
    pub non_finite: u64,
    /// Bytes skipped while hunting for a header.
    pub bytes_skipped: u64,
    /// Frames whose counter did not follow the previous one (lost frames).
    pub counter_gaps: u64,
    /// Frames that repeated the previous counter (a frozen controller resending).
    pub repeated_counter: u64,
    pub connects: u64,
    pub disconnects: u64,
}

/// Splits a byte stream into frames, resynchronising on the header after garbage.
#[derive(Default)]
pub struct FrameDecoder {
    buf: Vec<u8>,
    last_counter: Option<u8>,
    pub stats: StreamStats,
}

/// What the decoder made of a valid frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Decoded {
    pub frame: StateFrame,
    /// False when the counter repeated the previous frame's (not new information).
    pub advanced: bool,
}

impl FrameDecoder {
    pub fn reset(&mut self) {
        self.buf.clear();
        self.last_counter = None;
    }

    pub fn push(&mut self, bytes: &[u8]) {
        self.buf.extend_from_slice(bytes);
    }

    /// The next valid frame in the buffer, if one is complete.
    pub fn next_frame(&mut self) -> Option<Decoded> {
        loop {
            let start = self.buf.windows(2).position(|w| w == HEADER);
            let Some(start) = start else {
                // Keep a trailing 0x5A: it may be the first half of a header.
                let keep = usize::from(self.buf.last() == Some(&HEADER[0]));
                let drop = self.buf.len() - keep;
                self.stats.bytes_skipped += drop as u64;
                self.buf.drain(..drop);
                return None;
            };
            if start > 0 {
                self.stats.bytes_skipped += start as u64;
                self.buf.drain(..start);
            }
            if self.buf.len() < FRAME_LEN {
                return None;
            }
            let mut frame = [0u8; FRAME_LEN];
            frame.copy_from_slice(&self.buf[..FRAME_LEN]);
            match decode_frame(&frame) {
                Ok(f) => {
                    self.buf.drain(..FRAME_LEN);
                    self.stats.frames_ok += 1;
                    let advanced = match self.last_counter {
                        Some(c) if c == f.counter => {
                            self.stats.repeated_counter += 1;
                            false
                        }
                        Some(c) => {
                            if c.wrapping_add(1) != f.counter {
                                self.stats.counter_gaps += 1;
                            }
                            true
                        }
                        None => true,
                    };
                    self.last_counter = Some(f.counter);
                    return Some(Decoded { frame: f, advanced });
                }
                Err(e) => {
                    match e {
                        FrameError::BadChecksum { .. } => self.stats.bad_checksum += 1,
                        FrameError::BadLength(_) => self.stats.bad_length += 1,
                        FrameError::NonFinite => self.stats.non_finite += 1,
                        FrameError::BadHeader => {}
                    }
                    // Skip this header only: a false header inside data must not cost the
                    // real frame that follows.
                    self.stats.bytes_skipped += 1;
                    self.buf.drain(..1);
                }
            }
        }
    }
}

/// The latest frame with its arrival time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StateSample {
    pub frame: StateFrame,
    pub received: Instant,
}

struct Shared {
    latest: Option<StateSample>,
    stats: StreamStats,
    connected: bool,
    last_error: Option<String>,
}

/// A background reader of the state stream with reconnect, counters and staleness.
pub struct StateStream {
    shared: Arc<Mutex<Shared>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    stale_after: Duration,
}

/// Silence after which the reader drops and re-opens the connection.
const SILENT_RECONNECT: Duration = Duration::from_secs(2);

impl StateStream {
    /// Starts reading `host:port`. A sample is fresh when a frame with an advancing counter
    /// arrived within `stale_after`.
    pub fn start(host: &str, port: u16, stale_after: Duration) -> Self {
        let shared = Arc::new(Mutex::new(Shared {
            latest: None,
            stats: StreamStats::default(),
            connected: false,
            last_error: None,
        }));
        let stop = Arc::new(AtomicBool::new(false));
        let (sh, st, host) = (shared.clone(), stop.clone(), host.to_string());
        let thread = std::thread::Builder::new()
            .name("fr5-state".into())
            .spawn(move || reader(host, port, sh, st))
            .ok();
        if thread.is_none() {
            log::error!("cannot spawn the state stream reader; the stream stays stale");
        }
        Self {
            shared,
            stop,
            thread,
            stale_after,
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Shared> {
        self.shared.lock().unwrap_or_else(|p| p.into_inner())
    }

    pub fn latest(&self) -> Option<StateSample> {
        self.lock().latest
    }

    /// The latest sample if it is fresh.
    pub fn fresh(&self) -> Option<StateSample> {
        self.latest().filter(|s| s.received.elapsed() <= self.stale_after)
    }

    pub fn is_fresh(&self) -> bool {
        self.fresh().is_some()
    }

    pub fn stale_after(&self) -> Duration {
        self.stale_after
    }

    pub fn stats(&self) -> StreamStats {
        self.lock().stats
    }

    pub fn is_connected(&self) -> bool {
        self.lock().connected
    }

    pub fn last_error(&self) -> Option<String> {
        self.lock().last_error.clone()
    }

    /// A read-only handle on the latest sample, for another thread (the arm-state
    /// publisher reads the pose while the pick cycle holds the driver).
    pub fn view(&self) -> StateStreamView {
        StateStreamView {
            shared: self.shared.clone(),
            stale_after: self.stale_after,
        }
    }

    /// Waits until a fresh sample arrives (true) or `timeout` passes (false).
    pub fn wait_fresh(&self, timeout: Duration) -> bool {
        let end = Instant::now() + timeout;
        loop {
            if self.is_fresh() {
                return true;
            }
            if Instant::now() >= end {
                return false;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}

/// See [`StateStream::view`]. It does not keep the reader running.
#[derive(Clone)]
pub struct StateStreamView {
    shared: Arc<Mutex<Shared>>,
    stale_after: Duration,
}

impl StateStreamView {
    pub fn latest(&self) -> Option<StateSample> {
        self.shared.lock().unwrap_or_else(|p| p.into_inner()).latest
    }

    /// The latest sample if it is fresh.
    pub fn fresh(&self) -> Option<StateSample> {
        self.latest().filter(|s| s.received.elapsed() <= self.stale_after)
    }

    pub fn is_connected(&self) -> bool {
        self.shared.lock().unwrap_or_else(|p| p.into_inner()).connected
    }
}

impl Drop for StateStream {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn reader(host: String, port: u16, shared: Arc<Mutex<Shared>>, stop: Arc<AtomicBool>) {
    let lock = || shared.lock().unwrap_or_else(|p| p.into_inner());
    let mut backoff = Duration::from_millis(50);
    let mut dec = FrameDecoder::default();
    let mut chunk = [0u8; 4096];
    while !stop.load(Ordering::SeqCst) {
        let addr = (host.as_str(), port)
            .to_socket_addrs()
            .ok()
            .and_then(|mut a| a.next());
        let conn = addr
            .ok_or_else(|| std::io::Error::new(ErrorKind::NotFound, "cannot resolve"))
            .and_then(|a| TcpStream::connect_timeout(&a, Duration::from_millis(500)));
        let mut s = match conn {
            Ok(s) => s,
            Err(e) => {
                lock().last_error = Some(format!("connect {host}:{port}: {e}"));
                sleep_unless_stopped(backoff, &stop);
                backoff = (backoff * 2).min(Duration::from_secs(2));
                continue;
            }
        };
        // Receive-only: the controller never needs to hear from us on this port.
        let _ = s.shutdown(Shutdown::Write);
        let _ = s.set_read_timeout(Some(Duration::from_millis(50)));
        dec.reset();
        {
            let mut g = lock();
            g.connected = true;
            g.stats.connects += 1;
            g.last_error = None;
        }
        let mut last_bytes = Instant::now();
        let why = loop {
            if stop.load(Ordering::SeqCst) {
                break "stopped".to_string();
            }
            match s.read(&mut chunk) {
                Ok(0) => break "controller closed the stream".into(),
                Ok(n) => {
                    last_bytes = Instant::now();
                    dec.push(&chunk[..n]);
                    while let Some(d) = dec.next_frame() {
                        let mut g = lock();
                        if d.advanced {
                            g.latest = Some(StateSample {
                                frame: d.frame,
                                received: Instant::now(),
                            });
                            backoff = Duration::from_millis(50);
                        }
                        let (c, dsc) = (g.stats.connects, g.stats.disconnects);
                        g.stats = dec.stats;
                        g.stats.connects = c;
                        g.stats.disconnects = dsc;
                    }
                    let mut g = lock();
                    let (c, dsc) = (g.stats.connects, g.stats.disconnects);
                    g.stats = dec.stats;
                    g.stats.connects = c;
                    g.stats.disconnects = dsc;
                }
                Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {
                    if last_bytes.elapsed() > SILENT_RECONNECT {
                        break "stream silent; reconnecting".into();
                    }
                }
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(e) => break format!("read: {e}"),
            }
        };
        {
            let mut g = lock();
            g.connected = false;
            g.stats.disconnects += 1;
            g.last_error = Some(why);
        }
        sleep_unless_stopped(backoff, &stop);
        backoff = (backoff * 2).min(Duration::from_secs(2));
    }
}

fn sleep_unless_stopped(d: Duration, stop: &AtomicBool) {
    let end = Instant::now() + d;
    while Instant::now() < end && !stop.load(Ordering::SeqCst) {
        std::thread::sleep(Duration::from_millis(10));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(counter: u8) -> StateFrame {
        StateFrame {
            counter,
            program_state: 1,
            joints_deg: [0.0, -90.0, 90.0, -90.0, -90.0, 0.0],
            tcp_pose: [200.0, 300.0, 450.0, -90.0, 0.0, 0.0],
            joint_torque_nm: [-0.021, -0.529, -0.213, -0.0298, -0.0013, -0.007],
            force_torque: [0.0; 6],
        }
    }

    #[test]
    fn round_trip_and_layout() {
        let f = frame(7);
        let b = encode_frame(&f, false);
        assert_eq!(b.len(), 433);
        assert_eq!(&b[..2], &[0x5A, 0x5A]);
        assert_eq!(b[2], 7);
        assert_eq!(u16::from_le_bytes([b[3], b[4]]), 426);
        assert_eq!(f64::from_le_bytes(b[8..16].try_into().unwrap()), 0.0);
        assert_eq!(f64::from_le_bytes(b[56..64].try_into().unwrap()), 200.0);
        let back = decode_frame(&b).unwrap();
        assert_eq!(back.joints_deg, f.joints_deg);
        assert_eq!(back.tcp_pose, f.tcp_pose);
        for i in 0..6 {
            assert!((back.joint_torque_nm[i] - f.joint_torque_nm[i]).abs() < 1e-12);
        }
    }

    #[test]
    fn rejects_bad_checksum_length_and_nan() {
        let b = encode_frame(&frame(1), true);
        assert!(matches!(decode_frame(&b), Err(FrameError::BadChecksum { .. })));
        let mut b = encode_frame(&frame(1), false);
        b[3] = 0x10;
        assert!(matches!(decode_frame(&b), Err(FrameError::BadLength(_))));
        // Every single-bit flip in the frame is caught (header, length or checksum).
        let good = encode_frame(&frame(9), false);
        for i in 0..FRAME_LEN {
            for bit in 0..8 {
                let mut b = good;
                b[i] ^= 1 << bit;
                assert!(decode_frame(&b).is_err(), "flip at {i}.{bit} accepted");
            }
        }
        let mut f = frame(2);
        f.joints_deg[3] = f64::NAN;
        assert!(matches!(
            decode_frame(&encode_frame(&f, false)),
            Err(FrameError::NonFinite)
        ));
    }

    #[test]
    fn decoder_resyncs_counts_and_drops() {
        let mut d = FrameDecoder::default();
        let mut bytes = vec![0x00, 0x5A, 0x13, 0x77];
        bytes.extend_from_slice(&encode_frame(&frame(1), false));
        bytes.extend_from_slice(&encode_frame(&frame(2), true)); // corrupt
        bytes.extend_from_slice(&[0xAA; 17]); // garbage
        bytes.extend_from_slice(&encode_frame(&frame(3), false));
        bytes.extend_from_slice(&encode_frame(&frame(3), false)); // repeat
        let mut b5 = encode_frame(&frame(5), false);
        b5[3] = 0; // bad length
        bytes.extend_from_slice(&b5);
        bytes.extend_from_slice(&encode_frame(&frame(6), false));
        // Feed in awkward pieces.
        let mut got = Vec::new();
        for piece in bytes.chunks(37) {
            d.push(piece);
            while let Some(f) = d.next_frame() {
                got.push((f.frame.counter, f.advanced));
            }
        }
        assert_eq!(got, vec![(1, true), (3, true), (3, false), (6, true)]);
        assert_eq!(d.stats.bad_checksum, 1);
        assert_eq!(d.stats.bad_length, 1);
        assert_eq!(d.stats.repeated_counter, 1);
        assert_eq!(d.stats.counter_gaps, 2); // 1 -> 3 and 3 -> 6
        assert!(d.stats.bytes_skipped >= 4 + 17);
    }

    #[test]
    fn decoder_survives_random_garbage() {
        let mut d = FrameDecoder::default();
        let mut x: u64 = 12345;
        for _ in 0..200 {
            let mut piece = vec![0u8; 511];
            for b in &mut piece {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                *b = if x.is_multiple_of(5) { 0x5A } else { x as u8 };
            }
            d.push(&piece);
            while d.next_frame().is_some() {}
        }
        assert_eq!(d.stats.frames_ok, 0);
        // Bounded memory: less than one frame is ever held back.
        assert!(d.buf.len() < FRAME_LEN);
    }
}
