//! `gprl sim` (started by the launcher): the simulator service of one worker.

use anyhow::Result;
use clap::Args;
use gprl_sim::SimOptions;

use crate::supervisor::ServiceArgs;

#[derive(Args)]
pub struct SimArgs {
    #[command(flatten)]
    pub service: ServiceArgs,
    /// The worker this simulator serves.
    #[arg(long)]
    pub worker: u32,
}

pub fn run(args: SimArgs) -> Result<()> {
    let config = args.service.resolved_config()?;
    let envs = (0..config.run.envs_per_worker)
        .map(|_| config.env.build(None))
        .collect();
    let options = SimOptions {
        run: args.service.run()?,
        worker: args.worker,
        seed: config.run.seed,
        spin: args.service.spin(),
    };
    gprl_sim::serve(envs, options)?;
    Ok(())
}
