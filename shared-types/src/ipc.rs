//! The pipeline's iceoryx2 services, opened with one set of quality-of-service settings.
//!
//! Every stage opens its ports through these functions, so the service settings (which must
//! agree between creator and opener) live in one place next to the message types.

use crate::{time::monotonic_ns, FrameHeader, StageId};
use core::fmt::Debug;
use core::time::Duration;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::sample_mut_uninit::SampleMutUninit;

/// The iceoryx2 service flavour every stage uses (inter-process, single-threaded ports).
pub type Svc = ipc::Service;

/// Frames a subscriber may keep queued; older ones are overwritten (camera semantics: the
/// newest frame matters, a slow consumer drops rather than queues).
pub const FRAME_SUBSCRIBER_BUFFER: usize = 2;
/// Frames a subscriber may hold at once (e.g. inference holds one while tracking holds one).
pub const FRAME_MAX_BORROWED: usize = 2;
/// Subscribers of the frame service (inference, tracking, probe, operator page, spares).
pub const FRAME_MAX_SUBSCRIBERS: usize = 6;
/// Buffer of small state-like topics.
pub const MESSAGE_SUBSCRIBER_BUFFER: usize = 16;

/// Why a service or port could not be opened or used.
#[derive(Debug, thiserror::Error)]
pub enum IpcError {
    #[error("iceoryx2 {what} for service '{service}': {message}")]
    Service {
        what: &'static str,
        service: String,
        message: String,
    },
    #[error("invalid service name '{0}'")]
    Name(String),
}

fn err(what: &'static str, service: &str, e: impl Debug) -> IpcError {
    IpcError::Service {
        what,
        service: service.to_string(),
        message: format!("{e:?}"),
    }
}

fn service_name(name: &str) -> Result<ServiceName, IpcError> {
    ServiceName::new(name).map_err(|_| IpcError::Name(name.to_string()))
}

/// Quiet iceoryx2's own logger (it warns when no iceoryx2.toml exists, which is our normal
/// case: the defaults are what we want). Call once at process start.
pub fn init_logging() {
    iceoryx2::prelude::set_log_level(LogLevel::Error);
}

/// Creates this process's node. Node creation also removes the resources of nodes whose
/// processes died (after a `kill -9`), so a restarted stage reattaches cleanly.
pub fn create_node(stage: StageId) -> Result<Node<Svc>, IpcError> {
    create_named_node(stage.name())
}

/// Creates a node for a process that is not a pipeline stage (the supervisor, tools).
pub fn create_named_node(name: &str) -> Result<Node<Svc>, IpcError> {
    let node_name = NodeName::new(name).map_err(|_| IpcError::Name(name.into()))?;
    NodeBuilder::new()
        .name(&node_name)
        // Processes handle SIGTERM themselves through `Node::wait`, which reports it.
        .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
        .create::<Svc>()
        .map_err(|e| err("node creation", name, e))
}

/// Removes the resources of every dead node (processes killed with SIGKILL). Returns how many
/// were removed.
pub fn cleanup_dead_nodes() -> Result<u64, IpcError> {
    let mut removed = 0u64;
    let mut dead = Vec::new();
    Node::<Svc>::list(Config::global_config(), |state| {
        if let NodeState::Dead(view) = state {
            dead.push(view);
        }
        CallbackProgression::Continue
    })
    .map_err(|e| err("node list", "*", e))?;
    for view in dead {
        if view.try_remove_stale_resources().is_ok() {
            removed += 1;
        }
    }
    Ok(removed)
}

type FrameService = iceoryx2::service::port_factory::publish_subscribe::PortFactory<Svc, [u8], FrameHeader>;

fn open_frame_service(node: &Node<Svc>, ns: &str) -> Result<FrameService, IpcError> {
    let name = crate::frames(ns);
    node.service_builder(&service_name(&name)?)
        .publish_subscribe::<[u8]>()
        .user_header::<FrameHeader>()
        .max_publishers(1)
        .max_subscribers(FRAME_MAX_SUBSCRIBERS)
        .subscriber_max_buffer_size(FRAME_SUBSCRIBER_BUFFER)
        .subscriber_max_borrowed_samples(FRAME_MAX_BORROWED)
        .history_size(0)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| err("frame service", &name, e))
}

fn open_event(
    node: &Node<Svc>,
    name: &str,
) -> Result<iceoryx2::service::port_factory::event::PortFactory<Svc>, IpcError> {
    node.service_builder(&service_name(name)?)
        .event()
        .open_or_create()
        .map_err(|e| err("event service", name, e))
}

/// Event id the heartbeat event service of a stage emits when the node of a dead notifier (a
/// killed stage) is cleaned up. Below iceoryx2's default `event_id_max_value` (255) and distinct
/// from the id 0 that ordinary notifications carry.
pub const HEARTBEAT_NOTIFIER_DEAD_EVENT: usize = 250;

/// The supervisor's side of one stage's heartbeat: a listener on the event service that the
/// stage's heartbeat publisher notifies with every beat (`ready_event(heartbeat(ns, stage))`).
///
/// The supervisor creates the service before it starts the stage, with `deadline` (a stage must
/// beat at least that often; its notifier is told when it missed it) and a notifier-dead event
/// (iceoryx2 emits it when a killed stage's node is cleaned up). Stages open the service without
/// requiring these settings, so they work whoever created it. Attach [`HeartbeatListener::listener`]
/// to a `WaitSet` with `attach_deadline` to be woken when a stage stops beating (hung, SIGSTOP).
pub struct HeartbeatListener {
    listener: Listener<Svc>,
    name: String,
}

impl HeartbeatListener {
    pub fn new(node: &Node<Svc>, ns: &str, stage: StageId, deadline: Duration) -> Result<Self, IpcError> {
        let name = ready_event(&crate::heartbeat(ns, stage));
        let sname = service_name(&name)?;
        let created = node
            .service_builder(&sname)
            .event()
            .deadline(deadline)
            .notifier_dead_event(EventId::new(HEARTBEAT_NOTIFIER_DEAD_EVENT))
            .open_or_create();
        let service = match created {
            Ok(s) => s,
            // Created earlier with other settings (a stage started before its supervisor):
            // the WaitSet deadline still works, only the notifier-side report is missing.
            Err(_) => node
                .service_builder(&sname)
                .event()
                .open_or_create()
                .map_err(|e| err("heartbeat event service", &name, e))?,
        };
        let listener = service
            .listener_builder()
            .create()
            .map_err(|e| err("heartbeat listener", &name, e))?;
        Ok(Self { listener, name })
    }

    /// The listener, to attach to a `WaitSet`.
    pub fn listener(&self) -> &Listener<Svc> {
        &self.listener
    }

    /// The deadline the service was created with (`None` if someone else created it without).
    pub fn service_deadline(&self) -> Option<Duration> {
        self.listener.deadline()
    }

    /// Drains the pending notifications; returns (beats, notifier-dead events).
    pub fn drain(&self) -> Result<(u64, u64), IpcError> {
        let mut beats = 0;
        let mut dead = 0;
        self.listener
            .try_wait(|a| {
                if a.id.as_value() == HEARTBEAT_NOTIFIER_DEAD_EVENT {
                    dead += a.count;
                } else {
                    beats += a.count;
                }
            })
            .map_err(|e| err("heartbeat drain", &self.name, e))?;
        Ok((beats, dead))
    }
}

/// Publishes frames: loans a sample in shared memory, lets the caller write pixels straight
/// into it, sends, and wakes waiting subscribers.
pub struct FramePublisher {
    publisher: Publisher<Svc, [u8], FrameHeader>,
    notifier: Notifier<Svc>,
    payload_len: usize,
}

/// A loaned frame sample; dropped without `send` it returns to the pool unsent.
pub struct FrameLoan<'a> {
    sample: SampleMutUninit<Svc, [core::mem::MaybeUninit<u8>], FrameHeader>,
    owner: &'a FramePublisher,
}

impl FramePublisher {
    /// `payload_len` is the fixed color + depth size of every frame this publisher sends.
    pub fn new(node: &Node<Svc>, ns: &str, payload_len: usize) -> Result<Self, IpcError> {
        let service = open_frame_service(node, ns)?;
        let publisher = service
            .publisher_builder()
            .initial_max_slice_len(payload_len)
            .allocation_strategy(AllocationStrategy::Static)
            .max_loaned_samples(2)
            .create()
            .map_err(|e| err("frame publisher", &crate::frames(ns), e))?;
        let notifier = open_event(node, &ready_event(&crate::frames(ns)))?
            .notifier_builder()
            .create()
            .map_err(|e| err("frame notifier", &crate::frames(ns), e))?;
        Ok(Self {
            publisher,
            notifier,
            payload_len,
        })
    }

    /// Loans one frame sample from shared memory.
    pub fn loan(&self) -> Result<FrameLoan<'_>, IpcError> {
        let sample = self
            .publisher
            .loan_slice_uninit(self.payload_len)
            .map_err(|e| err("frame loan", "frames", e))?;
        Ok(FrameLoan { sample, owner: self })
    }
}

impl FrameLoan<'_> {
    /// The header, to be filled in place.
    pub fn header_mut(&mut self) -> &mut FrameHeader {
        self.sample.user_header_mut()
    }

    /// The payload (color then depth) as bytes to write into.
    pub fn payload_mut(&mut self) -> &mut [u8] {
        let raw = self.sample.payload_mut();
        // SAFETY: the sample lives in a shared-memory segment that the kernel zero-filled on
        // creation and that is only ever written with whole frames, so every byte already holds
        // an initialised u8; `MaybeUninit<u8>` and `u8` have the same layout.
        unsafe { core::slice::from_raw_parts_mut(raw.as_mut_ptr().cast::<u8>(), raw.len()) }
    }

    /// Stamps `publish_time_ns`, sends, and notifies subscribers. Returns the number of
    /// subscribers reached.
    pub fn send(mut self) -> Result<usize, IpcError> {
        self.sample.user_header_mut().publish_time_ns = monotonic_ns();
        // SAFETY: see `payload_mut`: the payload bytes are initialised memory; the caller has
        // written the frame it means to send.
        let sample = unsafe { self.sample.assume_init() };
        let n = sample.send().map_err(|e| err("frame send", "frames", e))?;
        // A missing listener is not an error: subscribers may be polling or restarting.
        let _ = self.owner.notifier.notify();
        Ok(n)
    }
}

/// Receives frames.
pub struct FrameSubscriber {
    subscriber: Subscriber<Svc, [u8], FrameHeader>,
    listener: Listener<Svc>,
}

/// A received frame, still in shared memory.
pub type FrameSample = Sample<Svc, [u8], FrameHeader>;

impl FrameSubscriber {
    pub fn new(node: &Node<Svc>, ns: &str) -> Result<Self, IpcError> {
        let service = open_frame_service(node, ns)?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(FRAME_SUBSCRIBER_BUFFER)
            .create()
            .map_err(|e| err("frame subscriber", &crate::frames(ns), e))?;
        let listener = open_event(node, &ready_event(&crate::frames(ns)))?
            .listener_builder()
            .create()
            .map_err(|e| err("frame listener", &crate::frames(ns), e))?;
        Ok(Self { subscriber, listener })
    }

    /// The next queued frame, if any.
    pub fn receive(&self) -> Result<Option<FrameSample>, IpcError> {
        self.subscriber
            .receive()
            .map_err(|e| err("frame receive", "frames", e))
    }

    /// Whether a frame is queued (lets a consumer that holds frames release one only when a
    /// newer frame is waiting).
    pub fn has_samples(&self) -> Result<bool, IpcError> {
        self.subscriber
            .has_samples()
            .map_err(|e| err("frame has_samples", "frames", e))
    }

    /// The newest queued frame, dropping older ones; returns it with the number skipped.
    pub fn receive_newest(&self) -> Result<(Option<FrameSample>, u64), IpcError> {
        let mut newest = None;
        let mut skipped = 0u64;
        while let Some(s) = self.receive()? {
            if newest.is_some() {
                skipped += 1;
            }
            newest = Some(s);
        }
        Ok((newest, skipped))
    }

    /// Blocks until a publisher signals a new frame or the timeout passes.
    pub fn wait(&self, timeout: Duration) -> Result<(), IpcError> {
        wait_listener(&self.listener, timeout, "frames")
    }
}

/// Waits for a notification. A signal (SIGTERM, SIGINT) interrupting the wait is not an error:
/// the caller's next `Node::wait` reports the termination request.
///
/// A timeout under one microsecond polls instead: iceoryx2 sets it as the socket's
/// `SO_RCVTIMEO`, in whole microseconds, and a zero `SO_RCVTIMEO` means "block forever".
fn wait_listener(listener: &Listener<Svc>, timeout: Duration, name: &str) -> Result<(), IpcError> {
    use iceoryx2::port::listener::ListenerWaitError;
    let waited = if timeout < Duration::from_micros(1) {
        listener.try_wait(|_| {})
    } else {
        listener.timed_wait(|_| {}, timeout)
    };
    match waited {
        Ok(_) | Err(ListenerWaitError::InterruptSignal) => Ok(()),
        Err(e) => Err(err("wait", name, e)),
    }
}

/// The name of the event service that signals new samples on `service`.
pub fn ready_event(service: &str) -> String {
    format!("{service}/ready")
}

/// A fixed-size message type that can cross the process boundary.
pub trait Message: Debug + Copy + ZeroCopySend + 'static {}
impl<T: Debug + Copy + ZeroCopySend + 'static> Message for T {}

/// Publishes small fixed-size messages by copy and wakes waiting subscribers.
pub struct MessagePublisher<T: Message> {
    publisher: Publisher<Svc, T, ()>,
    notifier: Notifier<Svc>,
    name: String,
}

fn open_message_service<T: Message>(
    node: &Node<Svc>,
    name: &str,
) -> Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<Svc, T, ()>, IpcError> {
    node.service_builder(&service_name(name)?)
        .publish_subscribe::<T>()
        .max_publishers(2)
        .max_subscribers(8)
        .subscriber_max_buffer_size(MESSAGE_SUBSCRIBER_BUFFER)
        .history_size(1)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| err("message service", name, e))
}

impl<T: Message> MessagePublisher<T> {
    pub fn new(node: &Node<Svc>, name: &str) -> Result<Self, IpcError> {
        let publisher = open_message_service::<T>(node, name)?
            .publisher_builder()
            .create()
            .map_err(|e| err("publisher", name, e))?;
        let notifier = open_event(node, &ready_event(name))?
            .notifier_builder()
            .create()
            .map_err(|e| err("notifier", name, e))?;
        Ok(Self {
            publisher,
            notifier,
            name: name.to_string(),
        })
    }

    pub fn publish(&self, msg: &T) -> Result<usize, IpcError> {
        let n = self
            .publisher
            .send_copy(*msg)
            .map_err(|e| err("send", &self.name, e))?;
        let _ = self.notifier.notify();
        Ok(n)
    }
}

/// Receives small fixed-size messages by copy.
pub struct MessageSubscriber<T: Message> {
    subscriber: Subscriber<Svc, T, ()>,
    listener: Listener<Svc>,
    name: String,
}

impl<T: Message> MessageSubscriber<T> {
    pub fn new(node: &Node<Svc>, name: &str) -> Result<Self, IpcError> {
        let subscriber = open_message_service::<T>(node, name)?
            .subscriber_builder()
            .create()
            .map_err(|e| err("subscriber", name, e))?;
        let listener = open_event(node, &ready_event(name))?
            .listener_builder()
            .create()
            .map_err(|e| err("listener", name, e))?;
        Ok(Self {
            subscriber,
            listener,
            name: name.to_string(),
        })
    }

    /// The next queued message, copied out of shared memory (the sender cannot change it
    /// under us while we validate and use it).
    pub fn receive(&self) -> Result<Option<T>, IpcError> {
        match self
            .subscriber
            .receive()
            .map_err(|e| err("receive", &self.name, e))?
        {
            Some(s) => Ok(Some(*s.payload())),
            None => Ok(None),
        }
    }

    /// Blocks until a publisher signals a new message or the timeout passes.
    pub fn wait(&self, timeout: Duration) -> Result<(), IpcError> {
        wait_listener(&self.listener, timeout, &self.name)
    }
}

/// Requests one client may have in flight on a request-response service.
pub const MAX_ACTIVE_REQUESTS_PER_CLIENT: usize = 2;

type RequestService<Req, Resp> =
    iceoryx2::service::port_factory::request_response::PortFactory<Svc, Req, (), Resp, ()>;

/// Opens a request-response service (the pick service: planning is the client, hwio the one
/// server). One place for its settings, which creator and opener must agree on.
fn open_request_service<Req: Message, Resp: Message>(
    node: &Node<Svc>,
    name: &str,
) -> Result<RequestService<Req, Resp>, IpcError> {
    node.service_builder(&service_name(name)?)
        .request_response::<Req, Resp>()
        .max_servers(1)
        .max_clients(2)
        .max_active_requests_per_client(MAX_ACTIVE_REQUESTS_PER_CLIENT)
        .max_response_buffer_size(2)
        .open_or_create()
        .map_err(|e| err("request-response service", name, e))
}

/// A request sent and not yet answered.
pub type PendingRequest<Req, Resp> = iceoryx2::pending_response::PendingResponse<Svc, Req, (), Resp, ()>;
/// A request received by a server, answered through it.
pub type ActiveRequest<Req, Resp> = iceoryx2::active_request::ActiveRequest<Svc, Req, (), Resp, ()>;

/// The client side of a request-response service. Responses are polled (no event service):
/// the pick service carries one request every few seconds.
pub struct RequestClient<Req: Message, Resp: Message> {
    client: iceoryx2::port::client::Client<Svc, Req, (), Resp, ()>,
    /// Kept to read how many servers are attached.
    service: RequestService<Req, Resp>,
    name: String,
}

impl<Req: Message, Resp: Message> RequestClient<Req, Resp> {
    pub fn new(node: &Node<Svc>, name: &str) -> Result<Self, IpcError> {
        let service = open_request_service::<Req, Resp>(node, name)?;
        let client = service
            .client_builder()
            .create()
            .map_err(|e| err("client", name, e))?;
        Ok(Self {
            client,
            service,
            name: name.to_string(),
        })
    }

    /// Servers attached to the service now.
    pub fn server_count(&self) -> usize {
        self.service.dynamic_config().number_of_servers()
    }

    /// Sends a copy of `request`. Check `number_of_server_connections()` on the result: zero
    /// means no server received it.
    pub fn send(&self, request: &Req) -> Result<PendingRequest<Req, Resp>, IpcError> {
        self.client
            .send_copy(*request)
            .map_err(|e| err("request send", &self.name, e))
    }

    /// The next response to `pending`, copied out of shared memory.
    pub fn receive(&self, pending: &PendingRequest<Req, Resp>) -> Result<Option<Resp>, IpcError> {
        match pending
            .receive()
            .map_err(|e| err("response receive", &self.name, e))?
        {
            Some(r) => Ok(Some(*r.payload())),
            None => Ok(None),
        }
    }
}

/// The server side of a request-response service.
pub struct RequestServer<Req: Message, Resp: Message> {
    server: iceoryx2::port::server::Server<Svc, Req, (), Resp, ()>,
    name: String,
}

impl<Req: Message, Resp: Message> RequestServer<Req, Resp> {
    pub fn new(node: &Node<Svc>, name: &str) -> Result<Self, IpcError> {
        let server = open_request_service::<Req, Resp>(node, name)?
            .server_builder()
            .create()
            .map_err(|e| err("server", name, e))?;
        Ok(Self {
            server,
            name: name.to_string(),
        })
    }

    /// The next request, if any; its payload is `active.payload()` (copy it before use).
    pub fn receive(&self) -> Result<Option<ActiveRequest<Req, Resp>>, IpcError> {
        self.server
            .receive()
            .map_err(|e| err("request receive", &self.name, e))
    }

    /// Answers a request. Dropping `active` afterwards tells the client no more responses come.
    pub fn respond(&self, active: &ActiveRequest<Req, Resp>, response: &Resp) -> Result<(), IpcError> {
        active
            .send_copy(*response)
            .map_err(|e| err("response send", &self.name, e))
    }
}

#[cfg(test)]
mod wait_tests {
    use super::*;

    /// A zero (or sub-microsecond) timeout returns at once instead of blocking forever.
    #[test]
    fn zero_and_tiny_timeouts_do_not_block() {
        init_logging();
        let (tx, rx) = std::sync::mpsc::channel();
        // Ports are not Send: the waiting side lives in its own thread, so a hang fails the test.
        std::thread::spawn(move || {
            let name = format!("pepper/wz{}/heartbeat", std::process::id());
            let node = create_named_node("waittest").unwrap();
            let sub = MessageSubscriber::<u64>::new(&node, &name).unwrap();
            for t in [Duration::ZERO, Duration::from_nanos(500)] {
                sub.wait(t).unwrap();
            }
            let _ = tx.send(());
        });
        assert!(
            rx.recv_timeout(Duration::from_secs(30)).is_ok(),
            "a zero timeout blocked"
        );
    }
}

#[cfg(test)]
mod request_response_tests {
    use super::*;
    use crate::{PickOutcome, PickRequest, PickResult, FORMAT_VERSION};
    use bytemuck::Zeroable;

    #[test]
    fn pick_request_round_trip_and_server_loss() {
        init_logging();
        let name = crate::pick(&format!("rr{}", std::process::id()));
        let node = create_named_node("rrtest").unwrap();
        let client = RequestClient::<PickRequest, PickResult>::new(&node, &name).unwrap();
        assert_eq!(client.server_count(), 0);
        let server = RequestServer::<PickRequest, PickResult>::new(&node, &name).unwrap();
        assert_eq!(client.server_count(), 1);
        let req = PickRequest {
            format_version: FORMAT_VERSION,
            _pad: 0,
            request_id: 42,
            track_id: 7,
            target_base_mm: [1.0, 2.0, 3.0],
            requested_time_ns: 0,
        };
        let pending = client.send(&req).unwrap();
        assert_eq!(pending.number_of_server_connections(), 1);
        let active = server.receive().unwrap().expect("request arrives");
        assert_eq!(*active.payload(), req);
        assert_eq!(client.receive(&pending).unwrap(), None);
        let mut res = PickResult::zeroed();
        res.format_version = FORMAT_VERSION;
        res.request_id = 42;
        res.outcome = PickOutcome::Success as u32;
        server.respond(&active, &res).unwrap();
        assert_eq!(client.receive(&pending).unwrap(), Some(res));
        drop(active);
        assert!(!pending.is_connected(), "the server is done with it");

        // A request whose server goes away unanswered is seen as disconnected. (Shadowing does
        // not drop: release each pending request, or the client runs out of active requests.)
        drop(pending);
        let pending = client.send(&req).unwrap();
        let active = server.receive().unwrap().expect("request arrives");
        drop(active);
        drop(server);
        assert_eq!(client.server_count(), 0);
        assert!(!pending.is_connected());
        assert_eq!(client.receive(&pending).unwrap(), None);
        // And with no server at all, nobody receives the request.
        drop(pending);
        let pending = client.send(&req).unwrap();
        assert_eq!(pending.number_of_server_connections(), 0);
    }
}

#[cfg(test)]
mod heartbeat_tests {
    use super::*;
    use crate::{Heartbeat, FORMAT_VERSION};
    use bytemuck::Zeroable;

    #[test]
    fn waitset_deadline_fires_when_beats_stop() {
        init_logging();
        let ns = format!("hb{}", std::process::id());
        let node = create_named_node("hbtest").unwrap();
        let deadline = Duration::from_millis(150);
        let hb = HeartbeatListener::new(&node, &ns, StageId::Probe, deadline).unwrap();
        assert_eq!(hb.service_deadline(), Some(deadline));
        // The stage side: an ordinary message publisher, whose notifier beats on the service.
        let publisher =
            MessagePublisher::<Heartbeat>::new(&node, &crate::heartbeat(&ns, StageId::Probe)).unwrap();
        let waitset = WaitSetBuilder::new().create::<Svc>().unwrap();
        let guard = waitset.attach_deadline(hb.listener(), deadline).unwrap();
        let mut beat = Heartbeat::zeroed();
        beat.format_version = FORMAT_VERSION;
        beat.stage = StageId::Probe as u32;
        let (mut missed, mut events) = (0, 0);
        let start = std::time::Instant::now();
        // Beat every 30 ms for 600 ms: no deadline may be missed.
        while start.elapsed() < Duration::from_millis(600) {
            publisher.publish(&beat).unwrap();
            waitset
                .wait_and_process_once_with_timeout(
                    |id| {
                        if id.has_missed_deadline(&guard) {
                            missed += 1;
                        } else if id.has_event_from(&guard) {
                            events += 1;
                        }
                        CallbackProgression::Continue
                    },
                    Duration::from_millis(30),
                )
                .unwrap();
            let _ = hb.drain().unwrap();
        }
        assert_eq!(missed, 0, "beating stage missed its deadline");
        assert!(events > 0);
        // Stop beating: the deadline fires.
        let stopped = std::time::Instant::now();
        while missed == 0 && stopped.elapsed() < Duration::from_secs(10) {
            waitset
                .wait_and_process_once_with_timeout(
                    |id| {
                        if id.has_missed_deadline(&guard) {
                            missed += 1;
                        }
                        CallbackProgression::Continue
                    },
                    Duration::from_millis(50),
                )
                .unwrap();
        }
        assert!(missed > 0, "silent stage not detected");
        assert!(stopped.elapsed() >= Duration::from_millis(100));
    }
}
