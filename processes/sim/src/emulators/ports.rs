//! Loopback ports for an emulator that another process binds a moment later.

use std::net::TcpListener;
use std::sync::atomic::{AtomicU64, Ordering};

/// Where the search starts when the kernel's ephemeral range begins higher.
const SEARCH_FROM: u16 = 20_000;

/// Calls in one process walk the range from different points.
static CALLS: AtomicU64 = AtomicU64::new(0);

/// The first port of the kernel's ephemeral range (`/proc/sys/net/ipv4/ip_local_port_range`).
fn ephemeral_low() -> Option<u16> {
    let text = std::fs::read_to_string("/proc/sys/net/ipv4/ip_local_port_range").ok()?;
    text.split_whitespace().next()?.parse().ok()
}

/// A loopback TCP port nobody listens on now, taken below the kernel's ephemeral range.
///
/// A port the kernel hands out for `bind(0)` is an ephemeral one: between the moment it is
/// released here and the moment the emulator binds it, the local end of any outgoing connection
/// on the machine may take it (seen in a 20-trial eval: the FR5 emulator's state port stayed in
/// use for a minute, and the trial was lost). Ports below the range are never handed out for
/// connections. Falls back to `bind(0)` when the range starts too low to leave room.
pub fn free_loopback_port() -> std::io::Result<u16> {
    let low = ephemeral_low().unwrap_or(32_768);
    if low > SEARCH_FROM + 1_000 {
        let span = u64::from(low - SEARCH_FROM);
        let call = CALLS.fetch_add(1, Ordering::Relaxed);
        let start = (u64::from(std::process::id()) * 7_919 + call * 104_729) % span;
        for k in 0..span {
            let port = SEARCH_FROM + ((start + k) % span) as u16;
            if TcpListener::bind(("127.0.0.1", port)).is_ok() {
                return Ok(port);
            }
        }
    }
    Ok(TcpListener::bind("127.0.0.1:0")?.local_addr()?.port())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ports_are_free_below_the_ephemeral_range_and_differ_between_calls() {
        let a = free_loopback_port().expect("a port");
        let b = free_loopback_port().expect("a port");
        assert_ne!(a, b, "two calls in a row");
        let low = ephemeral_low().unwrap_or(32_768);
        if low > SEARCH_FROM + 1_000 {
            assert!(
                (SEARCH_FROM..low).contains(&a) && (SEARCH_FROM..low).contains(&b),
                "{a} {b}"
            );
        }
        // Free: it can be bound right away.
        TcpListener::bind(("127.0.0.1", a)).expect("bind the port handed out");
    }
}
