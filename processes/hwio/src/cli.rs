//! Bring-up commands: `pepper effector ...` and `pepper arm ...`, on the same libraries the
//! pick cycle uses (`pepper` parses [`EffectorArgs`]/[`ArmArgs`] and calls [`run`]).

use crate::effector::EffectorLink;
use crate::fr5::{Fr5, Fr5Settings, IkKind, MotionEnd, MoveJ, MoveL, RobotMode};
use crate::pick::PickGeometry;
use anyhow::{bail, Context};
use std::sync::atomic::AtomicBool;
use std::time::Duration;

#[derive(Debug, Clone, clap::Args)]
pub struct EffectorArgs {
    /// Configuration file (effector.*).
    #[arg(long, default_value = pepper_config::DEFAULT_CONFIG_PATH)]
    pub config: std::path::PathBuf,
    /// Serial device of the board (default: effector.device).
    #[arg(long)]
    pub device: Option<String>,
    /// Baud rate (default: effector.baud).
    #[arg(long)]
    pub baud: Option<u32>,
    #[command(subcommand)]
    pub command: EffectorCommand,
}

#[derive(Debug, Clone, PartialEq, clap::Subcommand)]
pub enum EffectorCommand {
    /// Width, state and fault of the board.
    Status,
    /// Open the jaws to a width in mm.
    Open { width_mm: f64 },
    /// Close (cut and grip).
    Close,
    /// Open to drop what the jaws hold.
    Release,
    /// Stop the actuator where it is.
    Stop,
    /// Round trip to the board.
    Ping,
    /// Clear a latched board fault.
    Reset,
}

#[derive(Debug, Clone, clap::Args)]
pub struct ArmArgs {
    /// Configuration file (arm.*).
    #[arg(long, default_value = pepper_config::DEFAULT_CONFIG_PATH)]
    pub config: std::path::PathBuf,
    /// Controller address (default: arm.controller_host).
    #[arg(long)]
    pub host: Option<String>,
    #[arg(long)]
    pub rpc_port: Option<u16>,
    #[arg(long)]
    pub state_port: Option<u16>,
    #[command(subcommand)]
    pub command: ArmCommand,
}

#[derive(Debug, Clone, PartialEq, clap::Subcommand)]
pub enum ArmCommand {
    /// Fault code, TCP pose, joints, motion state and stream health.
    Status,
    /// Move to the initial pose at the recovery speed.
    Home,
    /// StopMotion.
    Stop,
    /// ResetAllError (clears a latched fault; not its cause).
    Reset,
    /// Move the tool to x y z (mm) [rx ry rz (deg)] in the base frame, checked against the
    /// workspace box and the controller's IK first.
    #[command(allow_negative_numbers = true)]
    Move {
        x: f64,
        y: f64,
        z: f64,
        /// Orientation (default: arm.picking_orientation_deg).
        #[arg(num_args = 0..=3)]
        orientation: Vec<f64>,
        /// A straight line (MoveL) instead of a joint move (MoveJ).
        #[arg(long)]
        linear: bool,
        /// Speed override in percent.
        #[arg(long, default_value_t = 10.0)]
        speed: f64,
    },
}

/// Either bring-up command: loads the config (exit status 2 on a bad one, before touching a
/// device) and runs it; errors print and exit 1.
pub fn run(command: Result<&EffectorArgs, &ArmArgs>) -> std::process::ExitCode {
    let path = match command {
        Ok(e) => &e.config,
        Err(a) => &a.config,
    };
    let cfg = match pepper_config::load(path) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("{e}");
            return std::process::ExitCode::from(2);
        }
    };
    let r = match command {
        Ok(e) => run_effector(e, &cfg),
        Err(a) => run_arm(a, &cfg),
    };
    match r {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("{e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

pub fn run_effector(args: &EffectorArgs, cfg: &pepper_config::Config) -> anyhow::Result<()> {
    let mut ec = cfg.effector.clone();
    if let Some(d) = &args.device {
        ec.device = d.clone();
    }
    if let Some(b) = args.baud {
        ec.baud = b;
    }
    let mut link = EffectorLink::open_from_config(&ec)?;
    match &args.command {
        EffectorCommand::Status => {
            let s = link.status()?;
            println!(
                "width {:.1} mm, state {}, fault {}",
                s.width_mm,
                s.state.as_str(),
                s.fault
            );
        }
        EffectorCommand::Open { width_mm } => println!("open: {:.1} mm", link.open(*width_mm, None)?),
        EffectorCommand::Close => {
            let r = link.close(None)?;
            println!(
                "closed at {:.1} mm, {}",
                r.width_mm,
                if r.gripped { "gripping" } else { "empty" }
            );
        }
        EffectorCommand::Release => println!("released: {:.1} mm", link.release(None)?),
        EffectorCommand::Stop => println!("stopped at {:.1} mm", link.stop()?),
        EffectorCommand::Ping => println!("pong: board up {} ms", link.ping()?),
        EffectorCommand::Reset => {
            link.reset()?;
            println!("reset");
        }
    }
    let s = link.stats();
    if s.bad_checksum + s.garbage + s.unknown + s.out_of_order > 0 {
        eprintln!("link rejected input: {s:?}");
    }
    Ok(())
}

fn connect(args: &ArmArgs, cfg: &pepper_config::Config) -> Fr5 {
    let mut s = Fr5Settings::from_config(&cfg.arm);
    if let Some(h) = &args.host {
        s.host = h.clone();
    }
    if let Some(p) = args.rpc_port {
        s.rpc_port = p;
    }
    if let Some(p) = args.state_port {
        s.state_port = p;
    }
    Fr5::new(&s)
}

fn wait(arm: &mut Fr5, cfg: &pepper_config::Config) -> anyhow::Result<()> {
    let never = AtomicBool::new(false);
    match arm.wait_motion_done(Duration::from_millis(cfg.arm.motion_timeout_ms), &never)? {
        MotionEnd::Done => Ok(()),
        MotionEnd::Aborted => bail!("motion aborted"),
    }
}

pub fn run_arm(args: &ArmArgs, cfg: &pepper_config::Config) -> anyhow::Result<()> {
    let mut arm = connect(args, cfg);
    // The stream serves one client: right after another session, the controller may still
    // hold the old connection, and the reader re-dials after 2 s of silence.
    let stream_wait = Duration::from_millis(cfg.arm.stream_stale_ms) + Duration::from_secs(6);
    match &args.command {
        ArmCommand::Status => {
            let (main, sub) = arm.get_robot_error_code()?;
            println!("fault: main {main} sub {sub}");
            match arm.get_actual_tcp_pose(1) {
                Ok(p) => println!("tcp: {p:?}"),
                Err(e) => println!("tcp: {e}"),
            }
            match arm.get_actual_joint_pos_degree(1) {
                Ok(j) => println!("joints deg: {j:?}"),
                Err(e) => println!("joints: {e}"),
            }
            println!("motion done: {}", arm.get_robot_motion_done()?);
            let fresh = arm.stream().wait_fresh(stream_wait);
            println!(
                "state stream: {}, {:?}",
                if fresh { "fresh" } else { "STALE" },
                arm.stream_stats()
            );
        }
        ArmCommand::Stop => {
            arm.stop_motion()?;
            println!("stopped");
        }
        ArmCommand::Reset => {
            arm.reset_all_error()?;
            println!("errors reset; fault now {:?}", arm.get_robot_error_code()?);
        }
        ArmCommand::Home | ArmCommand::Move { .. } => {
            let geom = PickGeometry::from_config(&cfg.arm);
            let (pose, linear, speed) = match &args.command {
                ArmCommand::Move {
                    x,
                    y,
                    z,
                    orientation,
                    linear,
                    speed,
                } => {
                    let o = match orientation.as_slice() {
                        [] => cfg.arm.picking_orientation_deg,
                        [a, b, c] => [*a, *b, *c],
                        _ => bail!("give all three of rx ry rz, or none"),
                    };
                    ([*x, *y, *z, o[0], o[1], o[2]], *linear, *speed)
                }
                _ => (cfg.arm.initial_pose, false, cfg.arm.recovery_speed_percent),
            };
            if !geom.inside(&pose[..3]) {
                bail!(
                    "({:.1}, {:.1}, {:.1}) mm is outside the workspace box {:?}..{:?}; not moving",
                    pose[0],
                    pose[1],
                    pose[2],
                    cfg.arm.workspace_min_mm,
                    cfg.arm.workspace_max_mm
                );
            }
            if !(speed > 0.0 && speed <= 100.0) {
                bail!("speed {speed} outside (0, 100]");
            }
            let joints = arm
                .get_inverse_kin(IkKind::Absolute, &pose, -1)
                .context("the target has no IK solution; not moving")?;
            if !arm.stream().wait_fresh(stream_wait) {
                bail!("the state stream is stale; not moving");
            }
            arm.robot_enable(true)?;
            arm.mode(RobotMode::Automatic)?;
            arm.set_speed(speed.round().clamp(1.0, 100.0) as i32)?;
            if linear {
                arm.move_l(&MoveL::new(joints, pose, 100.0))?;
            } else {
                arm.move_j(&MoveJ::new(joints, pose, 100.0))?;
            }
            wait(&mut arm, cfg)?;
            println!("at {:?}", arm.get_actual_tcp_pose(1)?);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Top {
        #[command(subcommand)]
        cmd: Sub,
    }

    #[derive(clap::Subcommand)]
    enum Sub {
        Effector(EffectorArgs),
        Arm(ArmArgs),
    }

    #[test]
    fn parses_the_bring_up_commands() {
        let t = Top::try_parse_from(["pepper", "effector", "--device", "/dev/pts/3", "open", "25"]).unwrap();
        match t.cmd {
            Sub::Effector(a) => {
                assert_eq!(a.device.as_deref(), Some("/dev/pts/3"));
                assert_eq!(a.command, EffectorCommand::Open { width_mm: 25.0 });
            }
            Sub::Arm(_) => panic!(),
        }
        let t = Top::try_parse_from([
            "pepper", "arm", "move", "150", "-20.5", "400", "-90", "0", "0", "--linear",
        ])
        .unwrap();
        match t.cmd {
            Sub::Arm(a) => assert_eq!(
                a.command,
                ArmCommand::Move {
                    x: 150.0,
                    y: -20.5,
                    z: 400.0,
                    orientation: vec![-90.0, 0.0, 0.0],
                    linear: true,
                    speed: 10.0
                }
            ),
            Sub::Effector(_) => panic!(),
        }
        for bad in [
            vec!["pepper", "effector", "open"],
            vec!["pepper", "effector", "open", "wide"],
            vec!["pepper", "arm", "move", "1", "2"],
            vec!["pepper", "arm", "dance"],
        ] {
            assert!(Top::try_parse_from(bad.clone()).is_err(), "{bad:?}");
        }
    }
}
