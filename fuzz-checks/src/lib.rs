//! One oracle per decoder that faces the outside world (docs/fuzzing.md).
//!
//! Each target takes arbitrary bytes, feeds them to a decoder of the harvester exactly as the
//! running process would, and panics only when the decoder breaks a promise: it panicked
//! itself, accepted something its consumers cannot use, or disagreed with its own encoder.
//! The same functions are driven two ways: by libFuzzer (`cargo +nightly fuzz run TARGET` in
//! `fuzz/`, coverage-guided, not built by the stable workspace) and by the property tests in
//! `tests/` on stable, which CI runs. Inputs that once crashed a decoder stay in
//! `tests/regressions.rs`.

pub mod capture;
pub mod files;
pub mod hwio;
pub mod inference;
pub mod input;
pub mod ipc;
pub mod seeds;

/// A fuzz target: the name `cargo fuzz` knows it by, the decoder it exercises, and its oracle.
pub struct Target {
    pub name: &'static str,
    pub decoder: &'static str,
    pub run: fn(&[u8]),
}

/// Every target, in the order docs/fuzzing.md lists them.
pub const TARGETS: &[Target] = &[
    Target {
        name: "xmlrpc_response",
        decoder: "hwio xmlrpc::decode_response (FR5 port 20003 answers)",
        run: hwio::xmlrpc_response,
    },
    Target {
        name: "xmlrpc_call",
        decoder: "hwio xmlrpc::decode_call (the emulator's side)",
        run: hwio::xmlrpc_call,
    },
    Target {
        name: "http_response",
        decoder: "hwio http::read_response (the HTTP/1.1 layer under XML-RPC)",
        run: hwio::http_response,
    },
    Target {
        name: "fr5_answer",
        decoder: "hwio fr5 answer conventions (error code, six numbers, error code pair, motion done)",
        run: hwio::fr5_answer,
    },
    Target {
        name: "state_frames",
        decoder: "hwio state_stream::decode_frame and FrameDecoder (port 8083)",
        run: hwio::state_frames,
    },
    Target {
        name: "stm32_lines",
        decoder: "hwio effector::protocol decode_reply / decode_command / LineSplitter",
        run: hwio::stm32_lines,
    },
    Target {
        name: "effector_link",
        decoder: "hwio effector::link::EffectorLink against scripted board replies",
        run: hwio::effector_link,
    },
    Target {
        name: "config_toml",
        decoder: "config Config::from_toml_str (TOML parse and validation)",
        run: files::config_toml,
    },
    Target {
        name: "hand_eye_json",
        decoder: "config parse_hand_eye (the hand-eye result file)",
        run: files::hand_eye_json,
    },
    Target {
        name: "ipc_messages",
        decoder: "shared-types message validate() on raw sample bytes",
        run: ipc::ipc_messages,
    },
    Target {
        name: "frame_view",
        decoder: "shared-types FrameView::new on random headers and payloads",
        run: ipc::frame_view,
    },
    Target {
        name: "bag_rows",
        decoder: "capture recovery::copy_packed_rows (librealsense buffers)",
        run: capture::bag_rows,
    },
    Target {
        name: "intrinsics",
        decoder: "shared-types Intrinsics::validate (device or recording intrinsics)",
        run: capture::intrinsics,
    },
    Target {
        name: "model_signature",
        decoder: "inference validate_signature and parse_class_names (model metadata)",
        run: inference::model_signature,
    },
    Target {
        name: "model_output",
        decoder: "inference Postprocessor::run and fill (raw model output to detections)",
        run: inference::model_output,
    },
];

/// The target of this name.
pub fn target(name: &str) -> Option<&'static Target> {
    TARGETS.iter().find(|t| t.name == name)
}

/// Applies edits to a seed: `(op, position, byte)` overwrite, insert, delete, or truncate,
/// as a cheap mutator for the stable property tests (libFuzzer has its own).
pub fn mutate(seed: &[u8], edits: &[(u8, u32, u8)]) -> Vec<u8> {
    let mut v = seed.to_vec();
    for &(op, pos, byte) in edits {
        let at = if v.is_empty() {
            0
        } else {
            pos as usize % (v.len() + 1)
        };
        match op % 6 {
            0 | 1 if at < v.len() => v[at] = byte,
            2 => v.insert(at, byte),
            3 if at < v.len() => {
                v.remove(at);
            }
            4 => v.truncate(at),
            5 if at < v.len() => {
                // Repeat a stretch: duplicated tags, frames, lines.
                let end = (at + usize::from(byte) + 1).min(v.len());
                let piece = v[at..end].to_vec();
                v.splice(at..at, piece);
            }
            _ => {}
        }
    }
    v
}
