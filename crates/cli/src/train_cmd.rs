//! `symgrasp train`, `symgrasp eval`, `symgrasp bench train`.

use anyhow::{bail, Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use learner::summary::{append_eval_record, EvalRecord};
use learner::train::{checkpoint_dir, checkpoint_grasps, evaluate, model_paths, stream, EvalProtocol, RunConfig, Trainer};
use learner::{Agent, EquiNet, LearnerConfig};
use learner::config::Ensemble;
use sim::heuristic::median;
use std::path::{Path, PathBuf};
use tch::Device;

use crate::curve::write_curve;
use crate::sim_cmd::{load_sim_config, WorldArgs};

fn device(name: &str) -> Result<Device> {
    Ok(match name {
        "cpu" => Device::Cpu,
        "cuda" => {
            if !tch::Cuda::is_available() {
                bail!("--device cuda: no CUDA device is available");
            }
            Device::Cuda(0)
        }
        "auto" => Device::cuda_if_available(),
        other => bail!("--device must be cpu, cuda or auto, got {other:?}"),
    })
}

#[derive(Args, Debug)]
pub struct TrainArgs {
    /// network and agent preset: fast (default), lite (fast at a quarter of the paper's fields, for CPUs without bf16) or paper
    #[arg(long, default_value = "fast")]
    pub preset: String,
    /// TOML file overriding learner settings (fields of the preset)
    #[arg(long)]
    pub learner_config: Option<PathBuf>,
    #[arg(long, default_value_t = 1500)]
    pub grasps: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// run folder to create (default: runs/<preset>-seed<S>-<unix time>)
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// continue the run in this folder from its last checkpoint
    #[arg(long, conflicts_with_all = ["out", "preset", "learner_config"])]
    pub resume: Option<PathBuf>,
    /// test grasps per evaluation point (the paper's protocol: 1000)
    #[arg(long, default_value_t = 200)]
    pub eval_grasps: usize,
    #[arg(long, default_value_t = 150)]
    pub eval_every: usize,
    #[arg(long, default_value = "auto")]
    pub device: String,
    #[arg(long)]
    pub no_progress: bool,
    #[command(flatten)]
    pub world: WorldArgs,
}

pub fn learner_config(preset: &str, file: Option<&Path>) -> Result<LearnerConfig> {
    let base = LearnerConfig::preset(preset)?;
    let Some(p) = file else { return Ok(base) };
    let text = std::fs::read_to_string(p).with_context(|| format!("cannot read {}", p.display()))?;
    base.with_overrides(&text).with_context(|| p.display().to_string())
}

fn progress(total: usize, done: usize, hidden: bool) -> ProgressBar {
    let pb = if hidden { ProgressBar::hidden() } else { ProgressBar::new(total as u64) };
    pb.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} grasps  {msg}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    pb.set_position(done as u64);
    pb
}

pub fn train(args: &TrainArgs) -> Result<()> {
    let dev = device(&args.device)?;
    let mut trainer = if let Some(run) = &args.resume {
        Trainer::resume(run, dev)?
    } else {
        let out = args.out.clone().unwrap_or_else(|| {
            let t = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
            PathBuf::from(format!("runs/{}-seed{}-{t}", args.preset, args.seed))
        });
        let mut learner = learner_config(&args.preset, args.learner_config.as_deref())?;
        learner.train.grasps = args.grasps;
        learner.train.seed = args.seed;
        learner.train.eval_grasps = args.eval_grasps;
        learner.train.eval_every = args.eval_every;
        let sim = load_sim_config(&args.world)?;
        Trainer::create(&out, RunConfig { learner, sim }, dev)?
    };
    let cfg = trainer.cfg.learner.train.clone();
    let run = trainer.run.clone();
    eprintln!(
        "run {}: preset {}, {} grasps, seed {}, q1 {} / q2 {} parameters, device {:?}, {:?} convolutions",
        run.display(),
        trainer.cfg.learner.preset,
        cfg.grasps,
        cfg.seed,
        trainer.agent.q1.num_params(),
        trainer.agent.q2.num_params(),
        dev,
        trainer.cfg.learner.precision
    );
    let title = format!("{} preset, seed {}", trainer.cfg.learner.preset, cfg.seed);
    if trainer.grasps_done() == 0 && trainer.evals().is_empty() {
        let p = trainer.evaluate(cfg.eval_grasps)?;
        eprintln!("grasps 0 (untrained): test success {:.3}", p.test_success);
        write_curve(&run.join("curve.png"), &title, trainer.evals())?;
    }
    let pb = progress(cfg.grasps, trainer.grasps_done(), args.no_progress);
    while trainer.grasps_done() < cfg.grasps {
        let log = trainer.step()?;
        let done = trainer.grasps_done();
        pb.set_position(done as u64);
        pb.set_message(format!("train success (last 150) {:.2}  {:.0} ms/grasp", trainer.recent_success(150), log.total_ms));
        if done % cfg.eval_every == 0 || done == cfg.grasps {
            let p = trainer.evaluate(cfg.eval_grasps)?;
            let line = format!(
                "grasps {done}: test success {:.3}, train success (last 150) {:.3}, {:.0} s",
                p.test_success, p.train_success_last150, p.wall_s
            );
            if pb.is_hidden() {
                eprintln!("{line}");
            } else {
                pb.println(line);
            }
            write_curve(&run.join("curve.png"), &title, trainer.evals())?;
        }
        if done % cfg.checkpoint_every == 0 || done == cfg.grasps {
            trainer.checkpoint()?;
        }
    }
    pb.finish_and_clear();
    let last = trainer.evals().last().cloned();
    if let Some(p) = last {
        println!(
            "{}",
            serde_json::json!({"run": run.display().to_string(), "grasps": p.grasps, "test_success": p.test_success,
                "train_success_last150": p.train_success_last150, "wall_s": p.wall_s,
                "curve": run.join("curve.png").display().to_string()})
        );
    }
    Ok(())
}

#[derive(Args, Debug)]
pub struct EvalArgs {
    /// a run folder
    #[arg(long)]
    pub run: PathBuf,
    #[arg(long, default_value_t = 200)]
    pub grasps: usize,
    /// evaluation seed (episodes and draws)
    #[arg(long, default_value_t = 1000)]
    pub seed: u64,
    /// weights to use: "latest" (the checkpoint) or a grasp count with saved models
    #[arg(long, default_value = "latest")]
    pub weights: String,
    /// evaluation-time adaptation: SGD steps after each failure (weights restored after a success)
    #[arg(long, default_value_t = 0)]
    pub adapt_steps: usize,
    /// the paper's real-robot test: raise the temperature by this much after each failure,
    /// back to τ_test after a success (the paper used τ_train = 0.01; 0 = off)
    #[arg(long, default_value_t = 0.0)]
    pub tau_raise: f64,
    /// not the paper's: leave the pixels within R (in row and column) of each grasp that failed
    /// since the episode's last success out of the next choices (0 = off)
    #[arg(long, value_name = "R", default_value_t = 0)]
    pub avoid_repeats: usize,
    /// pixels q2 rates per choice (`agent.rerank_pixels`; default: the run's setting; 0 or 1:
    /// the paper's sequential choice)
    #[arg(long)]
    pub rerank: Option<usize>,
    /// choose with the symmetry ensemble (`agent.ensemble`: q1 over its pooling phases, q2
    /// over the crop's mirror) or not (`--ensemble false`); default: the run's setting
    #[arg(long, num_args = 0..=1, default_missing_value = "true")]
    pub ensemble: Option<bool>,
    /// also rate the half-step angles (2k + 1)π/16 between q2's 8 and choose among all 16
    /// (`agent.test_half_angles`), or not (`--half-angles false`); default: the run's setting
    #[arg(long, num_args = 0..=1, default_missing_value = "true")]
    pub half_angles: Option<bool>,
    /// rate each pixel by q1's mean over the K × K window around it (`agent.test_q1_smooth`,
    /// K odd; 1: q1 itself); default: the run's setting
    #[arg(long, value_name = "K")]
    pub q1_smooth: Option<usize>,
    /// rate each angle by (1 − 2W) q2 + W × its two neighbours' (`agent.test_q2_smooth`,
    /// W in [0, 0.5); 0: q2 itself); default: the run's setting
    #[arg(long, value_name = "W")]
    pub q2_smooth: Option<f64>,
    /// folder of *.obj meshes (default: the run's own objects)
    #[arg(long)]
    pub objects: Option<PathBuf>,
    #[arg(long, default_value = "auto")]
    pub device: String,
    #[arg(long)]
    pub json: bool,
}

pub fn eval(args: &EvalArgs) -> Result<()> {
    anyhow::ensure!(args.grasps >= 1, "--grasps must be at least 1");
    anyhow::ensure!(args.tau_raise >= 0.0 && args.tau_raise.is_finite(), "--tau-raise must be a finite number ≥ 0");
    let cfg_path = args.run.join("config.toml");
    let text = std::fs::read_to_string(&cfg_path).with_context(|| format!("{}: not a run folder", args.run.display()))?;
    let mut cfg = RunConfig::from_toml(&text).map_err(|e| anyhow::anyhow!("{}: invalid: {e}", cfg_path.display()))?;
    if let Some(d) = &args.objects {
        anyhow::ensure!(d.is_dir(), "--objects {}: not a folder", d.display());
        cfg.sim = cfg.sim.with_objects(Some(d.clone()));
    }
    if let Some(k) = args.rerank {
        cfg.learner.agent.rerank_pixels = k;
    }
    if let Some(on) = args.ensemble {
        cfg.learner.agent.ensemble = Ensemble::from_switch(on);
    }
    if let Some(on) = args.half_angles {
        cfg.learner.agent.test_half_angles = on;
    }
    if let Some(k) = args.q1_smooth {
        cfg.learner.agent.test_q1_smooth = k;
    }
    if let Some(w) = args.q2_smooth {
        cfg.learner.agent.test_q2_smooth = w;
    }
    anyhow::ensure!(
        !(cfg.learner.agent.test_half_angles && args.adapt_steps > 0),
        "--adapt-steps needs q2's own 8 angles (adaptation trains on the executed one): use it with --half-angles false"
    );
    let view = cfg.sim.view;
    // A window as wide as the heightmap leaves nothing, so the rule would silently be off.
    anyhow::ensure!(
        args.avoid_repeats < view.pixels,
        "--avoid-repeats {} must be below the run's heightmap side, {} pixels (0 = off)",
        args.avoid_repeats,
        view.pixels
    );
    let mut agent = Agent::new(&cfg.learner, view.pixels, view.action_border, device(&args.device)?)?.with_sim_rules(&cfg.sim)?;
    let (weights, p1, p2) = if args.weights == "latest" {
        let ck = checkpoint_dir(&args.run);
        (checkpoint_grasps(&args.run)?, ck.join("q1.safetensors"), ck.join("q2.safetensors"))
    } else {
        let g: usize = args.weights.parse().context("--weights must be 'latest' or a grasp count")?;
        let (q1, q2) = model_paths(&args.run.join("models"), g);
        (g, q1, q2)
    };
    agent.q1.load(&p1)?;
    agent.q2.load(&p2)?;
    // Adaptation steps continue at the rate and k of L1'' the schedules had reached with these weights.
    agent.use_schedules_at(weights);
    let mut env = sim::BinPickingEnv::new(cfg.sim.clone())?;
    let mut rng = stream(args.seed, 99, 0);
    let protocol = EvalProtocol { tau: cfg.learner.agent.test_tau, adapt_steps: args.adapt_steps, tau_raise: args.tau_raise, avoid_repeats: args.avoid_repeats };
    let out = evaluate(&mut agent, &mut env, args.grasps, args.seed, &protocol, &mut rng)?;
    // Kept with the run, so that `symgrasp summary` can average it over seeds later; a run
    // folder that cannot be written to still gets its result printed.
    let record = EvalRecord {
        weights,
        grasps: args.grasps,
        seed: args.seed,
        adapt_steps: args.adapt_steps,
        tau_raise: args.tau_raise,
        avoid_repeats: args.avoid_repeats,
        rerank: args.rerank.map(|k| k.max(1)),
        ensemble: args.ensemble,
        half_angles: args.half_angles,
        q1_smooth: args.q1_smooth,
        q2_smooth: args.q2_smooth,
        objects: args.objects.as_ref().map(|d| d.canonicalize().unwrap_or_else(|_| d.clone()).display().to_string()),
        success_rate: out.success_rate,
        mean_reward: out.mean_reward,
        repeated_failures: out.repeated_failures,
        last_object_attempts: Some(out.last_object_attempts),
        last_object_success: out.last_object_success(),
    };
    if let Err(e) = append_eval_record(&args.run, &record) {
        eprintln!("warning: the result was not recorded: {e}");
    }
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "grasps": args.grasps,
                "success_rate": out.success_rate,
                "mean_reward": out.mean_reward,
                "repeated_failures": out.repeated_failures,
                "last_object_attempts": out.last_object_attempts,
                "last_object_success": out.last_object_success(),
                "adapt_sgd_steps": out.adapt_sgd_steps,
                "objects": out.objects,
            })
        );
    } else {
        println!(
            "{} grasps: success rate {:.3} (mean reward {:.3}); {:.0} % of the failures re-tried the failed spot just before",
            args.grasps,
            out.success_rate,
            out.mean_reward,
            100.0 * out.repeated_failures
        );
        match out.last_object_success() {
            Some(r) => println!("{} grasps with one object left: success rate {r:.3}", out.last_object_attempts),
            None => println!("no grasp with one object left"),
        }
        if args.adapt_steps > 0 {
            println!("adaptation: {} SGD steps over the failures, undone at the end", out.adapt_sgd_steps);
        }
        // The objects that cost the most, where a researcher looks first.
        for t in out.objects.iter().filter(|t| t.attempts > t.successes).take(5) {
            println!(
                "  {}: {} of {} attempts failed ({} of {} alone in the tray)",
                t.name,
                t.attempts - t.successes,
                t.attempts,
                t.alone_attempts - t.alone_successes,
                t.alone_attempts
            );
        }
    }
    Ok(())
}

#[derive(Args, Debug)]
pub struct BenchTrainArgs {
    #[arg(long, default_value = "fast")]
    pub preset: String,
    /// TOML file overriding learner settings of the preset (as for `train`)
    #[arg(long)]
    pub learner_config: Option<PathBuf>,
    /// grasps timed (after the warm-up)
    #[arg(long, default_value_t = 20)]
    pub grasps: usize,
    #[arg(long, default_value_t = 3)]
    pub warmup: usize,
    /// time the grasps with the rates and L1'' pixels that training uses from this grasp on
    /// (the learner's schedules; f32 `fast` hands L1'' over from 10 to 3 pixels at 150)
    #[arg(long, default_value_t = 0)]
    pub at_grasp: usize,
    #[arg(long, default_value = "auto")]
    pub device: String,
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub world: WorldArgs,
}

pub fn bench_train(args: &BenchTrainArgs, threads: usize) -> Result<()> {
    if args.grasps == 0 {
        bail!("bench train: --grasps must be ≥ 1 (the grasps timed after the warm-up)");
    }
    let mut learner = learner_config(&args.preset, args.learner_config.as_deref())?;
    learner.agent = learner.agent.schedules_from(args.at_grasp);
    // Learning from the first grasp, so every timed grasp has its SGD step.
    learner.agent.random_grasps = 0;
    learner.agent.training_offset = 0;
    let sim = load_sim_config(&args.world)?;
    let dir = std::env::temp_dir().join(format!("symgrasp-bench-train-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut t = Trainer::create(&dir, RunConfig { learner, sim }, device(&args.device)?)?;
    let (mut sim_ms, mut sel, mut sgd, mut tot) = (vec![], vec![], vec![], vec![]);
    for i in 0..args.warmup + args.grasps {
        let log = t.step()?;
        if i >= args.warmup {
            sim_ms.push(log.sim_ms);
            sel.push(log.select_ms);
            sgd.push(log.sgd_ms);
            tot.push(log.total_ms);
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
    let j = serde_json::json!({
        "preset": args.preset, "grasps": args.grasps, "threads": threads, "at_grasp": args.at_grasp,
        "l1_pixels": t.agent.l1b_pixels(),
        "sim_ms": median(&sim_ms), "select_ms": median(&sel), "sgd_ms": median(&sgd), "total_ms": median(&tot),
        "q1_params": t.agent.q1.num_params(), "q2_params": t.agent.q2.num_params(),
        "precision": t.cfg.learner.precision,
    });
    if args.json {
        println!("{j}");
    } else {
        println!("{}", serde_json::to_string_pretty(&j)?);
    }
    Ok(())
}
