//! `symgrasp sim …`: render a scene, run the scripted grasper.

use anyhow::{Context, Result};
use clap::Args;
use std::path::{Path, PathBuf};

use sim::heuristic::{median, run_heuristic};
use sim::{BinPickingEnv, GraspEnv, Heuristic, Oracle, SimConfig};

use crate::images::{colorize, id_colors, write_rgb};

#[derive(Args, Clone, Debug)]
pub struct SceneArgs {
    /// episode seed
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[command(flatten)]
    pub world: WorldArgs,
}

/// Which objects and simulator settings.
#[derive(Args, Clone, Debug)]
pub struct WorldArgs {
    /// folder of *.obj meshes (default: built-in procedural objects)
    #[arg(long)]
    pub objects: Option<PathBuf>,
    /// TOML file overriding simulator settings (any field of the sim config)
    #[arg(long)]
    pub sim_config: Option<PathBuf>,
}

#[derive(Args, Debug)]
pub struct RenderArgs {
    #[command(flatten)]
    pub scene: SceneArgs,
    /// output folder for heightmap.png, rgb.png, ids.png and mask.png
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Args, Debug)]
pub struct HeuristicArgs {
    #[command(flatten)]
    pub scene: SceneArgs,
    #[arg(long, default_value_t = 200)]
    pub attempts: usize,
    #[arg(long)]
    pub json: bool,
}

#[derive(Args, Debug)]
pub struct OracleArgs {
    /// the first episode's seed (episodes seed, seed+1, …)
    #[command(flatten)]
    pub scene: SceneArgs,
    /// whole episodes to run
    #[arg(long, default_value_t = 20)]
    pub episodes: usize,
    /// candidate grasps previewed per attempt at most
    #[arg(long, default_value_t = 32)]
    pub candidates: usize,
    /// yaws of the random candidates (iπ/angles; the learner's q2 has 8)
    #[arg(long, default_value_t = 8)]
    pub angles: usize,
    /// previews and the executed grasp land up to ±this many pixels off the candidate along
    /// each axis (uniform; 0.5 is the pixel the learner sees)
    #[arg(long, default_value_t = 0.0)]
    pub jitter_px: f32,
    /// … and turned by up to ±this many degrees (uniform)
    #[arg(long, default_value_t = 0.0)]
    pub jitter_deg: f32,
    /// previews per candidate, each at its own jitter; the first candidate that lifts
    /// something in all of them, else the best, is executed
    #[arg(long, default_value_t = 1)]
    pub judge: usize,
    #[arg(long)]
    pub json: bool,
}

/// The simulator config from the defaults, an optional TOML file and the --objects flag.
pub fn load_sim_config(args: &WorldArgs) -> Result<SimConfig> {
    let mut cfg = match &args.sim_config {
        Some(p) => {
            let text = std::fs::read_to_string(p).with_context(|| format!("cannot read {}", p.display()))?;
            toml::from_str(&text).with_context(|| format!("{}: not a valid simulator config", p.display()))?
        }
        None => SimConfig::default(),
    };
    if let Some(d) = &args.objects {
        anyhow::ensure!(d.is_dir(), "--objects {}: not a folder", d.display());
        cfg = cfg.with_objects(Some(d.clone()));
    }
    cfg.validate()?;
    Ok(cfg)
}

/// Builds the environment and reports meshes that were skipped.
pub fn make_env(args: &SceneArgs) -> Result<BinPickingEnv> {
    let env = BinPickingEnv::new(load_sim_config(&args.world)?)?;
    for e in &env.skipped_meshes {
        eprintln!("warning: skipped {e}");
    }
    Ok(env)
}

pub fn render(args: &RenderArgs) -> Result<()> {
    let mut env = make_env(&args.scene)?;
    let info = env.reset(args.scene.seed)?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("cannot create {}", args.out.display()))?;
    let obs = env.observe();
    let max_h = obs.heightmap.data.iter().copied().fold(0.0f32, f32::max).max(0.01);
    let out = |name: &str| -> PathBuf { Path::new(&args.out).join(name) };
    write_rgb(&out("heightmap.png"), &colorize(&obs.heightmap, max_h))?;
    write_rgb(&out("rgb.png"), &obs.rgb)?;
    write_rgb(&out("ids.png"), &id_colors(&obs.ids))?;
    let mask = env.action_mask();
    let mask_img = sim::Grid {
        rows: mask.rows,
        cols: mask.cols,
        data: mask.data.iter().map(|&m| if m { [255u8; 3] } else { [0u8; 3] }).collect(),
    };
    write_rgb(&out("mask.png"), &mask_img)?;
    println!(
        "seed {}: {} objects ({} fell out), settled {}, reset {:.1} ms; max height {:.3} m; wrote heightmap.png rgb.png ids.png mask.png to {}",
        args.scene.seed,
        info.objects,
        info.removed_outside,
        info.settled,
        info.wall_ms,
        max_h,
        args.out.display()
    );
    Ok(())
}

pub fn heuristic(args: &HeuristicArgs) -> Result<()> {
    anyhow::ensure!(args.attempts >= 1, "--attempts must be at least 1");
    let mut env = make_env(&args.scene)?;
    let run = run_heuristic(&mut env, &Heuristic::default(), args.attempts, args.scene.seed)?;
    if args.json {
        let j = serde_json::json!({
            "attempts": run.attempts,
            "success_rate": run.success_rate(),
            "median_ms_per_attempt": median(&run.attempt_cpu_ms),
            "median_wall_ms_per_attempt": median(&run.attempt_wall_ms),
            "resets": run.resets,
            "median_reset_ms": median(&run.reset_cpu_ms),
            "median_reset_wall_ms": median(&run.reset_wall_ms),
            "median_steps_per_attempt": median(&run.attempt_steps),
            "median_steps_per_reset": median(&run.reset_steps),
            "resets_settled": run.reset_settled,
            "episode_ends": run.episode_ends,
            "failed_closed_empty": run.failed_closed_empty,
            "failed_blocked": run.failed_blocked,
            "collision_rate": run.collisions as f64 / run.attempts.max(1) as f64,
            "per_object": run.per_object.iter().map(|(k, s, n)| serde_json::json!({"object": k, "successes": s, "attempts": n})).collect::<Vec<_>>(),
        });
        println!("{j}");
    } else {
        println!(
            "{} attempts, success {:.1} %, {} resets; CPU ms per attempt median {:.1} (wall {:.1}); reset median {:.1} ms CPU",
            run.attempts,
            100.0 * run.success_rate(),
            run.resets,
            median(&run.attempt_cpu_ms),
            median(&run.attempt_wall_ms),
            median(&run.reset_cpu_ms)
        );
        for (k, s, n) in &run.per_object {
            println!("  {k:<16} {s:>4} / {n:<4}");
        }
    }
    Ok(())
}

pub fn oracle(args: &OracleArgs) -> Result<()> {
    anyhow::ensure!(args.episodes >= 1, "--episodes must be at least 1");
    anyhow::ensure!(args.candidates >= 1, "--candidates must be at least 1");
    anyhow::ensure!(args.angles >= 1, "--angles must be at least 1");
    anyhow::ensure!(args.judge >= 1, "--judge must be at least 1");
    for (name, v) in [("--jitter-px", args.jitter_px), ("--jitter-deg", args.jitter_deg)] {
        anyhow::ensure!(v.is_finite() && v >= 0.0, "{name} must be a finite number ≥ 0, got {v}");
    }
    anyhow::ensure!(args.jitter_px <= 4.0, "--jitter-px {} is more than 4 pixels: that is another grasp, not the same one", args.jitter_px);
    let mut env = make_env(&args.scene)?;
    let jitter = sim::Jitter { px: args.jitter_px, deg: args.jitter_deg };
    let oracle = Oracle { candidates: args.candidates, angles: args.angles, jitter, judge: args.judge, ..Oracle::default() };
    let t0 = std::time::Instant::now();
    let run = oracle.run(&mut env, args.episodes, args.scene.seed)?;
    let wall_s = t0.elapsed().as_secs_f64();
    if args.json {
        let mut j = serde_json::to_value(&run)?;
        j["success_rate"] = serde_json::json!(run.success_rate());
        j["judged_rate"] = serde_json::json!(run.judged_rate());
        j["jitter"] = serde_json::to_value(jitter)?;
        j["judge"] = serde_json::json!(args.judge);
        j["wall_s"] = serde_json::json!(wall_s);
        println!("{j}");
    } else {
        println!(
            "{} episodes, {} attempts: success {:.1} % (previews expected {:.1} %), {} trays emptied, {:.1} previews per attempt, {} preview mismatches, {:.0} s",
            run.episodes,
            run.attempts,
            100.0 * run.success_rate(),
            100.0 * run.judged_rate(),
            run.trays_emptied,
            run.previews as f64 / run.attempts.max(1) as f64,
            run.preview_mismatches,
            wall_s
        );
        for s in &run.by_objects_left {
            println!(
                "  {:2} left: {:3} / {:3} = {:.3}  (no preview of up to {} candidates lifted anything: {})",
                s.objects_left,
                s.successes,
                s.attempts,
                s.successes as f64 / s.attempts.max(1) as f64,
                args.candidates,
                s.none_found
            );
        }
    }
    Ok(())
}
