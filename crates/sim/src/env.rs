//! The environment interface the learner (and later a real robot) drives:
//! `reset(seed)`, `observe()`, `action_mask()`, `step(action)`, `done()`.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};
use rapier3d::prelude::*;
use serde::Serialize;
use std::time::Instant;

use crate::config::{DropOrientation, MeshScaleRule, ObjectSource, SimConfig};
use crate::error::{Result, SimError};
use crate::grasp::{grasp_height, GraspReport};
use crate::grid::{Grid, View};
use crate::mask::action_mask;
use crate::mesh::{load_dir, paper_scale_padded};
use crate::procedural::random_object;
use crate::render::Frame;
use crate::scene::Scene;
use crate::shape::ObjectShape;

/// A top-down grasp: a heightmap pixel (fractional positions allowed; integers are pixel
/// centres) and the closing direction θ in radians (see `grid` for the convention).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, serde::Deserialize)]
pub struct GraspAction {
    pub row: f32,
    pub col: f32,
    pub theta: f32,
}

impl GraspAction {
    /// θ of angle index `angle` out of `angles` evenly spaced over [0, π): the learner's
    /// discrete closing directions (a parallel-jaw grasp at θ + π is the same grasp).
    pub fn theta_of(angle: usize, angles: usize) -> f32 {
        angle as f32 * std::f32::consts::PI / angles as f32
    }

    /// The grasp at pixel centre (row, col) along angle index `angle` of `angles`.
    pub fn at_pixel(row: usize, col: usize, angle: usize, angles: usize) -> GraspAction {
        GraspAction { row: row as f32, col: col as f32, theta: Self::theta_of(angle, angles) }
    }
}

/// What the sensors see: heightmap (metres above the floor, with the configured noise),
/// RGB, and object ids (0 = tray).
pub type Observation = Frame;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum DoneReason {
    TrayEmpty,
    MaxAttempts,
    ObjectLeftWorkspace,
}

#[derive(Clone, Debug, Serialize)]
pub struct StepOutcome {
    #[serde(flatten)]
    pub report: GraspReport,
    /// 1 for a success (the configured collision reward for a colliding one), else 0.
    pub reward: f32,
    pub done: Option<DoneReason>,
    /// Wall time of the attempt including the new observation.
    pub wall_ms: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct ResetInfo {
    pub objects: usize,
    /// Objects that ended outside the workspace after the drop and were taken away.
    pub removed_outside: usize,
    pub settled: bool,
    pub steps: u64,
    pub wall_ms: f64,
}

/// The interface between an agent and a grasping world.
pub trait GraspEnv {
    /// Starts a new episode; the same seed gives bit-identical observations and outcomes.
    fn reset(&mut self, seed: u64) -> Result<ResetInfo>;
    fn observe(&self) -> &Observation;
    /// Where grasps make sense: `true` pixels of the action region (see `mask`).
    fn action_mask(&self) -> Grid<bool>;
    fn step(&mut self, action: GraspAction) -> Result<StepOutcome>;
    fn done(&self) -> Option<DoneReason>;
    fn view(&self) -> &View;
}

/// An object drawn for a reset, before its drop pose is known.
enum Drawn {
    Procedural(ObjectShape),
    Library(usize),
}

/// The simulated bin-picking environment.
pub struct BinPickingEnv {
    config: SimConfig,
    library: Vec<ObjectShape>,
    /// Each library object's scale against its file (`MeshLibrary::scales`).
    library_scales: Vec<f32>,
    /// Mesh files that could not be used, kept for the caller to report.
    pub skipped_meshes: Vec<SimError>,
    scene: Scene,
    obs: Observation,
    rng: StdRng,
    attempts: usize,
    done: Option<DoneReason>,
}

impl BinPickingEnv {
    /// Validates the config and loads the object meshes (if any). Call `reset` before use.
    pub fn new(config: SimConfig) -> Result<Self> {
        config.validate()?;
        let (library, library_scales, skipped) = match &config.objects.source {
            ObjectSource::Procedural => (Vec::new(), Vec::new(), Vec::new()),
            ObjectSource::MeshDir(dir) => {
                let lib = load_dir(dir, config.objects.max_mesh_parts, config.objects.max_part_vertices)?;
                (lib.objects, lib.scales, lib.skipped)
            }
        };
        let scene = Scene::new(&config);
        let obs = scene.render();
        Ok(BinPickingEnv {
            config,
            library,
            library_scales,
            skipped_meshes: skipped,
            scene,
            obs,
            rng: StdRng::seed_from_u64(0),
            attempts: 0,
            done: Some(DoneReason::TrayEmpty),
        })
    }

    /// A second environment over the same config and already-loaded objects (mesh loading
    /// and part merging take seconds; a training run's evaluation episodes need their own
    /// world but not their own copy of the loading work). Call `reset` before use.
    pub fn sibling(&self) -> BinPickingEnv {
        let scene = Scene::new(&self.config);
        let obs = scene.render();
        BinPickingEnv {
            config: self.config.clone(),
            library: self.library.clone(),
            library_scales: self.library_scales.clone(),
            skipped_meshes: Vec::new(),
            scene,
            obs,
            rng: StdRng::seed_from_u64(0),
            attempts: 0,
            done: Some(DoneReason::TrayEmpty),
        }
    }

    pub fn config(&self) -> &SimConfig {
        &self.config
    }
    pub fn scene(&self) -> &Scene {
        &self.scene
    }
    pub fn scene_mut(&mut self) -> &mut Scene {
        &mut self.scene
    }
    pub fn attempts(&self) -> usize {
        self.attempts
    }
    /// Objects still in the tray.
    pub fn objects_left(&self) -> usize {
        self.scene.objects.len()
    }

    /// The next object of a reset: a procedural one, or a library object, whose size may
    /// depend on the pose it is dropped at (`library_object_at`).
    fn draw_object(&mut self) -> Drawn {
        if self.library.is_empty() {
            Drawn::Procedural(random_object(&mut self.rng))
        } else {
            Drawn::Library(self.rng.random_range(0..self.library.len()))
        }
    }

    /// Library object `i` at the size it gets when dropped at `rotation`: as loaded under
    /// `MeshScaleRule::MeshFrame`; under `DropPose` the paper's loop is run again on its
    /// world-frame box at that rotation, padded as PyBullet's `getAABB` pads it, as the
    /// original does for every object it creates (grasp_net_obj.py: the body is created at
    /// its drop pose, then `getAABB` is tested and the scale shrunk until the bounds hold).
    fn library_object_at(&self, i: usize, rotation: Rotation) -> ObjectShape {
        let shape = &self.library[i];
        if self.config.objects.mesh_scale_rule == MeshScaleRule::MeshFrame {
            return shape.clone();
        }
        let base = self.library_scales[i];
        let (lo, hi) = shape.clone().rotated(rotation).local_aabb();
        let file_box = ((hi - lo) / base).to_array();
        // Where the loop does not settle on this box (bounds that contradict each other for
        // its proportions: the original would loop forever) the object keeps its load-time
        // size, as it does where it is not made of hulls (the loader's always are).
        paper_scale_padded(file_box, self.config.objects.aabb_padding)
            .and_then(|s| if (s - base).abs() <= 1e-6 * base { Some(shape.clone()) } else { shape.scaled(s / base) })
            .unwrap_or_else(|| shape.clone())
    }

    /// Renders the scene and applies the depth-noise model.
    fn refresh_observation(&mut self) {
        let mut frame = self.scene.render();
        let cam = &self.config.camera;
        if cam.noise_std > 0.0 || cam.dropout > 0.0 {
            let normal = Normal::new(0.0f32, cam.noise_std.max(1e-12)).expect("std validated ≥ 0");
            for h in &mut frame.heightmap.data {
                if cam.noise_std > 0.0 {
                    *h = (*h + normal.sample(&mut self.rng)).max(0.0);
                }
                if cam.dropout > 0.0 && self.rng.random::<f32>() < cam.dropout {
                    *h = 0.0;
                }
            }
        }
        self.obs = frame;
    }

    /// Starts an episode with given objects at given poses (for scripted scenes and tests),
    /// then settles it like a normal reset. Mass: `Some(kg)` or the procedural density.
    pub fn reset_with_objects(&mut self, seed: u64, objects: &[(ObjectShape, Pose, [f32; 3], Option<f32>)]) -> Result<ResetInfo> {
        let t0 = Instant::now();
        if objects.is_empty() || objects.len() > u16::MAX as usize {
            return Err(SimError::Config(format!("reset_with_objects needs 1..=65535 objects, got {}", objects.len())));
        }
        self.rng = StdRng::seed_from_u64(seed);
        self.scene = Scene::new(&self.config);
        for (i, (shape, pose, color, mass)) in objects.iter().enumerate() {
            if !pose.is_finite() {
                return Err(SimError::Config(format!("object {i} has a non-finite pose")));
            }
            if let Some(m) = mass.filter(|m| !(m.is_finite() && *m > 0.0)) {
                return Err(SimError::Config(format!("object {i} has a mass of {m} kg; it must be a finite number > 0")));
            }
            self.scene.add_object(shape, *pose, *color, i as u16 + 1, *mass);
        }
        self.finish_reset(t0, seed)
    }

    fn finish_reset(&mut self, t0: Instant, seed: u64) -> Result<ResetInfo> {
        let dropped = self.scene.objects.len();
        let settle_max = self.config.physics.settle_max_reset_s;
        let (_, settled) = self.scene.settle(settle_max);
        let mut removed = 0;
        while let Some(id) = self.scene.escaped_object() {
            let i = self.scene.objects.iter().position(|o| o.id == id).expect("escaped object exists");
            self.scene.remove_object(i);
            removed += 1;
        }
        self.attempts = 0;
        self.done = if self.scene.objects.is_empty() { Some(DoneReason::TrayEmpty) } else { None };
        self.refresh_observation();
        // An object leaves the view by coming to rest high on a sloping wall beyond its edge
        // (the walls are half-spaces) or through a non-finite state; all of them at once means
        // a broken drop or a physics blow-up, and the episode would be over before it began.
        if self.scene.objects.is_empty() {
            return Err(SimError::EmptyReset { seed, dropped });
        }
        Ok(ResetInfo {
            objects: self.scene.objects.len(),
            removed_outside: removed,
            settled,
            steps: self.scene.steps,
            wall_ms: t0.elapsed().as_secs_f64() * 1e3,
        })
    }

    /// What `step(action)` would do physically, tried on a copy of the scene: the scene,
    /// the episode and the random state are left as they are. Costs one grasp's simulation.
    pub fn preview(&self, action: GraspAction) -> Result<GraspReport> {
        if self.done.is_some() {
            return Err(SimError::EpisodeOver);
        }
        let (x, y, z) = self.action_target(&action)?;
        Ok(self.scene.snapshot().grasp(x, y, z, action.theta))
    }

    /// World position and fingertip height of an action, after validating it.
    pub fn action_target(&self, a: &GraspAction) -> Result<(f32, f32, f32)> {
        let n = self.config.view.pixels as f32;
        if !(a.row.is_finite() && a.col.is_finite() && a.theta.is_finite()) {
            return Err(SimError::Action(format!("non-finite action {a:?}")));
        }
        if a.row < -0.5 || a.col < -0.5 || a.row > n - 0.5 || a.col > n - 0.5 {
            return Err(SimError::Action(format!(
                "pixel ({}, {}) is outside the {n}×{n} image",
                a.row, a.col
            )));
        }
        let [x, y] = self.config.view.pixel_to_world(a.row, a.col);
        let z = grasp_height(&self.obs.heightmap, a.row, a.col, a.theta, &self.config.gripper.z_rule);
        Ok((x, y, z))
    }
}

impl GraspEnv for BinPickingEnv {
    fn reset(&mut self, seed: u64) -> Result<ResetInfo> {
        let t0 = Instant::now();
        self.rng = StdRng::seed_from_u64(seed);
        self.scene = Scene::new(&self.config);
        let d = self.config.drop.clone();
        let [cx, cy] = self.config.view.center;
        let [clo, chi] = self.config.objects.color_range;
        let interval = (d.interval_s * self.config.physics.rate_hz).round() as usize;
        for id in 1..=self.config.objects.count {
            let drawn = self.draw_object();
            let xy = [cx + self.rng.random_range(-d.xy_range..=d.xy_range), cy + self.rng.random_range(-d.xy_range..=d.xy_range)];
            let yaw = Rotation::from_rotation_z(self.rng.random_range(0.0..std::f32::consts::TAU));
            let rot = match d.orientation {
                DropOrientation::Yaw => yaw,
                DropOrientation::Full => {
                    let q = Rotation::from_xyzw(
                        self.rng.sample(rand_distr::StandardNormal),
                        self.rng.sample(rand_distr::StandardNormal),
                        self.rng.sample(rand_distr::StandardNormal),
                        self.rng.sample(rand_distr::StandardNormal),
                    );
                    q.normalize()
                }
            };
            let (shape, mass) = match drawn {
                Drawn::Procedural(shape) => (shape, None),
                Drawn::Library(i) => (self.library_object_at(i, rot), Some(self.config.objects.mesh_mass)),
            };
            let color = [0; 3].map(|_| self.rng.random_range(clo..=chi));
            let pose = Pose::from_parts(Vector::new(xy[0], xy[1], d.height), rot);
            self.scene.add_object(&shape, pose, color, id as u16, mass);
            for _ in 0..interval {
                self.scene.step();
            }
        }
        self.finish_reset(t0, seed)
    }

    fn observe(&self) -> &Observation {
        &self.obs
    }

    fn action_mask(&self) -> Grid<bool> {
        let e = &self.config.episode;
        action_mask(&self.obs.heightmap, &self.config.view, e.mask_threshold, e.mask_dilation)
    }

    fn step(&mut self, action: GraspAction) -> Result<StepOutcome> {
        if self.done.is_some() {
            return Err(SimError::EpisodeOver);
        }
        let t0 = Instant::now();
        let (x, y, z) = self.action_target(&action)?;
        let report = self.scene.grasp(x, y, z, action.theta);
        if let Some(bad) = self.scene.objects.iter().find(|o| !self.scene.world.bodies[o.body].translation().is_finite()) {
            return Err(SimError::Physics(format!("object {} reached a non-finite position", bad.id)));
        }
        self.attempts += 1;
        self.done = if self.scene.objects.is_empty() {
            Some(DoneReason::TrayEmpty)
        } else if self.scene.escaped_object().is_some() {
            Some(DoneReason::ObjectLeftWorkspace)
        } else if self.attempts >= self.config.episode.max_attempts {
            Some(DoneReason::MaxAttempts)
        } else {
            None
        };
        self.refresh_observation();
        let reward = match (report.success, report.collision, self.config.episode.collision_reward) {
            (false, _, _) => 0.0,
            (true, true, Some(r)) => r,
            (true, _, _) => 1.0,
        };
        Ok(StepOutcome { report, reward, done: self.done, wall_ms: t0.elapsed().as_secs_f64() * 1e3 })
    }

    fn done(&self) -> Option<DoneReason> {
        self.done
    }

    fn view(&self) -> &View {
        &self.config.view
    }
}
