//! A scripted grasper, the sanity baseline: it reads the object-id image (privileged
//! information no learner gets), grasps a random visible object at its mask centroid
//! across its narrow side, and keeps the first angle whose width fits the gripper and
//! whose finger footprints are clear on the heightmap.

use rand::seq::SliceRandom;
use rand::Rng;

use crate::clearance::FingerClearance;
use crate::config::SimConfig;
use crate::env::{GraspAction, Observation};

#[derive(Clone, Debug)]
pub struct Heuristic {
    /// Objects with fewer visible pixels are ignored.
    pub min_pixels: usize,
    /// The widest object extent along the closing direction it tries is the gripper's maximum
    /// opening less this margin, metres (room for the fingers to land beside the object).
    pub width_margin: f32,
    /// Finger footprints must lie this far below the grasp height, metres.
    pub clearance: f32,
}

impl Default for Heuristic {
    fn default() -> Self {
        Heuristic { min_pixels: 15, width_margin: 0.007, clearance: 0.005 }
    }
}

impl Heuristic {
    pub fn choose<R: Rng>(&self, obs: &Observation, config: &SimConfig, rng: &mut R) -> Option<GraspAction> {
        let res = config.view.resolution();
        let n = config.view.pixels;
        let max_id = obs.ids.data.iter().copied().max().unwrap_or(0) as usize;
        let mut pixels: Vec<Vec<(f32, f32)>> = vec![Vec::new(); max_id + 1];
        for r in 0..n {
            for c in 0..n {
                let id = obs.ids[(r, c)] as usize;
                if id > 0 {
                    pixels[id].push((r as f32, c as f32));
                }
            }
        }
        let mut candidates: Vec<usize> = (1..=max_id).filter(|&i| pixels[i].len() >= self.min_pixels).collect();
        candidates.shuffle(rng);
        let g = &config.gripper;
        let wide = g.finger_size[1] / res / 2.0;
        let clear = FingerClearance::new(config, self.clearance);
        for id in candidates {
            let px = &pixels[id];
            let (mr, mc, major) = crate::grid::principal_axis(px);
            let minor = major + std::f32::consts::FRAC_PI_2;
            let (ms, mcos) = major.sin_cos();
            let half_len = px.iter().map(|(r, c)| ((r - mr) * mcos + (c - mc) * ms).abs()).fold(0.0, f32::max);
            // Centres along the major axis: the centroid first, then off-centre points, so
            // long objects can be grasped across one end when the middle is blocked.
            for t in [0.0f32, 0.3, -0.3] {
                let (cr, cc) = (mr + t * half_len * mcos, mc + t * half_len * ms);
                let on_object = obs.ids.get_checked(cr.round() as i64, cc.round() as i64).is_some_and(|&v| v as usize == id);
                if !on_object {
                    continue;
                }
                for dtheta in [0.0, 0.3, -0.3, 0.6, -0.6, std::f32::consts::FRAC_PI_2] {
                    let theta = minor + dtheta;
                    let (s, c) = theta.sin_cos();
                    // Width of the object along θ within the band the fingers sweep.
                    let (lo, hi) = px
                        .iter()
                        .filter(|(r, cc2)| ((cc2 - cc) * c - (r - cr) * s).abs() <= wide + 1.0)
                        .map(|(r, cc2)| (r - cr) * c + (cc2 - cc) * s)
                        .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
                    if !(lo.is_finite() && (hi - lo + 1.0) * res <= g.max_opening - self.width_margin && lo < 0.0 && hi > 0.0) {
                        continue;
                    }
                    if clear.grasp_clear(&obs.heightmap, cr, cc, theta) {
                        return Some(GraspAction { row: cr, col: cc, theta });
                    }
                }
            }
        }
        None
    }
}

/// The record of a scripted-grasper run.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct HeuristicRun {
    pub attempts: usize,
    pub successes: usize,
    pub collisions: usize,
    pub resets: usize,
    /// Per attempt: wall and CPU milliseconds (choice + physics + new observation).
    pub attempt_wall_ms: Vec<f64>,
    pub attempt_cpu_ms: Vec<f64>,
    pub reset_wall_ms: Vec<f64>,
    pub reset_cpu_ms: Vec<f64>,
    pub attempt_steps: Vec<f64>,
    pub reset_steps: Vec<f64>,
    pub reset_settled: usize,
    /// Why episodes ended: a `DoneReason` or "no_candidate" (the heuristic found nothing to grasp).
    pub episode_ends: std::collections::BTreeMap<String, usize>,
    /// Failed attempts by what went wrong: fingers closed on nothing / something held but dropped.
    pub failed_closed_empty: usize,
    pub failed_blocked: usize,
    /// (object kind aimed at, successes, attempts), sorted by kind.
    pub per_object: Vec<(String, usize, usize)>,
}

impl HeuristicRun {
    pub fn success_rate(&self) -> f64 {
        self.successes as f64 / self.attempts.max(1) as f64
    }
}

/// Median of a list (0 for an empty one).
pub fn median(v: &[f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    let mut s = v.to_vec();
    s.sort_by(|a, b| a.total_cmp(b));
    let m = s.len() / 2;
    if s.len() % 2 == 1 { s[m] } else { 0.5 * (s[m - 1] + s[m]) }
}

/// Fresh scenes in a row without a single attempt after which `run_heuristic` gives up.
const MAX_FRUITLESS_RESETS: usize = 20;

/// Runs the heuristic for `attempts` grasps, starting a new episode (seed, seed+1, …) whenever
/// one ends or the heuristic finds no candidate.
pub fn run_heuristic(
    env: &mut crate::env::BinPickingEnv,
    heuristic: &Heuristic,
    attempts: usize,
    seed: u64,
) -> crate::error::Result<HeuristicRun> {
    use crate::clock::process_cpu_seconds;
    use crate::env::GraspEnv;
    use rand::SeedableRng;
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed ^ 0x5eed_0f_6a5b);
    let mut run = HeuristicRun::default();
    let mut per: std::collections::BTreeMap<String, (usize, usize)> = Default::default();
    let mut episode = seed;
    let mut need_reset = true;
    // Scenes started since the last attempt: a config under which the heuristic finds no
    // candidate in any scene would otherwise reset forever.
    let mut fruitless_resets = 0;
    while run.attempts < attempts {
        if need_reset || env.done().is_some() {
            if fruitless_resets == MAX_FRUITLESS_RESETS {
                return Err(crate::error::SimError::Stalled(format!(
                    "the heuristic found no grasp candidate in {MAX_FRUITLESS_RESETS} fresh scenes in a row (seeds {}..{episode}): check the view, the gripper and the objects",
                    episode - MAX_FRUITLESS_RESETS as u64
                )));
            }
            fruitless_resets += 1;
            let c0 = process_cpu_seconds();
            let info = env.reset(episode)?;
            run.reset_cpu_ms.push((process_cpu_seconds() - c0) * 1e3);
            run.reset_wall_ms.push(info.wall_ms);
            run.reset_steps.push(info.steps as f64);
            run.reset_settled += info.settled as usize;
            run.resets += 1;
            episode += 1;
            need_reset = false;
            continue;
        }
        let t0 = std::time::Instant::now();
        let c0 = process_cpu_seconds();
        let Some(action) = heuristic.choose(env.observe(), env.config(), &mut rng) else {
            *run.episode_ends.entry("no_candidate".into()).or_default() += 1;
            need_reset = true;
            continue;
        };
        // The kind of object under the grasp point, for the per-kind breakdown.
        let id = *env.observe().ids.get(action.row.round() as usize, action.col.round() as usize);
        let target = env.scene().objects.iter().find(|o| o.id == id).map_or("(background)".to_string(), |o| o.name.clone());
        let out = env.step(action)?;
        fruitless_resets = 0;
        run.attempt_cpu_ms.push((process_cpu_seconds() - c0) * 1e3);
        run.attempt_wall_ms.push(t0.elapsed().as_secs_f64() * 1e3);
        run.attempts += 1;
        run.attempt_steps.push(out.report.steps as f64);
        if let Some(d) = out.done {
            *run.episode_ends.entry(format!("{d:?}")).or_default() += 1;
        }
        if !out.report.success {
            run.failed_closed_empty += out.report.closed_empty as usize;
            run.failed_blocked += out.report.blocked as usize;
        }
        if out.report.success {
            run.successes += 1;
        }
        if out.report.collision {
            run.collisions += 1;
        }
        let e = per.entry(target).or_default();
        e.0 += out.report.success as usize;
        e.1 += 1;
    }
    run.per_object = per.into_iter().map(|(k, (s, n))| (k, s, n)).collect();
    Ok(run)
}
