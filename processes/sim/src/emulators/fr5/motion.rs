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
    /// Blend radius (path units, MoveL `blendR`): with a next motion queued, this one ends this
    /// far before its target and the next starts from there, cutting the corner. The profile
    /// still comes to rest at the handover (a real controller keeps its speed through an arc):
    /// a coarse model, not the controller's blend.
    pub(super) blend: f64,
}

/// A queued motion starts where the arm is: after a blend that is short of the last target.
fn starting_from(mut m: Motion, joints: Joints6, tool: &Tool) -> Motion {
    match m.path {
        PathKind::Joint { to, .. } => {
            m.path = PathKind::Joint { from: joints, to };
            m.length = joint_length(&joints, &to);
        }
        PathKind::Linear { to, seed_to, .. } => {
            // The TCP, as `to` is: the flange here made every queued MoveL start with a
            // jump of the tool length (and a path IK fault near the canopy).
            let from = tool.tcp_iso(&joints);
            m.path = PathKind::Linear { from, to, seed_to };
            m.length = linear_length(&from, &to);
        }
    }
    m
}

/// A joint move's length: its largest joint travel, deg.
fn joint_length(from: &Joints6, to: &Joints6) -> f64 {
    (0..6).map(|i| (to[i] - from[i]).abs()).fold(0.0, f64::max)
}

/// A linear move's length, mm; pure reorientation still takes time: 200 mm per radian.
fn linear_length(from: &Isometry3<f64>, to: &Isometry3<f64>) -> f64 {
    let dist = (to.translation.vector - from.translation.vector).norm();
    let rot = (to.rotation * from.rotation.inverse()).angle() * 200.0;
    dist.max(rot)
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
        let joints = s.joints;
        s.motion = s.queue.pop_front().map(|m| starting_from(m, joints, &cfg.tool));
    }
    let Some(mut m) = s.motion else { return };
    // The end of this motion's profile: short of its target when it blends into the next.
    let blend = if !m.stopping && !s.queue.is_empty() {
        m.blend.clamp(0.0, m.length)
    } else {
        0.0
    };
    // Integrate the 1-D profile in small substeps; solve IK once at the end.
    let sub = 0.002;
    let mut left = dt;
    let mut finished = false;
    while left > 0.0 {
        let h = left.min(sub);
        left -= h;
        let remaining = m.length - blend - m.s;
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
            m.s = m.length - blend;
            finished = true;
            break;
        }
        m.s = (m.s + ds).min(m.length);
        if m.s >= m.length - blend {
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
    let length = joint_length(&from, &to);
    let k = speed_scale(s, vel);
    s.queue.push_back(Motion {
        path: PathKind::Joint { from, to },
        length,
        v_max: cfg.max_joint_speed_deg_s * k,
        acc: cfg.joint_acc_deg_s2 * k.sqrt(),
        s: 0.0,
        v: 0.0,
        stopping: false,
        blend: 0.0,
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
    let k = speed_scale(s, m.vel);
    s.queue.push_back(Motion {
        path: PathKind::Linear {
            from,
            to,
            seed_to: to_j,
        },
        length: linear_length(&from, &to),
        v_max: cfg.max_linear_speed_mm_s * k,
        acc: cfg.linear_acc_mm_s2 * k.sqrt(),
        s: 0.0,
        v: 0.0,
        stopping: false,
        blend: m.blend_r.max(0.0),
    });
    0
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state_at(pose: &Pose6) -> State {
        let tool = Fr5EmulatorConfig::default().tool;
        let joints = tool
            .inverse(pose, &[0.0, -90.0, 90.0, -90.0, -90.0, 0.0])
            .expect("reachable");
        State::at(joints, true, 50.0)
    }

    fn linear(s: &State, to: Pose6, blend_mm: f64) -> MoveL {
        let mut m = MoveL::new(s.joints, to, 100.0);
        m.blend_r = blend_mm;
        m
    }

    /// The TCP (the default config's tool), as on the wire.
    fn at(s: &State) -> [f64; 3] {
        let p = Fr5EmulatorConfig::default().tool.tcp_pose(&s.joints);
        [p[0], p[1], p[2]]
    }

    fn dist(a: &[f64; 3], b: &[f64]) -> f64 {
        ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
    }

    /// Runs the queue out in 4 ms steps: the TCP positions on the way.
    fn run(s: &mut State, cfg: &Fr5EmulatorConfig) -> Vec<[f64; 3]> {
        let mut path = vec![at(s)];
        for _ in 0..10_000 {
            step(s, 0.004, cfg);
            path.push(at(s));
            if s.motion.is_none() && s.queue.is_empty() {
                return path;
            }
        }
        panic!("the motion never ended");
    }

    #[test]
    fn a_blended_move_hands_over_short_of_its_target_and_the_next_starts_where_the_arm_is() {
        let cfg = Fr5EmulatorConfig::default();
        let start = [200.0, 300.0, 450.0, -90.0, 0.0, 0.0];
        let corner = [200.0, 300.0, 350.0, -90.0, 0.0, 0.0];
        let end = [300.0, 300.0, 350.0, -90.0, 0.0, 0.0];
        for next_joint in [false, true] {
            let mut s = state_at(&start);
            let m = linear(&s, corner, 40.0);
            assert_eq!(queue_linear_move(&mut s, &cfg, &m), 0);
            if next_joint {
                let to = cfg.tool.inverse(&end, &s.joints).expect("reachable");
                assert_eq!(queue_joint_move(&mut s, &cfg, to, 100.0), 0);
            } else {
                let m = linear(&s, end, 0.0);
                assert_eq!(queue_linear_move(&mut s, &cfg, &m), 0);
            }
            let path = run(&mut s, &cfg);
            assert_eq!(s.error, (0, 0));
            // Continuous from where the TCP stood: no step longer than a 4 ms tick allows.
            let longest = path.windows(2).map(|w| dist(&w[0], &w[1])).fold(0.0, f64::max);
            assert!(longest < 5.0, "a jump of {longest} mm");
            // The corner is cut: the straight leg ends 40 mm short of it, and the next one cuts
            // across (a straight one passes 37 mm from it).
            let nearest = path
                .iter()
                .map(|p| dist(p, &corner))
                .fold(f64::INFINITY, f64::min);
            assert!(
                nearest > 30.0 && nearest < 41.0,
                "joint next {next_joint}: {nearest:.1} mm"
            );
            assert!(
                dist(path.last().expect("a path"), &end) < 0.1,
                "{:?}",
                path.last()
            );
            // No jump at the handover: every 4 ms step is within the speed limit (500 mm/s at
            // 50 %, with slack for the joint move's TCP speed).
            let hop = path.windows(2).map(|w| dist(&w[0], &w[1])).fold(0.0, f64::max);
            assert!(hop < 8.0, "joint next {next_joint}: a {hop:.1} mm step");
        }
        // Nothing queued after it: the same move goes all the way.
        let mut s = state_at(&start);
        let m = linear(&s, corner, 40.0);
        assert_eq!(queue_linear_move(&mut s, &cfg, &m), 0);
        let path = run(&mut s, &cfg);
        assert!(dist(path.last().expect("a path"), &corner) < 0.1);
    }
}
