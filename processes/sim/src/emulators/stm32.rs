//! An emulator of the STM32 end-effector board on a pseudo-terminal.
//!
//! The driver opens the pty's slave path (`/dev/pts/N`) as a serial port exactly as it
//! opens `/dev/ttyACM0`. The board speaks the line protocol of docs/hwio.md
//! and moves a linear actuator: 40 mm push-rod stroke for a 0-50 mm jaw opening (paper
//! Table 1), a cutting dwell at the end of a close, and a time-scale divisor. Faults can
//! be injected: a latched board fault, silence (no replies), a lost DONE, garbage and
//! corrupt lines, a stalled actuator, and the host-watchdog.

use pepper_hwio::effector::protocol::{
    decode_command, encode_reply, fault, BoardState, Command, LineError, LineSplitter, NakReason, Reply, Verb,
};
use std::fs::File;
use std::io::{Read, Write};
use std::os::fd::{AsFd, OwnedFd};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// What the jaws meet: harvest physics plugs in here.
pub trait JawHook: Send + Sync {
    /// The jaws start closing from `open_width_mm`; returns the width at which they stop on
    /// an object (a peduncle), or `None` when nothing is between them.
    fn on_close(&self, open_width_mm: f64) -> Option<f64>;
    /// The jaws open while holding an object (the fruit drops).
    fn on_release(&self);
}

#[derive(Debug, Clone)]
pub struct Stm32EmulatorConfig {
    /// Push-rod stroke for the full opening (paper: 40 mm).
    pub stroke_mm: f64,
    /// Jaw opening at full stroke (paper: 50 mm).
    pub max_width_mm: f64,
    /// Push-rod speed.
    pub rod_speed_mm_s: f64,
    /// Dwell at the end of a close while the blade cuts.
    pub cut_dwell_s: f64,
    /// RELEASE opens to this width.
    pub release_width_mm: f64,
    pub time_scale: f64,
    /// 0 = off; otherwise the board stops and latches WATCHDOG after this long without a
    /// valid frame from the host.
    pub watchdog_ms: u64,
    /// An actuation that has not finished after this many times its nominal duration is a
    /// STALL fault.
    pub stall_factor: f64,
}

impl Default for Stm32EmulatorConfig {
    fn default() -> Self {
        Self {
            stroke_mm: 40.0,
            max_width_mm: 50.0,
            rod_speed_mm_s: 40.0,
            cut_dwell_s: 0.45,
            release_width_mm: 30.0,
            time_scale: 1.0,
            watchdog_ms: 0,
            stall_factor: 3.0,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum Stm32EmulatorError {
    #[error("openpty: {0}")]
    Pty(nix::Error),
    #[error("cannot start a thread: {0}")]
    Thread(std::io::Error),
}

/// A command line as the board received it.
#[derive(Debug, Clone, PartialEq)]
pub struct ReceivedLine {
    pub at: Duration,
    /// Decoded, or why not.
    pub command: Result<(u16, Command), LineError>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Actuation {
    verb: Verb,
    seq: u16,
    target_mm: f64,
    /// Sim seconds of cutting dwell still to go once the target is reached.
    dwell_s: f64,
    elapsed_s: f64,
    nominal_s: f64,
    gripped: bool,
}

/// Injected faults.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Stm32Faults {
    /// No replies at all.
    pub silent: bool,
    /// ACK, but never DONE.
    pub drop_done: bool,
    /// The actuator does not move (the board raises STALL in time).
    pub stalled: bool,
    /// This many garbage lines before each reply.
    pub garbage_lines: u32,
    /// The next this many replies carry a wrong checksum.
    pub corrupt_replies: u32,
}

struct State {
    width_mm: f64,
    state: BoardState,
    fault_code: u16,
    act: Option<Actuation>,
    holding: bool,
    faults: Stm32Faults,
    received: Vec<ReceivedLine>,
    out: Vec<u8>,
    last_host_frame: Instant,
}

struct Shared {
    cfg: Stm32EmulatorConfig,
    state: Mutex<State>,
    stop: AtomicBool,
    started: Instant,
    hook: Option<Arc<dyn JawHook>>,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// A snapshot of the board.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoardSnapshot {
    pub width_mm: f64,
    pub state: BoardState,
    pub fault: u16,
    pub holding: bool,
    pub moving: bool,
}

/// The running board. Dropping it stops the thread and closes the pty.
pub struct Stm32Emulator {
    shared: Arc<Shared>,
    path: PathBuf,
    thread: Option<JoinHandle<()>>,
    _slave: OwnedFd,
}

impl Stm32Emulator {
    pub fn start(
        cfg: Stm32EmulatorConfig,
        hook: Option<Arc<dyn JawHook>>,
    ) -> Result<Self, Stm32EmulatorError> {
        let pty = nix::pty::openpty(None, None).map_err(Stm32EmulatorError::Pty)?;
        // Raw mode before the driver opens it: no echo, no CR/LF translation.
        let mut t = nix::sys::termios::tcgetattr(&pty.slave).map_err(Stm32EmulatorError::Pty)?;
        nix::sys::termios::cfmakeraw(&mut t);
        nix::sys::termios::tcsetattr(&pty.slave, nix::sys::termios::SetArg::TCSANOW, &t)
            .map_err(Stm32EmulatorError::Pty)?;
        let path = nix::unistd::ttyname(&pty.slave).map_err(Stm32EmulatorError::Pty)?;
        let master = File::from(pty.master);
        let shared = Arc::new(Shared {
            cfg,
            state: Mutex::new(State {
                width_mm: 0.0,
                state: BoardState::Idle,
                fault_code: fault::NONE,
                act: None,
                holding: false,
                faults: Stm32Faults::default(),
                received: Vec::new(),
                out: Vec::new(),
                last_host_frame: Instant::now(),
            }),
            stop: AtomicBool::new(false),
            started: Instant::now(),
            hook,
        });
        let sh = shared.clone();
        let thread = std::thread::Builder::new()
            .name("stm32emu".into())
            .spawn(move || board_loop(master, sh))
            .map_err(Stm32EmulatorError::Thread)?;
        Ok(Self {
            shared,
            path,
            thread: Some(thread),
            // Held open so the master never reads EIO between driver sessions.
            _slave: pty.slave,
        })
    }

    /// The device path to open as the serial port.
    pub fn device_path(&self) -> &std::path::Path {
        &self.path
    }

    pub fn snapshot(&self) -> BoardSnapshot {
        let s = self.shared.lock();
        BoardSnapshot {
            width_mm: s.width_mm,
            state: s.state,
            fault: s.fault_code,
            holding: s.holding,
            moving: s.act.is_some(),
        }
    }

    pub fn received(&self) -> Vec<ReceivedLine> {
        self.shared.lock().received.clone()
    }

    /// Commands that decoded, in order.
    pub fn commands(&self) -> Vec<(Duration, Command)> {
        self.received()
            .into_iter()
            .filter_map(|l| l.command.ok().map(|(_, c)| (l.at, c)))
            .collect()
    }

    /// The instant `ReceivedLine::at` counts from.
    pub fn started_at(&self) -> Instant {
        self.shared.started
    }

    pub fn set_faults(&self, f: Stm32Faults) {
        self.shared.lock().faults = f;
    }

    /// Latches a board fault and announces it (unsolicited FAULT event).
    pub fn inject_fault(&self, code: u16) {
        let mut s = self.shared.lock();
        latch(&mut s, code);
    }
}

impl Drop for Stm32Emulator {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn fault_name(code: u16) -> &'static str {
    match code {
        fault::STALL => "STALL",
        fault::OVERCURRENT => "OVERCURRENT",
        fault::WATCHDOG => "WATCHDOG",
        fault::POSITION => "POSITION",
        _ => "FAULT",
    }
}

fn latch(s: &mut State, code: u16) {
    s.fault_code = code;
    s.state = BoardState::Fault;
    s.act = None;
    let line = encode_reply(
        0,
        &Reply::Fault {
            code,
            text: fault_name(code).into(),
        },
    );
    if !s.faults.silent {
        s.out.extend_from_slice(line.as_bytes());
    }
}

fn reply(s: &mut State, seq: u16, r: &Reply) {
    if s.faults.silent {
        return;
    }
    for i in 0..s.faults.garbage_lines {
        s.out
            .extend_from_slice(format!("#noise {i} \x07\x7f~\n").as_bytes());
    }
    let mut line = encode_reply(seq, r).into_bytes();
    if s.faults.corrupt_replies > 0 {
        s.faults.corrupt_replies -= 1;
        // Flip one checksum digit.
        let n = line.len();
        line[n - 2] = if line[n - 2] == b'0' { b'1' } else { b'0' };
    }
    s.out.extend_from_slice(&line);
}

fn board_loop(mut master: File, sh: Arc<Shared>) {
    let mut split = LineSplitter::default();
    let mut buf = [0u8; 512];
    let mut last = Instant::now();
    while !sh.stop.load(Ordering::SeqCst) {
        let readable = {
            let mut fds = [nix::poll::PollFd::new(
                master.as_fd(),
                nix::poll::PollFlags::POLLIN,
            )];
            match nix::poll::poll(&mut fds, nix::poll::PollTimeout::from(4u8)) {
                Ok(n) if n > 0 => fds[0]
                    .revents()
                    .is_some_and(|r| r.contains(nix::poll::PollFlags::POLLIN)),
                _ => false,
            }
        };
        if readable {
            match master.read(&mut buf) {
                Ok(n) if n > 0 => {
                    let mut lines = Vec::new();
                    split.push(&buf[..n], |l| lines.push(l.to_vec()));
                    for l in lines {
                        handle_line(&sh, &l);
                    }
                }
                _ => std::thread::sleep(Duration::from_millis(2)),
            }
        }
        let now = Instant::now();
        let dt = (now - last).as_secs_f64() * sh.cfg.time_scale;
        last = now;
        let out = {
            let mut s = sh.lock();
            advance(&sh, &mut s, dt);
            std::mem::take(&mut s.out)
        };
        if !out.is_empty() && master.write_all(&out).is_err() {
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}

fn handle_line(sh: &Shared, line: &[u8]) {
    let decoded = decode_command(line);
    let mut s = sh.lock();
    s.received.push(ReceivedLine {
        at: sh.started.elapsed(),
        command: decoded.clone(),
    });
    let Ok((seq, cmd)) = decoded else {
        // Garbage is never acted on; nothing is answered (no trustworthy sequence).
        return;
    };
    s.last_host_frame = Instant::now();
    let faulted = s.state == BoardState::Fault;
    match cmd {
        Command::Ping => {
            let up = sh.started.elapsed().as_millis() as u64;
            reply(&mut s, seq, &Reply::Pong { uptime_ms: up });
        }
        Command::Status => {
            let r = Reply::Status {
                width_mm: s.width_mm,
                state: s.state,
                fault: s.fault_code,
            };
            reply(&mut s, seq, &r);
        }
        Command::Reset => {
            s.fault_code = fault::NONE;
            s.act = None;
            s.state = if s.holding {
                BoardState::Holding
            } else {
                BoardState::Stopped
            };
            reply(&mut s, seq, &Reply::Ack(Verb::Reset));
        }
        Command::Stop => {
            s.act = None;
            if !faulted {
                s.state = if s.holding {
                    BoardState::Holding
                } else {
                    BoardState::Stopped
                };
            }
            reply(&mut s, seq, &Reply::Ack(Verb::Stop));
            let done = Reply::Done {
                verb: Verb::Stop,
                width_mm: s.width_mm,
                gripped: s.holding,
            };
            if !s.faults.drop_done {
                reply(&mut s, seq, &done);
            }
        }
        Command::Open { .. } | Command::Close | Command::Release => {
            let verb = cmd.verb();
            if faulted {
                reply(&mut s, seq, &Reply::Nak(verb, NakReason::Fault));
                return;
            }
            if s.act.is_some() {
                reply(&mut s, seq, &Reply::Nak(verb, NakReason::Busy));
                return;
            }
            let cfg = &sh.cfg;
            let (target, state) = match cmd {
                Command::Open { width_mm } => {
                    if width_mm > cfg.max_width_mm || width_mm <= 0.0 {
                        reply(&mut s, seq, &Reply::Nak(verb, NakReason::Range));
                        return;
                    }
                    (width_mm, BoardState::Opening)
                }
                Command::Close => (0.0, BoardState::Closing),
                _ => (cfg.release_width_mm.min(cfg.max_width_mm), BoardState::Releasing),
            };
            let mut target = target;
            let mut gripped = false;
            if verb == Verb::Close {
                if let Some(obj) = sh.hook.as_ref().and_then(|h| h.on_close(s.width_mm)) {
                    target = obj.clamp(0.0, s.width_mm);
                    gripped = true;
                }
            }
            let rod_mm = (target - s.width_mm).abs() * cfg.stroke_mm / cfg.max_width_mm;
            let dwell = if verb == Verb::Close { cfg.cut_dwell_s } else { 0.0 };
            let nominal = rod_mm / cfg.rod_speed_mm_s + dwell;
            s.act = Some(Actuation {
                verb,
                seq,
                target_mm: target,
                dwell_s: dwell,
                elapsed_s: 0.0,
                nominal_s: nominal,
                gripped,
            });
            s.state = state;
            reply(&mut s, seq, &Reply::Ack(verb));
        }
    }
}

fn advance(sh: &Shared, s: &mut State, dt: f64) {
    let cfg = &sh.cfg;
    if cfg.watchdog_ms > 0
        && s.state != BoardState::Fault
        && s.last_host_frame.elapsed() > Duration::from_millis(cfg.watchdog_ms)
    {
        latch(s, fault::WATCHDOG);
        return;
    }
    let Some(mut a) = s.act else { return };
    a.elapsed_s += dt;
    if !s.faults.stalled {
        let w_speed = cfg.rod_speed_mm_s * cfg.max_width_mm / cfg.stroke_mm;
        let step = w_speed * dt;
        let d = a.target_mm - s.width_mm;
        if d.abs() <= step {
            s.width_mm = a.target_mm;
            if a.verb == Verb::Release && s.holding {
                s.holding = false;
                if let Some(h) = &sh.hook {
                    h.on_release();
                }
            }
            if a.dwell_s > 0.0 {
                a.dwell_s -= dt - d.abs() / w_speed;
            }
        } else {
            s.width_mm += step * d.signum();
            if a.verb == Verb::Release && s.holding {
                // The fruit drops as soon as the jaws leave the peduncle.
                s.holding = false;
                if let Some(h) = &sh.hook {
                    h.on_release();
                }
            }
        }
    }
    let reached = (s.width_mm - a.target_mm).abs() < 1e-9 && a.dwell_s <= 0.0;
    // A stall is an actuator that has not arrived in time. Checked after this step's motion:
    // checked before it, one late tick of a starved emulator thread (a large `dt`, the jaws
    // then a step from home) read as a stall on a loaded machine.
    if !reached && a.elapsed_s > a.nominal_s * cfg.stall_factor + 0.05 {
        latch(s, fault::STALL);
        return;
    }
    if reached {
        s.act = None;
        if a.verb == Verb::Close && a.gripped {
            s.holding = true;
        }
        s.state = match a.verb {
            Verb::Open | Verb::Release => BoardState::Open,
            Verb::Close if a.gripped => BoardState::Holding,
            _ => BoardState::Closed,
        };
        if !s.faults.drop_done {
            let done = Reply::Done {
                verb: a.verb,
                width_mm: s.width_mm,
                gripped: a.verb == Verb::Close && a.gripped,
            };
            reply(s, a.seq, &done);
        }
    } else {
        s.act = Some(a);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(cfg: &Stm32EmulatorConfig, stalled: bool) -> State {
        State {
            width_mm: cfg.max_width_mm,
            state: BoardState::Closing,
            fault_code: 0,
            act: None,
            holding: false,
            faults: Stm32Faults {
                stalled,
                ..Stm32Faults::default()
            },
            received: Vec::new(),
            out: Vec::new(),
            last_host_frame: Instant::now(),
        }
    }

    /// The board (its own state is not what `advance` is given) and the state to advance.
    fn board(stalled: bool) -> (Shared, State) {
        let cfg = Stm32EmulatorConfig {
            watchdog_ms: 0,
            ..Stm32EmulatorConfig::default()
        };
        let s = state(&cfg, stalled);
        let sh = Shared {
            state: Mutex::new(state(&cfg, stalled)),
            cfg,
            stop: AtomicBool::new(false),
            started: Instant::now(),
            hook: None,
        };
        (sh, s)
    }

    fn close(sh: &Shared, s: &mut State) {
        let rod_mm = s.width_mm * sh.cfg.stroke_mm / sh.cfg.max_width_mm;
        s.act = Some(Actuation {
            verb: Verb::Close,
            seq: 1,
            target_mm: 0.0,
            dwell_s: 0.0,
            elapsed_s: 0.0,
            nominal_s: rod_mm / sh.cfg.rod_speed_mm_s,
            gripped: false,
        });
    }

    #[test]
    fn one_late_tick_finishes_the_motion_and_a_blocked_actuator_stalls() {
        // A starved emulator thread: one tick of ten times the nominal time. The jaws get
        // there in that tick; that is no stall.
        let (sh, mut s) = board(false);
        close(&sh, &mut s);
        let nominal = s.act.map(|a| a.nominal_s).unwrap_or_default();
        advance(&sh, &mut s, nominal * 10.0);
        assert_eq!(s.fault_code, 0, "a late tick read as a stall");
        assert!(s.act.is_none() && s.width_mm.abs() < 1e-9);
        // An actuator that does not move stalls, in small ticks or in one late one.
        for ticks in [1usize, 400] {
            let (sh, mut s) = board(true);
            close(&sh, &mut s);
            let limit = nominal * sh.cfg.stall_factor + 0.05;
            for _ in 0..ticks {
                advance(&sh, &mut s, 1.1 * limit / ticks as f64);
            }
            assert_eq!(s.fault_code, fault::STALL, "{ticks} ticks");
        }
    }
}
