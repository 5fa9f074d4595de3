//! Development diagnostic: dead units and flat maps in q1. For the first observation of
//! EPISODES evaluation episodes, the fraction of positive activations after each ReLU'd stage
//! (`Q1Net::stage_activity`), and the spread of q1's logits over the action mask with their
//! mean on object pixels (id image): a constant map reads sd 0.
//!
//! cargo run --release -p symgrasp-learner --example q1map -- Q1 Q2 EPISODES [OBJECTS_DIR|-] [LEARNER_TOML]
//! cargo run --release -p symgrasp-learner --example q1map -- init SEEDS EPISODES [OBJECTS_DIR|-] [LEARNER_TOML]
//!
//! `init`: the same stage activity for freshly initialised q1s, seeds 0..SEEDS (seeded as a
//! training run seeds its networks), one line per seed and episode.
mod common;
use common::*;
use sim::GraspEnv;

/// "stem 0.52, enc0 0.31, …".
fn activity_line(q1: &learner::Q1Net, x: &tch::Tensor) -> Res<String> {
    let act: Vec<String> = q1.stage_activity(x)?.iter().map(|(n, f)| format!("{n} {f:.2}")).collect();
    Ok(act.join(", "))
}

fn main() -> Res<()> {
    let a: Vec<String> = std::env::args().collect();
    let cfg = learner_config(a.get(5))?;
    let mut env = default_env(a.get(4))?;
    let episodes: u64 = a[3].parse()?;
    if a[1] == "init" {
        let seeds: i64 = a[2].parse()?;
        // An agent only to shape q1's input (scale, pooling, centring) as training does.
        let shaper = learner::Agent::new(&cfg, env.view().pixels, env.view().action_border, tch::Device::Cpu)?;
        tch::set_num_threads(1);
        for e in 0..episodes {
            env.reset(1_000_000 + e)?;
            let x = shaper.q1_input(&shaper.heightmaps(&[&env.observe().heightmap.data]));
            println!("episode {e} input: {:.2} of pixels above 1 mm", f64::try_from(x.gt(0.001 * cfg.input_scale).to_kind(tch::Kind::Float).mean(tch::Kind::Float))?);
            for s in 0..seeds {
                tch::manual_seed(s);
                let q1 = learner::Q1Net::new(&cfg.q1, tch::Device::Cpu, equi::ConvMode::Equivariant)?;
                let tag = if episodes > 1 { format!("seed {s} episode {e}") } else { format!("seed {s}") };
                println!("{tag}: {}", activity_line(&q1, &x)?);
            }
        }
        return Ok(());
    }
    let agent = trained_agent(&cfg, &env, &a[1], &a[2])?;
    for e in 0..episodes {
        env.reset(1_000_000 + e)?;
        let obs = env.observe().clone();
        let mask = agent.mask_of(&obs.heightmap, env.view());
        let hm = agent.heightmaps(&[&obs.heightmap.data]);
        let logits = Vec::<f32>::try_from(agent.q1_logits(&hm)?.flatten(0, -1))?;
        let on: Vec<f32> = logits.iter().zip(&mask.data).filter(|(_, m)| **m).map(|(l, _)| *l).collect();
        let n = on.len() as f32;
        let mean = on.iter().sum::<f32>() / n;
        let sd = (on.iter().map(|l| (l - mean).powi(2)).sum::<f32>() / n).sqrt();
        let (lo, hi) = on.iter().fold((f32::MAX, f32::MIN), |(a, b), l| (a.min(*l), b.max(*l)));
        let on_obj: Vec<f32> = logits.iter().zip(&obs.ids.data).zip(&mask.data).filter(|((_, i), m)| **m && **i > 0).map(|((l, _), _)| *l).collect();
        let obj_mean = on_obj.iter().sum::<f32>() / on_obj.len().max(1) as f32;
        println!("episode {e}: active {}", activity_line(&agent.q1, &agent.q1_input(&hm))?);
        println!("episode {e}: mask logits mean {mean:.3} sd {sd:.3} range [{lo:.3}, {hi:.3}], on objects mean {obj_mean:.3}");
    }
    Ok(())
}
