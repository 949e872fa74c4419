//! The arm's motion model: joint and linear paths with speed and acceleration limits, the
//! motion queue, and stopping within the deceleration.

use super::*;

#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum PathKind {
    Joint {
        from: Joints6,
        to: Joints6,
    },
    Linear {
        from: Isometry3<f64>,
        to: Isometry3<f64>,
        seed_to: Joints6,
    },
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Motion {
    pub(super) path: PathKind,
    /// Path length in path units (deg for joint moves, mm for linear moves).
    pub(super) length: f64,
    pub(super) v_max: f64,
    pub(super) acc: f64,
    pub(super) s: f64,
    pub(super) v: f64,
    pub(super) stopping: bool,
}

pub(super) fn motion_loop(sh: Arc<Shared>) {
    let tick = Duration::from_millis(4);
    let mut last = Instant::now();
    while !sh.stop.load(Ordering::SeqCst) {
        std::thread::sleep(tick);
        let now = Instant::now();
        let dt = (now - last).as_secs_f64() * sh.cfg.time_scale;
        last = now;
        let mut s = sh.lock();
        step(&mut s, dt, &sh.cfg);
    }
}

pub(super) fn path_pose(m: &Motion, seed: &Joints6, tool: &Tool) -> Option<Joints6> {
    let u = if m.length > 0.0 {
        (m.s / m.length).clamp(0.0, 1.0)
    } else {
        1.0
    };
    match m.path {
        PathKind::Joint { from, to } => {
            let mut q = [0.0; 6];
            for i in 0..6 {
                q[i] = from[i] + u * (to[i] - from[i]);
            }
            Some(q)
        }
        PathKind::Linear { from, to, seed_to } => {
            let p = from.translation.vector.lerp(&to.translation.vector, u);
            let r = from.rotation.slerp(&to.rotation, u);
            let iso = Isometry3::from_parts(p.into(), r);
            let seed = if u >= 1.0 { seed_to } else { *seed };
            kinematics::inverse_iso(&tool.flange_of(&iso), &seed)
        }
    }
}

pub(super) fn step(s: &mut State, dt: f64, cfg: &Fr5EmulatorConfig) {
    if s.motion.is_none() {
        s.motion = s.queue.pop_front();
    }
    let Some(mut m) = s.motion else { return };
    // Integrate the 1-D profile in small substeps; solve IK once at the end.
    let sub = 0.002;
    let mut left = dt;
    let mut finished = false;
    while left > 0.0 {
        let h = left.min(sub);
        left -= h;
        let remaining = m.length - m.s;
        if m.stopping {
            m.v = (m.v - m.acc * cfg.stop_decel_factor * h).max(0.0);
            if m.v <= 0.0 {
                finished = true;
                break;
            }
        } else {
            let v_brake = (2.0 * m.acc * remaining.max(0.0)).sqrt();
            let v_target = m.v_max.min(v_brake);
            m.v = if m.v < v_target {
                (m.v + m.acc * h).min(v_target)
            } else {
                v_target
            };
        }
        let ds = m.v * h;
        if !m.stopping && (remaining <= ds || remaining <= 1e-9) {
            m.s = m.length;
            finished = true;
            break;
        }
        m.s = (m.s + ds).min(m.length);
        if m.s >= m.length {
            finished = true;
            break;
        }
    }
    match path_pose(&m, &s.joints, &cfg.tool) {
        Some(q) if kinematics::within_limits(&q) => s.joints = q,
        _ => {
            s.error = FAULT_PATH_UNREACHABLE;
            s.motion = None;
            s.queue.clear();
            return;
        }
    }
    if finished {
        if m.stopping {
            if let Some(start) = s.stop_started_at_s.take() {
                s.stop_distances.push(m.s - start);
            }
            s.queue.clear();
        }
        s.motion = None;
    } else {
        s.motion = Some(m);
    }
}

pub(super) fn speed_scale(s: &State, vel: f64) -> f64 {
    (vel.clamp(0.0, 100.0) / 100.0) * (s.speed_percent.clamp(0.0, 100.0) / 100.0)
}

pub(super) fn queue_joint_move(s: &mut State, cfg: &Fr5EmulatorConfig, to: Joints6, vel: f64) -> i32 {
    if !kinematics::within_limits(&to) {
        s.error = FAULT_SOFT_LIMIT;
        return 0;
    }
    let from = s
        .queue
        .back()
        .map(end_joints)
        .unwrap_or_else(|| s.motion.as_ref().map(end_joints).unwrap_or(s.joints));
    let length = (0..6).map(|i| (to[i] - from[i]).abs()).fold(0.0, f64::max);
    let k = speed_scale(s, vel);
    s.queue.push_back(Motion {
        path: PathKind::Joint { from, to },
        length,
        v_max: cfg.max_joint_speed_deg_s * k,
        acc: cfg.joint_acc_deg_s2 * k.sqrt(),
        s: 0.0,
        v: 0.0,
        stopping: false,
    });
    0
}

pub(super) fn end_joints(m: &Motion) -> Joints6 {
    match m.path {
        PathKind::Joint { to, .. } => to,
        PathKind::Linear { seed_to, .. } => seed_to,
    }
}

pub(super) fn queue_linear_move(s: &mut State, cfg: &Fr5EmulatorConfig, m: &MoveL) -> i32 {
    let from_j = s
        .queue
        .back()
        .map(end_joints)
        .unwrap_or_else(|| s.motion.as_ref().map(end_joints).unwrap_or(s.joints));
    let Some(to_j) = cfg.tool.inverse(&m.desc_pos, &m.joint_pos) else {
        return pepper_hwio::fr5::ERR_IK_UNREACHABLE;
    };
    let from = cfg.tool.tcp_iso(&from_j);
    let to = kinematics::pose_to_iso(&m.desc_pos);
    let dist = (to.translation.vector - from.translation.vector).norm();
    // Pure reorientation still takes time: 200 mm per radian.
    let rot = (to.rotation * from.rotation.inverse()).angle() * 200.0;
    let k = speed_scale(s, m.vel);
    s.queue.push_back(Motion {
        path: PathKind::Linear {
            from,
            to,
            seed_to: to_j,
        },
        length: dist.max(rot),
        v_max: cfg.max_linear_speed_mm_s * k,
        acc: cfg.linear_acc_mm_s2 * k.sqrt(),
        s: 0.0,
        v: 0.0,
        stopping: false,
    });
    0
}
