//! Development diagnostic: saved networks on scenes of one object alone, every mesh of a
//! folder at a few yaws and drop points (the centre, and ALONE_AT's x,y if given). Prints the
//! greedy success per mesh and overall, to set beside the simulator's own `offsets` probe
//! (centroid grasps across the minor axis on the same scenes).
//!
//! With ALONE_NAMES=a,b only those meshes; with ALONE_VERBOSE one line per grasp: where the
//! chosen pixel lies from the object's centroid along its major and minor axes (px), how far
//! the chosen angle is from across the minor axis (degrees), q2's best value, the outcome.
//!
//! cargo run --release --example alone -- Q1 Q2 OBJECTS_DIR YAWS [LEARNER_TOML|-]
mod common;
use rand::SeedableRng;
use rapier3d::prelude::*;
use sim::grid::{minor_axis_error, object_pixels, principal_axis};
use sim::mesh::load_dir;
use sim::{GraspAction, GraspEnv, SimConfig};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let a: Vec<String> = std::env::args().collect();
    let (q1, q2, dir, yaws) = (&a[1], &a[2], std::path::PathBuf::from(&a[3]), a[4].parse::<usize>()?);
    let cfg = common::learner_config(a.get(5))?;
    let at: Vec<f32> = match std::env::var("ALONE_AT") {
        Ok(s) => s.split(',').map(|v| v.parse()).collect::<Result<_, _>>()?,
        Err(_) => vec![0.0, 0.0],
    };
    if at.len() != 2 {
        return Err(format!("ALONE_AT needs two numbers x,y, got {at:?}").into());
    }
    let sim = SimConfig::default();
    let lib = load_dir(&dir, sim.objects.max_mesh_parts, sim.objects.max_part_vertices)?;
    let mut env = common::default_env(None)?;
    let mut agent = common::trained_agent(&cfg, &env, q1, q2)?;
    let mut rng = rand::rngs::StdRng::seed_from_u64(1);
    let (mut wins, mut n) = (0, 0);
    let names: Option<Vec<String>> = std::env::var("ALONE_NAMES").ok().map(|s| s.split(',').map(str::to_string).collect());
    let verbose = std::env::var("ALONE_VERBOSE").is_ok();
    let chosen: Vec<_> = lib.objects.iter().filter(|o| names.as_ref().is_none_or(|ns| ns.iter().any(|n| o.name.contains(n.as_str())))).collect();
    if chosen.is_empty() {
        return Err(format!("ALONE_NAMES={} matches none of the {} meshes in {}", names.unwrap_or_default().join(","), lib.objects.len(), dir.display()).into());
    }
    for obj in chosen {
        let mut w = 0;
        let mut kinds = String::new();
        for y in 0..yaws {
            let pose = Pose::from_parts(Vector::new(at[0], at[1], 0.1), Rotation::from_rotation_z(y as f32 * 2.1));
            env.reset_with_objects(y as u64, &[(obj.clone(), pose, [0.8; 3], Some(sim.objects.mesh_mass))])?;
            let obs = env.observe().clone();
            let mask = agent.mask_of(&obs.heightmap, env.view());
            let c = agent.select(&obs.heightmap.data, &mask, cfg.agent.test_tau, false, &mut rng)?;
            let o = env.step(GraspAction::at_pixel(c.row, c.col, c.angle, agent.angles()))?;
            let r = &o.report;
            if verbose {
                let (mr, mc, major) = principal_axis(&object_pixels(&obs.ids, 1));
                let (dr, dc) = (c.row as f32 - mr, c.col as f32 - mc);
                let along = dr * major.cos() + dc * major.sin();
                let across = -dr * major.sin() + dc * major.cos();
                let off_deg = minor_axis_error(&obs.ids, 1, c.theta).unwrap_or(f32::NAN).to_degrees();
                let q2_best = c.q2.iter().cloned().fold(f32::MIN, f32::max);
                println!("  {} yaw {y}: along {along:+.1} px, across {across:+.1} px, angle off {off_deg:.1}°, q2 {q2_best:.3}, success {} blocked {} empty {}",
                    obj.name, r.success, r.blocked, r.closed_empty);
            }
            w += r.success as usize;
            kinds.push(if r.success { 'S' } else if r.blocked { 'B' } else if r.closed_empty { 'E' } else { 'L' });
        }
        println!("{} {w}/{yaws} {kinds}", obj.name);
        wins += w;
        n += yaws;
    }
    println!("overall {wins}/{n} = {:.3}", wins as f64 / n as f64);
    Ok(())
}
