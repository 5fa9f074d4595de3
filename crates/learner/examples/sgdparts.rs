//! Development diagnostic: where an SGD step's time goes. On a batch of 8 simulated
//! scenes (first observations of episodes 5–12), the median (7 runs after one warm-up) of each part the loss is made of: q1 forward
//! and forward+backward, q2 forward+backward on the 8 grasp crops, q2 without gradients on the
//! 80 crops of L1'' (k = 10), one crop and one map without gradients (in training mode, so
//! with the filters expanded: selection caches them), the action mask, the whole
//! loss and a whole SGD step.
//!
//! cargo run --release -p symgrasp-learner --example sgdparts -- THREADS [OBJECTS_DIR|-] [LEARNER_TOML|fast|lite|paper] [REPS]
//! (REPS, default 7: the `paper` networks' parts take up to a minute each on a slow CPU.)
mod common;
use common::*;
use learner::replay::Sample;
use sim::GraspEnv;
use std::time::Instant;
fn med(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}
fn main() -> Res<()> {
    let a: Vec<String> = std::env::args().collect();
    let threads: i32 = a[1].parse()?;
    let cfg = learner_config(a.get(3))?;
    let mut env = default_env(a.get(2))?;
    tch::manual_seed(0);
    let view = *env.view();
    let mut agent = learner::Agent::new(&cfg, view.pixels, view.action_border, tch::Device::Cpu)?
        .with_sim_rules(env.config())?;
    tch::set_num_threads(threads);
    let mut batch = vec![];
    for e in 0..8 {
        env.reset(5 + e)?;
        let o = env.observe().clone();
        batch.push(Sample {
            heightmap: o.heightmap.data.clone(),
            row: 60,
            col: 60 + e as usize,
            angle: e as usize,
            reward: (e % 2) as f32,
            outcome: Some(learner::replay::Outcome { blocked: e % 4 == 0, closed_empty: e % 4 == 2 }),
        });
    }
    let maps: Vec<&[f32]> = batch.iter().map(|s| s.heightmap.as_slice()).collect();
    let hm = agent.heightmaps(&maps);
    let mut rng = <rand::rngs::StdRng as rand::SeedableRng>::seed_from_u64(1);
    let reps: usize = a.get(4).map(|r| r.parse()).transpose()?.unwrap_or(7);
    if reps == 0 {
        return Err("REPS must be at least 1 (each part reports a median)".into());
    }
    let t = |name: &str, f: &mut dyn FnMut()| {
        f();
        let mut v = vec![];
        for _ in 0..reps {
            let s = Instant::now();
            f();
            v.push(s.elapsed().as_secs_f64() * 1e3);
        }
        println!("{name}: {:.1} ms", med(v));
    };
    t("q1 fwd", &mut || {
        let _ = agent.q1_logits(&hm).unwrap();
    });
    t("q1 fwd+bwd", &mut || {
        let l = agent.q1_logits(&hm).unwrap().sum(tch::Kind::Float);
        l.backward();
    });
    let pix: Vec<(usize, usize, usize)> = (0..8).map(|i| (i, 60, 60)).collect();
    t("q2 8 fwd+bwd", &mut || {
        let l = agent
            .q2_logits(&agent.crops(&hm, &pix))
            .unwrap()
            .sum(tch::Kind::Float);
        l.backward();
    });
    let pix80: Vec<(usize, usize, usize)> = (0..80).map(|i| (i % 8, 40 + i / 8, 60)).collect();
    t("q2 80 nograd", &mut || {
        tch::no_grad(|| {
            let _ = agent.q2_values(&agent.crops(&hm, &pix80)).unwrap();
        });
    });
    let pix1: Vec<(usize, usize, usize)> = vec![(0, 60, 60)];
    t("q2 1 nograd", &mut || {
        tch::no_grad(|| {
            let _ = agent.q2_values(&agent.crops(&hm, &pix1)).unwrap();
        });
    });
    t("q1 1 nograd", &mut || {
        tch::no_grad(|| {
            let _ = agent.q1_logits(&hm.narrow(0, 0, 1)).unwrap();
        });
    });
    t("mask", &mut || {
        let _ = agent.action_mask(&hm);
    });
    t("loss", &mut || {
        let _ = agent.loss(&batch, &mut rng).unwrap();
    });
    t("sgd_step", &mut || {
        let _ = agent.sgd_step(&batch, &mut rng).unwrap();
    });
    Ok(())
}
