//! A parallel-jaw gripper (by default the original KUKA gripper: 1-cm fingers, 10 cm
//! opening) on a compliant, force-limited vertical drive, like the original's
//! position-controlled arm (max force 200): a kinematic carriage follows the commanded path;
//! the palm hangs from it on a vertical spring motor whose force is capped at `push_force`,
//! so a finger landing on an object presses on it with at most that force (pushing light
//! neighbours aside) instead of being driven into it. The palm can move only vertically and
//! does not turn (its other axes are locked), so sideways it is as stiff as an arm. Two
//! dynamic fingers slide on force-limited prismatic motors. The palm has no collider of its
//! own; the fingers are in their own collision group, so they touch the world but not each
//! other.

use rapier3d::prelude::*;

use crate::config::{GripperConfig, SimConfig};
use crate::scene::{GRIPPER_GROUP, WORLD_GROUP};

/// Gap between the palm and the top of the fingers.
const PALM_GAP: f32 = 0.01;
/// Mass of the palm (it has no collider), kg.
const PALM_MASS: f32 = 0.5;
/// Spring of the vertical drive, N/m: the palm lags its carriage by 1 cm at 50 N, and a held
/// 0.15 kg object sags it by 0.3 mm. With the palm plus fingers (0.7 kg), ω = 85 rad/s, so
/// ω·dt = 0.35 at the default 240 Hz.
const DRIVE_STIFFNESS: f32 = 5000.0;
/// Near-critical damping of that spring for the palm plus the two fingers, N·s/m.
const DRIVE_DAMPING: f32 = 120.0;

#[derive(Clone, Debug)]
pub struct Gripper {
    /// The kinematic body moved along the commanded path.
    pub carriage: RigidBodyHandle,
    pub palm: RigidBodyHandle,
    pub fingers: [RigidBodyHandle; 2],
    pub finger_colliders: [ColliderHandle; 2],
    pub joints: [ImpulseJointHandle; 2],
    pub config: GripperConfig,
}

impl Gripper {
    /// Palm-frame x of a finger centre when fully open (finger 0 is on the −x side).
    pub fn open_offset(cfg: &GripperConfig) -> f32 {
        cfg.max_opening / 2.0 + cfg.finger_size[0] / 2.0
    }
    /// Palm-frame z of the finger centres.
    pub fn finger_drop(cfg: &GripperConfig) -> f32 {
        PALM_GAP + cfg.finger_size[2] / 2.0
    }
    /// Palm height above the fingertips.
    pub fn tip_depth(cfg: &GripperConfig) -> f32 {
        PALM_GAP + cfg.finger_size[2]
    }

    pub fn build(world: &mut PhysicsWorld, sim: &SimConfig) -> Gripper {
        let cfg = sim.gripper.clone();
        let carriage = world.insert_body(RigidBodyBuilder::kinematic_position_based().build());
        // The arm carries the gripper's weight: no gravity on the palm or the fingers.
        let palm = world.insert_body(
            RigidBodyBuilder::dynamic()
                .additional_mass(PALM_MASS)
                .enabled_translations(false, false, true)
                .lock_rotations()
                .gravity_scale(0.0)
                .can_sleep(false)
                .build(),
        );
        let drive = GenericJointBuilder::new(JointAxesMask::empty())
            .motor_model(JointAxis::LinZ, MotorModel::ForceBased)
            .motor_position(JointAxis::LinZ, 0.0, DRIVE_STIFFNESS, DRIVE_DAMPING)
            .motor_max_force(JointAxis::LinZ, cfg.push_force)
            .contacts_enabled(false);
        world.insert_impulse_joint(carriage, palm, drive);
        let [tx, ty, tz] = cfg.finger_size.map(|s| s / 2.0);
        let open = Self::open_offset(&cfg);
        let drop = Self::finger_drop(&cfg);
        let groups = InteractionGroups::new(GRIPPER_GROUP, WORLD_GROUP, InteractionTestMode::And);
        let mut fingers = [palm; 2];
        let mut finger_colliders = [ColliderHandle::invalid(); 2];
        let mut joints = [ImpulseJointHandle::invalid(); 2];
        for (i, side) in [-1.0f32, 1.0].into_iter().enumerate() {
            let body = world.insert_body(
                RigidBodyBuilder::dynamic()
                    .translation(Vector::new(side * open, 0.0, -drop))
                    .gravity_scale(0.0)
                    .can_sleep(false)
                    .build(),
            );
            let collider = ColliderBuilder::cuboid(tx, ty, tz)
                .mass(cfg.finger_mass)
                .friction(cfg.finger_friction)
                .friction_combine_rule(CoefficientCombineRule::Max)
                .collision_groups(groups);
            finger_colliders[i] = world.insert_collider(collider, Some(body));
            // Limits: fully open at ±open, closed when the pads meet in the middle.
            let limits = if side < 0.0 { [-open, -tx] } else { [tx, open] };
            let joint = PrismaticJointBuilder::new(Vector::X)
                .local_anchor1(Vector::new(0.0, 0.0, -drop))
                .local_anchor2(Vector::ZERO)
                .limits(limits)
                // Force-based, so that max_force really is the grip force (physics-notes §4.3).
                .motor_model(MotorModel::ForceBased)
                .motor_velocity(0.0, 1000.0)
                .motor_max_force(cfg.finger_force)
                .contacts_enabled(false);
            joints[i] = world.insert_impulse_joint(palm, body, joint);
            fingers[i] = body;
        }
        Gripper { carriage, palm, fingers, finger_colliders, joints, config: cfg }
    }

    /// Drives both fingers inwards (closing) or outwards (opening) at the configured speed.
    pub fn set_closing(&self, world: &mut PhysicsWorld, closing: bool) {
        let v = if closing { self.config.close_speed } else { -self.config.close_speed };
        for (i, side) in [-1.0f32, 1.0].into_iter().enumerate() {
            if let Some(j) = world.impulse_joints.get_mut(self.joints[i], true) {
                // Finger 0 (−x) closes towards +x, finger 1 towards −x.
                j.data.set_motor_velocity(JointAxis::LinX, -side * v, 1000.0);
            }
        }
    }

    /// Moves the gripper instantly to `pos` (the palm) with yaw `theta`, fingers fully open
    /// and everything at rest.
    pub fn teleport(&self, world: &mut PhysicsWorld, pos: Vector, theta: f32) {
        let pose = Pose::from_parts(pos, Rotation::from_rotation_z(theta));
        let c = &mut world.bodies[self.carriage];
        c.set_position(pose, true);
        c.set_next_kinematic_position(pose);
        let p = &mut world.bodies[self.palm];
        p.set_position(pose, true);
        p.set_linvel(Vector::ZERO, true);
        let open = Self::open_offset(&self.config);
        let drop = Self::finger_drop(&self.config);
        for (i, side) in [-1.0f32, 1.0].into_iter().enumerate() {
            let f = &mut world.bodies[self.fingers[i]];
            f.set_position(pose * Pose::from_translation(Vector::new(side * open, 0.0, -drop)), true);
            f.set_linvel(Vector::ZERO, true);
            f.set_angvel(Vector::ZERO, true);
        }
    }

    /// Commands the palm to `pos` for the next step: the carriage goes there; the palm follows
    /// unless something pushes back with more than `push_force`.
    pub fn move_palm(&self, world: &mut PhysicsWorld, pos: Vector) {
        world.bodies[self.carriage].set_next_kinematic_translation(pos);
    }

    /// Where the palm really is.
    pub fn palm_position(&self, world: &PhysicsWorld) -> Vector {
        world.bodies[self.palm].translation()
    }

    /// How far the palm lags its carriage when the drive pushes with its full force, metres.
    pub fn saturation_lag(&self) -> f32 {
        self.config.push_force / DRIVE_STIFFNESS
    }

    /// Opening between the finger pads, metres.
    pub fn opening(&self, world: &PhysicsWorld) -> f32 {
        let palm = *world.bodies[self.palm].position();
        let x: Vec<f32> =
            self.fingers.iter().map(|f| palm.inverse_transform_point(world.bodies[*f].translation()).x).collect();
        (x[1] - x[0]) - self.config.finger_size[0]
    }
}
