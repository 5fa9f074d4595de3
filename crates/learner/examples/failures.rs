//! Development diagnostic: greedy test grasps of saved networks, one JSON line each with what
//! the simulator saw (the 48×48 heightmap and id patches around the pixel) and what happened.
//! The simulator runs at its default settings (with OBJECTS_DIR's meshes); give the run's
//! learner TOML if it changed the networks.
//!
//! cargo run --release --example failures -- Q1.safetensors Q2.safetensors GRASPS SEED OUT.jsonl [OBJECTS_DIR|-] [LEARNER_TOML|-]
mod common;
use rand::SeedableRng;
use sim::{GraspAction, GraspEnv};
use std::io::Write;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let a: Vec<String> = std::env::args().collect();
    let (q1, q2, n, seed, out) = (&a[1], &a[2], a[3].parse::<usize>()?, a[4].parse::<u64>()?, &a[5]);
    let cfg = common::learner_config(a.get(7))?;
    let mut env = common::default_env(a.get(6))?;
    let view = *env.view();
    let mut agent = common::trained_agent(&cfg, &env, q1, q2)?;
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let mut f = std::fs::File::create(out)?;
    let mut ep = seed * 100_000;
    env.reset(ep)?;
    let side = view.pixels as i64;
    for _ in 0..n {
        let common::TestChoice { obs, left, choice: c, .. } = common::next_test_choice(&mut env, &mut agent, &mut rng, &mut ep)?;
        // Which meshes the grasp was aimed at and which were in the tray, by name.
        let aimed = *obs.ids.get(c.row, c.col);
        let name_of = |id: u16| env.scene().objects.iter().find(|o| o.id == id).map(|o| o.name.clone());
        let aimed_name = name_of(aimed);
        let in_tray: Vec<String> = env.scene().objects.iter().map(|o| o.name.clone()).collect();
        let o = env.step(GraspAction::at_pixel(c.row, c.col, c.angle, agent.angles()))?;
        let mut hp = Vec::new();
        let mut ip = Vec::new();
        for dr in -24i64..24 {
            for dc in -24i64..24 {
                let (r, cc) = ((c.row as i64 + dr).clamp(0, side - 1) as usize, (c.col as i64 + dc).clamp(0, side - 1) as usize);
                hp.push(*obs.heightmap.get(r, cc));
                ip.push(*obs.ids.get(r, cc));
            }
        }
        let rep = &o.report;
        writeln!(
            f,
            "{}",
            serde_json::json!({"episode": ep, "left": left, "row": c.row, "col": c.col, "angle": c.angle, "q1": c.q1, "q2": c.q2, "success": rep.success, "object": rep.object,
                "id": obs.ids.get(c.row, c.col), "blocked": rep.blocked, "empty": rep.closed_empty, "tz": rep.target_z, "rz": rep.reached_z,
                "closed_opening": rep.closed_opening, "peak_rise": rep.peak_rise, "hit": rep.hit_objects, "aimed_name": aimed_name, "in_tray": in_tray, "tray": rep.hit_tray, "h": hp, "ids": ip})
        )?;
    }
    Ok(())
}
