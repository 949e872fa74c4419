//! `pepper status` and `pepper top`: read the supervisor's status and every stage's
//! statistics from their iceoryx2 services.

use pepper_config::Config;
use pepper_shared_types::ipc::{create_named_node, MessageSubscriber, Svc};
use pepper_shared_types::{StageId, StageState, StageStats, SupervisorStatus};
use serde_json::json;
use std::time::{Duration, Instant};

/// The latest supervisor status, waiting up to `timeout` for one.
pub fn read_status(config: &Config, timeout: Duration) -> anyhow::Result<Option<SupervisorStatus>> {
    let node = create_named_node("pepper-status")?;
    let sub = MessageSubscriber::<SupervisorStatus>::new(
        &node,
        &pepper_shared_types::supervisor_status(&config.ipc.namespace),
    )?;
    let deadline = Instant::now() + timeout;
    let mut latest = None;
    while Instant::now() < deadline && latest.is_none() {
        sub.wait(Duration::from_millis(100))?;
        while let Some(s) = sub.receive()? {
            if s.validate().is_ok() {
                latest = Some(s);
            }
        }
    }
    Ok(latest)
}

/// Prints the supervisor status as a table or JSON.
pub fn print_status(status: &SupervisorStatus, as_json: bool) {
    let rows: Vec<_> = status
        .as_slice()
        .iter()
        .map(|s| {
            let stage = StageId::from_u32(s.stage).map(StageId::name).unwrap_or("?");
            let state = StageState::from_u32(s.state).map(StageState::name).unwrap_or("?");
            (stage, state, s.pid, s.restarts, s.last_exit_text())
        })
        .collect();
    if as_json {
        let stages: Vec<_> = rows
            .iter()
            .map(|(stage, state, pid, restarts, last)| {
                json!({"stage": stage, "state": state, "pid": pid, "restarts": restarts, "last_exit": last})
            })
            .collect();
        let v = json!({
            "supervisor_pid": status.supervisor_pid,
            "all_healthy": status.all_healthy == 1,
            "operator_mode": pepper_shared_types::OperatorMode::from_u32(status.operator_mode).map(|m| m.name()),
            "uptime_s": status.uptime_ns as f64 * 1e-9,
            "stages": stages,
        });
        println!("{v}");
        return;
    }
    println!(
        "supervisor pid {}  up {:.0} s  {}",
        status.supervisor_pid,
        status.uptime_ns as f64 * 1e-9,
        if status.all_healthy == 1 {
            "all healthy"
        } else {
            "NOT all healthy"
        }
    );
    println!(
        "{:<10} {:>8} {:<11} {:>8}  last exit",
        "stage", "pid", "state", "restarts"
    );
    for (stage, state, pid, restarts, last) in rows {
        println!("{stage:<10} {pid:>8} {state:<11} {restarts:>8}  {last}");
    }
}

/// The newest statistics of each configured stage.
pub struct StatsCollector {
    subs: Vec<(StageId, MessageSubscriber<StageStats>)>,
    latest: Vec<Option<StageStats>>,
    _node: iceoryx2::prelude::Node<Svc>,
}

impl StatsCollector {
    pub fn new(config: &Config) -> anyhow::Result<Self> {
        let node = create_named_node("pepper-top")?;
        let mut subs = Vec::new();
        for name in &config.supervisor.stages {
            if let Some(id) = StageId::from_name(name) {
                subs.push((
                    id,
                    MessageSubscriber::new(&node, &pepper_shared_types::stats(&config.ipc.namespace, id))?,
                ));
            }
        }
        let latest = vec![None; subs.len()];
        Ok(Self {
            subs,
            latest,
            _node: node,
        })
    }

    /// Drains every subscriber, keeping the newest valid sample.
    pub fn poll(&mut self) -> anyhow::Result<()> {
        for (i, (_, sub)) in self.subs.iter().enumerate() {
            while let Some(s) = sub.receive()? {
                if s.validate().is_ok() {
                    self.latest[i] = Some(s);
                }
            }
        }
        Ok(())
    }

    pub fn json(&self) -> serde_json::Value {
        let rows: Vec<_> = self
            .subs
            .iter()
            .zip(&self.latest)
            .map(|((id, _), s)| match s {
                Some(s) => json!({
                    "stage": id.name(), "pid": s.pid, "restarts": s.restarts,
                    "loop_rate_hz": s.loop_rate_hz, "latency_p50_us": s.latency_p50_us,
                    "latency_p99_us": s.latency_p99_us, "latency_max_us": s.latency_max_us,
                    "samples_in": s.samples_in, "samples_out": s.samples_out,
                    "samples_dropped": s.samples_dropped, "samples_rejected": s.samples_rejected,
                    "cpu_user_s": s.cpu_user_s, "cpu_sys_s": s.cpu_sys_s, "rss_bytes": s.rss_bytes,
                    "custom": s.custom,
                }),
                None => json!({"stage": id.name(), "pid": null}),
            })
            .collect();
        json!({ "stages": rows })
    }

    pub fn table(&self) -> String {
        let mut out = format!(
            "{:<10} {:>7} {:>4} {:>8} {:>9} {:>9} {:>9} {:>9} {:>8} {:>8} {:>7} {:>7} {:>8}\n",
            "stage",
            "pid",
            "rst",
            "rate/s",
            "p50 us",
            "p99 us",
            "max us",
            "in",
            "dropped",
            "rejected",
            "user s",
            "sys s",
            "rss MB"
        );
        for ((id, _), s) in self.subs.iter().zip(&self.latest) {
            match s {
                Some(s) => out.push_str(&format!(
                    "{:<10} {:>7} {:>4} {:>8.1} {:>9.0} {:>9.0} {:>9.0} {:>9} {:>8} {:>8} {:>7.1} {:>7.1} {:>8.1}\n",
                    id.name(),
                    s.pid,
                    s.restarts,
                    s.loop_rate_hz,
                    s.latency_p50_us,
                    s.latency_p99_us,
                    s.latency_max_us,
                    s.samples_in,
                    s.samples_dropped,
                    s.samples_rejected,
                    s.cpu_user_s,
                    s.cpu_sys_s,
                    s.rss_bytes as f64 / 1e6
                )),
                None => out.push_str(&format!("{:<10} {:>7}\n", id.name(), "-")),
            }
        }
        out
    }

    pub fn have_all(&self) -> bool {
        self.latest.iter().all(Option::is_some)
    }
}

/// `pepper top`: a live table, or one JSON snapshot.
pub fn top(config: &Config, as_json: bool) -> anyhow::Result<()> {
    let mut c = StatsCollector::new(config)?;
    if as_json {
        // Statistics come once a second: wait long enough to have seen every stage's.
        let deadline = Instant::now() + Duration::from_millis(2500);
        while Instant::now() < deadline && !c.have_all() {
            std::thread::sleep(Duration::from_millis(50));
            c.poll()?;
        }
        println!("{}", c.json());
        return Ok(());
    }
    let node = create_named_node("pepper-top-loop")?;
    while node.wait(Duration::from_secs(1)).is_ok() {
        c.poll()?;
        // Clear the screen and home the cursor: a terminal table like top(1).
        print!("\x1b[2J\x1b[H{}", c.table());
        use std::io::Write;
        let _ = std::io::stdout().flush();
    }
    Ok(())
}
