//! JPEG encoding of the page's images, on a thread of its own: the stage's loop (and its
//! heartbeat) never waits for an encoder.

use crate::render;
use crate::server::{Image, Shared};
use pepper_shared_types::time::monotonic_ns;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::Receiver;
use std::sync::Arc;
use std::time::Instant;

/// JPEG quality of the page's images.
pub const JPEG_QUALITY: u8 = 75;

/// An image pair to encode.
pub struct EncodeJob {
    pub color: render::Rgb,
    pub depth: render::Rgb,
    pub sequence: u64,
    pub capture_time_ns: u64,
    /// When the frame was taken from the service (the encode time is measured from here).
    pub started: Instant,
}

/// Encodes image pairs into the shared JPEGs until the channel closes.
pub fn encode_loop(jobs: &Receiver<EncodeJob>, shared: &Shared, latency_ns: &AtomicU64) {
    while let Ok(job) = jobs.recv() {
        match (job.color.to_jpeg(JPEG_QUALITY), job.depth.to_jpeg(JPEG_QUALITY)) {
            (Ok(c), Ok(d)) => {
                if let Ok(mut l) = shared.live.lock() {
                    l.color = Some(Image {
                        jpeg: Arc::new(c),
                        frame_sequence: job.sequence,
                    });
                    l.depth = Some(Image {
                        jpeg: Arc::new(d),
                        frame_sequence: job.sequence,
                    });
                }
                shared.images_encoded.fetch_add(1, Ordering::Relaxed);
                shared
                    .encode_us_last
                    .store(job.started.elapsed().as_micros() as u64, Ordering::Relaxed);
                latency_ns.store(
                    monotonic_ns().saturating_sub(job.capture_time_ns),
                    Ordering::Relaxed,
                );
            }
            (Err(e), _) | (_, Err(e)) => log::warn!("operator page: JPEG encoding failed: {e}"),
        }
    }
}
