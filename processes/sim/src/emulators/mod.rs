//! Wire-level emulators of the robot's hardware, for the drivers in pepper-hwio to run
//! against unchanged: the FR5 controller on loopback TCP, the STM32 end-effector board on a
//! pseudo-terminal, and the harvest physics that decides what a close does to the plant.

pub mod fr5;
pub mod harvest;
pub mod ports;
pub mod rig;
pub mod stm32;

/// The FR5 model the controller emulator moves (its own crate: planning plans with the same one).
pub use pepper_kinematics as kinematics;

pub use fr5::{Fr5Emulator, Fr5EmulatorConfig, Fr5PoseHandle, RecordedCommand};
pub use harvest::{
    DropCause, FieldModel, HarvestJaws, HarvestPhysics, HarvestPhysicsConfig, InMemoryField, Junction,
    PhysicsEvent, PickStage,
};
pub use ports::free_loopback_port;
pub use rig::{EmulatorRig, RigError};
pub use stm32::{JawHook, Stm32Emulator, Stm32EmulatorConfig, Stm32Faults};
