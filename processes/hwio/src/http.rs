//! A synchronous HTTP/1.1 POST client for one XML-RPC endpoint.
//!
//! One persistent connection (the FR5's port 20003 may not tolerate concurrent clients),
//! a deadline on every call, reconnect with exponential backoff. A request that may have
//! reached the controller is never re-sent unless the caller marks it idempotent: resending
//! a motion command after a lost answer could move the arm twice.

use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpStream, ToSocketAddrs};
use std::time::{Duration, Instant};

/// Largest response header block accepted.
pub const MAX_HEADER_BYTES: usize = 16 * 1024;
/// Largest response body accepted.
pub const MAX_BODY_BYTES: usize = crate::xmlrpc::MAX_DOCUMENT_BYTES;

const BACKOFF_START: Duration = Duration::from_millis(50);
const BACKOFF_MAX: Duration = Duration::from_secs(2);

#[derive(Debug, thiserror::Error)]
pub enum HttpError {
    #[error("cannot resolve {0}")]
    Resolve(String),
    #[error("connect to {addr} failed: {source}")]
    Connect { addr: String, source: std::io::Error },
    #[error("no answer within the deadline ({0:?})")]
    Timeout(Duration),
    #[error("waiting out reconnect backoff would pass the deadline")]
    Backoff,
    #[error("connection lost: {0}")]
    Io(#[from] std::io::Error),
    #[error("peer closed the connection before answering")]
    ClosedEarly,
    #[error("malformed HTTP response: {0}")]
    Malformed(String),
    #[error("HTTP status {0}")]
    Status(u16),
    #[error("response too large ({0} bytes)")]
    TooLarge(usize),
}

impl HttpError {
    /// Whether the request may have reached the server (after which only idempotent calls
    /// are repeated).
    fn maybe_delivered(&self) -> bool {
        !matches!(
            self,
            HttpError::Resolve(_) | HttpError::Connect { .. } | HttpError::Backoff
        )
    }
}

/// Counters for diagnostics and tests.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct HttpStats {
    pub requests: u64,
    pub connects: u64,
    pub connect_failures: u64,
    pub reused: u64,
    pub retries: u64,
}

#[derive(Debug, Clone)]
pub struct HttpEndpoint {
    pub host: String,
    pub port: u16,
    pub path: String,
    pub connect_timeout: Duration,
}

pub struct HttpClient {
    ep: HttpEndpoint,
    conn: Option<TcpStream>,
    backoff: Duration,
    not_before: Option<Instant>,
    stats: HttpStats,
}

impl HttpClient {
    pub fn new(ep: HttpEndpoint) -> Self {
        Self {
            ep,
            conn: None,
            backoff: BACKOFF_START,
            not_before: None,
            stats: HttpStats::default(),
        }
    }

    pub fn endpoint(&self) -> &HttpEndpoint {
        &self.ep
    }

    pub fn stats(&self) -> HttpStats {
        self.stats
    }

    pub fn is_connected(&self) -> bool {
        self.conn.is_some()
    }

    /// Drops the connection (the next call reconnects).
    pub fn disconnect(&mut self) {
        self.conn = None;
    }

    fn resolve(&self) -> Result<SocketAddr, HttpError> {
        let what = format!("{}:{}", self.ep.host, self.ep.port);
        (self.ep.host.as_str(), self.ep.port)
            .to_socket_addrs()
            .map_err(|_| HttpError::Resolve(what.clone()))?
            .next()
            .ok_or(HttpError::Resolve(what))
    }

    fn connect(&mut self, deadline: Instant) -> Result<(), HttpError> {
        if let Some(nb) = self.not_before {
            let now = Instant::now();
            if nb > now {
                if nb >= deadline {
                    return Err(HttpError::Backoff);
                }
                std::thread::sleep(nb - now);
            }
        }
        let addr = self.resolve()?;
        let remaining = deadline.saturating_duration_since(Instant::now());
        let timeout = self
            .ep
            .connect_timeout
            .min(remaining)
            .max(Duration::from_millis(1));
        self.stats.connects += 1;
        match TcpStream::connect_timeout(&addr, timeout) {
            Ok(s) => {
                let _ = s.set_nodelay(true);
                self.conn = Some(s);
                self.backoff = BACKOFF_START;
                self.not_before = None;
                Ok(())
            }
            Err(e) => {
                self.stats.connect_failures += 1;
                self.not_before = Some(Instant::now() + self.backoff);
                self.backoff = (self.backoff * 2).min(BACKOFF_MAX);
                Err(HttpError::Connect {
                    addr: addr.to_string(),
                    source: e,
                })
            }
        }
    }

    /// Whether an idle kept-alive connection is still usable (the peer may have closed it).
    fn idle_connection_alive(s: &TcpStream) -> bool {
        if s.set_nonblocking(true).is_err() {
            return false;
        }
        let mut b = [0u8; 1];
        let alive = match s.peek(&mut b) {
            Ok(_) => false, // EOF, or bytes nobody asked for: either way not reusable
            Err(e) => e.kind() == ErrorKind::WouldBlock,
        };
        s.set_nonblocking(false).is_ok() && alive
    }

    /// POSTs `body` and returns the response body. `idempotent` calls are retried once on a
    /// fresh connection when the reused one turns out dead.
    pub fn post(&mut self, body: &[u8], timeout: Duration, idempotent: bool) -> Result<Vec<u8>, HttpError> {
        let deadline = Instant::now() + timeout;
        self.stats.requests += 1;
        let mut attempt = 0;
        loop {
            attempt += 1;
            let reused = match &self.conn {
                Some(s) if Self::idle_connection_alive(s) => true,
                Some(_) => {
                    self.conn = None;
                    false
                }
                None => false,
            };
            if !reused {
                // Connect failures happen before anything was sent: retry them with backoff
                // until the deadline.
                loop {
                    match self.connect(deadline) {
                        Ok(()) => break,
                        Err(e) if Instant::now() < deadline && !matches!(e, HttpError::Backoff) => {
                            log::debug!("{e}; retrying");
                            continue;
                        }
                        Err(e) => return Err(e),
                    }
                }
            } else {
                self.stats.reused += 1;
            }
            match self.exchange(body, deadline) {
                Ok(r) => return Ok(r),
                Err(e) => {
                    self.conn = None;
                    let retry = reused && idempotent && attempt == 1 && Instant::now() < deadline;
                    if retry || !e.maybe_delivered() {
                        self.stats.retries += 1;
                        continue;
                    }
                    return Err(e);
                }
            }
        }
    }

    fn exchange(&mut self, body: &[u8], deadline: Instant) -> Result<Vec<u8>, HttpError> {
        let host = self.ep.host.clone();
        let port = self.ep.port;
        let path = self.ep.path.clone();
        let s = self.conn.as_mut().ok_or(HttpError::ClosedEarly)?;
        let head = format!(
            "POST {path} HTTP/1.1\r\nHost: {host}:{port}\r\nUser-Agent: pepper-hwio\r\n\
Content-Type: text/xml\r\nContent-Length: {}\r\nConnection: keep-alive\r\n\r\n",
            body.len()
        );
        let mut req = head.into_bytes();
        req.extend_from_slice(body);
        set_timeouts(s, deadline)?;
        s.write_all(&req).map_err(|e| timeout_or_io(e, deadline))?;
        let (resp, keep) = read_response(s, deadline)?;
        if !keep {
            self.conn = None;
        }
        Ok(resp)
    }
}

fn remaining(deadline: Instant) -> Result<Duration, HttpError> {
    let r = deadline.saturating_duration_since(Instant::now());
    if r.is_zero() {
        Err(HttpError::Timeout(Duration::ZERO))
    } else {
        Ok(r)
    }
}

fn set_timeouts(s: &TcpStream, deadline: Instant) -> Result<(), HttpError> {
    let r = remaining(deadline)?;
    s.set_read_timeout(Some(r))?;
    s.set_write_timeout(Some(r))?;
    Ok(())
}

fn timeout_or_io(e: std::io::Error, deadline: Instant) -> HttpError {
    match e.kind() {
        ErrorKind::WouldBlock | ErrorKind::TimedOut => {
            HttpError::Timeout(deadline.saturating_duration_since(Instant::now()))
        }
        _ => HttpError::Io(e),
    }
}

fn find_subslice(h: &[u8], n: &[u8]) -> Option<usize> {
    h.windows(n.len()).position(|w| w == n)
}

/// Reads one response; returns the body and whether the connection may be kept. Public so
/// that the fuzz targets (docs/fuzzing.md) drive it from bytes.
pub fn read_response<R: Read + ReadTimeout>(
    s: &mut R,
    deadline: Instant,
) -> Result<(Vec<u8>, bool), HttpError> {
    let mut buf: Vec<u8> = Vec::with_capacity(1024);
    let mut chunk = [0u8; 4096];
    let header_end = loop {
        if let Some(i) = find_subslice(&buf, b"\r\n\r\n") {
            break i;
        }
        if buf.len() > MAX_HEADER_BYTES {
            return Err(HttpError::Malformed("header block too large".into()));
        }
        s.set_deadline(deadline)?;
        let n = s.read(&mut chunk).map_err(|e| timeout_or_io(e, deadline))?;
        if n == 0 {
            return Err(if buf.is_empty() {
                HttpError::ClosedEarly
            } else {
                HttpError::Malformed("connection closed inside the header".into())
            });
        }
        buf.extend_from_slice(&chunk[..n]);
    };
    let head = std::str::from_utf8(&buf[..header_end])
        .map_err(|_| HttpError::Malformed("header is not UTF-8".into()))?;
    let mut lines = head.split("\r\n");
    let status_line = lines.next().unwrap_or("");
    let mut parts = status_line.splitn(3, ' ');
    let version = parts.next().unwrap_or("");
    let code = parts.next().unwrap_or("");
    if !version.starts_with("HTTP/1.") {
        return Err(HttpError::Malformed(format!(
            "status line {:?}",
            trunc(status_line)
        )));
    }
    let code: u16 = code
        .parse()
        .map_err(|_| HttpError::Malformed(format!("status line {:?}", trunc(status_line))))?;
    let mut keep = version == "HTTP/1.1";
    let mut length: Option<usize> = None;
    for line in lines {
        let Some((k, v)) = line.split_once(':') else {
            return Err(HttpError::Malformed(format!("header line {:?}", trunc(line))));
        };
        let v = v.trim();
        match k.trim().to_ascii_lowercase().as_str() {
            "content-length" => {
                let n: usize = v
                    .parse()
                    .map_err(|_| HttpError::Malformed(format!("content-length {:?}", trunc(v))))?;
                if n > MAX_BODY_BYTES {
                    return Err(HttpError::TooLarge(n));
                }
                if length.is_some_and(|l| l != n) {
                    return Err(HttpError::Malformed("conflicting content-length".into()));
                }
                length = Some(n);
            }
            "transfer-encoding" if !v.eq_ignore_ascii_case("identity") => {
                return Err(HttpError::Malformed(format!(
                    "unsupported transfer-encoding {v:?}"
                )));
            }
            "connection" => {
                if v.eq_ignore_ascii_case("close") {
                    keep = false;
                } else if v.eq_ignore_ascii_case("keep-alive") {
                    keep = true;
                }
            }
            _ => {}
        }
    }
    let mut body = buf[header_end + 4..].to_vec();
    match length {
        Some(n) => {
            if body.len() > n {
                // Bytes beyond the declared body: the connection is out of step.
                return Err(HttpError::Malformed("more bytes than content-length".into()));
            }
            while body.len() < n {
                s.set_deadline(deadline)?;
                let want = (n - body.len()).min(chunk.len());
                let k = s
                    .read(&mut chunk[..want])
                    .map_err(|e| timeout_or_io(e, deadline))?;
                if k == 0 {
                    return Err(HttpError::Malformed(format!(
                        "body truncated at {} of {n} bytes",
                        body.len()
                    )));
                }
                body.extend_from_slice(&chunk[..k]);
            }
        }
        None => {
            // No length: the body ends when the server closes.
            keep = false;
            loop {
                s.set_deadline(deadline)?;
                let k = s.read(&mut chunk).map_err(|e| timeout_or_io(e, deadline))?;
                if k == 0 {
                    break;
                }
                body.extend_from_slice(&chunk[..k]);
                if body.len() > MAX_BODY_BYTES {
                    return Err(HttpError::TooLarge(body.len()));
                }
            }
        }
    }
    if code != 200 {
        return Err(HttpError::Status(code));
    }
    Ok((body, keep))
}

fn trunc(s: &str) -> String {
    s.chars().take(60).collect()
}

/// A reader whose read timeout can follow a deadline (a TcpStream, or a test double).
pub trait ReadTimeout {
    fn set_deadline(&mut self, deadline: Instant) -> Result<(), HttpError>;
}

impl ReadTimeout for TcpStream {
    fn set_deadline(&mut self, deadline: Instant) -> Result<(), HttpError> {
        let r = remaining(deadline)?;
        self.set_read_timeout(Some(r))?;
        Ok(())
    }
}

/// Bytes already in memory (tests and fuzzing): reads never block, so the deadline is moot.
impl<B: AsRef<[u8]>> ReadTimeout for std::io::Cursor<B> {
    fn set_deadline(&mut self, _deadline: Instant) -> Result<(), HttpError> {
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Cursor;
    use std::net::TcpListener;

    fn parse(raw: &[u8]) -> Result<(Vec<u8>, bool), HttpError> {
        let mut c = Cursor::new(raw.to_vec());
        read_response(&mut c, Instant::now() + Duration::from_secs(1))
    }

    #[test]
    fn parses_keep_alive_and_close() {
        let (b, keep) = parse(b"HTTP/1.1 200 OK\r\nContent-Length: 3\r\n\r\nabc").unwrap();
        assert_eq!((b.as_slice(), keep), (&b"abc"[..], true));
        let (b, keep) = parse(b"HTTP/1.0 200 OK\r\nContent-length: 2\r\n\r\nhi").unwrap();
        assert_eq!((b.as_slice(), keep), (&b"hi"[..], false));
        let (b, keep) = parse(b"HTTP/1.1 200 OK\r\nConnection: close\r\n\r\nto-eof").unwrap();
        assert_eq!((b.as_slice(), keep), (&b"to-eof"[..], false));
    }

    #[test]
    fn rejects_hostile_responses() {
        let bad: &[&[u8]] = &[
            b"",
            b"HTTP/1.1 200 OK\r\nContent-Length: 10\r\n\r\nabc",
            b"HTTP/1.1 200 OK\r\nContent-Length: 99999999999999999999\r\n\r\n",
            b"HTTP/1.1 200 OK\r\nContent-Length: 2000000\r\n\r\n",
            b"HTTP/1.1 200 OK\r\nContent-Length: 1\r\nContent-Length: 2\r\n\r\nab",
            b"HTTP/1.1 200 OK\r\nTransfer-Encoding: chunked\r\n\r\n3\r\nabc\r\n0\r\n\r\n",
            b"HTTP/1.1 500 Internal\r\nContent-Length: 0\r\n\r\n",
            b"SMTP ready\r\n\r\n",
            b"HTTP/1.1 2x0 OK\r\n\r\n",
            b"HTTP/1.1 200 OK\r\nno colon here\r\n\r\n",
            b"HTTP/1.1 200 OK\r\nContent-Length: 1\r\n\r\nab",
            b"HTTP/1.1 200 OK\r\nX: \xff\xfe\r\n\r\n",
        ];
        for raw in bad {
            assert!(parse(raw).is_err(), "accepted {:?}", String::from_utf8_lossy(raw));
        }
        let mut endless = b"HTTP/1.1 200 OK\r\n".to_vec();
        endless.extend(std::iter::repeat_n(b'x', MAX_HEADER_BYTES + 10));
        assert!(parse(&endless).is_err());
    }

    fn ep(port: u16) -> HttpEndpoint {
        HttpEndpoint {
            host: "127.0.0.1".into(),
            port,
            path: "/RPC2".into(),
            connect_timeout: Duration::from_millis(500),
        }
    }

    #[test]
    fn times_out_on_a_silent_server() {
        let l = TcpListener::bind("127.0.0.1:0").unwrap();
        let port = l.local_addr().unwrap().port();
        let t = std::thread::spawn(move || {
            let (s, _) = l.accept().unwrap();
            std::thread::sleep(Duration::from_millis(600));
            drop(s);
        });
        let mut c = HttpClient::new(ep(port));
        let err = c.post(b"x", Duration::from_millis(200), false).unwrap_err();
        assert!(matches!(err, HttpError::Timeout(_)), "{err}");
        t.join().unwrap();
    }

    #[test]
    fn connect_refused_backs_off_until_the_deadline() {
        let port = {
            let l = TcpListener::bind("127.0.0.1:0").unwrap();
            l.local_addr().unwrap().port()
        };
        let mut c = HttpClient::new(ep(port));
        let err = c.post(b"x", Duration::from_millis(300), true).unwrap_err();
        assert!(
            matches!(err, HttpError::Connect { .. } | HttpError::Backoff),
            "{err}"
        );
        let s = c.stats();
        assert!(s.connect_failures >= 2, "{s:?}");
        // Backoff, not a busy loop: a handful of attempts in 300 ms.
        assert!(s.connect_failures < 20, "{s:?}");
    }

    #[test]
    fn keeps_one_connection_and_reconnects_after_close() {
        let l = TcpListener::bind("127.0.0.1:0").unwrap();
        let port = l.local_addr().unwrap().port();
        let t = std::thread::spawn(move || {
            let mut accepted = 0;
            // First connection: two keep-alive answers, then close. Second: one answer.
            for answers in [2, 1] {
                let (mut s, _) = l.accept().unwrap();
                accepted += 1;
                for _ in 0..answers {
                    let mut buf = Vec::new();
                    let mut b = [0u8; 1024];
                    while find_subslice(&buf, b"\r\n\r\n").is_none() {
                        let n = s.read(&mut b).unwrap();
                        buf.extend_from_slice(&b[..n]);
                    }
                    // Body is 1 byte in this test.
                    if buf.len() < find_subslice(&buf, b"\r\n\r\n").unwrap() + 5 {
                        let _ = s.read(&mut b).unwrap();
                    }
                    s.write_all(b"HTTP/1.1 200 OK\r\nContent-Length: 2\r\n\r\nok")
                        .unwrap();
                }
            }
            accepted
        });
        let mut c = HttpClient::new(ep(port));
        for _ in 0..3 {
            assert_eq!(c.post(b"x", Duration::from_secs(5), true).unwrap(), b"ok");
            std::thread::sleep(Duration::from_millis(50));
        }
        assert_eq!(t.join().unwrap(), 2);
        let s = c.stats();
        assert_eq!(s.connects, 2, "{s:?}");
        assert_eq!(s.reused, 1, "{s:?}");
    }
}
