//! The learner's settings: networks, agent and training, with the presets (`fast`, `lite`, `paper`).
//! Every switch of the paper's method is here, so each ablation is a config change.

use serde::{Deserialize, Serialize};

use crate::error::{LearnError, Result};
use crate::networks::{Q1Config, Q2Config};
pub use equi::Precision;

/// q1's target on failures (L1').
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FailureTarget {
    /// max over the other angles of the current q2 at the failed pixel (the paper).
    CorrectedQ2,
    /// the reward itself (the "no opt" ablation).
    Reward,
}

/// The pixels L1'' draws from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BoltzmannRegion {
    /// every pixel of the action region (the original: mostly empty floor)
    Action,
    /// the action mask only (falls back to the region where a sample's mask is empty)
    Mask,
}

/// What q2 sees.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Q2Input {
    /// the crop minus a reference height from its centre (the paper)
    MinusZ,
    /// the raw crop
    Raw,
    /// the crop minus the grasp height the simulator will use at that pixel (its patch
    /// rule): positive heights are what the descending fingers will meet
    MinusGraspZ,
}

/// How every term of the loss compares a Q value with its target.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LossKind {
    /// Huber (δ = 1) on Q = sigmoid(logit) (the paper).
    Huber,
    /// binary cross-entropy on the logit: its gradient does not vanish when Q saturates.
    CrossEntropy,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum Exploration {
    /// Boltzmann draws at the training temperature (the paper).
    Boltzmann,
    /// ε-greedy with ε linear from `start` to `end` over `over` grasps.
    EpsilonGreedy { start: f64, end: f64, over: usize },
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AgentConfig {
    pub train_tau: f64,
    /// Training temperature of q2's angle draw; `None`: `train_tau` (the paper: one for both).
    /// q2 learns only the angles it executes, so a hotter angle draw tries the angles it ranks
    /// second more often at the pixels q1 picks. With `rerank_pixels` it is the temperature of
    /// the joint (pixel, angle) draw. Measured at 0.02 on `lite` (stop 23, docs/experiments.md): slower
    /// early, level after 600 grasps.
    pub train_angle_tau: Option<f64>,
    pub test_tau: f64,
    /// Uniformly random actions (from the mask) for the first grasps.
    pub random_grasps: usize,
    /// SGD starts once this many grasps are done.
    pub training_offset: usize,
    pub exploration: Exploration,
    pub lr: f64,
    /// q2's own Adam learning rate; `None`: `lr` (the paper: one rate for both).
    pub q2_lr: Option<f64>,
    /// Adam's rate from a training grasp on, e.g. `[{ from = 150, lr = 3e-4 }]`: `lr` for the
    /// SGD after grasps 1–150, 3e-4 from the 151st grasp on (q2's rate, when `q2_lr` sets
    /// one, scales by the same ratio). Empty: `lr` throughout (the paper). Why: a schedule in
    /// the run's config reproduces in one command what copying a run and resuming it with
    /// `lr` edited does, and `symgrasp summary` sees it. Measured on `fast` (docs/experiments.md, "A
    /// learning-rate schedule"): 6e-4 for the first 150 or 300 grasps, then 3e-4, kept 6e-4's
    /// lead after 150 grasps but not after 600, so `fast` has none.
    pub lr_schedule: Vec<LrStep>,
    pub weight_decay: f64,
    pub grad_clamp: f64,
    pub batch: usize,
    pub sgd_steps_per_grasp: usize,
    pub buffer: usize,
    /// With a failed newest grasp, this many batch slots take the newest entries.
    pub prioritise_failures: usize,
    /// This many batch slots take the newest entries (the newest grasp's augmented copies)
    /// whatever its outcome; 0 = off (the paper). With `prioritise_failures` the larger
    /// applies after a failure. Why: a uniform draw from a growing buffer trains little on the
    /// newest grasps (at grasp 100 the one just made is drawn ~0.4 times in the next 50
    /// steps), while the paper's failure prioritising, which fixes that for failures only,
    /// cost `fast` early training success (stop 28). This keeps the batch's success/failure
    /// balance that of the data. Measured (stop 39, `lite`, N = 2): +0.025 ± 0.061 test success
    /// at 150 grasps over 12 paired runs, −0.013 ± 0.106 at 300 over 4: no effect beyond the
    /// seed spread, hence off.
    pub newest_in_batch: usize,
    /// Augmented copies stored per grasp (0: the grasp itself).
    pub augment_copies: usize,
    pub augment_rotate: bool,
    pub augment_flip: bool,
    pub augment_translation_std: f32,
    pub failure_target: FailureTarget,
    /// Weight of L1' at the 8 q1 cells around the grasp's own (q1's resolution: offsets of
    /// `q1_downsample` heightmap pixels), with the grasp's own target; 0 = off, the paper,
    /// which trains q1 at the one executed pixel. Why: outcomes are smooth in the action (a
    /// success stays one in 91–95 % of 1-px moves, stop 13), so each grasp says something of
    /// its neighbourhood, and early on q1 has few labels. 1: the neighbours together weigh as
    /// much as the grasp's own cell. Measured at 1 (stop 47, `fast`, 6 seeds): +0.033 ± 0.060
    /// on 500 test grasps after 150 grasps, all of it one seed whose run without the switch
    /// collapsed (−0.024 ± 0.024 over the other five): level, so off in every preset.
    pub l1_neighbours: f64,
    pub loss: LossKind,
    /// Dilation radius (pixels) of the action mask the agent draws its pixels from and, with
    /// `boltzmann_region = "mask"`, trains L1'' on; `None`: the simulator's episode rule (4 px,
    /// the original's `dilation_aperture` 4). In the original it is the agent's parameter, and
    /// its scripts sweep it. Why smaller: the 4-px disk lets the gripper centre land up to
    /// 1.2 cm beside an object on the floor, where a greedy policy closed on nothing and, the
    /// scene unchanged, did so again until the episode ended (stop 24, docs/experiments.md).
    pub mask_dilation: Option<usize>,
    /// k of L1'' (pixels drawn from softmax(q1) per sample, q1 trained towards max q2 there); 0 = off.
    /// The paper's 10 costs q2 a no-gradient pass over batch × k crops per step. Measured at 3
    /// on `lite` (stop 42, docs/experiments.md): the SGD step 27 % shorter (`fast`'s time per
    /// grasp a third shorter), learning level within the seed spread (−0.056 ± 0.072 after
    /// 150 grasps over 12 seeds, +0.042 ± 0.048 on 500 test grasps after 300 over 8), so
    /// `lite`, the preset for a time budget, takes 3; `fast` and `paper` keep the paper's 10.
    /// `fast` at 3 read −0.071 ± 0.089 after 150 grasps over 6 seeds, and `lite` at 20
    /// −0.165 ± 0.065, its descents blocked more often (stop 43). The same `fast` runs continued
    /// to 300 grasps read +0.021 ± 0.054 at 3, their descents blocked less at 6 of 6 seeds
    /// (stop 44). The README's main job at 3 read 0.48 after 150 grasps against 0.84 at 10
    /// (seed 0; 0.75 against 0.80 at seed 1; stop 45), and every 150-grasp comparison so far has 3 behind, so `fast`, the
    /// preset for CPUs whose bf16 already meets the time budget at 10, keeps 10. Runs at 10 to
    /// 150 grasps, then 3, learnt as those at 10 throughout to 600 (6 seeds, stops 45–48); that
    /// is `boltzmann_pixels_schedule = [{ from = 150, pixels = 3 }]`, `fast`'s in f32 since stop 48.
    pub boltzmann_pixels: usize,
    /// k of L1'' from a training grasp on, e.g. `[{ from = 150, pixels = 3 }]`:
    /// `boltzmann_pixels` for the SGD after grasps 1–150, 3 from the 151st grasp on. Empty:
    /// `boltzmann_pixels` throughout (the paper). Why: k = 3 costs q2's no-gradient pass a
    /// third of 10's crops, but has been behind 10 at 150 grasps in every comparison, while a
    /// run at 10 handed to 3 at 150 grasps learnt as 10 does (stop 45); a schedule keeps 10's
    /// first 150 grasps bit for bit and 3's step after them, in one command. Measured to 600
    /// grasps (stops 46–48, `fast`, 6 seeds): +0.025 ± 0.029 on 500 test grasps against 10
    /// throughout (+0.015 ± 0.033 on the runs' own 200), training success over grasps
    /// 301–600 +0.081 ± 0.031 (up at 6 of 6), the SGD step 28–31 % shorter after grasp 150
    /// in f32; so `fast` carries it in f32 (stop 48) and, since stop 52, wherever the CPU lacks AMX;
    /// it is empty in `fast` with AMX, `lite` and `paper`.
    pub boltzmann_pixels_schedule: Vec<PixelsStep>,
    /// Where L1'' draws its pixels: the whole action region (the original) or only the action
    /// mask (heights above 5 mm dilated by 4 px, the simulator's default mask), where the agent acts.
    pub boltzmann_region: BoltzmannRegion,
    pub q2_input: Q2Input,
    /// Redraw a pixel (≤ 10 times) whose crop has almost nothing in its centre.
    pub crop_check: bool,
    /// Pixels q2 rates per non-random choice: this many distinct pixels are drawn from the
    /// Boltzmann policy of q1, q2 rates each at every angle, and the (pixel, angle) pair is
    /// drawn from the Boltzmann policy of those q2 values at the same temperature. 0 or 1:
    /// the paper's sequential choice (q1's draw, then q2's angle there). Why: q1 only
    /// approximates max over angles of q2 (L1' and L1'' distil it), on a coarser map; q2 is
    /// the critic trained on the executed grasps, so rating the few best pixels with it is a
    /// closer maximiser of the learned Q at a few crops' cost.
    pub rerank_pixels: usize,
    /// When action selection averages each network's logits over the exact symmetries it
    /// lacks (`Ensemble`): never, in test choices only, or in every choice.
    pub ensemble: Ensemble,
    /// Weight of the auxiliary outcome losses; 0 = off (the paper). q2 then also predicts, at
    /// every angle, whether the descent is blocked and whether the fingers close on nothing
    /// (its outputs after the primitives: `q2.aux_outputs = 2`), trained by cross-entropy at
    /// the executed angle. Why: a failure's reward says only that it failed; a robot also
    /// measures why (the arm stopped early, the gripper closed fully), and both are facts
    /// about the crop's geometry that q2's features can learn from every failure.
    pub aux_outcome_weight: f64,
    /// Extra SGD steps per grasp for q2 alone (L2 and the auxiliary heads, each on a fresh
    /// batch), after the joint steps; 0 = none (the paper). Why: q2 is the critic that ranks
    /// the angles, it is still learning after 1000 steps when trained alone on saved buffers,
    /// and a step on it alone costs a fraction of a joint step (no q1, no L1'' targets).
    pub q2_extra_steps: usize,
    /// Leave out the angles whose open fingers would land on something, metres; `None`: off
    /// (the paper). With `Some(c)`, an angle at the chosen pixel is drawn only where both
    /// finger footprints lie on the tray floor below the grasp height + c on the heightmap
    /// (`sim::clearance::FingerClearance`, the scripted heuristic's check, 5 mm there); a
    /// pixel with no such angle is redrawn, up to 10 times with the crop check, and kept with
    /// every angle after that. Random grasps follow the same rule. Why: a third of the
    /// learned policy's failures are descents blocked by a finger landing on the target or a
    /// neighbour (docs/experiments.md, "Where the trained agent fails"), a fact the heightmap shows and a
    /// robot can check, which q2 learns only slowly from one outcome per grasp. Measured on
    /// `fast` at 5 mm (docs/experiments.md, stop 27): an untrained agent's test success nearly doubles
    /// (0.41 against 0.22), level after 150 grasps, 0.03 behind after 600; off by default.
    pub finger_clearance: Option<f64>,
    /// Test choices also rate the 8 half-step angles (2k + 1)π/16 between q2's own: q2 rates
    /// them on the heightmap turned by −π/16 about the chosen pixel (where the grasp at
    /// (2k + 1)π/16 is the grasp at kπ/8), and the angle is drawn from all 16. false: q2's 8
    /// angles (the paper). Training choices never use them (q2 learns only its own 8 angles,
    /// and a stored grasp needs one of them). Why: at 22.5° steps the best angle can miss a
    /// box's axis by up to 11.25°, which widens what the fingers must span by up to a fifth of
    /// its depth; half of the last-object failures are objects nearly as wide as the opening
    /// (docs/experiments.md, stop 24). Costs one more q2 pass per choice. Measured on `lite`
    /// (stop 35): +0.018 ± 0.015 over 1000 test grasps, 4 seeds, within the spread; off.
    pub test_half_angles: bool,
    /// Test choices rate each pixel by the mean of q1 over the k × k window around it (k odd;
    /// 1: q1 itself, the paper). Training choices never use it. Why: many test failures in
    /// clutter are grasps at the edge of what works, which lift at 1–3 of eight jittered
    /// draws (12–15 of 32, docs/experiments.md, stop 36); a pixel whose neighbours q1 also
    /// rates high is a grasp that tolerates the error of the heightmap and of the arm.
    /// Measured (stop 55, 6 seeds, 500 test grasps after 1500): K = 3 / 5 / 7 −0.007 / +0.005
    /// / +0.002, ± 0.021–0.025; off.
    pub test_q1_smooth: usize,
    /// Test choices rate each angle by (1 − 2w) q2(θ) + w (q2(θ − π/angles) + q2(θ + π/angles)),
    /// angles modulo π (the gripper's symmetry); 0: q2 itself (the paper). Training choices never
    /// use it. Why: the angle's counterpart of `test_q1_smooth`. Measured (stop 55, 6 seeds,
    /// 500 test grasps): W = 0.25 +0.023 ± 0.021 after 1500, −0.011 ± 0.015 after 600; off.
    pub test_q2_smooth: f64,
}

/// One step of `agent.lr_schedule`: Adam's rate for the SGD of every grasp after the first
/// `from` grasps.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LrStep {
    pub from: usize,
    pub lr: f64,
}

/// One step of `agent.boltzmann_pixels_schedule`: k of L1'' for the SGD of every grasp after
/// the first `from` grasps.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PixelsStep {
    pub from: usize,
    pub pixels: usize,
}

impl AgentConfig {
    /// The batch slots the newest entries take (`prioritise_failures`, `newest_in_batch`).
    pub fn newest_slots(&self) -> crate::replay::NewestSlots {
        crate::replay::NewestSlots { after_failure: self.prioritise_failures, always: self.newest_in_batch }
    }

    /// (q1's, q2's) Adam rates for the SGD that follows the grasp with index `grasp`
    /// (`grasp` grasps done before it): the last schedule step with `from <= grasp`, else `lr`.
    pub fn lr_at(&self, grasp: usize) -> (f64, f64) {
        // Before the first step the rates are exactly the configured ones (no ratio), so runs
        // without a schedule train bit for bit as before the key existed.
        match self.lr_schedule.iter().rev().find(|s| s.from <= grasp) {
            None => (self.lr, self.q2_lr.unwrap_or(self.lr)),
            Some(s) => (s.lr, self.q2_lr.map_or(s.lr, |q2| q2 * (s.lr / self.lr))),
        }
    }

    /// k of L1'' for the SGD that follows the grasp with index `grasp` (`grasp` grasps done
    /// before it): the last `boltzmann_pixels_schedule` step with `from <= grasp`, else
    /// `boltzmann_pixels`.
    pub fn boltzmann_pixels_at(&self, grasp: usize) -> usize {
        self.boltzmann_pixels_schedule.iter().rev().find(|s| s.from <= grasp).map_or(self.boltzmann_pixels, |s| s.pixels)
    }

    /// This config with its schedules moved on by `grasp` grasps: at grasp i it trains with
    /// the rates and k that this one uses at grasp `grasp + i`. Why: `bench train` times a
    /// few dozen grasps from an empty buffer, so without this it only ever sees a
    /// schedule's first step (f32 `fast` hands L1'' over from 10 to 3 pixels at grasp 150).
    pub fn schedules_from(&self, grasp: usize) -> AgentConfig {
        let mut a = self.clone();
        let (l1, l2) = self.lr_at(grasp);
        a.lr = l1;
        // lr_at scales q2's rate by each step's ratio to `lr`; with `lr` moved, the same
        // ratio applied to the moved q2 rate gives every later step the same q2 rate.
        a.q2_lr = self.q2_lr.map(|_| l2);
        a.lr_schedule = self.lr_schedule.iter().filter(|s| s.from > grasp).map(|s| LrStep { from: s.from - grasp, lr: s.lr }).collect();
        a.boltzmann_pixels = self.boltzmann_pixels_at(grasp);
        a.boltzmann_pixels_schedule = self
            .boltzmann_pixels_schedule
            .iter()
            .filter(|s| s.from > grasp)
            .map(|s| PixelsStep { from: s.from - grasp, pixels: s.pixels })
            .collect();
        a
    }
}

/// The selection ensemble: each network's logits averaged over the exact symmetries it lacks:
/// q1 over the `q1_downsample`² phases of its average pooling (a scene shifted by one
/// pixel is not a pooled scene shifted), q2 over the crop's mirror image about the grasp
/// pixel (q2 is C16-equivariant, not D16; the two-finger gripper is mirror-symmetric, so
/// the mirrored crop's angle −θ rates θ). An ensemble of the same weights: it changes
/// what is chosen, not what is learned. Costs q1_downsample² q1 passes and 2 q2 passes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", try_from = "EnsembleSetting")]
pub enum Ensemble {
    /// Every choice uses the networks as they are (the paper).
    Off,
    /// Test choices (evaluations, `symgrasp eval`) use the ensemble; training choices do not.
    Test,
    /// Every choice, exploration in training included.
    Always,
}

impl Ensemble {
    /// The setting a plain on/off switch means: every choice, or none.
    pub fn from_switch(on: bool) -> Ensemble {
        if on {
            Ensemble::Always
        } else {
            Ensemble::Off
        }
    }
}

/// How `agent.ensemble` may be written: a name, or (as run folders of the first version
/// wrote it) a boolean, true meaning every choice.
#[derive(Deserialize)]
#[serde(untagged)]
enum EnsembleSetting {
    Switch(bool),
    Name(String),
}

impl TryFrom<EnsembleSetting> for Ensemble {
    type Error = String;
    fn try_from(v: EnsembleSetting) -> std::result::Result<Self, String> {
        match v {
            EnsembleSetting::Switch(on) => Ok(Ensemble::from_switch(on)),
            EnsembleSetting::Name(n) => match n.as_str() {
                "off" => Ok(Ensemble::Off),
                "test" => Ok(Ensemble::Test),
                "always" => Ok(Ensemble::Always),
                _ => Err(format!("agent.ensemble {n:?}: expected \"off\", \"test\" or \"always\"")),
            },
        }
    }
}

impl Default for AgentConfig {
    fn default() -> Self {
        AgentConfig {
            train_tau: 0.01,
            train_angle_tau: None,
            test_tau: 0.002,
            random_grasps: 20,
            training_offset: 20,
            exploration: Exploration::Boltzmann,
            lr: 1e-4,
            q2_lr: None,
            lr_schedule: Vec::new(),
            weight_decay: 1e-5,
            grad_clamp: 1.0,
            batch: 8,
            sgd_steps_per_grasp: 1,
            buffer: 100_000,
            prioritise_failures: 4,
            newest_in_batch: 0,
            augment_copies: 8,
            augment_rotate: true,
            augment_flip: true,
            augment_translation_std: 4.8,
            failure_target: FailureTarget::CorrectedQ2,
            l1_neighbours: 0.0,
            loss: LossKind::Huber,
            boltzmann_pixels: 10,
            boltzmann_pixels_schedule: Vec::new(),
            boltzmann_region: BoltzmannRegion::Action,
            mask_dilation: None,
            q2_input: Q2Input::MinusZ,
            crop_check: true,
            rerank_pixels: 0,
            ensemble: Ensemble::Off,
            aux_outcome_weight: 0.0,
            q2_extra_steps: 0,
            finger_clearance: None,
            test_half_angles: false,
            test_q1_smooth: 1,
            test_q2_smooth: 0.0,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    pub grasps: usize,
    pub eval_every: usize,
    pub eval_grasps: usize,
    pub checkpoint_every: usize,
    pub seed: u64,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig { grasps: 1500, eval_every: 150, eval_grasps: 200, checkpoint_every: 50, seed: 0 }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LearnerConfig {
    pub preset: String,
    pub q1: Q1Config,
    /// q1 runs on the heightmap average-pooled by this factor; its map is scaled back up.
    pub q1_downsample: usize,
    pub q2: Q2Config,
    /// Heights are multiplied by this before entering the networks (1 = metres, as the
    /// original). Small networks learn far faster on inputs of order one.
    #[serde(default = "one")]
    pub input_scale: f64,
    /// q1 sees each heightmap minus its mean. Why: heights are ≥ 0 and most of the view is
    /// above the floor (tray walls, objects), so a stem field whose filter sums below zero is
    /// negative almost everywhere and its ReLU passes nothing; with the `fast` stem's two
    /// fields, 7 of 32 initialisations started with a stem under 10 % active, and some kept a
    /// constant Q map for hundreds of grasps (docs/experiments.md, "Dead units in the small q1"). Centred,
    /// every filter sees both signs.
    #[serde(default)]
    pub q1_centre_input: bool,
    /// q1 sees each heightmap minus this many metres (then × `input_scale`), in place of its
    /// own mean: a fixed reference. Why: an image's mean is mostly the tray walls and the
    /// objects, and it falls as the tray empties (0.043–0.048 m with 15 GraspNet-1B objects,
    /// 0.030 m with one left, over three heuristic episodes: `sim` example `view_mean`), so under
    /// `q1_centre_input` an object on the floor enters q1 0.3 units (at scale 20) higher
    /// when it is alone than in clutter, and every spot's input moves when anything
    /// elsewhere is lifted. A constant keeps the floor at one value in every scene and, like
    /// the mean, gives filters both signs. Cannot be combined with `q1_centre_input`.
    /// Measured (stop 40, `lite`, 0.04 m): +0.024 ± 0.036 test success on 500 test grasps
    /// after 300 over 8 seeds, the last object level, training success over grasps 21–150
    /// −0.075 ± 0.052: no gain and a slower start, hence unset in every preset.
    #[serde(default)]
    pub q1_input_offset: Option<f64>,
    /// The initial weights of both output layers are multiplied by this.
    #[serde(default = "one")]
    pub head_init_scale: f64,
    /// The variance gain of every convolution's random initial filter: the expected squared
    /// filter norm per output channel (so its output's second moment over its input's, on
    /// unit inputs). 2 (the default): He's gain for a ReLU network, which keeps activations
    /// at their input's scale through any depth. 1: e2cnn's `generalized_he_init`, which the
    /// original uses: each coefficient has variance 1/(input irrep types × basis elements
    /// of that type feeding the output irrep) and each basis element a squared norm equal to
    /// its output irrep's dimension (checked on the reference bases), so each output channel
    /// gets a unit filter norm, and the signal halves at every ReLU. The untrained `paper`
    /// preset's q1 read Q = 0.498 at its first choice with gain 1 and 0.988 with gain 2
    /// (seed 1, stop 37 in docs/experiments.md). Applied by scaling the He draw by √(gain / 2).
    #[serde(default = "two")]
    pub init_gain: f64,
    /// The number format of every convolution (`f32` or `bf16`; parameters and Adam stay
    /// f32). A config without the key (runs saved before it existed) computes in f32.
    #[serde(default)]
    pub precision: Precision,
    #[serde(default)]
    pub agent: AgentConfig,
    #[serde(default)]
    pub train: TrainConfig,
}

fn one() -> f64 {
    1.0
}

fn two() -> f64 {
    2.0
}

impl LearnerConfig {
    /// The exact networks of the original (sections 2.1–2.3).
    pub fn paper() -> Self {
        LearnerConfig {
            preset: "paper".into(),
            q1: Q1Config::paper(),
            q1_downsample: 1,
            q2: Q2Config::paper(),
            input_scale: 1.0,
            q1_centre_input: false,
            q1_input_offset: None,
            head_init_scale: 1.0,
            // e2cnn's initialisation, as the original: unit gain (stop 37, docs/experiments.md).
            init_gain: 1.0,
            precision: Precision::F32,
            agent: AgentConfig::default(),
            train: TrainConfig::default(),
        }
    }

    /// The default: the same architecture, narrower, with q1 at half resolution; sized by
    /// measurement (docs/experiments.md, "Medium networks") to approach the paper's sample
    /// efficiency at a fraction of the compute.
    pub fn fast() -> Self {
        // bf16 convolutions where the CPU has them natively (AMX, or AVX-512 BF16 since
        // stop 35): the same learning at a fraction of the SGD time (docs/experiments.md,
        // "bf16 convolutions and two SGD steps per grasp" and stop 35); elsewhere f32. A run
        // records the choice in its config.toml, so it resumes and evaluates the same way.
        let precision = if Precision::cpu_has_native_bf16() { Precision::Bf16 } else { Precision::F32 };
        LearnerConfig {
            preset: "fast".into(),
            // Half the paper's fields in both networks (q1 [8, 16, 32, 64] with the paper's
            // 16-scalar head, on the heightmap pooled to 64×64; q2 [4, 8, 16, 32]): a quarter
            // of the paper's parameters: 1.5 M and 0.27 M. Against the stop-16 size
            // (q1 [4, 4, 8, 8], q2 [2, 4, 8, 8], ~1/20 of these parameters) it tested
            // better on every one of 4 seeds after 600 grasps (docs/experiments.md, "Medium networks").
            // A centred input keeps every stage of q1 awake at initialisation (docs/experiments.md, "Dead
            // units in the small q1").
            q1: Q1Config { rotations: 4, flip: true, fields: vec![8, 16, 32, 64], kernel: 3, head_channels: 16 },
            q1_downsample: 2,
            q2: Q2Config { rotations: 16, fields: vec![4, 8, 16, 32], first_kernel: 7, block_kernel: 5, crop: 32, primitives: 1, aux_outputs: 0 },
            input_scale: 20.0,
            q1_centre_input: true,
            q1_input_offset: None,
            // Zeroed output layers: both networks start at exactly Q = 0.5 on any input. With
            // small random heads the untrained q2 read anywhere from 0.15 to 0.97 on real crops
            // (saturated sigmoids, tiny gradients, failure targets near 1).
            head_init_scale: 0.0,
            init_gain: 2.0,
            precision,
            // Adam moves every parameter by about lr per step, so a smaller network changes its
            // function less per step at the same rate: the paper's 1e-4 suits its 7 M
            // parameters, 1e-3 suited the ~83 k of the stop-16 `fast`, 3e-4 these 1.8 M.
            // Three of the paper's agent settings differ, measured on GraspNet-1B over 4 seeds
            // (docs/experiments.md, stops 10–11): cross-entropy on the logits instead of Huber on Q (whose
            // gradient vanishes once a Q value saturates: the `paper` preset's q1 read 1.0 at
            // every pixel it chose from its 22nd grasp to its 67th, where it was stopped, at
            // seed 1), L1'' drawn over the action mask instead of the whole region (the empty
            // floor holds no grasp worth teaching q1), and no failure prioritising (after each
            // failure it fills half of a batch of 8 with that failure's copies, so the few
            // early successes are drawn half as often).
            agent: AgentConfig {
                lr: 3e-4,
                loss: LossKind::CrossEntropy,
                boltzmann_region: BoltzmannRegion::Mask,
                prioritise_failures: 0,
                // Wherever `fast`'s grasp at 10 is over the 1 s budget (every CPU without AMX:
                // 3–4 s in f32 on AVX2, 1.6–1.8 s in bf16 on a Zen 4 and a median 1.25 s on a
                // Zen 5 with AVX-512 BF16, stops 35 and 52): the paper's k = 10 L1'' pixels for
                // the first 150 grasps, then 3, whose no-gradient q2 pass over 24 crops in place
                // of 80 takes 28–31 % off the SGD step (a median 0.92 s per grasp on that Zen 5,
                // 0.77× 10's side by side). Against 10 throughout over 6 seeds to
                // 600 grasps in f32 (stops 45–48, docs/experiments.md): +0.025 ± 0.029 on 500
                // test grasps at 600, training success over grasps 301–600 +0.081 ± 0.031 (up
                // at 6 of 6), the first 150 grasps bit for bit 10's. With AMX `fast` meets the
                // budget at 10 (690 ms, stop 17), and its figures past 150 grasps were measured
                // there.
                boltzmann_pixels_schedule: if Precision::cpu_has_amx_bf16() { Vec::new() } else { vec![PixelsStep { from: 150, pixels: 3 }] },
                ..AgentConfig::default()
            },
            train: TrainConfig::default(),
        }
    }

    /// `fast` at a quarter of the paper's fields, for CPUs without native bf16 (AVX2, and
    /// AVX-512 without BF16), where `fast`'s f32 convolutions cost ~4 s per training grasp
    /// (1.6–1.8 s in bf16 on a Zen 4 with AVX-512 BF16, stop 35): the same structure and agent with q1 [4, 8, 16, 32], q2 [2, 4, 8, 16] and 3×3
    /// kernels in q2's first block (its 32×32 stage held most of q2's arithmetic) and L1'' at
    /// 3 pixels per sample (stop 42), which fits
    /// the 1 s per grasp budget there, at a cost in success measured in docs/experiments.md ("A preset
    /// for CPUs without bf16"). Adam's rate sits between `fast`'s 3e-4 (1.8 M parameters) and
    /// the stop-16 size's 1e-3 (83 k): these are 0.44 M.
    pub fn lite() -> Self {
        let mut c = Self::fast();
        c.preset = "lite".into();
        c.q1.fields = vec![4, 8, 16, 32];
        c.q2.fields = vec![2, 4, 8, 16];
        c.q2.block_kernel = 3;
        c.agent.lr = 5e-4;
        // L1'' at 3 pixels per sample, not 10: q2's no-gradient pass over 24 crops in place
        // of 80 takes 27 % off the SGD step, and no learning cost showed over 8–12 seeds
        // (docs/experiments.md, stop 42).
        c.agent.boltzmann_pixels = 3;
        c.agent.boltzmann_pixels_schedule.clear();
        c
    }

    pub fn preset(name: &str) -> Result<Self> {
        match name {
            "fast" => Ok(Self::fast()),
            "lite" => Ok(Self::lite()),
            "paper" => Ok(Self::paper()),
            other => Err(LearnError::Config(format!("unknown preset {other:?} ({})", PRESETS.join(", ")))),
        }
    }

    /// This configuration with the keys of a TOML text merged over it, table by table (keys it
    /// does not give keep their values): how ablations and variants are written.
    ///
    /// One rule beyond the merge: a text that sets `agent.boltzmann_pixels` and no
    /// `agent.boltzmann_pixels_schedule` means that k throughout, so the preset's schedule
    /// (`fast` in f32 hands over to 3 at 150 grasps) is dropped; otherwise an ablation at,
    /// say, k = 20 would silently train at 3 after its 150th grasp.
    pub fn with_overrides(&self, toml_text: &str) -> Result<Self> {
        let over: toml::Value = toml::from_str(toml_text).map_err(|e| LearnError::Config(format!("not TOML: {e}")))?;
        let agent_keys = over.get("agent").and_then(|a| a.as_table());
        let k_alone = agent_keys.is_some_and(|a| a.contains_key("boltzmann_pixels") && !a.contains_key("boltzmann_pixels_schedule"));
        let mut v = toml::Value::try_from(self).map_err(|e| LearnError::Config(e.to_string()))?;
        merge(&mut v, over);
        let mut merged: Self = v.try_into().map_err(|e: toml::de::Error| LearnError::Config(e.to_string()))?;
        if k_alone {
            merged.agent.boltzmann_pixels_schedule.clear();
        }
        Ok(merged)
    }

    pub fn validate(&self, heightmap_side: usize) -> Result<()> {
        let bad = |m: String| Err(LearnError::Config(m));
        let a = &self.agent;
        if !PRESETS.contains(&self.preset.as_str()) {
            return bad(format!(
                "preset {:?} is not one of {} (it names the preset a config starts from: choose it with --preset)",
                self.preset,
                PRESETS.join(", ")
            ));
        }
        if !(finite_positive(a.train_tau) && finite_positive(a.test_tau)) || a.train_angle_tau.is_some_and(|t| !finite_positive(t)) {
            return bad(format!(
                "agent: the temperatures (train_tau {}, test_tau {}, train_angle_tau {:?}) must be finite numbers > 0",
                a.train_tau, a.test_tau, a.train_angle_tau
            ));
        }
        if a.batch == 0 || a.buffer == 0 || !finite_positive(a.lr) || a.q2_lr.is_some_and(|l| !finite_positive(l)) {
            return bad(format!(
                "agent: batch {} and buffer {} must be ≥ 1, lr {} and q2_lr {:?} finite numbers > 0",
                a.batch, a.buffer, a.lr, a.q2_lr
            ));
        }
        if !(a.weight_decay.is_finite() && a.weight_decay >= 0.0) || !finite_positive(a.grad_clamp) {
            return bad(format!(
                "agent: weight_decay {} must be a finite number ≥ 0 and grad_clamp {} a finite number > 0",
                a.weight_decay, a.grad_clamp
            ));
        }
        if let Exploration::EpsilonGreedy { start, end, over } = a.exploration {
            if ![start, end].iter().all(|e| (0.0..=1.0).contains(e)) || over == 0 {
                return bad(format!(
                    "agent.exploration: epsilon_greedy's start {start} and end {end} must be in [0, 1] and over {over} ≥ 1 grasp"
                ));
            }
        }
        // Translations are in heightmap pixels: a spread wider than the image has no meaning.
        if !(a.augment_translation_std.is_finite() && (0.0..=heightmap_side as f32).contains(&a.augment_translation_std)) {
            return bad(format!(
                "agent.augment_translation_std {} must be a finite number of pixels in [0, {heightmap_side}] (the heightmap's side)",
                a.augment_translation_std
            ));
        }
        // Each of the batch × k pixels of L1'' costs q2 one crop per SGD step: past a few
        // hundred that is seconds and gigabytes per step (an allocation failure at 100,000).
        for (key, k) in std::iter::once(("agent.boltzmann_pixels".to_string(), a.boltzmann_pixels)).chain(
            a.boltzmann_pixels_schedule.iter().enumerate().map(|(i, s)| (format!("agent.boltzmann_pixels_schedule[{i}].pixels"), s.pixels)),
        ) {
            if k > 256 {
                return bad(format!("{key} {k} must be at most 256 (the paper: 10; 0: no L1'')"));
            }
        }
        if a.test_q1_smooth % 2 == 0 || a.test_q1_smooth > 15 {
            return bad(format!("agent.test_q1_smooth {} must be an odd window side from 1 (off) to 15 px", a.test_q1_smooth));
        }
        if !(a.test_q2_smooth.is_finite() && (0.0..0.5).contains(&a.test_q2_smooth)) {
            return bad(format!("agent.test_q2_smooth {} must be a weight in [0, 0.5) (0: off)", a.test_q2_smooth));
        }
        if let Some(d) = a.mask_dilation.filter(|&d| d > sim::MAX_MASK_DILATION) {
            return bad(format!("agent.mask_dilation {d} must be at most {} px (the paper: 4)", sim::MAX_MASK_DILATION));
        }
        if !finite_positive(self.input_scale) || !(self.head_init_scale.is_finite() && self.head_init_scale >= 0.0) {
            return bad(format!(
                "input_scale {} must be a finite number > 0 and head_init_scale {} a finite number ≥ 0",
                self.input_scale, self.head_init_scale
            ));
        }
        for (i, s) in a.lr_schedule.iter().enumerate() {
            if !finite_positive(s.lr) {
                return bad(format!("agent.lr_schedule[{i}]: lr {} must be a finite number > 0", s.lr));
            }
        }
        steps_in_order("agent.lr_schedule", a.lr_schedule.iter().map(|s| s.from))?;
        steps_in_order("agent.boltzmann_pixels_schedule", a.boltzmann_pixels_schedule.iter().map(|s| s.from))?;
        // Every choice runs q2 on this many crops at once; past a few hundred that is seconds
        // and gigabytes per grasp, never a useful policy.
        if a.rerank_pixels > 256 {
            return bad(format!("agent.rerank_pixels {} must be at most 256 (0 or 1: the paper's sequential choice)", a.rerank_pixels));
        }
        if !(a.l1_neighbours.is_finite() && (0.0..=8.0).contains(&a.l1_neighbours)) {
            return bad(format!("agent.l1_neighbours {} must be a finite weight in [0, 8] (0: off, the paper)", a.l1_neighbours));
        }
        if let Some(c) = a.finger_clearance.filter(|c| !(c.is_finite() && *c >= 0.0)) {
            return bad(format!("agent.finger_clearance {c} must be a finite number of metres ≥ 0"));
        }
        if !(self.init_gain > 0.0 && self.init_gain <= 16.0) {
            return bad(format!("init_gain {} must be in (0, 16] (2: He, 1: e2cnn's generalised He init)", self.init_gain));
        }
        if let Some(o) = self.q1_input_offset {
            if !(o.is_finite() && o.abs() <= 1.0) {
                return bad(format!("q1_input_offset {o} must be a finite number of metres within ±1"));
            }
            if self.q1_centre_input {
                return bad("q1_input_offset and q1_centre_input both set: q1's input takes one reference, a constant or each image's mean".into());
            }
        }
        if a.newest_in_batch > a.batch {
            return bad(format!("agent.newest_in_batch {} must be at most the batch ({})", a.newest_in_batch, a.batch));
        }
        if a.q2_extra_steps > 64 {
            return bad(format!("agent.q2_extra_steps {} must be at most 64", a.q2_extra_steps));
        }
        if !(a.aux_outcome_weight >= 0.0 && a.aux_outcome_weight.is_finite()) {
            return bad(format!("agent.aux_outcome_weight {} must be a finite number ≥ 0", a.aux_outcome_weight));
        }
        if a.aux_outcome_weight > 0.0 && self.q2.aux_outputs < 2 {
            return bad(format!(
                "agent.aux_outcome_weight > 0 needs q2.aux_outputs = 2 (the blocked and closed-empty heads), got {}",
                self.q2.aux_outputs
            ));
        }
        if self.q1_downsample == 0 || heightmap_side % (self.q1_downsample << (self.q1.fields.len())) != 0 {
            return bad(format!(
                "q1: the {heightmap_side}-px heightmap / downsample {} must be divisible by 2^{}",
                self.q1_downsample,
                self.q1.fields.len()
            ));
        }
        if self.q2.crop % 2 != 0 || self.q2.crop > heightmap_side {
            return bad(format!("q2.crop {} must be even and at most the heightmap side", self.q2.crop));
        }
        if self.train.eval_every == 0 || self.train.checkpoint_every == 0 {
            return bad("train: eval_every and checkpoint_every must be ≥ 1".into());
        }
        if self.train.eval_grasps == 0 {
            return bad("train.eval_grasps 0 (--eval-grasps) must be ≥ 1: every evaluation point is a test success over that many grasps".into());
        }
        Ok(())
    }
}

/// The presets' names, as `LearnerConfig::preset` knows them.
pub const PRESETS: [&str; 3] = ["fast", "lite", "paper"];

fn finite_positive(x: f64) -> bool {
    x.is_finite() && x > 0.0
}

/// A schedule's steps (`agent.lr_schedule`, `agent.boltzmann_pixels_schedule`) must start at
/// strictly increasing grasps, so that "the last step with `from <= grasp`" is one step.
fn steps_in_order(key: &str, froms: impl Iterator<Item = usize>) -> Result<()> {
    let mut before: Option<usize> = None;
    for (i, from) in froms.enumerate() {
        if let Some(b) = before.filter(|&b| from <= b) {
            return Err(LearnError::Config(format!("{key}[{i}]: from = {from} must be greater than the step before's {b}")));
        }
        before = Some(from);
    }
    Ok(())
}

/// Merges `over` into `base`: tables key by key, recursively; anything else is replaced.
fn merge(base: &mut toml::Value, over: toml::Value) {
    match (base, over) {
        (toml::Value::Table(b), toml::Value::Table(o)) => {
            for (k, v) in o {
                match b.get_mut(&k) {
                    Some(bv) => merge(bv, v),
                    None => {
                        b.insert(k, v);
                    }
                }
            }
        }
        (b, o) => *b = o,
    }
}
