//! The supervisor's side of systemd's notify protocol: READY=1 once every stage is healthy,
//! WATCHDOG=1 at half the watchdog interval while the supervision loop runs, STATUS= with a
//! one-line summary, STOPPING=1 on shutdown. Without NOTIFY_SOCKET (not under systemd) every
//! call is a no-op.

use sd_notify::NotifyState;
use std::time::{Duration, Instant};

pub struct SystemdNotifier {
    watchdog_period: Option<Duration>,
    last_watchdog: Option<Instant>,
    ready_sent: bool,
    last_status: String,
}

impl SystemdNotifier {
    /// Reads WATCHDOG_USEC/WATCHDOG_PID from the environment.
    pub fn from_env() -> Self {
        Self {
            watchdog_period: sd_notify::watchdog_enabled().map(|d| d / 2),
            last_watchdog: None,
            ready_sent: false,
            last_status: String::new(),
        }
    }

    fn send(&self, states: &[NotifyState]) {
        if let Err(e) = sd_notify::notify(states) {
            log::warn!("sd_notify failed: {e}");
        }
    }

    /// READY=1, once.
    pub fn ready(&mut self) {
        if !self.ready_sent {
            self.ready_sent = true;
            self.send(&[NotifyState::Ready]);
        }
    }

    /// WATCHDOG=1 when half the interval has passed since the last one.
    pub fn watchdog(&mut self, now: Instant) {
        if let Some(period) = self.watchdog_period {
            if self.last_watchdog.is_none_or(|t| now.duration_since(t) >= period) {
                self.last_watchdog = Some(now);
                self.send(&[NotifyState::Watchdog]);
            }
        }
    }

    /// STATUS=..., only when it changed.
    pub fn status(&mut self, text: &str) {
        if text != self.last_status {
            self.last_status = text.to_string();
            self.send(&[NotifyState::Status(text)]);
        }
    }

    pub fn stopping(&mut self) {
        self.send(&[NotifyState::Stopping]);
    }
}

/// Environment variables a stage must not inherit: only the supervisor talks to systemd.
pub const SYSTEMD_ENV: [&str; 4] = ["NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID", "LISTEN_FDS"];
