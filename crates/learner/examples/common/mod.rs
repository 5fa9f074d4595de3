//! Set-up shared by the diagnostic examples that replay saved networks.
// Each example uses part of it.
#![allow(dead_code)]
use learner::networks::EquiNet;
use learner::{Agent, LearnerConfig};
use sim::{BinPickingEnv, GraspEnv, SimConfig};

pub type Res<T> = Result<T, Box<dyn std::error::Error>>;

/// The `fast` learner config, with a learner TOML's overrides when a path (not "-") is given;
/// a run's own `config.toml` gives that run's learner config whole (so that networks saved
/// under older defaults are rebuilt as they were trained).
pub fn learner_config(path: Option<&String>) -> Res<LearnerConfig> {
    let cfg = LearnerConfig::fast();
    let Some(p) = path.filter(|s| *s != "-") else { return Ok(cfg) };
    // A preset's name, else a file (`LearnerConfig::preset` knows the names).
    if let Ok(preset) = LearnerConfig::preset(p) {
        return Ok(preset);
    }
    let text = std::fs::read_to_string(p)?;
    if let Ok(run) = learner::train::RunConfig::from_toml(&text) {
        return Ok(run.learner);
    }
    Ok(cfg.with_overrides(&text)?)
}

/// An agent for `env`'s default-scene view, one libtorch thread, with the saved q1 and q2 weights.
pub fn trained_agent(cfg: &LearnerConfig, env: &BinPickingEnv, q1: &str, q2: &str) -> Res<Agent> {
    tch::set_num_threads(1);
    let view = *env.view();
    let mut agent = Agent::new(cfg, view.pixels, view.action_border, tch::Device::Cpu)?.with_sim_rules(env.config())?;
    agent.q1.load(std::path::Path::new(q1))?;
    agent.q2.load(std::path::Path::new(q2))?;
    // The examples replay test choices.
    agent.set_evaluating(true);
    Ok(agent)
}

/// The next greedy test grasp's choice: starts the next test episode (numbered on from
/// `*episode`) when the last one has ended, then chooses at τ_test on the scene as it is.
/// Returns the observation and the action mask it chose on, the objects left and the choice.
pub fn next_test_choice(env: &mut BinPickingEnv, agent: &mut Agent, rng: &mut rand::rngs::StdRng, episode: &mut u64) -> Res<TestChoice> {
    if env.done().is_some() {
        *episode += 1;
        env.reset(*episode)?;
    }
    let obs = env.observe().clone();
    let mask = agent.mask_of(&obs.heightmap, env.view());
    let tau = agent.cfg.agent.test_tau;
    let choice = agent.select(&obs.heightmap.data, &mask, tau, false, rng)?;
    Ok(TestChoice { obs, mask, left: env.objects_left(), choice })
}

/// What `next_test_choice` chose on, and what it chose.
pub struct TestChoice {
    pub obs: sim::Observation,
    pub mask: sim::Grid<bool>,
    pub left: usize,
    pub choice: learner::Choice,
}

/// The default scene, with OBJECTS_DIR's meshes when a path (not "-") is given.
pub fn default_env(objects: Option<&String>) -> Res<BinPickingEnv> {
    let objects = objects.filter(|s| *s != "-").map(std::path::PathBuf::from);
    Ok(BinPickingEnv::new(SimConfig::default().with_objects(objects))?)
}

/// The area under the ROC curve of `scores` against `labels`: the chance that a random
/// positive scores above a random negative, ties counting one half (a constant score reads
/// 0.5; a pair with a NaN score counts 0, without a panic).
pub fn auc(scores: &[f32], labels: &[bool]) -> f64 {
    let (mut num, mut den) = (0.0, 0.0);
    for (i, &si) in scores.iter().enumerate() {
        if !labels[i] {
            continue;
        }
        for (j, &sj) in scores.iter().enumerate() {
            if labels[j] {
                continue;
            }
            den += 1.0;
            num += if si > sj { 1.0 } else if si == sj { 0.5 } else { 0.0 };
        }
    }
    num / f64::max(den, 1.0)
}
