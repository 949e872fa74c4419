//! What capture takes from librealsense (live or from a `.bag`): buffers with a stride and
//! the stream's intrinsics. The bag file itself is parsed by librealsense (C++); the property
//! test in processes/capture/tests/bag_mutations.rs feeds it damaged recordings.

use crate::input::Input;
use pepper_capture::recovery::copy_packed_rows;
use pepper_shared_types::Intrinsics;

/// Row copy out of a strided buffer with sizes from the input: refused or exact, never out
/// of bounds.
pub fn bag_rows(data: &[u8]) {
    let mut inp = Input::new(data);
    // Sizes: mostly small, sometimes huge (an overflowing product must be refused).
    let size = |inp: &mut Input, small: u8| -> usize {
        let s = inp.u8();
        if s & 0x80 != 0 {
            (inp.u32() as usize * (usize::from(s & 0x7F) + 1)) << (s as usize % 40)
        } else {
            usize::from(s % small)
        }
    };
    let stride = size(&mut inp, 64);
    let row = size(&mut inp, 64);
    let rows = size(&mut inp, 32);
    let dst_len = usize::from(inp.u16() % 4096);
    let src = inp.rest();
    let mut dst = vec![0xA5u8; dst_len];
    if copy_packed_rows(src, stride, &mut dst, row, rows) {
        for r in 0..if row == 0 { 0 } else { rows } {
            assert_eq!(&dst[r * row..(r + 1) * row], &src[r * stride..r * stride + row]);
        }
        assert!(
            dst[row * rows..].iter().all(|b| *b == 0xA5),
            "wrote past the rows"
        );
    } else {
        assert!(dst.iter().all(|b| *b == 0xA5), "a refused copy wrote");
    }
}

/// Intrinsics as a recording or a device reports them, checked against an image size.
pub fn intrinsics(data: &[u8]) {
    let mut inp = Input::new(data);
    let w = inp.u32();
    let h = inp.u32();
    let k: Intrinsics = bytemuck::pod_read_unaligned(&inp.padded(std::mem::size_of::<Intrinsics>()));
    if k.validate(w, h).is_ok() {
        assert!(k.fx_px > 0.0 && k.fy_px > 0.0 && k.distortion_model().is_some());
    }
}
