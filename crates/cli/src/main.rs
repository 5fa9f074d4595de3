//! `symgrasp`: the command-line front end. Libraries compute; this binary owns all I/O.

mod bench_equi;
mod equi_check;
mod curve;
mod images;
mod sim_cmd;
mod summary_cmd;
mod train_cmd;

use anyhow::Result;
use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "symgrasp", version, about = "Equivariant robot grasp learning (SymGrasp) on libtorch")]
struct Cli {
    /// libtorch intra-op threads (default: SYMGRASP_THREADS, else the number of cores)
    #[arg(long, global = true)]
    threads: Option<usize>,
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Equivariant-network library
    Equi {
        #[command(subcommand)]
        cmd: EquiCmd,
    },
    /// Bin-picking simulator
    Sim {
        #[command(subcommand)]
        cmd: SimCmd,
    },
    /// Train the SymGrasp agent (or continue a run with --resume)
    Train(train_cmd::TrainArgs),
    /// Evaluate a run's networks on test episodes (the result is also appended to
    /// RUN/evaluations.jsonl)
    Eval(train_cmd::EvalArgs),
    /// Means over seeds, standard errors and paired differences of groups of runs
    Summary(summary_cmd::SummaryArgs),
    /// Benchmarks (timings, not tests)
    Bench {
        #[command(subcommand)]
        cmd: BenchCmd,
    },
}

#[derive(Subcommand)]
enum EquiCmd {
    /// Check equivariance, basis sizes and the reference networks' parameter counts
    Check {
        /// print one JSON object instead of a table
        #[arg(long)]
        json: bool,
    },
}

#[derive(Subcommand)]
enum SimCmd {
    /// Drop a scene and write its heightmap, RGB, id and mask images
    Render(sim_cmd::RenderArgs),
    /// Run the scripted grasper: success rate and time per attempt
    Heuristic(sim_cmd::HeuristicArgs),
    /// Run the lookahead grasper (previews candidates on copies of the scene): the ceiling
    /// a policy over the learner's actions can reach, by objects left in the tray
    Oracle(sim_cmd::OracleArgs),
}

#[derive(Subcommand)]
enum BenchCmd {
    /// Time representative layers and the reference q1/q2 networks
    Equi(bench_equi::Args),
    /// Per-grasp time split of training: simulation, action selection, SGD
    Train(train_cmd::BenchTrainArgs),
}

fn threads(flag: Option<usize>) -> Result<usize> {
    if let Some(t) = flag {
        anyhow::ensure!(t >= 1, "--threads must be at least 1");
        return Ok(t);
    }
    if let Ok(s) = std::env::var("SYMGRASP_THREADS") {
        return s.parse::<usize>().ok().filter(|&t| t >= 1).ok_or_else(|| anyhow::anyhow!("SYMGRASP_THREADS must be a positive integer, got {s:?}"));
    }
    Ok(std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1))
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    // libtorch's default OpenMP pool collapsed on a loaded 2-core machine: always set it.
    let t = threads(cli.threads)?;
    tch::set_num_threads(t as i32);
    tch::set_num_interop_threads(1);
    match cli.cmd {
        Cmd::Equi { cmd: EquiCmd::Check { json } } => equi_check::run(json),
        Cmd::Sim { cmd: SimCmd::Render(args) } => sim_cmd::render(&args),
        Cmd::Sim { cmd: SimCmd::Heuristic(args) } => sim_cmd::heuristic(&args),
        Cmd::Sim { cmd: SimCmd::Oracle(args) } => sim_cmd::oracle(&args),
        Cmd::Train(args) => train_cmd::train(&args),
        Cmd::Eval(args) => train_cmd::eval(&args),
        Cmd::Summary(args) => summary_cmd::run(&args),
        Cmd::Bench { cmd: BenchCmd::Train(args) } => train_cmd::bench_train(&args, t),
        Cmd::Bench { cmd: BenchCmd::Equi(args) } => bench_equi::run(&args, t),
    }
}
