//! Development diagnostic: trains a run and, at regular points, splits test failures into
//! "q1 chose a pixel off any object" and "q2 chose an angle far from the object's minor axis",
//! using the simulator's id image (which the agent never sees).
//!
//! cargo run --release --example diagnose -- OUT GRASPS EVERY TESTS SEED [OBJECTS_DIR|-] [LEARNER_TOML|-] [SIM_TOML]

use learner::train::{stream, RunConfig, Trainer};
use learner::LearnerConfig;
use sim::{BinPickingEnv, GraspAction, GraspEnv, SimConfig};
use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let a: Vec<String> = std::env::args().collect();
    let out = PathBuf::from(&a[1]);
    let grasps: usize = a[2].parse()?;
    let every: usize = a[3].parse()?;
    let tests: usize = a[4].parse()?;
    let seed: u64 = a[5].parse()?;
    let objects = a.get(6).filter(|s| !s.is_empty() && *s != "-").map(PathBuf::from);
    let mut learner = LearnerConfig::fast();
    if let Some(p) = a.get(7).filter(|s| *s != "-") {
        learner = learner.with_overrides(&std::fs::read_to_string(p)?)?;
    }
    let threads: i32 = std::env::var("SYMGRASP_THREADS").ok().and_then(|s| s.parse().ok()).unwrap_or(1);
    tch::set_num_threads(threads);
    learner.train.seed = seed;
    learner.train.grasps = grasps;
    let sim: SimConfig = match a.get(8) {
        Some(p) => toml::from_str(&std::fs::read_to_string(p)?)?,
        None => SimConfig::default(),
    };
    let sim = sim.with_objects(objects);
    let mut t = Trainer::create(&out, RunConfig { learner, sim: sim.clone() }, tch::Device::Cpu)?;
    let mut env = BinPickingEnv::new(sim)?;
    let mut window: Vec<bool> = vec![];
    for g in 0..=grasps {
        if g % every == 0 {
            let mut rng = stream(seed, 99, g as u64);
            let (mut succ, mut on, mut on_succ, mut good_ang, mut good_succ, mut bad_succ, mut bad) = (0, 0, 0, 0, 0, 0, 0);
            let mut err_sum = 0.0f32;
            let mut ep = 0u64;
            env.reset(1_000_000 + ep)?;
            for _ in 0..tests {
                if env.done().is_some() {
                    ep += 1;
                    env.reset(1_000_000 + ep)?;
                }
                let obs = env.observe().clone();
                let mask = t.agent.mask_of(&obs.heightmap, env.view());
                let c = t.agent.select(&obs.heightmap.data, &mask, t.agent.cfg.agent.test_tau, false, &mut rng)?;
                let theta = GraspAction::theta_of(c.angle, t.agent.angles());
                let id = *obs.ids.get(c.row, c.col);
                let ang_err = if id == 0 { None } else { sim::grid::minor_axis_error(&obs.ids, id, theta).map(f32::to_degrees) };
                let o = env.step(GraspAction { row: c.row as f32, col: c.col as f32, theta })?;
                let s = o.report.success as usize;
                succ += s;
                if let Some(e) = ang_err {
                    on += 1;
                    on_succ += s;
                    err_sum += e;
                    if e < 25.0 {
                        good_ang += 1;
                        good_succ += s;
                    } else {
                        bad += 1;
                        bad_succ += s;
                    }
                }
            }
            let n = tests as f32;
            let recent = window.iter().rev().take(50).filter(|v| **v).count() as f32 / window.len().clamp(1, 50) as f32;
            println!(
                "{{\"grasps\":{g},\"test\":{:.3},\"train50\":{recent:.3},\"on_object\":{:.3},\"succ_on\":{:.3},\"mean_ang_err\":{:.1},\"good_ang\":{:.3},\"succ_good\":{:.3},\"succ_bad\":{:.3},\"wall\":{:.0}}}",
                succ as f32 / n,
                on as f32 / n,
                on_succ as f32 / on.max(1) as f32,
                err_sum / on.max(1) as f32,
                good_ang as f32 / on.max(1) as f32,
                good_succ as f32 / good_ang.max(1) as f32,
                bad_succ as f32 / bad.max(1) as f32,
                t.wall_s()
            );
        }
        if g < grasps {
            let log = t.step()?;
            window.push(log.success);
        }
    }
    Ok(())
}
