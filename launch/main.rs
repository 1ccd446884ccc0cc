//! The `gprl` binary: the command line, the launcher and supervisor of the services,
//! and the small tools around them (`gp`, `replay`, `evaluate-pd`).
//!
//! Every subcommand lives in its own file under `commands/`; this file only parses the
//! command line and maps errors to exit codes (0 success, 2 bad input, 1 other failure).

mod bounds;
mod commands;
mod config;
mod exit;
mod faults;
#[cfg(test)]
mod fuzz_text;
mod output;
mod plot;
mod progress;
mod report;
mod supervisor;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "gprl",
    version,
    about = "Reinforcement learning with Gaussian-process value functions"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Train: a preset, its overrides, in one process or as services.
    Run(Box<commands::run::RunArgs>),
    /// Run workers for a learner host's run (`gprl run … --listen`) on this host.
    Join(commands::join::JoinArgs),
    /// List the presets.
    Presets,
    /// Benchmarks (`gprl bench ipc`, `gprl bench bridge`).
    Bench(commands::bench::BenchArgs),
    /// The simulator service of one worker (started by `gprl run`).
    #[command(hide = true)]
    Sim(commands::sim::SimArgs),
    /// The rollout worker service (started by `gprl run`).
    #[command(hide = true)]
    Worker(commands::worker::WorkerArgs),
    /// The learner service (started by `gprl run`).
    #[command(hide = true)]
    Learner(commands::learner::LearnerArgs),
    /// A host's bridge to the other hosts of a run (started by `gprl run --listen` and
    /// `gprl join`).
    #[cfg(feature = "bridge")]
    #[command(hide = true)]
    Bridge(commands::bridge::BridgeArgs),
    /// Fit the online GP to a CSV file and print `mean,var` for every test row.
    Gp(commands::gp::GpArgs),
    /// Step an environment from a given state with given actions and print the trajectory.
    Replay(commands::replay::ReplayArgs),
    /// Draw the value function a run learned (value.csv, value.png in the run directory).
    ValueMap(commands::value_map::ValueMapArgs),
    /// The value function of a fixed PD controller on `pole` by DP and by GP (Fig. 1).
    EvaluatePd(commands::evaluate_pd::EvaluatePdArgs),
    /// A grid of `--set` values × seeds over a preset, run in parallel, complete runs reused.
    Sweep(commands::sweep::SweepArgs),
    /// Run (or reuse) every experiment behind the README's tables; write the report.
    Report(commands::report::ReportArgs),
    /// Learning curves of runs, grouped by preset and configuration, bands over seeds.
    Plot(commands::plot::PlotArgs),
    /// Episodes per second against the worker count, beside the model (docs/scaling.md).
    Scaling(commands::scaling::ScalingArgs),
}

fn main() {
    let cli = Cli::parse();
    #[cfg(feature = "gymnasium")]
    gprl_rl::envs::gymnasium::install_backend(&gprl_gym::PythonBackend);
    let result = match cli.command {
        Command::Run(args) => commands::run::run(*args),
        Command::Presets => commands::presets::run(),
        Command::Join(args) => commands::join::run(args),
        #[cfg(feature = "bridge")]
        Command::Bridge(args) => commands::bridge::run(args),
        Command::Gp(args) => commands::gp::run(args),
        Command::Bench(args) => commands::bench::run(args),
        Command::Sim(args) => commands::sim::run(args),
        Command::Worker(args) => commands::worker::run(args),
        Command::Learner(args) => commands::learner::run(args),
        Command::Replay(args) => commands::replay::run(args),
        Command::ValueMap(args) => commands::value_map::run(args),
        Command::EvaluatePd(args) => commands::evaluate_pd::run(args),
        Command::Sweep(args) => commands::sweep::run(args),
        Command::Report(args) => commands::report::run(args),
        Command::Plot(args) => commands::plot::run(args),
        Command::Scaling(args) => commands::scaling::run(args),
    };
    exit::exit_with(result)
}
