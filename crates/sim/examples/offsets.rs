//! Development probe: one object alone in the tray, grasped across its minor axis at growing
//! distances from its centroid along the major axis. Shows where grasping a long object stops
//! working (a pivoting object that does not rise the success threshold). One line per object:
//! the success count at each offset over the yaws tried.
//!
//! cargo run --release -p symgrasp-sim --example offsets -- OBJECTS_DIR NAME[,NAME…] YAWS [SIM_TOML]
//! (NAME `all`: every mesh of the folder, with a total at the end; environment: OFFSETS_AT=x,y
//! drop point, OFFSETS_ANGLES=N snap θ to kπ/N, OFFSETS_CM=a,b,… the offsets, OFFSETS_VERBOSE)
use sim::grid::{object_pixels, object_top, principal_axis};
use sim::mesh::load_dir;
use sim::{BinPickingEnv, GraspAction, GraspEnv, SimConfig, SimError};
use rapier3d::prelude::*;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let a: Vec<String> = std::env::args().collect();
    let dir = std::path::PathBuf::from(&a[1]);
    let yaws: usize = a[3].parse()?;
    let cfg: SimConfig = match a.get(4) {
        Some(p) => toml::from_str(&std::fs::read_to_string(p)?)?,
        None => SimConfig::default(),
    };
    let lib = load_dir(&dir, cfg.objects.max_mesh_parts, cfg.objects.max_part_vertices)?;
    let mut env = BinPickingEnv::new(cfg.clone())?;
    let res = cfg.view.size / cfg.view.pixels as f32;
    // OFFSETS_CM=a,b,…: the offsets tried (default −8 to 8 cm, both ways along the major axis).
    let offsets_cm: Vec<f32> = match std::env::var("OFFSETS_CM") {
        Ok(s) => s.split(',').map(|v| v.parse()).collect::<Result<_, _>>()?,
        Err(_) => vec![-8.0, -6.0, -4.5, -3.0, -1.5, 0.0, 1.5, 3.0, 4.5, 6.0, 8.0],
    };
    // OFFSETS_AT=x,y: where the object is dropped (metres from the tray centre; default the centre).
    let at: Vec<f32> = match std::env::var("OFFSETS_AT") {
        Ok(s) => s.split(',').map(|v| v.parse()).collect::<Result<_, _>>()?,
        Err(_) => vec![0.0, 0.0],
    };
    if at.len() != 2 {
        return Err(format!("OFFSETS_AT needs two numbers x,y, got {at:?}").into());
    }
    let verbose = std::env::var("OFFSETS_VERBOSE").is_ok();
    // OFFSETS_ANGLES=N: the grasp angle snapped to the nearest of N angles kπ/N, as a policy
    // over q2's N discrete angles would grasp (default: exactly across the minor axis).
    let angles: Option<f32> = match std::env::var("OFFSETS_ANGLES") {
        Ok(s) => Some(s.parse::<usize>().ok().filter(|&n| n > 0).ok_or(format!("OFFSETS_ANGLES needs a positive count, got {s}"))? as f32),
        Err(_) => None,
    };
    let snap = |theta: f32| match angles {
        Some(n) => (theta / (std::f32::consts::PI / n)).round() * (std::f32::consts::PI / n),
        None => theta,
    };
    // NAME "all": every mesh of the folder; otherwise the first mesh whose name contains each NAME.
    let chosen: Vec<&sim::shape::ObjectShape> = if a[2] == "all" {
        lib.objects.iter().collect()
    } else {
        a[2].split(',')
            .map(|name| lib.objects.iter().find(|o| o.name.contains(name)).ok_or(format!("no mesh named {name}")))
            .collect::<Result<_, _>>()?
    };
    let (mut total, mut total_wins, mut total_empty) = (0usize, 0usize, 0usize);
    for obj in chosen {
        let name = &obj.name;
        let mut wins = vec![0usize; offsets_cm.len()];
        let mut lengths = Vec::new();
        for y in 0..yaws {
            let yaw = y as f32 * 2.1;
            for (k, d) in offsets_cm.iter().enumerate() {
                let pose = Pose::from_parts(Vector::new(at[0], at[1], 0.1), Rotation::from_rotation_z(yaw));
                env.reset_with_objects(y as u64, &[(obj.clone(), pose, [0.8; 3], Some(cfg.objects.mesh_mass))])?;
                let obs = env.observe().clone();
                let pts = object_pixels(&obs.ids, 1);
                if pts.is_empty() {
                    continue;
                }
                let (mr, mc, major) = principal_axis(&pts);
                if k == 0 {
                    let along: Vec<f32> = pts.iter().map(|(r, c)| (r - mr) * major.cos() + (c - mc) * major.sin()).collect();
                    let len = along.iter().cloned().fold(f32::MIN, f32::max) - along.iter().cloned().fold(f32::MAX, f32::min);
                    lengths.push(len * res * 100.0);
                }
                let dpx = d / 100.0 / res;
                let (r, c) = (mr + dpx * major.cos(), mc + dpx * major.sin());
                // Far offsets can leave the image near a wall: those count as failures. Any
                // other error is a real one.
                let o = match env.step(GraspAction { row: r, col: c, theta: snap(major + std::f32::consts::FRAC_PI_2) }) {
                    Ok(o) => o,
                    Err(SimError::Action(_)) => continue,
                    Err(e) => return Err(e.into()),
                };
                wins[k] += o.report.success as usize;
                total += 1;
                total_wins += o.report.success as usize;
                total_empty += o.report.closed_empty as usize;
                if verbose {
                    let r = &o.report;
                    println!("  yaw {yaw:.1} offset {d}: success {} blocked {} empty {} target_z {:.4} reached_z {:.4} top {:.4} closed {:.4} peak {:.4} turn {:?} hit {:?}",
                        r.success, r.blocked, r.closed_empty, r.target_z, r.reached_z, object_top(&obs.heightmap, &obs.ids, 1), r.closed_opening, r.peak_rise, r.turn_while_held, r.hit_objects);
                }
            }
        }
        let len = lengths.iter().sum::<f32>() / lengths.len().max(1) as f32;
        println!("{name} length {len:.1} cm: successes at offsets {offsets_cm:?} cm = {wins:?} of {yaws}");
    }
    println!("all: {total_wins} of {total} lifted, {total_empty} closed on nothing");
    Ok(())
}
