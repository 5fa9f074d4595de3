//! One grasp attempt: approach above the target, descend on a force-limited drive, close,
//! lift, and judge success by how far an object rose. Also the rule that turns the agent's
//! (x, y, θ) into a grasp height, since the agent never outputs z.

use rapier3d::prelude::*;
use serde::Serialize;
use std::collections::BTreeSet;

use crate::config::{SuccessRule, ZRule};
use crate::grid::Grid;
use crate::gripper::Gripper;
use crate::scene::Scene;

/// What happened in one attempt, physically.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct GraspReport {
    pub success: bool,
    /// The id of the lifted object (removed from the scene).
    pub object: Option<u16>,
    pub object_name: Option<String>,
    /// A finger touched the tray or an object on the way down, or the tray while closing.
    pub collision: bool,
    pub hit_tray: bool,
    pub hit_objects: Vec<u16>,
    /// The descent ended early: a finger pressed on something with the drive's full force
    /// and it did not give way.
    pub blocked: bool,
    /// The fingers closed completely: nothing was between them.
    pub closed_empty: bool,
    /// How far the lifted object turned between the fingers closing on it and the end of the
    /// hold, radians (None when nothing was lifted): an object that pivots in the grasp.
    pub turn_while_held: Option<f32>,
    /// Where the fingers stopped closing, metres between the pads (the opening they closed to).
    pub closed_opening: f32,
    /// The most any object rose above where it lay before the attempt, at any step of the lift
    /// and hold, metres (0 when the fingers closed on nothing). Why: it tells the failures that
    /// never raised what they closed on from the ones that lost it on the way up or in the hold.
    pub peak_rise: f32,
    /// Fingertip height aimed at, and reached.
    pub target_z: f32,
    pub reached_z: f32,
    /// Simulated time and physics steps, including the settle afterwards.
    pub sim_s: f32,
    pub steps: usize,
}

/// How much further than its saturation stretch the drive may lag before the palm counts as
/// blocked, metres.
const BLOCK_MARGIN: f32 = 0.005;
/// The palm has arrived when it is this close to its target, metres.
const ARRIVED: f32 = 0.001;
/// Steps for the contact to relax after a blocked descent (50 ms).
const RELAX_STEPS: usize = 12;
/// Steps the descent may take beyond the slow-speed travel time, for the palm to catch up.
const SETTLE_STEPS: usize = 24;

/// Records what the fingers touch this step: the tray, and the ids of objects.
fn touch_report(scene: &Scene, objects: &mut BTreeSet<u16>, tray: &mut bool) {
    for fc in scene.gripper.finger_colliders {
        for pair in scene.world.narrow_phase.contact_pairs_with(fc) {
            if !pair.has_any_active_contact() {
                continue;
            }
            let other = if pair.collider1 == fc { pair.collider2 } else { pair.collider1 };
            if scene.tray_colliders.contains(&other) {
                *tray = true;
            } else if let Some(i) = scene.object_index(other) {
                objects.insert(scene.objects[i].id);
            }
        }
    }
}

/// A contact point this close or closer counts for the held rule, metres. The manifold points
/// of a box hanging firmly between the pads after the lift read 0.7 mm apart with an 8.5 cm
/// opening and 1.3 mm with 10 cm (measured on `tests/physics.rs`'s held box; 1 mm judged it
/// dropped at 10 cm); Bullet, whose contact points the original counts, keeps manifold points
/// up to its 2 cm breaking threshold.
const HELD_CONTACT_MARGIN: f32 = 0.003;

/// Contact points between the fingers and a collider, over both fingers: the original's
/// `getContactPoints(robot, object)`, the points of the contact manifolds. Why not the
/// solver's active contacts: at the top of the lift they are often empty for an object that
/// hangs firmly between the pads (its manifold points are there, at penetration depth).
fn finger_contacts(scene: &Scene, collider: ColliderHandle) -> usize {
    scene
        .gripper
        .finger_colliders
        .iter()
        .filter_map(|&f| scene.world.narrow_phase.contact_pair(f, collider))
        .map(|p| p.manifolds().iter().map(|m| m.points.iter().filter(|c| c.dist <= HELD_CONTACT_MARGIN).count()).sum::<usize>())
        .sum()
}

/// The finger pads' torsional friction (`GripperConfig::pad_torsion_radius`), while the
/// fingers hold something: one joint per finger in contact with an object, free in every
/// direction but with a velocity motor about the closing axis whose torque is capped at
/// friction × finger force × radius. Solved with the contacts, so it holds a static load
/// (a brake applied as an impulse between steps does not: gravity turns a light object
/// back within the step). A joint goes as soon as its finger stops touching the object.
struct PadTwist {
    joints: Vec<(ColliderHandle, ColliderHandle, ImpulseJointHandle)>,
}

/// A finger touches a collider.
fn touching(scene: &Scene, finger: ColliderHandle, other: ColliderHandle) -> bool {
    scene.world.narrow_phase.contact_pair(finger, other).is_some_and(|p| p.has_any_active_contact())
}

impl PadTwist {
    fn grip(scene: &mut Scene) -> PadTwist {
        let g = &scene.config.gripper;
        let mut joints = Vec::new();
        if g.pad_torsion_radius <= 0.0 {
            return PadTwist { joints };
        }
        // The pads combine friction with the Max rule (gripper.rs).
        let torque = g.finger_friction.max(scene.config.objects.friction) * g.finger_force * g.pad_torsion_radius;
        for (finger_body, finger) in scene.gripper.fingers.into_iter().zip(scene.gripper.finger_colliders) {
            for i in 0..scene.objects.len() {
                let (body, collider) = (scene.objects[i].body, scene.objects[i].collider);
                if !touching(scene, finger, collider) {
                    continue;
                }
                // Both frames start at the finger's pose, so the motor's x axis is the closing
                // axis (the finger's x) and the joint exerts nothing until the object turns.
                let finger_pose = *scene.world.bodies[finger_body].position();
                let in_object = scene.world.bodies[body].position().inverse() * finger_pose;
                let joint = GenericJointBuilder::new(JointAxesMask::empty())
                    .local_frame1(Pose::IDENTITY)
                    .local_frame2(in_object)
                    .motor_model(JointAxis::AngX, MotorModel::ForceBased)
                    .motor_velocity(JointAxis::AngX, 0.0, 1000.0)
                    .motor_max_force(JointAxis::AngX, torque)
                    .contacts_enabled(true);
                let handle = scene.world.insert_impulse_joint(finger_body, body, joint);
                joints.push((finger, collider, handle));
            }
        }
        PadTwist { joints }
    }

    /// Drops the joints of fingers that no longer touch their object.
    fn release_lost(&mut self, scene: &mut Scene) {
        self.joints.retain(|&(finger, collider, handle)| {
            let kept = touching(scene, finger, collider);
            if !kept {
                scene.world.remove_impulse_joint(handle);
            }
            kept
        });
    }

    fn release(self, scene: &mut Scene) {
        for (_, _, handle) in self.joints {
            scene.world.remove_impulse_joint(handle);
        }
    }
}

impl Scene {
    /// Executes a top-down grasp with the fingertips aimed at height `z` at (x, y), closing
    /// along the direction θ (yaw; θ = 0 closes along world x).
    pub fn grasp(&mut self, x: f32, y: f32, z: f32, theta: f32) -> GraspReport {
        let g = self.config.gripper.clone();
        let hz = self.config.physics.rate_hz;
        let dt = 1.0 / hz;
        let depth = Gripper::tip_depth(&g);
        let start_steps = self.steps;
        let before: Vec<f32> = self.objects.iter().map(|o| self.world.bodies[o.body].translation().z).collect();
        let gripper = self.gripper.clone();

        // Approach: teleport above the target, fingers open.
        gripper.teleport(&mut self.world, Vector::new(x, y, z + g.approach_height + depth), theta);
        gripper.set_closing(&mut self.world, false);

        // Descend, fast then slow, on the force-limited drive. A finger that lands on
        // something presses on it with at most `push_force` (light objects slide away); once
        // the palm lags the carriage by more than the drive's saturation stretch plus
        // BLOCK_MARGIN, it is blocked there and the descent ends.
        let mut touched = BTreeSet::new();
        let mut hit_tray = false;
        let mut blocked = false;
        let target_palm = z + depth;
        let mut carriage_z = z + g.approach_height + depth;
        let block_lag = gripper.saturation_lag() + BLOCK_MARGIN;
        let max_steps = ((g.approach_height / g.descend_slow_speed) * hz).ceil() as usize + SETTLE_STEPS;
        for _ in 0..max_steps {
            let speed = if carriage_z - target_palm > g.slow_zone { g.descend_speed } else { g.descend_slow_speed };
            carriage_z = (carriage_z - speed * dt).max(target_palm);
            gripper.move_palm(&mut self.world, Vector::new(x, y, carriage_z));
            self.step();
            touch_report(self, &mut touched, &mut hit_tray);
            let palm_z = gripper.palm_position(&self.world).z;
            if palm_z - carriage_z > block_lag {
                blocked = true;
                break;
            }
            if palm_z - target_palm < ARRIVED {
                break;
            }
        }
        // Hold where the palm is, so that it stops pressing: after a block the contact,
        // pressed in by the full force, springs the palm back up by most of its depth.
        if blocked {
            let hold = gripper.palm_position(&self.world);
            for _ in 0..RELAX_STEPS {
                gripper.move_palm(&mut self.world, hold);
                self.step();
            }
        }
        let palm_at = gripper.palm_position(&self.world);
        let reached_z = palm_at.z - depth;
        gripper.move_palm(&mut self.world, palm_at);

        // Close until both fingers have stopped moving for a few steps.
        gripper.set_closing(&mut self.world, true);
        let close_limit = ((g.max_opening / g.close_speed) * hz).ceil() as usize + 48;
        let mut still = 0;
        let mut last = gripper.opening(&self.world);
        let mut ignore = BTreeSet::new();
        for _ in 0..close_limit {
            gripper.move_palm(&mut self.world, palm_at);
            self.step();
            touch_report(self, &mut ignore, &mut hit_tray);
            let now = gripper.opening(&self.world);
            still = if (now - last).abs() < 5e-5 { still + 1 } else { 0 };
            last = now;
            if still >= 8 {
                break;
            }
        }

        // Lift, unless the fingers closed on nothing.
        let closed_empty = last < 2e-3;
        let closed_on: Vec<Rotation> = self.objects.iter().map(|o| *self.world.bodies[o.body].rotation()).collect();
        let mut held = None;
        let mut peak_rise = 0.0f32;
        if !closed_empty {
            let mut twist = PadTwist::grip(self);
            let lift_steps = (g.lift_height / g.lift_speed * hz).ceil() as usize;
            let hold_steps = (g.hold_s * hz).ceil() as usize;
            for k in 1..=lift_steps + hold_steps {
                let up = (k.min(lift_steps) as f32 / lift_steps as f32) * g.lift_height;
                gripper.move_palm(&mut self.world, palm_at + Vector::new(0.0, 0.0, up));
                self.step();
                twist.release_lost(self);
                for (i, o) in self.objects.iter().enumerate() {
                    peak_rise = peak_rise.max(self.world.bodies[o.body].translation().z - before[i]);
                }
            }
            if let SuccessRule::Held { min_contacts } = g.success {
                held = (0..self.objects.len()).find(|&i| finger_contacts(self, self.objects[i].collider) >= min_contacts);
            }
            twist.release(self);
        }

        // Success: by the rise rule the object that rose the most, if it rose enough; by the
        // held rule the first one the fingers hold. It leaves the scene.
        let chosen = match g.success {
            SuccessRule::Rise => {
                let mut best: Option<(usize, f32)> = None;
                for (i, o) in self.objects.iter().enumerate() {
                    let rise = self.world.bodies[o.body].translation().z - before[i];
                    if rise > g.success_rise && best.is_none_or(|(_, r)| rise > r) {
                        best = Some((i, rise));
                    }
                }
                best.map(|(i, _)| i)
            }
            SuccessRule::Held { .. } => held,
        };
        let turn_while_held = chosen.map(|i| closed_on[i].angle_between(*self.world.bodies[self.objects[i].body].rotation()));
        let lifted = chosen.map(|i| self.remove_object(i));
        self.park_gripper();
        let settle_max = self.config.physics.settle_max_attempt_s;
        self.settle(settle_max);

        let hit_objects: Vec<u16> = touched.into_iter().collect();
        let steps = (self.steps - start_steps) as usize;
        GraspReport {
            success: lifted.is_some(),
            object: lifted.as_ref().map(|o| o.id),
            object_name: lifted.map(|o| o.name),
            collision: hit_tray || !hit_objects.is_empty(),
            hit_tray,
            hit_objects,
            blocked,
            closed_empty,
            turn_while_held,
            closed_opening: last,
            peak_rise,
            target_z: z,
            reached_z,
            sim_s: steps as f32 * dt,
            steps,
        }
    }
}

/// The grasp height (fingertip z) for a grasp at heightmap pixel (row, col) with angle θ.
pub fn grasp_height(heightmap: &Grid<f32>, row: f32, col: f32, theta: f32, rule: &ZRule) -> f32 {
    let (r0, c0) = (row.round() as i64, col.round() as i64);
    let at = |r: i64, c: i64| {
        let r = r.clamp(0, heightmap.rows as i64 - 1) as usize;
        let c = c.clamp(0, heightmap.cols as i64 - 1) as usize;
        heightmap[(r, c)]
    };
    match *rule {
        ZRule::Patch { half, offset, min } => {
            let h = half as i64;
            let mut sum = 0.0;
            let mut n = 0.0;
            for dr in -h..=h {
                for dc in -h..=h {
                    sum += at(r0 + dr, c0 + dc);
                    n += 1.0;
                }
            }
            (sum / n - offset).max(min)
        }
        ZRule::Strip { length, width, offset, min } => {
            // Sample the strip in its own frame: u along the closing direction, v across it.
            let (s, c) = theta.sin_cos();
            let mut vals = Vec::with_capacity(length * width);
            for i in 0..length {
                for j in 0..width {
                    let u = i as f32 - (length as f32 - 1.0) / 2.0;
                    let v = j as f32 - (width as f32 - 1.0) / 2.0;
                    let r = row + u * c - v * s;
                    let cc = col + u * s + v * c;
                    vals.push(at(r.round() as i64, cc.round() as i64));
                }
            }
            vals.sort_by(|a, b| b.total_cmp(a));
            let pick = &vals[2.min(vals.len() - 1)..12.min(vals.len())];
            let mean = if pick.is_empty() { vals[0] } else { pick.iter().sum::<f32>() / pick.len() as f32 };
            (mean - offset).max(min)
        }
    }
}
