use super::*;
use nalgebra::{Translation3, UnitQuaternion};

fn tool_at(p: [f64; 3]) -> Isometry3<f64> {
    // Tool Z along base +Y (the default picking orientation rx = -90).
    let r = UnitQuaternion::from_euler_angles((-90.0f64).to_radians(), 0.0, 0.0);
    Isometry3::from_parts(Translation3::new(p[0], p[1], p[2]), r)
}

fn junction(id: u64, p: [f64; 3]) -> Junction {
    Junction {
        fruit_id: id,
        position_base_mm: p,
        occlusion: 0,
        harvested: false,
    }
}

fn field() -> Box<InMemoryField> {
    Box::new(InMemoryField::new(vec![
        junction(1, [100.0, 600.0, 400.0]),
        junction(2, [300.0, 600.0, 400.0]),
    ]))
}

fn solid(
    element: PlantElement,
    fruit_id: Option<u32>,
    part: usize,
    a: [f64; 3],
    b: [f64; 3],
    r: f64,
) -> PlantSolid {
    PlantSolid {
        element,
        plant: 0,
        fruit_id,
        part,
        capsule: Capsule { a, b, radius_mm: r },
    }
}

/// A plant around fruit 1: its main stem 60 mm behind the junction, its peduncle above
/// it, its body below, a leaf off to the side.
fn plant() -> InMemoryField {
    let mut f = InMemoryField::new(vec![junction(1, [100.0, 600.0, 400.0])]);
    f.solids = vec![
        solid(
            PlantElement::MainStem,
            None,
            1,
            [100.0, 660.0, 0.0],
            [100.0, 660.0, 900.0],
            6.0,
        ),
        solid(
            PlantElement::Peduncle,
            Some(1),
            2,
            [100.0, 600.0, 430.0],
            [100.0, 600.0, 404.0],
            3.0,
        ),
        solid(
            PlantElement::Fruit,
            Some(1),
            3,
            [100.0, 600.0, 370.0],
            [100.0, 600.0, 320.0],
            20.0,
        ),
        solid(
            PlantElement::Leaf,
            None,
            4,
            [40.0, 560.0, 400.0],
            [0.0, 560.0, 400.0],
            10.0,
        ),
    ];
    f
}

fn physics(f: InMemoryField) -> HarvestPhysics {
    let mut cfg = HarvestPhysicsConfig::default();
    // No camera housing in the way of these scripted paths.
    cfg.effector.camera_in_tcp_mm = [0.0, -300.0, -300.0];
    HarvestPhysics::new(cfg, Box::new(f))
}

fn events(h: &HarvestPhysics) -> Vec<PhysicsEvent> {
    h.recorded().to_vec()
}

fn drive(h: &mut HarvestPhysics, path: &[[f64; 3]]) {
    for p in path {
        h.sweep(&tool_at(*p));
    }
}

#[test]
fn enclosing_the_junction_grips_and_the_basket_counts() {
    let mut h = HarvestPhysics::new(HarvestPhysicsConfig::default(), field());
    assert_eq!(h.close(&tool_at([103.0, 604.0, 398.0]), 25.0), Some(6.0));
    assert_eq!(h.held(), Some(1));
    h.release(&tool_at([-200.0, 280.0, 350.0]));
    assert_eq!(h.counts().in_basket, 1);
    assert!(h.field().junctions()[0].harvested);
    assert!(!h.field().junctions()[1].harvested);
    assert!(events(&h)
        .iter()
        .any(|e| matches!(e, PhysicsEvent::Harvested { fruit_id: 1, .. })));
}

#[test]
fn a_miss_grips_nothing_a_partial_grip_drops_and_a_far_release_drops() {
    let mut h = HarvestPhysics::new(HarvestPhysicsConfig::default(), field());
    // 12 mm off across the jaws: outside (25 - 6) / 2 = 9.5 mm.
    assert_eq!(h.close(&tool_at([112.0, 600.0, 400.0]), 25.0), None);
    // 15 mm short along the approach axis.
    assert_eq!(h.close(&tool_at([100.0, 585.0, 400.0]), 25.0), None);
    // Jaws not open wider than the peduncle.
    assert_eq!(h.close(&tool_at([100.0, 600.0, 400.0]), 5.0), None);
    assert_eq!(h.counts().missed_closes, 3);
    let missed = events(&h)
        .iter()
        .filter(|e| {
            matches!(
                e,
                PhysicsEvent::Missed {
                    target_fruit_id: Some(1),
                    ..
                }
            )
        })
        .count();
    assert_eq!(missed, 3);
    // 9 mm across: inside the box by 0.5 mm, within the partial-grip margin: cut, lost.
    assert_eq!(h.close(&tool_at([109.0, 600.0, 400.0]), 25.0), None);
    assert_eq!(h.counts().dropped, 1);
    assert!(h.field().junctions()[0].harvested);
    assert_eq!(h.close(&tool_at([300.0, 600.0, 400.0]), 25.0), Some(6.0));
    h.release(&tool_at([400.0, 400.0, 400.0]));
    assert_eq!(h.counts().dropped, 2);
    assert_eq!(h.counts().in_basket, 0);
    let ev = events(&h);
    let dropped = |id: u64, why: DropCause| {
        ev.iter()
            .any(|e| matches!(e, PhysicsEvent::Dropped { fruit_id, cause, .. } if *fruit_id == id && *cause == why))
    };
    assert!(dropped(1, DropCause::PartialGrip), "{ev:?}");
    assert!(dropped(2, DropCause::ReleasedAway), "{ev:?}");
}

#[test]
fn a_straight_pick_clear_of_the_plant_damages_nothing() {
    let mut h = physics(plant());
    // Approach along +Y at the junction height, advance, close, retreat.
    drive(
        &mut h,
        &[
            [100.0, 400.0, 420.0],
            [100.0, 500.0, 420.0],
            [100.0, 500.0, 400.0],
            [100.0, 600.0, 400.0],
        ],
    );
    assert_eq!(h.close(&tool_at([100.0, 600.0, 400.0]), 25.0), Some(6.0));
    drive(&mut h, &[[100.0, 500.0, 400.0]]);
    h.release(&tool_at([-200.0, 280.0, 350.0]));
    assert_eq!(h.counts().damage_events, 0, "{:?}", events(&h));
    assert_eq!(h.counts().in_basket, 1);
}

#[test]
fn driving_through_the_stem_damages_it_and_says_what_hit_what() {
    // The stem alone (its fruit's own solids would be pushed aside first).
    let mut f = plant();
    f.solids.retain(|s| s.element == PlantElement::MainStem);
    let mut h = physics(f);
    // Aimed 14 mm to the side and on past the junction: a blade runs into the stem 60 mm
    // behind it.
    drive(&mut h, &[[114.0, 500.0, 400.0], [114.0, 680.0, 400.0]]);
    assert_eq!(h.close(&tool_at([100.0, 600.0, 400.0]), 25.0), Some(6.0));
    let ev = events(&h);
    let hit = ev
        .iter()
        .find_map(|e| match e {
            PhysicsEvent::Damaged {
                target_fruit_id,
                part,
                element: PlantElement::MainStem,
                penetration_mm,
                stage: PickStage::Approach,
                ..
            } => Some((*target_fruit_id, *part, *penetration_mm)),
            _ => None,
        })
        .unwrap_or_else(|| panic!("no stem strike in {ev:?}"));
    assert_eq!(hit.0, Some(1), "attributed to the pick's target");
    assert!(hit.2 > 3.0, "beyond the tolerance: {hit:?}");
    // One strike, one event, however many steps it lasted.
    let strikes = ev
        .iter()
        .filter(|e| {
            matches!(
                e,
                PhysicsEvent::Damaged {
                    element: PlantElement::MainStem,
                    ..
                }
            )
        })
        .count();
    assert!(strikes <= 2, "{ev:?}");
}

#[test]
fn a_touched_fruit_is_pushed_and_stays_where_it_went() {
    // A second fruit hanging 24 mm beside the approach line: a blade grazes its shoulder.
    let mut f = plant();
    f.junctions.push(junction(2, [124.0, 560.0, 400.0]));
    f.solids.push(solid(
        PlantElement::Fruit,
        Some(2),
        7,
        [124.0, 560.0, 385.0],
        [124.0, 560.0, 330.0],
        12.0,
    ));
    let mut h = physics(f);
    drive(&mut h, &[[100.0, 450.0, 400.0], [100.0, 600.0, 400.0]]);
    let moved = h.field().junctions()[1].position_base_mm;
    assert!(moved[0] > 124.5, "pushed away from the jaws: {moved:?}");
    assert!(h.counts().pushes >= 1);
    assert_eq!(
        h.counts().damage_events,
        0,
        "a push within the swing is no damage"
    );
    // The junction the physics grips next is where the pushes left it: back out, line up
    // with it and advance straight onto it.
    drive(&mut h, &[[100.0, 450.0, 400.0]]);
    let now = h.field().junctions()[1].position_base_mm;
    assert!(now[0] >= moved[0], "{now:?}");
    drive(&mut h, &[[now[0], 450.0, now[2]]]);
    assert_eq!(h.close(&tool_at(now), 25.0), Some(6.0));
    assert_eq!(h.held(), Some(2));
    let pushed = events(&h)
        .iter()
        .filter(|e| {
            matches!(
                e,
                PhysicsEvent::Pushed {
                    pushed_fruit_id: 2,
                    ..
                }
            )
        })
        .count();
    assert!(pushed >= 1);
}

/// Property: on random plants (stem, branches, peduncles, fruit bodies, leaves), random
/// straight tool motions whose every solid keeps more than a clearance from every plant
/// capsule all along them leave no event at all: no damage, no push, no bent leaf, and
/// nothing moved. Only contact makes events.
#[test]
fn clear_paths_through_random_plants_make_no_events() {
    let mut x: u64 = 0x9e37_79b9_7f4a_7c15;
    let mut next = || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        (x >> 11) as f64 / (1u64 << 53) as f64
    };
    let cfg = HarvestPhysicsConfig::default();
    let tool = cfg.effector.solids();
    let clearance_mm = 1.0;
    let (mut tested, mut plants) = (0, 0);
    for _ in 0..60 {
        // A plant: a stem, then per fruit a branch out to its junction, a peduncle, a body
        // and a leaf nearby.
        let sx = next() * 400.0 - 100.0;
        let sy = next() * 300.0 + 600.0;
        let mut f = InMemoryField::default();
        f.solids.push(solid(
            PlantElement::MainStem,
            None,
            0,
            [sx, sy, 0.0],
            [sx, sy, 900.0],
            6.0,
        ));
        for k in 0..3u32 {
            let az = next() * std::f64::consts::TAU;
            let (rho, z) = (35.0 + next() * 75.0, 300.0 + next() * 400.0);
            let j = [sx + rho * az.cos(), sy + rho * az.sin(), z];
            let id = u64::from(k + 1);
            f.junctions.push(junction(id, j));
            let part = 1 + 4 * k as usize;
            let fruit = Some(k + 1);
            f.solids.extend([
                solid(
                    PlantElement::Branch,
                    None,
                    part,
                    [sx, sy, z + 40.0],
                    [j[0], j[1], j[2] + 30.0],
                    3.0,
                ),
                solid(
                    PlantElement::Peduncle,
                    fruit,
                    part + 1,
                    [j[0], j[1], j[2] + 30.0],
                    j,
                    3.0,
                ),
                solid(
                    PlantElement::Fruit,
                    fruit,
                    part + 2,
                    [j[0], j[1], j[2] - 25.0],
                    [j[0], j[1], j[2] - 90.0],
                    25.0,
                ),
                solid(
                    PlantElement::Leaf,
                    None,
                    part + 3,
                    [j[0], j[1], j[2] + 50.0],
                    [j[0] + 60.0 * az.sin(), j[1] - 60.0 * az.cos(), j[2] + 60.0],
                    8.0,
                ),
            ]);
        }
        plants += 1;
        for _ in 0..20 {
            let p = |next: &mut dyn FnMut() -> f64| {
                [
                    next() * 1000.0 - 400.0,
                    next() * 700.0 + 200.0,
                    next() * 700.0 + 100.0,
                ]
            };
            let (a, b) = (p(&mut next), p(&mut next));
            let (ta, tb) = (tool_at(a), tool_at(b));
            let clear = contact::sweep_poses(&ta, &tb, 1.0).iter().all(|t| {
                tool.iter().all(|e| {
                    let pa = (t * Point3::from(e.capsule.a)).coords;
                    let pb = (t * Point3::from(e.capsule.b)).coords;
                    f.solids.iter().all(|o| {
                        contact::segment_distance(pa.into(), pb.into(), o.capsule.a, o.capsule.b)
                            > e.capsule.radius_mm + o.capsule.radius_mm + clearance_mm
                    })
                })
            });
            if !clear {
                continue;
            }
            tested += 1;
            let before = f.junctions.clone();
            let mut h = HarvestPhysics::new(cfg.clone(), Box::new(f.clone()));
            drive(&mut h, &[a, b]);
            assert!(
                h.recorded().is_empty() && h.pending_events().next().is_none(),
                "{a:?} -> {b:?}: {:?} {:?}",
                h.recorded(),
                h.pending_events().collect::<Vec<_>>()
            );
            assert_eq!(h.counts(), HarvestCounts::default());
            assert_eq!(h.field().junctions(), before, "nothing moved");
        }
    }
    assert!(tested > 100, "{tested} clear paths on {plants} plants");
}

#[test]
fn leaves_bend_and_a_closing_jaw_on_a_leaf_cuts_it() {
    let mut f = plant();
    // A leaf hanging across the jaws at the junction.
    f.solids.push(solid(
        PlantElement::Leaf,
        None,
        8,
        [100.0, 606.0, 380.0],
        [100.0, 606.0, 395.0],
        3.0,
    ));
    let mut h = physics(f);
    drive(
        &mut h,
        &[
            [20.0, 400.0, 400.0],
            [20.0, 560.0, 400.0],
            [100.0, 560.0, 400.0],
            [100.0, 600.0, 400.0],
        ],
    );
    assert!(h.counts().leaves_bent >= 1);
    assert_eq!(h.close(&tool_at([100.0, 600.0, 400.0]), 25.0), Some(6.0));
    let ev = events(&h);
    assert!(
        ev.iter().any(|e| matches!(
            e,
            PhysicsEvent::Damaged {
                part: EffectorPart::Jaws,
                element: PlantElement::Leaf,
                stage: PickStage::Close,
                ..
            }
        )),
        "{ev:?}"
    );
    assert!(ev.iter().any(|e| matches!(
        e,
        PhysicsEvent::LeafBent {
            stage: PickStage::Approach,
            ..
        }
    )));
}
