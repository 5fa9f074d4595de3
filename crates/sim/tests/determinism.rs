//! `reset(seed)` is reproducible: the same seed gives bit-identical images and outcomes,
//! within one process and across two separate processes.

use sim::{BinPickingEnv, GraspEnv, Heuristic, SimConfig};

/// FNV-1a over bytes: a stable hash that does not depend on the standard library's seed.
fn fnv(hash: &mut u64, bytes: &[u8]) {
    for b in bytes {
        *hash ^= *b as u64;
        *hash = hash.wrapping_mul(0x100000001b3);
    }
}

/// Runs one episode of up to 12 heuristic grasps and hashes every observation and outcome.
fn episode_hash(seed: u64) -> u64 {
    use rand::SeedableRng;
    let mut env = BinPickingEnv::new(SimConfig::default()).unwrap();
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let mut h = 0xcbf29ce484222325u64;
    env.reset(seed).unwrap();
    for _ in 0..12 {
        let obs = env.observe();
        for v in &obs.heightmap.data {
            fnv(&mut h, &v.to_bits().to_le_bytes());
        }
        fnv(&mut h, &obs.rgb.data.concat());
        let Some(a) = Heuristic::default().choose(obs, env.config(), &mut rng) else { break };
        let out = env.step(a).unwrap();
        fnv(&mut h, &[out.report.success as u8, out.report.collision as u8]);
        fnv(&mut h, &out.report.reached_z.to_bits().to_le_bytes());
        fnv(&mut h, &(out.report.steps as u64).to_le_bytes());
        if env.done().is_some() {
            break;
        }
    }
    h
}

/// Helper run in a child process by `same_seed_same_episode_across_processes` (ignored in
/// the suite's own run: on its own it checks nothing).
#[test]
#[ignore = "a helper that same_seed_same_episode_across_processes runs in a child process"]
fn determinism_child() {
    if std::env::var("SYMGRASP_DETERMINISM_CHILD").is_ok() {
        println!("EPISODE_HASH={:016x}", episode_hash(42));
    }
}

#[test]
fn same_seed_same_episode_across_processes() {
    let here = format!("{:016x}", episode_hash(42));
    assert_eq!(here, format!("{:016x}", episode_hash(42)), "in-process repeat differs");
    assert_ne!(here, format!("{:016x}", episode_hash(43)), "another seed should give another episode");
    let exe = std::env::current_exe().unwrap();
    for _ in 0..2 {
        let out = std::process::Command::new(&exe)
            .args(["determinism_child", "--exact", "--ignored", "--nocapture", "--test-threads=1"])
            .env("SYMGRASP_DETERMINISM_CHILD", "1")
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&out.stdout);
        let child = text.split("EPISODE_HASH=").nth(1).map(|t| t.chars().take(16).collect::<String>()).unwrap_or_else(|| panic!("no hash in child output: {text}"));
        assert_eq!(child.as_str(), here, "a separate process gave a different episode");
    }
}

/// `preview` tries a grasp on a copy of the scene: it reports exactly what `step` then does
/// (the copy carries every piece of physics state, contact warm starts included), and the
/// scene it was asked about stays as it was. Heuristic grasps and grasps at an empty corner
/// of the action region, several episodes deep.
#[test]
fn preview_predicts_step_and_leaves_the_scene_alone() {
    use rand::SeedableRng;
    let mut env = BinPickingEnv::new(SimConfig::default()).unwrap();
    let mut rng = rand::rngs::StdRng::seed_from_u64(5);
    env.reset(5).unwrap();
    let (mut successes, mut failures) = (0, 0);
    for k in 0..10 {
        let before = env.observe().heightmap.data.clone();
        let a = match Heuristic::default().choose(env.observe(), env.config(), &mut rng) {
            Some(a) if k % 3 != 2 => a,
            _ => sim::GraspAction { row: 20.0, col: 20.0, theta: 0.3 },
        };
        let seen = env.preview(a).unwrap();
        assert_eq!(env.observe().heightmap.data, before, "preview changed the observation");
        let again = env.preview(a).unwrap();
        let out = env.step(a).unwrap();
        for r in [&seen, &again] {
            assert_eq!((r.success, r.blocked, r.closed_empty, r.steps), (out.report.success, out.report.blocked, out.report.closed_empty, out.report.steps));
            assert_eq!(r.reached_z.to_bits(), out.report.reached_z.to_bits(), "grasp {k}: preview reached another height");
        }
        if out.report.success { successes += 1 } else { failures += 1 }
        if env.done().is_some() {
            assert!(env.preview(a).is_err(), "a finished episode has nothing to preview");
            break;
        }
    }
    assert!(successes > 0 && failures > 0, "the test should see both outcomes: {successes} / {failures}");
}

/// The lookahead grasper empties procedural trays: its previews are exact, and with 16
/// candidates per attempt it lifts something at nearly every attempt (the heuristic alone
/// reads ~0.98 on its own attempts here, and stops at objects it finds no fit for).
#[test]
fn oracle_empties_procedural_trays_with_exact_previews() {
    let mut env = BinPickingEnv::new(SimConfig::default()).unwrap();
    let oracle = sim::Oracle { candidates: 16, ..sim::Oracle::default() };
    let run = oracle.run(&mut env, 2, 11).unwrap();
    assert_eq!(run.episodes, 2);
    assert_eq!(run.preview_mismatches, 0);
    assert!(run.success_rate() >= 0.9, "oracle success {:.3} over {} attempts", run.success_rate(), run.attempts);
    assert_eq!(run.trays_emptied, 2, "{run:?}");
    let by_left: usize = run.by_objects_left.iter().map(|s| s.attempts).sum();
    assert_eq!(by_left, run.attempts);
}

/// Judging each candidate by two exact previews changes nothing but the preview count: a
/// preview leaves the scene as it was, and without jitter the second one says what the first
/// did, so the same candidates are executed with the same outcomes.
#[test]
fn oracle_judging_twice_without_jitter_changes_only_the_preview_count() {
    let mut env = BinPickingEnv::new(SimConfig::default()).unwrap();
    let once = sim::Oracle { candidates: 8, ..sim::Oracle::default() }.run(&mut env, 1, 5).unwrap();
    let twice = sim::Oracle { candidates: 8, judge: 2, ..sim::Oracle::default() }.run(&mut env, 1, 5).unwrap();
    assert_eq!((once.attempts, once.successes), (twice.attempts, twice.successes));
    assert_eq!(twice.previews, 2 * once.previews);
    assert_eq!(twice.preview_mismatches, 0);
    assert!((twice.judged_successes - once.judged_successes).abs() < 1e-9);
}

/// A jitter moves a grasp within its bounds, keeps it on the image, and is the identity (with
/// no draw from the generator) when it is zero.
#[test]
fn jitter_stays_within_its_bounds_and_on_the_image() {
    use rand::{Rng, SeedableRng};
    let mut rng = rand::rngs::StdRng::seed_from_u64(3);
    let a = sim::GraspAction { row: 0.2, col: 60.0, theta: 1.0 };
    let j = sim::Jitter { px: 0.5, deg: 2.0 };
    let (mut moved_row, mut moved_theta) = (false, false);
    for _ in 0..200 {
        let b = j.apply(a, 128, &mut rng);
        assert!(b.row >= 0.0 && b.row <= 0.7 + 1e-6, "row {}", b.row);
        assert!((b.col - a.col).abs() <= 0.5 + 1e-6, "col {}", b.col);
        assert!((b.theta - a.theta).abs() <= 2f32.to_radians() + 1e-6, "theta {}", b.theta);
        moved_row |= (b.row - a.row).abs() > 0.1;
        moved_theta |= (b.theta - a.theta).abs() > 1f32.to_radians();
    }
    assert!(moved_row && moved_theta, "the draws should spread over the bounds");
    let mut r1 = rand::rngs::StdRng::seed_from_u64(9);
    let mut r2 = r1.clone();
    assert_eq!(sim::Jitter::default().apply(a, 128, &mut r1), a);
    assert_eq!(r1.random::<u64>(), r2.random::<u64>(), "no jitter draws nothing");
}
