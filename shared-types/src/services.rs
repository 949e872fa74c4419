//! Every iceoryx2 service name of the pipeline. A deployment's `ipc_namespace` (config) is part
//! of each name so that tests and a running robot never share services.

use crate::StageId;

/// Frames: capture -> inference, tracking, probe. `[u8]` payload with a `FrameHeader`.
pub fn frames(ns: &str) -> String {
    format!("pepper/{ns}/frames")
}

/// Detections: inference -> tracking.
pub fn detections(ns: &str) -> String {
    format!("pepper/{ns}/detections")
}

/// Tracks: tracking -> planning, supervisor (operator page).
pub fn tracks(ns: &str) -> String {
    format!("pepper/{ns}/tracks")
}

/// Arm state: hwio -> planning, capture (camera pose), supervisor.
pub fn arm_state(ns: &str) -> String {
    format!("pepper/{ns}/arm_state")
}

/// Pick request-response: planning (client) -> hwio (server).
pub fn pick(ns: &str) -> String {
    format!("pepper/{ns}/pick")
}

/// Safety commands: supervisor -> hwio.
pub fn safety(ns: &str) -> String {
    format!("pepper/{ns}/safety")
}

/// The operator page's buttons, request-response: pepper-operator (client) -> supervisor (server).
pub fn operator_control(ns: &str) -> String {
    format!("pepper/{ns}/operator/control")
}

/// The simulated world's true state: pepper-sim -> capture's `sim` backend only. Ground truth:
/// no pipeline stage may subscribe to it.
pub fn sim_world(ns: &str) -> String {
    format!("pepper/{ns}/sim/world")
}

/// Heartbeats of one stage (an event service with a deadline) and its payload twin.
pub fn heartbeat(ns: &str, stage: StageId) -> String {
    format!("pepper/{ns}/heartbeat/{}", stage.name())
}

/// Statistics of one stage, once a second.
pub fn stats(ns: &str, stage: StageId) -> String {
    format!("pepper/{ns}/stats/{}", stage.name())
}

/// The supervisor's status (stage states, pids, restarts), twice a second.
pub fn supervisor_status(ns: &str) -> String {
    format!("pepper/{ns}/supervisor/status")
}

/// Namespaces become part of service names and file names: keep them to a safe alphabet.
pub fn validate_namespace(ns: &str) -> Result<(), String> {
    if ns.is_empty() || ns.len() > 32 {
        return Err("must be 1 to 32 characters".into());
    }
    if !ns
        .chars()
        .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
    {
        return Err("may contain only ASCII letters, digits, '_' and '-'".into());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_distinct_and_namespaced() {
        let ns = "t1";
        let mut all = vec![
            frames(ns),
            detections(ns),
            tracks(ns),
            arm_state(ns),
            pick(ns),
            safety(ns),
            operator_control(ns),
            sim_world(ns),
        ];
        for s in StageId::ALL {
            all.push(heartbeat(ns, s));
            all.push(stats(ns, s));
        }
        let n = all.len();
        all.sort();
        all.dedup();
        assert_eq!(all.len(), n);
        assert!(all.iter().all(|s| s.starts_with("pepper/t1/")));
    }

    #[test]
    fn namespace_alphabet() {
        assert!(validate_namespace("sim").is_ok());
        assert!(validate_namespace("test-42_a").is_ok());
        assert!(validate_namespace("").is_err());
        assert!(validate_namespace("a/b").is_err());
        assert!(validate_namespace(&"x".repeat(33)).is_err());
    }
}
