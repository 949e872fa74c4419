//! The host side of the end-effector link: one command outstanding at a time, replies
//! matched by sequence number, everything else counted and dropped.

use super::protocol::{
    decode_reply, encode_command, BoardState, Command, LineError, LineSplitter, NakReason, Reply, Verb,
};
use std::io::{ErrorKind, Read, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

#[derive(Debug, thiserror::Error)]
pub enum EffectorError {
    #[error("cannot open {device}: {source}")]
    Open {
        device: String,
        source: serialport::Error,
    },
    #[error("serial I/O: {0}")]
    Io(#[from] std::io::Error),
    #[error("{verb}: no {what} within {timeout:?}")]
    Timeout {
        verb: Verb,
        what: &'static str,
        timeout: Duration,
    },
    #[error("{verb}: the board refused ({})", .reason.as_str())]
    Refused { verb: Verb, reason: NakReason },
    #[error("the board reports fault {code} ({text})")]
    BoardFault { code: u16, text: String },
    #[error("invalid width {0} mm")]
    InvalidWidth(f64),
    #[error("{verb}: answer does not match the command ({what})")]
    Mismatch { verb: Verb, what: String },
    #[error("{verb}: aborted by a safety stop")]
    Aborted { verb: Verb },
}

/// Counters of rejected input.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LinkStats {
    pub sent: u64,
    pub replies_ok: u64,
    pub bad_checksum: u64,
    /// Unparseable lines: noise, wrong framing, not ASCII, over-long.
    pub garbage: u64,
    /// Well-formed but of an unknown kind or with bad arguments.
    pub unknown: u64,
    /// Replies whose sequence number is not the outstanding command's.
    pub out_of_order: u64,
    pub timeouts: u64,
    pub board_faults: u64,
}

/// Result of a close (cut and grip).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CloseReport {
    pub width_mm: f64,
    /// The jaws stopped on an object (the peduncle) before closing fully.
    pub gripped: bool,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EffectorStatus {
    pub width_mm: f64,
    pub state: BoardState,
    pub fault: u16,
}

#[derive(Debug, Clone)]
pub struct LinkTimeouts {
    /// ACK, STATUS and PONG.
    pub reply: Duration,
    /// From ACK to DONE of an actuation.
    pub actuation: Duration,
    pub heartbeat: Duration,
}

impl LinkTimeouts {
    pub fn from_config(c: &pepper_config::EffectorConfig) -> Self {
        Self {
            reply: Duration::from_millis(c.reply_timeout_ms),
            actuation: Duration::from_millis(c.actuation_timeout_ms),
            heartbeat: Duration::from_millis(c.heartbeat_ms),
        }
    }
}

/// The link over any byte transport whose reads time out (a serial port, a pty).
pub struct EffectorLink<T: Read + Write> {
    port: T,
    seq: u16,
    split: LineSplitter,
    pending: std::collections::VecDeque<Vec<u8>>,
    timeouts: LinkTimeouts,
    max_width_mm: f64,
    last_exchange: Instant,
    stats: LinkStats,
    /// A missing reply or a board fault: set until a successful RESET/PING round trip.
    faulted: Option<String>,
}

impl EffectorLink<Box<dyn serialport::SerialPort>> {
    /// Opens the board's serial device (8N1, no flow control), e.g. `/dev/ttyACM0` or a pty.
    pub fn open_serial(
        device: &str,
        baud: u32,
        timeouts: LinkTimeouts,
        max_width_mm: f64,
    ) -> Result<Self, EffectorError> {
        let port = serialport::new(device, baud)
            .data_bits(serialport::DataBits::Eight)
            .parity(serialport::Parity::None)
            .stop_bits(serialport::StopBits::One)
            .flow_control(serialport::FlowControl::None)
            // Short reads: a wait checks its abort flag between them.
            .timeout(Duration::from_millis(3))
            .open()
            .map_err(|source| EffectorError::Open {
                device: device.into(),
                source,
            })?;
        Ok(Self::new(port, timeouts, max_width_mm))
    }

    pub fn open_from_config(c: &pepper_config::EffectorConfig) -> Result<Self, EffectorError> {
        Self::open_serial(&c.device, c.baud, LinkTimeouts::from_config(c), c.max_width_mm)
    }
}

impl<T: Read + Write> EffectorLink<T> {
    pub fn new(port: T, timeouts: LinkTimeouts, max_width_mm: f64) -> Self {
        Self {
            port,
            seq: 0,
            split: LineSplitter::default(),
            pending: Default::default(),
            timeouts,
            max_width_mm,
            last_exchange: Instant::now(),
            stats: LinkStats::default(),
            faulted: None,
        }
    }

    pub fn stats(&self) -> LinkStats {
        let mut s = self.stats;
        s.garbage += self.split.overlong;
        s
    }

    /// Why the link is faulted (a missing reply or a board fault), if it is.
    pub fn fault(&self) -> Option<&str> {
        self.faulted.as_deref()
    }

    fn next_seq(&mut self) -> u16 {
        self.seq = if self.seq == u16::MAX { 1 } else { self.seq + 1 };
        self.seq
    }

    fn read_line(&mut self, deadline: Instant) -> Result<Option<Vec<u8>>, EffectorError> {
        let mut chunk = [0u8; 256];
        loop {
            if let Some(l) = self.pending.pop_front() {
                return Ok(Some(l));
            }
            if Instant::now() >= deadline {
                return Ok(None);
            }
            match self.port.read(&mut chunk) {
                Ok(0) => std::thread::sleep(Duration::from_millis(2)),
                Ok(n) => {
                    let pending = &mut self.pending;
                    self.split.push(&chunk[..n], |l| pending.push_back(l.to_vec()));
                }
                Err(e)
                    if matches!(
                        e.kind(),
                        ErrorKind::TimedOut | ErrorKind::WouldBlock | ErrorKind::Interrupted
                    ) => {}
                Err(e) => return Err(e.into()),
            }
        }
    }

    /// Drops anything already received (stale replies of an earlier, timed-out exchange are
    /// counted as out of order).
    fn drain_input(&mut self) -> Result<(), EffectorError> {
        let soon = Instant::now() + Duration::from_millis(1);
        while let Some(l) = self.read_line(soon)? {
            self.classify(&l, None);
        }
        Ok(())
    }

    /// Decodes one line; counts and drops what is not for `want_seq`. Returns the reply
    /// for the outstanding command, or a board fault event.
    fn classify(&mut self, line: &[u8], want_seq: Option<u16>) -> Option<Reply> {
        match decode_reply(line) {
            Ok((0, Reply::Fault { code, text })) => {
                self.stats.board_faults += 1;
                Some(Reply::Fault { code, text })
            }
            Ok((seq, r)) if Some(seq) == want_seq => {
                self.stats.replies_ok += 1;
                Some(r)
            }
            Ok(_) => {
                self.stats.out_of_order += 1;
                None
            }
            Err(LineError::BadChecksum { .. }) => {
                self.stats.bad_checksum += 1;
                None
            }
            Err(LineError::Unknown(_)) | Err(LineError::BadArgs(_)) => {
                self.stats.unknown += 1;
                None
            }
            Err(_) => {
                // An empty line (a stray newline) is noise too.
                self.stats.garbage += 1;
                None
            }
        }
    }

    /// Waits for the reply to `seq` accepted by `want`; board faults end the wait.
    fn await_reply(
        &mut self,
        seq: u16,
        verb: Verb,
        what: &'static str,
        timeout: Duration,
        abort: Option<&AtomicBool>,
        mut want: impl FnMut(&Reply) -> bool,
    ) -> Result<Reply, EffectorError> {
        let deadline = Instant::now() + timeout;
        loop {
            if abort.is_some_and(|a| a.load(Ordering::SeqCst)) {
                return Err(EffectorError::Aborted { verb });
            }
            // A safety stop is seen within about 5 ms of being raised.
            let slice = (Instant::now() + Duration::from_millis(5)).min(deadline);
            let Some(line) = self.read_line(slice)? else {
                if Instant::now() >= deadline {
                    self.stats.timeouts += 1;
                    self.faulted = Some(format!("{verb}: no {what} within {timeout:?}"));
                    return Err(EffectorError::Timeout { verb, what, timeout });
                }
                continue;
            };
            match self.classify(&line, Some(seq)) {
                Some(Reply::Fault { code, text }) => {
                    self.faulted = Some(format!("board fault {code} ({text})"));
                    return Err(EffectorError::BoardFault { code, text });
                }
                Some(Reply::Nak(v, reason)) if v == verb => {
                    return Err(EffectorError::Refused { verb, reason });
                }
                Some(r) if want(&r) => {
                    self.last_exchange = Instant::now();
                    return Ok(r);
                }
                Some(r) => {
                    // Right sequence, wrong kind: not acted on.
                    self.stats.replies_ok -= 1;
                    self.stats.unknown += 1;
                    log::warn!("effector: unexpected reply {r:?} to {verb}");
                }
                None => {}
            }
        }
    }

    fn send(&mut self, c: &Command) -> Result<u16, EffectorError> {
        self.drain_input()?;
        let seq = self.next_seq();
        let line = encode_command(seq, c);
        self.port.write_all(line.as_bytes())?;
        self.port.flush()?;
        self.stats.sent += 1;
        Ok(seq)
    }

    /// An actuation: ACK within the reply timeout, DONE within the actuation timeout.
    fn actuate(&mut self, c: Command, abort: Option<&AtomicBool>) -> Result<(f64, bool), EffectorError> {
        let verb = c.verb();
        let seq = self.send(&c)?;
        self.await_reply(seq, verb, "ACK", self.timeouts.reply, None, |r| {
            *r == Reply::Ack(verb)
        })?;
        let r = match self.await_reply(
            seq,
            verb,
            "DONE",
            self.timeouts.actuation,
            abort,
            |r| matches!(r, Reply::Done { verb: v, .. } if *v == verb),
        ) {
            Err(EffectorError::Aborted { verb }) if verb != Verb::Stop => {
                // A safety stop while moving: stop the actuator where it is.
                let _ = self.stop();
                return Err(EffectorError::Aborted { verb });
            }
            other => other?,
        };
        match r {
            Reply::Done {
                width_mm, gripped, ..
            } => Ok((width_mm, gripped)),
            other => Err(EffectorError::Mismatch {
                verb,
                what: format!("{other:?}"),
            }),
        }
    }

    /// "Arm in position": open to `width_mm`. Returns the width reached.
    pub fn open(&mut self, width_mm: f64, abort: Option<&AtomicBool>) -> Result<f64, EffectorError> {
        if !width_mm.is_finite() || width_mm <= 0.0 || width_mm > self.max_width_mm {
            return Err(EffectorError::InvalidWidth(width_mm));
        }
        let (w, _) = self.actuate(Command::Open { width_mm }, abort)?;
        if (w - width_mm).abs() > 2.0 {
            return Err(EffectorError::Mismatch {
                verb: Verb::Open,
                what: format!("opened to {w:.1} mm, asked {width_mm:.1} mm"),
            });
        }
        Ok(w)
    }

    /// "Arm arrived": close = cut and grip.
    pub fn close(&mut self, abort: Option<&AtomicBool>) -> Result<CloseReport, EffectorError> {
        let (width_mm, gripped) = self.actuate(Command::Close, abort)?;
        Ok(CloseReport { width_mm, gripped })
    }

    /// At the unload point: open to drop the fruit.
    pub fn release(&mut self, abort: Option<&AtomicBool>) -> Result<f64, EffectorError> {
        self.actuate(Command::Release, abort).map(|(w, _)| w)
    }

    /// Stops the actuator where it is (a held fruit stays held).
    pub fn stop(&mut self) -> Result<f64, EffectorError> {
        self.actuate(Command::Stop, None).map(|(w, _)| w)
    }

    pub fn status(&mut self) -> Result<EffectorStatus, EffectorError> {
        let seq = self.send(&Command::Status)?;
        match self.await_reply(seq, Verb::Status, "STATUS", self.timeouts.reply, None, |r| {
            matches!(r, Reply::Status { .. })
        })? {
            Reply::Status {
                width_mm,
                state,
                fault,
            } => Ok(EffectorStatus {
                width_mm,
                state,
                fault,
            }),
            other => Err(EffectorError::Mismatch {
                verb: Verb::Status,
                what: format!("{other:?}"),
            }),
        }
    }

    /// Round trip; clears a link fault caused by a missed reply.
    pub fn ping(&mut self) -> Result<u64, EffectorError> {
        let seq = self.send(&Command::Ping)?;
        match self.await_reply(seq, Verb::Ping, "PONG", self.timeouts.reply, None, |r| {
            matches!(r, Reply::Pong { .. })
        })? {
            Reply::Pong { uptime_ms } => {
                if self
                    .faulted
                    .as_deref()
                    .is_some_and(|f| !f.starts_with("board fault"))
                {
                    self.faulted = None;
                }
                Ok(uptime_ms)
            }
            other => Err(EffectorError::Mismatch {
                verb: Verb::Ping,
                what: format!("{other:?}"),
            }),
        }
    }

    /// Clears a latched board fault.
    pub fn reset(&mut self) -> Result<(), EffectorError> {
        let seq = self.send(&Command::Reset)?;
        self.await_reply(seq, Verb::Reset, "ACK", self.timeouts.reply, None, |r| {
            *r == Reply::Ack(Verb::Reset)
        })?;
        self.faulted = None;
        Ok(())
    }

    /// Sends a PING when the link has been quiet for a heartbeat period (keeps the board's
    /// watchdog fed and finds a dead link before a pick needs it).
    pub fn heartbeat_if_due(&mut self) -> Result<(), EffectorError> {
        if self.last_exchange.elapsed() >= self.timeouts.heartbeat {
            self.ping()?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::super::protocol::{encode_reply, Reply};
    use super::*;
    use std::collections::VecDeque;
    use std::sync::{Arc, Mutex};

    type Responder = Arc<dyn Fn(u16, &str) -> Vec<u8> + Send + Sync>;

    /// A scripted board: answers each command line with prepared bytes.
    #[derive(Clone)]
    struct Script {
        written: Arc<Mutex<Vec<u8>>>,
        to_read: Arc<Mutex<VecDeque<u8>>>,
        responder: Responder,
    }

    impl Read for Script {
        fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
            let mut q = self.to_read.lock().unwrap();
            if q.is_empty() {
                drop(q);
                std::thread::sleep(Duration::from_millis(1));
                return Err(std::io::Error::new(ErrorKind::TimedOut, "t"));
            }
            let n = buf.len().min(q.len());
            for b in buf.iter_mut().take(n) {
                *b = q.pop_front().unwrap();
            }
            Ok(n)
        }
    }

    impl Write for Script {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            self.written.lock().unwrap().extend_from_slice(buf);
            let line = String::from_utf8_lossy(buf).to_string();
            let (seq, _) = super::super::protocol::decode_command(buf).unwrap();
            let out = (self.responder)(seq, &line);
            self.to_read.lock().unwrap().extend(out);
            Ok(buf.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    fn link(responder: impl Fn(u16, &str) -> Vec<u8> + Send + Sync + 'static) -> EffectorLink<Script> {
        let s = Script {
            written: Default::default(),
            to_read: Default::default(),
            responder: Arc::new(responder),
        };
        EffectorLink::new(
            s,
            LinkTimeouts {
                reply: Duration::from_millis(200),
                actuation: Duration::from_millis(300),
                heartbeat: Duration::from_millis(50),
            },
            50.0,
        )
    }

    fn r(seq: u16, rep: Reply) -> Vec<u8> {
        encode_reply(seq, &rep).into_bytes()
    }

    #[test]
    fn garbage_and_stale_replies_are_counted_not_acted_on() {
        let mut l = link(|seq, line| {
            let mut out = Vec::new();
            out.extend_from_slice(b"\x00\xffnoise\n");
            // A DONE for an older command, with a plausible width: must be ignored.
            out.extend(r(
                seq.wrapping_add(100),
                Reply::Done {
                    verb: Verb::Open,
                    width_mm: 25.0,
                    gripped: false,
                },
            ));
            let mut bad = encode_reply(seq, &Reply::Ack(Verb::Open)).into_bytes();
            let n = bad.len();
            bad[n - 2] = if bad[n - 2] == b'0' { b'1' } else { b'0' }; // corrupt the checksum
            out.extend(bad);
            out.extend(r(seq, Reply::Ack(Verb::Open)));
            out.extend_from_slice(b"<1 WAT*0000\n");
            if line.contains("OPEN") {
                out.extend(r(
                    seq,
                    Reply::Done {
                        verb: Verb::Open,
                        width_mm: 25.0,
                        gripped: false,
                    },
                ));
            }
            out
        });
        assert_eq!(l.open(25.0, None).unwrap(), 25.0);
        let s = l.stats();
        assert_eq!(s.replies_ok, 2, "{s:?}");
        assert!(s.garbage >= 1, "{s:?}");
        assert_eq!(s.bad_checksum, 2, "{s:?}"); // the corrupted ACK and the WAT line
        assert_eq!(s.out_of_order, 1, "{s:?}");
    }

    #[test]
    fn missing_reply_is_a_fault() {
        let mut l = link(|seq, line| {
            if line.contains("CLOSE") {
                r(seq, Reply::Ack(Verb::Close)) // and never DONE
            } else {
                Vec::new()
            }
        });
        let e = l.close(None).unwrap_err();
        assert!(matches!(e, EffectorError::Timeout { what: "DONE", .. }), "{e}");
        assert!(l.fault().is_some());
        let e = l.status().unwrap_err();
        assert!(matches!(e, EffectorError::Timeout { what: "STATUS", .. }), "{e}");
        assert_eq!(l.stats().timeouts, 2);
    }

    #[test]
    fn nak_and_board_faults_are_errors() {
        let mut l = link(|seq, line| {
            if line.contains("OPEN") {
                r(seq, Reply::Nak(Verb::Open, NakReason::Busy))
            } else {
                r(
                    0,
                    Reply::Fault {
                        code: 3,
                        text: "OVERCURRENT".into(),
                    },
                )
            }
        });
        assert!(matches!(
            l.open(25.0, None),
            Err(EffectorError::Refused {
                reason: NakReason::Busy,
                ..
            })
        ));
        assert!(matches!(
            l.close(None),
            Err(EffectorError::BoardFault { code: 3, .. })
        ));
        assert!(l.fault().is_some());
    }

    #[test]
    fn invalid_widths_are_not_sent() {
        let mut l = link(|_, _| panic!("nothing may be sent"));
        for w in [0.0, -1.0, 51.0, f64::NAN, f64::INFINITY] {
            assert!(matches!(l.open(w, None), Err(EffectorError::InvalidWidth(_))));
        }
        assert_eq!(l.stats().sent, 0);
    }

    #[test]
    fn sequence_numbers_wrap_past_zero() {
        let mut l = link(|seq, _| r(seq, Reply::Pong { uptime_ms: 1 }));
        l.seq = u16::MAX - 1;
        for _ in 0..3 {
            l.ping().unwrap();
        }
        assert_eq!(l.seq, 2);
    }
}
