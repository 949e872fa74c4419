//! Frame probe: checks every frame it receives and measures the hand-off latency (publisher's
//! send to our receive) and the frame rate. Used by `pepper run` in the foundation graph, by
//! the integration tests, and on the robot to see whether frames flow.

use hdrhistogram::Histogram;
use pepper_capture::synthetic::SyntheticSource;
use pepper_shared_types::{FrameView, RejectReason};

/// What the probe found wrong with a frame.
#[derive(Debug, Clone, PartialEq)]
pub enum FrameProblem {
    /// The header failed validation.
    Rejected(RejectReason),
    /// A synthetic frame's pixels differ from the pattern it must hold.
    PatternMismatch { x: u32, y: u32 },
    /// Sequence numbers went backwards or repeated.
    SequenceRegressed { previous: u64, got: u64 },
}

/// Running checks over a frame stream.
pub struct FrameChecker {
    verify_synthetic_pattern: bool,
    last_sequence: Option<u64>,
    /// Frames the publisher sent that we never saw (gaps in the sequence).
    pub frames_missed: u64,
    pub frames_ok: u64,
    pub frames_bad: u64,
    handoff_us: Histogram<u64>,
}

impl FrameChecker {
    pub fn new(verify_synthetic_pattern: bool) -> Self {
        Self {
            verify_synthetic_pattern,
            last_sequence: None,
            frames_missed: 0,
            frames_ok: 0,
            frames_bad: 0,
            // Constant, valid bounds: this cannot fail.
            handoff_us: Histogram::new_with_bounds(1, 60_000_000, 3).expect("valid histogram bounds"),
        }
    }

    /// Checks one frame received at `receive_time_ns`.
    pub fn check(
        &mut self,
        view: Result<FrameView<'_>, RejectReason>,
        receive_time_ns: u64,
    ) -> Result<(), FrameProblem> {
        let result = self.check_inner(view, receive_time_ns);
        match result {
            Ok(()) => self.frames_ok += 1,
            Err(_) => self.frames_bad += 1,
        }
        result
    }

    fn check_inner(
        &mut self,
        view: Result<FrameView<'_>, RejectReason>,
        receive_time_ns: u64,
    ) -> Result<(), FrameProblem> {
        let view = view.map_err(FrameProblem::Rejected)?;
        let h = view.header;
        if let Some(prev) = self.last_sequence {
            if h.sequence <= prev {
                self.last_sequence = Some(h.sequence);
                return Err(FrameProblem::SequenceRegressed {
                    previous: prev,
                    got: h.sequence,
                });
            }
            self.frames_missed += h.sequence - prev - 1;
        }
        self.last_sequence = Some(h.sequence);
        let _ = self
            .handoff_us
            .record((receive_time_ns.saturating_sub(h.publish_time_ns) / 1000).clamp(1, 60_000_000));
        if self.verify_synthetic_pattern {
            let (w, hgt) = (h.color_width, h.color_height);
            // A sparse grid plus the square's corner: enough to catch torn or stale frames.
            let (sx, sy) = SyntheticSource::square_origin(w, hgt, h.sequence);
            let probes = [
                (0, 0),
                (w - 1, hgt - 1),
                (w / 2, hgt / 3),
                (sx, sy),
                (sx + 1, sy + 1),
            ];
            for (x, y) in probes {
                let i = (y as usize * w as usize + x as usize) * 3;
                let want = SyntheticSource::color_at(w, hgt, h.sequence, x, y);
                let d_want = SyntheticSource::depth_at(w, hgt, h.sequence, x, y);
                if view.color_rgb8[i..i + 3] != want || view.depth_units(x, y) != Some(d_want) {
                    return Err(FrameProblem::PatternMismatch { x, y });
                }
            }
        }
        Ok(())
    }

    /// Hand-off latency percentile in microseconds (0 before any frame).
    pub fn handoff_us(&self, quantile: f64) -> u64 {
        if self.handoff_us.is_empty() {
            0
        } else {
            self.handoff_us.value_at_quantile(quantile)
        }
    }

    pub fn reset_latency(&mut self) {
        self.handoff_us.reset();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pepper_capture::FrameSource;
    use pepper_config::CameraConfig;

    fn frame(seq_skip: u64) -> (pepper_shared_types::FrameHeader, Vec<u8>) {
        let cam = CameraConfig {
            width: 64 + 16,
            height: 64 + 16,
            fps: 90,
            ..Default::default()
        };
        let mut s = SyntheticSource::new(&cam);
        let p = s.profile();
        let mut buf = vec![0u8; p.payload_bytes()];
        let mut meta = None;
        for _ in 0..=seq_skip {
            let (c, d) = buf.split_at_mut(p.color_bytes());
            meta = Some(s.next_frame(c, d).expect("frame"));
        }
        let meta = meta.expect("one frame");
        let mut h = p.header(seq_skip, &meta);
        h.publish_time_ns = 1_000;
        (h, buf)
    }

    #[test]
    fn good_frames_pass_and_gaps_are_counted() {
        let mut c = FrameChecker::new(true);
        let (h0, b0) = frame(0);
        let (h3, b3) = frame(3);
        assert_eq!(c.check(FrameView::new(&h0, &b0), 51_000), Ok(()));
        assert_eq!(c.check(FrameView::new(&h3, &b3), 101_000), Ok(()));
        assert_eq!(c.frames_missed, 2);
        assert_eq!(c.frames_ok, 2);
        assert!(c.handoff_us(0.5) >= 50 && c.handoff_us(1.0) <= 101);
    }

    #[test]
    fn corrupted_pixels_and_regressions_are_caught() {
        let mut c = FrameChecker::new(true);
        let (h, mut b) = frame(2);
        b[0] ^= 0xff;
        assert!(matches!(
            c.check(FrameView::new(&h, &b), 0),
            Err(FrameProblem::PatternMismatch { .. })
        ));
        b[0] ^= 0xff;
        assert_eq!(
            c.check(FrameView::new(&h, &b), 0),
            Err(FrameProblem::SequenceRegressed { previous: 2, got: 2 })
        );
        let mut bad = h;
        bad.color_width = 0;
        assert_eq!(
            c.check(FrameView::new(&bad, &b), 0),
            Err(FrameProblem::Rejected(RejectReason::BadDimensions))
        );
        assert_eq!(c.frames_bad, 3);
    }
}
