//! What to do when a camera stops delivering frames.
//!
//! RealSense cameras in the field report "Frame didn't arrive within 5000" after long runs or
//! power glitches, and sometimes drop off the USB bus. A few timeouts in a row are tolerated
//! (a loaded USB hub), then the device gets a hardware reset and is re-opened with a growing
//! pause; when that keeps failing the stage gives up and the supervisor restarts it.
//! Pure logic, so the policy is tested without a camera.

use std::time::Duration;

/// The recovery policy's settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RecoveryPolicy {
    /// Timeouts in a row tolerated before a reset.
    pub timeouts_before_reset: u32,
    /// Resets (with re-open) tried before giving up.
    pub max_resets: u32,
    /// Pause before the first re-open; doubles each time, up to `max_backoff`.
    pub initial_backoff: Duration,
    pub max_backoff: Duration,
}

impl Default for RecoveryPolicy {
    fn default() -> Self {
        Self {
            timeouts_before_reset: 3,
            max_resets: 4,
            initial_backoff: Duration::from_millis(500),
            max_backoff: Duration::from_secs(8),
        }
    }
}

/// The decision after one failed wait.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RecoveryAction {
    /// Report the timeout and wait again.
    Retry,
    /// Hardware-reset the device, pause, then re-open it.
    ResetAndReopen { pause: Duration },
    /// Stop the stage with an error: recovery did not work.
    GiveUp,
}

/// Counts failures and successes and decides.
#[derive(Debug, Clone)]
pub struct Recovery {
    policy: RecoveryPolicy,
    timeouts_in_row: u32,
    resets_in_row: u32,
    /// Resets done over the stage's life (reported in its statistics).
    pub resets_total: u64,
    /// Timeouts over the stage's life.
    pub timeouts_total: u64,
}

impl Recovery {
    pub fn new(policy: RecoveryPolicy) -> Self {
        Self {
            policy,
            timeouts_in_row: 0,
            resets_in_row: 0,
            resets_total: 0,
            timeouts_total: 0,
        }
    }

    /// A frame arrived: the device is healthy again.
    pub fn on_frame(&mut self) {
        self.timeouts_in_row = 0;
        self.resets_in_row = 0;
    }

    /// A wait timed out.
    pub fn on_timeout(&mut self) -> RecoveryAction {
        self.timeouts_total += 1;
        self.timeouts_in_row += 1;
        if self.timeouts_in_row < self.policy.timeouts_before_reset {
            return RecoveryAction::Retry;
        }
        self.on_device_lost()
    }

    /// The device vanished or the pipeline failed outright: reset now if resets are left.
    pub fn on_device_lost(&mut self) -> RecoveryAction {
        self.timeouts_in_row = 0;
        if self.resets_in_row >= self.policy.max_resets {
            return RecoveryAction::GiveUp;
        }
        let pause = self
            .policy
            .initial_backoff
            .saturating_mul(1u32 << self.resets_in_row.min(16))
            .min(self.policy.max_backoff);
        self.resets_in_row += 1;
        self.resets_total += 1;
        RecoveryAction::ResetAndReopen { pause }
    }
}

/// Copies `rows` rows of `row_bytes` each from a strided device buffer into a packed plane.
/// Returns false (and copies nothing) when either buffer is too small for the geometry, which
/// a device with a surprising stride or a truncated recording can produce.
pub fn copy_packed_rows(
    src: &[u8],
    src_stride: usize,
    dst: &mut [u8],
    row_bytes: usize,
    rows: usize,
) -> bool {
    // Checked: the sizes come from the device or the recording (found by fuzzing: an overflowing
    // product panicked, and zero-byte rows reached `chunks_exact_mut(0)`).
    let Some(packed) = row_bytes.checked_mul(rows) else {
        return false;
    };
    let src_needed = match rows.checked_sub(1) {
        None => 0,
        Some(last) => match src_stride
            .checked_mul(last)
            .and_then(|b| b.checked_add(row_bytes))
        {
            Some(n) => n,
            None => return false,
        },
    };
    if src_stride < row_bytes || dst.len() < packed || src.len() < src_needed {
        return false;
    }
    if packed == 0 {
        return true;
    }
    if src_stride == row_bytes {
        dst[..packed].copy_from_slice(&src[..packed]);
    } else {
        for (r, out) in dst.chunks_exact_mut(row_bytes).take(rows).enumerate() {
            out.copy_from_slice(&src[r * src_stride..r * src_stride + row_bytes]);
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tolerates_a_few_timeouts_then_resets_with_doubling_pause_then_gives_up() {
        let mut r = Recovery::new(RecoveryPolicy::default());
        assert_eq!(r.on_timeout(), RecoveryAction::Retry);
        assert_eq!(r.on_timeout(), RecoveryAction::Retry);
        let mut pauses = vec![];
        loop {
            match r.on_timeout() {
                RecoveryAction::Retry => {}
                RecoveryAction::ResetAndReopen { pause } => pauses.push(pause),
                RecoveryAction::GiveUp => break,
            }
        }
        assert_eq!(
            pauses,
            [500, 1000, 2000, 4000].map(Duration::from_millis).to_vec(),
            "doubling from 0.5 s, four resets"
        );
        assert_eq!(r.resets_total, 4);
    }

    #[test]
    fn a_frame_forgives_earlier_failures() {
        let mut r = Recovery::new(RecoveryPolicy {
            max_resets: 1,
            ..Default::default()
        });
        assert!(matches!(
            r.on_device_lost(),
            RecoveryAction::ResetAndReopen { .. }
        ));
        assert_eq!(r.on_device_lost(), RecoveryAction::GiveUp);
        r.on_frame();
        assert!(matches!(
            r.on_device_lost(),
            RecoveryAction::ResetAndReopen { .. }
        ));
        assert_eq!(r.resets_total, 2);
    }

    #[test]
    fn strided_rows_are_packed_and_bad_geometry_is_refused() {
        // 2 rows of 3 bytes with a stride of 4.
        let src = [1, 2, 3, 99, 4, 5, 6, 99];
        let mut dst = [0u8; 6];
        assert!(copy_packed_rows(&src, 4, &mut dst, 3, 2));
        assert_eq!(dst, [1, 2, 3, 4, 5, 6]);
        let mut small = [0u8; 5];
        assert!(!copy_packed_rows(&src, 4, &mut small, 3, 2));
        assert!(!copy_packed_rows(&src[..6], 4, &mut dst, 3, 2));
        assert!(!copy_packed_rows(&src, 2, &mut dst, 3, 2));
        // Sizes whose products overflow, and empty rows with a stride (fuzz regressions).
        assert!(!copy_packed_rows(&src, usize::MAX, &mut dst, 3, 3));
        assert!(!copy_packed_rows(&src, 1 << 40, &mut dst, 1 << 40, 1 << 30));
        assert!(copy_packed_rows(&src, 5, &mut dst, 0, 2));
        assert!(copy_packed_rows(&src, 5, &mut dst, 3, 0));
    }
}
