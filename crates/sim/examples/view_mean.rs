//! Development probe: the mean of the heightmap (metres, the whole view: tray walls, floor and
//! objects) after each grasp of a few heuristic episodes, by objects left. What `q1_centre_input`
//! subtracts, and how far it moves as the tray empties (the reason for `q1_input_offset`).
//!
//! cargo run --release -p symgrasp-sim --example view_mean -- [OBJECTS_DIR] [EPISODES]
use rand::SeedableRng;
use sim::{BinPickingEnv, GraspEnv, SimConfig};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let a: Vec<String> = std::env::args().collect();
    let objects = a.get(1).filter(|s| !s.is_empty() && *s != "-").map(std::path::PathBuf::from);
    let episodes: u64 = a.get(2).map(|s| s.parse()).transpose()?.unwrap_or(3);
    let cfg = SimConfig::default().with_objects(objects);
    let mut env = BinPickingEnv::new(cfg.clone())?;
    let heuristic = sim::heuristic::Heuristic::default();
    let mut rng = rand::rngs::StdRng::seed_from_u64(1);
    for ep in 0..episodes {
        env.reset(1000 + ep)?;
        while env.done().is_none() {
            let obs = env.observe();
            let d = &obs.heightmap.data;
            let mean = d.iter().map(|v| *v as f64).sum::<f64>() / d.len() as f64;
            println!("episode {ep} objects_left {} view_mean_m {mean:.5}", env.objects_left());
            let Some(action) = heuristic.choose(obs, &cfg, &mut rng) else { break };
            env.step(action)?;
        }
    }
    Ok(())
}
