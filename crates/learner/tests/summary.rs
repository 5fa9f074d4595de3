//! Statistics over run folders: what `symgrasp summary` reads and computes, on hand-written
//! runs whose means, standard errors and paired differences are known.

use learner::summary::{append_eval_record, paired, summarise, EvalRecord, RunRecord};
use learner::train::RunConfig;
use learner::LearnerConfig;
use sim::SimConfig;
use std::path::{Path, PathBuf};

fn temp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("symgrasp-summary-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A run folder: seed, learning rate, test success at 0 / 150 / 300, and 300 training grasps
/// whose first `wins.0` of the first window and first `wins.1` of the second succeed.
fn write_run(dir: &Path, seed: u64, lr: f64, tests: [f64; 3], wins: (usize, usize)) {
    std::fs::create_dir_all(dir).unwrap();
    let mut learner = LearnerConfig::fast();
    learner.agent.lr = lr;
    learner.train.seed = seed;
    learner.train.grasps = 300;
    let cfg = RunConfig { learner, sim: SimConfig::default() };
    std::fs::write(dir.join("config.toml"), toml::to_string(&cfg).unwrap()).unwrap();
    let metrics: String = [0, 150, 300]
        .iter()
        .zip(tests)
        .map(|(g, t)| {
            format!(
                "{{\"grasps\":{g},\"test_success\":{t},\"test_reward\":{t},\"test_repeated_failures\":0.0,\"eval_grasps\":100,\"train_success_last150\":0.0,\"wall_s\":1.0}}\n"
            )
        })
        .collect();
    std::fs::write(dir.join("metrics.jsonl"), metrics).unwrap();
    let grasps: String = (0..300)
        .map(|i| {
            let ok = if i < 150 { i < wins.0 } else { i - 150 < wins.1 };
            format!("{{\"grasp\":{i},\"success\":{ok},\"reward\":{}.0}}\n", ok as u8)
        })
        .collect();
    std::fs::write(dir.join("grasps.jsonl"), grasps).unwrap();
}

fn record(success: f64, ensemble: Option<bool>) -> EvalRecord {
    EvalRecord {
        weights: 300,
        grasps: 500,
        seed: 1000,
        adapt_steps: 0,
        tau_raise: 0.0,
        avoid_repeats: 0,
        rerank: None,
        ensemble,
        half_angles: None,
        q1_smooth: None,
        q2_smooth: None,
        objects: None,
        success_rate: success,
        mean_reward: success,
        repeated_failures: 0.2,
        last_object_attempts: None,
        last_object_success: None,
    }
}

#[test]
fn summary_averages_seeds_and_pairs_them() {
    let d = temp("pairs");
    let (a1, a2, b1, b2) = (d.join("a1"), d.join("a2"), d.join("b1"), d.join("b2"));
    write_run(&a1, 1, 3e-4, [0.2, 0.5, 0.6], (60, 90));
    write_run(&a2, 2, 3e-4, [0.2, 0.7, 0.8], (30, 120));
    write_run(&b1, 1, 1e-4, [0.2, 0.6, 0.9], (75, 90));
    write_run(&b2, 2, 1e-4, [0.2, 0.6, 0.8], (45, 105));
    for (run, s) in [(&a1, 0.70), (&a2, 0.74), (&b1, 0.78), (&b2, 0.72)] {
        append_eval_record(run, &record(0.1, Some(true))).unwrap();
        // a second result of the same test: the last one counts
        append_eval_record(run, &record(s, None)).unwrap();
    }
    let load = |p: &PathBuf| RunRecord::load(p).unwrap();
    let a = summarise("a", &[load(&a1), load(&a2)]).unwrap();
    let b = summarise("b", &[load(&b2), load(&b1)]).unwrap();
    assert!(a.inconsistent.is_empty());
    assert_eq!(a.seeds, vec![1, 2]);

    let t = &a.test_success[&150];
    assert!((t.mean - 0.6).abs() < 1e-12);
    // two values 0.5, 0.7: sd = 0.1414…, s.e. = sd / √2 = 0.1
    assert!((t.se.unwrap() - 0.1).abs() < 1e-12);
    // training windows: 60/150, 30/150 over grasps 1–150; 90/150, 120/150 over 151–300
    assert!((a.train_success[&0].mean - 0.3).abs() < 1e-12);
    assert!((a.train_success[&150].mean - 0.7).abs() < 1e-12);
    assert_eq!(a.train_success.len(), 2);

    // the recorded tests: two labels (with and without the ensemble), the later result of each
    let label = record(0.0, None).label();
    assert_eq!(label, "500 test grasps @300 (seed 1000)");
    let avoiding = EvalRecord { avoid_repeats: 4, ..record(0.0, None) };
    assert_eq!(avoiding.label(), "500 test grasps @300 (seed 1000), avoid-repeats 4", "a protocol of its own");
    // A record written before the switch existed reads 0 (off) and keeps the plain label.
    let mut old: serde_json::Value = serde_json::to_value(record(0.5, None)).unwrap();
    old.as_object_mut().unwrap().remove("avoid_repeats");
    let old: EvalRecord = serde_json::from_value(old).unwrap();
    assert_eq!((old.avoid_repeats, old.label()), (0, label.clone()));
    assert_eq!(a.tests.len(), 2);
    assert!((a.tests[&label].mean - 0.72).abs() < 1e-12);
    assert!((a.tests[&record(0.0, Some(true)).label()].mean - 0.1).abs() < 1e-12);

    // paired by seed, not by position (b lists seed 2 first): 300 grasps b − a = +0.3, 0.0
    let d300 = paired(&a.test_success[&300], &b.test_success[&300]).unwrap();
    assert!((d300.mean - 0.15).abs() < 1e-12);
    assert!((d300.se.unwrap() - 0.15).abs() < 1e-12);
    let dt = paired(&a.tests[&label], &b.tests[&label]).unwrap();
    assert!((dt.mean - 0.03).abs() < 1e-12); // (+0.08 − 0.02) / 2
}

#[test]
fn summary_refuses_what_would_mislead_it() {
    let d = temp("refuse");
    let (r1, r2, r3) = (d.join("r1"), d.join("r2"), d.join("r3"));
    write_run(&r1, 1, 3e-4, [0.2, 0.5, 0.6], (60, 90));
    write_run(&r2, 1, 3e-4, [0.2, 0.5, 0.6], (60, 90));
    write_run(&r3, 3, 1e-3, [0.2, 0.5, 0.6], (60, 90));
    let recs = [RunRecord::load(&r1).unwrap(), RunRecord::load(&r2).unwrap()];
    let e = summarise("dup", &recs).unwrap_err().to_string();
    assert!(e.contains("have the same seed") && e.contains("seed 1"), "{e}");
    let twice = [RunRecord::load(&r1).unwrap(), RunRecord::load(&r1).unwrap()];
    let e = summarise("twice", &twice).unwrap_err().to_string();
    assert!(e.contains("is listed twice"), "{e}");
    // runs of one group that differ in a setting are flagged; seed and length are not
    let mixed = summarise("mixed", &[RunRecord::load(&r1).unwrap(), RunRecord::load(&r3).unwrap()]).unwrap();
    assert_eq!(mixed.inconsistent, vec!["learner.agent.lr".to_string()]);
    // an f32 setting reads as written (0.005), not as its f64 widening (0.004999999888241291)
    let r4 = d.join("r4");
    write_run(&r4, 4, 3e-4, [0.2, 0.5, 0.6], (60, 90));
    let mut cfg: RunConfig = RunConfig::from_toml(&std::fs::read_to_string(r4.join("config.toml")).unwrap()).unwrap();
    cfg.sim.gripper.pad_torsion_radius = 0.005;
    std::fs::write(r4.join("config.toml"), toml::to_string(&cfg).unwrap()).unwrap();
    let rec = RunRecord::load(&r4).unwrap();
    assert_eq!(rec.settings["sim.gripper.pad_torsion_radius"], "0.005");

    // a folder that is not a run, and a malformed line, are named
    let e = RunRecord::load(&d.join("nothing")).unwrap_err().to_string();
    assert!(e.contains("nothing") && e.contains("no config.toml"), "{e}");
    // a last line still being written (no newline yet) is left out; a broken line is not
    let mut text = std::fs::read_to_string(r3.join("metrics.jsonl")).unwrap();
    text += "{\"grasps\": 450, \"test_succ";
    std::fs::write(r3.join("metrics.jsonl"), &text).unwrap();
    assert_eq!(RunRecord::load(&r3).unwrap().evals.len(), 3);
    text += "\n";
    std::fs::write(r3.join("metrics.jsonl"), text).unwrap();
    let e = RunRecord::load(&r3).unwrap_err().to_string();
    assert!(e.contains("metrics.jsonl") && e.contains("line 4"), "{e}");
}
