//! The ASR agent (original-implementation.md §3): q1 picks the pixel, q2 the angle at it.
//! Action selection by Boltzmann draws with the action mask and the crop check; the loss
//! L1' + L1'' + L2 (Huber) and one Adam step on both networks.

use rand::Rng;
use sim::Grid;
use tch::{Device, Kind, Reduction, Tensor};

use crate::adam::Adam;
use crate::augment::turned_about;
use crate::config::{BoltzmannRegion, Ensemble, FailureTarget, LearnerConfig, LossKind, Q2Input};
use crate::error::{LearnError, Result};
use crate::networks::{copy_vars, paste_vars, EquiNet, Q1Net, Q2Net};
use crate::replay::Sample;
use equi::ConvMode;

/// A chosen grasp: heightmap pixel, angle index (θ = angle·π/angles) and the values behind it.
#[derive(Clone, Debug, PartialEq)]
pub struct Choice {
    pub row: usize,
    pub col: usize,
    /// q2's angle index (θ = angle·π/angles); with a half-step angle (`agent.test_half_angles`)
    /// the index just below it.
    pub angle: usize,
    /// The yaw to execute, radians: the angle index's, or the half-step angle between two.
    pub theta: f32,
    pub q1: f32,
    /// q2's values at the chosen pixel, one per angle index; with half-step angles, 2·angles
    /// values at θ = jπ/(2·angles), j = 0, 1, …
    pub q2: Vec<f32>,
    pub random: bool,
}

impl Choice {
    /// The grasp to execute.
    pub fn action(&self) -> sim::GraspAction {
        sim::GraspAction { row: self.row as f32, col: self.col as f32, theta: self.theta }
    }
}

/// Loss terms of one SGD step.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct LossTerms {
    pub l1: f64,
    pub l1_boltzmann: f64,
    pub l2: f64,
    pub total: f64,
    /// |q2(s, a) − r|, the original's logged TD error.
    pub td_error: f64,
    /// The auxiliary outcome losses (blocked + closed empty), before their weight; 0 when off.
    pub aux: f64,
}

pub struct Agent {
    pub cfg: LearnerConfig,
    pub q1: Q1Net,
    pub q2: Q2Net,
    pub opt1: Adam,
    pub opt2: Adam,
    pub device: Device,
    /// Heightmap side and action-region border (pixels).
    pub side: usize,
    pub border: usize,
    /// The action-mask rule (height threshold and dilation) of choices and of L1'' over the
    /// mask: the simulator's episode rule, with `agent.mask_dilation` in place of its dilation
    /// when set; `with_sim_rules` sets the run's. `mask_of` applies it to a heightmap.
    pub mask: sim::config::EpisodeConfig,
    /// The simulator's grasp-height rule, which `Q2Input::MinusGraspZ` subtracts from each crop;
    /// `with_sim_rules` sets the run's (and refuses a rule other than the patch rule with it).
    z_rule: sim::config::ZRule,
    /// The finger-clearance check of `agent.finger_clearance` (None when off), with the
    /// run's gripper and view once `with_sim_rules` has set them.
    fingers: Option<sim::clearance::FingerClearance>,
    /// Whether choices are test choices (`set_evaluating`), for `Ensemble::Test`.
    evaluating: bool,
    /// k of L1'' in the next SGD step: `agent.boltzmann_pixels_schedule` at the grasp that
    /// `use_schedules_at` last set (grasp 0 until then).
    l1b_pixels: usize,
}

/// The agent's action-mask rule: the episode's, with `agent.mask_dilation` in place of its
/// dilation when set. One place, so that an agent built without `with_sim_rules` follows the
/// key too.
fn mask_rule(cfg: &LearnerConfig, episode: &sim::config::EpisodeConfig) -> sim::config::EpisodeConfig {
    let mut rule = episode.clone();
    if let Some(d) = cfg.agent.mask_dilation {
        rule.mask_dilation = d;
    }
    rule
}

/// The finger-clearance check `agent.finger_clearance` asks for, on a simulator's geometry.
fn finger_check(cfg: &LearnerConfig, sim: &sim::SimConfig) -> Option<sim::clearance::FingerClearance> {
    cfg.agent.finger_clearance.map(|c| sim::clearance::FingerClearance::new(sim, c as f32))
}

/// Per angle index at a heightmap pixel, whether the open fingers land clear
/// (`FingerClearance::grasp_clear`); every angle without a check or a heightmap.
fn clear_angles(fingers: Option<&sim::clearance::FingerClearance>, grid: Option<&Grid<f32>>, row: usize, col: usize, angles: usize) -> Vec<bool> {
    match (fingers, grid) {
        (Some(f), Some(g)) => (0..angles)
            .map(|k| {
                let a = sim::GraspAction::at_pixel(row, col, k, angles);
                f.grasp_clear(g, a.row, a.col, a.theta)
            })
            .collect(),
        _ => vec![true; angles],
    }
}

/// A copy of everything an SGD step changes: both networks' weights and both optimisers.
pub struct Snapshot {
    q1: Vec<(String, Tensor)>,
    q2: Vec<(String, Tensor)>,
    opt1: (Vec<(Tensor, Tensor)>, i64),
    opt2: (Vec<(Tensor, Tensor)>, i64),
}

/// q1's map (N, 1, H, W) rated as `agent.test_q1_smooth` rates it: each pixel's mean over the
/// k × k window around it, over the pixels inside the image (edges average fewer); k ≤ 1: as is.
pub fn smooth_pixels(q: &Tensor, k: usize) -> Tensor {
    let k = k as i64;
    if k <= 1 {
        return q.shallow_clone();
    }
    q.avg_pool2d([k, k], [1, 1], [k / 2, k / 2], false, false, None::<i64>)
}

/// Per pixel (runs of `per_pixel` values over θ ∈ [0, π)), each angle's value blended with its
/// two neighbours' at weight `w` each, wrapping at π (θ and θ + π are the same grasp), as
/// `agent.test_q2_smooth` rates them.
pub fn smooth_angles(q2: &[f32], per_pixel: usize, w: f64) -> Vec<f32> {
    q2.chunks(per_pixel)
        .flat_map(|v| {
            let a = v.len();
            (0..a).map(move |i| ((1.0 - 2.0 * w) * v[i] as f64 + w * (v[(i + a - 1) % a] as f64 + v[(i + 1) % a] as f64)) as f32)
        })
        .collect()
}

/// Draws an index from unnormalised log-probabilities.
fn draw<R: Rng>(rng: &mut R, logits: &[f64]) -> usize {
    let m = logits.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let w: Vec<f64> = logits.iter().map(|l| (l - m).exp()).collect();
    let total: f64 = w.iter().sum();
    let mut u = rng.random::<f64>() * total;
    for (i, wi) in w.iter().enumerate() {
        if u < *wi {
            return i;
        }
        u -= wi;
    }
    w.len() - 1
}

impl Agent {
    pub fn new(cfg: &LearnerConfig, side: usize, border: usize, device: Device) -> Result<Agent> {
        cfg.validate(side)?;
        let mut q1 = Q1Net::new(&cfg.q1, device, ConvMode::Equivariant)?;
        let mut q2 = Q2Net::new(&cfg.q2, device, ConvMode::Equivariant)?;
        // The output layers start small, so both networks start near Q = 0.5 everywhere (a
        // uniform Boltzmann policy) instead of saturated sigmoids whose gradients vanish.
        // Every filter coefficient is drawn at He's gain; another gain rescales the draw
        // (skipped at 2, so default runs stay bit for bit what they were).
        let filter_scale = (cfg.init_gain / 2.0).sqrt();
        for (vs, head) in [(q1.var_store(), "head2."), (q2.var_store(), "head.")] {
            tch::no_grad(|| {
                for (name, mut t) in vs.variables() {
                    if cfg.init_gain != 2.0 && (name == "weights" || name.ends_with(".weights")) {
                        let _ = t.g_mul_scalar_(filter_scale);
                    }
                    if name.starts_with(head) {
                        let _ = t.g_mul_scalar_(cfg.head_init_scale);
                    }
                }
            });
        }
        q1.set_training(true);
        q2.set_training(true);
        q1.set_precision(cfg.precision);
        q2.set_precision(cfg.precision);
        let a = &cfg.agent;
        // The rates of the first SGD step; `use_schedules_at` follows the schedule from there.
        let (lr1, lr2) = a.lr_at(0);
        let opt1 = Adam::new(q1.var_store(), lr1, a.weight_decay, a.grad_clamp);
        let opt2 = Adam::new(q2.var_store(), lr2, a.weight_decay, a.grad_clamp);
        let mask = mask_rule(cfg, &sim::config::EpisodeConfig::default());
        let z_rule = sim::config::GripperConfig::default().z_rule;
        let fingers = finger_check(cfg, &sim::SimConfig::default());
        let l1b_pixels = a.boltzmann_pixels_at(0);
        Ok(Agent { cfg: cfg.clone(), q1, q2, opt1, opt2, device, side, border, mask, z_rule, fingers, evaluating: false, l1b_pixels })
    }

    /// Uses the run's action-mask rule (its `episode` settings) and grasp-height rule
    /// (`gripper.z_rule`) instead of the simulator defaults. `Q2Input::MinusGraspZ` needs a
    /// height that does not depend on the angle (the patch rule): q2 sees one crop for all
    /// angles, so the strip rule is refused.
    pub fn with_sim_rules(mut self, sim: &sim::SimConfig) -> Result<Agent> {
        if self.cfg.agent.q2_input == Q2Input::MinusGraspZ && !matches!(sim.gripper.z_rule, sim::config::ZRule::Patch { .. }) {
            return Err(LearnError::Config(
                "agent.q2_input = \"minus_grasp_z\" needs gripper.z_rule = {rule = \"patch\", …}: the strip rule's height depends on the angle, and q2 sees one crop for all angles".into(),
            ));
        }
        if let sim::config::ZRule::Patch { half, .. } = sim.gripper.z_rule {
            if self.cfg.agent.q2_input == Q2Input::MinusGraspZ && 2 * half + 1 > self.cfg.q2.crop {
                return Err(LearnError::Config(format!(
                    "agent.q2_input = \"minus_grasp_z\": the grasp-height patch ({0}×{0} px) must fit in q2's {1}-px crop",
                    2 * half + 1,
                    self.cfg.q2.crop
                )));
            }
        }
        self.mask = mask_rule(&self.cfg, &sim.episode);
        self.z_rule = sim.gripper.z_rule.clone();
        self.fingers = finger_check(&self.cfg, sim);
        Ok(self)
    }

    /// Sets what the agent's schedules give the SGD after the grasp with index `grasp`: both
    /// optimisers' rates (`agent.lr_schedule`) and k of L1'' (`agent.boltzmann_pixels_schedule`).
    pub fn use_schedules_at(&mut self, grasp: usize) {
        let (l1, l2) = self.cfg.agent.lr_at(grasp);
        self.opt1.lr = l1;
        self.opt2.lr = l2;
        self.l1b_pixels = self.cfg.agent.boltzmann_pixels_at(grasp);
    }

    /// k of L1'' in the next SGD step.
    pub fn l1b_pixels(&self) -> usize {
        self.l1b_pixels
    }

    pub fn snapshot(&self) -> Snapshot {
        Snapshot {
            q1: copy_vars(self.q1.var_store()),
            q2: copy_vars(self.q2.var_store()),
            opt1: self.opt1.snapshot(),
            opt2: self.opt2.snapshot(),
        }
    }

    /// Puts back what `snapshot` copied (cached filters are dropped).
    pub fn restore(&mut self, s: &Snapshot) {
        paste_vars(self.q1.var_store(), &s.q1);
        paste_vars(self.q2.var_store(), &s.q2);
        self.opt1.restore(&s.opt1);
        self.opt2.restore(&s.opt2);
        self.set_eval(false);
    }

    pub fn angles(&self) -> usize {
        self.cfg.q2.angles()
    }

    /// (B, 1, side, side) tensor of heightmaps.
    pub fn heightmaps(&self, maps: &[&[f32]]) -> Tensor {
        let n = self.side as i64;
        let flat: Vec<f32> = maps.iter().flat_map(|m| m.iter().copied()).collect();
        Tensor::from_slice(&flat).view([maps.len() as i64, 1, n, n]).to_device(self.device)
    }

    /// q1's map at heightmap resolution (B, 1, side, side).
    pub fn q1_map(&self, hm: &Tensor) -> Result<Tensor> {
        Ok(self.q1_logits(hm)?.sigmoid())
    }

    /// The logits behind `q1_map` (nearest upsampling commutes with the sigmoid).
    pub fn q1_logits(&self, hm: &Tensor) -> Result<Tensor> {
        let n = self.side as i64;
        let q = self.q1.forward_logits(&self.q1_input(hm))?;
        if self.cfg.q1_downsample == 1 {
            return Ok(q);
        }
        Ok(q.upsample_nearest2d([n, n], None, None))
    }

    /// What q1 sees of heightmaps (B, 1, side, side): heights × `input_scale`, average-pooled
    /// by `q1_downsample`, minus each image's mean with `q1_centre_input`, or minus the fixed
    /// `q1_input_offset` (metres) before scaling.
    pub fn q1_input(&self, hm: &Tensor) -> Tensor {
        let d = self.cfg.q1_downsample as i64;
        let mut x = match self.cfg.q1_input_offset {
            Some(o) => (hm - o) * self.cfg.input_scale,
            None => hm * self.cfg.input_scale,
        };
        if d > 1 {
            x = x.avg_pool2d([d, d], [d, d], [0, 0], false, true, None::<i64>);
        }
        if self.cfg.q1_centre_input {
            // The image mean is invariant under the group, so this keeps q1 equivariant.
            x = &x - x.mean_dim([2i64, 3].as_slice(), true, tch::Kind::Float);
        }
        x
    }

    /// Crops (B, 1, crop, crop) around heightmap pixels, edge-replicated; with `MinusZ` each
    /// crop has its own reference height subtracted (the original used batch element 0's for
    /// all; a clean port computes it per crop).
    pub fn crops(&self, hm: &Tensor, pixels: &[(usize, usize, usize)]) -> Tensor {
        let c = self.cfg.q2.crop as i64;
        let h = c / 2;
        let padded = hm.pad([h, h, h, h], "replicate", None);
        let parts: Vec<Tensor> = pixels
            .iter()
            .map(|&(b, r, col)| padded.narrow(0, b as i64, 1).narrow(2, r as i64, c).narrow(3, col as i64, c))
            .collect();
        let crops = Tensor::cat(&parts, 0);
        match self.cfg.agent.q2_input {
            Q2Input::Raw => crops,
            Q2Input::MinusZ => {
                // z_ref = max(max(P) − 0.04, min(P) + 0.01, 0.01), P = the central 8×8.
                let p = crops.narrow(2, h - 4, 8).narrow(3, h - 4, 8).flatten(1, 3);
                let zmax = p.amax([1], false) - 0.04;
                let zmin = p.amin([1], false) + 0.01;
                let z = zmax.maximum(&zmin).clamp_min(0.01).view([-1, 1, 1, 1]);
                crops - z
            }
            Q2Input::MinusGraspZ => {
                // The height the fingertips will be sent to (`sim::grasp_height`'s patch rule;
                // the edge-replicated crop equals its clamped indices), so that anything above
                // zero in the crop is something the descending fingers meet. `with_sim_rules`
                // admits only the patch rule here; the strip rule's height depends on θ.
                let (half, offset, min) = match self.z_rule {
                    sim::config::ZRule::Patch { half, offset, min } => (half as i64, offset as f64, min as f64),
                    sim::config::ZRule::Strip { offset, min, .. } => (2, offset as f64, min as f64),
                };
                let k = 2 * half + 1;
                let z = crops.narrow(2, h - half, k).narrow(3, h - half, k).mean_dim([1i64, 2, 3].as_slice(), true, Kind::Float);
                crops - (z - offset).clamp_min(min)
            }
        }
    }

    /// The action mask of one observed heightmap under the agent's rule (`self.mask`): where
    /// the agent may act. With `agent.mask_dilation` unset it is the environment's own mask.
    pub fn mask_of(&self, heightmap: &Grid<f32>, view: &sim::View) -> Grid<bool> {
        sim::mask::action_mask(heightmap, view, self.mask.mask_threshold, self.mask.mask_dilation)
    }

    /// The action mask of heightmaps (B, 1, side, side), as the simulator makes it
    /// (`sim::mask::action_mask` with `self.mask`'s threshold and dilation): pixels within
    /// the dilation (Euclidean) of a height above the threshold, heights inside the action region only.
    pub fn action_mask(&self, hm: &Tensor) -> Tensor {
        let episode = &self.mask;
        let (n, b) = (self.side as i64, self.border as i64);
        let inner = Tensor::zeros([n, n], (Kind::Float, self.device));
        let _ = inner.narrow(0, b, n - 2 * b).narrow(1, b, n - 2 * b).fill_(1.0);
        let above = hm.gt(episode.mask_threshold as f64).to_kind(Kind::Float) * &inner;
        let d = episode.mask_dilation as i64;
        let disk: Vec<f32> = (-d..=d).flat_map(|r| (-d..=d).map(move |c| if r * r + c * c <= d * d { 1.0 } else { 0.0 })).collect();
        let k = Tensor::from_slice(&disk).view([1, 1, 2 * d + 1, 2 * d + 1]).to_device(self.device);
        above.conv2d(&k, None::<Tensor>, [1, 1], [d, d], [1, 1], 1).gt(0.5).logical_and(&inner.gt(0.5))
    }

    /// q2 values (N, angles) of primitive 0.
    pub fn q2_values(&self, crops: &Tensor) -> Result<Tensor> {
        Ok(self.q2_logits(crops)?.sigmoid())
    }

    /// The logits behind `q2_values`.
    pub fn q2_logits(&self, crops: &Tensor) -> Result<Tensor> {
        Ok(self.q2_output_logits(crops)?.select(1, 0))
    }

    /// All of q2's outputs for crops as `crops` makes them (N, primitives + aux outputs,
    /// angles): primitive 0 is `q2_logits`, the auxiliary outcome heads follow the primitives.
    pub fn q2_output_logits(&self, crops: &Tensor) -> Result<Tensor> {
        Ok(self.q2.forward_logits(&(crops * self.cfg.input_scale))?)
    }

    /// Marks the following choices as test choices (evaluation) or not (training), which
    /// decides whether `Ensemble::Test` applies.
    pub fn set_evaluating(&mut self, on: bool) {
        self.evaluating = on;
    }

    /// Whether choices now use the selection ensemble.
    pub fn ensemble_active(&self) -> bool {
        match self.cfg.agent.ensemble {
            Ensemble::Off => false,
            Ensemble::Test => self.evaluating,
            Ensemble::Always => true,
        }
    }

    /// q1's logits as action selection uses them: with the ensemble active, the mean over the
    /// pooling phases (the heightmap shifted by (dr, dc) ∈ [0, d)², edge-replicated, and the
    /// map shifted back), else `q1_logits`.
    pub fn selection_q1_logits(&self, hm: &Tensor) -> Result<Tensor> {
        let d = self.cfg.q1_downsample as i64;
        if !self.ensemble_active() || d == 1 {
            return self.q1_logits(hm);
        }
        let n = self.side as i64;
        let mut sum: Option<Tensor> = None;
        for dr in 0..d {
            for dc in 0..d {
                // shifted[p] = hm[p + (dr, dc)], so the scene point at p is rated at p − (dr, dc).
                let shifted = hm.pad([0, dc, 0, dr], "replicate", None).narrow(2, dr, n).narrow(3, dc, n);
                let q = self.q1_logits(&shifted)?;
                let back = q.pad([dc, 0, dr, 0], "replicate", None).narrow(2, 0, n).narrow(3, 0, n);
                sum = Some(match sum {
                    Some(s) => s + back,
                    None => back,
                });
            }
        }
        Ok(sum.expect("d ≥ 1") / (d * d) as f64)
    }

    /// q2's logits (N, angles) at heightmap pixels (batch, row, col) as action selection uses
    /// them: with the ensemble active, the mean of the crop's and of its mirror image's, the
    /// mirror taken about the grasp pixel (the crop of the column-flipped heightmap at the
    /// mirrored column), its angle index i rating −θ_i, i.e. index (angles − i) mod angles.
    pub fn selection_q2_logits(&self, hm: &Tensor, pixels: &[(usize, usize, usize)]) -> Result<Tensor> {
        let l = self.q2_logits(&self.crops(hm, pixels))?;
        if !self.ensemble_active() {
            return Ok(l);
        }
        let n = self.side;
        let mirrored: Vec<(usize, usize, usize)> = pixels.iter().map(|&(b, r, c)| (b, r, n - 1 - c)).collect();
        let lm = self.q2_logits(&self.crops(&hm.flip([3]), &mirrored))?;
        let a = self.angles() as i64;
        let index: Vec<i64> = (0..a).map(|i| (a - i) % a).collect();
        let lm = lm.index_select(1, &Tensor::from_slice(&index).to_device(self.device));
        Ok((l + lm) / 2.0)
    }

    fn set_eval(&mut self, eval: bool) {
        self.q1.set_training(!eval);
        self.q2.set_training(!eval);
    }

    /// Whether the crop around a pixel has more than one pixel above 5 mm within the central
    /// disk of diameter 16 (the original's resample check).
    fn crop_has_object(hm: &[f32], side: usize, row: usize, col: usize) -> bool {
        let mut n = 0;
        for dr in -8i64..8 {
            for dc in -8i64..8 {
                let (fr, fc) = (dr as f32 + 0.5, dc as f32 + 0.5);
                if fr * fr + fc * fc > 64.0 {
                    continue;
                }
                let (r, c) = (row as i64 + dr, col as i64 + dc);
                if r >= 0 && c >= 0 && (r as usize) < side && (c as usize) < side && hm[r as usize * side + c as usize] > 0.005 {
                    n += 1;
                }
            }
        }
        n > 1
    }

    /// Per angle index at a heightmap pixel, whether `agent.finger_clearance` lets the open
    /// fingers land there; every angle when the check is off.
    pub fn clear_angles(&self, heightmap: &Grid<f32>, row: usize, col: usize) -> Vec<bool> {
        clear_angles(self.fingers.as_ref(), Some(heightmap), row, col, self.angles())
    }

    /// Chooses a grasp for one heightmap. `random`: uniform over the mask (any action pixel if
    /// it is empty) and a uniform angle; else Boltzmann draws at temperature `tau`.
    pub fn select<R: Rng>(&mut self, heightmap: &[f32], mask: &Grid<bool>, tau: f64, random: bool, rng: &mut R) -> Result<Choice> {
        self.select_tempered(heightmap, mask, tau, tau, random, rng)
    }

    /// `select` with one temperature for q1's pixel draw and another for q2's angle draw (the
    /// paper uses one for both; `agent.train_angle_tau` sets the second in training).
    pub fn select_tempered<R: Rng>(&mut self, heightmap: &[f32], mask: &Grid<bool>, tau: f64, angle_tau: f64, random: bool, rng: &mut R) -> Result<Choice> {
        let n = self.side;
        self.check_heightmap(heightmap).map_err(LearnError::Input)?;
        if mask.rows != n || mask.cols != n {
            return Err(LearnError::Input(format!("the mask must be {n}×{n}, got {}×{}", mask.rows, mask.cols)));
        }
        let region: Vec<(usize, usize)> = (self.border..n - self.border)
            .flat_map(|r| (self.border..n - self.border).map(move |c| (r, c)))
            .collect();
        let masked: Vec<(usize, usize)> = region.iter().copied().filter(|&(r, c)| mask[(r, c)]).collect();
        let candidates = if masked.is_empty() { &region } else { &masked };
        let angles = self.angles();
        // The heightmap as a grid for the finger-clearance check (only when it is on).
        let grid = self.fingers.as_ref().map(|_| Grid { rows: n, cols: n, data: heightmap.to_vec() });
        let fingers = self.fingers.clone();
        let clear_at = |r: usize, c: usize| clear_angles(fingers.as_ref(), grid.as_ref(), r, c, angles);
        if random {
            // Uniform over the mask pixels and the clear angles there; a pixel without a clear
            // angle is redrawn up to 10 times, then kept with every angle.
            let mut tries = 0;
            loop {
                let (row, col) = candidates[rng.random_range(0..candidates.len())];
                let clear = clear_at(row, col);
                let ok: Vec<usize> = (0..angles).filter(|&k| clear[k]).collect();
                if !ok.is_empty() || tries == 10 {
                    let angle = if ok.is_empty() { rng.random_range(0..angles) } else { ok[rng.random_range(0..ok.len())] };
                    let theta = sim::GraspAction::theta_of(angle, angles);
                    return Ok(Choice { row, col, angle, theta, q1: f32::NAN, q2: vec![], random: true });
                }
                tries += 1;
            }
        }
        self.set_eval(true);
        // q1 itself, and its window mean only where test choices smooth it (`None`: rated as is).
        let out = tch::no_grad(|| -> Result<(Vec<f32>, Option<Vec<f32>>, Tensor)> {
            let hm = self.heightmaps(&[heightmap]);
            let q = self.selection_q1_logits(&hm)?.sigmoid();
            let flat = |t: &Tensor| Vec::<f32>::try_from(&t.view([-1]).to_kind(Kind::Float).to_device(Device::Cpu)).map_err(LearnError::Torch);
            let k = if self.evaluating { self.cfg.agent.test_q1_smooth } else { 1 };
            let rated = if k > 1 { Some(flat(&smooth_pixels(&q, k))?) } else { None };
            Ok((flat(&q)?, rated, hm))
        });
        let (q1, q1_rated, hm) = match out {
            Ok(v) => v,
            Err(e) => {
                self.set_eval(false);
                return Err(e);
            }
        };
        let rated = q1_rated.as_ref().unwrap_or(&q1);
        let logits: Vec<f64> = candidates.iter().map(|&(r, c)| rated[r * n + c] as f64 / tau).collect();
        // A pixel passes when its crop has something in its centre (with the crop check) and
        // some angle there is clear (with the finger-clearance check).
        let crop_check = self.cfg.agent.crop_check;
        let acceptable = |p: (usize, usize)| {
            (!crop_check || Self::crop_has_object(heightmap, n, p.0, p.1)) && clear_at(p.0, p.1).iter().any(|&c| c)
        };
        let picks = if self.cfg.agent.rerank_pixels > 1 {
            self.rerank_candidates(candidates, &logits, &acceptable, rng)
        } else {
            let mut pick = candidates[draw(rng, &logits)];
            if crop_check || self.fingers.is_some() {
                for _ in 0..10 {
                    if acceptable(pick) {
                        break;
                    }
                    pick = candidates[draw(rng, &logits)];
                }
            }
            vec![pick]
        };
        // With half-step angles, each pixel's values run over θ = jπ/(2·angles): even j from
        // the heightmap as it is, odd j from it turned by −π/(2·angles) about the pixel, where
        // angle index k is the world's θ = (2k + 1)π/(2·angles).
        let half = self.evaluating && self.cfg.agent.test_half_angles;
        let per_pixel = if half { 2 * angles } else { angles };
        // One turned map per pick, for q2 and for the finger-clearance check alike.
        let half_turn = -std::f32::consts::PI / (2 * angles) as f32;
        let turned: Vec<Vec<f32>> = if half { picks.iter().map(|&(r, c)| turned_about(heightmap, n, r, c, half_turn)).collect() } else { Vec::new() };
        let q2 = tch::no_grad(|| -> Result<Vec<f32>> {
            let rate = |maps: &Tensor, turned: bool| -> Result<Vec<f32>> {
                // Pixel i of the picks on map 0, or on turned map i.
                let px: Vec<(usize, usize, usize)> = picks.iter().enumerate().map(|(i, &(r, c))| (if turned { i } else { 0 }, r, c)).collect();
                let v = self.selection_q2_logits(maps, &px)?.sigmoid().view([-1]).to_kind(Kind::Float).to_device(Device::Cpu);
                Ok(Vec::<f32>::try_from(&v).map_err(LearnError::Torch)?)
            };
            let v = rate(&hm, false)?;
            if !half {
                return Ok(v);
            }
            let t = rate(&self.heightmaps(&turned.iter().map(|m| m.as_slice()).collect::<Vec<_>>()), true)?;
            // Interleaved per pixel: θ = jπ/(2·angles), j even from the map, odd from its turn.
            Ok(v.iter().zip(&t).flat_map(|(&a, &b)| [a, b]).collect())
        });
        self.set_eval(false);
        let q2 = q2?;
        let w = if self.evaluating { self.cfg.agent.test_q2_smooth } else { 0.0 };
        let q2_rated = if w > 0.0 { smooth_angles(&q2, per_pixel, w) } else { q2.clone() };
        // One draw over every (pixel, angle) pair rated: with one pixel, q2's angle draw. With
        // the finger-clearance check, over the clear pairs only (all of them when none is).
        let clear: Vec<bool> = picks
            .iter()
            .enumerate()
            .flat_map(|(i, &(r, c))| {
                let own = clear_at(r, c);
                if !half {
                    return own;
                }
                let g = grid.as_ref().map(|_| Grid { rows: n, cols: n, data: turned[i].clone() });
                let other = clear_angles(fingers.as_ref(), g.as_ref(), r, c, angles);
                own.into_iter().zip(other).flat_map(|(a, b)| [a, b]).collect()
            })
            .collect();
        let any_clear = clear.iter().any(|&c| c);
        let pair_logits: Vec<f64> =
            q2_rated.iter().zip(&clear).map(|(v, &ok)| if ok || !any_clear { *v as f64 / angle_tau } else { f64::NEG_INFINITY }).collect();
        let j = draw(rng, &pair_logits);
        let (pick, step) = (picks[j / per_pixel], j % per_pixel);
        let (angle, theta) = if half {
            (step / 2, step as f32 * std::f32::consts::PI / per_pixel as f32)
        } else {
            (step, sim::GraspAction::theta_of(step, angles))
        };
        let q2 = q2[(j / per_pixel) * per_pixel..(j / per_pixel + 1) * per_pixel].to_vec();
        Ok(Choice { row: pick.0, col: pick.1, angle, theta, q1: q1[pick.0 * n + pick.1], q2, random: false })
    }

    /// `rerank_pixels` distinct pixels drawn without replacement from the Boltzmann policy
    /// of q1 (the largest Gumbel-perturbed logits: the order of successive draws), skipping
    /// pixels that are not `acceptable` (with the crop check, those whose crop has almost
    /// nothing in its centre; with the finger check, those without a clear angle); the first
    /// drawn when none passes within the first 10 + `rerank_pixels` draws.
    fn rerank_candidates<R: Rng>(
        &self,
        candidates: &[(usize, usize)],
        logits: &[f64],
        acceptable: &dyn Fn((usize, usize)) -> bool,
        rng: &mut R,
    ) -> Vec<(usize, usize)> {
        let want = self.cfg.agent.rerank_pixels.min(candidates.len());
        let mut keys: Vec<(f64, usize)> = logits
            .iter()
            .enumerate()
            .map(|(i, l)| {
                let u: f64 = rng.random::<f64>().max(1e-300);
                (l - (-u.ln()).ln(), i)
            })
            .collect();
        keys.sort_by(|a, b| b.0.total_cmp(&a.0));
        let mut picks = Vec::with_capacity(want);
        for &(_, i) in keys.iter().take(want + 10) {
            let (r, c) = candidates[i];
            if acceptable((r, c)) {
                picks.push((r, c));
                if picks.len() == want {
                    break;
                }
            }
        }
        if picks.is_empty() {
            picks.push(candidates[keys[0].1]);
        }
        picks
    }

    /// The loss of a batch (with gradients attached) and its terms.
    pub fn loss<R: Rng>(&self, batch: &[Sample], rng: &mut R) -> Result<(Tensor, LossTerms)> {
        self.check_batch(batch)?;
        let n = self.side;
        let b = batch.len();
        let maps: Vec<&[f32]> = batch.iter().map(|s| s.heightmap.as_slice()).collect();
        let hm = self.heightmaps(&maps);
        let q1_logit = self.q1_logits(&hm)?.view([b as i64, (n * n) as i64]);
        let q1 = q1_logit.sigmoid();
        let idx: Vec<i64> = batch.iter().map(|s| (s.row * n + s.col) as i64).collect();
        let idx_t = Tensor::from_slice(&idx).to_device(self.device).view([-1, 1]);
        let q1_pred_logit = q1_logit.gather(1, &idx_t, false).view([-1]);
        let (q2_out, ang_t, r) = self.q2_outputs(&hm, batch)?;
        let q2_all_logit = q2_out.select(1, 0); // (B, angles)
        let q2_all = q2_all_logit.sigmoid();
        let q2_pred_logit = q2_all_logit.gather(1, &ang_t, false).view([-1]);
        let q2_pred = q2_pred_logit.sigmoid();
        let rewards: Vec<f32> = batch.iter().map(|s| s.reward).collect();
        let l2 = self.term(&q2_pred_logit, &r);
        // L1': successes towards r; failures towards the best other angle of the current q2.
        let success: Vec<bool> = rewards.iter().map(|&v| v > 0.0).collect();
        let target = match self.cfg.agent.failure_target {
            FailureTarget::Reward => r.shallow_clone(),
            FailureTarget::CorrectedQ2 => {
                let other = q2_all.detach().scatter_value(1, &ang_t, 0.0).amax([1], false).clamp(0.0, 1.0);
                let succ_t = Tensor::from_slice(&success).to_device(self.device);
                r.where_self(&succ_t, &other)
            }
        };
        let mut l1 = Tensor::zeros([], (Kind::Float, self.device));
        for want in [true, false] {
            let sel: Vec<i64> = (0..b).filter(|&i| success[i] == want).map(|i| i as i64).collect();
            if !sel.is_empty() {
                let s = Tensor::from_slice(&sel).to_device(self.device);
                l1 = l1 + self.term(&q1_pred_logit.index_select(0, &s), &target.index_select(0, &s));
            }
        }
        // L1' at the 8 q1 cells around each grasp's (`agent.l1_neighbours`), same targets.
        let wn = self.cfg.agent.l1_neighbours;
        if wn > 0.0 {
            let d = self.cfg.q1_downsample as i64;
            let (lo, hi) = (self.border as i64, (n - self.border) as i64);
            for want in [true, false] {
                let (mut pick, mut tgt_of) = (Vec::new(), Vec::new());
                for (i, s) in batch.iter().enumerate().filter(|(i, _)| success[*i] == want) {
                    for (dr, dc) in (-1i64..=1).flat_map(|r| (-1i64..=1).map(move |c| (r, c))).filter(|&o| o != (0, 0)) {
                        let (r, c) = (s.row as i64 + dr * d, s.col as i64 + dc * d);
                        if (lo..hi).contains(&r) && (lo..hi).contains(&c) {
                            pick.push(i as i64 * (n * n) as i64 + r * n as i64 + c);
                            tgt_of.push(i as i64);
                        }
                    }
                }
                if !pick.is_empty() {
                    let pred = q1_logit.view([-1]).index_select(0, &Tensor::from_slice(&pick).to_device(self.device));
                    let t = target.index_select(0, &Tensor::from_slice(&tgt_of).to_device(self.device));
                    l1 = l1 + self.term(&pred, &t) * wn;
                }
            }
        }
        // L1'': q1 at k pixels drawn from softmax(q1) over the action region, towards max q2 there.
        let k = self.l1b_pixels;
        let mut lb = Tensor::zeros([], (Kind::Float, self.device));
        if k > 0 {
            let region: Vec<usize> = (self.border..n - self.border)
                .flat_map(|r| (self.border..n - self.border).map(move |c| r * n + c))
                .collect();
            let reg_t = Tensor::from_slice(&region.iter().map(|&i| i as i64).collect::<Vec<_>>()).to_device(self.device);
            let q_reg_logit = q1_logit.index_select(1, &reg_t); // (B, R)
            let mut logits = q1.index_select(1, &reg_t).detach().to_kind(Kind::Double);
            if self.cfg.agent.boltzmann_region == BoltzmannRegion::Mask {
                let m = self.action_mask(&hm).view([b as i64, (n * n) as i64]).index_select(1, &reg_t);
                let empty = m.any_dim(1, true).logical_not();
                logits = logits.masked_fill(&m.logical_or(&empty).logical_not(), f64::NEG_INFINITY);
            }
            let probs = logits.softmax(1, Kind::Double).to_device(Device::Cpu);
            let mut picks = Vec::with_capacity(b * k);
            let mut flat = Vec::with_capacity(b * k);
            for i in 0..b {
                let p = Vec::<f64>::try_from(&probs.get(i as i64)).map_err(LearnError::Torch)?;
                let mut logp: Vec<f64> = p.iter().map(|v| v.max(1e-300).ln()).collect();
                for _ in 0..k.min(region.len()) {
                    let j = draw(rng, &logp);
                    logp[j] = f64::NEG_INFINITY; // without replacement
                    let px = region[j];
                    picks.push((i, px / n, px % n));
                    flat.push((i * region.len() + j) as i64);
                }
            }
            let targets = tch::no_grad(|| -> Result<Tensor> {
                Ok(self.q2_values(&self.crops(&hm, &picks))?.amax([1], false).clamp(0.0, 1.0))
            })?;
            let flat_t = Tensor::from_slice(&flat).to_device(self.device);
            let pred = q_reg_logit.view([-1]).index_select(0, &flat_t);
            lb = self.term(&pred, &targets);
        }
        let w_aux = self.cfg.agent.aux_outcome_weight;
        let aux = self.aux_loss(&q2_out, &ang_t, batch);
        let total = &l1 + &lb + &l2 + &aux * w_aux;
        let td = (q2_pred.detach() - &r).abs().mean(Kind::Float).double_value(&[]);
        let terms = LossTerms {
            l1: l1.double_value(&[]),
            l1_boltzmann: lb.double_value(&[]),
            l2: l2.double_value(&[]),
            total: total.double_value(&[]),
            td_error: td,
            aux: aux.double_value(&[]),
        };
        Ok((total, terms))
    }

    /// q2's own terms on a batch (L2 and, when on, the auxiliary outcome heads), with
    /// gradients attached: what `q2_step` trains on.
    pub fn q2_loss(&self, batch: &[Sample]) -> Result<Tensor> {
        self.check_batch(batch)?;
        let maps: Vec<&[f32]> = batch.iter().map(|s| s.heightmap.as_slice()).collect();
        let (q2_out, ang_t, r) = self.q2_outputs(&self.heightmaps(&maps), batch)?;
        let l2 = self.term(&q2_out.select(1, 0).gather(1, &ang_t, false).view([-1]), &r);
        Ok(l2 + self.aux_loss(&q2_out, &ang_t, batch) * self.cfg.agent.aux_outcome_weight)
    }

    /// What is wrong with a heightmap the networks are to see, if anything: its size, or NaN
    /// or infinite heights. Shared by choices (`select_tempered`) and SGD (`check_batch`).
    fn check_heightmap(&self, heightmap: &[f32]) -> std::result::Result<(), String> {
        let n = self.side;
        if heightmap.len() != n * n {
            return Err(format!("heightmap has {} heights, not {n}×{n}", heightmap.len()));
        }
        if heightmap.iter().any(|v| !v.is_finite()) {
            return Err("heightmap holds NaN or infinite values".into());
        }
        Ok(())
    }

    /// Refuses a batch the losses cannot use, before any tensor is built from it: a heightmap
    /// of the wrong size or an index off the image would panic inside tch (a crash, not an
    /// error the caller can report), and NaN heights would poison both networks' weights
    /// through one Adam step.
    fn check_batch(&self, batch: &[Sample]) -> Result<()> {
        let (n, angles) = (self.side, self.angles());
        if batch.is_empty() {
            return Err(LearnError::Input("an empty batch".into()));
        }
        for (i, s) in batch.iter().enumerate() {
            let bad = |what: String| Err(LearnError::Input(format!("batch sample {i}: {what}")));
            if let Err(what) = self.check_heightmap(&s.heightmap) {
                return bad(what);
            }
            if s.row >= n || s.col >= n || s.angle >= angles {
                return bad(format!("action (row {}, col {}, angle {}) outside the {n}×{n} image or {angles} angles", s.row, s.col, s.angle));
            }
            if !(0.0..=1.0).contains(&s.reward) {
                return bad(format!("reward {} outside [0, 1]", s.reward));
            }
        }
        Ok(())
    }

    /// q2's logits at a batch's grasp pixels (B, primitives + aux outputs, angles): one pass
    /// gives primitive 0 (the Q values) and the auxiliary heads; with the executed angles
    /// (B, 1) and the rewards (B).
    fn q2_outputs(&self, hm: &Tensor, batch: &[Sample]) -> Result<(Tensor, Tensor, Tensor)> {
        let pix: Vec<(usize, usize, usize)> = batch.iter().enumerate().map(|(i, s)| (i, s.row, s.col)).collect();
        let q2_out = self.q2_output_logits(&self.crops(hm, &pix))?;
        let ang: Vec<i64> = batch.iter().map(|s| s.angle as i64).collect();
        let ang_t = Tensor::from_slice(&ang).to_device(self.device).view([-1, 1]);
        let rewards: Vec<f32> = batch.iter().map(|s| s.reward).collect();
        Ok((q2_out, ang_t, Tensor::from_slice(&rewards).to_device(self.device)))
    }

    /// One extra SGD step for q2 alone (`agent.q2_extra_steps`): L2 and the auxiliary heads,
    /// Adam on q2. q1 is untouched.
    pub fn q2_step(&mut self, batch: &[Sample]) -> Result<f64> {
        self.opt2.zero_grad();
        let loss = self.q2_loss(batch)?;
        let v = loss.double_value(&[]);
        if !v.is_finite() {
            return Err(LearnError::Config(format!("q2's loss became {v} (diverged)")));
        }
        loss.backward();
        self.opt2.step();
        Ok(v)
    }

    /// The loss of a prediction (given as its logit) against a target in [0, 1]: the paper's
    /// Huber on Q = sigmoid(logit), or binary cross-entropy on the logit, whose gradient
    /// (Q − target) does not vanish when the sigmoid saturates.
    fn term(&self, logit: &Tensor, t: &Tensor) -> Tensor {
        match self.cfg.agent.loss {
            LossKind::Huber => logit.sigmoid().smooth_l1_loss(t, Reduction::Mean, 1.0),
            LossKind::CrossEntropy => logit.binary_cross_entropy_with_logits::<Tensor>(t, None, None, Reduction::Mean),
        }
    }

    /// The auxiliary outcome losses (before their weight) from q2's outputs (B, outputs,
    /// angles): at the executed angle, was the descent blocked, did the fingers close on
    /// nothing; grasps with a recorded outcome only. Zero when the heads are off.
    fn aux_loss(&self, q2_out: &Tensor, ang_t: &Tensor, batch: &[Sample]) -> Tensor {
        let mut aux = Tensor::zeros([], (Kind::Float, self.device));
        if self.cfg.agent.aux_outcome_weight <= 0.0 {
            return aux;
        }
        let known: Vec<i64> = (0..batch.len()).filter(|&i| batch[i].outcome.is_some()).map(|i| i as i64).collect();
        if known.is_empty() {
            return aux;
        }
        let known_t = Tensor::from_slice(&known).to_device(self.device);
        let outcomes: Vec<_> = known.iter().map(|&i| batch[i as usize].outcome.unwrap_or_default()).collect();
        let first = self.cfg.q2.primitives as i64;
        let labels = [outcomes.iter().map(|o| o.blocked as u8 as f32).collect::<Vec<_>>(), outcomes.iter().map(|o| o.closed_empty as u8 as f32).collect()];
        for (j, lab) in labels.iter().enumerate() {
            let logit = q2_out.select(1, first + j as i64).gather(1, ang_t, false).view([-1]).index_select(0, &known_t);
            let t = Tensor::from_slice(lab).to_device(self.device);
            aux = aux + logit.binary_cross_entropy_with_logits::<Tensor>(&t, None, None, Reduction::Mean);
        }
        aux
    }

    /// One SGD step on a batch: loss, backward, clamp, Adam on both networks.
    pub fn sgd_step<R: Rng>(&mut self, batch: &[Sample], rng: &mut R) -> Result<LossTerms> {
        self.opt1.zero_grad();
        self.opt2.zero_grad();
        let (loss, terms) = self.loss(batch, rng)?;
        if !terms.total.is_finite() {
            return Err(LearnError::Config(format!("the loss became {} (diverged)", terms.total)));
        }
        loss.backward();
        self.opt1.step();
        self.opt2.step();
        Ok(terms)
    }
}
