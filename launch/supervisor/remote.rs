//! The learner host's side of a run with joined rollout hosts (`gprl run … --listen`):
//! which workers are local, the bridge process the launcher starts for the others
//! (`gprl bridge learner`), and the per-host counts it leaves for `summary.json`.
//! `docs/bridge.md` has the protocol.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, Result};

use crate::config::RunConfig;
use crate::exit::bad_input;

/// The file the bridge writes its per-host counts into (`gprl_bridge::status`).
const STATUS_FILE: &str = "bridge.json";
/// How long the bridge may take to stop: it tells every rollout host to stop and waits
/// up to 10 s for their closing reports (`gprl_bridge::learner_side::CLOSING_WAIT`).
pub const BRIDGE_GRACE: Duration = Duration::from_secs(15);

/// Rollout hosts join this run.
#[derive(Clone, Debug)]
pub struct RemoteHosts {
    /// Where the bridge listens (`tcp/ADDR:PORT`), and only there.
    pub listen: String,
    /// Workers 0..local run on this host; the rest of the run's workers on joined hosts.
    pub local_workers: u32,
    /// The joined hosts' slots are the default number, not one the user gave.
    pub open_slots: bool,
    /// The `user:password` file of the run's hosts, if the bridge authenticates.
    pub auth: Option<PathBuf>,
}

impl RemoteHosts {
    /// Refuse open slots to a run whose learner waits for every worker: it would wait for
    /// the slots no host takes.
    pub fn check_open_slots(&self, config: &RunConfig) -> Result<()> {
        if !self.open_slots {
            return Ok(());
        }
        let waits_for = if config.run.deterministic {
            "a --deterministic run's schedule binds episodes to every worker"
        } else if config.algorithm.batching().on_policy {
            "an on-policy run shares each batch among all its workers"
        } else {
            return Ok(());
        };
        Err(bad_input(format!(
            "--listen: {waits_for}, so the learner host must know how many join: give \
             --remote-workers M"
        )))
    }

    /// The arguments of `gprl bridge learner` after the service arguments.
    pub fn bridge_args(&self, config: &RunConfig, out: &Path) -> Vec<String> {
        let remote: Vec<String> = (self.local_workers..config.run.workers)
            .map(|w| w.to_string())
            .collect();
        let mut args = vec![
            "--listen".into(),
            self.listen.clone(),
            "--remote-workers".into(),
            remote.join(","),
            "--out".into(),
            out.to_string_lossy().into_owned(),
            "--preset".into(),
            config.preset.clone(),
        ];
        if let Some(auth) = &self.auth {
            args.extend(["--auth".into(), auth.to_string_lossy().into_owned()]);
        }
        args
    }
}

/// The `hosts` list the bridge left in `out` (its final counts).
pub fn hosts_of(out: &Path) -> Result<serde_json::Value> {
    let path = out.join(STATUS_FILE);
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("read {}", path.display()))?;
    let status: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("parse {}", path.display()))?;
    status
        .get("hosts")
        .cloned()
        .with_context(|| format!("{} has no hosts list", path.display()))
}
