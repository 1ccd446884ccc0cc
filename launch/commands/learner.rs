//! `gprl learner` (started by the launcher): the learner service. When the run's target
//! is reached it evaluates the greedy policy and writes `parameters.json`. With
//! `--resume` it starts from the run's checkpoint (a replacement for a learner that died,
//! or `gprl run --resume`).

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use gprl_learner::{Checkpoints, LearnerOptions, ResumedFrom};
use gprl_rl::algorithm::Algorithm;
use gprl_rl::algorithms::AlgorithmVisitor;
use gprl_rl::driver::UpdateStats;
use gprl_rl::evaluation::Evaluator;
use gprl_rl::{Environment, Shapes};
use gprl_wire::checkpoint;

use crate::faults;
use crate::output::CHECKPOINT_FILE;
use crate::supervisor::ServiceArgs;

#[derive(Args)]
pub struct LearnerArgs {
    #[command(flatten)]
    pub service: ServiceArgs,
    /// The run's output directory (`parameters.json` and `checkpoint.bin` go there).
    #[arg(long)]
    pub out: PathBuf,
    /// Start from the checkpoint in the output directory.
    #[arg(long)]
    pub resume: bool,
    /// The preset the run started from, recorded in checkpoints (the configuration file
    /// the service reads is the run's resolved `config.toml`).
    #[arg(long)]
    pub preset: Option<String>,
}

pub fn run(args: LearnerArgs) -> Result<()> {
    faults::crash_if_switched_on("learner");
    let config = args.service.resolved_config()?;
    let probe = config.make_env()?;
    let options = LearnerOptions {
        run: args.service.run()?,
        workers: config.run.workers,
        batching: config.algorithm.batching(),
        cadence: config.cadence(),
        deterministic: config.run.deterministic,
        take_over_slots: config.run.take_over_slots,
        policy_lag: config.run.policy_lag == 1,
        spin: args.service.spin(),
        resumed: None,
        checkpoints: Checkpoints {
            path: args.out.join(CHECKPOINT_FILE),
            preset: args.preset.clone().unwrap_or_else(|| config.preset.clone()),
        },
        shapes: Shapes {
            state_dim: probe.state_dim(),
            action_dim: probe.action_space().dim(),
        },
    };
    config.algorithm.visit(Learn {
        probe,
        evaluator: config.evaluator()?,
        options,
        out: args.out,
        resume: args.resume,
    })?;
    Ok(())
}

struct Learn {
    /// An environment of the run, for the learner to fit.
    probe: Box<dyn Environment>,
    evaluator: Evaluator,
    options: LearnerOptions,
    out: PathBuf,
    resume: bool,
}

impl AlgorithmVisitor for Learn {
    type Output = Result<UpdateStats>;

    fn visit<A: Algorithm>(self, algorithm: &A::Config) -> Self::Output {
        let Self {
            probe,
            evaluator,
            mut options,
            out,
            resume,
        } = self;
        let fresh = A::build(algorithm, probe.as_ref()).context("build the learner")?;
        let mut learner = if resume {
            let restored = checkpoint::load_learner(&options.checkpoints.path, &fresh)?;
            options.resumed = Some(ResumedFrom {
                stats: restored.stats,
                wall_s: restored.wall_s,
            });
            restored.learner
        } else {
            fresh
        };
        let finished = |learner: &A| {
            let path = out.join("parameters.json");
            let written = serde_json::to_string(&learner.parameters())
                .map_err(anyhow::Error::from)
                .and_then(|text| std::fs::write(&path, text + "\n").map_err(anyhow::Error::from));
            // The launcher reads the file once the run has stopped and fails without it;
            // this line says why it is missing.
            if let Err(err) = written {
                eprintln!("learner: could not write {}: {err:#}", path.display());
            }
        };
        Ok(gprl_learner::learn(
            &mut learner,
            options,
            evaluator,
            finished,
        )?)
    }
}
