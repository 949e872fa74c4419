//! Both emulators started from the config, for a process (`pepper-sim`) or a test: the FR5
//! controller on loopback at `arm.controller_host:arm.rpc_port/state_port`, the STM32 board
//! on a pseudo-terminal linked at `effector.device`, so that `pepper-hwio` runs on the same
//! config with no change. The jaws act on a [`FieldModel`] (the simulated world, or an
//! [`super::InMemoryField`] in tests) through the harvest physics.

use super::fr5::{EmulatorError, Fr5Emulator, Fr5EmulatorConfig, Fr5PoseHandle};
use super::harvest::{FieldModel, HarvestJaws, HarvestPhysics, HarvestPhysicsConfig};
use super::stm32::{JawHook, Stm32Emulator, Stm32EmulatorConfig, Stm32EmulatorError};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

#[derive(Debug, thiserror::Error)]
pub enum RigError {
    #[error("FR5 emulator: {0}")]
    Fr5(#[from] EmulatorError),
    #[error("STM32 emulator: {0}")]
    Stm32(#[from] Stm32EmulatorError),
    #[error(
        "arm.controller_host = {0:?}: the emulator serves loopback only (127.0.0.1, ::1, localhost), \
         never a network where a real controller may live"
    )]
    NotLoopback(String),
    #[error("effector.device {path}: {why}")]
    Link { path: PathBuf, why: String },
}

/// The running emulators. Dropping it stops both and removes the device link.
pub struct EmulatorRig {
    pub fr5: Fr5Emulator,
    pub board: Stm32Emulator,
    pub physics: Arc<Mutex<HarvestPhysics>>,
    link: Option<PathBuf>,
}

/// Points `link` at `target`, replacing an older link atomically; refuses to replace
/// anything that is not a symlink (a real `/dev/ttyACM0`, a file).
fn place_link(link: &Path, target: &Path) -> Result<(), RigError> {
    let fail = |why: String| RigError::Link {
        path: link.to_path_buf(),
        why,
    };
    match std::fs::symlink_metadata(link) {
        Ok(m) if !m.file_type().is_symlink() => {
            return Err(fail("exists and is not a symlink; not replacing it".into()));
        }
        _ => {}
    }
    if let Some(dir) = link.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| fail(format!("create {}: {e}", dir.display())))?;
    }
    let mut tmp = link.as_os_str().to_owned();
    tmp.push(format!(".tmp{}", std::process::id()));
    let tmp = PathBuf::from(tmp);
    let _ = std::fs::remove_file(&tmp);
    std::os::unix::fs::symlink(target, &tmp).map_err(|e| fail(format!("symlink: {e}")))?;
    std::fs::rename(&tmp, link).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        fail(format!("rename: {e}"))
    })
}

impl EmulatorRig {
    /// Starts both emulators from the config with its harvest physics (`sim.contact`, basket at
    /// `arm.basket_center_mm`). The rig applies the physics at the jaws' close and release; the
    /// sweep along the arm's motions runs in pepper-sim's loop ([`HarvestPhysics::sweep`]).
    pub fn start(cfg: &pepper_config::Config, field: Box<dyn FieldModel>) -> Result<Self, RigError> {
        Self::start_with(cfg, field, HarvestPhysicsConfig::from_config(cfg))
    }

    /// Like [`EmulatorRig::start`] with explicit physics. Port 0 in `arm.rpc_port` /
    /// `arm.state_port` takes any free port (tests; read them back with `rpc_addr`).
    pub fn start_with(
        cfg: &pepper_config::Config,
        field: Box<dyn FieldModel>,
        physics: HarvestPhysicsConfig,
    ) -> Result<Self, RigError> {
        if !cfg.arm.controller_is_loopback() {
            return Err(RigError::NotLoopback(cfg.arm.controller_host.clone()));
        }
        let fr5 = Fr5Emulator::start(Fr5EmulatorConfig {
            host: cfg.arm.controller_host.clone(),
            rpc_port: cfg.arm.rpc_port,
            state_port: cfg.arm.state_port,
            time_scale: cfg.sim.time_scale,
            initial_pose: cfg.arm.initial_pose,
            tool: super::kinematics::Tool::new(cfg.arm.tcp_in_flange_mm),
            ..Default::default()
        })?;
        let physics = Arc::new(Mutex::new(HarvestPhysics::new(physics, field)));
        let pose = fr5.pose_handle();
        let hook: Arc<dyn JawHook> = Arc::new(HarvestJaws::new(physics.clone(), move || pose.base_T_tool()));
        let board = Stm32Emulator::start(
            Stm32EmulatorConfig {
                time_scale: cfg.sim.time_scale,
                max_width_mm: cfg.effector.max_width_mm,
                ..Default::default()
            },
            Some(hook),
        )?;
        let link = PathBuf::from(&cfg.effector.device);
        place_link(&link, board.device_path())?;
        log::info!(
            "emulators up: FR5 controller {} (state {}), STM32 board {} -> {}",
            fr5.rpc_addr(),
            fr5.state_addr(),
            link.display(),
            board.device_path().display()
        );
        Ok(Self {
            fr5,
            board,
            physics,
            link: Some(link),
        })
    }

    /// The true tool pose, for the renderer (the eye-in-hand camera moves with it).
    pub fn pose_handle(&self) -> Fr5PoseHandle {
        self.fr5.pose_handle()
    }

    /// The stable path the driver opens (`effector.device`).
    pub fn device_link(&self) -> Option<&Path> {
        self.link.as_deref()
    }
}

impl Drop for EmulatorRig {
    fn drop(&mut self) {
        // Only our own link: a newer emulator may have taken the path over.
        if let Some(link) = self.link.take() {
            if std::fs::read_link(&link).is_ok_and(|t| t == self.board.device_path()) {
                let _ = std::fs::remove_file(&link);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::emulators::{InMemoryField, Junction};

    fn config(device: &Path) -> pepper_config::Config {
        let mut c = pepper_config::Config::default();
        c.arm.controller_host = "127.0.0.1".into();
        c.arm.rpc_port = 0;
        c.arm.state_port = 0;
        c.effector.device = device.to_string_lossy().into();
        c.sim.time_scale = 10.0;
        c
    }

    fn field() -> Box<dyn FieldModel> {
        Box::new(InMemoryField::new(vec![Junction {
            fruit_id: 1,
            position_base_mm: [150.0, 600.0, 400.0],
            occlusion: 0,
            harvested: false,
        }]))
    }

    #[test]
    fn starts_from_config_and_links_the_pty() {
        let dir = std::env::temp_dir().join(format!("pepper-rig-{}", std::process::id()));
        let link = dir.join("sub/effector");
        let rig = EmulatorRig::start(&config(&link), field()).expect("start");
        assert_eq!(std::fs::read_link(&link).unwrap(), rig.board.device_path());
        assert!(rig.fr5.rpc_addr().ip().is_loopback());
        // A second rig takes the link over; the first one's drop leaves it alone.
        let rig2 = EmulatorRig::start(&config(&link), field()).expect("start again");
        drop(rig);
        assert_eq!(std::fs::read_link(&link).unwrap(), rig2.board.device_path());
        drop(rig2);
        assert!(std::fs::symlink_metadata(&link).is_err(), "link removed");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn refuses_networks_and_real_devices() {
        let dir = std::env::temp_dir().join(format!("pepper-rig2-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut c = config(&dir.join("x"));
        c.arm.controller_host = "192.168.58.2".into();
        assert!(matches!(
            EmulatorRig::start(&c, field()),
            Err(RigError::NotLoopback(_))
        ));
        let file = dir.join("a-real-file");
        std::fs::write(&file, b"keep me").unwrap();
        assert!(matches!(
            EmulatorRig::start(&config(&file), field()),
            Err(RigError::Link { .. })
        ));
        assert_eq!(std::fs::read(&file).unwrap(), b"keep me");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
