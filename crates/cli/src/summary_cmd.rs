//! `symgrasp summary`: means over seeds, with standard errors and paired differences, of one or
//! more groups of runs, as a Markdown table, JSON, and a learning-curve PNG.

use anyhow::{bail, Result};
use clap::Args;
use learner::summary::{differing, paired, summarise, GroupSummary, RunRecord, Stat, SEED_KEY, TRAIN_WINDOW};
use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;

use crate::curve::write_group_curves;

#[derive(Args, Debug)]
pub struct SummaryArgs {
    /// run folders, one per seed; a word ending in ':' names the group of the folders after
    /// it: `def: runs/def-s* m0: runs/m0-s*` (without names, one group "runs"). The first
    /// group is the baseline of the paired differences
    #[arg(required = true)]
    pub runs: Vec<String>,
    /// print one JSON object instead of a Markdown table
    #[arg(long)]
    pub json: bool,
    /// write the groups' curves (mean test success shaded by its standard error, and mean
    /// training success over 150-grasp windows) to this PNG
    #[arg(long)]
    pub curve: Option<PathBuf>,
}

/// A group's row of the comparison: its summary, and its paired differences to the baseline.
struct Compared {
    summary: GroupSummary,
    vs_first: Option<Paired>,
}

#[derive(serde::Serialize)]
struct Paired {
    vs: String,
    test_success: BTreeMap<usize, Stat>,
    train_success: BTreeMap<usize, Stat>,
    tests: BTreeMap<String, Stat>,
    /// Settings of the group's first run that differ from the baseline's first run.
    settings: Vec<String>,
}

fn pair_maps<K: Ord + Clone>(a: &BTreeMap<K, Stat>, b: &BTreeMap<K, Stat>) -> BTreeMap<K, Stat> {
    b.iter().filter_map(|(k, sb)| a.get(k).and_then(|sa| paired(sa, sb)).map(|d| (k.clone(), d))).collect()
}

/// Splits the words into named groups at each `NAME:`; folders before any name form one group
/// "runs", which then must be the only group (an unnamed baseline would be easy to misread).
fn groups(words: &[String]) -> Result<Vec<(String, Vec<PathBuf>)>> {
    let mut out: Vec<(String, Vec<PathBuf>)> = Vec::new();
    for w in words {
        if let Some(name) = w.strip_suffix(':') {
            if name.is_empty() {
                bail!("a group name is missing before ':'");
            }
            if out.first().is_some_and(|(n, _)| n == "runs") {
                bail!("{w} names a group after run folders that have none: name the first group too");
            }
            if out.iter().any(|(n, _)| n == name) {
                bail!("two groups are named {name:?}");
            }
            out.push((name.to_string(), Vec::new()));
        } else {
            if out.is_empty() {
                out.push(("runs".to_string(), Vec::new()));
            }
            out.last_mut().expect("a group was just pushed").1.push(PathBuf::from(w));
        }
    }
    if let Some((name, _)) = out.iter().find(|(_, runs)| runs.is_empty()) {
        bail!("group {name:?} has no run folders");
    }
    Ok(out)
}

/// `0.583 ± 0.045 (0.55 / 0.64 / 0.47 / 0.67)`; with fewer runs than the group has, `n = k` too.
fn cell(s: Option<&Stat>, runs: usize, signed: bool) -> String {
    let Some(s) = s else { return String::new() };
    // Signed cells print the typographic minus, as the README's tables do.
    let num = |x: f64, digits: usize| {
        let t = if signed { format!("{x:+.digits$}") } else { format!("{x:.digits$}") };
        t.replace('-', "−")
    };
    let mut c = num(s.mean, 3);
    if let Some(se) = s.se {
        c += &format!(" ± {se:.3}");
    }
    let vals: Vec<String> = s.values.iter().map(|v| num(v.1, 2)).collect();
    c += &format!(" ({})", vals.join(" / "));
    if s.n != runs {
        c += &format!(", n = {}", s.n);
    }
    c
}

fn window_label(from: usize) -> String {
    format!("training {}–{}", from + 1, from + TRAIN_WINDOW)
}

fn markdown(rows: &[Compared]) -> String {
    let mut header = vec!["".to_string()];
    for r in rows {
        let s = &r.summary;
        header.push(format!("{} (seeds {})", s.name, s.seeds.iter().map(|x| x.to_string()).collect::<Vec<_>>().join(", ")));
        if let Some(p) = &r.vs_first {
            header.push(format!("{} − {}, paired", s.name, p.vs));
        }
    }
    let mut lines = vec![format!("| {} |", header.join(" | ")), format!("|{}", "---|".repeat(header.len()))];
    let points: BTreeSet<usize> = rows.iter().flat_map(|r| r.summary.test_success.keys().copied()).collect();
    let windows: BTreeSet<usize> = rows.iter().flat_map(|r| r.summary.train_success.keys().copied()).collect();
    let tests: BTreeSet<String> = rows.iter().flat_map(|r| r.summary.tests.keys().cloned()).collect();
    let mut row = |label: String, get: &dyn Fn(&GroupSummary) -> Option<&Stat>, getp: &dyn Fn(&Paired) -> Option<&Stat>| {
        let mut cells = vec![label];
        for r in rows {
            let n = r.summary.seeds.len();
            cells.push(cell(get(&r.summary), n, false));
            if let Some(p) = &r.vs_first {
                cells.push(cell(getp(p), n, true));
            }
        }
        lines.push(format!("| {} |", cells.join(" | ")));
    };
    for g in &points {
        row(format!("test success after {g}"), &|s| s.test_success.get(g), &|p| p.test_success.get(g));
    }
    for w in &windows {
        row(window_label(*w), &|s| s.train_success.get(w), &|p| p.train_success.get(w));
    }
    for t in &tests {
        row(t.clone(), &|s| s.tests.get(t), &|p| p.tests.get(t));
    }
    let mut out = lines.join("\n") + "\n";
    for r in rows {
        if let Some(p) = &r.vs_first {
            if !p.settings.is_empty() {
                out += &format!("\n{} differs from {} in: {}\n", r.summary.name, p.vs, p.settings.join("; "));
            }
        }
    }
    out
}

pub fn run(args: &SummaryArgs) -> Result<()> {
    let mut rows: Vec<Compared> = Vec::new();
    // The baseline: the first group's first run's settings.
    let mut base_settings: BTreeMap<String, String> = BTreeMap::new();
    for (name, paths) in groups(&args.runs)? {
        let recs = paths.iter().map(|p| RunRecord::load(p)).collect::<learner::Result<Vec<_>>>()?;
        let summary = summarise(&name, &recs)?;
        let vs_first = match rows.first() {
            Some(base) => {
                let b = &base.summary;
                let mine = &recs[0].settings;
                // The seeds differ by design; a different length is shown (it explains
                // missing points).
                let settings = differing(&base_settings, mine)
                    .into_iter()
                    .filter(|k| k != SEED_KEY)
                    .map(|k| format!("{k}: {} → {}", base_settings.get(&k).map_or("(unset)", |v| v), mine.get(&k).map_or("(unset)", |v| v)))
                    .collect();
                Some(Paired {
                    vs: b.name.clone(),
                    test_success: pair_maps(&b.test_success, &summary.test_success),
                    train_success: pair_maps(&b.train_success, &summary.train_success),
                    tests: pair_maps(&b.tests, &summary.tests),
                    settings,
                })
            }
            None => {
                base_settings = recs[0].settings.clone();
                None
            }
        };
        rows.push(Compared { summary, vs_first });
    }
    for r in &rows {
        let s = &r.summary;
        if !s.inconsistent.is_empty() {
            eprintln!("warning: the runs of {} differ in {}", s.name, s.inconsistent.join(", "));
        }
        for n in &s.notes {
            eprintln!("note: {n}");
        }
    }
    if let Some(path) = &args.curve {
        let sums: Vec<&GroupSummary> = rows.iter().map(|r| &r.summary).collect();
        write_group_curves(path, &sums)?;
    }
    if args.json {
        let groups: Vec<serde_json::Value> = rows
            .iter()
            .map(|r| {
                let mut v = serde_json::to_value(&r.summary)?;
                if let Some(p) = &r.vs_first {
                    v["paired"] = serde_json::to_value(p)?;
                }
                Ok(v)
            })
            .collect::<Result<_>>()?;
        println!("{}", serde_json::json!({ "groups": groups }));
    } else {
        print!("{}", markdown(&rows));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn words(w: &str) -> Vec<String> {
        w.split_whitespace().map(String::from).collect()
    }

    #[test]
    fn words_split_into_named_groups() {
        let g = groups(&words("a: r1 r2 b: r3")).unwrap();
        assert_eq!(g, vec![("a".into(), vec!["r1".into(), "r2".into()]), ("b".into(), vec![PathBuf::from("r3")])]);
        assert_eq!(groups(&words("r1 r2")).unwrap(), vec![("runs".into(), vec!["r1".into(), "r2".into()])]);
        for bad in ["a: r1 a: r2", "a: b: r1", "r1 b: r2", ": r1", "a:"] {
            assert!(groups(&words(bad)).is_err(), "{bad}");
        }
    }
}
