//! Every type that crosses a process boundary, and every service name.
//!
//! Nothing else in the workspace may define a message. All messages are `#[repr(C)]`, fixed
//! capacity, pointer-free, and carry [`FORMAT_VERSION`] so that a stage built from another
//! revision is rejected instead of misread. Subscribers call the `validate` methods on every
//! sample and drop bad ones with a counted [`RejectReason`]: a malformed sample must never
//! panic a stage.

pub mod frame;
pub mod frame_pipe;
pub mod ids;
pub mod ipc;
pub mod messages;
pub mod operator;
pub mod reject;
pub mod services;
pub mod stage;
pub mod stats;
pub mod time;

pub use frame::*;
pub use ids::*;
pub use messages::*;
pub use operator::*;
pub use reject::*;
pub use services::*;

/// Bumped whenever the layout or meaning of any message changes.
/// 2: operator requests and replies (pepper-operator).
/// 3: tracks carry the base-frame picking point, its confidence and the confirmed and occluded flags.
/// 4: pick outcome `unknown` (planning's verdict only) and the arm's pick-in-progress flag.
pub const FORMAT_VERSION: u32 = 4;

/// A row-major 4x4 homogeneous transform, `a_T_b` maps points in frame `b` to frame `a`.
pub type Transform4 = [f64; 16];

/// The identity transform.
pub const IDENTITY_TRANSFORM: Transform4 = [
    1.0, 0.0, 0.0, 0.0, //
    0.0, 1.0, 0.0, 0.0, //
    0.0, 0.0, 1.0, 0.0, //
    0.0, 0.0, 0.0, 1.0,
];

/// True when every element is a finite number.
pub fn all_finite(values: &[f64]) -> bool {
    values.iter().all(|v| v.is_finite())
}

/// True when every element is a finite number.
pub fn all_finite_f32(values: &[f32]) -> bool {
    values.iter().all(|v| v.is_finite())
}

/// A transform is usable when finite, its last row is [0 0 0 1] and its rotation is orthonormal
/// within a loose tolerance (the pose comes from another process and may be garbage).
pub fn validate_transform(t: &Transform4) -> Result<(), RejectReason> {
    if !all_finite(t) {
        return Err(RejectReason::NonFinite);
    }
    if t[12] != 0.0 || t[13] != 0.0 || t[14] != 0.0 || (t[15] - 1.0).abs() > 1e-9 {
        return Err(RejectReason::BadTransform);
    }
    for i in 0..3 {
        for j in 0..3 {
            let dot: f64 = (0..3).map(|k| t[4 * k + i] * t[4 * k + j]).sum();
            let expect = if i == j { 1.0 } else { 0.0 };
            if (dot - expect).abs() > 1e-3 {
                return Err(RejectReason::BadTransform);
            }
        }
    }
    Ok(())
}

/// An all-zero value of a plain-old-data message (for filling fixed arrays).
pub fn bytemuck_zeroed<T: bytemuck::Zeroable>() -> T {
    T::zeroed()
}
