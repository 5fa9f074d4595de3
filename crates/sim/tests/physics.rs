//! Regression tests for the two rapier defects (physics-notes §4), and grasps on known scenes.

use rapier3d::prelude::*;
use sim::config::SimConfig;
use sim::scene::Scene;
use sim::shape::ObjectShape;
use sim::{BinPickingEnv, GraspAction, GraspEnv};
use std::f32::consts::FRAC_PI_2;

const GREY: [f32; 3] = [0.8, 0.8, 0.8];

/// A body lying on the tray floor, started rolling at 5 cm/s, must come to rest.
fn comes_to_rest(shape: SharedShape, lying: Rotation, radius: f32) -> (f32, f32) {
    let cfg = SimConfig::default();
    let mut scene = Scene::new(&cfg);
    let obj = ObjectShape::single("probe", shape);
    scene.add_object(&obj, Pose::from_parts(Vector::new(0.0, 0.0, radius), lying), GREY, 1, None);
    let b = scene.objects[0].body;
    // Rolling about the body's axis, which lies along world y: v = ω × r.
    scene.world.bodies[b].set_linvel(Vector::new(0.05, 0.0, 0.0), true);
    scene.world.bodies[b].set_angvel(Vector::new(0.0, 0.05 / radius, 0.0), true);
    for _ in 0..(10 * 240) {
        scene.step();
    }
    let body = &scene.world.bodies[b];
    (body.linvel().length(), body.translation().x)
}

#[test]
fn lying_cylinder_comes_to_rest() {
    // parry's cylinder axis is y: identity already lies on its side along world y.
    let (v, x) = comes_to_rest(SharedShape::cylinder(0.03, 0.02), Rotation::IDENTITY, 0.02);
    assert!(v < 1e-3, "cylinder still moving at {v} m/s after 10 s (rapier rolling defect)");
    assert!(x.abs() < 0.25, "cylinder rolled {x} m before stopping");
}

#[test]
fn lying_capsule_comes_to_rest() {
    let (v, x) = comes_to_rest(SharedShape::capsule_y(0.02, 0.015), Rotation::IDENTITY, 0.015);
    assert!(v < 1e-3, "capsule still moving at {v} m/s after 10 s (rapier rolling defect)");
    assert!(x.abs() < 0.25, "capsule rolled {x} m before stopping");
}

/// A cylinder dropped on the floor settles lying down; the camera must see its top at 2r.
#[test]
fn settled_cylinder_renders_at_its_true_height() {
    let cfg = SimConfig::default();
    let mut env = BinPickingEnv::new(cfg).unwrap();
    let r = 0.025;
    let obj = ObjectShape::single("cyl", SharedShape::cylinder(0.04, r));
    let pose = Pose::from_parts(Vector::new(0.0, 0.0, 0.05), Rotation::from_rotation_z(0.3));
    env.reset_with_objects(0, &[(obj, pose, GREY, None)]).unwrap();
    let obs = env.observe();
    let top = sim::grid::object_top(&obs.heightmap, &obs.ids, 1);
    assert!((top - 2.0 * r).abs() < 1e-3, "rendered top {top}, analytic {}", 2.0 * r);
}

fn box_shape(x: f32, y: f32, z: f32) -> ObjectShape {
    ObjectShape::single("box", SharedShape::cuboid(x / 2.0, y / 2.0, z / 2.0))
}

fn env_with(objects: &[(ObjectShape, Pose)]) -> BinPickingEnv {
    env_in(SimConfig::default(), objects)
}

/// `env_with` under a given simulator config.
fn env_in(cfg: SimConfig, objects: &[(ObjectShape, Pose)]) -> BinPickingEnv {
    let mut env = BinPickingEnv::new(cfg).unwrap();
    let placed: Vec<_> = objects.iter().map(|(o, p)| (o.clone(), *p, GREY, Some(0.1))).collect();
    env.reset_with_objects(7, &placed).unwrap();
    env
}

/// Pixel of a world point (nearest centre).
fn pixel(env: &BinPickingEnv, x: f32, y: f32) -> (f32, f32) {
    let [r, c] = env.view().world_to_pixel(x, y);
    (r, c)
}

#[test]
fn centred_box_is_grasped_and_removed() {
    let mut env = env_with(&[(box_shape(0.03, 0.05, 0.04), Pose::from_translation(Vector::new(0.0, 0.0, 0.02)))]);
    let (r, c) = pixel(&env, 0.0, 0.0);
    let before = env.observe().clone();
    let out = env.step(GraspAction { row: r, col: c, theta: 0.0 }).unwrap();
    assert!(out.report.success, "{:?}", out.report);
    assert_eq!(out.report.object, Some(1));
    assert_eq!(out.reward, 1.0);
    // The box rose with the fingers, most of the 15 cm lift, and the fingers closed on its 3 cm side.
    assert!(out.report.peak_rise > 0.12 && out.report.peak_rise < 0.16, "{:?}", out.report);
    assert!((out.report.closed_opening - 0.03).abs() < 0.005, "{:?}", out.report);
    assert_eq!(env.objects_left(), 0);
    assert_eq!(env.done(), Some(sim::DoneReason::TrayEmpty));
    // Nothing is left in view: no object's id; where the box was, the floor; elsewhere (the
    // tray's walls) the heights as before the grasp.
    let obs = env.observe();
    assert!(obs.ids.data.iter().all(|i| *i == 0), "an object id is still rendered");
    let mut box_pixels = 0;
    for ((h, h0), id0) in obs.heightmap.data.iter().zip(&before.heightmap.data).zip(&before.ids.data) {
        if *id0 != 0 {
            box_pixels += 1;
            assert!(*h < 1e-6, "the floor under the removed box reads {h} m");
        } else {
            assert!((h - h0).abs() < 1e-6, "a pixel off the box changed from {h0} to {h} m");
        }
    }
    assert!(box_pixels > 100, "the box covered {box_pixels} pixels before the grasp");
}

/// The original code's success test (`gripper.success = {rule = "held"}`): after the lift the
/// fingers must still hold the object. A box between the pads is held and removed; the same
/// grasp with frictionless pads and object closes on the box, which then slides out on the way
/// up: it is judged a failure, so the rule is not "the fingers closed on something".
#[test]
fn the_held_rule_counts_an_object_still_between_the_fingers() {
    let held_cfg = |frictionless: bool| {
        let mut c = SimConfig::default();
        c.gripper.success = sim::config::SuccessRule::Held { min_contacts: 2 };
        c.gripper.lift_height = 0.10;
        c.gripper.hold_s = 0.0;
        if frictionless {
            c.gripper.finger_friction = 0.0;
            c.objects.friction = 0.0;
            c.gripper.pad_torsion_radius = 0.0;
        }
        c
    };
    for frictionless in [false, true] {
        let mut env = env_in(held_cfg(frictionless), &[(box_shape(0.03, 0.05, 0.04), Pose::from_translation(Vector::new(0.0, 0.0, 0.02)))]);
        let (r, c) = pixel(&env, 0.0, 0.0);
        let out = env.step(GraspAction { row: r, col: c, theta: 0.0 }).unwrap();
        assert!(!out.report.closed_empty && !out.report.blocked, "the fingers must close on the box: {:?}", out.report);
        assert_eq!(out.report.success, !frictionless, "frictionless {frictionless}: {:?}", out.report);
        assert_eq!(env.objects_left(), if frictionless { 1 } else { 0 });
        // The frictionless box is closed on and never raised: the failures that `peak_rise` tells apart.
        assert_eq!(out.report.peak_rise < 0.01, frictionless, "frictionless {frictionless}: {:?}", out.report);
    }
    // On the empty floor the fingers close on nothing and nothing is held.
    let mut env = env_in(held_cfg(false), &[(box_shape(0.03, 0.05, 0.04), Pose::from_translation(Vector::new(0.08, 0.08, 0.02)))]);
    let (r, c) = pixel(&env, -0.06, -0.06);
    let out = env.step(GraspAction { row: r, col: c, theta: 0.0 }).unwrap();
    assert!(!out.report.success && out.report.closed_empty, "{:?}", out.report);
}

#[test]
fn grasp_on_empty_floor_fails_and_closes_empty() {
    let mut env = env_with(&[(box_shape(0.03, 0.05, 0.04), Pose::from_translation(Vector::new(0.08, 0.08, 0.02)))]);
    let (r, c) = pixel(&env, -0.06, -0.06);
    let out = env.step(GraspAction { row: r, col: c, theta: 0.0 }).unwrap();
    assert!(!out.report.success);
    assert!(out.report.closed_empty, "{:?}", out.report);
    assert_eq!(out.report.peak_rise, 0.0, "nothing is lifted after closing on nothing");
    assert!(out.report.closed_opening < 2e-3, "{:?}", out.report);
    assert_eq!(out.reward, 0.0);
    assert_eq!(env.objects_left(), 1);
}

/// θ = 0 closes along world x (image rows): a box 3 cm along x and 12 cm along y (wider than
/// the 10 cm opening) is grasped at θ = 0 and cannot be at θ = π/2.
#[test]
fn grasp_angle_convention_is_physical() {
    let b = box_shape(0.03, 0.12, 0.04);
    let pose = Pose::from_translation(Vector::new(0.0, 0.0, 0.02));
    let mut env = env_with(&[(b.clone(), pose)]);
    let (r, c) = pixel(&env, 0.0, 0.0);
    let across = env.step(GraspAction { row: r, col: c, theta: 0.0 }).unwrap();
    assert!(across.report.success, "θ = 0 should close across the 3 cm side: {:?}", across.report);

    let mut env = env_with(&[(b.clone(), pose)]);
    let along = env.step(GraspAction { row: r, col: c, theta: FRAC_PI_2 }).unwrap();
    assert!(!along.report.success, "θ = π/2 cannot close across 12 cm: {:?}", along.report);

    // The same box turned by +π/2 (yaw) is grasped at θ = π/2.
    let turned = Pose::from_parts(pose.translation, Rotation::from_rotation_z(FRAC_PI_2));
    let mut env = env_with(&[(b, turned)]);
    let out = env.step(GraspAction { row: r, col: c, theta: FRAC_PI_2 }).unwrap();
    assert!(out.report.success, "{:?}", out.report);
}

#[test]
fn bad_actions_are_refused_by_name() {
    let mut env = env_with(&[(box_shape(0.03, 0.05, 0.04), Pose::from_translation(Vector::new(0.0, 0.0, 0.02)))]);
    for (a, needle) in [
        (GraspAction { row: f32::NAN, col: 60.0, theta: 0.0 }, "non-finite"),
        (GraspAction { row: 60.0, col: 60.0, theta: f32::INFINITY }, "non-finite"),
        (GraspAction { row: 200.0, col: 60.0, theta: 0.0 }, "outside"),
        (GraspAction { row: 10.0, col: -3.0, theta: 0.0 }, "outside"),
    ] {
        let e = env.step(a).unwrap_err().to_string();
        assert!(e.contains(needle), "{e}");
    }
    assert_eq!(env.attempts(), 0, "refused actions are not attempts");
    let (r, c) = pixel(&env, 0.0, 0.0);
    env.step(GraspAction { row: r, col: c, theta: 0.0 }).unwrap();
    let e = env.step(GraspAction { row: r, col: c, theta: 0.0 }).unwrap_err().to_string();
    assert!(e.contains("episode is over"), "{e}");
}

#[test]
fn invalid_configs_are_refused_by_name() {
    let mut c = SimConfig::default();
    c.objects.count = 0;
    assert!(BinPickingEnv::new(c).err().unwrap().to_string().contains("objects.count"));
    let mut c = SimConfig::default();
    c.camera.dropout = 1.5;
    assert!(BinPickingEnv::new(c).err().unwrap().to_string().contains("dropout"));
    let mut c = SimConfig::default();
    c.physics.rate_hz = f32::NAN;
    assert!(BinPickingEnv::new(c).err().unwrap().to_string().contains("rate_hz"));
    let mut c = SimConfig::default();
    c.gripper.pad_torsion_radius = f32::NAN;
    assert!(BinPickingEnv::new(c).err().unwrap().to_string().contains("pad_torsion_radius"));
    // The values a bad-input audit (stop 48) found panicking, hanging or exhausting memory
    // before validation refused them, each refused by its key before any physics runs.
    use sim::config::ZRule;
    let cases: Vec<(&str, Box<dyn Fn(&mut SimConfig)>)> = vec![
        ("camera.noise_std", Box::new(|c| c.camera.noise_std = f32::INFINITY)),
        ("z_rule", Box::new(|c| c.gripper.z_rule = ZRule::Strip { length: 0, width: 0, offset: 0.03, min: 0.0 })),
        ("z_rule", Box::new(|c| c.gripper.z_rule = ZRule::Patch { half: 100_000, offset: 0.03, min: 0.004 })),
        ("z_rule.offset", Box::new(|c| c.gripper.z_rule = ZRule::Patch { half: 2, offset: f32::NAN, min: 0.004 })),
        ("episode.mask_dilation", Box::new(|c| c.episode.mask_dilation = 100_000)),
        ("view: pixels", Box::new(|c| c.view.pixels = 100_000)),
        ("view: pixels", Box::new(|c| c.view.pixels = 9)),
        ("drop.height", Box::new(|c| c.drop.height = f32::NAN)),
        ("drop.xy_range", Box::new(|c| c.drop.xy_range = -0.01)),
        ("drop.interval_s", Box::new(|c| c.drop.interval_s = 1e9)),
        ("gripper.finger_size[0]", Box::new(|c| c.gripper.finger_size[0] = f32::INFINITY)),
        ("physics.length_unit", Box::new(|c| c.physics.length_unit = 0.0)),
        ("physics.settle_speed", Box::new(|c| c.physics.settle_speed = f32::NAN)),
        ("objects.mesh_mass", Box::new(|c| c.objects.mesh_mass = f32::INFINITY)),
        ("objects: max_mesh_parts", Box::new(|c| c.objects.max_mesh_parts = 0)),
        ("tray.color[0]", Box::new(|c| c.tray.color = [f32::NAN, 2.0, -1.0])),
        ("episode.collision_reward", Box::new(|c| c.episode.collision_reward = Some(f32::NAN))),
        ("view.center[0]", Box::new(|c| c.view.center[0] = f32::INFINITY)),
        ("gripper.success", Box::new(|c| c.gripper.success = sim::config::SuccessRule::Held { min_contacts: 0 })),
    ];
    for (key, set) in cases {
        let mut c = SimConfig::default();
        set(&mut c);
        let e = BinPickingEnv::new(c).err().unwrap_or_else(|| panic!("a bad {key} was accepted")).to_string();
        assert!(e.contains(key), "the error for a bad {key} must name it: {e}");
    }
}

/// Scripted scenes are checked like configs: a non-finite pose or a mass that is not a finite
/// number > 0 is refused by the object's index, before rapier is handed a body it cannot
/// integrate.
#[test]
fn scripted_objects_with_bad_poses_or_masses_are_refused() {
    let mut env = BinPickingEnv::new(SimConfig::default()).unwrap();
    let at = Pose::from_translation(Vector::new(0.0, 0.0, 0.02));
    let cube = box_shape(0.03, 0.03, 0.03);
    for mass in [f32::NAN, 0.0, -1.0, f32::INFINITY] {
        let e = env.reset_with_objects(11, &[(cube.clone(), at, GREY, Some(0.1)), (cube.clone(), at, GREY, Some(mass))]).unwrap_err().to_string();
        assert!(e.contains("object 1") && e.contains("mass"), "mass {mass}: {e}");
    }
    let e = env.reset_with_objects(11, &[(cube.clone(), Pose::from_translation(Vector::new(f32::NAN, 0.0, 0.02)), GREY, None)]).unwrap_err().to_string();
    assert!(e.contains("object 0") && e.contains("non-finite pose"), "{e}");
    env.reset_with_objects(11, &[(cube, at, GREY, Some(0.1))]).unwrap();
}

/// A finger that lands on top of a block resting on the floor cannot push it down: the
/// force-limited drive stops there (it is not driven into the block), reports the descent as
/// blocked, and the block is neither pressed into the floor nor lifted.
#[test]
fn finger_landing_on_a_block_is_stopped_by_it() {
    // θ = 0: the fingers open along x to ±(5 cm + 0.5 cm); the block is under the +x finger.
    let x = sim::gripper::Gripper::open_offset(&SimConfig::default().gripper);
    let mut env = env_with(&[(box_shape(0.04, 0.04, 0.04), Pose::from_translation(Vector::new(x, 0.0, 0.02)))]);
    let (r, c) = pixel(&env, 0.0, 0.0);
    let out = env.step(GraspAction { row: r, col: c, theta: 0.0 }).unwrap();
    let rep = &out.report;
    assert!(rep.blocked && !rep.success, "{rep:?}");
    assert!(rep.target_z < 0.01, "the grasp aimed at the floor: {rep:?}");
    assert!((rep.reached_z - 0.04).abs() < 3e-3, "fingertips stopped at {} m, block top at 0.04 m", rep.reached_z);
    assert_eq!(env.objects_left(), 1);
    let z = env.scene().world.bodies[env.scene().objects[0].body].translation().z;
    assert!((z - 0.02).abs() < 1.5e-3, "block centre at {z} m after the attempt (0.02 m resting)");
}

/// A "lollipop": a 2-cm ball with a 10-cm stick, whose centre of mass lies 2 cm along the
/// stick from the ball's centre. Grasped at the ball across the stick, each flat pad meets the
/// ball at one point, so nothing but the pads' torsional friction keeps the stick from
/// swinging down about the closing axis (rapier has no spinning friction: physics-notes §4).
fn lollipop_turn(pad_torsion_radius: f32) -> sim::grasp::GraspReport {
    let mut cfg = SimConfig::default();
    cfg.gripper.pad_torsion_radius = pad_torsion_radius;
    let stick = 0.1;
    let obj = ObjectShape {
        name: "lollipop".into(),
        parts: vec![
            sim::shape::Part { pose: Pose::IDENTITY, shape: SharedShape::ball(0.02) },
            sim::shape::Part {
                pose: Pose::from_translation(Vector::new(0.0, 0.02 + stick / 2.0, 0.0)),
                shape: SharedShape::cuboid(0.006, stick / 2.0, 0.006),
            },
        ],
    };
    let mut env = BinPickingEnv::new(cfg).unwrap();
    let pose = Pose::from_parts(Vector::new(0.0, -0.03, 0.03), Rotation::from_rotation_z(0.4));
    env.reset_with_objects(1, &[(obj, pose, GREY, Some(0.15))]).unwrap();
    let at = *env.scene().world.bodies[env.scene().objects[0].body].position();
    let [row, col] = env.view().world_to_pixel(at.translation.x, at.translation.y);
    let along = at.rotation * Vector::Y;
    let theta = along.y.atan2(along.x) + FRAC_PI_2;
    env.step(GraspAction { row, col, theta }).unwrap().report
}

#[test]
fn pad_torsion_holds_an_object_grasped_off_its_centre_of_mass() {
    let held = lollipop_turn(0.003);
    assert!(held.success, "{held:?}");
    let turn = held.turn_while_held.unwrap();
    assert!(turn < 0.05, "the lollipop turned {turn} rad in a grasp with pad torsion");
    // Without it the stick swings down in the fingers: the rapier behaviour the pad model
    // corrects (if a rapier upgrade adds spinning friction, this is where it shows).
    let free = lollipop_turn(0.0);
    let turn = free.turn_while_held.unwrap_or(f32::INFINITY);
    assert!(turn > 0.5, "without pad torsion the lollipop turned only {turn} rad: {free:?}");
}

/// A heuristic that finds no candidate in any scene stops with an error after a bounded number
/// of fresh scenes instead of resetting forever.
#[test]
fn a_heuristic_without_candidates_stops_with_an_error() {
    let mut c = SimConfig::default();
    c.objects.count = 2;
    let mut env = BinPickingEnv::new(c).unwrap();
    let blind = sim::Heuristic { min_pixels: usize::MAX, ..Default::default() };
    let e = sim::heuristic::run_heuristic(&mut env, &blind, 3, 5).unwrap_err();
    assert!(matches!(e, sim::SimError::Stalled(_)), "{e}");
    assert!(e.to_string().contains("no grasp candidate in 20 fresh scenes in a row (seeds 5..25)"), "{e}");
}
