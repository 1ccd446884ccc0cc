//! `gprl sim` (started by the launcher): the simulator service of one worker.

use anyhow::Result;
use clap::Args;
use gprl_sim::SimOptions;

use crate::faults;
use crate::supervisor::ServiceArgs;

#[derive(Args)]
pub struct SimArgs {
    #[command(flatten)]
    pub service: ServiceArgs,
    /// The worker this simulator serves.
    #[arg(long)]
    pub worker: u32,
    /// The index of the first episode to start (a replacement continues the numbering).
    #[arg(long, default_value_t = 0)]
    pub first_episode: u64,
}

pub fn run(args: SimArgs) -> Result<()> {
    faults::crash_if_switched_on("sim");
    let config = args.service.resolved_config()?;
    let envs = (0..config.run.envs_per_worker)
        .map(|_| config.make_worker_env(args.worker))
        .collect::<Result<_>>()?;
    let options = SimOptions {
        run: args.service.run()?,
        worker: args.worker,
        seed: config.run.seed,
        first_episode: args.first_episode,
        spin: args.service.spin(),
        nan_reward_every: faults::nan_every()?,
    };
    gprl_sim::serve(envs, options)?;
    Ok(())
}
