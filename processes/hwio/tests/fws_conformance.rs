//! Conformance of the FR5 driver against a third-party fake of the controller:
//! `fws.testing.FakeController` from PyPI `fairino-fws` (firmware v3.8.5.1 quirks), run by
//! tools/fake-fr5/serve.py from the project-local venv `.local/venv`
//! (created by `scripts/setup.sh`, through `scripts/setup-python.sh`).
//!
//! Without the venv these tests fail under CI=true and skip with a loud banner otherwise
//! (pepper_test_fixture::prereq decides).

use pepper_hwio::fr5::{Fr5, Fr5Error, IkKind, MoveJ, MoveL};
use pepper_hwio::rpc::RpcError;
use pepper_hwio::state_stream::StateStream;
use pepper_hwio::xmlrpc::Value;
use pepper_test_fixture::drivers::connect_fr5;
use std::io::{BufRead, BufReader, Write};
use std::path::PathBuf;
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};
use std::time::{Duration, Instant};

struct Fake {
    child: Child,
    stdin: Option<ChildStdin>,
    stdout: BufReader<ChildStdout>,
    rpc_port: u16,
    stream_port: u16,
}

impl Fake {
    fn start() -> Option<Fake> {
        let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
        // Fails under CI=true, skips loudly otherwise.
        let python =
            pepper_test_fixture::prereq::venv_python("fws conformance", &["fws.testing.fake_controller"])?;
        let mut child = Command::new(python)
            .arg(root.join("tools/fake-fr5/serve.py"))
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("spawn the fake controller");
        let stdin = child.stdin.take();
        let mut stdout = BufReader::new(child.stdout.take().unwrap());
        let mut line = String::new();
        stdout.read_line(&mut line).expect("read the fake's ports");
        let v: serde_json::Value = serde_json::from_str(&line).unwrap_or_else(|e| panic!("{e}: {line:?}"));
        Some(Fake {
            child,
            stdin,
            stdout,
            rpc_port: v["rpc_port"].as_u64().unwrap() as u16,
            stream_port: v["stream_port"].as_u64().unwrap() as u16,
        })
    }

    fn ctl(&mut self, cmd: &str) -> serde_json::Value {
        let stdin = self.stdin.as_mut().unwrap();
        writeln!(stdin, "{cmd}").unwrap();
        stdin.flush().unwrap();
        let mut line = String::new();
        self.stdout.read_line(&mut line).unwrap();
        let v: serde_json::Value = serde_json::from_str(&line).unwrap();
        assert_eq!(v["ok"], true, "{cmd}: {v}");
        v
    }

    fn called(&mut self, name: &str) -> Vec<serde_json::Value> {
        let v = self.ctl("calls");
        v["calls"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|c| c[0] == name)
            .map(|c| c[1].clone())
            .collect()
    }

    fn driver(&self) -> Fr5 {
        // The fake pushes 10 frames/s: 1.5 s without one is stale.
        connect_fr5(self.rpc_port, self.stream_port)
    }
}

impl Drop for Fake {
    fn drop(&mut self) {
        // Closing stdin ends the fake; kill it only if it does not go.
        drop(self.stdin.take());
        let end = Instant::now() + Duration::from_secs(5);
        while Instant::now() < end {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

#[test]
fn getters_kinematics_and_error_codes() {
    let Some(fake) = Fake::start() else { return };
    let mut arm = fake.driver();
    assert_eq!(arm.get_robot_error_code().unwrap(), (0, 0));
    assert!(arm.get_robot_motion_done().unwrap());
    let j = arm.get_actual_joint_pos_degree(0).unwrap();
    assert_eq!(j, [0.0, -90.0, 90.0, -90.0, -90.0, 0.0]);
    let tcp = arm.get_actual_tcp_pose(0).unwrap();
    let fk = arm.get_forward_kin(&j).unwrap();
    assert_eq!(tcp, fk);
    let ik = arm.get_inverse_kin(IkKind::Absolute, &tcp, -1).unwrap();
    let back = arm.get_forward_kin(&ik).unwrap();
    for i in 0..3 {
        assert!((back[i] - tcp[i]).abs() < 0.01, "{back:?} vs {tcp:?}");
    }
    // Error 112 for an unreachable target.
    let e = arm
        .get_inverse_kin(IkKind::Absolute, &[5000.0, 0.0, 0.0, 0.0, 0.0, 0.0], -1)
        .unwrap_err();
    assert!(matches!(e, Fr5Error::IkUnreachable { .. }), "{e}");
    // Fault -506 for a method the firmware lacks; -502 for a wrong arity.
    let e = arm
        .call("GetDO", &[Value::Int(0), Value::Int(0)], true)
        .unwrap_err();
    assert!(matches!(e, Fr5Error::UnknownMethod { .. }), "{e}");
    let e = arm
        .call("GetForwardKin", &[Value::doubles(&[0.0; 5])], true)
        .unwrap_err();
    assert!(matches!(e, Fr5Error::WrongArity { .. }), "{e}");
    // MoveJ is not served by this fake: the driver reports it as absent, not as a failure.
    // (The check runs first, so the stream must be fresh.)
    assert!(arm.stream().wait_fresh(Duration::from_secs(10)));
    let e = arm
        .move_j(&pepper_hwio::fr5::MoveJ::new(j, tcp, 10.0))
        .unwrap_err();
    assert!(matches!(e, Fr5Error::UnknownMethod { .. }), "{e}");
    // Introspection never leaves the driver.
    let e = arm.call("system.listMethods", &[], true).unwrap_err();
    assert!(matches!(e, Fr5Error::Rpc(RpcError::Forbidden { .. })), "{e}");
    for cmd in ["SetSpeed", "Mode", "RobotEnable", "ResetAllError", "StopMotion"] {
        match cmd {
            "SetSpeed" => arm.set_speed(30).unwrap(),
            "Mode" => arm.mode(pepper_hwio::fr5::RobotMode::Automatic).unwrap(),
            "RobotEnable" => arm.robot_enable(true).unwrap(),
            "ResetAllError" => arm.reset_all_error().unwrap(),
            _ => arm.stop_motion().unwrap(),
        }
    }
}

#[test]
fn movel_goes_out_as_33_elements_and_never_while_faulted() {
    let Some(mut fake) = Fake::start() else { return };
    let mut arm = fake.driver();
    assert!(arm.stream().wait_fresh(Duration::from_secs(10)));
    let tcp = arm.get_actual_tcp_pose(0).unwrap();
    let mut target = tcp;
    target[2] -= 20.0;
    let ik = arm.get_inverse_kin(IkKind::Absolute, &target, -1).unwrap();
    arm.move_l(&MoveL::new(ik, target, 20.0)).unwrap();
    let sent = fake.called("MoveL");
    assert_eq!(sent.len(), 1);
    let arr = sent[0][0].as_array().unwrap();
    assert_eq!(arr.len(), 33);
    assert_eq!(arr[8].as_f64().unwrap(), target[2]);
    assert_eq!(arr[14].as_f64().unwrap(), 20.0);

    // A latched fault: getters answer 14, and no motion command reaches the controller.
    fake.ctl("trip_fault 1 22");
    assert!(matches!(
        arm.get_actual_tcp_pose(0),
        Err(Fr5Error::ControllerFaulted { .. })
    ));
    assert!(matches!(
        arm.get_actual_joint_pos_degree(0),
        Err(Fr5Error::ControllerFaulted { .. })
    ));
    assert_eq!(arm.get_robot_error_code().unwrap(), (1, 22));
    let e = arm.move_l(&MoveL::new(ik, target, 20.0)).unwrap_err();
    assert!(matches!(e, Fr5Error::Faulted { main: 1, sub: 22 }), "{e}");
    assert_eq!(fake.called("MoveL").len(), 1);
    arm.reset_all_error().unwrap();
    assert_eq!(arm.get_robot_error_code().unwrap(), (0, 0));
    arm.move_l(&MoveL::new(ik, target, 20.0)).unwrap();
    assert_eq!(fake.called("MoveL").len(), 2);
    // A wrong-length array is refused by the controller with -502.
    let mut bad = MoveL::new(ik, target, 20.0).to_wire();
    if let Value::Array(a) = &mut bad {
        a.pop();
    }
    let e = arm.call("MoveL", &[bad], false).unwrap_err();
    assert!(matches!(e, Fr5Error::WrongArity { .. }), "{e}");
}

/// fws's record of the vendor SDK's wire call `name`: (argument names, argument types).
fn sdk_wire_call(fake: &mut Fake, name: &str) -> (Vec<String>, Vec<String>) {
    let v = fake.ctl(&format!("command {name}"));
    let strings = |k: &str| -> Vec<String> {
        v[k].as_array()
            .unwrap_or_else(|| panic!("{name}: no {k}: {v}"))
            .iter()
            .map(|s| s.as_str().unwrap_or_default().to_string())
            .collect()
    };
    (strings("wire_args"), strings("wire_types"))
}

#[test]
fn movej_and_the_blend_arguments_are_the_ones_the_sdk_sends() {
    let Some(mut fake) = Fake::start() else { return };
    // MoveJ: 11 parameters, the smoothing time `blendT` (ms) ninth, each of the SDK's type.
    let (args, types) = sdk_wire_call(&mut fake, "MoveJ");
    let j = [10.0, -80.0, 70.0, -90.0, -90.0, 5.0];
    let mut m = MoveJ::new(j, [100.0, 200.0, 300.0, 90.0, 0.0, 0.0], 30.0);
    m.blend_t = 120.0;
    let wire = m.to_wire();
    assert_eq!(wire.len(), args.len(), "{args:?}");
    let at = |name: &str| {
        args.iter()
            .position(|a| a == name)
            .unwrap_or_else(|| panic!("{name} not in {args:?}"))
    };
    assert_eq!(wire[at("blendT")], Value::Double(120.0));
    assert_eq!(wire[at("vel")], Value::Double(30.0));
    assert_eq!(wire[at("joint_pos")], Value::doubles(&j));
    for (k, (v, t)) in wire.iter().zip(&types).enumerate() {
        let ok = match t.as_str() {
            "list" => matches!(v, Value::Array(_)),
            "int" => matches!(v, Value::Int(_)),
            "float" => matches!(v, Value::Double(_)),
            _ => true,
        };
        assert!(ok, "MoveJ argument {k} ({}) is {v:?}, the SDK sends {t}", args[k]);
    }
    // MoveL: one flat 33-element list, the smoothing radius `blendR` (mm) at 17, its mode at 18.
    let (args, _) = sdk_wire_call(&mut fake, "MoveL");
    let flat: Vec<&str> = args[0]
        .trim_matches(|c| c == '[' || c == ']')
        .split(',')
        .map(str::trim)
        .collect();
    assert_eq!(flat.len(), 33, "{flat:?}");
    assert_eq!((flat[17], flat[18]), ("blendR", "blendMode"));

    // A blended MoveL (the retreat's) goes out as 33 elements with blendR in place, and the
    // controller takes it.
    let mut arm = fake.driver();
    assert!(arm.stream().wait_fresh(Duration::from_secs(10)));
    let tcp = arm.get_actual_tcp_pose(0).unwrap();
    let mut target = tcp;
    target[2] -= 20.0;
    let ik = arm.get_inverse_kin(IkKind::Absolute, &target, -1).unwrap();
    let mut l = MoveL::new(ik, target, 20.0);
    l.blend_r = 40.0;
    arm.move_l(&l).unwrap();
    let sent = fake.called("MoveL");
    assert_eq!(sent.len(), 1);
    let arr = sent[0][0].as_array().unwrap();
    assert_eq!(arr.len(), 33);
    assert_eq!(arr[17].as_f64(), Some(40.0));
    assert_eq!(arr[18].as_i64(), Some(0));
    // Outside the SDK's ranges (blendR 0-1000 mm, blendT 0-500 ms; -1 would block the
    // controller's one command connection): refused before the wire.
    for r in [-1.0, 1000.5, f64::NAN] {
        l.blend_r = r;
        let e = arm.move_l(&l).unwrap_err();
        assert!(matches!(e, Fr5Error::InvalidArgument(_)), "blendR {r}: {e}");
    }
    assert_eq!(fake.called("MoveL").len(), 1);
    for t in [-1.0, 500.5, f64::INFINITY] {
        m.blend_t = t;
        let e = arm.move_j(&m).unwrap_err();
        assert!(matches!(e, Fr5Error::InvalidArgument(_)), "blendT {t}: {e}");
    }
    // (This fake does not serve MoveJ: one that went out would have come back UnknownMethod.)
    assert!(fake.called("MoveJ").is_empty());
}

#[test]
fn the_state_stream_parses_rejects_corrupt_frames_and_serves_one_client() {
    let Some(mut fake) = Fake::start() else { return };
    let arm = fake.driver();
    assert!(arm.stream().wait_fresh(Duration::from_secs(10)));
    let s = arm.stream().latest().unwrap();
    assert_eq!(s.frame.joints_deg, [0.0, -90.0, 90.0, -90.0, -90.0, 0.0]);
    // Torque: milli-N·m in the frame, N·m after decoding.
    assert!(
        (s.frame.joint_torque_nm[1] - -0.529).abs() < 1e-9,
        "{:?}",
        s.frame.joint_torque_nm
    );
    fake.ctl("set_joints 10 -80 70 -90 -90 5");
    let end = Instant::now() + Duration::from_secs(10);
    while arm.stream().latest().unwrap().frame.joints_deg[0] != 10.0 && Instant::now() < end {
        std::thread::sleep(Duration::from_millis(20));
    }
    assert_eq!(
        arm.stream().latest().unwrap().frame.joints_deg,
        [10.0, -80.0, 70.0, -90.0, -90.0, 5.0]
    );
    // Corrupt frames are counted and dropped; the joints seen never change because of them.
    let before = arm.stream_stats();
    fake.ctl("corrupt 3");
    let end = Instant::now() + Duration::from_secs(10);
    while arm.stream_stats().bad_checksum < before.bad_checksum + 3 && Instant::now() < end {
        std::thread::sleep(Duration::from_millis(20));
    }
    let after = arm.stream_stats();
    assert_eq!(after.bad_checksum, before.bad_checksum + 3, "{after:?}");
    assert!(arm.stream().wait_fresh(Duration::from_secs(5)));
    // The stream serves one client: a second reader gets nothing.
    let second = StateStream::start("127.0.0.1", fake.stream_port, Duration::from_millis(1500));
    assert!(!second.wait_fresh(Duration::from_millis(1500)));
    assert_eq!(second.stats().frames_ok, 0);
    assert!(arm.stream().is_fresh());
}
