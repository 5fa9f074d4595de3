//! Development probe: weight averaging. The element-wise mean of several saved q1 (or q2)
//! files of one run, as stochastic weight averaging takes it over checkpoints of one training
//! trajectory, saved as an ordinary weights file (with its own filter probes) that `symgrasp
//! eval` can score in place of a checkpoint. Why: two trajectories that share their first 450
//! grasps test up to 0.08 apart 150 grasps later (docs/experiments.md, stop 59), so a single
//! checkpoint carries luck that a mean over nearby checkpoints may average out.
//!
//! cargo run --release -p symgrasp-learner --example average -- RUN/config.toml q1|q2 OUT IN1 IN2 [IN…]
//! (the files must come from networks of that run's configuration; the mean is taken in f64)
mod common;
use common::*;
use learner::networks::{copy_vars, paste_vars, EquiNet};
use std::path::Path;
use tch::{Kind, Tensor};

/// Loads each file into `net`, averages the variables and saves the mean to `out`.
fn average<N: EquiNet>(net: &mut N, files: &[String], out: &Path) -> Res<()> {
    let mut sum: Vec<(String, Tensor)> = Vec::new();
    for f in files {
        net.load(Path::new(f))?;
        let vars = copy_vars(net.var_store());
        if sum.is_empty() {
            sum = vars.into_iter().map(|(n, t)| (n, t.to_kind(Kind::Double))).collect();
        } else {
            for ((_, acc), (_, t)) in sum.iter_mut().zip(&vars) {
                *acc = &*acc + t.to_kind(Kind::Double);
            }
        }
    }
    let n = files.len() as f64;
    let mean: Vec<(String, Tensor)> = sum.into_iter().map(|(name, acc)| (name, (acc / n).to_kind(Kind::Float))).collect();
    paste_vars(net.var_store(), &mean);
    // The expanded filters are cached per layer; the new coefficients need them rebuilt.
    net.convs().iter().for_each(|c| c.invalidate());
    net.save(out)?;
    Ok(())
}

fn main() -> Res<()> {
    let a: Vec<String> = std::env::args().collect();
    if a.len() < 6 || (a[2] != "q1" && a[2] != "q2") {
        return Err("usage: average RUN/config.toml q1|q2 OUT IN1 IN2 [IN…]".into());
    }
    let cfg = learner_config(Some(&a[1]))?;
    tch::set_num_threads(1);
    let mut agent = learner::Agent::new(&cfg, 128, 16, tch::Device::Cpu)?;
    let (out, files) = (Path::new(&a[3]), &a[4..]);
    if a[2] == "q1" {
        average(&mut agent.q1, files, out)
    } else {
        average(&mut agent.q2, files, out)
    }
}
