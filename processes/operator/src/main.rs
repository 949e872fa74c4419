//! `pepper-operator`: the operator page as a stage of its own (docs/operator.md). The HTTP
//! server, the JPEG encoder and the drawing run here, not in the supervisor, so a crash, hang
//! or flood of requests on the network-facing side never touches supervision. The buttons go
//! to the supervisor as requests on `operator_control`; it decides and publishes the safety
//! commands.
//!
//! Threads: the main thread owns the iceoryx2 node (ports are not `Send`): it beats, drains the
//! subscribers, forwards button presses and, only while someone is looking, turns the newest
//! frame into two small JPEGs at most `operator.image_max_hz` times a second. An accept thread
//! and one short-lived thread per connection serve what it prepared.

use clap::Parser;
use pepper_config::{Config, StageArgs};
use pepper_operator::encode::{encode_loop, EncodeJob};
use pepper_operator::history::History;
use pepper_operator::relay::{collect_replies, forward_actions, InFlight};
use pepper_operator::render;
use pepper_operator::server::{accept_loop, Shared};
use pepper_operator::state::{look_of, read_harvest, state_json, Inputs};
use pepper_shared_types::ipc::{create_node, FrameSubscriber, MessageSubscriber, RequestClient};
use pepper_shared_types::stage::{run_stage, StageRuntime};
use pepper_shared_types::time::monotonic_ns;
use pepper_shared_types::{
    ArmState, DetectionList, FrameView, OperatorReply, OperatorRequest, SafetyCommand, StageId, StageStats,
    SupervisorStatus, TrackList,
};
use std::net::TcpListener;
use std::sync::atomic::Ordering;
use std::sync::mpsc::channel;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Images are encoded only while one was requested this recently.
const VIEWER_TIMEOUT: Duration = Duration::from_secs(3);
/// How often the state JSON is rebuilt.
const STATE_PERIOD: Duration = Duration::from_millis(250);
/// How often the history JSON is rebuilt.
const HISTORY_PERIOD: Duration = Duration::from_secs(2);
/// How often the harvest log is read.
const LOG_PERIOD: Duration = Duration::from_secs(1);
/// A page that cannot bind its address tries again this often (the rest keeps running).
const BIND_RETRY: Duration = Duration::from_secs(5);

#[derive(Parser)]
#[command(about = "Operator page: the live web page of the harvester, a supervised stage")]
struct Cli {
    #[command(flatten)]
    stage: StageArgs,
}

fn main() {
    run_stage(
        "operator",
        |cli: &Cli| cli.stage.paths(),
        pepper_config::load,
        |_cli, config| run(&config),
    )
}

/// Binds the page's address, retrying in the background when it is taken: the page must never
/// keep the stage (and its heartbeat) from running.
fn serve(address: String, shared: Arc<Shared>) {
    let mut failures = 0u32;
    while !shared.stop.load(Ordering::SeqCst) {
        match TcpListener::bind(address.as_str()) {
            Ok(listener) => {
                match listener.local_addr() {
                    Ok(a) => log::info!(
                        "operator page on http://{a}/ ({})",
                        if shared.token.is_some() {
                            "start / pause / stop need operator.token"
                        } else {
                            "read-only: no operator.token configured"
                        }
                    ),
                    Err(e) => log::warn!("operator page: {e}"),
                }
                accept_loop(&listener, &shared);
                return;
            }
            Err(e) => {
                failures += 1;
                if failures.is_power_of_two() {
                    log::warn!("operator page: cannot listen on {address} ({failures} tries): {e}");
                }
                std::thread::sleep(BIND_RETRY);
            }
        }
    }
}

/// A button press sent to the supervisor, waiting for its reply.
fn run(config: &Config) -> anyhow::Result<()> {
    let op = &config.operator;
    let ns = &config.ipc.namespace;
    let node = create_node(StageId::Operator)?;
    let period = Duration::from_millis(config.supervisor.heartbeat_period_ms);
    let mut runtime = StageRuntime::new(&node, ns, StageId::Operator, period)?;
    let frames = FrameSubscriber::new(&node, ns)?;
    let tracks = MessageSubscriber::<TrackList>::new(&node, &pepper_shared_types::tracks(ns))?;
    let detections = MessageSubscriber::<DetectionList>::new(&node, &pepper_shared_types::detections(ns))?;
    let arm_states = MessageSubscriber::<ArmState>::new(&node, &pepper_shared_types::arm_state(ns))?;
    let statuses =
        MessageSubscriber::<SupervisorStatus>::new(&node, &pepper_shared_types::supervisor_status(ns))?;
    let safety = MessageSubscriber::<SafetyCommand>::new(&node, &pepper_shared_types::safety(ns))?;
    // A read-only page has no buttons: it takes no client slot of the control service.
    let control = match &op.token {
        Some(_) => Some(RequestClient::<OperatorRequest, OperatorReply>::new(
            &node,
            &pepper_shared_types::operator_control(ns),
        )?),
        None => None,
    };
    let stage_names: Vec<String> = config.supervisor.stages.clone();
    let mut stats: Vec<(String, MessageSubscriber<StageStats>)> = Vec::new();
    for name in &stage_names {
        if let Some(id) = StageId::from_name(name) {
            stats.push((
                name.clone(),
                MessageSubscriber::new(&node, &pepper_shared_types::stats(ns, id))?,
            ));
        }
    }
    let (tx, actions) = channel();
    let shared = Arc::new(Shared::new(op.token.clone(), tx));
    {
        let shared = shared.clone();
        let address = op.address.clone();
        std::thread::Builder::new()
            .name("operator-http".into())
            .spawn(move || serve(address, shared))?;
    }
    let (encoder, jobs) = std::sync::mpsc::sync_channel::<EncodeJob>(1);
    let encoded_latency = Arc::new(std::sync::atomic::AtomicU64::new(0));
    {
        let shared = shared.clone();
        let latency = encoded_latency.clone();
        std::thread::Builder::new()
            .name("operator-jpeg".into())
            .spawn(move || encode_loop(&jobs, &shared, &latency))?;
    }
    let mut inputs = Inputs::default();
    let mut history = History::default();
    let mut harvest_log = None;
    let mut in_flight: Vec<InFlight> = Vec::new();
    let mut next_request = 0u64;
    let started = Instant::now();
    let image_period = Duration::from_secs_f64(1.0 / op.image_max_hz);
    let mut last_state = started - STATE_PERIOD;
    let mut last_history = started - HISTORY_PERIOD;
    let mut last_log = started - LOG_PERIOD;
    let mut last_image = started - image_period;
    // The newest command in the service's history is old news.
    while let Ok(Some(_)) = safety.receive() {}
    while node.wait(Duration::ZERO).is_ok() {
        runtime.tick();
        // Wakes at the next arm state (50 Hz with hwio) or after 20 ms.
        let _ = arm_states.wait(Duration::from_millis(20));
        let now = Instant::now();
        if let Some(a) = newest(&arm_states, |a| a.validate().is_ok()) {
            inputs.arm = Some((a, now));
        }
        while let Ok(Some(cmd)) = safety.receive() {
            if cmd.validate().is_ok() {
                inputs.note_safety(&cmd);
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
        let t_s = now.duration_since(started).as_secs_f64();
        for (name, sub) in &stats {
            if let Some(s) = newest(sub, |s| s.validate().is_ok()) {
                history.record(name, t_s, s.loop_rate_hz, s.latency_p99_us);
                inputs.stats.insert(name.clone(), s);
            }
        }
        forward_actions(&actions, control.as_ref(), &mut in_flight, &mut next_request, now);
        collect_replies(control.as_ref(), &mut in_flight, Instant::now());
        inputs.control_link = control.as_ref().is_some_and(|c| c.server_count() > 0);
        if now.duration_since(last_log) >= LOG_PERIOD {
            last_log = now;
            inputs.harvest = read_harvest(&mut harvest_log, &config.planning.harvest_log_path);
        }
        let wanted = shared.image_wanted_ns.load(Ordering::SeqCst);
        let viewer = wanted != 0 && monotonic_ns().saturating_sub(wanted) < VIEWER_TIMEOUT.as_nanos() as u64;
        if viewer && now.duration_since(last_image) >= image_period {
            if let Ok((Some(sample), _)) = frames.receive_newest() {
                last_image = now;
                runtime.count_in();
                let t0 = Instant::now();
                let header = *sample.user_header();
                // Reduce while the sample is borrowed, then let it go before drawing and encoding.
                let reduced = FrameView::new(&header, sample.payload()).ok().map(|v| {
                    let mut color = render::reduce_color(&v, op.image_width_px);
                    if let Some(t) = &inputs.tracks {
                        render::draw_tracks(&mut color, &v, t, &|tr| look_of(tr, &inputs.harvest));
                    }
                    let depth = render::colorize_depth(&v, op.image_width_px);
                    (color, depth)
                });
                drop(sample);
                match reduced {
                    Some((mut color, (mut depth, range))) => {
                        let caption = format!("FRAME {} {}", header.sequence, inputs.mode().name());
                        color.draw_text(4, color.height as i64 - 18, &caption, 2, [255, 255, 255]);
                        if let Some((near, far)) = range {
                            render::draw_depth_scale(&mut depth, near, far);
                        }
                        inputs.depth_range_mm = range;
                        // JPEG encoding takes the longest: another thread does it, so this loop
                        // (and its heartbeat) never waits; a frame is skipped while it is busy.
                        let job = EncodeJob {
                            color,
                            depth,
                            sequence: header.sequence,
                            capture_time_ns: header.capture_time_ns,
                            started: t0,
                        };
                        if encoder.try_send(job).is_ok() {
                            runtime.count_out();
                        } else {
                            runtime.count_dropped(1);
                        }
                        inputs.frame = Some((header.sequence, header.color_width, header.color_height, now));
                    }
                    None => runtime.reject("frame", pepper_shared_types::RejectReason::SizeMismatch),
                }
            }
        }
        inputs.images_encoded = shared.images_encoded.load(Ordering::Relaxed);
        inputs.encode_ms_last = shared.encode_us_last.load(Ordering::Relaxed) as f64 / 1e3;
        let latency_ns = encoded_latency.swap(0, Ordering::Relaxed);
        if latency_ns > 0 {
            runtime.record_latency_ns(latency_ns);
        }
        if now.duration_since(last_state) >= STATE_PERIOD {
            last_state = now;
            let v = state_json(&inputs, &stage_names, now);
            if let Ok(mut l) = shared.live.lock() {
                l.state = v;
            }
        }
        if now.duration_since(last_history) >= HISTORY_PERIOD {
            last_history = now;
            let v = history.json();
            if let Ok(mut l) = shared.live.lock() {
                l.history = v;
            }
        }
        runtime.custom = [
            inputs.images_encoded,
            shared.images_served.load(Ordering::Relaxed),
            shared.connections.load(Ordering::Relaxed) as u64,
            in_flight.len() as u64,
        ];
    }
    shared.stop.store(true, Ordering::SeqCst);
    log::info!("termination requested");
    Ok(())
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
