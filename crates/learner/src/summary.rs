//! Statistics over the runs of an experiment: a learning result is a mean over seeds with its
//! standard error (the paper's curves: four runs, shading the standard error), and a
//! comparison is best read paired, seed by seed, since one seed's runs share their training
//! and evaluation episodes. This module reads run folders (`metrics.jsonl`, `grasps.jsonl`,
//! `config.toml` and the `evaluations.jsonl` that `symgrasp eval` appends to) and computes;
//! formatting and plotting belong to the binary.

use crate::train::{append_line, run_err, EvalPoint, RunConfig};
use crate::{LearnError, Result};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The file in a run folder that holds one [`EvalRecord`] per line.
pub const EVALUATIONS_FILE: &str = "evaluations.jsonl";

/// Grasps per window of training success. Disjoint windows, so that each is its own sample of
/// the policy; at every multiple of 150 a window is the paper's running average over the last
/// 150 grasps (and the run's own `train_success_last150`).
pub const TRAIN_WINDOW: usize = 150;

/// One evaluation of a run's saved networks after training (`symgrasp eval`): what was
/// evaluated and how (the key that makes two runs' records comparable) and its result.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalRecord {
    /// Training grasps behind the evaluated networks (`--weights latest` resolved to the
    /// checkpoint's count, so the label names the same networks either way).
    pub weights: usize,
    pub grasps: usize,
    /// Evaluation seed: the test episodes.
    pub seed: u64,
    pub adapt_steps: usize,
    pub tau_raise: f64,
    /// `--avoid-repeats` (0 in records written before it existed).
    #[serde(default)]
    pub avoid_repeats: usize,
    /// The settings the choices used where `eval` overrode the run's own (`None`: the run's):
    /// pixels q2 reranks (0 and 1 both mean the paper's sequential choice, recorded as 1)
    /// and the symmetry ensemble.
    pub rerank: Option<usize>,
    pub ensemble: Option<bool>,
    /// Half-step angles at test (`agent.test_half_angles`), where `eval` set them (records
    /// written before the switch existed read `None`).
    #[serde(default)]
    pub half_angles: Option<bool>,
    /// `agent.test_q1_smooth` and `agent.test_q2_smooth`, where `eval` set them.
    #[serde(default)]
    pub q1_smooth: Option<usize>,
    #[serde(default)]
    pub q2_smooth: Option<f64>,
    /// The object folder (canonical path), when it replaced the run's.
    pub objects: Option<String>,
    pub success_rate: f64,
    pub mean_reward: f64,
    pub repeated_failures: f64,
    /// Test grasps with one object left and their success; `None` in records written before
    /// they were counted (and the success also where no test grasp saw one object alone).
    #[serde(default)]
    pub last_object_attempts: Option<usize>,
    #[serde(default)]
    pub last_object_success: Option<f64>,
}

impl EvalRecord {
    /// What the record measured, without its result: records with equal labels are the same
    /// test of different runs.
    pub fn label(&self) -> String {
        let mut s = format!("{} test grasps @{} (seed {})", self.grasps, self.weights, self.seed);
        if self.adapt_steps > 0 {
            s += &format!(", adapt {}", self.adapt_steps);
        }
        if self.tau_raise > 0.0 {
            s += &format!(", tau-raise {}", self.tau_raise);
        }
        if self.avoid_repeats > 0 {
            s += &format!(", avoid-repeats {}", self.avoid_repeats);
        }
        if let Some(k) = self.rerank {
            s += &format!(", rerank {k}");
        }
        if let Some(e) = self.ensemble {
            s += &format!(", ensemble {e}");
        }
        if let Some(h) = self.half_angles {
            s += &format!(", half-angles {h}");
        }
        if let Some(k) = self.q1_smooth {
            s += &format!(", q1-smooth {k}");
        }
        if let Some(w) = self.q2_smooth {
            s += &format!(", q2-smooth {w}");
        }
        if let Some(o) = &self.objects {
            s += &format!(", objects {o}");
        }
        s
    }
}

/// Appends a record to `run/evaluations.jsonl` (append-only: nothing saved before is touched).
pub fn append_eval_record(run: &Path, rec: &EvalRecord) -> Result<()> {
    let path = run.join(EVALUATIONS_FILE);
    let line = serde_json::to_string(rec).map_err(|e| run_err(&path, e))?;
    append_line(&path, &line)
}

/// What one run folder holds for the statistics.
#[derive(Clone, Debug)]
pub struct RunRecord {
    pub path: PathBuf,
    /// `train.seed` of its config.
    pub seed: u64,
    /// The run's config, flattened to `table.key = value` (for the settings that differ).
    pub settings: BTreeMap<String, String>,
    pub evals: Vec<EvalPoint>,
    /// Success of each training grasp, in order (reward > 0, as the trainer counts it).
    pub train_success: Vec<bool>,
    /// The last record of each label in `evaluations.jsonl`.
    pub tests: BTreeMap<String, EvalRecord>,
    /// What a reader should know: a test recorded twice with different results.
    pub notes: Vec<String>,
}

#[derive(Deserialize)]
struct GraspOutcome {
    reward: f32,
}

/// Each non-empty line of a JSONL file parsed as `T`; a bad line is an error naming the file
/// and its line number. A last line without its newline that does not parse is a write under
/// way (a run still training) and is left out.
fn read_jsonl<T: serde::de::DeserializeOwned>(path: &Path) -> Result<Vec<T>> {
    let text = std::fs::read_to_string(path).map_err(|e| run_err(path, e))?;
    let lines: Vec<&str> = text.split('\n').collect();
    let mut out = Vec::new();
    for (i, line) in lines.iter().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        match serde_json::from_str(line) {
            Ok(v) => out.push(v),
            Err(_) if i + 1 == lines.len() => {} // unterminated: still being written
            Err(e) => return Err(run_err(path, format!("line {}: {e}", i + 1))),
        }
    }
    Ok(out)
}

/// Flattens a TOML table to `a.b.c = value` lines (arrays and scalars as TOML writes them).
fn flatten(prefix: &str, v: &toml::Value, out: &mut BTreeMap<String, String>) {
    match v {
        toml::Value::Table(t) => {
            for (k, x) in t {
                let key = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
                flatten(&key, x, out);
            }
        }
        // The config's f32 fields reach TOML as f64 (0.003 as 0.003000000026077032): print
        // such a value as the f32 it came from, the way `config.toml` writes it.
        toml::Value::Float(x) if (*x as f32) as f64 == *x => {
            out.insert(prefix.to_string(), toml::Value::Float((*x as f32).to_string().parse().unwrap_or(*x)).to_string());
        }
        other => {
            out.insert(prefix.to_string(), other.to_string());
        }
    }
}

impl RunRecord {
    /// Reads a run folder. Its `config.toml` and `metrics.jsonl` must exist; `grasps.jsonl`
    /// and `evaluations.jsonl` may be absent (no training windows, no recorded tests).
    pub fn load(run: &Path) -> Result<RunRecord> {
        let cfg_path = run.join("config.toml");
        if !cfg_path.is_file() {
            return Err(run_err(run, "not a run folder (no config.toml)"));
        }
        let text = std::fs::read_to_string(&cfg_path).map_err(|e| run_err(&cfg_path, e))?;
        // Read as the run is resumed and evaluated (keys added since filled as it ran), so
        // that runs saved before a key existed compare equal where they ran alike.
        let cfg = RunConfig::from_toml(&text).map_err(|e| run_err(&cfg_path, e))?;
        let value = toml::Value::try_from(&cfg).map_err(|e| run_err(&cfg_path, e))?;
        let mut settings = BTreeMap::new();
        flatten("", &value, &mut settings);
        let seed = cfg.learner.train.seed;
        let metrics = run.join("metrics.jsonl");
        if !metrics.is_file() {
            return Err(run_err(run, "not a run folder (no metrics.jsonl)"));
        }
        let evals: Vec<EvalPoint> = read_jsonl(&metrics)?;
        let grasps = run.join("grasps.jsonl");
        let train_success = if grasps.is_file() { read_jsonl::<GraspOutcome>(&grasps)?.into_iter().map(|g| g.reward > 0.0).collect() } else { Vec::new() };
        let recs = run.join(EVALUATIONS_FILE);
        let mut tests: BTreeMap<String, EvalRecord> = BTreeMap::new();
        let mut notes = Vec::new();
        if recs.is_file() {
            for r in read_jsonl::<EvalRecord>(&recs)? {
                let label = r.label();
                if let Some(old) = tests.get(&label).filter(|o| o.success_rate != r.success_rate) {
                    notes.push(format!("{}: \"{label}\" recorded twice, {} then {}; the last counts", recs.display(), old.success_rate, r.success_rate));
                }
                tests.insert(label, r);
            }
        }
        if evals.is_empty() {
            notes.push(format!("{}: no evaluation points", metrics.display()));
        }
        Ok(RunRecord { path: run.to_path_buf(), seed, settings, evals, train_success, tests, notes })
    }

    /// Training success over grasps `from+1 ..= from+TRAIN_WINDOW`, if the run got that far.
    pub fn train_window(&self, from: usize) -> Option<f64> {
        let w = self.train_success.get(from..from + TRAIN_WINDOW)?;
        Some(w.iter().filter(|&&s| s).count() as f64 / TRAIN_WINDOW as f64)
    }
}

/// A mean over runs with its standard error and the values it came from, by seed.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Stat {
    pub n: usize,
    pub mean: f64,
    /// Sample standard deviation / √n; `None` for a single run.
    pub se: Option<f64>,
    /// (seed, value), in the order of the runs given.
    pub values: Vec<(u64, f64)>,
}

impl Stat {
    /// `None` for no values.
    pub fn of(values: Vec<(u64, f64)>) -> Option<Stat> {
        let n = values.len();
        if n == 0 {
            return None;
        }
        let mean = values.iter().map(|v| v.1).sum::<f64>() / n as f64;
        let se = (n > 1).then(|| {
            let var = values.iter().map(|v| (v.1 - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
            (var / n as f64).sqrt()
        });
        Some(Stat { n, mean, se, values })
    }
}

/// What a group of runs (one configuration, several seeds) measured.
#[derive(Clone, Debug, Serialize)]
pub struct GroupSummary {
    pub name: String,
    pub runs: Vec<PathBuf>,
    pub seeds: Vec<u64>,
    /// Test success at each evaluation point (training grasps).
    pub test_success: BTreeMap<usize, Stat>,
    /// Training success over each complete window, keyed by its first grasp (0, 150, …).
    pub train_success: BTreeMap<usize, Stat>,
    /// Recorded `symgrasp eval` results, by label.
    pub tests: BTreeMap<String, Stat>,
    /// Settings that differ between the group's runs (besides `learner.train.seed` and
    /// `learner.train.grasps`): a group should be one configuration.
    pub inconsistent: Vec<String>,
    /// The runs' notes (see [`RunRecord::notes`]).
    pub notes: Vec<String>,
}

/// Keys whose values differ between runs of one configuration by design: the seed, and the
/// length (a run continued further than its siblings still shares their earlier points).
pub const PER_RUN_KEYS: [&str; 2] = [SEED_KEY, "learner.train.grasps"];

/// The flattened settings key of a run's seed.
pub const SEED_KEY: &str = "learner.train.seed";

/// Summarises one group. Refuses an empty group and two runs with the same seed: one run
/// listed twice, or two copies of a run (runs are deterministic per seed), would count as
/// two samples.
pub fn summarise(name: &str, runs: &[RunRecord]) -> Result<GroupSummary> {
    if runs.is_empty() {
        return Err(LearnError::Run(format!("group {name}: no runs")));
    }
    let mut seeds = Vec::new();
    for (i, r) in runs.iter().enumerate() {
        if let Some(o) = runs[..i].iter().find(|o| o.seed == r.seed) {
            let same = o.path.canonicalize().ok().is_some_and(|p| Some(p) == r.path.canonicalize().ok());
            let what = if same { "is listed twice" } else { "and a second run have the same seed" };
            return Err(LearnError::Run(format!("group {name}: {} {what} ({}: seed {})", o.path.display(), r.path.display(), r.seed)));
        }
        seeds.push(r.seed);
    }
    let mut test_success: BTreeMap<usize, Vec<(u64, f64)>> = BTreeMap::new();
    let mut train_success: BTreeMap<usize, Vec<(u64, f64)>> = BTreeMap::new();
    let mut tests: BTreeMap<String, Vec<(u64, f64)>> = BTreeMap::new();
    for r in runs {
        for p in &r.evals {
            test_success.entry(p.grasps).or_default().push((r.seed, p.test_success));
        }
        let mut from = 0;
        while let Some(s) = r.train_window(from) {
            train_success.entry(from).or_default().push((r.seed, s));
            from += TRAIN_WINDOW;
        }
        for (label, rec) in &r.tests {
            tests.entry(label.clone()).or_default().push((r.seed, rec.success_rate));
        }
    }
    let first = &runs[0].settings;
    let mut inconsistent = Vec::new();
    for r in &runs[1..] {
        for k in differing(first, &r.settings) {
            if !PER_RUN_KEYS.contains(&k.as_str()) && !inconsistent.contains(&k) {
                inconsistent.push(k);
            }
        }
    }
    Ok(GroupSummary {
        name: name.to_string(),
        runs: runs.iter().map(|r| r.path.clone()).collect(),
        seeds,
        test_success: stats(test_success),
        train_success: stats(train_success),
        tests: stats(tests),
        inconsistent,
        notes: runs.iter().flat_map(|r| r.notes.iter().cloned()).collect(),
    })
}

fn stats<K: Ord>(m: BTreeMap<K, Vec<(u64, f64)>>) -> BTreeMap<K, Stat> {
    m.into_iter().filter_map(|(k, v)| Stat::of(v).map(|s| (k, s))).collect()
}

/// Keys present in either map whose values differ (or that only one has).
pub fn differing(a: &BTreeMap<String, String>, b: &BTreeMap<String, String>) -> Vec<String> {
    let mut keys: Vec<String> = a.keys().chain(b.keys()).cloned().collect();
    keys.sort();
    keys.dedup();
    keys.into_iter().filter(|k| a.get(k) != b.get(k)).collect()
}

/// The paired difference `b − a` over the seeds both have: a mean of per-seed differences,
/// whose standard error leaves out the spread that two runs of one seed share.
pub fn paired(a: &Stat, b: &Stat) -> Option<Stat> {
    let d: Vec<(u64, f64)> = b.values.iter().filter_map(|&(s, vb)| a.values.iter().find(|v| v.0 == s).map(|&(_, va)| (s, vb - va))).collect();
    Stat::of(d)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stat_is_the_mean_and_standard_error() {
        let s = Stat::of(vec![(1, 0.5), (2, 0.7), (3, 0.6), (4, 0.8)]).unwrap();
        assert!((s.mean - 0.65).abs() < 1e-12);
        // sample sd of {0.5, 0.7, 0.6, 0.8} = sqrt(0.05 / 3); s.e. = sd / 2
        assert!((s.se.unwrap() - (0.05f64 / 3.0).sqrt() / 2.0).abs() < 1e-12);
        assert_eq!(Stat::of(vec![(1, 0.3)]).unwrap().se, None);
        assert!(Stat::of(vec![]).is_none());
    }

    #[test]
    fn paired_differences_match_seeds_not_positions() {
        let a = Stat::of(vec![(1, 0.5), (2, 0.7), (3, 0.6)]).unwrap();
        let b = Stat::of(vec![(3, 0.9), (1, 0.6), (5, 0.1)]).unwrap();
        let d = paired(&a, &b).unwrap();
        assert_eq!(d.n, 2);
        assert_eq!(d.values.iter().map(|v| v.0).collect::<Vec<_>>(), vec![3, 1]);
        assert!((d.mean - 0.2).abs() < 1e-12); // (0.3 + 0.1) / 2
    }
}
