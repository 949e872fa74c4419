//! The world's side of the harvest physics: the fruit's junctions, what the physics tells the
//! field model, and a plain in-memory field for tests and tools.

use crate::contact::{EffectorPart, PlantElement, PlantSolid};
use std::collections::BTreeSet;

/// One fruit's junction, as the world knows it (ground truth).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Junction {
    pub fruit_id: u64,
    /// Robot base frame, mm.
    pub position_base_mm: [f64; 3],
    /// 0 = none, 1 = light, 2 = moderate, 3 = severe (paper Table 7).
    pub occlusion: u8,
    pub harvested: bool,
}

/// The plants as the harvest physics sees them.
pub trait FieldModel: Send {
    /// Every junction, harvested or not.
    fn junctions(&self) -> Vec<Junction>;
    /// The plant's solids where they are now (a field without geometry has none).
    fn solids(&self) -> Vec<PlantSolid>;
    /// The fruit left the plant (cut): into the basket or lost.
    fn mark_harvested(&mut self, fruit_id: u64);
    /// The fruit (and its junction) moved by this much, base frame mm.
    fn displace(&mut self, fruit_id: u64, delta_base_mm: [f64; 3]);
    /// World time now, s (stamped on events).
    fn now_s(&self) -> f64;
    /// One event of the physics (the simulated world logs it and marks damage).
    fn record(&mut self, event: &PhysicsEvent);
}

/// Which motion of the pick cycle a contact happened in, as the physics can tell it from the
/// jaws: before the close (to P and the advance), the close, after it (retreat and unload),
/// after the release (return home).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum PickStage {
    Approach,
    Close,
    Retreat,
    ReturnHome,
}

impl PickStage {
    pub fn name(self) -> &'static str {
        match self {
            Self::Approach => "approach",
            Self::Close => "close",
            Self::Retreat => "retreat",
            Self::ReturnHome => "return_home",
        }
    }
}

/// Why a cut fruit did not reach the basket.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum DropCause {
    /// The junction sat at the edge of the capture box: cut, but not held.
    PartialGrip,
    /// Released away from the basket.
    ReleasedAway,
}

/// What the physics did, with what hit what. `target_fruit_id` is the pick's fruit.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum PhysicsEvent {
    /// Cut and released above the basket.
    Harvested { fruit_id: u64, world_time_s: f64 },
    /// Cut and lost.
    Dropped {
        fruit_id: u64,
        cause: DropCause,
        world_time_s: f64,
    },
    /// The jaws closed with no junction in the capture box; the nearest junction (within the
    /// approach radius) in the tool frame, when there was one.
    Missed {
        target_fruit_id: Option<u64>,
        junction_in_tool_mm: Option<[f64; 3]>,
        world_time_s: f64,
    },
    Damaged {
        target_fruit_id: Option<u64>,
        part: EffectorPart,
        element: PlantElement,
        plant: u32,
        /// The fruit the struck peduncle or body belongs to.
        struck_fruit_id: Option<u64>,
        penetration_mm: f64,
        stage: PickStage,
        point_base_mm: [f64; 3],
        world_time_s: f64,
    },
    Pushed {
        target_fruit_id: Option<u64>,
        part: EffectorPart,
        pushed_fruit_id: u64,
        penetration_mm: f64,
        /// The push so far in this pick, base frame.
        delta_base_mm: [f64; 3],
        stage: PickStage,
        world_time_s: f64,
    },
    LeafBent {
        target_fruit_id: Option<u64>,
        part: EffectorPart,
        plant: u32,
        penetration_mm: f64,
        stage: PickStage,
        world_time_s: f64,
    },
}

impl PhysicsEvent {
    pub(super) fn set_target(&mut self, t: Option<u64>) {
        match self {
            Self::Damaged { target_fruit_id, .. }
            | Self::Pushed { target_fruit_id, .. }
            | Self::LeafBent { target_fruit_id, .. }
            | Self::Missed { target_fruit_id, .. } => *target_fruit_id = t,
            _ => {}
        }
    }

    pub(super) fn deepen(&mut self, pen: f64, push: Option<[f64; 3]>) {
        match self {
            Self::Damaged { penetration_mm, .. } | Self::LeafBent { penetration_mm, .. } => {
                *penetration_mm = penetration_mm.max(pen)
            }
            Self::Pushed {
                penetration_mm,
                delta_base_mm,
                ..
            } => {
                *penetration_mm = penetration_mm.max(pen);
                if let Some(d) = push {
                    for (a, b) in delta_base_mm.iter_mut().zip(d) {
                        *a += b;
                    }
                }
            }
            _ => {}
        }
    }
}

/// A plain list of junctions (and optionally solids), with what it received.
#[derive(Debug, Clone, Default)]
pub struct InMemoryField {
    pub junctions: Vec<Junction>,
    pub solids: Vec<PlantSolid>,
    pub events: Vec<PhysicsEvent>,
}

impl InMemoryField {
    pub fn new(junctions: Vec<Junction>) -> Self {
        Self {
            junctions,
            ..Default::default()
        }
    }

    pub fn damaged(&self) -> Vec<&PhysicsEvent> {
        self.events
            .iter()
            .filter(|e| matches!(e, PhysicsEvent::Damaged { .. }))
            .collect()
    }
}

impl FieldModel for InMemoryField {
    fn junctions(&self) -> Vec<Junction> {
        self.junctions.clone()
    }

    fn solids(&self) -> Vec<PlantSolid> {
        let gone: BTreeSet<u32> = self
            .junctions
            .iter()
            .filter(|j| j.harvested)
            .filter_map(|j| u32::try_from(j.fruit_id).ok())
            .collect();
        self.solids
            .iter()
            .filter(|s| s.fruit_id.is_none_or(|f| !gone.contains(&f)))
            .copied()
            .collect()
    }

    fn mark_harvested(&mut self, fruit_id: u64) {
        if let Some(j) = self.junctions.iter_mut().find(|j| j.fruit_id == fruit_id) {
            j.harvested = true;
        }
    }

    fn displace(&mut self, fruit_id: u64, d: [f64; 3]) {
        if let Some(j) = self.junctions.iter_mut().find(|j| j.fruit_id == fruit_id) {
            for (p, dv) in j.position_base_mm.iter_mut().zip(d) {
                *p += dv;
            }
        }
        for s in self
            .solids
            .iter_mut()
            .filter(|s| s.fruit_id.map(u64::from) == Some(fruit_id))
        {
            for (k, dk) in d.iter().enumerate() {
                s.capsule.a[k] += dk;
                s.capsule.b[k] += dk;
            }
        }
    }

    fn now_s(&self) -> f64 {
        0.0
    }

    fn record(&mut self, event: &PhysicsEvent) {
        self.events.push(event.clone());
    }
}
