//! Development diagnostic: how sensitive a grasp's outcome is to small changes of the action.
//! For the first grasp of each evaluation episode, the saved networks choose greedily; the
//! episode is then reset (bit-identically) and that grasp re-run with the pixel moved by
//! ±DELTA px along rows and columns and the angle turned by ±DEG degrees (variant 1 repeats the
//! unchanged grasp: it must agree with variant 0, the check that resets are bit-identical). One JSON line per
//! episode: the chosen action and the outcome of each variant.
//!
//! cargo run --release --example jitter -- Q1 Q2 EPISODES SEED OUT.jsonl [OBJECTS_DIR|-] [LEARNER_TOML|-] [DELTA_PX] [DEG]
mod common;
use rand::SeedableRng;
use sim::{GraspAction, GraspEnv};
use std::io::Write;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let a: Vec<String> = std::env::args().collect();
    let (q1, q2, n, seed, out) = (&a[1], &a[2], a[3].parse::<u64>()?, a[4].parse::<u64>()?, &a[5]);
    let cfg = common::learner_config(a.get(7))?;
    let delta: f32 = a.get(8).map(|s| s.parse()).transpose()?.unwrap_or(1.0);
    let deg: f32 = a.get(9).map(|s| s.parse()).transpose()?.unwrap_or(5.0);
    let mut env = common::default_env(a.get(6))?;
    let mut agent = common::trained_agent(&cfg, &env, q1, q2)?;
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let mut f = std::fs::File::create(out)?;
    for e in 0..n {
        let ep = seed * 100_000 + e;
        env.reset(ep)?;
        let obs = env.observe().clone();
        let mask = agent.mask_of(&obs.heightmap, env.view());
        let c = agent.select(&obs.heightmap.data, &mask, cfg.agent.test_tau, false, &mut rng)?;
        let base = GraspAction::at_pixel(c.row, c.col, c.angle, agent.angles());
        let d = deg.to_radians();
        let variants = [
            base,
            base,
            GraspAction { row: base.row + delta, ..base },
            GraspAction { row: base.row - delta, ..base },
            GraspAction { col: base.col + delta, ..base },
            GraspAction { col: base.col - delta, ..base },
            GraspAction { theta: base.theta + d, ..base },
            GraspAction { theta: base.theta - d, ..base },
        ];
        let mut outcomes = Vec::new();
        for (i, v) in variants.iter().enumerate() {
            if i > 0 {
                env.reset(ep)?;
            }
            let o = env.step(*v)?;
            outcomes.push(serde_json::json!({"success": o.report.success, "blocked": o.report.blocked, "empty": o.report.closed_empty}));
        }
        writeln!(f, "{}", serde_json::json!({"episode": ep, "row": c.row, "col": c.col, "angle": c.angle, "q1": c.q1, "q2": c.q2, "variants": outcomes}))?;
    }
    Ok(())
}
