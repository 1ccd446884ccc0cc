//! `gprl sim` (started by the launcher): the simulator service of one worker.

use anyhow::Result;
use clap::Args;
use gprl_sim::SimOptions;

use crate::supervisor::ServiceArgs;

/// Test-only fault switch: with `GPRL_FAULT_NAN_EVERY=N` (N ≥ 1) in the environment of
/// `gprl run`, every simulator reports a NaN reward for every N-th step it takes, so the
/// tests can check that such episodes are refused and counted, never learned from.
pub const FAULT_NAN_EVERY: &str = "GPRL_FAULT_NAN_EVERY";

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
        nan_reward_every: nan_fault()?,
    };
    gprl_sim::serve(envs, options)?;
    Ok(())
}

fn nan_fault() -> Result<Option<u64>> {
    let Ok(text) = std::env::var(FAULT_NAN_EVERY) else {
        return Ok(None);
    };
    match text.parse::<u64>() {
        Ok(n) if n >= 1 => Ok(Some(n)),
        _ => anyhow::bail!("{FAULT_NAN_EVERY}={text}: expected a whole number of steps >= 1"),
    }
}
