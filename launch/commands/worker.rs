//! `gprl worker` (started by the launcher): the rollout worker service.

use anyhow::Result;
use clap::Args;
use gprl_rl::algorithm::Algorithm;
use gprl_rl::algorithms::AlgorithmVisitor;
use gprl_worker::{WorkerError, WorkerOptions, WorkerStats};

use crate::faults;
use crate::supervisor::ServiceArgs;

#[derive(Args)]
pub struct WorkerArgs {
    #[command(flatten)]
    pub service: ServiceArgs,
    /// This worker's index (its simulator has the same).
    #[arg(long)]
    pub worker: u32,
    /// Which start of this worker this is (0 first; the launcher counts replacements).
    #[arg(long, default_value_t = 0)]
    pub incarnation: u64,
}

pub fn run(args: WorkerArgs) -> Result<()> {
    faults::crash_if_switched_on("worker");
    let config = args.service.resolved_config()?;
    let probe = config.make_env()?;
    let options = WorkerOptions {
        run: args.service.run()?,
        worker: args.worker,
        incarnation: args.incarnation,
        envs: config.run.envs_per_worker as usize,
        state_dim: probe.state_dim(),
        action_dim: probe.action_space().dim(),
        max_episode_steps: config.env.max_steps(),
        seed: config.run.seed,
        schedule: config.deterministic_schedule(),
        spin: args.service.spin(),
        policy_lag: config.run.policy_lag == 1,
    };
    config.algorithm.visit(Work { options })?;
    Ok(())
}

/// Runs the worker loop with the actor type of the configured algorithm.
struct Work {
    options: WorkerOptions,
}

impl AlgorithmVisitor for Work {
    type Output = Result<WorkerStats, WorkerError>;

    fn visit<A: Algorithm>(self, _config: &A::Config) -> Self::Output {
        gprl_worker::work::<A>(self.options)
    }
}
