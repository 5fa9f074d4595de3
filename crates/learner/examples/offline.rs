//! Development diagnostic: can the networks learn the grasp function from a fixed set of random
//! grasps, given enough SGD steps? Collects TRAIN + HELD random grasps, trains on the first set
//! (with the usual augmentation and loss), and reports on the held-out set, every few hundred
//! steps: the AUC of q2(executed angle) and of q1(executed pixel) against the reward.
//!
//! cargo run --release --example offline -- TRAIN HELD STEPS SEED [OBJECTS_DIR|-] [LEARNER_TOML|-] [SIM_TOML]
//!
//! Environment: `OFFLINE_WEIGHTS=RUN/checkpoint` starts from a run's saved networks (give the
//! run's learner TOML if it changed the networks; TRAIN = 0 STEPS = 0 just scores them);
//! `OFFLINE_TEST=N` ends with N greedy test grasps on the training runs' evaluation episodes; `OFFLINE_ON_TRAIN=1`
//! scores on the training grasps themselves; `OFFLINE_BUFFER=RUN/checkpoint` trains on a run's
//! replay buffer (with its Adam state) instead of the random grasps; `OFFLINE_FRESH=1` with it
//! leaves the Adam state fresh (for fresh networks: how far does a refit from scratch on the
//! data of a whole run get, against the online networks that gathered it?);
//! `OFFLINE_SAVE=DIR` writes the networks at every report to DIR/q1_STEP.safetensors and
//! DIR/q2_STEP.safetensors (a run's `models/` naming, so `symgrasp eval --weights STEP` on a
//! copy of the run scores them on its usual test episodes).

use learner::augment::sample_augment;
use learner::replay::{Grasp, ReplayBuffer};
use learner::{Agent, LearnerConfig};
use rand::SeedableRng;
use sim::{BinPickingEnv, GraspAction, GraspEnv, SimConfig};
use tch::{Kind, Tensor};

mod common;
use common::auc;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let a: Vec<String> = std::env::args().collect();
    let (ntrain, nheld, steps, seed): (usize, usize, usize, u64) = (a[1].parse()?, a[2].parse()?, a[3].parse()?, a[4].parse()?);
    let objects = a.get(5).filter(|s| *s != "-").map(std::path::PathBuf::from);
    let mut cfg = LearnerConfig::fast();
    if let Some(p) = a.get(6).filter(|s| *s != "-") {
        cfg = cfg.with_overrides(&std::fs::read_to_string(p)?)?;
    }
    let sim: SimConfig = match a.get(7) {
        Some(p) => toml::from_str(&std::fs::read_to_string(p)?)?,
        None => SimConfig::default(),
    };
    // Read before any work, so that a malformed value fails at once, not after training.
    let test_grasps: Option<usize> = match std::env::var("OFFLINE_TEST") {
        Ok(v) => Some(v.parse().map_err(|e| format!("OFFLINE_TEST={v:?} is not a grasp count: {e}"))?),
        Err(_) => None,
    };
    tch::set_num_threads(std::env::var("SYMGRASP_THREADS").ok().and_then(|s| s.parse().ok()).unwrap_or(1));
    tch::manual_seed(seed as i64);
    let mut env = BinPickingEnv::new(sim.clone().with_objects(objects))?;
    let view = *env.view();
    let mut agent = Agent::new(&cfg, view.pixels, view.action_border, tch::Device::Cpu)?.with_sim_rules(&sim)?;
    // OFFLINE_WEIGHTS=DIR starts from DIR/q1.safetensors and DIR/q2.safetensors (a run's
    // checkpoint folder): with TRAIN = 0 and STEPS = 0 this scores an online-trained agent on
    // held-out random grasps.
    if let Ok(dir) = std::env::var("OFFLINE_WEIGHTS") {
        use learner::networks::EquiNet;
        let dir = std::path::PathBuf::from(dir);
        agent.q1.load(&dir.join("q1.safetensors"))?;
        agent.q2.load(&dir.join("q2.safetensors"))?;
    }
    // OFFLINE_BUFFER=DIR (a run's checkpoint folder): train on that run's replay buffer (and
    // continue its Adam state) instead of the random training grasps: does a trained agent gain
    // from more SGD steps on the data it already has? Loaded before any grasp, so that a bad
    // folder fails at once.
    let run_buffer = match std::env::var("OFFLINE_BUFFER") {
        Ok(dir) => {
            let dir = std::path::PathBuf::from(dir);
            let named = Tensor::read_safetensors(dir.join("buffer.safetensors"))?;
            let buf = ReplayBuffer::from_tensors(&named)?;
            if std::env::var("OFFLINE_FRESH").is_err() {
                agent.opt1.load(&dir.join("opt1.safetensors"))?;
                agent.opt2.load(&dir.join("opt2.safetensors"))?;
            }
            println!("{{\"buffer_grasps\":{}}}", buf.grasps());
            Some(buf)
        }
        Err(_) => None,
    };
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let mut grasps = Vec::new();
    let mut ep = seed * 10_000;
    env.reset(ep)?;
    while grasps.len() < ntrain + nheld {
        if env.done().is_some() {
            ep += 1;
            env.reset(ep)?;
        }
        let obs = env.observe();
        let hm = obs.heightmap.data.clone();
        let mask = agent.mask_of(&obs.heightmap, env.view());
        let c = agent.select(&hm, &mask, 1.0, true, &mut rng)?;
        let o = env.step(GraspAction::at_pixel(c.row, c.col, c.angle, agent.angles()))?;
        grasps.push(Grasp { heightmap: hm, side: view.pixels, row: c.row, col: c.col, angle: c.angle, reward: o.reward, outcome: Some(learner::replay::Outcome::from(&o)) });
    }
    let (train, held) = grasps.split_at(ntrain);
    // OFFLINE_ON_TRAIN=1 reports on the training grasps themselves: can the networks fit them?
    let held = if std::env::var("OFFLINE_ON_TRAIN").is_ok() { train } else { held };
    let pos = |g: &[Grasp]| g.iter().filter(|x| x.reward > 0.0).count();
    println!("{{\"train\":{ntrain},\"train_success\":{},\"held\":{nheld},\"held_success\":{}}}", pos(train), pos(held));
    let angles = agent.angles();
    let ac = cfg.agent.clone();
    let buf = match run_buffer {
        Some(b) => b,
        None => {
            let mut buf = ReplayBuffer::new(100_000);
            for g in train {
                let augs: Vec<_> = (0..ac.augment_copies)
                    .map(|_| sample_augment(&mut rng, view.pixels, view.action_border, g.row, g.col, ac.augment_translation_std, ac.augment_rotate, ac.augment_flip))
                    .collect();
                buf.push(g.clone(), &augs);
            }
            buf
        }
    };
    let labels: Vec<bool> = held.iter().map(|g| g.reward > 0.0).collect();
    let mut terms = Vec::new();
    // OFFLINE_EMA=β: also keeps an exponential moving average of the weights (Polyak) and
    // reports every score and the test with it as well ("ema": true lines).
    let ema_beta: Option<f64> = std::env::var("OFFLINE_EMA").ok().map(|v| v.parse()).transpose()?;
    let live: Vec<Tensor> = {
        use learner::networks::EquiNet;
        let mut v = agent.q1.var_store().trainable_variables();
        v.extend(agent.q2.var_store().trainable_variables());
        v
    };
    let ema: Vec<Tensor> = live.iter().map(|t| t.detach().copy()).collect();
    // Which weights each score and the test are reported for: the live ones, then the average.
    let weight_sets: &[bool] = if ema_beta.is_some() { &[false, true] } else { &[false] };
    let swap = |live: &[Tensor], ema: &[Tensor]| {
        tch::no_grad(|| {
            for (l, e) in live.iter().zip(ema) {
                let keep = l.detach().copy();
                let _ = l.detach().copy_(e);
                let _ = e.detach().copy_(&keep);
            }
        })
    };
    let save_dir = std::env::var("OFFLINE_SAVE").ok().map(std::path::PathBuf::from);
    if let Some(d) = &save_dir {
        std::fs::create_dir_all(d)?;
    }
    for s in 0..=steps {
        if s % (steps / 6).max(1) == 0 {
            if let Some(d) = &save_dir {
                use learner::networks::EquiNet;
                let (q1, q2) = learner::train::model_paths(d, s);
                agent.q1.save(&q1)?;
                agent.q2.save(&q2)?;
            }
            // Mean losses of the steps since the last report (the same for both weight sets).
            let n = terms.len().max(1) as f64;
            let mean = |f: &dyn Fn(&learner::agent::LossTerms) -> f64| terms.iter().map(f).sum::<f64>() / n;
            let (l1, lb, l2) = (mean(&|t| t.l1), mean(&|t| t.l1_boltzmann), mean(&|t| t.l2));
            terms.clear();
            for &use_ema in weight_sets {
                if use_ema {
                    swap(&live, &ema);
                }
                let (mut s1, mut s2) = (vec![], vec![]);
                tch::no_grad(|| -> learner::Result<()> {
                    for g in held {
                        let hm = agent.heightmaps(&[g.heightmap.as_slice()]);
                        let q1 = agent.q1_map(&hm)?;
                        s1.push(q1.double_value(&[0, 0, g.row as i64, g.col as i64]) as f32);
                        let q2 = agent.q2_values(&agent.crops(&hm, &[(0, g.row, g.col)]))?;
                        s2.push(q2.double_value(&[0, g.angle as i64]) as f32);
                    }
                    Ok(())
                })?;
                let m = Tensor::from_slice(&s2).mean(Kind::Float).double_value(&[]);
                // spread of the scores: a dead head (all ReLUs off) gives one value everywhere
                let sd1 = Tensor::from_slice(&s1).std(true).double_value(&[]);
                let sd2 = Tensor::from_slice(&s2).std(true).double_value(&[]);
                println!("{{\"step\":{s},\"ema\":{use_ema},\"auc_q1\":{:.3},\"auc_q2\":{:.3},\"mean_q2\":{m:.3},\"sd_q1\":{sd1:.4},\"sd_q2\":{sd2:.4},\"l1\":{l1:.4},\"l1b\":{lb:.4},\"l2\":{l2:.4}}}", auc(&s1, &labels), auc(&s2, &labels));
                if use_ema {
                    swap(&live, &ema);
                }
            }
        }
        if s < steps {
            let batch = buf.sample(&mut rng, ac.batch, learner::replay::NewestSlots::NONE, angles);
            terms.push(agent.sgd_step(&batch, &mut rng)?);
            if let Some(b) = ema_beta {
                tch::no_grad(|| {
                    for (l, e) in live.iter().zip(&ema) {
                        let _ = e.detach().g_mul_scalar_(b).g_add_(&(l.detach() * (1.0 - b)));
                    }
                });
            }
        }
    }
    // OFFLINE_TEST=N: then N greedy test grasps (τ_test) on the training runs' own evaluation
    // episodes, so the figure compares with a run's `test_success` at the same seed.
    // Both weight sets are tested with the same draws, so they differ only in the weights.
    if let Some(n) = test_grasps {
        for &use_ema in weight_sets {
            if use_ema {
                swap(&live, &ema);
            }
            let mut test_rng = rng.clone();
            let succ = learner::train::evaluate(&mut agent, &mut env, n, seed, &learner::train::EvalProtocol::greedy(ac.test_tau), &mut test_rng)?.success_rate;
            let tag = if use_ema { "\"ema\":true," } else { "" };
            println!("{{\"test_grasps\":{n},{tag}\"test_success\":{succ:.3}}}");
        }
    }
    Ok(())
}
