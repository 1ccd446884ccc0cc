//! `gprl bridge learner|rollout` (started by `gprl run --listen` and `gprl join`): the
//! bridge process of a host (`gprl_bridge`).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use gprl_bridge::learner_side::LearnerBridge;
use gprl_bridge::network::{Credentials, Endpoint};
use gprl_bridge::rollout_side::RolloutBridge;
use gprl_wire::run as wire_run;

use crate::exit::bad_input;
use crate::supervisor::run::limits_of;
use crate::supervisor::ServiceArgs;

#[derive(Args)]
pub struct BridgeArgs {
    #[command(subcommand)]
    side: Side,
}

#[derive(Subcommand)]
enum Side {
    /// The learner host's bridge.
    Learner(LearnerArgs),
    /// A rollout host's bridge.
    Rollout(RolloutArgs),
    /// `gprl bench bridge`'s bare zenoh publisher in a process of its own (the far end
    /// of its two-process yardstick).
    #[command(hide = true)]
    BareSender(BareSenderArgs),
}

#[derive(Args)]
struct LearnerArgs {
    #[command(flatten)]
    service: ServiceArgs,
    #[arg(long)]
    listen: String,
    /// The run's worker numbers that joined hosts run, comma-separated.
    #[arg(long, value_delimiter = ',')]
    remote_workers: Vec<u32>,
    #[arg(long)]
    out: PathBuf,
    #[arg(long)]
    preset: String,
    #[arg(long)]
    auth: Option<PathBuf>,
    /// Take over from a bridge of this run that died: its ledger in `--out`.
    #[arg(long)]
    resume: bool,
}

#[derive(Args)]
struct RolloutArgs {
    /// The service arguments of this host's own domain (its own run id).
    #[command(flatten)]
    service: ServiceArgs,
    /// The learner host's run id.
    #[arg(long)]
    learner_run: String,
    #[arg(long)]
    host: u32,
    #[arg(long)]
    connect: String,
    #[arg(long)]
    auth: Option<PathBuf>,
}

#[derive(Args)]
struct BareSenderArgs {
    /// The bench's learner host's run id names the keys; the configuration is unused.
    #[command(flatten)]
    service: ServiceArgs,
    /// The bench's endpoint (it listens there).
    #[arg(long)]
    connect: String,
}

pub fn run(args: BridgeArgs) -> Result<()> {
    match args.side {
        Side::Learner(args) => {
            let run = args.service.run()?;
            let config = args.service.resolved_config()?;
            let limits = limits_of(&config)?;
            let config_toml = std::fs::read_to_string(&args.service.config)
                .with_context(|| format!("read {}", args.service.config.display()))?;
            let node = wire_run::node(run, "bridge")?;
            let bridge = LearnerBridge {
                run,
                listen: endpoint(&args.listen)?,
                credentials: credentials(args.auth.as_deref(), true)?,
                preset: args.preset,
                config_toml,
                remote_workers: args.remote_workers,
                deterministic: config.run.deterministic,
                episode_values: limits.episode_values(),
                out: args.out,
                spin: args.service.spin(),
                resume: args.resume,
            };
            bridge.run(&node)?;
            Ok(())
        }
        Side::Rollout(args) => {
            let local = args.service.run()?;
            let config = args.service.resolved_config()?;
            let limits = limits_of(&config)?;
            let node = wire_run::node(local, "bridge")?;
            let bridge = RolloutBridge {
                run: args.learner_run.parse().context("--learner-run")?,
                local,
                host: args.host,
                connect: endpoint(&args.connect)?,
                credentials: credentials(args.auth.as_deref(), false)?,
                snapshot_bytes: limits.snapshot_sample_bytes(),
                spin: args.service.spin(),
            };
            bridge.run(&node)?;
            Ok(())
        }
        Side::BareSender(args) => {
            // No iceoryx2 node here to handle SIGTERM: its default action ends the process.
            wire_run::set_termination_signals_blocked(false);
            gprl_bridge::bare::serve_orders(&endpoint(&args.connect)?, args.service.run()?)?;
            Ok(())
        }
    }
}

pub fn endpoint(text: &str) -> Result<Endpoint> {
    text.parse().map_err(|e| bad_input(format!("{e}")))
}

/// The credentials in an `--auth` file (first line `user:password`); the learner host
/// also lets in whoever the file lists.
pub fn credentials(path: Option<&Path>, learner: bool) -> Result<Option<Credentials>> {
    let Some(path) = path else {
        return Ok(None);
    };
    let text = std::fs::read_to_string(path)
        .map_err(|e| bad_input(format!("--auth {}: {e}", path.display())))?;
    let line = text.lines().next().unwrap_or_default().trim();
    let Some((user, password)) = line
        .split_once(':')
        .filter(|(u, p)| !u.is_empty() && !p.is_empty())
    else {
        return Err(bad_input(format!(
            "--auth {}: the first line must be user:password",
            path.display()
        )));
    };
    Ok(Some(Credentials {
        user: user.to_owned(),
        password: password.to_owned(),
        dictionary: learner.then(|| path.to_path_buf()),
    }))
}
