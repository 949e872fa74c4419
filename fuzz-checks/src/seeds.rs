//! Valid inputs per target: the starting corpus of `cargo fuzz` (written by
//! `fuzz/write-seeds.sh`) and the seeds the stable property tests mutate.

use bytemuck::Zeroable;
use pepper_hwio::effector::protocol::{
    encode_command, encode_reply, BoardState, Command, NakReason, Reply, Verb,
};
use pepper_hwio::state_stream::{encode_frame, StateFrame};
use pepper_hwio::xmlrpc::{encode_call, encode_fault, encode_response, Value};
use pepper_shared_types as st;

fn doc(v: &Value) -> Vec<u8> {
    encode_response(v).map(String::into_bytes).unwrap_or_default()
}

fn pose_answer() -> Value {
    let mut items = vec![Value::Int(0)];
    items.extend([400.0, -12.5, 300.0, 180.0, 0.0, 90.0].map(Value::Double));
    Value::Array(items)
}

fn http(body: &[u8], extra: &str) -> Vec<u8> {
    let mut v = format!(
        "HTTP/1.1 200 OK\r\nContent-Type: text/xml\r\nContent-Length: {}\r\n{extra}\r\n",
        body.len()
    )
    .into_bytes();
    v.extend_from_slice(body);
    v
}

fn frame(counter: u8) -> Vec<u8> {
    encode_frame(
        &StateFrame {
            counter,
            program_state: 1,
            joints_deg: [0.0, -90.0, 90.0, -90.0, -90.0, 0.0],
            tcp_pose: [400.0, 0.0, 300.0, 180.0, 0.0, 90.0],
            joint_torque_nm: [1.5; 6],
            force_torque: [0.0; 6],
        },
        false,
    )
    .to_vec()
}

fn replies(seq: u16, verb: Verb) -> String {
    encode_reply(seq, &Reply::Ack(verb))
        + &encode_reply(
            seq,
            &Reply::Done {
                verb,
                width_mm: 25.0,
                gripped: verb == Verb::Close,
            },
        )
}

fn bytes_of<T: bytemuck::Pod>(kind: u8, v: &T) -> Vec<u8> {
    let mut out = vec![kind];
    out.extend_from_slice(bytemuck::bytes_of(v));
    out
}

/// The seeds of the target `name` (empty for an unknown name).
pub fn seeds(name: &str) -> Vec<Vec<u8>> {
    match name {
        "xmlrpc_response" | "fr5_answer" => vec![
            doc(&pose_answer()),
            doc(&Value::Int(0)),
            doc(&Value::Int(14)),
            doc(&Value::Array(vec![Value::Int(0), Value::Int(1), Value::Int(22)])),
            doc(&Value::Struct(vec![
                ("name".into(), Value::Str("a <b> & \"c\"".into())),
                ("ok".into(), Value::Bool(true)),
                ("list".into(), Value::Array(vec![Value::Double(1.5), Value::Str(String::new())])),
            ])),
            encode_fault(-506, "unknown method").into_bytes(),
            b"<?xml version=\"1.0\"?><!-- c --><methodResponse><params><param><value><string>&lt;&#65;&#x42;<![CDATA[<raw>]]></string></value></param></params></methodResponse>".to_vec(),
            b"<methodResponse><params><param><value>untyped</value></param></params></methodResponse>".to_vec(),
        ],
        "xmlrpc_call" => vec![
            encode_call("GetActualTCPPose", &[Value::Int(1)]).map(String::into_bytes).unwrap_or_default(),
            encode_call("MoveL", &[Value::doubles(&[0.0; 33])]).map(String::into_bytes).unwrap_or_default(),
            b"<methodCall><methodName>StopMotion</methodName><params/></methodCall>".to_vec(),
        ],
        "http_response" => vec![
            http(&doc(&pose_answer()), ""),
            http(b"<x/>", "Connection: close\r\n"),
            b"HTTP/1.0 200 OK\r\n\r\nbody until close".to_vec(),
            b"HTTP/1.1 500 Internal\r\nContent-Length: 0\r\n\r\n".to_vec(),
            b"HTTP/1.1 200 OK\r\nTransfer-Encoding: chunked\r\n\r\n5\r\nhello\r\n0\r\n\r\n".to_vec(),
        ],
        "state_frames" => {
            let mut two = vec![7u8];
            two.extend(frame(1));
            two.extend([0x5A, 0x00, 0x5A]);
            two.extend(frame(2));
            two.extend(frame(2));
            let mut broken = vec![3u8];
            let mut f = frame(9);
            f[100] ^= 0xFF;
            broken.extend(f);
            broken.extend(frame(10));
            vec![two, broken]
        }
        "stm32_lines" => {
            let mut all = String::new();
            for r in [
                Reply::Ack(Verb::Open),
                Reply::Nak(Verb::Close, NakReason::Busy),
                Reply::Done {
                    verb: Verb::Close,
                    width_mm: 12.3,
                    gripped: true,
                },
                Reply::Status {
                    width_mm: 40.0,
                    state: BoardState::Holding,
                    fault: 0,
                },
                Reply::Pong { uptime_ms: 123_456 },
            ] {
                all += &encode_reply(17, &r);
            }
            all += &encode_reply(
                0,
                &Reply::Fault {
                    code: 4,
                    text: "WATCHDOG".into(),
                },
            );
            all += &encode_command(5, &Command::Open { width_mm: 30.0 });
            all += &encode_command(6, &Command::Stop);
            vec![all.into_bytes()]
        }
        "effector_link" => {
            // open(20 mm), close, status, ping: replies for commands 1..=4.
            let mut v = vec![80u8, 1, 4, 5];
            v.push(0xFF);
            v.extend(replies(1, Verb::Open).into_bytes());
            v.push(0xFF);
            v.extend(replies(2, Verb::Close).into_bytes());
            v.push(0xFF);
            v.extend(
                encode_reply(
                    3,
                    &Reply::Status {
                        width_mm: 10.0,
                        state: BoardState::Holding,
                        fault: 0,
                    },
                )
                .into_bytes(),
            );
            v.push(0xFF);
            v.extend(encode_reply(4, &Reply::Pong { uptime_ms: 99 }).into_bytes());
            vec![v]
        }
        "config_toml" => [include_str!("../../config/sim.toml"), include_str!("../../config/field.toml")]
            .iter()
            .map(|t| {
                t.lines()
                    .filter(|l| !l.contains("hand_eye_path"))
                    .collect::<Vec<_>>()
                    .join("\n")
                    .into_bytes()
            })
            .chain([Vec::new(), b"[camera]\nfps = 30\n[tracking]\npreset = \"paper\"\n".to_vec()])
            .collect(),
        "hand_eye_json" => vec![include_bytes!("../../config/sim-hand-eye.json").to_vec()],
        "ipc_messages" => {
            let mut arm = st::ArmState::zeroed();
            arm.format_version = st::FORMAT_VERSION;
            arm.base_T_tool = st::IDENTITY_TRANSFORM;
            let mut det = st::DetectionList::default();
            det.push(st::Detection {
                bbox: st::PixelBox {
                    x_min_px: 10.0,
                    y_min_px: 20.0,
                    x_max_px: 30.0,
                    y_max_px: 60.0,
                },
                confidence: 0.9,
                class_id: 0,
            });
            let mut res = st::PickResult::zeroed();
            res.format_version = st::FORMAT_VERSION;
            res.set_reason("fruit held after the cut");
            vec![
                bytes_of(0, &det),
                bytes_of(1, &st::TrackList::default()),
                bytes_of(2, &arm),
                bytes_of(4, &res),
            ]
        }
        "frame_view" => {
            let mut h = st::FrameHeader {
                flags: st::FRAME_FLAG_DEPTH_ALIGNED | st::FRAME_FLAG_POSE_VALID,
                color_width: 8,
                color_height: 4,
                depth_width: 8,
                depth_height: 4,
                depth_scale_m: 0.001,
                base_T_camera: st::IDENTITY_TRANSFORM,
                ..Default::default()
            };
            h.color_intrinsics.fx_px = 6.0;
            h.color_intrinsics.fy_px = 6.0;
            h.color_intrinsics.cx_px = 4.0;
            h.color_intrinsics.cy_px = 2.0;
            let mut v = vec![1u8];
            v.extend_from_slice(bytemuck::bytes_of(&h));
            vec![v]
        }
        "bag_rows" => vec![vec![12, 9, 4, 64, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21, 22, 23, 24, 25, 26, 27, 28, 29, 30, 31, 32, 33, 34, 35, 36, 37, 38, 39, 40, 41, 42, 43, 44, 45, 46, 47]],
        "intrinsics" => {
            let k = st::Intrinsics {
                fx_px: 900.0,
                fy_px: 900.0,
                cx_px: 640.0,
                cy_px: 360.0,
                coeffs: [0.1, -0.2, 0.0, 0.0, 0.05],
                model: st::DistortionModel::BrownConrady as u32,
                _pad: 0,
            };
            let mut v = 1280u32.to_le_bytes().to_vec();
            v.extend(720u32.to_le_bytes());
            v.extend_from_slice(bytemuck::bytes_of(&k));
            vec![v]
        }
        "model_signature" => {
            // One float input [1, 3, 320, 320], one float output [1, 5, 2100], then `names`.
            let mut v = vec![1u8, 1, 1, 4];
            for d in [1u16, 2, 0x0A03, 0x0A03] {
                v.extend(d.to_le_bytes());
            }
            v.extend([1u8, 3]);
            for d in [1u16, 0x1004, 0xA5] {
                v.extend(d.to_le_bytes());
            }
            v.extend(b"{0: 'Stem'}");
            vec![v]
        }
        "model_output" => {
            let mut v = vec![0u8, 7, 0x00, 0x05, 0xD0, 0x02, 9, 5, 64, 115];
            v.extend((0u32..400).flat_map(|i| (i.wrapping_mul(2_654_435_761) & !1).to_le_bytes()));
            vec![v]
        }
        _ => Vec::new(),
    }
}
