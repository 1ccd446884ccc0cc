//! `gprl run` across processes: the launcher creates every iceoryx2 service of the run
//! (it knows the worker count), starts one learner and, per worker, a simulator and a
//! rollout worker, turns the learner's reports into `metrics.csv` and the progress bar,
//! and when the learner reports the target reached, stops the workers, the simulators and
//! the learner in that order, checks that every published episode arrived, and writes
//! `summary.json`.
//!
//! On SIGINT or SIGTERM, or when a child exits unexpectedly, it stops every child, cleans
//! what they left, and fails with a clear message. No file of the run remains in
//! `/dev/shm` or `/tmp/iceoryx2` either way.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Duration;

use anyhow::{bail, Context, Result};
use gprl_rl::evaluation::Evaluation;
use gprl_rl::inprocess::UpdateStats;
use gprl_wire::messages::{LearnerReport, ReportKind, WorkerReport};
use gprl_wire::{run as wire_run, Limits, RunId, RunServices, ServiceNames};

use crate::config::RunConfig;
use crate::output::{RunOutput, Summary};
use crate::progress::Progress;
use crate::supervisor::{Children, ServiceArgs};

/// The file in the output directory that holds the run's id.
pub const RUN_ID_FILE: &str = "run_id";
/// How long the launcher sleeps between looks at its children when no report arrives.
const TICK: Duration = Duration::from_millis(50);
/// How long a child gets to stop after SIGTERM.
const GRACE: Duration = Duration::from_millis(1500);

/// What the learner and the workers reported, as the launcher saw it.
#[derive(Default)]
struct Reports {
    last_update: Option<LearnerReport>,
    finished: Option<LearnerReport>,
    closing: Option<LearnerReport>,
    workers: BTreeMap<u32, WorkerReport>,
}

/// Run `config` as services, writing the run's files into `out`.
pub fn run_services(config: &RunConfig, out: &Path, spin_us: u64) -> Result<Summary> {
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
    let result = supervise(config, out, run, spin_us);
    // Whatever happened, the children are gone now (supervise's guard reaped them):
    // remove what a killed one could not, then the run's own domain.
    let cleaned = wire_run::clean_dead_nodes(run).and_then(|_| wire_run::release_domain(run));
    let summary = result?;
    cleaned.context("clean up the run's shared memory")?;
    Ok(summary)
}

fn supervise(config: &RunConfig, out: &Path, run: RunId, spin_us: u64) -> Result<Summary> {
    let mut output = RunOutput::create(out, config)?;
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

    let service_args = ServiceArgs {
        run_id: run.to_string(),
        config: out.join("config.toml"),
        spin_us,
    };
    let mut children = Children::new(run, GRACE);
    children.spawn(
        "learner",
        "learner",
        &service_args,
        &["--out".into(), out.to_string_lossy().into_owned()],
    )?;
    for worker in 0..config.run.workers {
        let which = vec!["--worker".into(), worker.to_string()];
        children.spawn(&format!("simulator {worker}"), "sim", &service_args, &which)?;
        children.spawn(&format!("worker {worker}"), "worker", &service_args, &which)?;
    }

    let progress = Progress::new(config.target());
    let mut reports = Reports::default();
    let mut stats: Option<UpdateStats> = None;
    while reports.finished.is_none() {
        learner_reports.wait(Duration::ZERO, TICK)?;
        while let Some(sample) = learner_reports.receive()? {
            let report = *sample.payload();
            match report.kind {
                ReportKind::Update => {
                    let current = update_stats(&report);
                    output.row(&current, None)?;
                    progress.update(&current, output.wall_s());
                    stats = Some(current);
                    reports.last_update = Some(report);
                }
                ReportKind::Finished => reports.finished = Some(report),
                ReportKind::Closing => reports.closing = Some(report),
            }
        }
        drain_worker_reports(&worker_reports, &mut reports)?;
        if let Err(err) = children.check() {
            progress.finish();
            return Err(err);
        }
        if wire_run::stop_requested(&node) {
            progress.finish();
            bail!("interrupted: stopped every service of the run");
        }
    }
    progress.finish();

    // Workers first: once they are gone, everything they published is in the learner's
    // buffer, and the learner's closing count can be checked against theirs.
    let mut unclean = children.stop("worker");
    unclean.extend(children.stop("simulator"));
    // Each worker's last report says it is closing; wait briefly for stragglers.
    let deadline = std::time::Instant::now() + GRACE;
    loop {
        drain_worker_reports(&worker_reports, &mut reports)?;
        let closed = reports.workers.values().filter(|w| w.closing != 0).count();
        if closed == config.run.workers as usize || std::time::Instant::now() > deadline {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    unclean.extend(children.stop("learner"));
    while reports.closing.is_none() {
        let Some(sample) = learner_reports.receive()? else {
            break;
        };
        if sample.payload().kind == ReportKind::Closing {
            reports.closing = Some(*sample.payload());
        }
    }
    if !unclean.is_empty() {
        bail!("services did not stop cleanly: {}", unclean.join(", "));
    }
    drop(children);
    drop(services);

    let finished = reports
        .finished
        .context("the learner finished without a report")?;
    let closing = reports
        .closing
        .context("the learner stopped without its closing report")?;
    let last = stats.unwrap_or_else(|| update_stats(&finished));
    let eval = Evaluation {
        mean_return: finished.eval_mean_return,
        mean_steps: finished.eval_mean_steps,
        terminated_fraction: f64::NAN,
    };
    let published: u64 = reports.workers.values().map(|w| w.published).sum();
    let mut summary = Summary::new(config, false, &last, &eval, output.wall_s());
    summary.stale_episodes = closing.stale;
    summary.dropped_episodes = published.saturating_sub(closing.received) + closing.refused;
    summary.episodes_published = published;
    summary.episodes_received = closing.received;
    summary.duplicate_episodes = closing.duplicates;
    let parameters = read_parameters(out)?;
    output.finish(&summary, &parameters)?;
    Ok(summary)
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

fn drain_worker_reports(
    receiver: &gprl_wire::Receiver<WorkerReport, ()>,
    reports: &mut Reports,
) -> Result<()> {
    while let Some(sample) = receiver.receive()? {
        let report = *sample.payload();
        reports.workers.insert(report.worker, report);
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
