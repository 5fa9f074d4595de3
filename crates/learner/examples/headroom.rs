//! Development diagnostic: where a trained policy's greedy test grasps leave success on the
//! table. Before each grasp it previews, on copies of the scene (`BinPickingEnv::preview`):
//! all of q2's angles at the chosen pixel; q1's next best pixels (at least 3 px from every
//! pixel already taken) with q2's best angle there, both rated as selection rates them;
//! and uniform random mask pixels at random angles. Then it executes the policy's grasp. One JSON line per grasp; a summary on
//! stderr: for the failures, how often another angle at the same pixel would have lifted
//! something (q2's ranking), another of q1's top pixels (q1's ranking), or any random draw.
//! With HEADROOM_JITTER=J it also previews the chosen grasp at J fresh draws of ±0.5 px and
//! ±2° (`sim::Jitter`, as `symgrasp sim oracle --jitter-px 0.5 --jitter-deg 2`): the chosen
//! grasp's success rate at the heightmap's resolution, which tells failures that were bad luck
//! on a good grasp from failures on a grasp that rarely works.
//!
//! cargo run --release --example headroom -- Q1 Q2 GRASPS SEED TOP RANDOM [OBJECTS_DIR|-] [LEARNER_TOML|-]
mod common;
use rand::{Rng, SeedableRng};
use sim::{GraspAction, GraspEnv};
use tch::Kind;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let a: Vec<String> = std::env::args().collect();
    let (q1, q2, n, seed) = (&a[1], &a[2], a[3].parse::<usize>()?, a[4].parse::<u64>()?);
    let (top, random): (usize, usize) = (a[5].parse()?, a[6].parse()?);
    let cfg = common::learner_config(a.get(8))?;
    let mut env = common::default_env(a.get(7))?;
    let mut agent = common::trained_agent(&cfg, &env, q1, q2)?;
    let side = env.view().pixels;
    let angles = agent.angles();
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let mut ep = seed * 100_000;
    env.reset(ep)?;
    let (mut fails, mut angle_fix, mut pixel_fix, mut any_fix, mut successes) = (0, 0, 0, 0, 0);
    // Within-pixel ranking: q2 of a lifting angle above q2 of a failing one.
    let (mut q2_scores, mut q2_labels) = (Vec::new(), Vec::new());
    let jitter_draws: usize = std::env::var("HEADROOM_JITTER").ok().map(|v| v.parse()).transpose()?.unwrap_or(0);
    let jitter = sim::Jitter { px: 0.5, deg: 2.0 };
    // Per outcome (failure, success): the chosen grasps' jittered success rates.
    let mut robust: [Vec<f64>; 2] = [Vec::new(), Vec::new()];
    for _ in 0..n {
        let common::TestChoice { obs, mask, left, choice: c } = common::next_test_choice(&mut env, &mut agent, &mut rng, &mut ep)?;
        let under = *obs.ids.get(c.row, c.col);
        let target = env.scene().objects.iter().find(|o| o.id == under).map(|o| o.name.clone());
        let chosen = GraspAction::at_pixel(c.row, c.col, c.angle, angles);
        let at_pixel: Vec<bool> =
            (0..angles).map(|i| env.preview(GraspAction::at_pixel(c.row, c.col, i, angles)).map(|r| r.success)).collect::<Result<_, _>>()?;
        for (i, &ok) in at_pixel.iter().enumerate() {
            q2_scores.push(c.q2[i]);
            q2_labels.push(ok);
        }
        let ok = at_pixel[c.angle];
        let mut hits = 0;
        for _ in 0..jitter_draws {
            hits += env.preview(jitter.apply(chosen, side, &mut rng))?.success as usize;
        }
        let rate = (jitter_draws > 0).then(|| hits as f64 / jitter_draws as f64);
        if let Some(p) = rate {
            robust[ok as usize].push(p);
        }
        let (mut other_pixels, mut random_hits) = (Vec::new(), 0);
        if !ok {
            // q1's next best pixels on the mask, spread apart, each at q2's best angle; then random draws.
            let (q1map, hm) = tch::no_grad(|| -> Result<(Vec<f32>, tch::Tensor), Box<dyn std::error::Error>> {
                let hm = agent.heightmaps(&[&obs.heightmap.data]);
                let q = agent.selection_q1_logits(&hm)?.sigmoid().view([-1]).to_kind(Kind::Float);
                Ok((Vec::<f32>::try_from(&q)?, hm))
            })?;
            let mut order = mask.true_cells();
            order.sort_by(|x, y| q1map[y.0 * side + y.1].total_cmp(&q1map[x.0 * side + x.1]));
            let mut taken = vec![(c.row, c.col)];
            for &(r, cc) in &order {
                if other_pixels.len() == top {
                    break;
                }
                if taken.iter().any(|&(tr, tc)| (tr as i64 - r as i64).pow(2) + (tc as i64 - cc as i64).pow(2) < 9) {
                    continue;
                }
                taken.push((r, cc));
                let best = tch::no_grad(|| -> Result<usize, Box<dyn std::error::Error>> {
                    let v = agent.selection_q2_logits(&hm, &[(0, r, cc)])?.view([-1]).to_kind(Kind::Float);
                    Ok(Vec::<f32>::try_from(&v)?.iter().enumerate().max_by(|x, y| x.1.total_cmp(y.1)).map(|(i, _)| i).unwrap_or(0))
                })?;
                let hit = env.preview(GraspAction::at_pixel(r, cc, best, angles))?.success;
                other_pixels.push(hit);
            }
            let on: Vec<&(usize, usize)> = order.iter().collect();
            for _ in 0..random {
                if on.is_empty() {
                    break;
                }
                let (r, cc) = *on[rng.random_range(0..on.len())];
                random_hits += env.preview(GraspAction::at_pixel(r, cc, rng.random_range(0..angles), angles))?.success as usize;
            }
            fails += 1;
            angle_fix += at_pixel.iter().any(|&v| v) as usize;
            pixel_fix += other_pixels.iter().any(|&v| v) as usize;
            any_fix += (at_pixel.iter().any(|&v| v) || other_pixels.iter().any(|&v| v) || random_hits > 0) as usize;
        } else {
            successes += 1;
        }
        let outcome = env.step(chosen)?;
        if ok != outcome.report.success {
            return Err(format!("preview and step disagree at grasp of episode {ep}").into());
        }
        println!(
            "{}",
            serde_json::json!({"episode": ep, "left": left, "success": ok, "target": target, "row": c.row, "col": c.col, "angle": c.angle, "q2": c.q2, "at_pixel": at_pixel,
                "other_pixels": other_pixels, "random_hits": random_hits, "blocked": outcome.report.blocked, "empty": outcome.report.closed_empty, "jittered_rate": rate})
        );
    }
    eprintln!(
        "{successes} / {n} successes; of {fails} failures: another angle at the pixel lifts {angle_fix}, one of q1's next {top} pixels at q2's best angle {pixel_fix}, any of those or {random} random draws {any_fix}; q2's within-pixel AUC {:.3}",
        common::auc(&q2_scores, &q2_labels)
    );
    if jitter_draws > 0 {
        // How the chosen grasps' jittered rates spread, for failures and for successes.
        for (name, v) in [("failures", &robust[0]), ("successes", &robust[1])] {
            let mean = v.iter().sum::<f64>() / v.len().max(1) as f64;
            let bins = [(0.0, 0.0), (0.01, 0.49), (0.5, 0.99), (1.0, 1.0)].map(|(lo, hi)| v.iter().filter(|&&p| p >= lo - 1e-9 && p <= hi + 1e-9).count());
            eprintln!("{name}: {} grasps, mean jittered rate {mean:.3}; rate 0: {}, below 0.5: {}, 0.5 to below 1: {}, 1: {}", v.len(), bins[0], bins[1], bins[2], bins[3]);
        }
    }
    Ok(())
}
