//! A deliberately small HTTP/1.1 subset for the operator page: one request per connection
//! (`Connection: close`), bounded request size, no request bodies beyond a small limit. Plain
//! functions over readers and writers, so they are tested without sockets.

use std::io::{BufRead, Write};

/// Longest request line or header line accepted.
pub const MAX_LINE_BYTES: usize = 8 * 1024;
/// Most header lines accepted.
pub const MAX_HEADERS: usize = 64;
/// Largest request body read (and ignored): the actions carry none.
pub const MAX_BODY_BYTES: usize = 4 * 1024;

/// A parsed request.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Request {
    pub method: String,
    /// The path without the query string.
    pub path: String,
    pub query: String,
    /// Header names lower-cased, values trimmed.
    pub headers: Vec<(String, String)>,
}

impl Request {
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(n, _)| n.eq_ignore_ascii_case(name))
            .map(|(_, v)| v.as_str())
    }
}

/// Why a request could not be read; each maps to a status code.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ParseError {
    #[error("connection closed before a request")]
    Closed,
    #[error("malformed request: {0}")]
    Malformed(&'static str),
    #[error("request too large: {0}")]
    TooLarge(&'static str),
    #[error("read failed: {0}")]
    Io(String),
}

impl ParseError {
    pub fn status(&self) -> u16 {
        match self {
            ParseError::TooLarge(_) => 431,
            _ => 400,
        }
    }
}

/// Reads one line (up to CRLF or LF) of at most [`MAX_LINE_BYTES`]; `None` at end of input.
fn read_line(r: &mut impl BufRead) -> Result<Option<String>, ParseError> {
    let mut buf = Vec::new();
    loop {
        let available = r.fill_buf().map_err(|e| ParseError::Io(e.to_string()))?;
        if available.is_empty() {
            return if buf.is_empty() {
                Ok(None)
            } else {
                Err(ParseError::Malformed("truncated line"))
            };
        }
        let (take, done) = match available.iter().position(|b| *b == b'\n') {
            Some(i) => (i + 1, true),
            None => (available.len(), false),
        };
        if buf.len() + take > MAX_LINE_BYTES {
            return Err(ParseError::TooLarge("line"));
        }
        buf.extend_from_slice(&available[..take]);
        r.consume(take);
        if done {
            break;
        }
    }
    while matches!(buf.last(), Some(b'\n' | b'\r')) {
        buf.pop();
    }
    String::from_utf8(buf)
        .map(Some)
        .map_err(|_| ParseError::Malformed("not UTF-8"))
}

/// Reads a request head (request line and headers) and discards a small body.
pub fn parse_request(r: &mut impl BufRead) -> Result<Request, ParseError> {
    let line = read_line(r)?.ok_or(ParseError::Closed)?;
    let mut parts = line.split(' ');
    let (Some(method), Some(target), Some(version), None) =
        (parts.next(), parts.next(), parts.next(), parts.next())
    else {
        return Err(ParseError::Malformed("request line"));
    };
    if !version.starts_with("HTTP/1.") {
        return Err(ParseError::Malformed("HTTP version"));
    }
    if method.is_empty() || !method.bytes().all(|b| b.is_ascii_uppercase()) {
        return Err(ParseError::Malformed("method"));
    }
    if !target.starts_with('/') {
        return Err(ParseError::Malformed("target"));
    }
    let (path, query) = match target.split_once('?') {
        Some((p, q)) => (p, q),
        None => (target, ""),
    };
    let mut headers = Vec::new();
    loop {
        let line = read_line(r)?.ok_or(ParseError::Malformed("headers not terminated"))?;
        if line.is_empty() {
            break;
        }
        if headers.len() >= MAX_HEADERS {
            return Err(ParseError::TooLarge("headers"));
        }
        let (name, value) = line.split_once(':').ok_or(ParseError::Malformed("header"))?;
        if name.is_empty() || name.contains(' ') {
            return Err(ParseError::Malformed("header name"));
        }
        headers.push((name.to_ascii_lowercase(), value.trim().to_string()));
    }
    let req = Request {
        method: method.to_string(),
        path: path.to_string(),
        query: query.to_string(),
        headers,
    };
    if let Some(len) = req.header("content-length") {
        let n: usize = len.parse().map_err(|_| ParseError::Malformed("content-length"))?;
        if n > MAX_BODY_BYTES {
            return Err(ParseError::TooLarge("body"));
        }
        let mut body = vec![0u8; n];
        r.read_exact(&mut body)
            .map_err(|e| ParseError::Io(e.to_string()))?;
    }
    if req.header("transfer-encoding").is_some() {
        return Err(ParseError::Malformed("chunked bodies are not accepted"));
    }
    Ok(req)
}

/// A response; always sent with `Connection: close`.
#[derive(Debug, Clone, PartialEq)]
pub struct Response {
    pub status: u16,
    pub content_type: &'static str,
    pub headers: Vec<(&'static str, String)>,
    pub body: Vec<u8>,
}

impl Response {
    pub fn new(status: u16, content_type: &'static str, body: impl Into<Vec<u8>>) -> Self {
        Self {
            status,
            content_type,
            headers: Vec::new(),
            body: body.into(),
        }
    }

    pub fn json(status: u16, value: &serde_json::Value) -> Self {
        Self::new(status, "application/json", value.to_string())
    }

    /// `{"ok": false, "error": message}` with the status.
    pub fn error(status: u16, message: &str) -> Self {
        Self::json(status, &serde_json::json!({"ok": false, "error": message}))
    }

    pub fn with_header(mut self, name: &'static str, value: String) -> Self {
        self.headers.push((name, value));
        self
    }

    pub fn write_to(&self, w: &mut impl Write, head_only: bool) -> std::io::Result<()> {
        let mut head = format!(
            "HTTP/1.1 {} {}\r\nContent-Type: {}\r\nContent-Length: {}\r\nCache-Control: no-store\r\n\
             X-Content-Type-Options: nosniff\r\nConnection: close\r\n",
            self.status,
            reason(self.status),
            self.content_type,
            self.body.len()
        );
        for (n, v) in &self.headers {
            head.push_str(&format!("{n}: {v}\r\n"));
        }
        head.push_str("\r\n");
        w.write_all(head.as_bytes())?;
        if !head_only {
            w.write_all(&self.body)?;
        }
        w.flush()
    }
}

pub fn reason(status: u16) -> &'static str {
    match status {
        200 => "OK",
        400 => "Bad Request",
        401 => "Unauthorized",
        403 => "Forbidden",
        404 => "Not Found",
        405 => "Method Not Allowed",
        409 => "Conflict",
        431 => "Request Header Fields Too Large",
        500 => "Internal Server Error",
        503 => "Service Unavailable",
        504 => "Gateway Timeout",
        _ => "Unknown",
    }
}

/// Why an action was not authorised.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AuthRefusal {
    /// No token configured: the page is read-only for everyone (403).
    ReadOnly,
    /// No credentials sent (401).
    Missing,
    /// Wrong credentials (403).
    Wrong,
}

impl AuthRefusal {
    pub fn response(self) -> Response {
        match self {
            AuthRefusal::ReadOnly => Response::error(403, "read-only: no operator.token is configured"),
            AuthRefusal::Missing => Response::error(401, "the action needs the operator token")
                .with_header("WWW-Authenticate", "Bearer realm=\"pepper\"".into()),
            AuthRefusal::Wrong => Response::error(403, "wrong operator token"),
        }
    }
}

/// Checks `Authorization: Bearer <token>` against the configured token.
pub fn authorize(req: &Request, token: Option<&str>) -> Result<(), AuthRefusal> {
    let Some(token) = token else {
        return Err(AuthRefusal::ReadOnly);
    };
    let Some(value) = req.header("authorization") else {
        return Err(AuthRefusal::Missing);
    };
    let Some(given) = value
        .strip_prefix("Bearer ")
        .or_else(|| value.strip_prefix("bearer "))
    else {
        return Err(AuthRefusal::Missing);
    };
    if constant_time_eq(given.trim().as_bytes(), token.as_bytes()) {
        Ok(())
    } else {
        Err(AuthRefusal::Wrong)
    }
}

/// Compares without an early exit, so the time taken does not tell how much of a guess was right.
fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    let mut diff = a.len() ^ b.len();
    for i in 0..a.len().max(b.len()) {
        let x = a.get(i).copied().unwrap_or(0);
        let y = b.get(i).copied().unwrap_or(0);
        diff |= (x ^ y) as usize;
    }
    diff == 0
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::BufReader;

    fn parse(text: &[u8]) -> Result<Request, ParseError> {
        parse_request(&mut BufReader::new(text))
    }

    #[test]
    fn parses_a_browser_request() {
        let r = parse(b"GET /api/frame.jpg?t=123 HTTP/1.1\r\nHost: 127.0.0.1\r\nAccept: image/*\r\n\r\n")
            .expect("valid");
        assert_eq!(r.method, "GET");
        assert_eq!(r.path, "/api/frame.jpg");
        assert_eq!(r.query, "t=123");
        assert_eq!(r.header("HOST"), Some("127.0.0.1"));
    }

    #[test]
    fn reads_and_ignores_a_small_body() {
        let r = parse(b"POST /api/action/stop HTTP/1.1\r\nContent-Length: 2\r\n\r\n{}").expect("valid");
        assert_eq!(r.method, "POST");
        assert_eq!(r.path, "/api/action/stop");
    }

    #[test]
    fn hostile_requests_are_refused() {
        assert_eq!(parse(b""), Err(ParseError::Closed));
        assert!(matches!(parse(b"GET /\r\n\r\n"), Err(ParseError::Malformed(_))));
        assert!(matches!(
            parse(b"GET / HTTP/1.1\r\n"),
            Err(ParseError::Malformed(_))
        ));
        assert!(matches!(
            parse(b"get / HTTP/1.1\r\n\r\n"),
            Err(ParseError::Malformed(_))
        ));
        assert!(matches!(
            parse(b"GET x HTTP/1.1\r\n\r\n"),
            Err(ParseError::Malformed(_))
        ));
        assert!(matches!(
            parse(b"GET / SPDY/3\r\n\r\n"),
            Err(ParseError::Malformed(_))
        ));
        assert!(matches!(
            parse(b"GET / HTTP/1.1\r\nno colon\r\n\r\n"),
            Err(ParseError::Malformed(_))
        ));
        let long = format!("GET /{} HTTP/1.1\r\n\r\n", "a".repeat(MAX_LINE_BYTES));
        assert_eq!(parse(long.as_bytes()), Err(ParseError::TooLarge("line")));
        let many: String = (0..=MAX_HEADERS).map(|i| format!("X-{i}: y\r\n")).collect();
        let e = parse(format!("GET / HTTP/1.1\r\n{many}\r\n").as_bytes());
        assert_eq!(e, Err(ParseError::TooLarge("headers")));
        assert_eq!(e.map_err(|e| e.status()), Err(431));
        assert_eq!(
            parse(b"POST / HTTP/1.1\r\nContent-Length: 99999999\r\n\r\n"),
            Err(ParseError::TooLarge("body"))
        );
        assert!(matches!(
            parse(b"POST / HTTP/1.1\r\nContent-Length: -1\r\n\r\n"),
            Err(ParseError::Malformed(_))
        ));
        assert!(matches!(
            parse(b"POST / HTTP/1.1\r\nContent-Length: 10\r\n\r\nab"),
            Err(ParseError::Io(_))
        ));
        assert!(matches!(
            parse(b"GET /\xff HTTP/1.1\r\n\r\n"),
            Err(ParseError::Malformed(_))
        ));
    }

    fn with_auth(value: Option<&str>) -> Request {
        Request {
            method: "POST".into(),
            path: "/api/action/stop".into(),
            query: String::new(),
            headers: value
                .map(|v| vec![("authorization".to_string(), v.to_string())])
                .unwrap_or_default(),
        }
    }

    #[test]
    fn actions_need_the_configured_token() {
        let token = Some("0123456789abcdef");
        assert_eq!(
            authorize(&with_auth(Some("Bearer 0123456789abcdef")), token),
            Ok(())
        );
        assert_eq!(authorize(&with_auth(None), token), Err(AuthRefusal::Missing));
        assert_eq!(
            authorize(&with_auth(Some("Basic abc")), token),
            Err(AuthRefusal::Missing)
        );
        assert_eq!(
            authorize(&with_auth(Some("Bearer 0123456789abcdeX")), token),
            Err(AuthRefusal::Wrong)
        );
        assert_eq!(
            authorize(&with_auth(Some("Bearer 0123456789abcdef0")), token),
            Err(AuthRefusal::Wrong),
            "a longer token with the right prefix is wrong"
        );
        assert_eq!(
            authorize(&with_auth(Some("Bearer 0123456789abcdef")), None),
            Err(AuthRefusal::ReadOnly),
            "without a configured token nothing is accepted"
        );
        assert_eq!(AuthRefusal::Missing.response().status, 401);
        assert_eq!(AuthRefusal::Wrong.response().status, 403);
        assert_eq!(AuthRefusal::ReadOnly.response().status, 403);
    }

    #[test]
    fn response_has_length_and_close() {
        let mut out = Vec::new();
        Response::new(200, "text/plain", "hi")
            .with_header("X-Frame-Sequence", "7".into())
            .write_to(&mut out, false)
            .expect("write");
        let s = String::from_utf8(out).expect("utf8");
        assert!(s.starts_with("HTTP/1.1 200 OK\r\n"), "{s}");
        assert!(s.contains("Content-Length: 2\r\n") && s.contains("Connection: close\r\n"));
        assert!(s.contains("X-Frame-Sequence: 7\r\n"));
        assert!(s.ends_with("\r\n\r\nhi"));
        let mut head = Vec::new();
        Response::new(200, "text/plain", "hi")
            .write_to(&mut head, true)
            .expect("write");
        assert!(String::from_utf8(head).expect("utf8").ends_with("\r\n\r\n"));
    }
}
