//! `gprl run` across processes: the launcher creates every iceoryx2 service of the run
//! (it knows the worker count), starts one learner and, per worker, a simulator and a
//! rollout worker, turns the learner's reports into `metrics.csv` and the progress bar,
//! and when the learner reports the target reached, stops the workers, the simulators and
//! the learner in that order and writes `summary.json` with the run's episode accounting.
//!
//! A service that dies is replaced, and the run goes on:
//! - a worker or its simulator: the pair is replaced whole (the worker's episodes live in
//!   the simulator's environments); the episodes in flight are lost, never half-delivered,
//!   and the new simulator numbers its episodes from a fresh range;
//! - the learner: its replacement starts from the latest checkpoint; the workers hold
//!   their finished episodes until it subscribes;
//! - in a `--deterministic` run every episode is bound to the schedule, so any death
//!   restarts every service from the latest checkpoint (the learner writes one as it is
//!   stopped), which reproduces the uninterrupted run.
//!
//! A service that dies [`MAX_DEATHS`] times within [`FAULT_WINDOW`] stops the run. On
//! SIGINT or SIGTERM the launcher stops every child, cleans what they left, and fails with
//! a clear message. No file of the run remains in `/dev/shm` or `/tmp/iceoryx2` either way.

use std::collections::{BTreeMap, VecDeque};
use std::fmt;
use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use gprl_rl::algorithm::Learner;
use gprl_rl::algorithms::LearnerVisitor;
use gprl_rl::evaluation::Evaluation;
use gprl_rl::inprocess::UpdateStats;
use gprl_rl::schedule::Schedule;
use gprl_wire::checkpoint::{self, CheckpointCounters};
use gprl_wire::messages::{LearnerReport, ReportKind, WorkerReport};
use gprl_wire::{run as wire_run, Limits, Receiver, RunId, RunServices, ServiceNames};

use crate::config::RunConfig;
use crate::output::{RunOutput, Summary, CHECKPOINT_FILE};
use crate::progress::Progress;
use crate::supervisor::{Children, Exit, ServiceArgs};

/// The file in the output directory that holds the run's id.
pub const RUN_ID_FILE: &str = "run_id";
/// How long the launcher sleeps between looks at its children when no report arrives.
const TICK: Duration = Duration::from_millis(50);
/// How long a child gets to stop after SIGTERM.
const GRACE: Duration = Duration::from_millis(1500);
/// A service that dies this many times within [`FAULT_WINDOW`] stops the run: its fault
/// repeats, and restarting it again would loop forever.
const MAX_DEATHS: usize = 3;
const FAULT_WINDOW: Duration = Duration::from_secs(10);
/// A replacement simulator numbers its episodes from `starts << EPISODE_RANGE_BITS`, so
/// no index of a worker is used twice (outside deterministic runs, where the schedule
/// numbers them).
const EPISODE_RANGE_BITS: u32 = 32;

/// What a child process is to the run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
enum Role {
    Learner,
    Simulator(u32),
    Worker(u32),
}

impl fmt::Display for Role {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Role::Learner => write!(f, "learner"),
            Role::Simulator(w) => write!(f, "simulator {w}"),
            Role::Worker(w) => write!(f, "worker {w}"),
        }
    }
}

/// Run `config` as services, writing the run's files into `out`; with `resume`, continue
/// the run in `out` from its checkpoint.
pub fn run_services(config: &RunConfig, out: &Path, spin_us: u64, resume: bool) -> Result<Summary> {
    let run = RunId::fresh();
    // What a launcher killed with SIGKILL left on this host (its services outlive it by
    // at most the parent-death signal's delivery; their files stay until removed).
    match wire_run::clean_stale_runs(run) {
        Ok(cleaned) if !cleaned.is_empty() => eprintln!(
            "removed the shared memory of {} dead run(s): {}",
            cleaned.len(),
            cleaned
                .iter()
                .map(|r| r.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
        Ok(_) => {}
        Err(err) => eprintln!("warning: could not check for dead runs' shared memory: {err}"),
    }
    if resume {
        // The run this one continues ended moments ago, maybe killed: its files are ours
        // to remove, however young.
        let previous = std::fs::read_to_string(out.join(RUN_ID_FILE))
            .ok()
            .and_then(|text| text.trim().parse::<RunId>().ok());
        if let Some(previous) = previous {
            if let Err(err) = wire_run::clean_dead_run(previous) {
                eprintln!("warning: could not remove the shared memory of run {previous}: {err}");
            }
        }
    }
    let result = supervise(config, out, run, spin_us, resume);
    // Whatever happened, the children are gone now (supervise's guard reaped them):
    // remove what a killed one could not, then the run's own domain.
    let cleaned = wire_run::clean_dead_nodes(run).and_then(|_| wire_run::release_domain(run));
    let summary = result?;
    cleaned.context("clean up the run's shared memory")?;
    Ok(summary)
}

fn supervise(
    config: &RunConfig,
    out: &Path,
    run: RunId,
    spin_us: u64,
    resume: bool,
) -> Result<Summary> {
    let checkpoint_path = out.join(CHECKPOINT_FILE);
    let mut config = config.clone();
    let (mut output, resumed) = if resume {
        let counters = checkpoint::load_counters(&checkpoint_path)?;
        config.preset = counters.preset.clone();
        let output = RunOutput::resume(out, &config, &counters.stats, counters.wall_s)?;
        (output, Some(counters))
    } else {
        (RunOutput::create(out, &config)?, None)
    };
    let config = &config;
    // The run's id names its shared-memory files: written first, so whoever watches the
    // run (the integration tests) can check that none is left behind.
    let id_path = out.join(RUN_ID_FILE);
    std::fs::write(&id_path, format!("{run}\n"))
        .with_context(|| format!("write {}", id_path.display()))?;
    let node = wire_run::node(run, "launcher")?;
    let names = ServiceNames::new(run);
    let limits = Limits {
        workers: config.run.workers,
        envs_per_worker: config.run.envs_per_worker,
        max_episode_steps: config.env.max_steps(),
    };
    let services =
        RunServices::create(&node, &names, limits).context("create the run's services")?;
    let learner_reports = services.learner_reports.receiver()?;
    let worker_reports = services.worker_reports.receiver()?;

    let mut fleet = Fleet::new(config, out, run, spin_us)?;
    fleet.start_all(resumed.as_ref().map(|c| c.stats.updates))?;
    let progress = Progress::new(config.target());
    let mut tally = Tally::default();
    let mut stats: Option<UpdateStats> = resumed.map(|c| c.stats);
    while tally.finished.is_none() {
        learner_reports.wait(Duration::ZERO, TICK)?;
        tally.take_learner_reports(&learner_reports)?;
        tally.take_worker_reports(&worker_reports)?;
        for exit in fleet.children.reap()? {
            let replaced = fleet.replace(exit, &mut tally, &learner_reports, &worker_reports);
            // What the dead reported before they died counts, then the rewind.
            record_updates(&mut tally, &mut output, &progress, &mut stats)?;
            match replaced {
                Ok(Replaced::LearnerWentBackTo(from)) => {
                    // The learner went back to its checkpoint: so do the metrics.
                    output.rewind(from.as_ref().map_or(0, |s| s.updates))?;
                    stats = from;
                }
                Ok(Replaced::WorkerPair) => {}
                Err(err) => {
                    progress.finish();
                    return Err(err);
                }
            }
        }
        record_updates(&mut tally, &mut output, &progress, &mut stats)?;
        if wire_run::stop_requested(&node) {
            progress.finish();
            bail!("interrupted: stopped every service of the run");
        }
    }
    progress.finish();

    // Workers first: once they are gone, everything they published is in the learner's
    // buffer, and the learner's closing count can be checked against theirs.
    let mut unclean = fleet
        .children
        .stop_where(|role| matches!(role, Role::Worker(_)));
    unclean.extend(
        fleet
            .children
            .stop_where(|role| matches!(role, Role::Simulator(_))),
    );
    // Each worker's last report says it is closing; wait briefly for stragglers.
    let deadline = Instant::now() + GRACE;
    loop {
        tally.take_worker_reports(&worker_reports)?;
        if tally.workers_closed() == config.run.workers as usize || Instant::now() > deadline {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    unclean.extend(fleet.children.stop_where(|role| *role == Role::Learner));
    tally.take_learner_reports(&learner_reports)?;
    if !unclean.is_empty() {
        bail!("services did not stop cleanly: {}", unclean.join(", "));
    }
    let restarts = fleet.restarts;
    drop(fleet);
    drop(services);

    let finished = tally
        .finished
        .context("the learner finished without a report")?;
    let closing = tally
        .learner
        .filter(|r| r.kind == ReportKind::Closing)
        .context("the learner stopped without its closing report")?;
    let last = stats.unwrap_or_else(|| update_stats(&finished));
    let eval = Evaluation {
        mean_return: finished.eval_mean_return,
        mean_steps: finished.eval_mean_steps,
        terminated_fraction: f64::NAN,
    };
    let learned = tally.learner_banked.plus(&LearnerCounts::of(&closing));
    let (published, discarded) = tally.worker_totals();
    let lost = published.saturating_sub(learned.received);
    let mut summary = Summary::new(config, false, &last, &eval, output.wall_s());
    summary.stale_episodes = learned.stale;
    summary.dropped_episodes = learned.refused + lost;
    summary.episodes_published = published;
    summary.episodes_received = learned.received;
    summary.duplicate_episodes = learned.duplicates;
    summary.discarded_episodes = discarded;
    summary.lost_episodes = lost;
    summary.worker_restarts = restarts.worker;
    summary.simulator_restarts = restarts.simulator;
    summary.learner_restarts = restarts.learner;
    let parameters = read_parameters(out)?;
    output.finish(&summary, &parameters)?;
    Ok(summary)
}

/// Write the learner's update reports that arrived into `metrics.csv` and the progress bar.
fn record_updates(
    tally: &mut Tally,
    output: &mut RunOutput,
    progress: &Progress,
    stats: &mut Option<UpdateStats>,
) -> Result<()> {
    for report in tally.updates.drain(..) {
        let current = update_stats(&report);
        output.row(&current, None)?;
        progress.update(&current, output.wall_s());
        *stats = Some(current);
    }
    Ok(())
}

/// What a replacement changed for the run.
enum Replaced {
    /// A worker and its simulator were replaced; the learner goes on.
    WorkerPair,
    /// The learner continues from a checkpoint with these counters (`None`: from the start).
    LearnerWentBackTo(Option<UpdateStats>),
}

/// Why services were restarted, counted by the service that died.
#[derive(Clone, Copy, Debug, Default)]
struct Restarts {
    worker: u64,
    simulator: u64,
    learner: u64,
}

/// The run's child processes and how to start and replace them.
struct Fleet<'a> {
    config: &'a RunConfig,
    out: &'a Path,
    run: RunId,
    args: ServiceArgs,
    children: Children<Role>,
    /// `Some` in a deterministic run: where each worker's episodes start after an update.
    schedule: Option<Schedule>,
    /// How often each worker pair has been started.
    starts: Vec<u64>,
    /// Recent deaths of each service.
    deaths: BTreeMap<Role, VecDeque<Instant>>,
    restarts: Restarts,
}

impl<'a> Fleet<'a> {
    fn new(config: &'a RunConfig, out: &'a Path, run: RunId, spin_us: u64) -> Result<Self> {
        let schedule = if config.run.deterministic {
            let probe = config.env.build(None);
            let per_update = config
                .algorithm
                .with_learner(probe.as_ref(), EpisodesPerUpdate)
                .context("build the learner")?;
            Some(Schedule::new(config.run.workers, per_update))
        } else {
            None
        };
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
        })
    }

    /// Start the learner and every worker pair; `from` is the update of the checkpoint the
    /// learner continues from (`None`: a fresh start).
    fn start_all(&mut self, from: Option<u64>) -> Result<()> {
        self.start_learner(from.is_some())?;
        for worker in 0..self.config.run.workers {
            self.start_pair(worker, from.unwrap_or(0))?;
        }
        Ok(())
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
            None => *starts << EPISODE_RANGE_BITS,
        };
        *starts += 1;
        let which = vec!["--worker".into(), worker.to_string()];
        let mut sim_args = which.clone();
        sim_args.extend(["--first-episode".into(), first_episode.to_string()]);
        self.children
            .spawn(Role::Simulator(worker), "sim", &self.args, &sim_args)?;
        self.children
            .spawn(Role::Worker(worker), "worker", &self.args, &which)
    }

    /// Replace the service that exited (and what must go with it), after recording its
    /// death.
    fn replace(
        &mut self,
        exit: Exit<Role>,
        tally: &mut Tally,
        learner_reports: &Receiver<LearnerReport, ()>,
        worker_reports: &Receiver<WorkerReport, ()>,
    ) -> Result<Replaced> {
        self.note_death(&exit)?;
        match exit.role {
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
        tally.take_learner_reports(learner_reports)?;
        tally.take_worker_reports(worker_reports)?;
        let learner_goes = deterministic || exit.role == Role::Learner;
        if learner_goes {
            tally.bank_learner();
        }
        for worker in 0..self.config.run.workers {
            if stopping(&Role::Worker(worker)) || exit.role == Role::Worker(worker) {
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
        let now = Instant::now();
        let deaths = self.deaths.entry(exit.role).or_default();
        deaths.push_back(now);
        while deaths
            .front()
            .is_some_and(|t| now.duration_since(*t) > FAULT_WINDOW)
        {
            deaths.pop_front();
        }
        if deaths.len() >= MAX_DEATHS {
            bail!(
                "the {} died {} times within {} s (last: {}): its fault repeats, so the run is \
                 stopped; once the cause is fixed, `gprl run --resume {}` continues from the \
                 learner's last checkpoint",
                exit.role,
                deaths.len(),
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

/// The learner's episode counts, as one incarnation reported them.
#[derive(Clone, Copy, Debug, Default)]
struct LearnerCounts {
    received: u64,
    stale: u64,
    refused: u64,
    duplicates: u64,
}

impl LearnerCounts {
    fn of(report: &LearnerReport) -> Self {
        Self {
            received: report.received,
            stale: report.stale,
            refused: report.refused,
            duplicates: report.duplicates,
        }
    }

    fn plus(&self, other: &Self) -> Self {
        Self {
            received: self.received + other.received,
            stale: self.stale + other.stale,
            refused: self.refused + other.refused,
            duplicates: self.duplicates + other.duplicates,
        }
    }
}

/// What the services reported, across their incarnations.
#[derive(Default)]
struct Tally {
    /// Update reports not yet written to the metrics.
    updates: Vec<LearnerReport>,
    /// The latest report of the current learner incarnation.
    learner: Option<LearnerReport>,
    /// The counts of learner incarnations that are gone.
    learner_banked: LearnerCounts,
    finished: Option<LearnerReport>,
    /// The latest report of each worker's current incarnation.
    workers: BTreeMap<u32, WorkerReport>,
    /// Published and discarded by worker incarnations that are gone.
    banked_published: u64,
    banked_discarded: u64,
}

impl Tally {
    /// Read the learner's reports; its update reports wait in `updates`.
    fn take_learner_reports(&mut self, receiver: &Receiver<LearnerReport, ()>) -> Result<()> {
        while let Some(sample) = receiver.receive()? {
            let report = *sample.payload();
            match report.kind {
                ReportKind::Update => self.updates.push(report),
                ReportKind::Finished => self.finished = Some(report),
                ReportKind::Closing => {}
            }
            self.learner = Some(report);
        }
        Ok(())
    }

    fn take_worker_reports(&mut self, receiver: &Receiver<WorkerReport, ()>) -> Result<()> {
        while let Some(sample) = receiver.receive()? {
            let report = *sample.payload();
            self.workers.insert(report.worker, report);
        }
        Ok(())
    }

    fn bank_learner(&mut self) {
        if let Some(report) = self.learner.take() {
            self.learner_banked = self.learner_banked.plus(&LearnerCounts::of(&report));
        }
    }

    fn bank_worker(&mut self, worker: u32) {
        if let Some(report) = self.workers.remove(&worker) {
            self.banked_published += report.published;
            self.banked_discarded += report.discarded;
        }
    }

    fn workers_closed(&self) -> usize {
        self.workers.values().filter(|w| w.closing != 0).count()
    }

    /// Episodes published and discarded by every worker incarnation.
    fn worker_totals(&self) -> (u64, u64) {
        let current = self.workers.values();
        (
            self.banked_published + current.clone().map(|w| w.published).sum::<u64>(),
            self.banked_discarded + current.map(|w| w.discarded).sum::<u64>(),
        )
    }
}

/// The number of episodes each update of the configured algorithm consumes.
struct EpisodesPerUpdate;

impl LearnerVisitor for EpisodesPerUpdate {
    type Output = usize;

    fn visit<L: Learner + Send + 'static>(self, learner: L) -> usize {
        learner.batching().episodes_per_update
    }
}

fn update_stats(report: &LearnerReport) -> UpdateStats {
    UpdateStats {
        updates: report.updates,
        episodes: report.episodes,
        env_steps: report.env_steps,
        mean_return: report.mean_return,
        mean_steps: report.mean_steps,
        basis_size: report.basis_size as usize,
    }
}

/// The learned parameters the learner wrote when it reached the target.
fn read_parameters(out: &Path) -> Result<Vec<f64>> {
    let path = out.join("parameters.json");
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("read {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("parse {}", path.display()))
}
