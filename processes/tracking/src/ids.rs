//! Track identities unique for the life of a deployment.
//!
//! An id is `epoch << 32 | n`, `n` counting from 1 within one run of the tracker. The epoch is
//! an input: the process takes it from a counter it persists and bumps at every start (or from
//! the boot time in seconds), so a restarted tracker never reissues an id that planning may have
//! frozen. Id 0 is never issued (0 means "no track" on the wire).

/// Hands out track ids of one epoch.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TrackIdAllocator {
    epoch: u32,
    next: u32,
}

impl TrackIdAllocator {
    pub fn new(epoch: u32) -> Self {
        Self { epoch, next: 1 }
    }

    pub fn epoch(&self) -> u32 {
        self.epoch
    }

    /// The next id, or `None` once the epoch's 2^32 - 1 ids are spent (about 25 days of 64
    /// births per frame at 30 FPS); the process must then restart with a new epoch.
    pub fn next_id(&mut self) -> Option<u64> {
        if self.next == 0 {
            return None;
        }
        let id = (u64::from(self.epoch) << 32) | u64::from(self.next);
        self.next = self.next.wrapping_add(1);
        Some(id)
    }

    /// Ids issued so far.
    pub fn issued(&self) -> u64 {
        if self.next == 0 {
            u64::from(u32::MAX)
        } else {
            u64::from(self.next - 1)
        }
    }
}

/// The epoch part of an id.
pub fn epoch_of(track_id: u64) -> u32 {
    (track_id >> 32) as u32
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_carry_the_epoch_and_never_repeat_across_epochs() {
        let mut a = TrackIdAllocator::new(7);
        let first = a.next_id().expect("id");
        assert_eq!(first, (7u64 << 32) | 1);
        assert_eq!(epoch_of(first), 7);
        let mut b = TrackIdAllocator::new(8);
        let ids_a: Vec<u64> = (0..100).filter_map(|_| a.next_id()).collect();
        let ids_b: Vec<u64> = (0..100).filter_map(|_| b.next_id()).collect();
        assert!(ids_a.iter().all(|x| !ids_b.contains(x)));
        assert_eq!(a.issued(), 101);
    }

    #[test]
    fn exhaustion_is_reported_not_wrapped() {
        let mut a = TrackIdAllocator {
            epoch: 1,
            next: u32::MAX,
        };
        assert_eq!(a.next_id(), Some((1u64 << 32) | u64::from(u32::MAX)));
        assert_eq!(a.next_id(), None);
        assert_eq!(a.next_id(), None);
        assert_eq!(a.issued(), u64::from(u32::MAX));
    }

    #[test]
    fn offline_epoch_zero_gives_small_ids() {
        let mut a = TrackIdAllocator::new(0);
        assert_eq!(a.next_id(), Some(1));
        assert_eq!(a.next_id(), Some(2));
    }
}
