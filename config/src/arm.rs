use crate::Validator;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// The Fairino FR5 and the pick cycle geometry (paper 2.6, Figure 14-15).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ArmConfig {
    /// Controller address (factory default 192.168.58.2).
    pub controller_host: String,
    /// XML-RPC command port.
    pub rpc_port: u16,
    /// Real-time state stream port.
    pub state_port: u16,
    /// Timeout of one XML-RPC call.
    pub call_timeout_ms: u64,
    /// A state stream older than this blocks motion commands.
    pub stream_stale_ms: u64,
    /// Safe workspace box in the base frame, mm: no target or waypoint outside it is sent.
    pub workspace_min_mm: [f64; 3],
    pub workspace_max_mm: [f64; 3],
    /// The initial (observation) pose: x, y, z mm, rx, ry, rz deg in the base frame.
    pub initial_pose: [f64; 6],
    /// The tool centre point (the middle of the jaws, where a target is gripped) in the flange
    /// frame, mm: the end-effector's length along the flange axis. On the robot this is the
    /// controller's tool coordinate system, set on the pendant after the TCP calibration (paper
    /// 2.5), and every pose hwio sends or reads is a TCP pose; the FR5 emulator and the
    /// simulated field's layout use it (docs/sim.md, "The end-effector").
    pub tcp_in_flange_mm: [f64; 3],
    /// Tool orientation for picking and unloading: rx, ry, rz deg in the base frame (the
    /// tool +Z axis is the approach axis; the default points it along base +Y, at the plants).
    pub picking_orientation_deg: [f64; 3],
    /// Approach point P relative to the target, in the tool frame at the picking orientation
    /// (paper: Z -100 mm along the approach axis, Y -20 mm).
    pub approach_offset_mm: [f64; 3],
    /// Longest a single move may take before the arm is stopped and the pick aborted.
    pub motion_timeout_ms: u64,
    /// Basket centre in the base frame, mm.
    pub basket_center_mm: [f64; 3],
    /// The unload point is this far above the basket centre (paper: 15 cm).
    pub unload_height_above_basket_mm: f64,
    /// The release point is chosen on the way home: the point of the disc of this radius around
    /// the basket's vertical axis (at the unload height) with the shortest path from P to it and
    /// on to the initial pose; 0 releases above the centre only, mm. Keep it inside the rim, and
    /// out of the arm's inner limit: around the default basket 60 mm already puts the release
    /// where the wrist would sit inside the base column.
    pub unload_radius_mm: f64,
    /// Corner smoothing: the retreat's MoveL blends into the next joint move within this radius
    /// of P (MoveL `blendR`), mm; 0 stops at P.
    pub retreat_blend_mm: f64,
    /// Open the jaws while moving to P instead of after arriving (P is clear of the plant).
    pub open_during_approach: bool,
    /// Speed override in percent for normal motion.
    pub speed_percent: f64,
    /// Speed override in percent when returning home after a fault.
    pub recovery_speed_percent: f64,
    /// hwio publishes the arm state (pose, phase, flags) at this rate.
    pub state_publish_hz: f64,
    /// The controller (commands or state stream) or the end-effector board unreachable for
    /// this long is a lost link: hwio goes to the safe state and exits non-zero.
    pub link_loss_ms: u64,
    /// At start, hwio waits this long for the controller's state stream and the board's
    /// device to appear (the simulator builds its world first) before it gives up.
    pub connect_timeout_ms: u64,
    /// hwio's pick journal (docs/hwio.md): every pick's phases and end, fsynced, so that a
    /// pick's outcome survives any restart. Unset: `pick-journal.jsonl` beside
    /// `planning.harvest_log_path` (one directory holds all the robot's records, and a test's
    /// own log directory gets its own journal). Read through [`crate::Config::pick_journal_path`].
    pub pick_journal_path: Option<PathBuf>,
}

impl Default for ArmConfig {
    fn default() -> Self {
        Self {
            controller_host: "192.168.58.2".into(),
            rpc_port: 20003,
            state_port: 8083,
            call_timeout_ms: 2000,
            // The v3.8.5.1 stream pushes about 10 frames/s: 200 ms would flap on one late frame.
            stream_stale_ms: 500,
            // Covers the plants ahead (+Y) and the basket beside the arm, where the unload point is.
            workspace_min_mm: [-400.0, -200.0, 50.0],
            workspace_max_mm: [700.0, 900.0, 900.0],
            initial_pose: [200.0, 300.0, 450.0, -90.0, 0.0, 0.0],
            tcp_in_flange_mm: [0.0, 0.0, 185.0],
            picking_orientation_deg: [-90.0, 0.0, 0.0],
            approach_offset_mm: [0.0, -20.0, -100.0],
            motion_timeout_ms: 15_000,
            // Beside the initial pose, about as far from it as the plants: with it the emulated
            // cycle matches the paper's Figure 17 split (see docs/hwio.md).
            basket_center_mm: [-200.0, 280.0, 200.0],
            unload_height_above_basket_mm: 150.0,
            unload_radius_mm: 40.0,
            retreat_blend_mm: 40.0,
            open_during_approach: true,
            speed_percent: 50.0,
            recovery_speed_percent: 15.0,
            // Above the camera's 30 fps, so every frame finds a recent pose.
            state_publish_hz: 50.0,
            link_loss_ms: 3000,
            connect_timeout_ms: 30_000,
            pick_journal_path: None,
        }
    }
}

impl ArmConfig {
    /// Whether the controller is on this machine (`localhost` or a loopback address): only
    /// there can it be the emulator, which the simulator's truth comes from.
    pub fn controller_is_loopback(&self) -> bool {
        self.controller_host == "localhost"
            || self
                .controller_host
                .parse::<std::net::IpAddr>()
                .map(|a| a.is_loopback())
                .unwrap_or(false)
    }

    pub(crate) fn validate(&self, v: &mut Validator) {
        if self.controller_host.trim().is_empty() {
            v.fail("arm.controller_host", "must not be empty");
        }
        if self.rpc_port == 0 {
            v.fail("arm.rpc_port", "must be 1 to 65535");
        }
        if self.state_port == 0 {
            v.fail("arm.state_port", "must be 1 to 65535");
        }
        v.range_u64("arm.call_timeout_ms", self.call_timeout_ms, 10, 60_000);
        v.range_u64("arm.stream_stale_ms", self.stream_stale_ms, 10, 10_000);
        v.finite("arm.workspace_min_mm", &self.workspace_min_mm);
        v.finite("arm.workspace_max_mm", &self.workspace_max_mm);
        for i in 0..3 {
            if self.workspace_min_mm[i].partial_cmp(&self.workspace_max_mm[i])
                != Some(std::cmp::Ordering::Less)
            {
                v.fail(
                    "arm.workspace_max_mm",
                    &format!("each axis must exceed arm.workspace_min_mm (axis {i})"),
                );
            }
        }
        v.finite("arm.initial_pose", &self.initial_pose);
        let p = &self.initial_pose;
        let inside = (0..3).all(|i| p[i] >= self.workspace_min_mm[i] && p[i] <= self.workspace_max_mm[i]);
        if !inside {
            v.fail("arm.initial_pose", "position must lie inside the workspace box");
        }
        v.finite("arm.tcp_in_flange_mm", &self.tcp_in_flange_mm);
        let tool_len = self.tcp_in_flange_mm.iter().map(|x| x * x).sum::<f64>().sqrt();
        if tool_len > 500.0 {
            v.fail(
                "arm.tcp_in_flange_mm",
                "the TCP must lie within 500 mm of the flange",
            );
        }
        v.finite("arm.picking_orientation_deg", &self.picking_orientation_deg);
        v.finite("arm.approach_offset_mm", &self.approach_offset_mm);
        v.range_u64("arm.motion_timeout_ms", self.motion_timeout_ms, 100, 600_000);
        v.finite("arm.basket_center_mm", &self.basket_center_mm);
        v.range_f64(
            "arm.unload_height_above_basket_mm",
            self.unload_height_above_basket_mm,
            0.0,
            1000.0,
        );
        v.range_f64("arm.unload_radius_mm", self.unload_radius_mm, 0.0, 500.0);
        v.range_f64("arm.retreat_blend_mm", self.retreat_blend_mm, 0.0, 200.0);
        // The corner is cut this far before P: it must leave most of the straight retreat.
        let retreat_mm = self.approach_offset_mm.iter().map(|x| x * x).sum::<f64>().sqrt();
        if self.retreat_blend_mm > 0.5 * retreat_mm {
            v.fail(
                "arm.retreat_blend_mm",
                "must be at most half the retreat (|arm.approach_offset_mm|): the jaws leave the plant straight",
            );
        }
        v.range_f64_open_low("arm.speed_percent", self.speed_percent, 0.0, 100.0);
        v.range_f64_open_low(
            "arm.recovery_speed_percent",
            self.recovery_speed_percent,
            0.0,
            100.0,
        );
        v.range_f64("arm.state_publish_hz", self.state_publish_hz, 1.0, 500.0);
        v.range_u64("arm.link_loss_ms", self.link_loss_ms, 100, 600_000);
        v.range_u64("arm.connect_timeout_ms", self.connect_timeout_ms, 100, 600_000);
        if self
            .pick_journal_path
            .as_ref()
            .is_some_and(|p| p.as_os_str().is_empty())
        {
            v.fail("arm.pick_journal_path", "must name a file");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_loopback_hosts_count_as_loopback() {
        let at = |host: &str| ArmConfig {
            controller_host: host.into(),
            ..ArmConfig::default()
        };
        for host in ["localhost", "127.0.0.1", "127.0.0.2", "::1"] {
            assert!(at(host).controller_is_loopback(), "{host}");
        }
        for host in ["192.168.58.2", "0.0.0.0", "example.org", ""] {
            assert!(!at(host).controller_is_loopback(), "{host}");
        }
    }
}
