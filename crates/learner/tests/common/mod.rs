//! Shared by the learner's test files.

// Each test file uses only some of these helpers.
#![allow(dead_code)]

use learner::train::{RunConfig, Trainer};
use learner::{EquiNet, LearnerConfig, Q1Config, Q2Config};
use sim::SimConfig;
use std::path::PathBuf;

/// libtorch's generator is global and the tests of one file run in parallel threads: a test
/// that seeds it holds this lock over the seed and the draws it needs repeatable, and so does
/// every test whose draws could fall between them.
pub fn torch_rng() -> std::sync::MutexGuard<'static, ()> {
    static TORCH_RNG: std::sync::Mutex<()> = std::sync::Mutex::new(());
    TORCH_RNG.lock().unwrap_or_else(|e| e.into_inner())
}

/// A training run small enough for a test: one-field networks, 6 objects, seed 5.
pub fn tiny_run(grasps: usize) -> RunConfig {
    let mut l = LearnerConfig::fast();
    l.q1 = Q1Config { rotations: 4, flip: true, fields: vec![1, 1, 1, 1], kernel: 3, head_channels: 0 };
    l.q2 = Q2Config { rotations: 16, fields: vec![1, 1], first_kernel: 5, block_kernel: 3, crop: 32, primitives: 1, aux_outputs: 0 };
    l.agent.random_grasps = 3;
    l.agent.training_offset = 3;
    l.agent.boltzmann_pixels = 2;
    l.train.grasps = grasps;
    l.train.seed = 5;
    let mut s = SimConfig::default();
    s.objects.count = 6;
    RunConfig { learner: l, sim: s }
}

pub fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("symgrasp-train-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// Every variable of a network, in parameter-name order.
fn sorted_values(vs: &tch::nn::VarStore) -> Vec<f32> {
    let v = vs.variables();
    let mut names: Vec<_> = v.keys().cloned().collect();
    names.sort();
    names.iter().flat_map(|n| Vec::<f32>::try_from(&v[n].flatten(0, -1)).unwrap()).collect()
}

/// Every q1 weight, in parameter-name order.
pub fn q1_weights(t: &Trainer) -> Vec<f32> {
    sorted_values(t.agent.q1.var_store())
}

/// Everything an SGD step reads and writes: q1's and q2's weights in parameter-name order,
/// then both optimisers' moments and step counts.
pub fn agent_state(a: &learner::Agent) -> Vec<f32> {
    let mut out = sorted_values(a.q1.var_store());
    out.extend(sorted_values(a.q2.var_store()));
    for opt in [&a.opt1, &a.opt2] {
        let (moments, step) = opt.snapshot();
        for (m, v) in &moments {
            out.extend(Vec::<f32>::try_from(&m.flatten(0, -1)).unwrap());
            out.extend(Vec::<f32>::try_from(&v.flatten(0, -1)).unwrap());
        }
        out.push(step as f32);
    }
    out
}
