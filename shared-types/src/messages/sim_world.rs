//! The simulated world's ground truth, for the operator page and the evaluation.

use crate::{all_finite_f32, validate_transform, RejectReason, Transform4, FORMAT_VERSION};
use bytemuck::{Pod, Zeroable};
use iceoryx2::prelude::ZeroCopySend;

/// Most fruit a simulated field may hold (the harvested bitmask and offsets are sized by it).
pub const MAX_SIM_FRUIT: usize = 256;
/// Most plants a simulated field may hold.
pub const MAX_SIM_PLANTS: usize = 64;

/// Sim-world flag: the arm is moving (the camera frame is taken in motion).
pub const SIM_FLAG_ARM_IN_MOTION: u32 = 1 << 0;

/// The simulated world's state, pepper-sim -> capture's `sim` backend only (never read by the
/// pipeline: it holds the TRUE arm pose and which fruit are gone). Fruit ids are 1-based.
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct SimWorldState {
    pub format_version: u32,
    /// `SIM_FLAG_*` bits.
    pub flags: u32,
    /// Counts up with every state pepper-sim publishes.
    pub sequence: u64,
    /// The world clock (wind phase) when this state was published, ns since the world was made.
    pub world_time_ns: u64,
    /// CLOCK_MONOTONIC when the world clock read 0: a renderer takes world time as
    /// `monotonic_ns - world_epoch_monotonic_ns`, so every process sees the same sway.
    pub world_epoch_monotonic_ns: u64,
    /// The seed the world was generated from; a renderer with another seed must not use this.
    pub world_seed: u64,
    /// Fruit and plants in the world (ids 1..=fruit_count).
    pub fruit_count: u32,
    pub plant_count: u32,
    /// The arm's true flange pose from the arm emulator, mm.
    pub base_T_tool: Transform4,
    /// Bit `id - 1` set: fruit `id` was harvested and is gone.
    pub harvested_mask: [u64; MAX_SIM_FRUIT / 64],
    /// Fruit pushed by a pick (stays moved), base frame mm, index `id - 1`.
    pub fruit_offset_mm: [[f32; 3]; MAX_SIM_FRUIT],
    /// Plants moved by touch, base frame mm, index = plant index.
    pub plant_offset_mm: [[f32; 3]; MAX_SIM_PLANTS],
}

impl SimWorldState {
    pub fn is_harvested(&self, fruit_id: u32) -> bool {
        let i = fruit_id as usize;
        (1..=MAX_SIM_FRUIT).contains(&i) && self.harvested_mask[(i - 1) / 64] & (1u64 << ((i - 1) % 64)) != 0
    }

    /// Marks a fruit harvested; false when the id is outside the capacity.
    pub fn set_harvested(&mut self, fruit_id: u32) -> bool {
        let i = fruit_id as usize;
        if !(1..=MAX_SIM_FRUIT).contains(&i) {
            return false;
        }
        self.harvested_mask[(i - 1) / 64] |= 1u64 << ((i - 1) % 64);
        true
    }

    pub fn validate(&self) -> Result<(), RejectReason> {
        if self.format_version != FORMAT_VERSION {
            return Err(RejectReason::WrongFormatVersion);
        }
        if self.fruit_count as usize > MAX_SIM_FRUIT || self.plant_count as usize > MAX_SIM_PLANTS {
            return Err(RejectReason::CountOverCapacity);
        }
        let offsets = self.fruit_offset_mm.iter().chain(self.plant_offset_mm.iter());
        for o in offsets {
            if !all_finite_f32(o) {
                return Err(RejectReason::NonFinite);
            }
        }
        validate_transform(&self.base_T_tool)
    }
}
