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
//! - the bridge to joined rollout hosts: its replacement takes over the hosts, their
//!   worker slots and their counts from the ledger it left (docs/bridge.md);
//! - in a `--deterministic` run every episode is bound to the schedule, so any death
//!   restarts every service from the latest checkpoint (the learner writes one as it is
//!   stopped), which reproduces the uninterrupted run.
//!
//! A service that dies three times within ten seconds stops the run. On SIGINT, SIGTERM
//! or SIGHUP the launcher stops every child in the same order as at the end (the learner
//! checkpoints as it stops), writes a `summary.json` whose `status` is `stopped` (with the
//! signal and the checkpoint's update), cleans what they left, and fails with a message
//! that says how to resume. No file of the run remains in `/dev/shm` or `/tmp/iceoryx2`
//! either way.

use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use gprl_rl::algorithm::Algorithm;
use gprl_rl::algorithms::AlgorithmVisitor;
use gprl_rl::driver::UpdateStats;
use gprl_rl::Environment;
use gprl_wire::checkpoint::CheckpointCounters;
use gprl_wire::codec::snapshot_capacity;
use gprl_wire::messages::{ReportHeader, ReportKind, WorkerReport};
use gprl_wire::{run as wire_run, Limits, Receiver, RunId, RunServices, ServiceNames};

use super::cpu::Processes;
use super::fleet::{Fleet, Replaced, Role, GRACE};
use super::remote::RemoteHosts;
use super::tally::{LearnerCounts, Tally};
use crate::config::RunConfig;
use crate::output::{AllotmentCounts, RunOutput, Summary};
use crate::progress::Progress;

/// The file in the output directory that holds the run's id.
pub const RUN_ID_FILE: &str = "run_id";
/// How long the launcher sleeps between looks at its children when no report arrives.
const TICK: Duration = Duration::from_millis(50);
/// Run `config` as services, writing the run's files into `out`; with `resume`, continue
/// the run in `out` from its checkpoint.
pub fn run_services(
    config: &RunConfig,
    out: &Path,
    spin_us: u64,
    resumed: Option<CheckpointCounters>,
    remote: Option<RemoteHosts>,
) -> Result<Summary> {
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
    if resumed.is_some() {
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
    let result = supervise(config, out, run, spin_us, resumed, remote);
    // Whatever happened, the children are gone now (supervise's guard reaped them):
    // remove what a killed one could not, then the run's own domain.
    let cleaned = wire_run::clean_dead_nodes(run).and_then(|_| wire_run::release_domain(run));
    let summary = result?;
    cleaned.context("clean up the run's shared memory")?;
    Ok(summary)
}

/// The limits the run's services are created with: from the run's worker and environment
/// counts, its environment's step limit and dimensions, and its algorithm's largest
/// snapshot.
pub fn limits_of(config: &RunConfig) -> Result<Limits> {
    let probe = config.make_env()?;
    let snapshot_bytes = config.algorithm.visit(SnapshotCapacity {
        env: probe.as_ref(),
    })?;
    Ok(Limits {
        workers: config.run.workers,
        envs_per_worker: config.run.envs_per_worker,
        max_episode_steps: config.env.max_steps(),
        state_dim: probe.state_dim(),
        action_dim: probe.action_space().dim(),
        snapshot_bytes,
    })
}

/// The most bytes the configured learner's snapshots take encoded.
struct SnapshotCapacity<'a> {
    env: &'a dyn Environment,
}

impl AlgorithmVisitor for SnapshotCapacity<'_> {
    type Output = Result<usize>;

    fn visit<A: Algorithm>(self, config: &A::Config) -> Result<usize> {
        let learner = A::build(config, self.env).context("build the learner")?;
        Ok(snapshot_capacity(&learner)?)
    }
}

fn supervise(
    config: &RunConfig,
    out: &Path,
    run: RunId,
    spin_us: u64,
    resumed: Option<CheckpointCounters>,
    remote: Option<RemoteHosts>,
) -> Result<Summary> {
    let mut output = match &resumed {
        Some(counters) => RunOutput::resume(out, config, &counters.stats, counters.wall_s)?,
        None => RunOutput::create(out, config)?,
    };
    // The run's id names its shared-memory files: written first, so whoever watches the
    // run (the integration tests) can check that none is left behind.
    let id_path = out.join(RUN_ID_FILE);
    std::fs::write(&id_path, format!("{run}\n"))
        .with_context(|| format!("write {}", id_path.display()))?;
    let node = wire_run::node(run, "launcher")?;
    let names = ServiceNames::new(run);
    let mut limits = limits_of(config)?;
    if crate::faults::spare_episode_publisher() {
        limits.workers += 1;
    }
    let services =
        RunServices::create(&node, &names, limits).context("create the run's services")?;
    let learner_reports = services.learner_reports.receiver()?;
    let worker_reports = services.worker_reports.receiver()?;

    let joined = remote.is_some();
    let mut fleet = Fleet::new(config, out, run, spin_us, remote)?;
    fleet.start_all(resumed.as_ref().map(|c| c.stats.updates))?;
    let progress = Progress::new(config.target());
    let mut tally = Tally::default();
    let mut stats: Option<UpdateStats> = resumed.map(|c| c.stats);
    // Until the target (or a stop signal, which it returns); a failure on the way is told
    // to the joined hosts before the children are stopped.
    let supervised = (|| -> Result<Option<&'static str>> {
        while tally.finished.is_none() {
            learner_reports.wait(Duration::ZERO, TICK)?;
            tally.take_reports(&learner_reports)?;
            tally.take_reports(&worker_reports)?;
            for exit in fleet.children.reap()? {
                let replaced = fleet.replace(exit, &mut tally, &learner_reports, &worker_reports);
                // What the dead reported before they died counts, then the rewind.
                record_updates(&mut tally, &mut output, Some(&progress), &mut stats)?;
                match replaced {
                    Ok(Replaced::LearnerWentBackTo(from)) => {
                        // The learner went back to its checkpoint: so do the metrics.
                        output.rewind(from.as_ref().map_or(0, |s| s.updates))?;
                        stats = from;
                    }
                    Ok(Replaced::WorkerPair) => {}
                    Err(err) => return Err(err),
                }
            }
            record_updates(&mut tally, &mut output, Some(&progress), &mut stats)?;
            if tally.finished.is_none() && wire_run::stop_requested(&node) {
                // Stopped before the target: the services stop as at the end (the learner
                // checkpoints as it goes), and the summary says the run was stopped.
                return Ok(Some(wire_run::stop_signal().unwrap_or("SIGTERM")));
            }
        }
        Ok(None)
    })();
    progress.finish();
    let stopped_by = match supervised {
        Ok(stopped_by) => stopped_by,
        Err(err) => {
            fleet.fail_bridge(&err);
            return Err(err);
        }
    };

    // iceoryx2 lets a receiver reach a sender's samples only if it looked while the sender
    // was alive: a worker that started late and was stopped before the next look would
    // take its closing report with it. Every worker says hello as it starts; hear each
    // one before stopping them (docs/design.md §7.4). One not heard by the deadline has
    // not reached its handshake, so has published nothing.
    let workers = config.run.workers as usize;
    hear_workers_until(&mut tally, &worker_reports, |t| {
        t.workers_heard() == workers
    })?;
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
    // Then the joined hosts: the bridge stops them and forwards what they still send.
    unclean.extend(fleet.stop_bridge());
    // Each worker's last report says it is closing; wait briefly for stragglers.
    hear_workers_until(&mut tally, &worker_reports, |t| {
        t.workers_closed() == workers
    })?;
    unclean.extend(fleet.children.stop_where(|role| *role == Role::Learner));
    tally.take_reports(&learner_reports)?;
    // A stopped learner reports the updates it made since the last look, then stops.
    record_updates(&mut tally, &mut output, None, &mut stats)?;
    if !unclean.is_empty() {
        bail!("services did not stop cleanly: {}", unclean.join(", "));
    }
    let restarts = fleet.restarts;
    let reaped_cpu = fleet.children.reaped_cpu().to_vec();
    drop(fleet);
    drop(services);

    let finished = match stopped_by {
        Some(_) => None,
        None => Some(
            tally
                .finished
                .context("the learner finished without a report")?,
        ),
    };
    let closing = tally
        .learner
        .filter(|r| r.kind == ReportKind::Closing)
        .context("the learner stopped without its closing report")?;
    let last = stats
        .or_else(|| finished.map(|f| f.stats()))
        .unwrap_or_else(|| UpdateStats::none(closing.basis_size as usize));
    let eval = finished.and_then(|f| f.evaluation());
    let learned = tally.learner_banked.plus(&LearnerCounts::of(&closing));
    let (published, discarded) = tally.worker_totals();
    let lost = published.saturating_sub(learned.received);
    let mut summary = Summary::new(config, false, &last, eval.as_ref(), output.wall_s());
    summary.stale_episodes = learned.stale;
    summary.written_off_episodes = learned.written_off;
    summary.moved_slots = learned.moved;
    summary.episodes_published_by_worker = tally.published_by_worker(config.run.workers);
    summary.refused_episodes = learned.refused;
    summary.dropped_episodes = learned.refused + lost;
    summary.episodes_published = published;
    summary.episodes_received = learned.received;
    summary.duplicate_episodes = learned.duplicates;
    summary.discarded_episodes = discarded;
    summary.lost_episodes = lost;
    summary.episodes_lost_in_flight = tally.lost_in_flight;
    summary.worker_restarts = restarts.worker;
    summary.simulator_restarts = restarts.simulator;
    summary.learner_restarts = restarts.learner;
    summary.processes = Some(Processes::new(reaped_cpu, last.episodes));
    if joined {
        summary.hosts = Some(super::remote::hosts_of(out)?);
        summary.bridge_restarts = Some(restarts.bridge);
    }
    if let Some(signal) = stopped_by {
        return output.finish_stopped(summary, signal);
    }
    let parameters = read_parameters(out)?;
    output.finish(&summary, &parameters)?;
    Ok(summary)
}

/// Take the workers' reports until `done` says the tally has what it waits for, or for at
/// most GRACE.
fn hear_workers_until(
    tally: &mut Tally,
    reports: &Receiver<WorkerReport, ReportHeader>,
    done: impl Fn(&Tally) -> bool,
) -> Result<()> {
    let deadline = Instant::now() + GRACE;
    loop {
        tally.take_reports(reports)?;
        if done(tally) || Instant::now() > deadline {
            return Ok(());
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// Write the learner's update reports that arrived into `metrics.csv` and the progress
/// bar (while there is one).
fn record_updates(
    tally: &mut Tally,
    output: &mut RunOutput,
    progress: Option<&Progress>,
    stats: &mut Option<UpdateStats>,
) -> Result<()> {
    for report in tally.updates.drain(..) {
        let current = report.stats();
        let counts = tally.learner_banked.plus(&LearnerCounts::of(&report));
        let allotment = AllotmentCounts {
            written_off: counts.written_off,
            moved: counts.moved,
        };
        output.row(&current, report.evaluation().as_ref(), allotment)?;
        if let Some(progress) = progress {
            progress.update(&current, output.wall_s());
        }
        *stats = Some(current);
    }
    Ok(())
}

/// The learned parameters the learner wrote when it reached the target.
fn read_parameters(out: &Path) -> Result<Vec<f64>> {
    let path = out.join("parameters.json");
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("read {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("parse {}", path.display()))
}
