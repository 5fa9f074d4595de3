//! Development probe: random grasps (uniform over the action mask, uniform angle) and what
//! became of them, split by whether the pixel was on an object and how far the angle was from
//! the object's minor axis.
//!
//! With `PROBE_POLICY=centroid` (or `top`) the grasps are instead aimed, from the id image, at a
//! random visible object's (or the highest object's) centroid across its minor axis: what the
//! simulator gives for grasps that look right, without the heuristic's clearance checks.
//!
//! cargo run --release -p symgrasp-sim --example probe -- ATTEMPTS SEED [OBJECTS_DIR] [SIM_TOML]
use rand::{Rng, SeedableRng};
use sim::{BinPickingEnv, GraspAction, GraspEnv, SimConfig};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let a: Vec<String> = std::env::args().collect();
    let attempts: usize = a[1].parse()?;
    let seed: u64 = a[2].parse()?;
    let objects = a.get(3).filter(|s| !s.is_empty() && *s != "-").map(std::path::PathBuf::from);
    let mut cfg: SimConfig = match a.get(4) {
        Some(p) => toml::from_str(&std::fs::read_to_string(p)?)?,
        None => SimConfig::default(),
    };
    cfg = cfg.with_objects(objects);
    let mut env = BinPickingEnv::new(cfg)?;
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let mut ep = seed * 1000;
    env.reset(ep)?;
    // buckets: [off object, on + angle err < 25°, on + err ≥ 25°]
    let mut n = [0usize; 3];
    let mut s = [0usize; 3];
    let mut empty = [0usize; 3];
    let mut blocked = [0usize; 3];
    let mut coll = [0usize; 3];
    let mut dropped = [0usize; 3];
    let pi = std::f32::consts::PI;
    let policy = std::env::var("PROBE_POLICY").ok();
    // PROBE_DUMP=FILE: one JSON line per attempt (target object and its name, its top, heights, outcome).
    let mut dump = match std::env::var("PROBE_DUMP") { Ok(p) => Some(std::fs::File::create(p)?), Err(_) => None };
    for _ in 0..attempts {
        if env.done().is_some() {
            ep += 1;
            env.reset(ep)?;
        }
        let obs = env.observe().clone();
        let mask = env.action_mask();
        let cand = mask.true_cells();
        if cand.is_empty() {
            ep += 1;
            env.reset(ep)?;
            continue;
        }
        let (mut r, mut c) = cand[rng.random_range(0..cand.len())];
        let mut k: usize = rng.random_range(0..8);
        // PROBE_POLICY=centroid: a random visible object's centroid, across its minor axis (the
        // heuristic without its width and finger-clearance checks); =top: the same for the
        // object under the highest masked pixel. Both use the id image a learner never sees.
        // An object of fewer than 15 visible pixels (the heuristic's minimum) keeps the random grasp.
        if let Some(policy) = &policy {
            let target = if policy == "top" {
                let &(tr, tc) = cand.iter().max_by(|a, b| obs.heightmap.get(a.0, a.1).total_cmp(obs.heightmap.get(b.0, b.1))).unwrap();
                *obs.ids.get(tr, tc)
            } else {
                let ids: std::collections::BTreeSet<u16> = obs.ids.data.iter().copied().filter(|&i| i != 0).collect();
                let ids: Vec<u16> = ids.into_iter().collect();
                if ids.is_empty() { 0 } else { ids[rng.random_range(0..ids.len())] }
            };
            let pts = if target == 0 { vec![] } else { sim::grid::object_pixels(&obs.ids, target) };
            if pts.len() >= 15 {
                let (mr, mc, major) = sim::grid::principal_axis(&pts);
                r = mr.round() as usize;
                c = mc.round() as usize;
                let minor = (major + pi / 2.0).rem_euclid(pi);
                k = ((minor / (pi / 8.0)).round() as usize) % 8;
            }
        }
        let theta = k as f32 * pi / 8.0;
        let id = *obs.ids.get(r, c);
        let b = match (id != 0).then(|| sim::grid::minor_axis_error(&obs.ids, id, theta)).flatten() {
            None => 0,
            Some(e) if e.to_degrees() < 25.0 => 1,
            Some(_) => 2,
        };
        let name = env.scene().objects.iter().find(|o| o.id == id).map(|o| o.name.clone());
        let o = env.step(GraspAction { row: r as f32, col: c as f32, theta })?;
        if let Some(d) = dump.as_mut() {
            use std::io::Write;
            // The target's highest visible point, in the observation the grasp was chosen on.
            let target_top = if id != 0 { sim::grid::object_top(&obs.heightmap, &obs.ids, id) } else { 0.0 };
            let rep = &o.report;
            writeln!(d, "{}", serde_json::json!({"id": id, "name": name, "top": target_top, "pix_h": obs.heightmap.get(r, c), "bucket": b, "success": rep.success, "object": rep.object, "blocked": rep.blocked, "empty": rep.closed_empty, "tz": rep.target_z, "rz": rep.reached_z, "hit": rep.hit_objects, "tray": rep.hit_tray}))?;
        }
        n[b] += 1;
        let rep = &o.report;
        s[b] += rep.success as usize;
        if !rep.success {
            empty[b] += rep.closed_empty as usize;
            blocked[b] += rep.blocked as usize;
            coll[b] += rep.collision as usize;
            dropped[b] += (!rep.closed_empty) as usize;
        }
    }
    for (i, name) in ["off-object", "on, good angle", "on, bad angle"].iter().enumerate() {
        println!("{name:16} n={:4} success={:.3} | failures: closed_empty={} held_but_lost={} blocked={} collision={}", n[i], s[i] as f32 / n[i].max(1) as f32, empty[i], dropped[i], blocked[i], coll[i]);
    }
    let tot: usize = n.iter().sum();
    println!("all n={tot} success={:.3}", s.iter().sum::<usize>() as f32 / tot.max(1) as f32);
    Ok(())
}
