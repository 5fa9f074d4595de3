//! Training runs: the grasp loop, evaluation points, the run folder and resume.
//!
//! RUN/ holds `config.toml` (learner + simulator settings), `metrics.jsonl` (one line per
//! evaluation point), `grasps.jsonl` (one line per training grasp), `checkpoint/` (weights,
//! optimiser moments, replay buffer, counters; replaced atomically) and `models/` (weights at
//! every evaluation point); `symgrasp eval` appends to `evaluations.jsonl` (the `summary`
//! module reads them all). Every random draw is a function of (seed, counter), so a resumed
//! run continues with the same random streams it would have had; the episode that was under
//! way is rebuilt by replaying its recorded actions in the deterministic simulator.

use rand::rngs::StdRng;
use rand::SeedableRng;
use serde::{Deserialize, Serialize};
use sim::{BinPickingEnv, GraspAction, GraspEnv, Grid, SimConfig};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;
use tch::Device;

use crate::agent::{Agent, Choice, LossTerms};
use crate::augment::sample_augment;
use crate::config::{Exploration, LearnerConfig};
use crate::error::{LearnError, Result};
use crate::networks::EquiNet;
use crate::replay::{Grasp, Outcome, ReplayBuffer};

/// Everything that defines a run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    pub learner: LearnerConfig,
    pub sim: SimConfig,
}

impl RunConfig {
    /// A run's `config.toml`, read so that it resumes and evaluates as it was trained: a key
    /// added later with a default that differs from what the run used is filled with the old
    /// value. Runs written before pad torsion existed (stop 14) had none, and its default is
    /// 3 mm since stop 16; runs written before stop 57 sized their mesh objects once, in the
    /// mesh's own frame, and the default is the original's drop-pose rule since.
    pub fn from_toml(text: &str) -> std::result::Result<RunConfig, String> {
        let mut v: toml::Value = toml::from_str(text).map_err(|e| e.to_string())?;
        if let Some(sim) = v.get_mut("sim").and_then(|s| s.as_table_mut()) {
            let mut old_value = |table: &str, key: &str, value: toml::Value| {
                let t = sim.entry(table).or_insert_with(|| toml::Value::Table(Default::default()));
                if let Some(t) = t.as_table_mut() {
                    t.entry(key).or_insert(value);
                }
            };
            old_value("gripper", "pad_torsion_radius", toml::Value::Float(0.0));
            old_value("objects", "mesh_scale_rule", toml::Value::String("mesh_frame".into()));
        }
        v.try_into().map_err(|e: toml::de::Error| e.to_string())
    }
}

/// One evaluation point of the learning curve.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalPoint {
    pub grasps: usize,
    /// Fraction of successful test grasps at τ_test.
    pub test_success: f64,
    pub test_reward: f64,
    /// Fraction of the test failures that re-tried the spot of the failure just before them
    /// (a greedy policy stuck in a scene that a failed grasp left unchanged). Absent in runs
    /// saved before it existed.
    #[serde(default)]
    pub test_repeated_failures: f64,
    /// Test grasps made with one object left in the tray, and their success (`None` where
    /// there were none): the state a greedy policy most often gets stuck in. Absent in runs
    /// saved before it existed.
    #[serde(default)]
    pub test_last_object_attempts: usize,
    #[serde(default)]
    pub test_last_object_success: Option<f64>,
    pub eval_grasps: usize,
    /// Success over the last 150 training grasps (fewer at the start).
    pub train_success_last150: f64,
    pub wall_s: f64,
}

/// One line of `grasps.jsonl`.
#[derive(Clone, Debug, Serialize)]
pub struct GraspLog {
    pub grasp: usize,
    pub episode: u64,
    pub reward: f32,
    pub success: bool,
    pub collision: bool,
    /// The descent was blocked: a finger landed on something that did not give way.
    pub blocked: bool,
    /// The fingers closed on nothing.
    pub closed_empty: bool,
    pub row: usize,
    pub col: usize,
    pub angle: usize,
    pub random: bool,
    pub q1: Option<f32>,
    pub q2: Option<f32>,
    pub loss: Option<LossTerms>,
    pub sim_ms: f64,
    pub select_ms: f64,
    pub sgd_ms: f64,
    pub total_ms: f64,
}

#[derive(Clone, Debug, Default, Serialize, Deserialize)]
struct TrainState {
    grasps_done: usize,
    episode: u64,
    episode_actions: Vec<GraspAction>,
    rewards: Vec<f32>,
    wall_s: f64,
    evals: Vec<EvalPoint>,
}

/// A random stream for one purpose and counter: resumable without saving RNG state.
pub fn stream(seed: u64, purpose: u64, counter: u64) -> StdRng {
    // SplitMix64-style mixing of the three numbers into one seed.
    let mut z = seed ^ purpose.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ counter.wrapping_mul(0xD1B5_4A32_D192_ED03);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    StdRng::seed_from_u64(z ^ (z >> 31))
}

const TRAIN_EPISODES: u64 = 1;
const EVAL_EPISODES: u64 = 2;
const GRASP_DRAWS: u64 = 3;
const EVAL_DRAWS: u64 = 4;

fn episode_seed(seed: u64, purpose: u64, k: u64) -> u64 {
    use rand::RngCore;
    stream(seed, purpose, k).next_u64()
}

pub struct Trainer {
    pub run: PathBuf,
    pub cfg: RunConfig,
    pub agent: Agent,
    buffer: ReplayBuffer,
    env: BinPickingEnv,
    /// The evaluation episodes' world, built once per run (it shares the loaded objects).
    eval_env: BinPickingEnv,
    state: TrainState,
}

pub(crate) fn run_err(path: &Path, e: impl std::fmt::Display) -> LearnError {
    LearnError::Run(format!("{}: {e}", path.display()))
}

/// Appends one line in a single write, so that two processes appending to one file (two
/// evaluations of a run at once) cannot interleave inside a line.
pub(crate) fn append_line(path: &Path, line: &str) -> Result<()> {
    let mut f = std::fs::OpenOptions::new().create(true).append(true).open(path).map_err(|e| run_err(path, e))?;
    f.write_all(format!("{line}\n").as_bytes()).map_err(|e| run_err(path, e))
}

/// The q1 and q2 weight files saved in a `models/` folder after `grasps` grasps: one naming
/// for the trainer that writes them, `symgrasp eval --weights` that reads them, and the
/// diagnostics that write networks for it to score.
pub fn model_paths(models: &Path, grasps: usize) -> (PathBuf, PathBuf) {
    (models.join(format!("q1_{grasps:06}.safetensors")), models.join(format!("q2_{grasps:06}.safetensors")))
}

/// The folder of a run's last checkpoint.
pub fn checkpoint_dir(run: &Path) -> PathBuf {
    let ck = run.join("checkpoint");
    if !ck.join("state.json").exists() && run.join("checkpoint.old/state.json").exists() {
        return run.join("checkpoint.old"); // a crash between the two renames of a checkpoint
    }
    ck
}

/// The counters of the checkpoint in folder `ck`.
fn read_state(ck: &Path) -> Result<TrainState> {
    let path = ck.join("state.json");
    let text = std::fs::read_to_string(&path).map_err(|e| run_err(&path, e))?;
    serde_json::from_str(&text).map_err(|e| run_err(&path, format!("corrupt: {e}")))
}

/// Training grasps behind a run's last checkpoint (what `--weights latest` evaluates).
pub fn checkpoint_grasps(run: &Path) -> Result<usize> {
    Ok(read_state(&checkpoint_dir(run))?.grasps_done)
}

/// The non-empty lines of a log file (none where it does not exist).
fn log_lines(path: &Path) -> Result<Vec<String>> {
    if !path.exists() {
        return Ok(Vec::new());
    }
    let text = std::fs::read_to_string(path).map_err(|e| run_err(path, e))?;
    Ok(text.lines().filter(|l| !l.trim().is_empty()).map(str::to_string).collect())
}

/// Keeps the first `keep` lines of a file (used on resume to drop lines after the checkpoint).
fn truncate_lines(path: &Path, keep: usize) -> Result<()> {
    if !path.exists() {
        return Ok(());
    }
    let kept: String = log_lines(path)?.iter().take(keep).map(|l| format!("{l}\n")).collect();
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, kept).map_err(|e| run_err(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| run_err(path, e))
}

impl Trainer {
    /// Starts a new run in an empty or absent folder.
    pub fn create(run: &Path, cfg: RunConfig, device: Device) -> Result<Trainer> {
        if run.exists() && std::fs::read_dir(run).map_err(|e| run_err(run, e))?.next().is_some() {
            return Err(run_err(run, "exists and is not empty (use --resume to continue it)"));
        }
        // Built before anything is written, so a refused learner or sim config leaves no folder.
        let text = toml::to_string(&cfg).map_err(|e| LearnError::Config(e.to_string()))?;
        tch::manual_seed(cfg.learner.train.seed as i64);
        let mut t = Self::build(run, cfg, device)?;
        std::fs::create_dir_all(run.join("models")).map_err(|e| run_err(run, e))?;
        std::fs::write(run.join("config.toml"), text).map_err(|e| run_err(run, e))?;
        t.start_episode()?;
        Ok(t)
    }

    fn build(run: &Path, cfg: RunConfig, device: Device) -> Result<Trainer> {
        let env = BinPickingEnv::new(cfg.sim.clone())?;
        let eval_env = env.sibling();
        let view = *env.view();
        let agent = Agent::new(&cfg.learner, view.pixels, view.action_border, device)?.with_sim_rules(&cfg.sim)?;
        let buffer = ReplayBuffer::new(cfg.learner.agent.buffer);
        Ok(Trainer { run: run.to_path_buf(), cfg, agent, buffer, env, eval_env, state: TrainState::default() })
    }

    /// Continues a run from its last checkpoint.
    pub fn resume(run: &Path, device: Device) -> Result<Trainer> {
        let cfg_path = run.join("config.toml");
        let text = std::fs::read_to_string(&cfg_path).map_err(|e| run_err(&cfg_path, e))?;
        let cfg = RunConfig::from_toml(&text).map_err(|e| run_err(&cfg_path, e))?;
        let ck = checkpoint_dir(run);
        if !ck.join("state.json").exists() {
            // A checkpoint is swapped in whole (see `checkpoint`), so a folder of weights
            // without its counters was damaged after it was written: starting over would
            // overwrite the logs and models of everything it held.
            for dir in [run.join("checkpoint"), run.join("checkpoint.old")] {
                if dir.is_dir() && std::fs::read_dir(&dir).map_err(|e| run_err(&dir, e))?.next().is_some() {
                    return Err(run_err(&dir, "holds checkpoint files but no state.json: the checkpoint is damaged; refusing to start the run over"));
                }
            }
            // Killed before the first checkpoint: start over from the beginning. Built
            // first, so a run that cannot be built (its objects folder moved, say) keeps its logs.
            tch::manual_seed(cfg.learner.train.seed as i64);
            let mut fresh = Self::build(run, cfg, device)?;
            truncate_lines(&run.join("grasps.jsonl"), 0)?;
            truncate_lines(&run.join("metrics.jsonl"), 0)?;
            fresh.start_episode()?;
            return Ok(fresh);
        }
        // The counters are checked before the run is built (meshes loaded, networks made).
        // Every grasp is logged before the checkpoint that counts it is written.
        let state = read_state(&ck)?;
        let log = run.join("grasps.jsonl");
        let logged = log_lines(&log)?.len();
        if logged < state.grasps_done {
            return Err(run_err(
                &log,
                format!(
                    "holds {logged} grasps but the checkpoint counts {}: the log was cut, or the checkpoint is another run's; refusing to resume",
                    state.grasps_done
                ),
            ));
        }
        let mut t = Self::build(run, cfg, device)?;
        t.state = state;
        t.agent.q1.load(&ck.join("q1.safetensors"))?;
        t.agent.q2.load(&ck.join("q2.safetensors"))?;
        t.agent.opt1.load(&ck.join("opt1.safetensors"))?;
        t.agent.opt2.load(&ck.join("opt2.safetensors"))?;
        let bpath = ck.join("buffer.safetensors");
        let named = tch::Tensor::read_safetensors(&bpath).map_err(|e| run_err(&bpath, e))?;
        t.buffer = ReplayBuffer::from_tensors(&named).map_err(|e| run_err(&bpath, e))?;
        t.buffer.check_fits(t.agent.side, t.agent.angles()).map_err(|e| run_err(&bpath, e))?;
        truncate_lines(&run.join("grasps.jsonl"), t.state.grasps_done)?;
        truncate_lines(&run.join("metrics.jsonl"), t.state.evals.len())?;
        // Rebuild the episode under way.
        let seed = episode_seed(t.cfg.learner.train.seed, TRAIN_EPISODES, t.state.episode);
        t.env.reset(seed)?;
        for a in t.state.episode_actions.clone() {
            t.env.step(a)?;
        }
        Ok(t)
    }

    pub fn grasps_done(&self) -> usize {
        self.state.grasps_done
    }
    pub fn evals(&self) -> &[EvalPoint] {
        &self.state.evals
    }
    pub fn wall_s(&self) -> f64 {
        self.state.wall_s
    }

    fn start_episode(&mut self) -> Result<()> {
        let seed = episode_seed(self.cfg.learner.train.seed, TRAIN_EPISODES, self.state.episode);
        self.env.reset(seed)?;
        self.state.episode_actions.clear();
        Ok(())
    }

    fn explore(&self, rng: &mut StdRng) -> bool {
        use rand::Rng;
        let a = &self.cfg.learner.agent;
        let g = self.state.grasps_done;
        if g < a.random_grasps {
            return true;
        }
        match a.exploration {
            Exploration::Boltzmann => false,
            Exploration::EpsilonGreedy { start, end, over } => {
                let f = (g as f64 / over.max(1) as f64).min(1.0);
                rng.random::<f64>() < start + (end - start) * f
            }
        }
    }

    /// One training grasp: select, execute, store with augmentations, SGD.
    pub fn step(&mut self) -> Result<GraspLog> {
        let t0 = Instant::now();
        let a = self.cfg.learner.agent.clone();
        let seed = self.cfg.learner.train.seed;
        let g = self.state.grasps_done;
        let mut rng = stream(seed, GRASP_DRAWS, g as u64);
        let mut sim_ms = 0.0;
        if self.env.done().is_some() {
            let ts = Instant::now();
            self.state.episode += 1;
            self.start_episode()?;
            sim_ms += ts.elapsed().as_secs_f64() * 1e3;
        }
        let tsel = Instant::now();
        let obs = self.env.observe();
        let heightmap = obs.heightmap.data.clone();
        let mask = self.agent.mask_of(&obs.heightmap, self.env.view());
        let explore = self.explore(&mut rng);
        let greedy_eps = matches!(a.exploration, Exploration::EpsilonGreedy { .. });
        // ε-greedy agents act greedily when not exploring: a near-zero temperature.
        let (tau, angle_tau) = if greedy_eps { (1e-6, 1e-6) } else { (a.train_tau, a.train_angle_tau.unwrap_or(a.train_tau)) };
        let choice: Choice = self.agent.select_tempered(&heightmap, &mask, tau, angle_tau, explore, &mut rng)?;
        let select_ms = tsel.elapsed().as_secs_f64() * 1e3;

        let angles = self.agent.angles();
        let action = GraspAction::at_pixel(choice.row, choice.col, choice.angle, angles);
        let tsim = Instant::now();
        let out = self.env.step(action)?;
        sim_ms += tsim.elapsed().as_secs_f64() * 1e3;
        self.state.episode_actions.push(action);

        let tsgd = Instant::now();
        let side = self.agent.side;
        let augments: Vec<_> = (0..a.augment_copies)
            .map(|_| sample_augment(&mut rng, side, self.agent.border, choice.row, choice.col, a.augment_translation_std, a.augment_rotate, a.augment_flip))
            .collect();
        self.buffer.push(Grasp { heightmap, side, row: choice.row, col: choice.col, angle: choice.angle, reward: out.reward, outcome: Some(Outcome::from(&out)) }, &augments);
        let mut loss = None;
        if g + 1 > a.training_offset {
            self.agent.use_schedules_at(g);
            for _ in 0..a.sgd_steps_per_grasp {
                let batch = self.buffer.sample(&mut rng, a.batch, a.newest_slots(), angles);
                loss = Some(self.agent.sgd_step(&batch, &mut rng)?);
            }
            for _ in 0..a.q2_extra_steps {
                let batch = self.buffer.sample(&mut rng, a.batch, a.newest_slots(), angles);
                self.agent.q2_step(&batch)?;
            }
        }
        let sgd_ms = tsgd.elapsed().as_secs_f64() * 1e3;

        self.state.rewards.push(out.reward);
        self.state.grasps_done += 1;
        let total_ms = t0.elapsed().as_secs_f64() * 1e3;
        self.state.wall_s += total_ms / 1e3;
        let log = GraspLog {
            grasp: g,
            episode: self.state.episode,
            reward: out.reward,
            success: out.report.success,
            collision: out.report.collision,
            blocked: out.report.blocked,
            closed_empty: out.report.closed_empty,
            row: choice.row,
            col: choice.col,
            angle: choice.angle,
            random: choice.random,
            q1: (!choice.random).then_some(choice.q1),
            q2: choice.q2.get(choice.angle).copied(),
            loss,
            sim_ms,
            select_ms,
            sgd_ms,
            total_ms,
        };
        append_line(&self.run.join("grasps.jsonl"), &serde_json::to_string(&log).expect("serialisable"))?;
        Ok(log)
    }

    /// Success over the last `n` training grasps.
    pub fn recent_success(&self, n: usize) -> f64 {
        let r = &self.state.rewards;
        let tail = &r[r.len().saturating_sub(n)..];
        if tail.is_empty() {
            0.0
        } else {
            tail.iter().filter(|v| **v > 0.0).count() as f64 / tail.len() as f64
        }
    }

    /// Evaluates the current networks, records the point in metrics.jsonl and saves the weights.
    pub fn evaluate(&mut self, grasps: usize) -> Result<EvalPoint> {
        let t0 = Instant::now();
        let cfg = self.cfg.clone();
        let mut rng = stream(cfg.learner.train.seed, EVAL_DRAWS, self.state.grasps_done as u64);
        let out = evaluate(&mut self.agent, &mut self.eval_env, grasps, cfg.learner.train.seed, &EvalProtocol::greedy(cfg.learner.agent.test_tau), &mut rng)?;
        self.state.wall_s += t0.elapsed().as_secs_f64();
        let p = EvalPoint {
            grasps: self.state.grasps_done,
            test_success: out.success_rate,
            test_reward: out.mean_reward,
            test_repeated_failures: out.repeated_failures,
            test_last_object_attempts: out.last_object_attempts,
            test_last_object_success: out.last_object_success(),
            eval_grasps: grasps,
            train_success_last150: self.recent_success(150),
            wall_s: self.state.wall_s,
        };
        append_line(&self.run.join("metrics.jsonl"), &serde_json::to_string(&p).expect("serialisable"))?;
        let (q1, q2) = model_paths(&self.run.join("models"), p.grasps);
        self.agent.q1.save(&q1)?;
        self.agent.q2.save(&q2)?;
        self.state.evals.push(p.clone());
        Ok(p)
    }

    /// Writes the checkpoint: into checkpoint.tmp, then swapped in by renames, so a kill at
    /// any moment leaves a complete checkpoint behind.
    pub fn checkpoint(&self) -> Result<()> {
        let tmp = self.run.join("checkpoint.tmp");
        let _ = std::fs::remove_dir_all(&tmp);
        std::fs::create_dir_all(&tmp).map_err(|e| run_err(&tmp, e))?;
        self.agent.q1.save(&tmp.join("q1.safetensors"))?;
        self.agent.q2.save(&tmp.join("q2.safetensors"))?;
        self.agent.opt1.save(&tmp.join("opt1.safetensors"))?;
        self.agent.opt2.save(&tmp.join("opt2.safetensors"))?;
        let bpath = tmp.join("buffer.safetensors");
        tch::Tensor::write_safetensors(&self.buffer.to_tensors(), &bpath).map_err(|e| run_err(&bpath, e))?;
        let st = serde_json::to_string(&self.state).expect("serialisable");
        std::fs::write(tmp.join("state.json"), st).map_err(|e| run_err(&tmp, e))?;
        let live = self.run.join("checkpoint");
        let old = self.run.join("checkpoint.old");
        let _ = std::fs::remove_dir_all(&old);
        if live.exists() {
            std::fs::rename(&live, &old).map_err(|e| run_err(&live, e))?;
        }
        std::fs::rename(&tmp, &live).map_err(|e| run_err(&live, e))?;
        let _ = std::fs::remove_dir_all(&old);
        Ok(())
    }
}

/// How test grasps are chosen. `greedy(τ_test)` is the paper's simulation protocol.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EvalProtocol {
    /// Boltzmann temperature of the first attempt (and of every attempt after a success).
    pub tau: f64,
    /// The paper's hardware protocol: after a failure the agent takes this many SGD steps on
    /// what it saw since its last success (augmented, failure first); after a success the
    /// weights and optimiser go back to what they were before the evaluation.
    pub adapt_steps: usize,
    /// The paper's real-robot test (original-implementation.md §1.11): after each failure the
    /// temperature rises by this much (it used τ_train), back to `tau` after a success, so a
    /// grasp that just failed in an unchanged scene is not simply tried again.
    pub tau_raise: f64,
    /// Not the paper's: pixels (in row and column) around each grasp that failed since the
    /// episode's last success that the next choices leave out of the action mask, so that a
    /// near-greedy policy does not try a failed grasp again in a scene the failure hardly
    /// changed (a third of test failures do); the whole mask where that would leave nothing;
    /// 0 = off.
    pub avoid_repeats: usize,
}

impl EvalProtocol {
    pub fn greedy(tau: f64) -> Self {
        EvalProtocol { tau, adapt_steps: 0, tau_raise: 0.0, avoid_repeats: 0 }
    }
}

/// Test grasps at one object (by its mesh or shape name), over an evaluation.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ObjectTally {
    pub name: String,
    pub attempts: usize,
    pub successes: usize,
    /// Of them, the attempts made with this object alone in the tray, and their successes.
    pub alone_attempts: usize,
    pub alone_successes: usize,
}

/// The object a test grasp was aimed at: the one it lifted, else the one under the chosen
/// pixel in the id image, else the nearest one within `AIM_RADIUS_PX` (the action mask is
/// dilated, so a grasp may be centred beside an object); None on bare floor.
fn aimed_object(env: &BinPickingEnv, row: usize, col: usize) -> Option<String> {
    let ids = &env.observe().ids;
    let mut best: Option<(i64, u16)> = None;
    for dr in -AIM_RADIUS_PX..=AIM_RADIUS_PX {
        for dc in -AIM_RADIUS_PX..=AIM_RADIUS_PX {
            if let Some(&id) = ids.get_checked(row as i64 + dr, col as i64 + dc) {
                let d = dr * dr + dc * dc;
                if id != 0 && best.is_none_or(|(bd, _)| d < bd) {
                    best = Some((d, id));
                }
            }
        }
    }
    let id = best?.1;
    env.scene().objects.iter().find(|o| o.id == id).map(|o| o.name.clone())
}

/// How far from the chosen pixel a test grasp's target object is looked for, pixels.
const AIM_RADIUS_PX: i64 = 8;

/// What an evaluation measured.
#[derive(Clone, Debug, PartialEq)]
pub struct EvalOutcome {
    pub success_rate: f64,
    pub mean_reward: f64,
    /// Fraction of the failures that re-tried the spot of the failure just before them
    /// (within `REPEAT_PX` pixels, same episode): a policy stuck on a grasp it cannot do.
    pub repeated_failures: f64,
    /// Test grasps made with one object left in the tray, and how many of them lifted it.
    pub last_object_attempts: usize,
    pub last_object_successes: usize,
    /// SGD steps taken by evaluation-time adaptation (`adapt_steps` per failed test grasp;
    /// 0 without it), all undone when the evaluation ends.
    pub adapt_sgd_steps: usize,
    /// The test grasps by the object they were aimed at, most failures first (grasps on bare
    /// floor under the name "(floor)").
    pub objects: Vec<ObjectTally>,
}

impl EvalOutcome {
    /// Success on the last object (`None` where no test grasp saw one object alone).
    pub fn last_object_success(&self) -> Option<f64> {
        (self.last_object_attempts > 0).then(|| self.last_object_successes as f64 / self.last_object_attempts as f64)
    }
}

/// The name under which test grasps on bare floor are tallied.
pub const FLOOR: &str = "(floor)";

/// Two failed grasps this close (pixels, in both row and column) count as the same attempt.
pub const REPEAT_PX: usize = 4;

/// Test grasps with the agent's current networks, on the fixed evaluation episodes reset from
/// `seed` (the same episodes every time), chosen by `protocol`.
/// Its choices are test choices (`Agent::set_evaluating`), for `Ensemble::Test`.
pub fn evaluate(agent: &mut Agent, env: &mut BinPickingEnv, grasps: usize, seed: u64, protocol: &EvalProtocol, rng: &mut StdRng) -> Result<EvalOutcome> {
    agent.set_evaluating(true);
    let out = evaluate_choices(agent, env, grasps, seed, protocol, rng);
    agent.set_evaluating(false);
    out
}

fn evaluate_choices(agent: &mut Agent, env: &mut BinPickingEnv, grasps: usize, seed: u64, protocol: &EvalProtocol, rng: &mut StdRng) -> Result<EvalOutcome> {
    let adapt_steps = protocol.adapt_steps;
    if adapt_steps > 0 && agent.cfg.agent.test_half_angles {
        // Adaptation stores the failed grasp under one of q2's angles.
        return Err(LearnError::Config("evaluation-time adaptation needs q2's own angles: agent.test_half_angles must be off with it".into()));
    }
    let start = (adapt_steps > 0).then(|| agent.snapshot());
    let mut adapt = ReplayBuffer::new(agent.cfg.agent.buffer);
    let a = agent.cfg.agent.clone();
    let angles = agent.angles();
    let (mut succ, mut reward) = (0usize, 0.0f64);
    let (mut alone, mut alone_succ) = (0usize, 0usize);
    let mut adapted = 0usize;
    let mut tallies: Vec<ObjectTally> = Vec::new();
    let mut streak = FailureStreak::new(protocol);
    let mut episode = 0u64;
    env.reset(episode_seed(seed, EVAL_EPISODES, episode))?;
    for _ in 0..grasps {
        if env.done().is_some() {
            episode += 1;
            env.reset(episode_seed(seed, EVAL_EPISODES, episode))?;
            streak.new_episode();
        }
        let obs = env.observe();
        let hm = obs.heightmap.data.clone();
        let mask = streak.avoiding(agent.mask_of(&obs.heightmap, env.view()));
        let c = agent.select(&hm, &mask, streak.tau, false, rng)?;
        let last_object = env.objects_left() == 1;
        let under = aimed_object(env, c.row, c.col);
        let out = env.step(c.action())?;
        let name = out.report.object_name.clone().or(under).unwrap_or_else(|| FLOOR.to_string());
        let tally = match tallies.iter().position(|t: &ObjectTally| t.name == name) {
            Some(i) => &mut tallies[i],
            None => {
                tallies.push(ObjectTally { name, attempts: 0, successes: 0, alone_attempts: 0, alone_successes: 0 });
                tallies.last_mut().expect("just pushed")
            }
        };
        tally.attempts += 1;
        tally.successes += out.report.success as usize;
        tally.alone_attempts += last_object as usize;
        tally.alone_successes += (last_object && out.report.success) as usize;
        succ += out.report.success as usize;
        if last_object {
            alone += 1;
            alone_succ += out.report.success as usize;
        }
        reward += out.reward as f64;
        streak.record(c.row, c.col, out.report.success);
        if let Some(snap) = &start {
            if out.report.success {
                agent.restore(snap);
                adapt = ReplayBuffer::new(a.buffer);
            } else {
                let augs: Vec<_> = (0..a.augment_copies)
                    .map(|_| sample_augment(rng, agent.side, agent.border, c.row, c.col, a.augment_translation_std, a.augment_rotate, a.augment_flip))
                    .collect();
                adapt.push(Grasp { heightmap: hm, side: agent.side, row: c.row, col: c.col, angle: c.angle, reward: out.reward, outcome: Some(Outcome::from(&out)) }, &augs);
                for _ in 0..adapt_steps {
                    let batch = adapt.sample(rng, a.batch, a.newest_slots(), angles);
                    agent.sgd_step(&batch, rng)?;
                    adapted += 1;
                }
            }
        }
    }
    if let Some(snap) = &start {
        agent.restore(snap);
    }
    let n = grasps.max(1) as f64;
    tallies.sort_by(|a, b| (b.attempts - b.successes).cmp(&(a.attempts - a.successes)).then(b.attempts.cmp(&a.attempts)).then(a.name.cmp(&b.name)));
    Ok(EvalOutcome {
        success_rate: succ as f64 / n,
        mean_reward: reward / n,
        repeated_failures: streak.repeated_failures(),
        last_object_attempts: alone,
        last_object_successes: alone_succ,
        adapt_sgd_steps: adapted,
        objects: tallies,
    })
}

/// `mask` without the pixels within `radius` (in row and column) of any of `spots`; `mask`
/// itself where that leaves nothing, or where `radius` is 0.
pub fn leave_out(mask: Grid<bool>, spots: &[(usize, usize)], radius: usize) -> Grid<bool> {
    if radius == 0 || spots.is_empty() {
        return mask;
    }
    let mut out = mask.clone();
    for &(r, c) in spots {
        for rr in r.saturating_sub(radius)..r.saturating_add(radius).saturating_add(1).min(out.rows) {
            for cc in c.saturating_sub(radius)..c.saturating_add(radius).saturating_add(1).min(out.cols) {
                *out.get_mut(rr, cc) = false;
            }
        }
    }
    if out.data.iter().any(|&m| m) {
        out
    } else {
        mask
    }
}

/// The temperature of the next test grasp, the failed spots it avoids, and the count of
/// failures that re-tried the spot of the failure just before them.
#[derive(Clone, Debug, PartialEq)]
pub struct FailureStreak {
    base: f64,
    raise: f64,
    pub tau: f64,
    avoid: usize,
    /// The pixels of the grasps that failed since the last success, in this episode.
    failed: Vec<(usize, usize)>,
    pub failures: usize,
    pub repeats: usize,
}

impl FailureStreak {
    pub fn new(protocol: &EvalProtocol) -> Self {
        FailureStreak {
            base: protocol.tau,
            raise: protocol.tau_raise,
            tau: protocol.tau,
            avoid: protocol.avoid_repeats,
            failed: Vec::new(),
            failures: 0,
            repeats: 0,
        }
    }

    /// A new scene: nothing to repeat yet, and the temperature starts over.
    pub fn new_episode(&mut self) {
        self.failed.clear();
        self.tau = self.base;
    }

    pub fn record(&mut self, row: usize, col: usize, success: bool) {
        if success {
            self.tau = self.base;
            self.failed.clear();
            return;
        }
        self.tau += self.raise;
        self.failures += 1;
        if self.failed.last().is_some_and(|&(r, c)| r.abs_diff(row) <= REPEAT_PX && c.abs_diff(col) <= REPEAT_PX) {
            self.repeats += 1;
        }
        self.failed.push((row, col));
    }

    /// The action mask without the pixels within `avoid_repeats` of a grasp that failed since
    /// the last success; the mask itself when that leaves nothing (or avoiding is off).
    pub fn avoiding(&self, mask: Grid<bool>) -> Grid<bool> {
        leave_out(mask, &self.failed, self.avoid)
    }

    pub fn repeated_failures(&self) -> f64 {
        self.repeats as f64 / self.failures.max(1) as f64
    }
}
