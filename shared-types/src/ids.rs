//! One way to print an id. Track ids and pick request ids are both `(epoch << 32) | sequence`
//! (the epoch counts restarts of the process that hands them out, so ids stay unique across
//! restarts); every log line, report and page prints them as `epoch:sequence` in decimal,
//! through these `Display`s, so the same id reads the same in planning, hwio and the page.

use std::fmt;

fn epoch_and_sequence(id: u64, f: &mut fmt::Formatter<'_>) -> fmt::Result {
    write!(f, "{}:{}", id >> 32, id & 0xffff_ffff)
}

/// A tracking id (`Track::track_id`): tracking's epoch and its track counter.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct TrackId(pub u64);

impl fmt::Display for TrackId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        epoch_and_sequence(self.0, f)
    }
}

/// A pick request id (`PickRequest::request_id`): planning's epoch and its request counter.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct PickId(pub u64);

impl fmt::Display for PickId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        epoch_and_sequence(self.0, f)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_print_as_epoch_and_sequence_in_decimal() {
        assert_eq!(TrackId((7u64 << 32) | 12).to_string(), "7:12");
        assert_eq!(PickId((2u64 << 32) | 1).to_string(), "2:1");
        assert_eq!(TrackId(5).to_string(), "0:5");
        assert_eq!(TrackId(u64::MAX).to_string(), "4294967295:4294967295");
        assert_eq!(format!("{:>6}", TrackId(3).to_string()), "   0:3");
    }
}
