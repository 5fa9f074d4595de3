//! Development probe: how well the heightmap's finger-clearance check predicts a grasp's
//! outcome. At each attempt it draws a pixel of the action mask, previews the grasp there at
//! all 8 angles iπ/8 (on copies of the scene), and records for each angle whether it lifted
//! something and whether `FingerClearance` calls it clear at several clearances. It then
//! executes a previewed success when there is one (else the first angle), so the scene empties
//! as under a good policy. Prints, per clearance, the fraction of grasps called clear and the
//! success rate of the clear and of the other grasps.
//!
//! cargo run --release -p symgrasp-sim --example clearance -- ATTEMPTS SEED [OBJECTS_DIR]
use rand::{Rng, SeedableRng};
use sim::clearance::FingerClearance;
use sim::{BinPickingEnv, GraspAction, GraspEnv, SimConfig};

const CLEARANCES: [f32; 5] = [0.0, 0.005, 0.01, 0.02, 0.04];

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let a: Vec<String> = std::env::args().collect();
    let attempts: usize = a[1].parse()?;
    let seed: u64 = a[2].parse()?;
    let objects = a.get(3).filter(|s| !s.is_empty() && *s != "-").map(std::path::PathBuf::from);
    let cfg = SimConfig::default().with_objects(objects);
    let checks: Vec<FingerClearance> = CLEARANCES.iter().map(|&c| FingerClearance::new(&cfg, c)).collect();
    let mut env = BinPickingEnv::new(cfg)?;
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let mut ep = seed * 1000;
    env.reset(ep)?;
    // [clearance][clear?] -> (successes, grasps)
    let mut table = vec![[(0usize, 0usize); 2]; CLEARANCES.len()];
    // Pixels with at least one successful angle, and of those how many keep one among the clear angles.
    let (mut with_success, mut kept) = (0usize, vec![0usize; CLEARANCES.len()]);
    let mut pixels_with_clear = vec![0usize; CLEARANCES.len()];
    for _ in 0..attempts {
        // A new episode when this one is over or its mask is empty.
        let mut cand = if env.done().is_some() { Vec::new() } else { env.action_mask().true_cells() };
        while cand.is_empty() {
            ep += 1;
            env.reset(ep)?;
            cand = env.action_mask().true_cells();
        }
        let hm = env.observe().heightmap.clone();
        let (r, c) = cand[rng.random_range(0..cand.len())];
        let actions: Vec<GraspAction> = (0..8).map(|k| GraspAction::at_pixel(r, c, k, 8)).collect();
        // clear[i][k]: the check at CLEARANCES[i] calls angle k clear.
        let clear: Vec<Vec<bool>> =
            checks.iter().map(|check| actions.iter().map(|a| check.grasp_clear(&hm, a.row, a.col, a.theta)).collect()).collect();
        let outcomes = actions.iter().map(|a| Ok(env.preview(*a)?.success)).collect::<Result<Vec<bool>, sim::SimError>>()?;
        with_success += outcomes.iter().any(|&o| o) as usize;
        for (i, clear) in clear.iter().enumerate() {
            for (k, &ok) in outcomes.iter().enumerate() {
                table[i][clear[k] as usize].1 += 1;
                table[i][clear[k] as usize].0 += ok as usize;
            }
            pixels_with_clear[i] += clear.iter().any(|&x| x) as usize;
            kept[i] += (0..8).any(|k| clear[k] && outcomes[k]) as usize;
        }
        let k = outcomes.iter().position(|&o| o).unwrap_or(0);
        env.step(GraspAction::at_pixel(r, c, k, 8))?;
    }
    println!("clearance_m  clear_frac  success_if_clear  success_if_not  pixels_with_a_clear_angle  success_pixels_keeping_one");
    for (i, cl) in CLEARANCES.iter().enumerate() {
        let [(sn, nn), (sc, nc)] = table[i];
        println!(
            "{cl:<11}  {:.3}       {:.3} ({sc}/{nc})   {:.3} ({sn}/{nn})   {:.3}                      {}/{with_success}",
            nc as f64 / (nc + nn).max(1) as f64,
            sc as f64 / nc.max(1) as f64,
            sn as f64 / nn.max(1) as f64,
            pixels_with_clear[i] as f64 / attempts as f64,
            kept[i]
        );
    }
    Ok(())
}
