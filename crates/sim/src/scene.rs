//! The physical world: a half-space tray, the objects and the gripper on rapier3d, with the
//! settings measured in physics-notes §3 (240 Hz, length unit 0.1, stiff contacts).

use rapier3d::prelude::*;

use crate::config::SimConfig;
use crate::gripper::Gripper;
use crate::render::{render, Drawable, Frame, TrayLook};
use crate::shape::{ObjectShape, RenderMesh};

/// Collision group of the world (tray and objects); the gripper is in its own group.
pub const WORLD_GROUP: Group = Group::GROUP_1;
pub const GRIPPER_GROUP: Group = Group::GROUP_2;

/// An object in the scene.
#[derive(Clone, Debug)]
pub struct SceneObject {
    /// 1-based id, as drawn in the id image; unique within an episode.
    pub id: u16,
    pub name: String,
    pub body: RigidBodyHandle,
    pub collider: ColliderHandle,
    pub mesh: RenderMesh,
    pub color: [f32; 3],
    /// Largest distance of the surface from the centre of mass, for point speeds.
    pub reach: f32,
}

pub struct Scene {
    pub world: PhysicsWorld,
    pub config: SimConfig,
    pub tray_colliders: Vec<ColliderHandle>,
    pub objects: Vec<SceneObject>,
    pub gripper: Gripper,
    /// Physics steps taken since the scene was built.
    pub steps: u64,
}

impl Scene {
    /// An empty tray with the gripper parked above it.
    pub fn new(config: &SimConfig) -> Scene {
        let mut world = PhysicsWorld::new();
        world.gravity = Vector::new(0.0, 0.0, -9.81);
        let p = &config.physics;
        let ip = &mut world.integration_parameters;
        ip.dt = 1.0 / p.rate_hz;
        ip.num_solver_iterations = p.solver_iterations;
        ip.length_unit = p.length_unit;
        ip.friction_model = FrictionModel::Coulomb;
        ip.contact_softness.natural_frequency = p.contact_hz;

        // The tray is made of half-spaces: on cuboid or trimesh floors rapier lets capsules and
        // cylinders roll forever (physics-notes §4.2).
        let t = &config.tray;
        let [cx, cy] = config.view.center;
        let groups = InteractionGroups::new(WORLD_GROUP, Group::ALL, InteractionTestMode::And);
        let floor = ColliderBuilder::new(SharedShape::halfspace(Vector::Z))
            .translation(Vector::new(cx, cy, 0.0))
            .friction(t.floor_friction)
            .collision_groups(groups);
        let mut tray_colliders = vec![world.insert_collider(floor, None)];
        let a = t.wall_angle_deg.to_radians();
        let half = t.floor_size / 2.0;
        for k in 0..4 {
            // A wall rising at angle a from the floor edge, turned k·90° about z; the half-space normal
            // points to the free side (into the tray).
            let rz = Rotation::from_rotation_z(k as f32 * std::f32::consts::FRAC_PI_2);
            let free_side = rz * Vector::new(-a.sin(), 0.0, a.cos());
            let wall = ColliderBuilder::new(SharedShape::halfspace(free_side))
                .translation(Vector::new(cx, cy, 0.0) + rz * Vector::new(half, 0.0, 0.0))
                .friction(t.wall_friction)
                .friction_combine_rule(CoefficientCombineRule::Min)
                .collision_groups(groups);
            tray_colliders.push(world.insert_collider(wall, None));
        }
        let gripper = Gripper::build(&mut world, config);
        let mut scene = Scene { world, config: config.clone(), tray_colliders, objects: Vec::new(), gripper, steps: 0 };
        scene.park_gripper();
        scene
    }

    /// An independent copy of the world in its current state, for trying an action without
    /// committing to it (oracle baselines, diagnostics). The pipelines are workspaces and
    /// start empty; everything that carries state (bodies, colliders, joints, contact
    /// manifolds with their warm-start impulses, islands, broad phase) is copied, so stepping
    /// the copy gives what stepping the original would (a test checks it).
    pub fn snapshot(&self) -> Scene {
        let w = &self.world;
        let world = PhysicsWorld {
            gravity: w.gravity,
            integration_parameters: w.integration_parameters,
            islands: w.islands.clone(),
            broad_phase: w.broad_phase.clone(),
            narrow_phase: w.narrow_phase.clone(),
            bodies: w.bodies.clone(),
            colliders: w.colliders.clone(),
            impulse_joints: w.impulse_joints.clone(),
            multibody_joints: w.multibody_joints.clone(),
            soft_bodies: w.soft_bodies.clone(),
            ..PhysicsWorld::default()
        };
        Scene {
            world,
            config: self.config.clone(),
            tray_colliders: self.tray_colliders.clone(),
            objects: self.objects.clone(),
            gripper: self.gripper.clone(),
            steps: self.steps,
        }
    }

    pub fn tray_look(&self) -> TrayLook {
        let t = &self.config.tray;
        TrayLook {
            center: self.config.view.center,
            half_floor: t.floor_size / 2.0,
            wall_slope: t.wall_angle_deg.to_radians().tan(),
            wall_height: t.wall_height,
            color: t.color,
        }
    }

    /// Adds a dynamic object at `pose`; `mass` overrides the density-derived mass.
    pub fn add_object(&mut self, shape: &ObjectShape, pose: Pose, color: [f32; 3], id: u16, mass: Option<f32>) {
        let body = RigidBodyBuilder::dynamic()
            .pose(pose)
            .angular_damping(self.config.physics.angular_damping)
            .linear_damping(self.config.physics.linear_damping)
            .build();
        let body = self.world.insert_body(body);
        let mut cb = ColliderBuilder::new(shape.collider_shape())
            .friction(self.config.objects.friction)
            .collision_groups(InteractionGroups::new(WORLD_GROUP, Group::ALL, InteractionTestMode::And));
        cb = match mass {
            Some(m) => cb.mass(m),
            None => cb.density(self.config.objects.procedural_density),
        };
        let collider = self.world.insert_collider(cb, Some(body));
        let mesh = shape.render_mesh();
        let com = self.world.bodies[body].local_center_of_mass();
        let reach = mesh.vertices.iter().map(|v| (*v - com).length()).fold(0.0, f32::max);
        self.objects.push(SceneObject { id, name: shape.name.clone(), body, collider, mesh, color, reach });
    }

    pub fn remove_object(&mut self, index: usize) -> SceneObject {
        let o = self.objects.remove(index);
        self.world.remove_body(o.body);
        o
    }

    pub fn object_index(&self, collider: ColliderHandle) -> Option<usize> {
        self.objects.iter().position(|o| o.collider == collider)
    }

    pub fn step(&mut self) {
        self.world.step();
        self.steps += 1;
    }

    /// How far any object's surface may have moved since `then`, metres (an upper bound:
    /// centre displacement plus rotation angle times reach).
    fn max_point_motion(&self, then: &[Pose]) -> f32 {
        self.objects
            .iter()
            .zip(then)
            .map(|(o, p0)| {
                let p1 = self.world.bodies[o.body].position();
                let turn = p0.rotation.angle_between(p1.rotation);
                (p1.translation - p0.translation).length() + turn * o.reach
            })
            .fold(0.0, f32::max)
    }

    /// Steps until the scene is quasi-static or `max_s` has passed; returns the steps taken
    /// and whether it settled. Quasi-static: over a window of `settle_hold_s`, no surface
    /// point moved faster than `settle_speed` on average. Instantaneous velocities do not
    /// work here: resting hulls keep a few mm/s of contact-correction velocity and small
    /// periodic kicks, so they never fall asleep by themselves. A settled scene is put to
    /// sleep, which also makes later steps cheap; contacts wake objects up again.
    pub fn settle(&mut self, max_s: f32) -> (usize, bool) {
        let p = &self.config.physics;
        let hz = p.rate_hz;
        let window = ((p.settle_hold_s * hz).ceil() as usize).max(1);
        let limit = (max_s * hz).ceil() as usize;
        let allowed = p.settle_speed * window as f32 / hz;
        let mut taken = 0;
        while taken < limit {
            let then: Vec<Pose> = self.objects.iter().map(|o| *self.world.bodies[o.body].position()).collect();
            let n = window.min(limit - taken);
            for _ in 0..n {
                self.step();
            }
            taken += n;
            if n == window && self.max_point_motion(&then) < allowed {
                for o in &self.objects {
                    self.world.bodies[o.body].sleep();
                }
                return (taken, true);
            }
        }
        (taken, false)
    }

    /// Puts the gripper far above the tray, open, out of the way of objects and cameras.
    pub fn park_gripper(&mut self) {
        let [cx, cy] = self.config.view.center;
        let gripper = self.gripper.clone();
        gripper.teleport(&mut self.world, Vector::new(cx, cy, 2.0), 0.0);
        gripper.set_closing(&mut self.world, false);
    }

    /// Renders the objects (the gripper is not drawn; it is parked while observing).
    pub fn render(&self) -> Frame {
        let look = self.tray_look();
        render(
            &self.config.view,
            &look,
            self.objects.iter().map(|o| Drawable {
                pose: *self.world.bodies[o.body].position(),
                mesh: &o.mesh,
                color: o.color,
                id: o.id,
            }),
        )
    }

    /// The first object whose centre has left the workspace square, if any.
    pub fn escaped_object(&self) -> Option<u16> {
        self.objects.iter().find_map(|o| {
            let t = self.world.bodies[o.body].translation();
            (!self.config.view.contains_world(t.x, t.y) || !t.is_finite()).then_some(o.id)
        })
    }
}
