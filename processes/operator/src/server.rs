//! The HTTP side of the page: an accept thread and one short-lived thread per connection,
//! serving what the IPC loop prepared. A request never waits for IPC, except a button press,
//! which waits (bounded) for the supervisor's answer.

use crate::http::{self, Request, Response};
use pepper_shared_types::time::monotonic_ns;
use pepper_shared_types::OperatorAction;
use serde_json::{json, Value};
use std::io::BufReader;
use std::net::{TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc::{channel, Sender};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// The page itself: static HTML with inline script; everything live comes from the JSON API.
pub const PAGE_HTML: &str = include_str!("page.html");

/// Connections served at once; more get 503 (a reload storm must not spawn threads unbounded).
pub const MAX_CONNECTIONS: usize = 32;
/// Per-connection read and write timeout.
const IO_TIMEOUT: Duration = Duration::from_secs(5);
/// How long a button press waits for the supervisor's answer.
pub const ACTION_TIMEOUT: Duration = Duration::from_secs(3);

/// A JPEG the IPC loop prepared.
#[derive(Clone)]
pub struct Image {
    pub jpeg: Arc<Vec<u8>>,
    pub frame_sequence: u64,
}

#[derive(Default)]
pub struct Live {
    pub state: Value,
    pub history: Value,
    pub color: Option<Image>,
    pub depth: Option<Image>,
}

/// Why the supervisor did not do what was asked.
#[derive(Debug, Clone, PartialEq)]
pub enum ActionError {
    /// Refused (HTTP 409), with the supervisor's reason.
    Refused(String),
    /// No answer or no link (HTTP 503/504).
    Unavailable(String),
}

/// A button press handed to the IPC loop.
pub struct ActionCall {
    pub action: OperatorAction,
    pub reply: Sender<Result<Value, ActionError>>,
}

/// What the HTTP side shares with the IPC loop.
pub struct Shared {
    pub live: Mutex<Live>,
    pub actions: Mutex<Sender<ActionCall>>,
    pub token: Option<String>,
    /// Monotonic time of the newest image request (0: never).
    pub image_wanted_ns: AtomicU64,
    pub images_served: AtomicU64,
    /// Image pairs the encoder thread finished, and how long the last one took (us).
    pub images_encoded: AtomicU64,
    pub encode_us_last: AtomicU64,
    pub connections: AtomicUsize,
    pub stop: AtomicBool,
}

impl Shared {
    pub fn new(token: Option<String>, actions: Sender<ActionCall>) -> Self {
        Self {
            live: Mutex::new(Live::default()),
            actions: Mutex::new(actions),
            token,
            image_wanted_ns: AtomicU64::new(0),
            images_served: AtomicU64::new(0),
            images_encoded: AtomicU64::new(0),
            encode_us_last: AtomicU64::new(0),
            connections: AtomicUsize::new(0),
            stop: AtomicBool::new(false),
        }
    }
}

/// Serves connections until `shared.stop`.
pub fn accept_loop(listener: &TcpListener, shared: &Arc<Shared>) {
    for conn in listener.incoming() {
        if shared.stop.load(Ordering::SeqCst) {
            break;
        }
        let Ok(stream) = conn else { continue };
        if shared.connections.fetch_add(1, Ordering::SeqCst) >= MAX_CONNECTIONS {
            shared.connections.fetch_sub(1, Ordering::SeqCst);
            let mut stream = stream;
            let _ = stream.set_write_timeout(Some(IO_TIMEOUT));
            let _ = Response::error(503, "too many connections").write_to(&mut stream, false);
            continue;
        }
        let s = shared.clone();
        let spawned = std::thread::Builder::new()
            .name("operator-conn".into())
            .spawn(move || {
                serve_connection(stream, &s);
                s.connections.fetch_sub(1, Ordering::SeqCst);
            });
        if spawned.is_err() {
            shared.connections.fetch_sub(1, Ordering::SeqCst);
        }
    }
}

fn serve_connection(stream: TcpStream, shared: &Shared) {
    let _ = stream.set_read_timeout(Some(IO_TIMEOUT));
    let _ = stream.set_write_timeout(Some(IO_TIMEOUT));
    let Ok(mut out) = stream.try_clone() else { return };
    let mut reader = BufReader::new(stream);
    let (resp, head_only) = match http::parse_request(&mut reader) {
        Ok(req) => (route(shared, &req), req.method == "HEAD"),
        Err(http::ParseError::Closed) => return,
        Err(e) => (Response::error(e.status(), &e.to_string()), false),
    };
    let _ = resp.write_to(&mut out, head_only);
}

/// Answers one request from what the IPC loop prepared.
pub fn route(shared: &Shared, req: &Request) -> Response {
    let get = req.method == "GET" || req.method == "HEAD";
    match req.path.as_str() {
        "/" | "/index.html" if get => Response::new(200, "text/html; charset=utf-8", PAGE_HTML),
        "/api/state" if get => match shared.live.lock() {
            Ok(l) => {
                let mut v = l.state.clone();
                v["operator"]["actions_enabled"] = json!(shared.token.is_some());
                Response::json(200, &v)
            }
            Err(_) => Response::error(500, "state unavailable"),
        },
        "/api/history" if get => match shared.live.lock() {
            Ok(l) => Response::json(200, &l.history),
            Err(_) => Response::error(500, "history unavailable"),
        },
        "/api/frame.jpg" | "/api/depth.jpg" if get => {
            shared.image_wanted_ns.store(monotonic_ns(), Ordering::SeqCst);
            let img = shared.live.lock().ok().and_then(|l| {
                if req.path == "/api/frame.jpg" {
                    l.color.clone()
                } else {
                    l.depth.clone()
                }
            });
            match img {
                Some(img) => {
                    shared.images_served.fetch_add(1, Ordering::Relaxed);
                    Response::new(200, "image/jpeg", img.jpeg.as_slice())
                        .with_header("X-Frame-Sequence", img.frame_sequence.to_string())
                }
                None => Response::error(503, "no frame yet").with_header("Retry-After", "1".into()),
            }
        }
        p if p.starts_with("/api/action/") => {
            if req.method != "POST" {
                return Response::error(405, "actions are POST").with_header("Allow", "POST".into());
            }
            let Some(action) = OperatorAction::from_name(&p["/api/action/".len()..]) else {
                return Response::error(404, "unknown action (start, pause, stop)");
            };
            if let Err(refusal) = http::authorize(req, shared.token.as_deref()) {
                log::warn!("operator page: {} refused ({refusal:?})", action.name());
                return refusal.response();
            }
            let (tx, rx) = channel();
            let sent = shared
                .actions
                .lock()
                .map(|a| a.send(ActionCall { action, reply: tx }).is_ok())
                .unwrap_or(false);
            if !sent {
                return Response::error(503, "the pipeline link of the page is down");
            }
            match rx.recv_timeout(ACTION_TIMEOUT + Duration::from_millis(500)) {
                Ok(Ok(v)) => Response::json(200, &v),
                Ok(Err(ActionError::Refused(why))) => Response::error(409, &why),
                Ok(Err(ActionError::Unavailable(why))) => Response::error(503, &why),
                Err(_) => Response::error(504, "no answer from the supervisor"),
            }
        }
        "/" | "/index.html" | "/api/state" | "/api/history" | "/api/frame.jpg" | "/api/depth.jpg" => {
            Response::error(405, "method not allowed").with_header("Allow", "GET, HEAD".into())
        }
        _ => Response::error(404, "not found"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::mpsc::Receiver;

    fn shared(token: Option<&str>) -> (Shared, Receiver<ActionCall>) {
        let (tx, rx) = channel();
        (Shared::new(token.map(String::from), tx), rx)
    }

    fn req(method: &str, path: &str, auth: Option<&str>) -> Request {
        Request {
            method: method.into(),
            path: path.into(),
            query: String::new(),
            headers: auth
                .map(|a| vec![("authorization".to_string(), a.to_string())])
                .unwrap_or_default(),
        }
    }

    #[test]
    fn page_state_history_and_images_are_routed() {
        let (s, _rx) = shared(None);
        let r = route(&s, &req("GET", "/", None));
        assert_eq!(r.status, 200);
        assert!(String::from_utf8_lossy(&r.body).contains("<title>pepper"));
        let r = route(&s, &req("GET", "/api/frame.jpg", None));
        assert_eq!(r.status, 503, "no frame yet");
        assert_ne!(
            s.image_wanted_ns.load(Ordering::SeqCst),
            0,
            "asking for an image marks a viewer"
        );
        s.live.lock().expect("lock").color = Some(Image {
            jpeg: Arc::new(vec![0xff, 0xd8]),
            frame_sequence: 42,
        });
        let r = route(&s, &req("GET", "/api/frame.jpg", None));
        assert_eq!(r.status, 200);
        assert!(r.headers.contains(&("X-Frame-Sequence", "42".to_string())));
        let r = route(&s, &req("GET", "/api/state", None));
        let v: Value = serde_json::from_slice(&r.body).expect("json");
        assert_eq!(v["operator"]["actions_enabled"], json!(false));
        s.live.lock().expect("lock").history = json!({"capture": {"rate_hz": [30.0]}});
        let r = route(&s, &req("GET", "/api/history", None));
        let v: Value = serde_json::from_slice(&r.body).expect("json");
        assert_eq!(v["capture"]["rate_hz"][0], json!(30.0));
        assert_eq!(route(&s, &req("POST", "/api/state", None)).status, 405);
        assert_eq!(route(&s, &req("GET", "/etc/passwd", None)).status, 404);
        assert_eq!(route(&s, &req("GET", "/api/action/stop", None)).status, 405);
    }

    #[test]
    fn actions_are_refused_without_the_token_and_passed_on_with_it() {
        let (s, _rx) = shared(None);
        assert_eq!(
            route(&s, &req("POST", "/api/action/stop", Some("Bearer x"))).status,
            403
        );
        let (s, rx) = shared(Some("0123456789abcdef"));
        assert_eq!(route(&s, &req("POST", "/api/action/stop", None)).status, 401);
        assert_eq!(
            route(&s, &req("POST", "/api/action/stop", Some("Bearer nope"))).status,
            403
        );
        assert_eq!(
            route(
                &s,
                &req("POST", "/api/action/explode", Some("Bearer 0123456789abcdef"))
            )
            .status,
            404
        );
        assert!(rx.try_recv().is_err(), "nothing refused reached the pipeline");
        let worker = std::thread::spawn(move || {
            let call = rx.recv().expect("call");
            assert_eq!(call.action, OperatorAction::Stop);
            let _ = call.reply.send(Ok(json!({"ok": true, "mode": "stopped"})));
            let call = rx.recv().expect("call");
            let _ = call.reply.send(Err(ActionError::Refused("not healthy".into())));
            let call = rx.recv().expect("call");
            let _ = call
                .reply
                .send(Err(ActionError::Unavailable("no supervisor".into())));
        });
        let auth = Some("Bearer 0123456789abcdef");
        assert_eq!(route(&s, &req("POST", "/api/action/stop", auth)).status, 200);
        assert_eq!(route(&s, &req("POST", "/api/action/start", auth)).status, 409);
        assert_eq!(route(&s, &req("POST", "/api/action/pause", auth)).status, 503);
        worker.join().expect("worker");
    }
}
