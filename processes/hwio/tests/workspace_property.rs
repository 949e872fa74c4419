//! Property: no out-of-workspace target ever produces a motion command, checked on the FR5
//! emulator's command record; and every motion command that does go out targets a point
//! inside the box.

use pepper_shared_types::PickOutcome;
use pepper_test_fixture::drivers::DriverRig;
use pepper_test_fixture::{lucky_physics, two_fruits};
use proptest::prelude::*;
use std::cell::RefCell;

fn target() -> impl Strategy<Value = [f64; 3]> {
    prop_oneof![
        // Anywhere, mostly outside the box, some far out.
        8 => prop::array::uniform3(-3000.0f64..3000.0),
        // Just outside one face of the box.
        8 => (0usize..3, any::<bool>(), prop::array::uniform3(0.0f64..1.0), 0.001f64..200.0).prop_map(
            |(axis, high, u, by)| {
                let a = pepper_config::ArmConfig::default();
                let mut p = [0.0; 3];
                for i in 0..3 {
                    p[i] = a.workspace_min_mm[i] + u[i] * (a.workspace_max_mm[i] - a.workspace_min_mm[i]);
                }
                p[axis] = if high { a.workspace_max_mm[axis] + by } else { a.workspace_min_mm[axis] - by };
                p
            }
        ),
        // Inside, in front of the arm (some run a whole cycle, some are unreachable).
        3 => (-50.0f64..400.0, 450.0f64..750.0, 250.0f64..550.0).prop_map(|(x, y, z)| [x, y, z]),
    ]
}

#[test]
fn no_out_of_workspace_target_ever_moves_the_arm() {
    let rig = RefCell::new(DriverRig::start_with(20.0, lucky_physics(), two_fruits()));
    let outcomes = RefCell::new(std::collections::BTreeMap::<String, u32>::new());
    let cfg = pepper_config::ArmConfig::default();
    let inside =
        |p: &[f64]| (0..3).all(|i| p[i] >= cfg.workspace_min_mm[i] && p[i] <= cfg.workspace_max_mm[i]);
    let mut runner = proptest::test_runner::TestRunner::new(ProptestConfig {
        cases: 48,
        failure_persistence: None,
        ..ProptestConfig::default()
    });
    runner
        .run(&target(), |t| {
            let mut guard = rig.borrow_mut();
            let r = &mut *guard;
            r.emu.fr5.clear_record();
            let (rep, _) = r.pick(t);
            let moves = r.emu.fr5.motion_commands();
            *outcomes
                .borrow_mut()
                .entry(format!("{:?}", rep.outcome))
                .or_default() += 1;
            if !inside(&t) {
                prop_assert_eq!(rep.outcome, PickOutcome::Refused, "{:?}: {}", t, rep.reason);
                prop_assert!(moves.is_empty(), "target {:?} produced {:?}", t, moves);
            }
            for m in &moves {
                let p = m.motion_target();
                prop_assert!(p.is_some(), "unparseable motion {:?}", m);
                let p = p.unwrap();
                prop_assert!(inside(&p[..3]), "motion to {:?} for target {:?}", p, t);
            }
            if rep.outcome == PickOutcome::Refused {
                prop_assert!(moves.is_empty());
            }
            Ok(())
        })
        .unwrap();
    let o = outcomes.borrow();
    eprintln!("outcomes over the random targets: {o:?}");
    // The property is only interesting if some targets did move the arm.
    assert!(
        o.get("Success").copied().unwrap_or(0) + o.get("Failed").copied().unwrap_or(0) > 0,
        "{o:?}"
    );
}
