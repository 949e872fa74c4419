//! The stage's bookkeeping around the detector, free of IPC so that it is unit-tested.

use pepper_shared_types::{DetectionList, FrameHeader};

/// Counts frames the stage never processed, from gaps in the capture sequence.
///
/// The subscriber buffer is small and overwrites old frames when inference is slower than the
/// camera, so draining the queue alone undercounts: the sequence numbers tell every frame that
/// was skipped, whether it was overwritten in shared memory or drained unseen.
#[derive(Debug, Default, Clone)]
pub struct FrameGaps {
    last_sequence: Option<u64>,
    pub skipped_total: u64,
    /// Times the sequence went backwards (a restarted capture process).
    pub restarts_seen: u64,
}

impl FrameGaps {
    /// Records the sequence of the frame about to be processed; returns the frames skipped
    /// since the previous one.
    pub fn observe(&mut self, sequence: u64) -> u64 {
        let skipped = match self.last_sequence {
            Some(last) if sequence > last => sequence - last - 1,
            Some(_) => {
                // Same or older number: capture restarted and counts from the beginning.
                self.restarts_seen += 1;
                0
            }
            None => 0,
        };
        self.last_sequence = Some(sequence);
        self.skipped_total += skipped;
        skipped
    }
}

/// An empty detection list carrying the frame's identity, so that tracking can pair it with the
/// depth plane and the camera pose of the same frame.
pub fn list_for_frame(header: &FrameHeader) -> DetectionList {
    DetectionList {
        frame_sequence: header.sequence,
        frame_capture_time_ns: header.capture_time_ns,
        frame_flags: header.flags,
        ..Default::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaps_count_every_skipped_frame_and_survive_a_capture_restart() {
        let mut g = FrameGaps::default();
        assert_eq!(g.observe(10), 0, "the first frame has no predecessor");
        assert_eq!(g.observe(11), 0);
        assert_eq!(g.observe(15), 3);
        assert_eq!(g.observe(1), 0, "restart");
        assert_eq!(g.observe(3), 1);
        assert_eq!((g.skipped_total, g.restarts_seen), (4, 1));
    }

    #[test]
    fn the_list_carries_the_frame_identity() {
        let h = FrameHeader {
            sequence: 77,
            capture_time_ns: 123_456,
            flags: 5,
            ..Default::default()
        };
        let l = list_for_frame(&h);
        assert_eq!(
            (l.frame_sequence, l.frame_capture_time_ns, l.frame_flags, l.count),
            (77, 123_456, 5, 0)
        );
        assert_eq!(l.validate(), Ok(()));
    }
}
