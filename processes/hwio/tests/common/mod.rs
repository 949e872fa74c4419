//! Shared set-up: both emulators, the drivers connected to them over loopback and a pty.
#![allow(dead_code)]

use pepper_hwio::effector::{EffectorLink, LinkTimeouts};
use pepper_hwio::fr5::{Fr5, Fr5Settings};
use pepper_hwio::pick::{PickCycle, PickGeometry, PickSettings};
use pepper_sim::emulators::{
    Fr5Emulator, Fr5EmulatorConfig, HarvestJaws, HarvestPhysics, HarvestPhysicsConfig, InMemoryField,
    JawHook, Junction, Stm32Emulator, Stm32EmulatorConfig,
};
use std::sync::{Arc, Mutex};
use std::time::Duration;

pub const TIME_SCALE: f64 = 8.0;

pub struct Rig {
    pub fr5_emu: Fr5Emulator,
    pub board: Stm32Emulator,
    pub physics: Arc<Mutex<HarvestPhysics>>,
    pub arm: Fr5,
    pub gripper: EffectorLink<Box<dyn serialport::SerialPort>>,
    pub cycle: PickCycle,
}

pub fn field() -> Vec<Junction> {
    vec![
        Junction {
            fruit_id: 11,
            position_base_mm: [150.0, 600.0, 400.0],
            occlusion: 0,
            harvested: false,
        },
        Junction {
            fruit_id: 12,
            position_base_mm: [320.0, 650.0, 300.0],
            occlusion: 0,
            harvested: false,
        },
    ]
}

pub fn lucky() -> HarvestPhysicsConfig {
    HarvestPhysicsConfig {
        push_probability: [0.0; 4],
        damage_probability: [0.0; 4],
        ..Default::default()
    }
}

pub fn rig_with(time_scale: f64, physics_cfg: HarvestPhysicsConfig, junctions: Vec<Junction>) -> Rig {
    let cfg = pepper_config::Config::default();
    let fr5_emu = Fr5Emulator::start(Fr5EmulatorConfig {
        time_scale,
        initial_pose: cfg.arm.initial_pose,
        ..Default::default()
    })
    .expect("start the FR5 emulator");
    let physics = Arc::new(Mutex::new(HarvestPhysics::new(
        HarvestPhysicsConfig {
            basket_center_mm: cfg.arm.basket_center_mm,
            ..physics_cfg
        },
        Box::new(InMemoryField::new(junctions)),
    )));
    let pose = fr5_emu.pose_handle();
    let hook: Arc<dyn JawHook> = Arc::new(HarvestJaws::new(physics.clone(), move || pose.base_T_tool()));
    let board = Stm32Emulator::start(
        Stm32EmulatorConfig {
            time_scale,
            ..Default::default()
        },
        Some(hook),
    )
    .expect("start the STM32 emulator");
    let arm = Fr5::new(&Fr5Settings {
        host: "127.0.0.1".into(),
        rpc_port: fr5_emu.rpc_addr().port(),
        state_port: fr5_emu.state_addr().port(),
        call_timeout: Duration::from_secs(5),
        stream_stale: Duration::from_millis(1500),
    });
    assert!(
        arm.stream().wait_fresh(Duration::from_secs(10)),
        "state stream never became fresh"
    );
    let device = board.device_path().to_string_lossy().to_string();
    let gripper = EffectorLink::open_serial(
        &device,
        115_200,
        LinkTimeouts {
            reply: Duration::from_secs(3),
            actuation: Duration::from_secs(10),
            heartbeat: Duration::from_millis(250),
        },
        50.0,
    )
    .expect("open the pty as a serial port");
    let mut settings = PickSettings::from_config(&cfg);
    settings.time_scale = time_scale;
    // Generous on a loaded machine: the emulator's clock is wall time.
    settings.motion_timeout = Duration::from_secs(120);
    let cycle = PickCycle::new(PickGeometry::from_config(&cfg.arm), settings);
    Rig {
        fr5_emu,
        board,
        physics,
        arm,
        gripper,
        cycle,
    }
}

pub fn rig() -> Rig {
    rig_with(TIME_SCALE, lucky(), field())
}
