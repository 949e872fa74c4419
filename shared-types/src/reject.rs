//! Why a received sample was dropped, and per-reason counters for the stage statistics.

/// The reason a subscriber dropped a sample instead of using it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum RejectReason {
    /// The sample was written by a build with another message layout.
    WrongFormatVersion = 0,
    /// A count field exceeds the list's fixed capacity.
    CountOverCapacity = 1,
    /// A number is NaN or infinite.
    NonFinite = 2,
    /// The payload length does not match the sizes in the header.
    SizeMismatch = 3,
    /// Image dimensions are zero or beyond what any supported camera produces.
    BadDimensions = 4,
    /// Camera intrinsics are not physically possible (non-positive focal length, ...).
    BadIntrinsics = 5,
    /// A transform is not a rigid motion.
    BadTransform = 6,
    /// A box has min > max or lies far outside the image.
    BadBox = 7,
    /// An enum field holds a value no build defines.
    UnknownEnumValue = 8,
    /// A value is outside its documented range (confidence not in 0..1, ...).
    OutOfRange = 9,
    /// Sequence number went backwards or repeated for the same publisher.
    StaleSequence = 10,
}

impl RejectReason {
    /// Every reason, in counter order.
    pub const ALL: [RejectReason; 11] = [
        RejectReason::WrongFormatVersion,
        RejectReason::CountOverCapacity,
        RejectReason::NonFinite,
        RejectReason::SizeMismatch,
        RejectReason::BadDimensions,
        RejectReason::BadIntrinsics,
        RejectReason::BadTransform,
        RejectReason::BadBox,
        RejectReason::UnknownEnumValue,
        RejectReason::OutOfRange,
        RejectReason::StaleSequence,
    ];

    /// A short name for logs.
    pub fn as_str(self) -> &'static str {
        match self {
            RejectReason::WrongFormatVersion => "wrong_format_version",
            RejectReason::CountOverCapacity => "count_over_capacity",
            RejectReason::NonFinite => "non_finite",
            RejectReason::SizeMismatch => "size_mismatch",
            RejectReason::BadDimensions => "bad_dimensions",
            RejectReason::BadIntrinsics => "bad_intrinsics",
            RejectReason::BadTransform => "bad_transform",
            RejectReason::BadBox => "bad_box",
            RejectReason::UnknownEnumValue => "unknown_enum_value",
            RejectReason::OutOfRange => "out_of_range",
            RejectReason::StaleSequence => "stale_sequence",
        }
    }
}

impl core::fmt::Display for RejectReason {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Counts rejected samples per reason. Logging every rejection would flood the journal at
/// 30 FPS, so [`RejectCounter::record`] says when a reason is worth logging (first, then every
/// power of two).
#[derive(Debug, Default, Clone)]
pub struct RejectCounter {
    counts: [u64; RejectReason::ALL.len()],
}

impl RejectCounter {
    /// Counts one rejection; returns true when this one should be logged.
    pub fn record(&mut self, reason: RejectReason) -> bool {
        let slot = &mut self.counts[reason as usize];
        *slot += 1;
        slot.is_power_of_two()
    }

    /// Rejections for one reason.
    pub fn count(&self, reason: RejectReason) -> u64 {
        self.counts[reason as usize]
    }

    /// Rejections for all reasons together.
    pub fn total(&self) -> u64 {
        self.counts.iter().sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counter_counts_and_throttles_logging() {
        let mut c = RejectCounter::default();
        let logged: Vec<bool> = (0..5).map(|_| c.record(RejectReason::BadBox)).collect();
        assert_eq!(logged, vec![true, true, false, true, false]);
        assert_eq!(c.count(RejectReason::BadBox), 5);
        assert_eq!(c.count(RejectReason::NonFinite), 0);
        assert_eq!(c.total(), 5);
    }

    #[test]
    fn reason_indices_match_all() {
        for (i, r) in RejectReason::ALL.iter().enumerate() {
            assert_eq!(*r as usize, i);
        }
    }
}
