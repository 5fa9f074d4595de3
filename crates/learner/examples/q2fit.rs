//! Development diagnostic: q2's capacity, as supervised learning. q2's only loss is L2 (the
//! L1 terms' targets are detached), so training it alone on saved replay buffers is exactly
//! what training does to it, without q1's cost. Trains q2 on the buffers of TRAIN runs (with
//! their stored augmentations), and every EVERY steps reports the loss on the real (unaugmented)
//! grasps of the HELD runs' buffers and their AUC, plus the running training loss.
//!
//! cargo run --release -p symgrasp-learner --example q2fit -- TRAIN_CKPTS HELD_CKPTS STEPS EVERY SEED [LEARNER_TOML]
//! (checkpoint folders, comma-separated; HELD is capped at 1000 grasps, spread evenly)
mod common;
use common::*;
use learner::replay::ReplayBuffer;
use rand::SeedableRng;
use tch::{Reduction, Tensor};

fn main() -> Res<()> {
    let a: Vec<String> = std::env::args().collect();
    let load = |list: &str| -> Res<Vec<ReplayBuffer>> {
        list.split(',')
            .map(|d| {
                Ok(ReplayBuffer::from_tensors(&Tensor::read_safetensors(
                    std::path::Path::new(d).join("buffer.safetensors"),
                )?)?)
            })
            .collect()
    };
    let train = load(&a[1])?;
    let held = load(&a[2])?;
    let (steps, every, seed): (usize, usize, i64) = (a[3].parse()?, a[4].parse()?, a[5].parse()?);
    let cfg = learner_config(a.get(6))?;
    tch::set_num_threads(
        std::env::var("SYMGRASP_THREADS")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(2),
    );
    tch::manual_seed(seed);
    let mut agent = learner::Agent::new(&cfg, 128, 16, tch::Device::Cpu)?;
    println!(
        "q2 parameters {}",
        learner::networks::EquiNet::num_params(&agent.q2)
    );
    // Held-out real grasps: (heightmap, row, col, angle, reward).
    let mut hg = vec![];
    for b in &held {
        let t = b.to_tensors();
        let get = |k: &str| t.iter().find(|(n, _)| n == k).unwrap().1.shallow_clone();
        let (maps, ints, rew) = (get("heightmaps"), get("grasp_ints"), get("rewards"));
        let ints = Vec::<i64>::try_from(ints.flatten(0, -1))?;
        let rew = Vec::<f32>::try_from(rew)?;
        for i in 0..rew.len() {
            hg.push((
                maps.get(i as i64),
                ints[i * 4] as usize,
                ints[i * 4 + 1] as usize,
                ints[i * 4 + 2] as i64,
                rew[i],
            ));
        }
    }
    let stride = hg.len().div_ceil(1000).max(1);
    let hg: Vec<_> = hg.into_iter().step_by(stride).collect();
    let labels: Vec<bool> = hg.iter().map(|g| g.4 > 0.0).collect();
    println!(
        "held grasps {} (successes {})",
        hg.len(),
        labels.iter().filter(|l| **l).count()
    );
    let eval = |agent: &learner::Agent| -> Res<(f64, f64)> {
        let mut logits = vec![];
        tch::no_grad(|| -> Res<()> {
            for chunk in hg.chunks(50) {
                let maps: Vec<Tensor> = chunk.iter().map(|g| g.0.view([1, 1, 128, 128])).collect();
                let hm = Tensor::cat(&maps, 0);
                let pix: Vec<(usize, usize, usize)> = chunk
                    .iter()
                    .enumerate()
                    .map(|(i, g)| (i, g.1, g.2))
                    .collect();
                let l = agent.q2_logits(&agent.crops(&hm, &pix))?;
                let ang = Tensor::from_slice(&chunk.iter().map(|g| g.3).collect::<Vec<_>>())
                    .view([-1, 1]);
                logits.extend(Vec::<f32>::try_from(l.gather(1, &ang, false).view([-1]))?);
            }
            Ok(())
        })?;
        let lt = Tensor::from_slice(&logits);
        let r = Tensor::from_slice(&hg.iter().map(|g| g.4).collect::<Vec<_>>());
        let ce = f64::try_from(lt.binary_cross_entropy_with_logits::<Tensor>(
            &r,
            None,
            None,
            Reduction::Mean,
        ))?;
        Ok((ce, auc(&logits, &labels)))
    };
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed as u64);
    let angles = agent.angles();
    let mut run = 0.0;
    let t0 = std::time::Instant::now();
    for step in 0..=steps {
        if step % every == 0 {
            let (ce, auc) = eval(&agent)?;
            println!("step {step}: held ce {ce:.4} auc {auc:.3} | train ce (last {every}) {:.4} | {:.0} s", run / every as f64, t0.elapsed().as_secs_f64());
            run = 0.0;
        }
        if step == steps {
            break;
        }
        let b = &train[rand::Rng::random_range(&mut rng, 0..train.len())];
        let batch = b.sample(&mut rng, cfg.agent.batch, learner::replay::NewestSlots::NONE, angles);
        let maps: Vec<&[f32]> = batch.iter().map(|s| s.heightmap.as_slice()).collect();
        let hm = agent.heightmaps(&maps);
        let pix: Vec<(usize, usize, usize)> = batch
            .iter()
            .enumerate()
            .map(|(i, s)| (i, s.row, s.col))
            .collect();
        let l = agent.q2_logits(&agent.crops(&hm, &pix))?;
        let ang = Tensor::from_slice(&batch.iter().map(|s| s.angle as i64).collect::<Vec<_>>())
            .view([-1, 1]);
        let r = Tensor::from_slice(&batch.iter().map(|s| s.reward).collect::<Vec<_>>());
        let loss = l
            .gather(1, &ang, false)
            .view([-1])
            .binary_cross_entropy_with_logits::<Tensor>(&r, None, None, Reduction::Mean);
        agent.opt2.zero_grad();
        loss.backward();
        agent.opt2.step();
        run += f64::try_from(&loss)?;
    }
    Ok(())
}
