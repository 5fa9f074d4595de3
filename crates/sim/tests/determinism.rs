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

/// Helper run in a child process by `same_seed_same_episode_across_processes`.
#[test]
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
            .args(["determinism_child", "--exact", "--nocapture", "--test-threads=1"])
            .env("SYMGRASP_DETERMINISM_CHILD", "1")
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&out.stdout);
        let child = text.split("EPISODE_HASH=").nth(1).map(|t| t.chars().take(16).collect::<String>()).unwrap_or_else(|| panic!("no hash in child output: {text}"));
        assert_eq!(child.as_str(), here, "a separate process gave a different episode");
    }
}
