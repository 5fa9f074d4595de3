//! Every number of the simulator in one serialisable place. Defaults follow the paper's
//! environment (`original-implementation.md` §1) and the rapier settings measured in
//! `physics-notes.md`; any field can be overridden from a TOML file.

use serde::{Deserialize, Serialize};
use std::path::PathBuf;

use crate::error::{Result, SimError};
use crate::grid::View;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    pub view: View,
    pub physics: PhysicsConfig,
    pub tray: TrayConfig,
    pub objects: ObjectConfig,
    pub drop: DropConfig,
    pub gripper: GripperConfig,
    pub camera: CameraConfig,
    pub episode: EpisodeConfig,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            view: View::default(),
            physics: PhysicsConfig::default(),
            tray: TrayConfig::default(),
            objects: ObjectConfig::default(),
            drop: DropConfig::default(),
            gripper: GripperConfig::default(),
            camera: CameraConfig::default(),
            episode: EpisodeConfig::default(),
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PhysicsConfig {
    /// Steps per second. 240 Hz is needed for stiff grasps (120 Hz: 64 % heuristic success).
    pub rate_hz: f32,
    pub solver_iterations: usize,
    /// rapier's length unit: objects are centimetre-sized.
    pub length_unit: f32,
    /// Contact natural frequency; rapier's 30 Hz default lets fingers sink millimetres.
    pub contact_hz: f32,
    /// Angular damping of objects: a work-around for rapier's rolling defect (physics-notes §4.2).
    pub angular_damping: f32,
    pub linear_damping: f32,
    /// Quasi-static test: the scene counts as settled once every object's fastest point
    /// has moved slower than this (m/s) for `settle_hold_s`.
    pub settle_speed: f32,
    pub settle_hold_s: f32,
    /// Upper bound on settling after the drop, and after each grasp attempt.
    pub settle_max_reset_s: f32,
    pub settle_max_attempt_s: f32,
}

impl Default for PhysicsConfig {
    fn default() -> Self {
        PhysicsConfig {
            rate_hz: 240.0,
            solver_iterations: 4,
            length_unit: 0.1,
            contact_hz: 120.0,
            angular_damping: 0.5,
            linear_damping: 0.0,
            settle_speed: 0.01,
            settle_hold_s: 0.25,
            settle_max_reset_s: 3.0,
            settle_max_attempt_s: 1.0,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrayConfig {
    /// Inner floor side, metres (the paper: 0.30).
    pub floor_size: f32,
    /// Wall incline from the ground, degrees (the original's inner walls: 70°).
    pub wall_angle_deg: f32,
    /// Height up to which walls are drawn in the images, metres.
    pub wall_height: f32,
    pub floor_friction: f32,
    /// The original's walls are frictionless, so objects slide to the floor.
    pub wall_friction: f32,
    /// RGB in [0, 1].
    pub color: [f32; 3],
}

impl Default for TrayConfig {
    fn default() -> Self {
        TrayConfig {
            floor_size: 0.30,
            wall_angle_deg: 70.0,
            wall_height: 0.1,
            floor_friction: 0.5,
            wall_friction: 0.0,
            color: [0.35, 0.35, 0.4],
        }
    }
}

/// Where the objects of an episode come from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObjectSource {
    /// The built-in random generator (boxes, cylinders, capsules, hulls, compounds).
    Procedural,
    /// Every `*.obj` of a folder is one object.
    MeshDir(PathBuf),
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ObjectConfig {
    pub source: ObjectSource,
    pub count: usize,
    /// Mass of mesh objects, kg (the paper: 0.15).
    pub mesh_mass: f32,
    /// Density of procedural objects, kg/m³ (20–100 g for the generated sizes).
    pub procedural_density: f32,
    pub friction: f32,
    /// Mesh objects keep at most this many convex parts (neighbouring parts are merged where
    /// that adds the least volume); contact cost grows with the number of part pairs.
    pub max_mesh_parts: usize,
    /// …and at most this many vertices per part (farthest-point decimation of the hull).
    pub max_part_vertices: usize,
    /// Object colours are drawn uniformly per channel from this range (the paper: [0.6, 1]).
    pub color_range: [f32; 2],
    /// Which box the paper's size bounds (second-largest edge ≤ 15 cm, volume ≤ 6e-4 m³,
    /// smallest edge ≥ 1.4 cm) are applied to when a mesh is brought to size.
    pub mesh_scale_rule: MeshScaleRule,
    /// With `mesh_scale_rule = "drop_pose"`: what PyBullet's `getAABB` adds on every side of a
    /// mesh's box, metres (its collision margins: +3 mm per side, bulletphysics/bullet3 #2328).
    pub aabb_padding: f32,
}

/// How a mesh object's scale is chosen (original-implementation.md §1.4).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MeshScaleRule {
    /// Once per mesh, on the box of the mesh in its own frame, at load time (the default
    /// until stop 57; runs written before then keep it).
    MeshFrame,
    /// The original code's rule: per dropped object, on its world-frame box at the drop pose
    /// (so an object dropped at 45° of yaw measures wider and is often shrunk further), with
    /// `aabb_padding` added on every side, as `pb.getAABB` reports it.
    DropPose,
}

impl Default for ObjectConfig {
    fn default() -> Self {
        ObjectConfig {
            source: ObjectSource::Procedural,
            count: 15,
            mesh_mass: 0.15,
            procedural_density: 600.0,
            friction: 0.6,
            max_mesh_parts: 8,
            max_part_vertices: 16,
            color_range: [0.6, 1.0],
            // The original's rule since stop 57 (docs/experiments.md): its objects are on
            // average 0.92 of the load-time rule's size, GraspNet 000 0.76.
            mesh_scale_rule: MeshScaleRule::DropPose,
            aabb_padding: 0.003,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DropOrientation {
    /// Yaw only (the paper); procedural shapes still come in random resting poses.
    Yaw,
    /// A uniformly random rotation.
    Full,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DropConfig {
    pub height: f32,
    /// Objects land within ± this of the tray centre in x and y.
    pub xy_range: f32,
    pub orientation: DropOrientation,
    /// Time between two drops.
    pub interval_s: f32,
}

impl Default for DropConfig {
    fn default() -> Self {
        DropConfig { height: 0.40, xy_range: 0.05, orientation: DropOrientation::Yaw, interval_s: 0.17 }
    }
}

/// How a grasp attempt is judged once the lift and hold are over.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "rule")]
pub enum SuccessRule {
    /// The object that rose the most, if it rose more than `gripper.success_rise`: the paper's
    /// "lifted more than 0.1 m above the table".
    Rise,
    /// The original code's test (original-implementation.md §1.7, step 6): the first object
    /// with at least `min_contacts` contact points against the fingers is held, and the
    /// original then carries it away rigidly whatever its height. An object that pivots down
    /// in the fingers but stays between them counts. The original lifts 10 cm with no hold
    /// (`lift_height = 0.10`, `hold_s = 0.0`) and counts 2 contact points.
    Held { min_contacts: usize },
}

/// How the grasp height comes from the heightmap (the agent outputs only x, y, θ).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "rule")]
pub enum ZRule {
    /// The paper's rule: mean of the (2·half+1)² patch at the pixel minus `offset`.
    Patch { half: usize, offset: f32, min: f32 },
    /// The original code's rule (§1.7): a strip along the closing direction (`length` px
    /// along it, `width` across), mean of its 3rd..12th highest values minus `offset`.
    Strip { length: usize, width: usize, offset: f32, min: f32 },
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GripperConfig {
    /// Maximum opening between the finger pads, metres. The default 0.10 is the top of the
    /// original KUKA gripper's estimated 9–10 cm (original-implementation.md §1.6, a rough
    /// derivation) and the width of the original's 32-px z-strip, and it fits the rescaled
    /// GraspNet-1B meshes as they come to rest: at 0.085 (the default until stop 54) object
    /// 000 lies flat 9.5 cm across and is almost never lifted, which alone cost the trained
    /// learner 0.095 of test success, more than the paper's whole failure rate. The open
    /// finger centres sit at ±5.5 cm, just outside q2's 32-px crop.
    pub max_opening: f32,
    /// Finger box: thickness along the closing axis, width across it, length. The default
    /// fingers are 1 cm square, as the original KUKA gripper's finger links (0.01 × 0.01 × 0.08).
    pub finger_size: [f32; 3],
    pub finger_mass: f32,
    pub finger_friction: f32,
    /// Force limit of each finger motor, N. Default 10 N. On the GraspNet-1B meshes 20 N is
    /// better: the learner's 1500-grasp networks, trained at 10 N, test +0.044 ± 0.011 higher
    /// at 20 N over 1000 test grasps (6 seeds, 6 of 6 up), three in five of the clutter grasps
    /// that closed on an object and lost it hold, and training at 20 N is level to 600 grasps.
    /// On the procedural scene it is much worse (the main job's networks 0.852 → 0.558 on 500
    /// test grasps, rounded objects squeezed out), and 30 N squeezes GraspNet objects out too
    /// (docs/experiments.md, stop 55), so the default stays. The original closes its revolute
    /// finger joints with PyBullet's torque limit 10 at a lever of about 0.14 m
    /// (original-implementation.md §1.6).
    pub finger_force: f32,
    pub close_speed: f32,
    pub approach_height: f32,
    pub descend_speed: f32,
    pub descend_slow_speed: f32,
    /// The last part of the descent is slow.
    pub slow_zone: f32,
    /// Force limit of the vertical drive, N: what a finger landing on something presses with
    /// before the descent gives up (the original's arm: position control, max force 200).
    pub push_force: f32,
    pub lift_height: f32,
    pub lift_speed: f32,
    pub hold_s: f32,
    /// An object counts as grasped once it has risen this much (the rise rule).
    pub success_rise: f32,
    /// How a grasp is judged after the lift: by how far an object rose (the default) or, as
    /// the original code does, by whether the fingers still hold one.
    pub success: SuccessRule,
    pub z_rule: ZRule,
    /// Torsional friction of the finger pads, as the lever of a soft-finger contact, metres:
    /// each finger resists the held object's turning about the closing axis with up to
    /// friction × `finger_force` (the grip's normal force) × this. Why: rapier has no spinning friction, and a flat pad
    /// touching a rounded hull meets it at a single point, so an object held off its centre
    /// of mass pivots freely between the fingers and swings out; a real rubber pad's contact
    /// patch resists that twist. 0 turns it off. Default 3 mm since stop 16 (a uniformly
    /// pressed 1-cm square pad's lever is 3.8 mm): the learner then trains to 0.649 training
    /// success over grasps 451–600 against 0.534 without it, 8 seeds (docs/experiments.md, "Pad torsion").
    pub pad_torsion_radius: f32,
}

impl Default for GripperConfig {
    fn default() -> Self {
        GripperConfig {
            max_opening: 0.10,
            finger_size: [0.01, 0.01, 0.05],
            finger_mass: 0.1,
            finger_friction: 1.0,
            finger_force: 10.0,
            close_speed: 0.15,
            approach_height: 0.10,
            descend_speed: 0.3,
            descend_slow_speed: 0.1,
            slow_zone: 0.03,
            push_force: 50.0,
            lift_height: 0.15,
            lift_speed: 0.3,
            hold_s: 0.25,
            success_rise: 0.1,
            success: SuccessRule::Rise,
            z_rule: ZRule::Patch { half: 2, offset: 0.03, min: 0.004 },
            pad_torsion_radius: 0.003,
        }
    }
}

/// Optional depth-sensor imperfections applied to the heightmap.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraConfig {
    /// Standard deviation of additive Gaussian height noise, metres (0 = off).
    pub noise_std: f32,
    /// Probability that a pixel has no reading; dropped pixels read 0 (the floor).
    pub dropout: f32,
}

impl Default for CameraConfig {
    fn default() -> Self {
        CameraConfig { noise_std: 0.0, dropout: 0.0 }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EpisodeConfig {
    pub max_attempts: usize,
    /// Height threshold of the action mask, metres.
    pub mask_threshold: f32,
    /// Dilation radius of the action mask, pixels.
    pub mask_dilation: usize,
    /// Reward of a success during which a finger collided (the paper's RGB experiments: 0.8);
    /// `None`: every success is worth 1.
    pub collision_reward: Option<f32>,
}

impl Default for EpisodeConfig {
    fn default() -> Self {
        EpisodeConfig { max_attempts: 30, mask_threshold: 0.005, mask_dilation: 4, collision_reward: None }
    }
}

impl SimConfig {
    /// The default scene with objects from a mesh folder.
    pub fn with_objects(mut self, dir: Option<PathBuf>) -> Self {
        if let Some(d) = dir {
            self.objects.source = ObjectSource::MeshDir(d);
        }
        self
    }

    /// Refuses any value that would make the simulation meaningless, hang or exhaust memory,
    /// naming the key. Why so many bounds: every number here comes from a user's TOML file,
    /// and a NaN drop height, an infinite noise level or a 100,000-px mask disk otherwise
    /// surfaces as a panic deep in the physics, an endless reset loop or an allocation abort
    /// (a bad-input audit at stop 48 found each of these). The ranges are generous: a
    /// factor of ten or more around every value the paper, the presets or docs/experiments.md use.
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(SimError::Config(m));
        let v = &self.view;
        finite_in("view.center[0]", v.center[0], -100.0, 100.0)?;
        finite_in("view.center[1]", v.center[1], -100.0, 100.0)?;
        positive_up_to("view.size", v.size, 10.0)?;
        if !(16..=1024).contains(&v.pixels) || 2 * v.action_border >= v.pixels {
            return bad(format!(
                "view: pixels {} must be in 16..=1024 and the action border {} less than half of them",
                v.pixels, v.action_border
            ));
        }
        let p = &self.physics;
        if !(p.rate_hz >= 30.0 && p.rate_hz <= 10_000.0) || !(1..=1000).contains(&p.solver_iterations) {
            return bad(format!(
                "physics: rate_hz {} must be in [30, 10000] and solver_iterations {} in 1..=1000",
                p.rate_hz, p.solver_iterations
            ));
        }
        positive_up_to("physics.length_unit", p.length_unit, 100.0)?;
        positive_up_to("physics.contact_hz", p.contact_hz, 100_000.0)?;
        finite_in("physics.angular_damping", p.angular_damping, 0.0, 1000.0)?;
        finite_in("physics.linear_damping", p.linear_damping, 0.0, 1000.0)?;
        positive_up_to("physics.settle_speed", p.settle_speed, 100.0)?;
        finite_in("physics.settle_hold_s", p.settle_hold_s, 0.0, 60.0)?;
        positive_up_to("physics.settle_max_reset_s", p.settle_max_reset_s, 600.0)?;
        positive_up_to("physics.settle_max_attempt_s", p.settle_max_attempt_s, 600.0)?;
        let t = &self.tray;
        if !(t.floor_size > 0.0 && t.floor_size <= v.size) {
            return bad(format!("tray.floor_size {} must be in (0, view.size = {}]", t.floor_size, v.size));
        }
        if !(t.wall_angle_deg > 10.0 && t.wall_angle_deg <= 90.0) {
            return bad(format!("tray.wall_angle_deg {} must be in (10, 90]", t.wall_angle_deg));
        }
        positive_up_to("tray.wall_height", t.wall_height, 10.0)?;
        finite_in("tray.floor_friction", t.floor_friction, 0.0, 100.0)?;
        finite_in("tray.wall_friction", t.wall_friction, 0.0, 100.0)?;
        colour("tray.color", &t.color)?;
        let o = &self.objects;
        if o.count == 0 || o.count > 200 {
            return bad(format!("objects.count {} must be in 1..=200", o.count));
        }
        let [lo, hi] = o.color_range;
        if !(0.0 <= lo && lo <= hi && hi <= 1.0) {
            return bad(format!("objects.color_range [{lo}, {hi}] must satisfy 0 ≤ lo ≤ hi ≤ 1"));
        }
        positive_up_to("objects.mesh_mass", o.mesh_mass, 1000.0)?;
        positive_up_to("objects.procedural_density", o.procedural_density, 100_000.0)?;
        finite_in("objects.friction", o.friction, 0.0, 100.0)?;
        if !(1..=256).contains(&o.max_mesh_parts) || !(4..=4096).contains(&o.max_part_vertices) {
            return bad(format!(
                "objects: max_mesh_parts {} must be in 1..=256 and max_part_vertices {} in 4..=4096",
                o.max_mesh_parts, o.max_part_vertices
            ));
        }
        finite_in("objects.aabb_padding", o.aabb_padding, 0.0, 0.05)?;
        let d = &self.drop;
        positive_up_to("drop.height", d.height, 10.0)?;
        finite_in("drop.xy_range", d.xy_range, 0.0, v.size)?;
        finite_in("drop.interval_s", d.interval_s, 0.0, 10.0)?;
        let g = &self.gripper;
        if !(g.max_opening > 0.01 && g.max_opening <= 1.0) {
            return bad(format!("gripper.max_opening {} must be in (0.01, 1] m", g.max_opening));
        }
        for (i, s) in g.finger_size.iter().enumerate() {
            positive_up_to(&format!("gripper.finger_size[{i}]"), *s, 1.0)?;
        }
        positive_up_to("gripper.finger_mass", g.finger_mass, 100.0)?;
        finite_in("gripper.finger_friction", g.finger_friction, 0.0, 100.0)?;
        positive_up_to("gripper.finger_force", g.finger_force, 10_000.0)?;
        positive_up_to("gripper.close_speed", g.close_speed, 100.0)?;
        positive_up_to("gripper.approach_height", g.approach_height, 10.0)?;
        positive_up_to("gripper.descend_speed", g.descend_speed, 100.0)?;
        positive_up_to("gripper.descend_slow_speed", g.descend_slow_speed, 100.0)?;
        finite_in("gripper.slow_zone", g.slow_zone, 0.0, 10.0)?;
        if !(g.push_force > 0.0 && g.push_force <= 1000.0) {
            return bad(format!("gripper.push_force {} must be in (0, 1000] N", g.push_force));
        }
        positive_up_to("gripper.lift_height", g.lift_height, 10.0)?;
        positive_up_to("gripper.lift_speed", g.lift_speed, 100.0)?;
        finite_in("gripper.hold_s", g.hold_s, 0.0, 60.0)?;
        positive_up_to("gripper.success_rise", g.success_rise, 10.0)?;
        if let SuccessRule::Held { min_contacts } = g.success {
            if !(1..=64).contains(&min_contacts) {
                return bad(format!("gripper.success: min_contacts {min_contacts} must be in 1..=64"));
            }
        }
        let (offset, min) = match g.z_rule {
            ZRule::Patch { half, offset, min } => {
                if half > 32 {
                    return bad(format!("gripper.z_rule: the patch's half {half} must be at most 32 px"));
                }
                (offset, min)
            }
            ZRule::Strip { length, width, offset, min } => {
                if !(1..=v.pixels).contains(&length) || !(1..=v.pixels).contains(&width) {
                    return bad(format!(
                        "gripper.z_rule: the strip's length {length} and width {width} must be in 1..={} px (view.pixels)",
                        v.pixels
                    ));
                }
                (offset, min)
            }
        };
        finite_in("gripper.z_rule.offset", offset, -1.0, 1.0)?;
        finite_in("gripper.z_rule.min", min, 0.0, 1.0)?;
        if !(0.0..=0.05).contains(&g.pad_torsion_radius) {
            return bad(format!("gripper.pad_torsion_radius {} must be in [0, 0.05] m (0 turns it off)", g.pad_torsion_radius));
        }
        let c = &self.camera;
        if !(0.0..1.0).contains(&c.dropout) {
            return bad(format!("camera.dropout {} must be in [0, 1)", c.dropout));
        }
        finite_in("camera.noise_std", c.noise_std, 0.0, 1.0)?;
        let e = &self.episode;
        if !(1..=100_000).contains(&e.max_attempts) {
            return bad(format!("episode.max_attempts {} must be in 1..=100000", e.max_attempts));
        }
        finite_in("episode.mask_threshold", e.mask_threshold, 0.0, 10.0)?;
        if e.mask_dilation > MAX_MASK_DILATION {
            return bad(format!("episode.mask_dilation {} must be at most {MAX_MASK_DILATION} px", e.mask_dilation));
        }
        if let Some(r) = e.collision_reward {
            finite_in("episode.collision_reward", r, 0.0, 1.0)?;
        }
        Ok(())
    }
}

/// The largest mask dilation radius accepted (pixels): the paper's is 4, and a disk past this
/// covers most of a 128-px view while its (2r+1)² kernel grows without use.
pub const MAX_MASK_DILATION: usize = 32;

/// `value` must be a finite number in [lo, hi].
fn finite_in(key: &str, value: f32, lo: f32, hi: f32) -> Result<()> {
    if value.is_finite() && (lo..=hi).contains(&value) {
        return Ok(());
    }
    Err(SimError::Config(format!("{key} = {value} must be a finite number in [{lo}, {hi}]")))
}

/// `value` must be a finite number in (0, hi].
fn positive_up_to(key: &str, value: f32, hi: f32) -> Result<()> {
    if value.is_finite() && value > 0.0 && value <= hi {
        return Ok(());
    }
    Err(SimError::Config(format!("{key} = {value} must be a finite number in (0, {hi}]")))
}

/// An RGB colour: three channels in [0, 1].
fn colour(key: &str, rgb: &[f32; 3]) -> Result<()> {
    for (i, c) in rgb.iter().enumerate() {
        finite_in(&format!("{key}[{i}]"), *c, 0.0, 1.0)?;
    }
    Ok(())
}
