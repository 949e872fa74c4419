//! The operator page: one web page served by the supervisor on `operator.address`, with the
//! live color image (tracks drawn on it) and the colorized depth, the track table, every stage's
//! health and statistics (the data of `pepper top`), the supervisor status, the arm state and
//! cycle phase, the harvest log, and start / pause / stop buttons that need `operator.token`
//! (docs/operator.md).
//!
//! Two kinds of threads, so a slow browser never touches the pipeline:
//! - one IPC thread owns an iceoryx2 node (ports are not `Send`): it drains the subscribers,
//!   keeps the newest of each, publishes the safety commands of the buttons, rebuilds the state
//!   JSON four times a second and, only while someone is looking, turns the newest frame into
//!   two small JPEGs at most `operator.image_max_hz` times a second (whatever the number of
//!   viewers). The frame subscriber drops what it does not read (the capture never waits).
//! - an accept thread and one short-lived thread per connection serve what the IPC thread
//!   prepared; a request never waits for IPC except an action (bounded).

pub mod control;
pub mod http;
pub mod render;

use crate::observe::StatsCollector;
use control::{Action, Conflict, Control};
use http::{Request, Response};
use pepper_config::Config;
use pepper_planning::harvest_log::{AttemptRecord, HarvestLog};
use pepper_shared_types::ipc::{create_named_node, FrameSubscriber, MessagePublisher, MessageSubscriber};
use pepper_shared_types::time::monotonic_ns;
use pepper_shared_types::{
    ArmState, DetectionList, FrameView, PickPhase, SafetyCommand, SafetyCommandKind, StageId, StageState,
    SupervisorStatus, Track, TrackList, TrackState, FORMAT_VERSION, TRACK_FLAG_HAS_SMOOTHED_POINT,
};
use serde_json::{json, Value};
use std::collections::{HashSet, VecDeque};
use std::io::BufReader;
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc::{channel, Receiver, Sender};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// The page itself: static HTML with inline script; everything live comes from the JSON API.
pub const PAGE_HTML: &str = include_str!("page.html");

/// Connections served at once; more get 503 (a reload storm must not spawn threads unbounded).
const MAX_CONNECTIONS: usize = 32;
/// Per-connection read and write timeout.
const IO_TIMEOUT: Duration = Duration::from_secs(5);
/// Images are encoded only while one was requested this recently.
const VIEWER_TIMEOUT: Duration = Duration::from_secs(3);
/// How often the state JSON is rebuilt.
const STATE_PERIOD: Duration = Duration::from_millis(250);
/// How often the harvest log is read.
const LOG_PERIOD: Duration = Duration::from_secs(1);
/// Attempts of the current run shown on the page (newest first).
const LOG_ROWS: usize = 25;
/// How long an action waits for the IPC thread.
const ACTION_TIMEOUT: Duration = Duration::from_secs(3);
/// JPEG quality of the live images.
const JPEG_QUALITY: u8 = 75;

/// A JPEG the IPC thread prepared.
#[derive(Clone)]
struct Image {
    jpeg: Arc<Vec<u8>>,
    frame_sequence: u64,
}

#[derive(Default)]
struct Live {
    state: Value,
    color: Option<Image>,
    depth: Option<Image>,
}

struct ActionCall {
    action: Action,
    reply: Sender<Result<Value, Conflict>>,
}

/// What the HTTP side shares with the IPC thread.
struct Shared {
    live: Mutex<Live>,
    actions: Mutex<Sender<ActionCall>>,
    token: Option<String>,
    /// Monotonic time of the newest image request (0: never).
    image_wanted_ns: AtomicU64,
    images_served: AtomicU64,
    connections: AtomicUsize,
    stop: AtomicBool,
}

/// The running page; dropping it stops the server threads.
pub struct OperatorPage {
    address: SocketAddr,
    shared: Arc<Shared>,
    threads: Vec<JoinHandle<()>>,
}

impl OperatorPage {
    /// The address actually bound (the OS's choice when the config said port 0).
    pub fn address(&self) -> SocketAddr {
        self.address
    }
}

impl Drop for OperatorPage {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        // Wake the blocking accept.
        let _ = TcpStream::connect_timeout(&self.address, Duration::from_millis(200));
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

/// Starts the page when `operator.enabled`. Every failure is logged and leaves the page off:
/// the page must never keep the robot from running.
pub fn start(config: &Config) -> Option<OperatorPage> {
    let op = &config.operator;
    if !op.enabled {
        return None;
    }
    let listener = match TcpListener::bind(op.address.as_str()) {
        Ok(l) => l,
        Err(e) => {
            log::warn!("operator page off: cannot listen on {}: {e}", op.address);
            return None;
        }
    };
    let address = match listener.local_addr() {
        Ok(a) => a,
        Err(e) => {
            log::warn!("operator page off: {e}");
            return None;
        }
    };
    let (tx, rx) = channel();
    let shared = Arc::new(Shared {
        live: Mutex::new(Live::default()),
        actions: Mutex::new(tx),
        token: op.token.clone(),
        image_wanted_ns: AtomicU64::new(0),
        images_served: AtomicU64::new(0),
        connections: AtomicUsize::new(0),
        stop: AtomicBool::new(false),
    });
    let mut threads = Vec::new();
    let cfg = config.clone();
    let s = shared.clone();
    match std::thread::Builder::new()
        .name("operator-ipc".into())
        .spawn(move || {
            if let Err(e) = ipc_loop(&cfg, &s, &rx) {
                log::error!("operator page: pipeline data unavailable: {e:#}");
            }
        }) {
        Ok(t) => threads.push(t),
        Err(e) => {
            log::warn!("operator page off: {e}");
            return None;
        }
    }
    let s = shared.clone();
    match std::thread::Builder::new()
        .name("operator-http".into())
        .spawn(move || accept_loop(&listener, &s))
    {
        Ok(t) => threads.push(t),
        Err(e) => log::warn!("operator page off: {e}"),
    }
    log::info!(
        "operator page on http://{address}/ ({})",
        if op.token.is_some() {
            "start / pause / stop need operator.token"
        } else {
            "read-only: no operator.token configured"
        }
    );
    Some(OperatorPage {
        address,
        shared,
        threads,
    })
}

fn accept_loop(listener: &TcpListener, shared: &Arc<Shared>) {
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

/// Answers one request from what the IPC thread prepared.
fn route(shared: &Shared, req: &Request) -> Response {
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
            let Some(action) = Action::from_name(&p["/api/action/".len()..]) else {
                return Response::error(404, "unknown action (start, pause, stop)");
            };
            if let Err(refusal) = http::authorize(req, shared.token.as_deref()) {
                log::warn!("operator page: {action:?} refused ({refusal:?})");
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
            match rx.recv_timeout(ACTION_TIMEOUT) {
                Ok(Ok(v)) => Response::json(200, &v),
                Ok(Err(Conflict(why))) => Response::error(409, &why),
                Err(_) => Response::error(504, "no answer from the pipeline link"),
            }
        }
        "/" | "/index.html" | "/api/state" | "/api/frame.jpg" | "/api/depth.jpg" => {
            Response::error(405, "method not allowed").with_header("Allow", "GET, HEAD".into())
        }
        _ => Response::error(404, "not found"),
    }
}

/// The harvest log's view of the current run.
#[derive(Default)]
struct HarvestView {
    run_id: Option<i64>,
    attempts: Vec<AttemptRecord>,
    picked: HashSet<u64>,
    frozen: HashSet<u64>,
    error: Option<String>,
}

fn read_harvest(log: &mut Option<HarvestLog>, path: &std::path::Path) -> HarvestView {
    if log.is_none() {
        match HarvestLog::open_read_only(path) {
            Ok(l) => *log = Some(l),
            Err(e) => {
                return HarvestView {
                    error: Some(e.to_string()),
                    ..Default::default()
                }
            }
        }
    }
    let Some(l) = log.as_ref() else {
        return HarvestView::default();
    };
    let result = l.latest_run().and_then(|run| {
        let attempts = l.attempts(run.run_id)?;
        let frozen = l.frozen(run.run_id)?;
        Ok((run.run_id, attempts, frozen))
    });
    match result {
        Ok((run_id, attempts, frozen)) => HarvestView {
            run_id: Some(run_id),
            picked: attempts
                .iter()
                .filter(|a| a.outcome.as_deref() == Some("success"))
                .map(|a| a.track_id)
                .collect(),
            frozen: frozen.iter().map(|f| f.track_id).collect(),
            attempts,
            error: None,
        },
        Err(e) => {
            // Reopen next time (the file may have been replaced).
            *log = None;
            HarvestView {
                error: Some(e.to_string()),
                ..Default::default()
            }
        }
    }
}

/// The newest of everything, as the IPC thread holds it.
#[derive(Default)]
struct Inputs {
    tracks: Option<TrackList>,
    detections: Option<DetectionList>,
    arm: Option<(ArmState, Instant)>,
    status: Option<SupervisorStatus>,
    frame: Option<(u64, u32, u32, Instant)>,
    harvest: HarvestView,
    mode: &'static str,
    safety_log: VecDeque<Value>,
    images_encoded: u64,
    encode_ms_last: f64,
}

fn look_of(t: &Track, h: &HarvestView) -> render::TrackLook {
    render::TrackLook::of(t, h.picked.contains(&t.track_id), h.frozen.contains(&t.track_id))
}

fn phase_name(p: u32) -> &'static str {
    match PickPhase::from_u32(p) {
        Some(PickPhase::Idle) => "idle",
        Some(PickPhase::MoveToApproach) => "move to approach",
        Some(PickPhase::Opening) => "opening",
        Some(PickPhase::Advance) => "advance",
        Some(PickPhase::CutAndGrip) => "cut and grip",
        Some(PickPhase::Retreat) => "retreat",
        Some(PickPhase::MoveToUnload) => "move to unload",
        Some(PickPhase::Release) => "release",
        Some(PickPhase::ReturnHome) => "return home",
        Some(PickPhase::SafeStop) => "safe stop",
        None => "?",
    }
}

fn arm_json(arm: &ArmState, age: Duration) -> Value {
    use pepper_shared_types::*;
    let flag_names = [
        (ARM_FLAG_MOVING, "moving"),
        (ARM_FLAG_FAULTED, "faulted"),
        (ARM_FLAG_CONNECTED, "connected"),
        (ARM_FLAG_STREAM_FRESH, "stream fresh"),
        (ARM_FLAG_EFFECTOR_OK, "effector ok"),
        (ARM_FLAG_PICK_IN_PROGRESS, "pick in progress"),
    ];
    let flags: Vec<&str> = flag_names
        .iter()
        .filter(|(f, _)| arm.flags & f != 0)
        .map(|(_, n)| *n)
        .collect();
    json!({
        "phase": phase_name(arm.phase),
        "flags": flags,
        "tcp_pose": arm.tcp_pose,
        "pick_request_id": arm.pick_request_id,
        "error": [arm.error_main, arm.error_sub],
        "age_ms": age.as_secs_f64() * 1e3,
    })
}

fn status_json(s: &SupervisorStatus) -> Value {
    let stages: Vec<Value> = s
        .as_slice()
        .iter()
        .map(|st| {
            json!({
                "stage": StageId::from_u32(st.stage).map(StageId::name).unwrap_or("?"),
                "state": StageState::from_u32(st.state).map(StageState::name).unwrap_or("?"),
                "pid": st.pid,
                "restarts": st.restarts,
                "last_exit": st.last_exit_text(),
            })
        })
        .collect();
    json!({
        "supervisor_pid": s.supervisor_pid,
        "all_healthy": s.all_healthy == 1,
        "uptime_s": s.uptime_ns as f64 * 1e-9,
        "stages": stages,
    })
}

fn attempt_json(a: &AttemptRecord) -> Value {
    let total_ms: f64 = a.phase_ms.iter().flatten().sum();
    json!({
        "order": a.order_index,
        "track_id": a.track_id & 0xffff_ffff,
        "outcome": a.outcome.as_deref().unwrap_or("in progress"),
        "reason": a.reason,
        "target_base_mm": a.target_base_mm,
        "cycle_s": if a.outcome.is_some() { json!(total_ms / 1e3) } else { Value::Null },
    })
}

/// The page's state document.
fn state_json(i: &Inputs, stats: Value, now: Instant) -> Value {
    let tracks = i.tracks.as_ref().map(|t| {
        let rows: Vec<Value> = t
            .as_slice()
            .iter()
            .map(|tr| {
                let p = tr.point_smoothed_camera_mm;
                json!({
                    "id": tr.track_id & 0xffff_ffff,
                    "track_id": tr.track_id,
                    "look": look_of(tr, &i.harvest).name(),
                    "state": if TrackState::from_u32(tr.state) == Some(TrackState::Missing) { "missing" } else { "tracked" },
                    "stable": tr.is_stable(),
                    "bbox_px": [tr.bbox.x_min_px, tr.bbox.y_min_px, tr.bbox.x_max_px, tr.bbox.y_max_px],
                    "point_camera_mm": if tr.flags & TRACK_FLAG_HAS_SMOOTHED_POINT != 0 { json!(p) } else { Value::Null },
                    "confidence": tr.confidence,
                    "age_frames": tr.age_frames,
                    "frames_missing": tr.frames_missing,
                })
            })
            .collect();
        json!({"frame_sequence": t.frame_sequence, "count": t.count, "rows": rows})
    });
    let h = &i.harvest;
    let count = |o: Option<&str>| h.attempts.iter().filter(|a| a.outcome.as_deref() == o).count();
    let recent: Vec<Value> = h.attempts.iter().rev().take(LOG_ROWS).map(attempt_json).collect();
    json!({
        "operator": {"mode": i.mode, "images_encoded": i.images_encoded, "encode_ms_last": i.encode_ms_last,
                     "safety_commands": i.safety_log.iter().collect::<Vec<_>>()},
        "supervisor": i.status.as_ref().map(status_json),
        "stages": stats["stages"].clone(),
        "arm": i.arm.as_ref().map(|(a, at)| arm_json(a, now.duration_since(*at))),
        "tracks": tracks,
        "detections": i.detections.as_ref().map(|d| json!({"frame_sequence": d.frame_sequence, "count": d.count})),
        "frame": i.frame.map(|(seq, w, hh, at)| json!({"sequence": seq, "width": w, "height": hh,
                                                      "age_ms": now.duration_since(at).as_secs_f64() * 1e3})),
        "harvest": {
            "run_id": h.run_id,
            "error": h.error,
            "attempts": h.attempts.len(),
            "success": count(Some("success")),
            "failed": count(Some("failed")),
            "aborted": count(Some("aborted")),
            "refused": count(Some("refused")),
            "in_progress": count(None),
            "recent": recent,
        },
    })
}

/// Drains a subscriber, keeping the newest valid message.
fn newest<T: pepper_shared_types::ipc::Message>(
    sub: &MessageSubscriber<T>,
    valid: impl Fn(&T) -> bool,
) -> Option<T> {
    let mut last = None;
    while let Ok(Some(m)) = sub.receive() {
        if valid(&m) {
            last = Some(m);
        }
    }
    last
}

/// Publishes the page's safety commands and remembers their stamps, so that the page can tell
/// its own commands from the supervisor's when they come back on the service.
struct Commander {
    publisher: MessagePublisher<SafetyCommand>,
    sequence: u64,
    own: VecDeque<u64>,
}

impl Commander {
    fn publish(&mut self, kind: SafetyCommandKind, why: &str, inputs: &mut Inputs) {
        self.sequence += 1;
        let issued = monotonic_ns();
        let cmd = SafetyCommand {
            format_version: FORMAT_VERSION,
            kind: kind as u32,
            sequence: self.sequence,
            issued_time_ns: issued,
        };
        self.own.push_back(issued);
        if self.own.len() > 16 {
            self.own.pop_front();
        }
        match self.publisher.publish(&cmd) {
            Ok(_) => log::warn!("operator page: {kind:?} ({why})"),
            Err(e) => log::error!("operator page: {kind:?} not published: {e}"),
        }
        inputs
            .safety_log
            .push_back(json!({"kind": format!("{kind:?}"), "why": why, "issued_time_ns": issued}));
        if inputs.safety_log.len() > 8 {
            inputs.safety_log.pop_front();
        }
    }
}

fn ipc_loop(config: &Config, shared: &Shared, actions: &Receiver<ActionCall>) -> anyhow::Result<()> {
    let ns = &config.ipc.namespace;
    let node = create_named_node("operator")?;
    let frames = FrameSubscriber::new(&node, ns)?;
    let tracks = MessageSubscriber::<TrackList>::new(&node, &pepper_shared_types::tracks(ns))?;
    let detections = MessageSubscriber::<DetectionList>::new(&node, &pepper_shared_types::detections(ns))?;
    let arm_states = MessageSubscriber::<ArmState>::new(&node, &pepper_shared_types::arm_state(ns))?;
    let statuses =
        MessageSubscriber::<SupervisorStatus>::new(&node, &pepper_shared_types::supervisor_status(ns))?;
    let safety_in = MessageSubscriber::<SafetyCommand>::new(&node, &pepper_shared_types::safety(ns))?;
    let safety_out = MessagePublisher::<SafetyCommand>::new(&node, &pepper_shared_types::safety(ns))?;
    // The newest command in the service's history is an old one, not news.
    let _ = newest(&safety_in, |_| true);
    let mut stats = StatsCollector::new(config)?;
    let mut control = Control::default();
    let mut inputs = Inputs {
        mode: control.mode().name(),
        ..Default::default()
    };
    let mut harvest_log = None;
    let image_period = Duration::from_secs_f64(1.0 / config.operator.image_max_hz);
    let width = config.operator.image_width_px;
    let mut last_state = Instant::now() - STATE_PERIOD;
    let mut last_log = Instant::now() - LOG_PERIOD;
    let mut last_image = Instant::now() - image_period;
    let mut commander = Commander {
        publisher: safety_out,
        sequence: 0,
        own: VecDeque::new(),
    };
    while !shared.stop.load(Ordering::SeqCst) {
        // Wakes at the next arm state (50 Hz with hwio) or after 20 ms.
        let _ = arm_states.wait(Duration::from_millis(20));
        let now = Instant::now();
        if let Some(a) = newest(&arm_states, |a| a.validate().is_ok()) {
            inputs.arm = Some((a, now));
            for kind in control.on_arm_state(Some(&a)) {
                commander.publish(kind, "pause: the pick ended", &mut inputs);
            }
        }
        while let Ok(Some(cmd)) = safety_in.receive() {
            if cmd.validate().is_err() || commander.own.contains(&cmd.issued_time_ns) {
                continue;
            }
            let kind = if cmd.kind == SafetyCommandKind::Resume as u32 {
                SafetyCommandKind::Resume
            } else {
                SafetyCommandKind::SafeStop
            };
            for k in control.on_foreign_command(kind) {
                commander.publish(
                    k,
                    "the operator holds the arm stopped over a supervisor resume",
                    &mut inputs,
                );
            }
        }
        if let Some(s) = newest(&statuses, |s| s.validate().is_ok()) {
            inputs.status = Some(s);
        }
        if let Some(t) = newest(&tracks, |t| t.validate().is_ok()) {
            inputs.tracks = Some(t);
        }
        if let Some(d) = newest(&detections, |d| d.validate().is_ok()) {
            inputs.detections = Some(d);
        }
        while let Ok(call) = actions.try_recv() {
            let healthy = inputs.status.as_ref().is_none_or(|s| s.all_healthy == 1);
            let arm = inputs.arm.as_ref().map(|(a, _)| a);
            let result = control.act(call.action, arm, healthy).map(|cmds| {
                for k in cmds {
                    commander.publish(k, &format!("operator {:?}", call.action), &mut inputs);
                }
                json!({"ok": true, "mode": control.mode().name()})
            });
            let _ = call.reply.send(result);
        }
        inputs.mode = control.mode().name();
        if now.duration_since(last_log) >= LOG_PERIOD {
            last_log = now;
            inputs.harvest = read_harvest(&mut harvest_log, &config.planning.harvest_log_path);
        }
        let wanted = shared.image_wanted_ns.load(Ordering::SeqCst);
        let viewer = wanted != 0 && monotonic_ns().saturating_sub(wanted) < VIEWER_TIMEOUT.as_nanos() as u64;
        if viewer && now.duration_since(last_image) >= image_period {
            if let Ok((Some(sample), _)) = frames.receive_newest() {
                last_image = now;
                let t0 = Instant::now();
                let header = *sample.user_header();
                // Reduce while the sample is borrowed, then let it go before drawing and encoding.
                let reduced = FrameView::new(&header, sample.payload()).ok().map(|v| {
                    let mut color = render::reduce_color(&v, width);
                    if let Some(t) = &inputs.tracks {
                        render::draw_tracks(&mut color, &v, t, &|tr| look_of(tr, &inputs.harvest));
                    }
                    let (depth, _) = render::colorize_depth(&v, width);
                    (color, depth)
                });
                drop(sample);
                if let Some((mut color, depth)) = reduced {
                    let caption = format!("FRAME {} {}", header.sequence, inputs.mode);
                    color.draw_text(4, color.height as i64 - 18, &caption, 2, [255, 255, 255]);
                    match (color.to_jpeg(JPEG_QUALITY), depth.to_jpeg(JPEG_QUALITY)) {
                        (Ok(c), Ok(d)) => {
                            if let Ok(mut l) = shared.live.lock() {
                                l.color = Some(Image {
                                    jpeg: Arc::new(c),
                                    frame_sequence: header.sequence,
                                });
                                l.depth = Some(Image {
                                    jpeg: Arc::new(d),
                                    frame_sequence: header.sequence,
                                });
                            }
                            inputs.images_encoded += 1;
                            inputs.encode_ms_last = t0.elapsed().as_secs_f64() * 1e3;
                        }
                        (Err(e), _) | (_, Err(e)) => log::warn!("operator page: JPEG encoding failed: {e}"),
                    }
                    inputs.frame = Some((header.sequence, header.color_width, header.color_height, now));
                }
            }
        }
        if now.duration_since(last_state) >= STATE_PERIOD {
            last_state = now;
            let _ = stats.poll();
            let v = state_json(&inputs, stats.json(), now);
            if let Ok(mut l) = shared.live.lock() {
                l.state = v;
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shared(token: Option<&str>) -> (Shared, Receiver<ActionCall>) {
        let (tx, rx) = channel();
        (
            Shared {
                live: Mutex::new(Live::default()),
                actions: Mutex::new(tx),
                token: token.map(String::from),
                image_wanted_ns: AtomicU64::new(0),
                images_served: AtomicU64::new(0),
                connections: AtomicUsize::new(0),
                stop: AtomicBool::new(false),
            },
            rx,
        )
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
    fn page_state_and_images_are_routed() {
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
            assert_eq!(call.action, Action::Stop);
            let _ = call.reply.send(Ok(json!({"ok": true, "mode": "stopped"})));
            let call = rx.recv().expect("call");
            let _ = call.reply.send(Err(Conflict("not healthy".into())));
        });
        let r = route(
            &s,
            &req("POST", "/api/action/stop", Some("Bearer 0123456789abcdef")),
        );
        assert_eq!(r.status, 200);
        let r = route(
            &s,
            &req("POST", "/api/action/start", Some("Bearer 0123456789abcdef")),
        );
        assert_eq!(r.status, 409);
        worker.join().expect("worker");
    }

    #[test]
    fn state_document_carries_tracks_with_their_log_state() {
        let mut i = Inputs {
            mode: "running",
            ..Default::default()
        };
        let mut list = TrackList::default();
        for id in [1u64, 2, 3] {
            list.push(Track {
                track_id: (7u64 << 32) | id,
                flags: pepper_shared_types::TRACK_FLAG_STABLE,
                ..Default::default()
            });
        }
        i.tracks = Some(list);
        i.harvest.picked.insert((7u64 << 32) | 1);
        i.harvest.frozen.insert((7u64 << 32) | 2);
        let v = state_json(&i, json!({"stages": []}), Instant::now());
        let rows = v["tracks"]["rows"].as_array().expect("rows");
        let looks: Vec<&str> = rows.iter().map(|r| r["look"].as_str().unwrap_or("")).collect();
        assert_eq!(looks, vec!["picked", "frozen", "stable"]);
        assert_eq!(rows[0]["id"], json!(1), "the id shown is the low 32 bits");
        assert_eq!(v["arm"], Value::Null);
        assert_eq!(v["harvest"]["attempts"], json!(0));
    }
}
