//! Development diagnostic: how discriminative saved q1 networks are. For the first observation
//! of EPISODES evaluation episodes, the spread of q1's logits over the action mask, and
//! whether the top pixels sit on objects (id image).
//!
//! cargo run --release -p symgrasp-learner --example q1map -- Q1 Q2 EPISODES [OBJECTS_DIR|-] [LEARNER_TOML]
mod common;
use common::*;
use sim::GraspEnv;

fn main() -> Res<()> {
    let a: Vec<String> = std::env::args().collect();
    let cfg = learner_config(a.get(5))?;
    let mut env = default_env(a.get(4))?;
    // `q1map init SEEDS EPISODES …`: stage activity of freshly initialised q1s, seeded as a run.
    if a[1] == "init" {
        let seeds: i64 = a[2].parse()?;
        env.reset(1_000_000)?;
        let hm = env.observe().heightmap.data.clone();
        let side = env.view().pixels as i64;
        let shaper = learner::Agent::new(&cfg, side as usize, env.view().action_border, tch::Device::Cpu)?;
        let x = shaper.q1_input(&tch::Tensor::from_slice(&hm).view([1, 1, side, side]));
        tch::set_num_threads(1);
        println!("input: {:.2} of pixels above 1 mm", f64::try_from(x.gt(0.001 * cfg.input_scale).to_kind(tch::Kind::Float).mean(tch::Kind::Float))?);
        for s in 0..seeds {
            tch::manual_seed(s);
            let q1 = learner::Q1Net::new(&cfg.q1, tch::Device::Cpu, equi::ConvMode::Equivariant)?;
            let act: Vec<String> = q1.stage_activity(&x)?.iter().map(|(n, f)| format!("{n} {f:.2}")).collect();
            println!("seed {s}: {}", act.join(", "));
        }
        return Ok(());
    }
    let agent = trained_agent(&cfg, &env, &a[1], &a[2])?;
    let episodes: u64 = a[3].parse()?;
    for e in 0..episodes {
        env.reset(1_000_000 + e)?;
        let obs = env.observe().clone();
        let mask = env.action_mask();
        let hm = agent.heightmaps(&[&obs.heightmap.data]);
        let logits = Vec::<f32>::try_from(agent.q1_logits(&hm)?.flatten(0, -1))?;
        let on: Vec<f32> = logits.iter().zip(&mask.data).filter(|(_, m)| **m).map(|(l, _)| *l).collect();
        let n = on.len() as f32;
        let mean = on.iter().sum::<f32>() / n;
        let sd = (on.iter().map(|l| (l - mean).powi(2)).sum::<f32>() / n).sqrt();
        let (lo, hi) = on.iter().fold((f32::MAX, f32::MIN), |(a, b), l| (a.min(*l), b.max(*l)));
        let on_obj: Vec<f32> = logits.iter().zip(&obs.ids.data).zip(&mask.data).filter(|((_, i), m)| **m && **i > 0).map(|((l, _), _)| *l).collect();
        let obj_mean = on_obj.iter().sum::<f32>() / on_obj.len().max(1) as f32;
        let x = agent.q1_input(&hm);
        let activity = agent.q1.stage_activity(&x)?;
        let act: Vec<String> = activity.iter().map(|(n, f)| format!("{n} {f:.2}")).collect();
        println!("episode {e}: active {}", act.join(", "));
        println!("episode {e}: mask logits mean {mean:.3} sd {sd:.3} range [{lo:.3}, {hi:.3}], on objects mean {obj_mean:.3}");
    }
    Ok(())
}
