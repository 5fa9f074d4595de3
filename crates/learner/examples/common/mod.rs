//! Set-up shared by the diagnostic examples that replay saved networks.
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
    let text = std::fs::read_to_string(p)?;
    if let Ok(run) = toml::from_str::<learner::train::RunConfig>(&text) {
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
    Ok(agent)
}

/// The default scene, with OBJECTS_DIR's meshes when a path (not "-") is given.
pub fn default_env(objects: Option<&String>) -> Res<BinPickingEnv> {
    let objects = objects.filter(|s| *s != "-").map(std::path::PathBuf::from);
    Ok(BinPickingEnv::new(SimConfig::default().with_objects(objects))?)
}
