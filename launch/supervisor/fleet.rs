//! The run's child processes, each known by its [`Role`], and how a dead one is replaced
//! (see the rules in [`super::run`]): a worker pair whole, the learner from its
//! checkpoint, the bridge from the ledger it left, or, in a deterministic run, everything
//! from the checkpoint.

use std::collections::{BTreeMap, VecDeque};
use std::fmt;
use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use gprl_rl::driver::UpdateStats;
use gprl_rl::schedule::Schedule;
use gprl_wire::checkpoint::{self, CheckpointCounters};
use gprl_wire::messages::{first_episode_of, LearnerReport, ReportHeader, WorkerReport};
use gprl_wire::{run as wire_run, Receiver, RunId};

use super::remote::{RemoteHosts, BRIDGE_GRACE};
use super::tally::Tally;
use super::{Children, Exit, ServiceArgs};
use crate::config::RunConfig;
use crate::output::CHECKPOINT_FILE;

/// How long a child gets to stop after SIGTERM.
pub const GRACE: Duration = Duration::from_millis(1500);
/// A service that dies this many times within [`FAULT_WINDOW`] stops the run: its fault
/// repeats, and restarting it again would loop forever.
pub const MAX_DEATHS: usize = 3;
pub const FAULT_WINDOW: Duration = Duration::from_secs(10);

/// A service's (or a rollout host's) recent deaths, to tell a fault that repeats.
#[derive(Debug, Default)]
pub struct Deaths(VecDeque<Instant>);

impl Deaths {
    /// Count a death now; whether it makes [`MAX_DEATHS`] within [`FAULT_WINDOW`].
    pub fn one_too_many(&mut self) -> bool {
        let now = Instant::now();
        self.0.push_back(now);
        while self
            .0
            .front()
            .is_some_and(|t| now.duration_since(*t) > FAULT_WINDOW)
        {
            self.0.pop_front();
        }
        self.0.len() >= MAX_DEATHS
    }
}

/// What a child process is to the run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Role {
    Learner,
    /// The bridge to joined rollout hosts (`--listen`).
    Bridge,
    Simulator(u32),
    Worker(u32),
}

impl fmt::Display for Role {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Role::Learner => write!(f, "learner"),
            Role::Bridge => write!(f, "bridge"),
            Role::Simulator(w) => write!(f, "simulator {w}"),
            Role::Worker(w) => write!(f, "worker {w}"),
        }
    }
}

/// What a replacement changed for the run.
pub enum Replaced {
    /// A worker and its simulator were replaced; the learner goes on.
    WorkerPair,
    /// The learner continues from a checkpoint with these counters (`None`: from the start).
    LearnerWentBackTo(Option<UpdateStats>),
}

/// Why services were restarted, counted by the service that died.
#[derive(Clone, Copy, Debug, Default)]
pub struct Restarts {
    pub worker: u64,
    pub simulator: u64,
    pub learner: u64,
    pub bridge: u64,
}

/// The run's child processes and how to start and replace them.
pub struct Fleet<'a> {
    config: &'a RunConfig,
    out: &'a Path,
    run: RunId,
    args: ServiceArgs,
    pub children: Children<Role>,
    /// `Some` in a deterministic run: where each worker's episodes start after an update.
    schedule: Option<Schedule>,
    /// How often each worker pair has been started.
    starts: Vec<u64>,
    /// Recent deaths of each service.
    deaths: BTreeMap<Role, Deaths>,
    pub restarts: Restarts,
    /// Joined rollout hosts run some of the workers (`--listen`).
    remote: Option<RemoteHosts>,
}

impl<'a> Fleet<'a> {
    pub fn new(
        config: &'a RunConfig,
        out: &'a Path,
        run: RunId,
        spin_us: u64,
        remote: Option<RemoteHosts>,
    ) -> Result<Self> {
        let schedule = config.deterministic_schedule();
        Ok(Self {
            config,
            out,
            run,
            args: ServiceArgs {
                run_id: run.to_string(),
                config: out.join("config.toml"),
                spin_us,
            },
            children: Children::new(run, GRACE),
            schedule,
            starts: vec![0; config.run.workers as usize],
            deaths: BTreeMap::new(),
            restarts: Restarts::default(),
            remote,
        })
    }

    /// The workers this host runs (all of them, unless rollout hosts join).
    fn local_workers(&self) -> u32 {
        self.remote
            .as_ref()
            .map_or(self.config.run.workers, |r| r.local_workers)
    }

    /// Stop the bridge (it tells the rollout hosts to stop and waits for their closing
    /// reports); nothing when no host joins.
    pub fn stop_bridge(&mut self) -> Vec<String> {
        self.children
            .stop_where_within(|role| *role == Role::Bridge, BRIDGE_GRACE)
    }

    /// The run failed (`reason`): stop the bridge so that it tells the rollout hosts the
    /// run failed, not that it ended (they exit 1 then); nothing when no host joins.
    #[cfg_attr(not(feature = "bridge"), allow(unused_variables))]
    pub fn fail_bridge(&mut self, reason: &anyhow::Error) {
        if self.remote.is_none() {
            return;
        }
        // Without the feature there is no bridge (`--listen` is refused).
        #[cfg(feature = "bridge")]
        if let Err(err) = gprl_bridge::status::RunFailure::note(self.out, &format!("{reason:#}")) {
            eprintln!("warning: the rollout hosts will hear the run ended, not failed: {err}");
        }
        let unclean = self.stop_bridge();
        if !unclean.is_empty() {
            eprintln!("stopped with the failed run: {}", unclean.join(", "));
        }
    }

    /// Start the learner and every worker pair; `from` is the update of the checkpoint the
    /// learner continues from (`None`: a fresh start).
    pub fn start_all(&mut self, from: Option<u64>) -> Result<()> {
        if self.remote.is_some() {
            // A failure an earlier run in this directory noted is not this run's.
            #[cfg(feature = "bridge")]
            gprl_bridge::status::RunFailure::clear(self.out)?;
            self.start_bridge(false)?;
        }
        self.start_learner(from.is_some())?;
        for worker in 0..self.local_workers() {
            self.start_pair(worker, from.unwrap_or(0))?;
        }
        Ok(())
    }

    /// Start the bridge to joined hosts; `take_over`: from the ledger a dead one left.
    fn start_bridge(&mut self, take_over: bool) -> Result<()> {
        let Some(remote) = &self.remote else {
            return Ok(());
        };
        let mut extra = remote.bridge_args(self.config, self.out);
        if take_over {
            extra.push("--resume".into());
        }
        self.children
            .spawn(Role::Bridge, "bridge learner", &self.args, &extra)
    }

    fn start_learner(&mut self, resume: bool) -> Result<()> {
        let mut extra = vec![
            "--out".into(),
            self.out.to_string_lossy().into_owned(),
            "--preset".into(),
            self.config.preset.clone(),
        ];
        if resume {
            extra.push("--resume".into());
        }
        self.children
            .spawn(Role::Learner, "learner", &self.args, &extra)
    }

    /// Start worker `worker` and its simulator, whose episodes feed update `from_update`
    /// and later ones.
    fn start_pair(&mut self, worker: u32, from_update: u64) -> Result<()> {
        let starts = &mut self.starts[worker as usize];
        let first_episode = match self.schedule {
            Some(schedule) => schedule.first_index(worker, from_update),
            None => first_episode_of(*starts),
        };
        let incarnation = *starts;
        *starts += 1;
        let which = vec!["--worker".into(), worker.to_string()];
        let mut sim_args = which.clone();
        sim_args.extend(["--first-episode".into(), first_episode.to_string()]);
        self.children
            .spawn(Role::Simulator(worker), "sim", &self.args, &sim_args)?;
        // The learner hears the incarnation in the worker's reports: a replacement takes
        // over its predecessor's unfinished share (docs/design.md §3.2).
        let mut worker_args = which;
        worker_args.extend(["--incarnation".into(), incarnation.to_string()]);
        self.children
            .spawn(Role::Worker(worker), "worker", &self.args, &worker_args)
    }

    /// Replace the service that exited (and what must go with it), after recording its
    /// death.
    pub fn replace(
        &mut self,
        exit: Exit<Role>,
        tally: &mut Tally,
        learner_reports: &Receiver<LearnerReport, ReportHeader>,
        worker_reports: &Receiver<WorkerReport, ReportHeader>,
    ) -> Result<Replaced> {
        self.note_death(&exit)?;
        if self.remote.is_some() && self.schedule.is_some() {
            // A deterministic restart would have to restart the joined hosts' workers
            // from the checkpoint too: not done.
            bail!(
                "the {} died ({}) in a deterministic run with joined hosts: the run is stopped",
                exit.role,
                exit.status
            );
        }
        if exit.role == Role::Bridge && self.config.algorithm.batching().on_policy {
            // The episodes a dead bridge held belong to batches an on-policy learner
            // waits for, and their workers live on: nothing would write them off.
            bail!(
                "the bridge died ({}) in an on-policy run with joined hosts: the episodes it \
                 held belong to batches the learner waits for, so the run is stopped",
                exit.status
            );
        }
        match exit.role {
            Role::Bridge => self.restarts.bridge += 1,
            Role::Learner => self.restarts.learner += 1,
            Role::Simulator(_) => self.restarts.simulator += 1,
            Role::Worker(_) => self.restarts.worker += 1,
        }
        let deterministic = self.schedule.is_some();
        let stopping = |role: &Role| match (exit.role, role) {
            _ if deterministic => true,
            (Role::Learner, _) => false,
            (Role::Simulator(w) | Role::Worker(w), Role::Simulator(v) | Role::Worker(v)) => w == *v,
            _ => false,
        };
        let unclean = self.children.stop_where(stopping);
        if !unclean.is_empty() {
            eprintln!("stopped with the {}: {}", exit.role, unclean.join(", "));
        }
        // Everything the stopped incarnations reported is in the buffers now: count it
        // before their replacements report from zero again.
        tally.take_reports(learner_reports)?;
        tally.take_reports(worker_reports)?;
        let learner_goes = deterministic || exit.role == Role::Learner;
        if learner_goes {
            tally.bank_learner();
        }
        for worker in 0..self.config.run.workers {
            if stopping(&Role::Worker(worker)) {
                tally.bank_worker(worker);
            }
        }
        // The dead process's ports: until they are gone, its replacement cannot take its
        // place, and a worker blocked on a dead learner's full buffer stays blocked.
        wire_run::clean_dead_nodes(self.run).context("clean up after the dead")?;

        let from = if learner_goes {
            self.latest_checkpoint()?
        } else {
            None
        };
        let from_update = from.as_ref().map_or(0, |c| c.stats.updates);
        let what = if deterministic {
            self.start_all(from.is_some().then_some(from_update))?;
            "every service (deterministic run)".to_owned()
        } else {
            match exit.role {
                Role::Learner => {
                    self.start_learner(from.is_some())?;
                    "the learner".to_owned()
                }
                Role::Bridge => {
                    self.start_bridge(true)?;
                    "the bridge, which takes over the joined hosts".to_owned()
                }
                Role::Simulator(w) | Role::Worker(w) => {
                    self.start_pair(w, 0)?;
                    format!("worker {w} and its simulator")
                }
            }
        };
        let point = match &from {
            Some(c) => format!(" from the checkpoint of update {}", c.stats.updates),
            None if learner_goes => " from the start (no checkpoint yet)".to_owned(),
            None => String::new(),
        };
        eprintln!(
            "the {} died ({}); restarted {what}{point}",
            exit.role, exit.status
        );
        Ok(if learner_goes {
            Replaced::LearnerWentBackTo(from.map(|c| c.stats))
        } else {
            Replaced::WorkerPair
        })
    }

    /// Record a death; fail when the same service died too often too fast.
    fn note_death(&mut self, exit: &Exit<Role>) -> Result<()> {
        if self.deaths.entry(exit.role).or_default().one_too_many() {
            bail!(
                "the {} died {MAX_DEATHS} times within {} s (last: {}): its fault repeats, so \
                 the run is stopped; once the cause is fixed, `gprl run --resume {}` continues \
                 from the learner's last checkpoint",
                exit.role,
                FAULT_WINDOW.as_secs(),
                exit.status,
                self.out.display()
            );
        }
        Ok(())
    }

    /// The counters of the run's checkpoint, if the learner wrote one.
    fn latest_checkpoint(&self) -> Result<Option<CheckpointCounters>> {
        let path = self.out.join(CHECKPOINT_FILE);
        if !path.exists() {
            return Ok(None);
        }
        Ok(Some(checkpoint::load_counters(&path)?))
    }
}
