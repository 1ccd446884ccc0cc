//! Across hosts: `gprl join tcp/HOST:PORT --workers N` runs workers for a learner host's
//! run, and `gprl run PRESET --listen tcp/ADDR:PORT [--remote-workers M]` is that learner
//! host (these are the flags). Both need a gprl built with `--features bridge`
//! (`docs/bridge.md`).

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;

use crate::exit::bad_input;
use crate::supervisor::remote::RemoteHosts;

/// The learner host's flags of `gprl run`.
#[derive(Args, Clone, Debug, Default)]
pub struct ListenArgs {
    /// Let rollout hosts join (`gprl join`) on this endpoint, and only there, e.g.
    /// tcp/0.0.0.0:7447; `--workers` are then this host's own workers.
    #[arg(long, value_name = "tcp/ADDR:PORT")]
    pub listen: Option<String>,
    /// With --listen: how many of the run's workers joined hosts run (default: 8 slots,
    /// taken as hosts come, in a run that learns off-policy and not --deterministic).
    #[arg(long, value_name = "M", requires = "listen")]
    pub remote_workers: Option<u32>,
    /// With --listen: a file whose first line is `user:password`; only hosts that give
    /// them are let in.
    #[arg(long, value_name = "FILE", requires = "listen")]
    pub auth: Option<PathBuf>,
}

/// The joined hosts' worker slots of a run whose learner host does not say how many
/// (`--remote-workers`): an off-policy learner learns from whichever workers publish, so
/// a slot no host takes costs only its room in the run's services. A run whose learner
/// waits for every worker — an on-policy batch shared among them, a deterministic
/// schedule — must be told the number instead.
pub const OPEN_REMOTE_WORKERS: u32 = 8;

impl ListenArgs {
    /// The run's joined hosts, and its total worker count (`--workers` local ones plus
    /// the joined); `None` without `--listen`. Check the run's configuration with
    /// [`RemoteHosts::check_open_slots`] once it is resolved.
    pub fn remote_hosts(&self, local_workers: Option<u32>) -> Result<Option<(RemoteHosts, u32)>> {
        let Some(listen) = &self.listen else {
            return Ok(None);
        };
        if !cfg!(feature = "bridge") {
            return Err(bad_input(
                "--listen needs a gprl built with the bridge: cargo build --release --features bridge",
            ));
        }
        let remote = match self.remote_workers {
            Some(0) => return Err(bad_input("--remote-workers: at least 1")),
            Some(m) => m,
            None => OPEN_REMOTE_WORKERS,
        };
        let local = local_workers.unwrap_or(0);
        let total = local
            .checked_add(remote)
            .ok_or_else(|| bad_input("--workers plus --remote-workers is too many"))?;
        Ok(Some((
            RemoteHosts {
                listen: listen.clone(),
                local_workers: local,
                open_slots: self.remote_workers.is_none(),
                auth: self.auth.clone(),
            },
            total,
        )))
    }
}

/// `gprl join`.
#[derive(Args, Clone, Debug)]
#[cfg_attr(not(feature = "bridge"), allow(dead_code))] // read by the bridge's join only
pub struct JoinArgs {
    /// The learner host's endpoint (what it gave `--listen`), e.g. tcp/10.0.0.1:7447.
    #[arg(value_name = "tcp/HOST:PORT")]
    pub endpoint: String,
    /// Workers (each with its simulator) this host runs; the learner host numbers them.
    #[arg(long)]
    pub workers: u32,
    /// Environments hosted by each simulator here (does not change what is learned).
    #[arg(long)]
    pub envs_per_worker: Option<u32>,
    /// Where this host's files go (the run's configuration, its counts); default
    /// runs/join-RUN-hostH.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// A file whose first line is `user:password` (the learner host's `--auth` file).
    #[arg(long, value_name = "FILE")]
    pub auth: Option<PathBuf>,
    /// Seconds to keep asking the learner host before giving up.
    #[arg(long, default_value_t = 30)]
    pub patience_s: u64,
}

#[cfg(feature = "bridge")]
pub fn run(args: JoinArgs) -> Result<()> {
    crate::supervisor::join::join(&args)
}

#[cfg(not(feature = "bridge"))]
pub fn run(_args: JoinArgs) -> Result<()> {
    Err(bad_input(
        "gprl join needs a gprl built with the bridge: cargo build --release --features bridge",
    ))
}
