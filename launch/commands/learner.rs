//! `gprl learner` (started by the launcher): the learner service. When the run's target
//! is reached it evaluates the greedy policy and writes `parameters.json`.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use gprl_learner::{FinalEvaluation, LearnerError, LearnerOptions};
use gprl_rl::algorithm::Learner;
use gprl_rl::algorithms::LearnerVisitor;
use gprl_rl::evaluation::evaluate;
use gprl_rl::inprocess::UpdateStats;

use crate::config::RunConfig;
use crate::supervisor::ServiceArgs;

#[derive(Args)]
pub struct LearnerArgs {
    #[command(flatten)]
    pub service: ServiceArgs,
    /// The run's output directory (`parameters.json` goes there).
    #[arg(long)]
    pub out: PathBuf,
}

pub fn run(args: LearnerArgs) -> Result<()> {
    let config = args.service.resolved_config()?;
    let probe = config.env.build(None);
    let options = LearnerOptions {
        run: args.service.run()?,
        workers: config.run.workers,
        seed: config.run.seed,
        target: config.target(),
        deterministic: config.run.deterministic,
        spin: args.service.spin(),
    };
    config
        .algorithm
        .with_learner(
            probe.as_ref(),
            Learn {
                config: &config,
                options,
                out: args.out,
            },
        )
        .context("build the learner")??;
    Ok(())
}

struct Learn<'a> {
    config: &'a RunConfig,
    options: LearnerOptions,
    out: PathBuf,
}

impl LearnerVisitor for Learn<'_> {
    type Output = Result<UpdateStats, LearnerError>;

    fn visit<L: Learner + Send + 'static>(self, mut learner: L) -> Self::Output {
        let Self {
            config,
            options,
            out,
        } = self;
        gprl_learner::learn(&mut learner, options, |learner| {
            let mut eval_env = config.env.build(config.evaluation.max_steps);
            let eval = evaluate(learner, eval_env.as_mut(), config.evaluation.episodes);
            let path = out.join("parameters.json");
            let written = serde_json::to_string(&learner.parameters())
                .map_err(anyhow::Error::from)
                .and_then(|text| std::fs::write(&path, text + "\n").map_err(anyhow::Error::from));
            if let Err(err) = written {
                tracing::error!("could not write {}: {err:#}", path.display());
            }
            FinalEvaluation {
                mean_return: eval.mean_return,
                mean_steps: eval.mean_steps,
            }
        })
    }
}
