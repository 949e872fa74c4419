//! `pepper-planning`: stable tracks in, one pick request at a time to hwio, every outcome
//! committed to the harvest log before the next pick (docs/planning.md).

use anyhow::Context;
use clap::Parser;
use pepper_config::StageArgs;
use pepper_planning::driver::{choose_run_mode, DriverEvent, PickLink, PlanningDriver};
use pepper_planning::harvest_log::{outcome_name, HarvestLog, LogError};
use pepper_planning::planner::PlannerSettings;
use pepper_planning::session::PlanningSession;
use pepper_shared_types::ipc::{create_node, MessageSubscriber, PendingRequest, RequestClient};
use pepper_shared_types::stage::{run_stage, StageRuntime, RESTARTS_ENV};
use pepper_shared_types::time::monotonic_ns;
use pepper_shared_types::{ArmState, PickId, PickRequest, PickResult, StageId, TrackId, TrackList};
use std::time::Duration;

#[derive(Parser)]
#[command(about = "Planning: picks stable fruit depth first, one at a time, through hwio")]
struct Cli {
    #[command(flatten)]
    stage: StageArgs,
    /// Start a new run in the harvest log even if the latest one is still open.
    #[arg(long)]
    new_run: bool,
}

fn main() {
    run_stage(
        "planning",
        |cli: &Cli| cli.stage.paths(),
        pepper_config::load,
        |cli, config| run(&config, cli.new_run),
    )
}

/// The pick service over iceoryx2 request-response.
struct IpcPickLink {
    client: RequestClient<PickRequest, PickResult>,
}

impl PickLink for IpcPickLink {
    type Pending = PendingRequest<PickRequest, PickResult>;
    fn server_count(&self) -> usize {
        self.client.server_count()
    }
    fn send(&mut self, request: &PickRequest) -> Result<Self::Pending, String> {
        self.client.send(request).map_err(|e| e.to_string())
    }
    fn receivers(&self, pending: &Self::Pending) -> usize {
        pending.number_of_server_connections()
    }
    fn receive(&mut self, pending: &Self::Pending) -> Result<Option<PickResult>, String> {
        self.client.receive(pending).map_err(|e| e.to_string())
    }
    fn is_connected(&self, pending: &Self::Pending) -> bool {
        pending.is_connected()
    }
}

fn start_session(config: &pepper_config::Config, new_run: bool) -> anyhow::Result<PlanningSession> {
    let path = &config.planning.harvest_log_path;
    let settings = PlannerSettings::from_config(config)?;
    let log = HarvestLog::open(path)?;
    let latest = match log.latest_run() {
        Ok(r) => Some(r),
        Err(LogError::NoRuns { .. }) => None,
        Err(e) => return Err(e.into()),
    };
    let restarts = std::env::var(RESTARTS_ENV)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0);
    let mode = choose_run_mode(new_run, restarts, latest.as_ref());
    let session = PlanningSession::start(log, settings, mode, &config.to_toml())
        .with_context(|| format!("starting a run in {}", path.display()))?;
    let info = session.info();
    let open = info.unsettled.iter().filter(|a| a.outcome.is_none()).count();
    log::info!(
        "harvest log {}: {} run {} (epoch {}), {} frozen target(s) and {} attempt(s) restored, {open} pick(s) \
         left in flight by the last planning process (settled from hwio's pick journal before anything else)",
        path.display(),
        if info.resumed { "resumed" } else { "new" },
        info.run_id,
        info.epoch,
        info.memory.frozen.len(),
        info.memory.attempts,
    );
    Ok(session)
}

fn report(event: DriverEvent, runtime: &mut StageRuntime, service: &str, run_id: i64) {
    match event {
        DriverEvent::Sent(r) => {
            runtime.count_out();
            let [x, y, z] = r.target_base_mm;
            log::info!(
                "pick request {}: track {} at base ({x:.1}, {y:.1}, {z:.1}) mm",
                PickId(r.request_id),
                TrackId(r.track_id)
            );
        }
        DriverEvent::Settled(s) => {
            let freeze = s
                .freeze
                .map_or(String::new(), |f| format!(", frozen ({})", f.reason.as_str()));
            log::info!(
                "pick {} track {}: {} ({}); committed{freeze}",
                PickId(s.request_id),
                TrackId(s.track_id),
                outcome_name(s.outcome),
                s.reason
            );
        }
        DriverEvent::Unreachable(u) => {
            let [x, y, z] = u.target_base_mm;
            log::info!(
                "track {:#x} at base ({x:.1}, {y:.1}, {z:.1}) mm is out of the arm's reach ({}): frozen, not requested",
                u.track_id,
                u.why
            );
        }
        DriverEvent::ServerMissing {
            since_ns,
            retry_ms,
            first,
        } => {
            if first {
                log::warn!(
                    "no hwio pick server on {service}: picking is held; looking again every {retry_ms} ms"
                );
            } else {
                log::warn!(
                    "still no hwio pick server on {service} after {:.0} s",
                    monotonic_ns().saturating_sub(since_ns) as f64 * 1e-9
                );
            }
        }
        DriverEvent::ServerBack { missing_for_ns } => log::info!(
            "hwio pick server attached on {service} (after {:.1} s without)",
            missing_for_ns as f64 * 1e-9
        ),
        DriverEvent::Rejected { what, reason } => runtime.reject(what, reason),
        DriverEvent::Unexpected(what) => log::warn!("ignored: {what}"),
        DriverEvent::AwaitingJournal { request_id, why } => {
            log::info!(
                "pick {}: nothing new is picked until its end is known: {why}",
                PickId(request_id)
            )
        }
        DriverEvent::Completed => {
            log::info!("harvest task complete: run {run_id} ended in the harvest log")
        }
    }
}

fn run(config: &pepper_config::Config, new_run: bool) -> anyhow::Result<()> {
    let ns = &config.ipc.namespace;
    let node = create_node(StageId::Planning)?;
    let tracks = MessageSubscriber::<TrackList>::new(&node, &pepper_shared_types::tracks(ns))?;
    let arm = MessageSubscriber::<ArmState>::new(&node, &pepper_shared_types::arm_state(ns))?;
    let service = pepper_shared_types::pick(ns);
    let mut link = IpcPickLink {
        client: RequestClient::new(&node, &service)?,
    };
    // A motion stage beats faster (supervisor.motion_heartbeat_period_ms): its hang stops the arm.
    let period = Duration::from_millis(config.supervisor.heartbeat_period_ms_of("planning"));
    let mut runtime = StageRuntime::new(&node, ns, StageId::Planning, period)?;
    let session = start_session(config, new_run)?;
    let run_id = session.run_id();
    let journal = config.pick_journal_path();
    log::info!("pick ends read from hwio's pick journal {}", journal.display());
    let mut driver = PlanningDriver::new(session, config.planning.pick_server_retry_ms).with_journal(journal);
    while node.wait(Duration::ZERO).is_ok() {
        runtime.tick();
        tracks.wait(period)?;
        // Arm states first: a track list is placed with the arm pose nearest its capture time.
        while let Some(s) = arm.receive()? {
            driver.on_arm_state(&s)?;
        }
        while let Some(list) = tracks.receive()? {
            // A backlog after a slow commit is worked through without going silent.
            runtime.tick();
            let _span = tracing::info_span!("track_list", sequence = list.frame_sequence).entered();
            runtime.count_in();
            let now = monotonic_ns();
            driver.on_track_list(&mut link, &list, now)?;
            if list.frame_capture_time_ns > 0 && list.frame_capture_time_ns <= now {
                runtime.record_latency_ns(now - list.frame_capture_time_ns);
            }
        }
        driver.poll(&mut link, monotonic_ns())?;
        for event in driver.take_events() {
            report(event, &mut runtime, &service, run_id);
        }
        let c = driver.counters();
        runtime.custom = [
            c.picks_sent,
            c.outcomes_committed,
            driver.session().planner().frozen().len() as u64,
            u64::from(driver.session().planner().frames_without_target()),
        ];
    }
    if let Some(r) = driver.in_flight() {
        // The next planning process settles it from hwio's pick journal.
        log::warn!("stopping with pick {} in flight", PickId(r.request_id));
    }
    log::info!(
        "termination requested: {} pick(s) sent, {} outcome(s) committed",
        driver.counters().picks_sent,
        driver.counters().outcomes_committed
    );
    Ok(())
}
