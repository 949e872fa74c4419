//! The end-effector line protocol (docs/hwio.md).
//!
//! Host to board: `>SEQ VERB [ARG]*CRC\n`; board to host: `<SEQ KIND [ARGS]*CRC\n`.
//! SEQ is decimal 1-65535 (0 marks an unsolicited board event), CRC is CRC-16/CCITT-FALSE
//! of every byte from the start character up to (not including) `*`, four uppercase hex
//! digits. Lines are printable ASCII, at most [`MAX_LINE`] bytes before the newline.

use std::fmt;

pub const MAX_LINE: usize = 80;
/// Widths travel with one decimal; this bounds what a decoder accepts.
pub const MAX_WIDTH_MM: f64 = 200.0;

pub fn crc16(bytes: &[u8]) -> u16 {
    let mut crc: u16 = 0xFFFF;
    for b in bytes {
        crc ^= u16::from(*b) << 8;
        for _ in 0..8 {
            crc = if crc & 0x8000 != 0 {
                (crc << 1) ^ 0x1021
            } else {
                crc << 1
            };
        }
    }
    crc
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum LineError {
    #[error("line longer than {MAX_LINE} bytes")]
    TooLong,
    #[error("non-printable or non-ASCII byte")]
    NotAscii,
    #[error("bad framing: {0}")]
    Framing(&'static str),
    #[error("checksum {got:04X}, computed {computed:04X}")]
    BadChecksum { got: u16, computed: u16 },
    #[error("bad sequence number")]
    BadSequence,
    #[error("unknown verb or kind {0:?}")]
    Unknown(String),
    #[error("bad arguments for {0}")]
    BadArgs(&'static str),
}

/// Host commands.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Command {
    Ping,
    Status,
    /// "Arm in position": open to this width.
    Open {
        width_mm: f64,
    },
    /// "Arm arrived": close = cut and grip.
    Close,
    /// At the unload point: open fully to drop the fruit.
    Release,
    /// Stop the actuator where it is (a held fruit stays held).
    Stop,
    /// Clear a latched board fault.
    Reset,
}

impl Command {
    pub fn verb(&self) -> Verb {
        match self {
            Command::Ping => Verb::Ping,
            Command::Status => Verb::Status,
            Command::Open { .. } => Verb::Open,
            Command::Close => Verb::Close,
            Command::Release => Verb::Release,
            Command::Stop => Verb::Stop,
            Command::Reset => Verb::Reset,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verb {
    Ping,
    Status,
    Open,
    Close,
    Release,
    Stop,
    Reset,
}

impl Verb {
    pub fn as_str(&self) -> &'static str {
        match self {
            Verb::Ping => "PING",
            Verb::Status => "STATUS",
            Verb::Open => "OPEN",
            Verb::Close => "CLOSE",
            Verb::Release => "RELEASE",
            Verb::Stop => "STOP",
            Verb::Reset => "RESET",
        }
    }

    fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "PING" => Verb::Ping,
            "STATUS" => Verb::Status,
            "OPEN" => Verb::Open,
            "CLOSE" => Verb::Close,
            "RELEASE" => Verb::Release,
            "STOP" => Verb::Stop,
            "RESET" => Verb::Reset,
            _ => return None,
        })
    }

    /// Verbs that move the actuator: ACK now, DONE when the motion ends.
    pub fn actuates(&self) -> bool {
        matches!(self, Verb::Open | Verb::Close | Verb::Release | Verb::Stop)
    }
}

impl fmt::Display for Verb {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Board state as STATUS reports it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BoardState {
    Idle,
    Opening,
    Open,
    Closing,
    Closed,
    /// Closed on an object (a gripped peduncle).
    Holding,
    Releasing,
    Stopped,
    Fault,
}

impl BoardState {
    pub fn as_str(&self) -> &'static str {
        match self {
            BoardState::Idle => "IDLE",
            BoardState::Opening => "OPENING",
            BoardState::Open => "OPEN",
            BoardState::Closing => "CLOSING",
            BoardState::Closed => "CLOSED",
            BoardState::Holding => "HOLDING",
            BoardState::Releasing => "RELEASING",
            BoardState::Stopped => "STOPPED",
            BoardState::Fault => "FAULT",
        }
    }

    fn parse(s: &str) -> Option<Self> {
        use BoardState::*;
        [
            Idle, Opening, Open, Closing, Closed, Holding, Releasing, Stopped, Fault,
        ]
        .into_iter()
        .find(|v| v.as_str() == s)
    }
}

/// Why the board refused a command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NakReason {
    Busy,
    Fault,
    Range,
    Syntax,
}

impl NakReason {
    pub fn as_str(&self) -> &'static str {
        match self {
            NakReason::Busy => "BUSY",
            NakReason::Fault => "FAULT",
            NakReason::Range => "RANGE",
            NakReason::Syntax => "SYNTAX",
        }
    }

    fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "BUSY" => NakReason::Busy,
            "FAULT" => NakReason::Fault,
            "RANGE" => NakReason::Range,
            "SYNTAX" => NakReason::Syntax,
            _ => return None,
        })
    }
}

/// Board fault codes (FAULT events and STATUS).
pub mod fault {
    pub const NONE: u16 = 0;
    /// The actuator did not reach its target in time.
    pub const STALL: u16 = 2;
    pub const OVERCURRENT: u16 = 3;
    /// No frame from the host within the watchdog period: the board stopped.
    pub const WATCHDOG: u16 = 4;
    /// Limit switch or encoder inconsistent.
    pub const POSITION: u16 = 5;
}

/// Board replies and events.
#[derive(Debug, Clone, PartialEq)]
pub enum Reply {
    Ack(Verb),
    Nak(Verb, NakReason),
    Done {
        verb: Verb,
        width_mm: f64,
        gripped: bool,
    },
    Status {
        width_mm: f64,
        state: BoardState,
        fault: u16,
    },
    Pong {
        uptime_ms: u64,
    },
    /// Unsolicited (sequence 0).
    Fault {
        code: u16,
        text: String,
    },
}

fn check_line(line: &[u8], start: u8) -> Result<(u16, Vec<&str>), LineError> {
    let line = line.strip_suffix(b"\n").unwrap_or(line);
    let line = line.strip_suffix(b"\r").unwrap_or(line);
    if line.len() > MAX_LINE {
        return Err(LineError::TooLong);
    }
    if !line.iter().all(|b| (0x20..=0x7E).contains(b)) {
        return Err(LineError::NotAscii);
    }
    if line.first() != Some(&start) {
        return Err(LineError::Framing("wrong start character"));
    }
    let star = line
        .iter()
        .rposition(|b| *b == b'*')
        .ok_or(LineError::Framing("no checksum"))?;
    let crc_txt = &line[star + 1..];
    if crc_txt.len() != 4
        || !crc_txt
            .iter()
            .all(|b| b.is_ascii_digit() || (b'A'..=b'F').contains(b))
    {
        return Err(LineError::Framing("checksum is not 4 uppercase hex digits"));
    }
    // ASCII checked above.
    let got = u16::from_str_radix(std::str::from_utf8(crc_txt).map_err(|_| LineError::NotAscii)?, 16)
        .map_err(|_| LineError::Framing("checksum"))?;
    let computed = crc16(&line[..star]);
    if got != computed {
        return Err(LineError::BadChecksum { got, computed });
    }
    let body = std::str::from_utf8(&line[1..star]).map_err(|_| LineError::NotAscii)?;
    let mut parts = body.split(' ');
    let seq_txt = parts.next().unwrap_or("");
    if seq_txt.is_empty() || seq_txt.len() > 5 || !seq_txt.bytes().all(|b| b.is_ascii_digit()) {
        return Err(LineError::BadSequence);
    }
    let seq: u16 = seq_txt.parse().map_err(|_| LineError::BadSequence)?;
    let rest: Vec<&str> = parts.collect();
    if rest.is_empty() || rest.iter().any(|p| p.is_empty()) {
        return Err(LineError::Framing("empty field"));
    }
    Ok((seq, rest))
}

fn frame(start: char, seq: u16, body: &str) -> String {
    let head = format!("{start}{seq} {body}");
    let crc = crc16(head.as_bytes());
    format!("{head}*{crc:04X}\n")
}

fn width(s: &str) -> Option<f64> {
    // Plain decimal only: no exponent, inf or nan.
    if s.is_empty() || s.len() > 8 || !s.bytes().all(|b| b.is_ascii_digit() || b == b'.') {
        return None;
    }
    s.parse::<f64>()
        .ok()
        .filter(|w| w.is_finite() && (0.0..=MAX_WIDTH_MM).contains(w))
}

pub fn encode_command(seq: u16, c: &Command) -> String {
    let body = match c {
        Command::Open { width_mm } => format!("OPEN {width_mm:.1}"),
        other => other.verb().as_str().to_string(),
    };
    frame('>', seq, &body)
}

pub fn decode_command(line: &[u8]) -> Result<(u16, Command), LineError> {
    let (seq, f) = check_line(line, b'>')?;
    if seq == 0 {
        return Err(LineError::BadSequence);
    }
    let verb = Verb::parse(f[0]).ok_or_else(|| LineError::Unknown(f[0].chars().take(12).collect()))?;
    let c = match (verb, &f[1..]) {
        (Verb::Open, [w]) => Command::Open {
            width_mm: width(w).ok_or(LineError::BadArgs("OPEN"))?,
        },
        (Verb::Open, _) => return Err(LineError::BadArgs("OPEN")),
        (v, []) => match v {
            Verb::Ping => Command::Ping,
            Verb::Status => Command::Status,
            Verb::Close => Command::Close,
            Verb::Release => Command::Release,
            Verb::Stop => Command::Stop,
            Verb::Reset => Command::Reset,
            Verb::Open => return Err(LineError::BadArgs("OPEN")),
        },
        (v, _) => return Err(LineError::BadArgs(v.as_str())),
    };
    Ok((seq, c))
}

pub fn encode_reply(seq: u16, r: &Reply) -> String {
    let body = match r {
        Reply::Ack(v) => format!("ACK {v}"),
        Reply::Nak(v, why) => format!("NAK {v} {}", why.as_str()),
        Reply::Done {
            verb,
            width_mm,
            gripped,
        } => format!(
            "DONE {verb} {width_mm:.1} {}",
            if *gripped { "GRIP" } else { "EMPTY" }
        ),
        Reply::Status {
            width_mm,
            state,
            fault,
        } => {
            format!("STATUS {width_mm:.1} {} {fault}", state.as_str())
        }
        Reply::Pong { uptime_ms } => format!("PONG {uptime_ms}"),
        Reply::Fault { code, text } => {
            let t: String = text
                .chars()
                .map(|c| {
                    if c.is_ascii_alphanumeric() || c == '_' {
                        c
                    } else {
                        '_'
                    }
                })
                .take(24)
                .collect();
            format!("FAULT {code} {}", if t.is_empty() { "_".into() } else { t })
        }
    };
    frame('<', seq, &body)
}

pub fn decode_reply(line: &[u8]) -> Result<(u16, Reply), LineError> {
    let (seq, f) = check_line(line, b'<')?;
    let verb_of = |s: &str| Verb::parse(s).ok_or_else(|| LineError::Unknown(s.chars().take(12).collect()));
    let r = match (f[0], &f[1..]) {
        ("ACK", [v]) => Reply::Ack(verb_of(v)?),
        ("NAK", [v, why]) => Reply::Nak(
            verb_of(v)?,
            NakReason::parse(why).ok_or(LineError::BadArgs("NAK"))?,
        ),
        ("DONE", [v, w, g]) => Reply::Done {
            verb: verb_of(v)?,
            width_mm: width(w).ok_or(LineError::BadArgs("DONE"))?,
            gripped: match *g {
                "GRIP" => true,
                "EMPTY" => false,
                _ => return Err(LineError::BadArgs("DONE")),
            },
        },
        ("STATUS", [w, st, fc]) => Reply::Status {
            width_mm: width(w).ok_or(LineError::BadArgs("STATUS"))?,
            state: BoardState::parse(st).ok_or(LineError::BadArgs("STATUS"))?,
            fault: fc.parse().map_err(|_| LineError::BadArgs("STATUS"))?,
        },
        ("PONG", [t]) => Reply::Pong {
            uptime_ms: t.parse().map_err(|_| LineError::BadArgs("PONG"))?,
        },
        ("FAULT", [c, t]) => Reply::Fault {
            code: c.parse().map_err(|_| LineError::BadArgs("FAULT"))?,
            text: (*t).to_string(),
        },
        ("ACK" | "NAK" | "DONE" | "STATUS" | "PONG" | "FAULT", _) => {
            return Err(LineError::BadArgs("reply"));
        }
        (k, _) => return Err(LineError::Unknown(k.chars().take(12).collect())),
    };
    // Sequence 0 is reserved for unsolicited FAULT events, and FAULT only comes unsolicited.
    match (&r, seq) {
        (Reply::Fault { .. }, 0) => {}
        (Reply::Fault { .. }, _) | (_, 0) => return Err(LineError::BadSequence),
        _ => {}
    }
    Ok((seq, r))
}

/// Splits a byte stream into lines; over-long lines are discarded whole (counted).
#[derive(Default)]
pub struct LineSplitter {
    buf: Vec<u8>,
    discarding: bool,
    pub overlong: u64,
}

impl LineSplitter {
    pub fn push(&mut self, bytes: &[u8], mut out: impl FnMut(&[u8])) {
        for &b in bytes {
            if b == b'\n' {
                if self.discarding {
                    self.discarding = false;
                } else {
                    out(&self.buf);
                }
                self.buf.clear();
                continue;
            }
            if self.discarding {
                continue;
            }
            if self.buf.len() > MAX_LINE {
                self.buf.clear();
                self.discarding = true;
                self.overlong += 1;
                continue;
            }
            self.buf.push(b);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc_is_ccitt_false() {
        assert_eq!(crc16(b"123456789"), 0x29B1);
    }

    #[test]
    fn round_trips() {
        let cmds = [
            Command::Ping,
            Command::Status,
            Command::Open { width_mm: 25.0 },
            Command::Close,
            Command::Release,
            Command::Stop,
            Command::Reset,
        ];
        for (i, c) in cmds.iter().enumerate() {
            let seq = 1 + i as u16 * 9000;
            let line = encode_command(seq, c);
            assert!(line.ends_with('\n') && line.len() <= MAX_LINE + 1, "{line}");
            assert_eq!(decode_command(line.as_bytes()).unwrap(), (seq, *c), "{line}");
        }
        let replies = [
            Reply::Ack(Verb::Open),
            Reply::Nak(Verb::Close, NakReason::Busy),
            Reply::Done {
                verb: Verb::Close,
                width_mm: 3.5,
                gripped: true,
            },
            Reply::Status {
                width_mm: 50.0,
                state: BoardState::Holding,
                fault: 0,
            },
            Reply::Pong { uptime_ms: 123456789 },
        ];
        for r in &replies {
            let line = encode_reply(65535, r);
            assert_eq!(
                decode_reply(line.as_bytes()).unwrap(),
                (65535, r.clone()),
                "{line}"
            );
        }
        let f = Reply::Fault {
            code: 4,
            text: "WATCHDOG".into(),
        };
        assert_eq!(decode_reply(encode_reply(0, &f).as_bytes()).unwrap(), (0, f));
        assert_eq!(
            encode_command(7, &Command::Open { width_mm: 25.0 }),
            format!(">7 OPEN 25.0*{:04X}\n", crc16(b">7 OPEN 25.0"))
        );
    }

    #[test]
    fn hostile_lines_are_rejected() {
        let good = encode_reply(5, &Reply::Ack(Verb::Open));
        // Every single-byte change is caught.
        let body = good.trim_end().as_bytes().to_vec();
        for i in 0..body.len() {
            for delta in [1u8, 0x20, 0x80] {
                let mut b = body.clone();
                b[i] = b[i].wrapping_add(delta);
                assert!(
                    decode_reply(&b).is_err(),
                    "accepted {:?}",
                    String::from_utf8_lossy(&b)
                );
            }
        }
        let bad: Vec<Vec<u8>> = vec![
            b"".to_vec(),
            b"\n".to_vec(),
            b"garbage".to_vec(),
            b"<5 ACK OPEN".to_vec(),
            b"<5 ACK OPEN*zzzz".to_vec(),
            b"<5 ACK OPEN*12345".to_vec(),
            b"<5 ACK OPEN*abcd".to_vec(),
            vec![b'<'; 300],
            vec![0xFF, 0xFE, b'\n'],
            frame('<', 0, "ACK OPEN").into_bytes(), // seq 0 reserved
            frame('<', 5, "FAULT 2 STALL").into_bytes(), // FAULT must be unsolicited
            frame('<', 5, "ACK JUMP").into_bytes(), // unknown verb
            frame('<', 5, "WAT").into_bytes(),      // unknown kind
            frame('<', 5, "DONE OPEN nan GRIP").into_bytes(), // bad width
            frame('<', 5, "DONE OPEN 1e3 GRIP").into_bytes(), // exponent
            frame('<', 5, "DONE OPEN 999.0 GRIP").into_bytes(), // out of range
            frame('<', 5, "DONE OPEN 25.0 MAYBE").into_bytes(),
            frame('<', 5, "STATUS 25.0 DANCING 0").into_bytes(),
            frame('<', 5, "ACK  OPEN").into_bytes(), // empty field
            frame('<', 5, "ACK OPEN extra").into_bytes(),
            frame('<', 5, "PONG -1").into_bytes(),
            frame('>', 5, "ACK OPEN").into_bytes(), // host framing on the board side
        ];
        for b in bad {
            assert!(
                decode_reply(&b).is_err(),
                "accepted {:?}",
                String::from_utf8_lossy(&b)
            );
        }
        // The seq field: too long, not digits, overflow.
        let mut l = String::from("<123456 ACK OPEN");
        let c = crc16(l.as_bytes());
        l.push_str(&format!("*{c:04X}"));
        assert_eq!(decode_reply(l.as_bytes()), Err(LineError::BadSequence));
        let mut l = String::from("<99999 ACK OPEN");
        let c = crc16(l.as_bytes());
        l.push_str(&format!("*{c:04X}"));
        assert_eq!(decode_reply(l.as_bytes()), Err(LineError::BadSequence));
        // Commands: seq 0, missing or extra args, bad width.
        for b in [
            frame('>', 0, "PING"),
            frame('>', 1, "OPEN"),
            frame('>', 1, "OPEN 25.0 3"),
            frame('>', 1, "OPEN -5"),
            frame('>', 1, "CLOSE now"),
            frame('>', 1, "FIRE"),
        ] {
            assert!(decode_command(b.as_bytes()).is_err(), "accepted {b}");
        }
    }

    #[test]
    fn splitter_discards_overlong_lines() {
        let mut s = LineSplitter::default();
        let mut got = Vec::new();
        let mut input = vec![b'x'; 500];
        input.push(b'\n');
        input.extend_from_slice(b"ok\r\nfine\n");
        for piece in input.chunks(7) {
            s.push(piece, |l| got.push(l.to_vec()));
        }
        assert_eq!(got, vec![b"ok\r".to_vec(), b"fine".to_vec()]);
        assert_eq!(s.overlong, 1);
    }
}
