//! ID freeze (paper 2.6): a fruit that was picked, or failed, is never attempted again.
//!
//! A freeze is keyed by the track id *and* the base-frame position: tracking renumbers its
//! tracks when it restarts (a new epoch in the id's high bits), so a new track within the freeze
//! radius of a frozen target inherits its freeze. Inherited ids are frozen themselves, so the
//! freeze holds even if the new track later drifts out of the radius.

use std::collections::HashSet;

/// Why a target is frozen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FreezeReason {
    /// The fruit is in the basket.
    Picked,
    /// The pick cycle ran to its end without harvesting the fruit.
    Failed,
    /// Aborted or refused more often than `planning.aborted_retries` allows.
    RetriesExhausted,
    /// A new track appeared within the freeze radius of a frozen target.
    Inherited,
    /// Nobody knows how its pick ended (outcome `unknown`): the fruit may be gone, so the
    /// spot is not tried again.
    PossiblyPicked,
    /// Its pick is out of the arm's reach (`crate::reach`): never requested; the harvest log
    /// keeps the freeze, so it is logged once and stays frozen across restarts.
    Unreachable,
}

impl FreezeReason {
    pub const ALL: [FreezeReason; 6] = [
        FreezeReason::Picked,
        FreezeReason::Failed,
        FreezeReason::RetriesExhausted,
        FreezeReason::Inherited,
        FreezeReason::PossiblyPicked,
        FreezeReason::Unreachable,
    ];

    /// The name stored in the harvest log.
    pub fn as_str(self) -> &'static str {
        match self {
            FreezeReason::Picked => "picked",
            FreezeReason::Failed => "failed",
            FreezeReason::RetriesExhausted => "retries_exhausted",
            FreezeReason::Inherited => "inherited",
            FreezeReason::PossiblyPicked => "possibly_picked",
            FreezeReason::Unreachable => "unreachable",
        }
    }

    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|r| r.as_str() == s)
    }
}

/// A frozen target.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrozenTarget {
    pub track_id: u64,
    /// Where the target was (the pick target, or the inheriting track's position), base frame.
    pub position_base_mm: [f64; 3],
    pub reason: FreezeReason,
}

/// Euclidean distance in mm.
pub fn distance_mm(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// How a track relates to the frozen targets.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FreezeMatch {
    NotFrozen,
    /// Its own id is frozen.
    ById,
    /// Its id is new, but it lies within the radius of this frozen target.
    ByPosition(FrozenTarget),
}

/// The frozen targets of a run.
#[derive(Debug, Clone)]
pub struct FreezeSet {
    radius_mm: f64,
    ids: HashSet<u64>,
    targets: Vec<FrozenTarget>,
}

impl FreezeSet {
    pub fn new(radius_mm: f64) -> Self {
        Self {
            radius_mm,
            ids: HashSet::new(),
            targets: Vec::new(),
        }
    }

    pub fn radius_mm(&self) -> f64 {
        self.radius_mm
    }

    pub fn freeze(&mut self, t: FrozenTarget) {
        self.ids.insert(t.track_id);
        self.targets.push(t);
    }

    pub fn targets(&self) -> &[FrozenTarget] {
        &self.targets
    }

    pub fn len(&self) -> usize {
        self.targets.len()
    }

    pub fn is_empty(&self) -> bool {
        self.targets.is_empty()
    }

    pub fn is_id_frozen(&self, track_id: u64) -> bool {
        self.ids.contains(&track_id)
    }

    /// The nearest frozen target within the radius, if any.
    pub fn nearest_within_radius(&self, p: &[f64; 3]) -> Option<FrozenTarget> {
        self.targets
            .iter()
            .map(|t| (distance_mm(&t.position_base_mm, p), t))
            .filter(|(d, _)| *d <= self.radius_mm)
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .map(|(_, t)| *t)
    }

    pub fn lookup(&self, track_id: u64, p: &[f64; 3]) -> FreezeMatch {
        if self.is_id_frozen(track_id) {
            FreezeMatch::ById
        } else if let Some(t) = self.nearest_within_radius(p) {
            FreezeMatch::ByPosition(t)
        } else {
            FreezeMatch::NotFrozen
        }
    }
}

/// Interrupted (aborted or refused) attempts per target, matched like freezes: by id or within
/// the radius, so that the retry budget also holds across tracking and planning restarts.
#[derive(Debug, Clone)]
pub struct RetryLedger {
    radius_mm: f64,
    entries: Vec<RetryEntry>,
}

#[derive(Debug, Clone)]
struct RetryEntry {
    ids: HashSet<u64>,
    position_base_mm: [f64; 3],
    interrupted: u32,
}

impl RetryLedger {
    pub fn new(radius_mm: f64) -> Self {
        Self {
            radius_mm,
            entries: Vec::new(),
        }
    }

    fn find(&self, track_id: u64, p: &[f64; 3]) -> Option<usize> {
        if let Some(i) = self.entries.iter().position(|e| e.ids.contains(&track_id)) {
            return Some(i);
        }
        self.entries
            .iter()
            .enumerate()
            .map(|(i, e)| (distance_mm(&e.position_base_mm, p), i))
            .filter(|(d, _)| *d <= self.radius_mm)
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .map(|(_, i)| i)
    }

    /// How many interrupted attempts this target has had.
    pub fn interrupted(&self, track_id: u64, p: &[f64; 3]) -> u32 {
        self.find(track_id, p).map_or(0, |i| self.entries[i].interrupted)
    }

    /// Counts one more interrupted attempt; returns the new count.
    pub fn record(&mut self, track_id: u64, p: &[f64; 3]) -> u32 {
        match self.find(track_id, p) {
            Some(i) => {
                let e = &mut self.entries[i];
                e.ids.insert(track_id);
                e.position_base_mm = *p;
                e.interrupted += 1;
                e.interrupted
            }
            None => {
                self.entries.push(RetryEntry {
                    ids: HashSet::from([track_id]),
                    position_base_mm: *p,
                    interrupted: 1,
                });
                1
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn freeze_by_id_and_by_position() {
        let mut f = FreezeSet::new(15.0);
        f.freeze(FrozenTarget {
            track_id: 7,
            position_base_mm: [100.0, 0.0, 0.0],
            reason: FreezeReason::Picked,
        });
        assert_eq!(
            f.lookup(7, &[900.0, 0.0, 0.0]),
            FreezeMatch::ById,
            "id freeze ignores drift"
        );
        assert!(matches!(f.lookup(8, &[110.0, 5.0, 0.0]), FreezeMatch::ByPosition(t) if t.track_id == 7));
        assert_eq!(f.lookup(8, &[120.0, 0.0, 0.0]), FreezeMatch::NotFrozen);
        assert_eq!(
            f.lookup(8, &[115.0, 0.0, 0.0]).clone(),
            f.lookup(9, &[115.0, 0.0, 0.0])
        );
    }

    #[test]
    fn retry_ledger_follows_ids_and_positions() {
        let mut l = RetryLedger::new(15.0);
        assert_eq!(l.interrupted(1, &[0.0, 0.0, 0.0]), 0);
        assert_eq!(l.record(1, &[0.0, 0.0, 0.0]), 1);
        // Renumbered track at nearly the same place: same entry.
        assert_eq!(l.interrupted(2, &[3.0, 0.0, 0.0]), 1);
        assert_eq!(l.record(2, &[3.0, 0.0, 0.0]), 2);
        // The old id still finds it, wherever it is now.
        assert_eq!(l.interrupted(1, &[500.0, 0.0, 0.0]), 2);
        assert_eq!(l.interrupted(3, &[100.0, 0.0, 0.0]), 0);
    }

    #[test]
    fn reason_names_round_trip() {
        for r in FreezeReason::ALL {
            assert_eq!(FreezeReason::parse(r.as_str()), Some(r));
        }
        assert_eq!(FreezeReason::parse("x"), None);
    }
}
