//! Color frames over a byte stream (a pipe): how `pepper-capture frames` hands the frames of a
//! recording to `pepper detect`, so that only the capture binary links librealsense.
//!
//! Each frame is a 32-byte header, little-endian: magic `PFRM`, [`FORMAT_VERSION`], width,
//! height (pixels), frame index (u64), device time (ns, u64); then `width * height * 3` bytes
//! of RGB8. The stream ends at a clean end of file between frames.

use crate::FORMAT_VERSION;
use std::io::{self, Read, Write};

const MAGIC: [u8; 4] = *b"PFRM";
const HEADER_LEN: usize = 32;
/// Larger frames are refused (a corrupt header must not make the reader allocate gigabytes).
pub const MAX_SIDE_PX: u32 = 8192;

/// One color frame of a stream.
#[derive(Debug, Clone, PartialEq)]
pub struct PipeFrame {
    pub index: u64,
    pub device_time_ns: u64,
    pub width: u32,
    pub height: u32,
    pub rgb8: Vec<u8>,
}

/// Writes one frame; `rgb8` must be `width * height * 3` bytes.
pub fn write_frame(
    out: &mut impl Write,
    index: u64,
    device_time_ns: u64,
    width: u32,
    height: u32,
    rgb8: &[u8],
) -> io::Result<()> {
    if rgb8.len() != width as usize * height as usize * 3 {
        return Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            format!(
                "{width}x{height} RGB8 needs {} bytes, got {}",
                width as usize * height as usize * 3,
                rgb8.len()
            ),
        ));
    }
    let mut h = [0u8; HEADER_LEN];
    h[0..4].copy_from_slice(&MAGIC);
    h[4..8].copy_from_slice(&FORMAT_VERSION.to_le_bytes());
    h[8..12].copy_from_slice(&width.to_le_bytes());
    h[12..16].copy_from_slice(&height.to_le_bytes());
    h[16..24].copy_from_slice(&index.to_le_bytes());
    h[24..32].copy_from_slice(&device_time_ns.to_le_bytes());
    out.write_all(&h)?;
    out.write_all(rgb8)
}

/// Reads the next frame; `Ok(None)` at a clean end of the stream. A truncated frame, a wrong
/// magic or version, or impossible sizes are errors that say which.
pub fn read_frame(input: &mut impl Read) -> io::Result<Option<PipeFrame>> {
    let mut h = [0u8; HEADER_LEN];
    let mut got = 0;
    while got < HEADER_LEN {
        match input.read(&mut h[got..]) {
            Ok(0) if got == 0 => return Ok(None),
            Ok(0) => {
                return Err(bad(format!(
                    "stream ends inside a frame header ({got} of {HEADER_LEN} bytes)"
                )))
            }
            Ok(n) => got += n,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    let u32_at = |i: usize| u32::from_le_bytes([h[i], h[i + 1], h[i + 2], h[i + 3]]);
    let u64_at = |i: usize| {
        let mut b = [0u8; 8];
        b.copy_from_slice(&h[i..i + 8]);
        u64::from_le_bytes(b)
    };
    if h[0..4] != MAGIC {
        return Err(bad("not a pepper frame stream (bad magic)".into()));
    }
    if u32_at(4) != FORMAT_VERSION {
        return Err(bad(format!(
            "frame stream format {} (this build reads {FORMAT_VERSION})",
            u32_at(4)
        )));
    }
    let (width, height) = (u32_at(8), u32_at(12));
    if width == 0 || height == 0 || width > MAX_SIDE_PX || height > MAX_SIDE_PX {
        return Err(bad(format!("frame of {width}x{height} pixels")));
    }
    let mut rgb8 = vec![0u8; width as usize * height as usize * 3];
    input
        .read_exact(&mut rgb8)
        .map_err(|e| bad(format!("stream ends inside a {width}x{height} frame: {e}")))?;
    Ok(Some(PipeFrame {
        index: u64_at(16),
        device_time_ns: u64_at(24),
        width,
        height,
        rgb8,
    }))
}

fn bad(msg: String) -> io::Error {
    io::Error::new(io::ErrorKind::InvalidData, msg)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_round_trip_and_the_stream_ends_cleanly() {
        let mut buf = Vec::new();
        write_frame(&mut buf, 0, 11, 2, 1, &[1, 2, 3, 4, 5, 6]).expect("write");
        write_frame(&mut buf, 1, 22, 1, 1, &[7, 8, 9]).expect("write");
        let mut r = buf.as_slice();
        let a = read_frame(&mut r).expect("read").expect("frame");
        assert_eq!((a.index, a.device_time_ns, a.width, a.height), (0, 11, 2, 1));
        assert_eq!(a.rgb8, vec![1, 2, 3, 4, 5, 6]);
        let b = read_frame(&mut r).expect("read").expect("frame");
        assert_eq!((b.index, b.rgb8.as_slice()), (1, &[7u8, 8, 9][..]));
        assert!(read_frame(&mut r).expect("end").is_none());
    }

    #[test]
    fn truncated_and_foreign_streams_are_errors_not_panics() {
        let mut buf = Vec::new();
        write_frame(&mut buf, 0, 0, 2, 2, &[0; 12]).expect("write");
        for cut in [5, 31, 40] {
            assert!(read_frame(&mut &buf[..cut]).is_err(), "cut at {cut}");
        }
        let mut foreign = buf.clone();
        foreign[0] = b'X';
        assert!(read_frame(&mut foreign.as_slice()).is_err());
        let mut huge = buf.clone();
        huge[8..12].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(read_frame(&mut huge.as_slice()).is_err());
        assert!(write_frame(&mut Vec::new(), 0, 0, 2, 2, &[0; 3]).is_err());
    }
}
