//! What every run leaves behind in its output directory: `config.toml` (fully resolved),
//! `metrics.csv` (one row per update), `summary.json` (also for a run a signal stopped:
//! its `status` says so) and `parameters.json` (every learned number, for comparing runs
//! that must learn the same; a finished run's only).

use std::fs::{self, File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use gprl_rl::driver::UpdateStats;
use gprl_rl::evaluation::Evaluation;
use gprl_rl::solved::SolvedCriterion;
use gprl_wire::checkpoint;
use serde::Serialize;

use crate::config::RunConfig;
use crate::report::data::parse_metrics;

const METRICS_HEADER: &str = "step,episodes,env_steps,wall_s,mean_return,mean_steps,basis_size,\
                              eval_mean_return,eval_mean_steps,written_off_episodes,moved_slots,\
                              oldest_policy_version,newest_policy_version";

/// What an on-policy run's allotment did up to an update, over the learner's
/// incarnations (`docs/design.md` §3.2; 0 in process and off-policy).
#[derive(Clone, Copy, Debug, Default)]
pub struct AllotmentCounts {
    /// Allotted episodes of replaced workers' unfinished shares, written off.
    pub written_off: u64,
    /// Slots taken from a slow worker before it started them, given to another.
    pub moved: u64,
}

/// The learner's checkpoint inside a run's directory.
pub const CHECKPOINT_FILE: &str = "checkpoint.bin";

/// Every file a run writes into its directory (`run_id`: the services' runs).
pub const RUN_FILES: &[&str] = &[
    "config.toml",
    "metrics.csv",
    "summary.json",
    "parameters.json",
    CHECKPOINT_FILE,
    crate::supervisor::run::RUN_ID_FILE,
];

/// The files of one run, written as the run goes.
pub struct RunOutput {
    dir: PathBuf,
    metrics: BufWriter<File>,
    started: Instant,
    /// Wall-clock seconds of earlier segments of a resumed run.
    earlier_wall_s: f64,
}

/// `summary.json`: the run's outcome in one object.
#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    /// `finished` (the target reached) or `stopped` (a signal stopped the run first:
    /// `stopped` says how, and `gprl run --resume DIR` continues it).
    pub status: &'static str,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stopped: Option<Stopped>,
    pub preset: String,
    pub env: String,
    pub algorithm: String,
    pub seed: u64,
    pub workers: u32,
    pub envs_per_worker: u32,
    pub inprocess: bool,
    pub deterministic: bool,
    pub episodes: u64,
    pub gradient_steps: u64,
    pub env_steps: u64,
    pub wall_s: f64,
    pub env_steps_per_s: f64,
    /// Mean return of the last update's episodes.
    pub final_mean_return: f64,
    /// The final policy's greedy evaluation (null when none ran).
    pub eval_mean_return: Option<f64>,
    pub eval_mean_steps: Option<f64>,
    /// Fraction of the evaluation episodes that ended in a terminal state (for mountain
    /// car: reached the goal).
    pub eval_terminated_fraction: Option<f64>,
    pub eval_episodes: usize,
    pub basis_size: usize,
    /// Episodes an on-policy learner received for an older policy version and skipped.
    pub stale_episodes: u64,
    /// Allotted episodes of a replaced worker's unfinished share that an on-policy learner
    /// wrote off (arrived or not) and had the replacement collect again.
    pub written_off_episodes: u64,
    /// Allotted slots an on-policy learner took from a slow worker before it started them
    /// and gave to a worker whose share was done (`run.take_over_slots`); services only.
    pub moved_slots: u64,
    /// Episodes that were published but never learned from: refused at a boundary
    /// (malformed, non-finite, foreign run) or lost with a killed learner.
    pub dropped_episodes: u64,
    /// Episodes the learner refused as they arrived (malformed, non-finite, of another run
    /// or layout), counted in `dropped_episodes` too; services only.
    pub refused_episodes: u64,
    /// Worker pairs (a worker and its simulator) restarted because the worker died, and
    /// because the simulator died: a pair is always replaced whole.
    pub worker_restarts: u64,
    pub simulator_restarts: u64,
    /// Learners restarted from the latest checkpoint after one died.
    pub learner_restarts: u64,
    /// Complete episodes a worker did not publish because they were collected with a
    /// policy version a restarted learner no longer had.
    pub discarded_episodes: u64,
    /// Published episodes no learner counted: they were in a killed learner's buffer, or
    /// arrived after its last report.
    pub lost_episodes: u64,
    /// Unfinished episodes that died with a replaced worker pair (a simulator whose
    /// environment raised, a killed process): one per environment of the pair, as its
    /// worker last reported.
    pub episodes_lost_in_flight: u64,
    /// Episodes the workers reported publishing (a worker killed between sending an
    /// episode and its report is one short), and the learner received (services only; the
    /// in-process loop hands every episode over directly and reports its count).
    pub episodes_published: u64,
    pub episodes_received: u64,
    /// Episodes published by each worker index, over its incarnations (services only).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub episodes_published_by_worker: Vec<u64>,
    /// Episodes whose (worker, index) arrived more than once.
    pub duplicate_episodes: u64,
    /// Where the environment defines when it is solved (`mountain-car`: gymnasium's mean
    /// return ≥ −110 over 100 consecutive training episodes): the episode that ends the
    /// first such window, null while not solved. Absent for other environments.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub solved_at_episode: Option<Option<u64>>,
    /// Runs with joined rollout hosts (`--listen`): per joined host its workers and its
    /// published, forwarded and received episode counts (`gprl_bridge::status`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub hosts: Option<serde_json::Value>,
    /// Runs with joined rollout hosts: learner-host bridges replaced after one died (the
    /// replacement takes over the hosts and their counts, docs/bridge.md).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub bridge_restarts: Option<u64>,
    /// CPU seconds of every process of a multi-process run (absent in process).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub processes: Option<crate::supervisor::cpu::Processes>,
    #[serde(skip)]
    solved_criterion: Option<SolvedCriterion>,
}

/// How a run that did not reach its target was stopped.
#[derive(Clone, Debug, Serialize)]
pub struct Stopped {
    /// `SIGINT`, `SIGTERM` or `SIGHUP`.
    pub signal: &'static str,
    /// The update the checkpoint holds (null: none was written), where `gprl run
    /// --resume DIR` continues.
    pub checkpoint_update: Option<u64>,
}

/// The `summary.json` in `dir` of a run that reached its target: `None` when there is
/// none, it does not parse (half-written), or it says the run was stopped.
pub fn finished_summary(dir: &Path) -> Option<serde_json::Value> {
    let text = fs::read_to_string(dir.join("summary.json")).ok()?;
    let summary: serde_json::Value = serde_json::from_str(&text).ok()?;
    let stopped = summary
        .get("status")
        .is_some_and(|status| status == "stopped");
    (summary.is_object() && !stopped).then_some(summary)
}

impl Summary {
    /// The summary of a finished run; the fault counters start at zero.
    pub fn new(
        config: &RunConfig,
        inprocess: bool,
        last: &UpdateStats,
        eval: Option<&Evaluation>,
        wall_s: f64,
    ) -> Self {
        Self {
            status: "finished",
            stopped: None,
            preset: config.preset.clone(),
            env: config.run.env.clone(),
            algorithm: config.run.algorithm.clone(),
            seed: config.run.seed,
            workers: config.run.workers,
            envs_per_worker: config.run.envs_per_worker,
            inprocess,
            deterministic: config.run.deterministic,
            episodes: last.episodes,
            gradient_steps: last.updates,
            env_steps: last.env_steps,
            wall_s,
            env_steps_per_s: last.env_steps as f64 / wall_s.max(1e-9),
            final_mean_return: last.mean_return,
            eval_mean_return: eval.map(|e| e.mean_return),
            eval_mean_steps: eval.map(|e| e.mean_steps),
            eval_terminated_fraction: eval.map(|e| e.terminated_fraction),
            eval_episodes: config.evaluation.episodes,
            basis_size: last.basis_size,
            stale_episodes: 0,
            written_off_episodes: 0,
            moved_slots: 0,
            dropped_episodes: 0,
            refused_episodes: 0,
            worker_restarts: 0,
            simulator_restarts: 0,
            learner_restarts: 0,
            discarded_episodes: 0,
            lost_episodes: 0,
            episodes_lost_in_flight: 0,
            episodes_published: last.episodes,
            episodes_received: last.episodes,
            episodes_published_by_worker: Vec::new(),
            duplicate_episodes: 0,
            solved_at_episode: None,
            hosts: None,
            bridge_restarts: None,
            processes: None,
            solved_criterion: config.env.solved_criterion(),
        }
    }
}

impl RunOutput {
    /// Create `dir` (and its parents), write `config.toml` and the metrics header.
    pub fn create(dir: &Path, config: &RunConfig) -> Result<Self> {
        fs::create_dir_all(dir)
            .with_context(|| format!("create output directory {}", dir.display()))?;
        write_file(&dir.join("config.toml"), config.to_toml()?)?;
        let metrics_path = dir.join("metrics.csv");
        let file = File::create(&metrics_path)
            .with_context(|| format!("create {}", metrics_path.display()))?;
        let mut metrics = BufWriter::new(file);
        writeln!(metrics, "{METRICS_HEADER}")?;
        Ok(Self {
            dir: dir.to_owned(),
            metrics,
            started: Instant::now(),
            earlier_wall_s: 0.0,
        })
    }

    /// Reopen the output of a run resumed from the checkpoint of update `checkpointed`:
    /// rewrite `config.toml` (the target may have grown), keep the metrics rows up to that
    /// update, drop the rest (the resumed run writes them again), add the checkpoint's own
    /// row if no launcher lived to write it, and append from there.
    pub fn resume(
        dir: &Path,
        config: &RunConfig,
        checkpointed: &UpdateStats,
        earlier_wall_s: f64,
    ) -> Result<Self> {
        write_file(&dir.join("config.toml"), config.to_toml()?)?;
        let metrics_path = dir.join("metrics.csv");
        let (metrics, last_row) = reopen_metrics_up_to(&metrics_path, checkpointed.updates)?;
        let mut output = Self {
            dir: dir.to_owned(),
            metrics,
            started: Instant::now(),
            earlier_wall_s,
        };
        if last_row < checkpointed.updates {
            output.row(checkpointed, None, AllotmentCounts::default())?;
        }
        Ok(output)
    }

    /// Forget the metrics rows after update `updates`: the learner restarted from the
    /// checkpoint of that update and reports the later ones again.
    pub fn rewind(&mut self, updates: u64) -> Result<()> {
        self.metrics.flush().context("write metrics.csv")?;
        self.metrics = reopen_metrics_up_to(&self.dir.join("metrics.csv"), updates)?.0;
        Ok(())
    }

    /// The run's wall clock in seconds (across resumed segments).
    pub fn wall_s(&self) -> f64 {
        self.earlier_wall_s + self.started.elapsed().as_secs_f64()
    }

    /// Where the learner's checkpoint of this run lives.
    pub fn checkpoint_path(&self) -> PathBuf {
        self.dir.join(CHECKPOINT_FILE)
    }

    /// Append one metrics row; the evaluation columns stay empty when none ran, the
    /// policy versions when they are not known (a row restored from a checkpoint).
    pub fn row(
        &mut self,
        stats: &UpdateStats,
        eval: Option<&Evaluation>,
        allotment: AllotmentCounts,
    ) -> Result<()> {
        let (eval_return, eval_steps) = eval.map_or((String::new(), String::new()), |e| {
            (e.mean_return.to_string(), e.mean_steps.to_string())
        });
        let (oldest, newest) = stats
            .policy_versions
            .map_or((String::new(), String::new()), |v| {
                (v.oldest.to_string(), v.newest.to_string())
            });
        writeln!(
            self.metrics,
            "{},{},{},{:.3},{},{},{},{eval_return},{eval_steps},{},{},{oldest},{newest}",
            stats.updates,
            stats.episodes,
            stats.env_steps,
            self.wall_s(),
            stats.mean_return,
            stats.mean_steps,
            stats.basis_size,
            allotment.written_off,
            allotment.moved,
        )?;
        // Flushed per row: a run that is stopped keeps every row it reported.
        self.metrics.flush().context("write metrics.csv")
    }

    /// Write `summary.json` (with `solved_at_episode` from the metrics written) and
    /// `parameters.json`.
    pub fn finish(mut self, summary: &Summary, parameters: &[f64]) -> Result<()> {
        self.metrics.flush().context("write metrics.csv")?;
        let mut summary = summary.clone();
        if let Some(criterion) = summary.solved_criterion {
            let path = self.dir.join("metrics.csv");
            let text =
                fs::read_to_string(&path).with_context(|| format!("read {}", path.display()))?;
            let rows = parse_metrics(&text).with_context(|| format!("read {}", path.display()))?;
            let mut episodes_before = 0;
            let updates = rows.iter().map(|row| {
                let count = row.episodes - episodes_before.min(row.episodes);
                episodes_before = row.episodes;
                (count, row.mean_return)
            });
            summary.solved_at_episode = Some(criterion.solved_at(updates));
        }
        write_file(
            &self.dir.join("summary.json"),
            serde_json::to_string_pretty(&summary)? + "\n",
        )?;
        write_file(
            &self.dir.join("parameters.json"),
            serde_json::to_string(parameters)? + "\n",
        )
    }

    /// Write the `summary.json` of a run that `signal` stopped before its target: what it
    /// did so far, `status` `stopped`, and the update its checkpoint holds.
    /// `parameters.json` is a finished run's; one left from an earlier segment goes.
    pub fn finish_stopped(mut self, mut summary: Summary, signal: &'static str) -> Result<Summary> {
        self.metrics.flush().context("write metrics.csv")?;
        summary.status = "stopped";
        summary.stopped = Some(Stopped {
            signal,
            checkpoint_update: checkpoint::load_counters(&self.checkpoint_path())
                .ok()
                .map(|counters| counters.stats.updates),
        });
        let parameters = self.dir.join("parameters.json");
        match fs::remove_file(&parameters) {
            Ok(()) => {}
            Err(err) if err.kind() == std::io::ErrorKind::NotFound => {}
            Err(err) => {
                return Err(err).with_context(|| format!("remove {}", parameters.display()))
            }
        }
        write_file(
            &self.dir.join("summary.json"),
            serde_json::to_string_pretty(&summary)? + "\n",
        )?;
        Ok(summary)
    }
}

/// Keep the header and the rows of `metrics.csv` up to update `updates`, and open the
/// file for appending after them; also returns the last update kept (0 for none).
fn reopen_metrics_up_to(path: &Path, updates: u64) -> Result<(BufWriter<File>, u64)> {
    let old = fs::read_to_string(path).with_context(|| format!("read {}", path.display()))?;
    let step_of = |row: &str| {
        row.split(',')
            .next()
            .and_then(|step| step.parse::<u64>().ok())
    };
    let mut kept = String::from(METRICS_HEADER);
    let mut last = 0;
    for (row, step) in old
        .lines()
        .skip(1)
        .filter_map(|row| Some((row, step_of(row)?)))
        .filter(|&(_, step)| step <= updates)
    {
        kept.push('\n');
        kept.push_str(row);
        last = step;
    }
    kept.push('\n');
    write_file(path, kept)?;
    let file = OpenOptions::new()
        .append(true)
        .open(path)
        .with_context(|| format!("open {}", path.display()))?;
    Ok((BufWriter::new(file), last))
}

fn write_file(path: &Path, contents: String) -> Result<()> {
    fs::write(path, contents).with_context(|| format!("write {}", path.display()))
}
