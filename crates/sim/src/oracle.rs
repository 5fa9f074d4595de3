//! A lookahead grasper, the upper bound of the comparisons: it previews candidate grasps on
//! copies of the scene (`BinPickingEnv::preview`, which sees the future) and executes the
//! first that lifts something. Its candidates are the learner's own action space (a pixel
//! of the action mask and one of `angles` yaws iπ/angles), led by the scripted heuristic's
//! choice, so its success rate under the learner's episode rules (an episode ends with the
//! tray empty or after `max_attempts`) is what a perfect policy over those actions would
//! reach, as the number of candidates grows. No robot can do this; it answers whether a gap
//! to a target is in the simulator or in the learning.
//!
//! Exact previews also know what no policy that sees a heightmap can: where the objects lie
//! within a pixel. With a `Jitter`, every preview and the executed grasp land at the
//! candidate's pose shifted by a fresh sub-pixel offset (and turned by a small angle), and a
//! candidate is judged by `judge` such previews: the bound then belongs to a policy that knows
//! each grasp's success rate at the learner's resolution, not its outcome in this one scene.

use rand::{Rng, SeedableRng};
use serde::Serialize;

use crate::env::{BinPickingEnv, GraspAction, GraspEnv};
use crate::error::Result;
use crate::heuristic::Heuristic;

#[derive(Clone, Debug)]
pub struct Oracle {
    /// Candidates previewed per attempt at most (the heuristic's counts as one).
    pub candidates: usize,
    /// Yaws the random candidates use: iπ/angles, the learner's q2 angles.
    pub angles: usize,
    pub heuristic: Heuristic,
    /// Where previews and the executed grasp land relative to the candidate (none: exactly).
    pub jitter: Jitter,
    /// Previews per candidate, each at its own jitter; a candidate's score is how many lift
    /// something, and the first with a full score (else the best) is executed.
    pub judge: usize,
}

impl Default for Oracle {
    fn default() -> Self {
        Oracle { candidates: 32, angles: 8, heuristic: Heuristic::default(), jitter: Jitter::default(), judge: 1 }
    }
}

/// A uniform offset of up to ±`px` pixels along each image axis and a uniform turn of up to
/// ±`deg` degrees: the part of a grasp's pose, relative to the scene, that a heightmap of
/// this resolution does not resolve (±0.5 px is the pixel itself).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Jitter {
    pub px: f32,
    pub deg: f32,
}

impl Jitter {
    pub fn is_none(&self) -> bool {
        self.px == 0.0 && self.deg == 0.0
    }

    /// `a` moved by a fresh draw, kept on the `side`×`side` image (unchanged, and no draw
    /// made, when there is no jitter).
    pub fn apply<R: Rng>(&self, a: GraspAction, side: usize, rng: &mut R) -> GraspAction {
        if self.is_none() {
            return a;
        }
        let last = side.saturating_sub(1) as f32;
        let mut u = || rng.random_range(-1.0f32..=1.0);
        GraspAction {
            row: (a.row + self.px * u()).clamp(0.0, last),
            col: (a.col + self.px * u()).clamp(0.0, last),
            theta: a.theta + self.deg.to_radians() * u(),
        }
    }
}

/// Attempts and successes with a given number of objects left in the tray.
#[derive(Clone, Debug, Default, Serialize)]
pub struct LeftStats {
    pub objects_left: usize,
    pub attempts: usize,
    pub successes: usize,
    /// Attempts at which no preview of any candidate lifted anything (the last candidate was executed).
    pub none_found: usize,
    /// Previews made (candidates × `judge`).
    pub previews: usize,
}

/// The record of an oracle run.
#[derive(Clone, Debug, Default, Serialize)]
pub struct OracleRun {
    pub episodes: usize,
    /// Totals over `by_objects_left`.
    pub attempts: usize,
    pub successes: usize,
    pub previews: usize,
    /// Without jitter: attempts whose executed outcome differed from its preview (0 when
    /// previews are exact). With jitter the executed grasp is a fresh draw, so this stays 0
    /// and `judged_successes` holds what the previews expected.
    pub preview_mismatches: usize,
    /// Sum over attempts of the executed candidate's score / `judge`: the success the previews
    /// predicted for it.
    pub judged_successes: f64,
    /// Episodes that ended with the tray empty.
    pub trays_emptied: usize,
    /// By objects left, most first.
    pub by_objects_left: Vec<LeftStats>,
}

impl OracleRun {
    pub fn success_rate(&self) -> f64 {
        self.successes as f64 / self.attempts.max(1) as f64
    }

    /// The mean predicted success of the executed candidates.
    pub fn judged_rate(&self) -> f64 {
        self.judged_successes / self.attempts.max(1) as f64
    }
}

impl Oracle {
    /// A candidate: the heuristic's choice first (when it has one), then a uniform mask pixel
    /// (any pixel when the mask is empty) at a uniform one of the angles.
    fn candidate<R: Rng>(&self, k: usize, first: Option<GraspAction>, on: &[(usize, usize)], side: usize, rng: &mut R) -> GraspAction {
        if let (0, Some(h)) = (k, first) {
            return h;
        }
        let (r, c) = if on.is_empty() { (rng.random_range(0..side), rng.random_range(0..side)) } else { on[rng.random_range(0..on.len())] };
        GraspAction::at_pixel(r, c, rng.random_range(0..self.angles), self.angles)
    }

    /// Runs `episodes` whole episodes (seeds seed, seed+1, …).
    pub fn run(&self, env: &mut BinPickingEnv, episodes: usize, seed: u64) -> Result<OracleRun> {
        let candidates = self.candidates.max(1);
        let judge = self.judge.max(1);
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed ^ 0x0_7ac1e);
        let count = env.config().objects.count;
        let mut by_left: Vec<LeftStats> = (0..=count).map(|n| LeftStats { objects_left: n, ..Default::default() }).collect();
        let mut run = OracleRun::default();
        for e in 0..episodes {
            env.reset(seed + e as u64)?;
            while env.done().is_none() {
                let left = env.objects_left().min(count);
                let mask = env.action_mask();
                let side = mask.rows;
                let on = mask.true_cells();
                let first = self.heuristic.choose(env.observe(), env.config(), &mut rng);
                let (mut best, mut tried) = (None::<(GraspAction, usize)>, 0);
                while tried < candidates {
                    let a = self.candidate(tried, first, &on, side, &mut rng);
                    tried += 1;
                    let mut score = 0;
                    for _ in 0..judge {
                        score += env.preview(self.jitter.apply(a, side, &mut rng))?.success as usize;
                    }
                    // Ties go to the later candidate: with no success at all, the last one is
                    // executed, as in the exact oracle.
                    if best.is_none_or(|(_, s)| score >= s) {
                        best = Some((a, score));
                    }
                    if score == judge {
                        break;
                    }
                }
                let (action, score) = best.expect("at least one candidate");
                let found = score > 0;
                let out = env.step(self.jitter.apply(action, side, &mut rng))?;
                if self.jitter.is_none() {
                    run.preview_mismatches += (out.report.success != found) as usize;
                }
                run.judged_successes += score as f64 / judge as f64;
                let s = &mut by_left[left];
                s.attempts += 1;
                s.successes += out.report.success as usize;
                s.none_found += (!found) as usize;
                s.previews += tried * judge;
            }
            run.episodes += 1;
            run.trays_emptied += (env.objects_left() == 0) as usize;
        }
        run.attempts = by_left.iter().map(|s| s.attempts).sum();
        run.successes = by_left.iter().map(|s| s.successes).sum();
        run.previews = by_left.iter().map(|s| s.previews).sum();
        run.by_objects_left = by_left.into_iter().rev().filter(|s| s.attempts > 0).collect();
        Ok(run)
    }
}
