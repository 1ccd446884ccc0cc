//! `gprl run PRESET`: resolve the configuration, then train, in this process
//! (`--inprocess`) or across simulator, worker and learner processes.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::Args;
use gprl_rl::algorithm::{Algorithm, Learner};
use gprl_rl::algorithms::AlgorithmVisitor;
use gprl_rl::config::ConfigError;
use gprl_rl::driver::{self, Ended, Transport, UpdateStats};
use gprl_rl::env::Environment;
use gprl_rl::evaluation::Evaluation;
use gprl_rl::inprocess::Rollouts;
use gprl_rl::Episode;
use gprl_wire::checkpoint::{self, LearnerCheckpoint};
use gprl_wire::run as wire_run;

use crate::config::{self, Overrides, RunConfig};
use crate::exit::bad_input;
use crate::output::{
    finished_summary, AllotmentCounts, RunOutput, Summary, CHECKPOINT_FILE, RUN_FILES,
};
use crate::progress::Progress;

#[derive(Args)]
pub struct RunArgs {
    /// A preset name (`gprl presets` lists them) or a path to a TOML file.
    #[arg(required_unless_present = "resume", conflicts_with = "resume")]
    pub preset: Option<String>,
    /// Continue the run in DIR from its checkpoint (its config.toml, plus any flags given).
    #[arg(long, value_name = "DIR")]
    pub resume: Option<PathBuf>,
    /// Run the whole loop in this process instead of starting services.
    #[arg(long)]
    pub inprocess: bool,
    /// Rollout workers (each with its own simulator).
    #[arg(long)]
    pub workers: Option<u32>,
    /// Environments hosted by each simulator.
    #[arg(long)]
    pub envs_per_worker: Option<u32>,
    /// Episodes per gradient step (sets `algorithm.episodes_per_step`).
    #[arg(long)]
    pub episodes_per_step: Option<u64>,
    /// Stop after this many gradient steps.
    #[arg(long, conflicts_with = "episodes")]
    pub steps: Option<u64>,
    /// Stop after this many episodes.
    #[arg(long)]
    pub episodes: Option<u64>,
    #[arg(long)]
    pub seed: Option<u64>,
    /// Consume episodes in schedule order, so that services reproduce `--inprocess`.
    #[arg(long)]
    pub deterministic: bool,
    /// Microseconds a service polls for its next message before it sleeps on an event.
    #[arg(long, default_value_t = 20, hide = true)]
    pub spin_us: u64,
    /// Output directory (default: runs/PRESET-seedS-TIME). One that holds a run already
    /// is refused unless `--overwrite` is given.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Replace the run in `--out` (its files are removed first).
    #[arg(long, conflicts_with = "resume")]
    pub overwrite: bool,
    /// Override one configuration key, e.g. `--set algorithm.forgetting=0.99`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// A TOML file merged over the preset.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Rollout hosts that join this run (`--listen`).
    #[command(flatten)]
    pub listen: crate::commands::join::ListenArgs,
}

impl RunArgs {
    fn overrides(&self) -> Overrides {
        Overrides {
            config_file: self.config.clone(),
            set: self.set.clone(),
            seed: self.seed,
            episodes: self.episodes,
            steps: self.steps,
            workers: self.workers,
            envs_per_worker: self.envs_per_worker,
            episodes_per_step: self.episodes_per_step,
            deterministic: self.deterministic,
        }
    }
}

pub fn run(mut args: RunArgs) -> Result<()> {
    // A file that grows past the size limit (`ulimit -f`) fails its write (EFBIG) instead
    // of killing the process (SIGXFSZ): the run then stops with the reason and keeps its
    // last good checkpoint. The services inherit the ignored signal.
    // SAFETY: setting a signal's disposition to SIG_IGN has no memory-safety preconditions.
    unsafe { libc::signal(libc::SIGXFSZ, libc::SIG_IGN) };
    // SIGINT, SIGTERM and SIGHUP stop the run between updates, with a checkpoint and a
    // summary that says so, from here on (a run with services hands them on to the
    // launcher's node as it is made).
    wire_run::handle_stop_signals();
    let remote = args.listen.remote_hosts(args.workers)?;
    if let Some((_, total)) = &remote {
        if args.inprocess || args.resume.is_some() {
            return Err(bad_input(
                "--listen runs services afresh: drop --inprocess and --resume",
            ));
        }
        args.workers = Some(*total);
    }
    let (config, out, resume) = match (&args.preset, &args.resume) {
        (Some(preset), None) => {
            let config = config::resolve(preset, &args.overrides())?;
            let out = args.out.clone().unwrap_or_else(|| default_out_dir(&config));
            (config, out, None)
        }
        (None, Some(dir)) => {
            if args.out.as_ref().is_some_and(|out| out != dir) {
                return Err(bad_input("--resume DIR writes into DIR: drop --out"));
            }
            let checkpoint = dir.join(CHECKPOINT_FILE);
            if !checkpoint.is_file() {
                return Err(bad_input(format!(
                    "--resume {}: no checkpoint {}",
                    dir.display(),
                    checkpoint.display()
                )));
            }
            // A truncated, corrupted or incompatible checkpoint is bad input: refused
            // before anything runs, the file left as it is.
            let counters = checkpoint::load_counters(&checkpoint)
                .map_err(|err| bad_input(format!("--resume {}: {err}", dir.display())))?;
            let stored = dir.join("config.toml").to_string_lossy().into_owned();
            let mut config = config::resolve(&stored, &args.overrides())?;
            refuse_learner_changes(&config::resolve(&stored, &Overrides::default())?, &config)
                .map_err(|reason| bad_input(format!("--resume {}: {reason}", dir.display())))?;
            // The run's name, not the path of its config.toml.
            config.preset = counters.preset.clone();
            (config, dir.clone(), Some(counters))
        }
        _ => unreachable!("clap requires exactly one of PRESET and --resume"),
    };
    if let Some((hosts, _)) = &remote {
        hosts.check_open_slots(&config)?;
    }
    check_fit(&config)?;
    if resume.is_none() {
        prepare_output_dir(&out, args.overwrite)?;
    }
    check_writable(&out, &config, args.inprocess)?;
    let summary = if args.inprocess {
        run_inprocess(config, &out, resume.is_some())?
    } else {
        let remote = remote.map(|(hosts, _)| hosts);
        crate::supervisor::run::run_services(&config, &out, args.spin_us, resume, remote)?
    };
    if let Some(stopped) = &summary.stopped {
        let at = stopped.checkpoint_update.map_or_else(
            || "no checkpoint yet".to_owned(),
            |update| format!("checkpoint at update {update}"),
        );
        bail!(
            "interrupted ({}): stopped the run ({at}; summary.json says `stopped`); \
             `gprl run --resume {}` continues it from its latest checkpoint",
            stopped.signal,
            out.display()
        );
    }
    println!(
        "{}: {} episodes, {} steps, eval mean return {:.2}, eval mean steps {:.1} -> {}",
        summary.preset,
        summary.episodes,
        summary.gradient_steps,
        summary.eval_mean_return.unwrap_or(f64::NAN),
        summary.eval_mean_steps.unwrap_or(f64::NAN),
        out.display()
    );
    Ok(())
}

/// The checkpoint holds the learner as its configuration built it: a resume that asks
/// for another environment or algorithm configuration (`--set env.…`, `--set
/// algorithm.…`, `--episodes-per-step`, `--config`) would not get it, so it is refused,
/// naming the first key that differs. The target, the worker layout, the evaluation, the
/// checkpoint interval and the seed may change.
fn refuse_learner_changes(stored: &RunConfig, asked: &RunConfig) -> Result<(), String> {
    let table = |config: &RunConfig| -> Result<toml::Table, String> {
        let text = config.to_toml().map_err(|err| err.to_string())?;
        text.parse::<toml::Table>().map_err(|err| err.to_string())
    };
    let (stored, asked) = (table(stored)?, table(asked)?);
    let part = |table: &toml::Table, key: &str| table.get(key).cloned();
    let run_key =
        |table: &toml::Table, key: &str| table.get("run").and_then(|run| run.get(key)).cloned();
    let parts = [
        ("run.env", run_key(&stored, "env"), run_key(&asked, "env")),
        (
            "run.algorithm",
            run_key(&stored, "algorithm"),
            run_key(&asked, "algorithm"),
        ),
        ("env", part(&stored, "env"), part(&asked, "env")),
        (
            "algorithm",
            part(&stored, "algorithm"),
            part(&asked, "algorithm"),
        ),
    ];
    for (key, was, now) in parts {
        if let Some((key, was, now)) = first_difference(key, was.as_ref(), now.as_ref()) {
            return Err(format!(
                "`{key}` cannot change when a run is resumed (its checkpoint's learner was \
                 built with {was}, this asks for {now}); start a new run to change it"
            ));
        }
    }
    Ok(())
}

/// The first dotted key under `key` where `was` and `now` differ, with both values
/// (`none` for a key one of them lacks).
fn first_difference(
    key: &str,
    was: Option<&toml::Value>,
    now: Option<&toml::Value>,
) -> Option<(String, String, String)> {
    use toml::Value;
    match (was, now) {
        (Some(Value::Table(was)), Some(Value::Table(now))) => {
            let mut keys: Vec<&String> = was.keys().chain(now.keys()).collect();
            keys.sort();
            keys.dedup();
            keys.into_iter().find_map(|inner| {
                first_difference(&format!("{key}.{inner}"), was.get(inner), now.get(inner))
            })
        }
        (was, now) if was == now => None,
        (was, now) => {
            let text = |value: Option<&Value>| value.map_or("none".to_owned(), Value::to_string);
            Some((key.to_owned(), text(was), text(now)))
        }
    }
}

/// Make the configured environment once and build the learner for it: an environment that
/// cannot be made, or whose spaces do not fit the algorithm, exits 2 before anything
/// starts.
fn check_fit(config: &RunConfig) -> Result<()> {
    struct Fits<'a>(&'a dyn Environment);
    impl AlgorithmVisitor for Fits<'_> {
        type Output = Result<(), ConfigError>;
        fn visit<A: Algorithm>(self, algorithm: &A::Config) -> Self::Output {
            A::build(algorithm, self.0).map(drop)
        }
    }
    let env = config.make_env()?;
    config
        .algorithm
        .visit(Fits(env.as_ref()))
        .map_err(|err| bad_input(err.to_string()))
}

/// Refuse an output directory that holds a run (a run never destroys another's results)
/// unless told to overwrite it; then remove that run's files, and only those.
fn prepare_output_dir(out: &Path, overwrite: bool) -> Result<()> {
    let Some(found) = run_in(out) else {
        return Ok(());
    };
    if !overwrite {
        return Err(bad_input(format!(
            "--out {}: holds a run already ({found}); pass --overwrite to replace it, \
             `--resume {}` to continue it, or choose another --out",
            out.display(),
            out.display()
        )));
    }
    for name in RUN_FILES {
        let path = out.join(name);
        match std::fs::remove_file(&path) {
            Ok(()) => {}
            Err(err) if err.kind() == std::io::ErrorKind::NotFound => {}
            Err(err) => return Err(err).with_context(|| format!("remove {}", path.display())),
        }
    }
    Ok(())
}

/// What run `dir` holds, if any: its preset and how far it got.
fn run_in(dir: &Path) -> Option<String> {
    if !RUN_FILES.iter().any(|name| dir.join(name).is_file()) {
        return None;
    }
    let preset = std::fs::read_to_string(dir.join("config.toml"))
        .ok()
        .and_then(|text| {
            let first = text.lines().next()?;
            Some(first.split('`').nth(1)?.to_owned())
        })
        .unwrap_or_else(|| "unknown preset".to_owned());
    let state = if let Some(summary) = finished_summary(dir) {
        format!(
            "finished: {} episodes, {} updates",
            summary["episodes"], summary["gradient_steps"]
        )
    } else if let Ok(counters) = checkpoint::load_counters(&dir.join(CHECKPOINT_FILE)) {
        format!("stopped, checkpoint at update {}", counters.stats.updates)
    } else {
        "incomplete, without a checkpoint".to_owned()
    };
    Some(format!("`{preset}`, {state}"))
}

/// Fail before anything starts when the output directory cannot take the run's files:
/// a path through a file, a directory this process may not write, a file size limit
/// (`ulimit -f`) smaller than the services' files in `/dev/shm`, or less free space than
/// the run's checkpoint. What still
/// fails mid-run (the disk filling up) stops the run with the reason; the checkpoint is
/// written to a temporary file and renamed, so the last good one stays.
fn check_writable(out: &Path, config: &RunConfig, inprocess: bool) -> Result<()> {
    let refuse = |reason: String| bad_input(format!("--out {}: {reason}", out.display()));
    std::fs::create_dir_all(out).map_err(|err| refuse(format!("cannot be created: {err}")))?;
    let probe = out.join(format!(".gprl-write-test-{}", std::process::id()));
    let written = std::fs::write(&probe, b"gprl");
    let _ = std::fs::remove_file(&probe);
    written.map_err(|err| refuse(format!("cannot be written: {err}")))?;
    // The services' segments in /dev/shm are files, which the file size limit bounds as
    // well: under it, every service would fail as it starts. (A checkpoint over the
    // limit fails mid-run, and the previous one stays.)
    let limits = crate::supervisor::run::limits_of(config)?;
    if !inprocess {
        let shm = gprl_wire::shm::need(&limits);
        // SAFETY: getrlimit writes into the struct we own.
        let mut limit: libc::rlimit = unsafe { std::mem::zeroed() };
        if unsafe { libc::getrlimit(libc::RLIMIT_FSIZE, &mut limit) } == 0
            && limit.rlim_cur != libc::RLIM_INFINITY
            && limit.rlim_cur < shm
        {
            return Err(refuse(format!(
                "the file size limit (ulimit -f) is {} bytes, and this run's shared-memory \
                 files take up to {shm}",
                limit.rlim_cur
            )));
        }
    }
    // The largest file in the output directory is the checkpoint, which holds at least
    // the learner's largest snapshot.
    let need = limits.snapshot_bytes as u64 + 4096;
    if let Some(free) = gprl_wire::shm::free_bytes(out) {
        if free < need {
            return Err(refuse(format!(
                "{free} bytes are free there, and this run's checkpoint takes up to {need}"
            )));
        }
    }
    Ok(())
}

fn default_out_dir(config: &RunConfig) -> PathBuf {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let name = Path::new(&config.preset)
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("run");
    PathBuf::from("runs").join(format!("{name}-seed{}-{secs}", config.run.seed))
}

/// Train in this process with the configured worker layout and write the run's files
/// into `out`; with `resume`, continue from the checkpoint in `out`.
pub fn run_inprocess(config: RunConfig, out: &Path, resume: bool) -> Result<Summary> {
    let algorithm = config.algorithm.clone();
    algorithm.visit(InProcess {
        config,
        out,
        resume,
    })
}

struct InProcess<'a> {
    config: RunConfig,
    out: &'a Path,
    resume: bool,
}

impl AlgorithmVisitor for InProcess<'_> {
    type Output = Result<Summary>;

    fn visit<A: Algorithm>(self, algorithm: &A::Config) -> Result<Summary> {
        let Self {
            config,
            out,
            resume,
        } = self;
        let fresh = A::build(algorithm, config.make_env()?.as_ref())
            .map_err(|err| bad_input(err.to_string()))?;
        let (mut learner, resumed, output) = if resume {
            let checkpoint = checkpoint::load_learner(&out.join(CHECKPOINT_FILE), &fresh)?;
            let output = RunOutput::resume(out, &config, &checkpoint.stats, checkpoint.wall_s)?;
            (checkpoint.learner, Some(checkpoint.stats), output)
        } else {
            (fresh, None, RunOutput::create(out, &config)?)
        };
        let mut envs: Vec<Box<dyn Environment>> = (0..config.run.workers)
            .map(|worker| config.make_worker_env(worker))
            .collect::<Result<_>>()?;
        let mut files = RunFiles {
            rollouts: Rollouts::new(
                &mut envs,
                config.run.seed,
                A::batching(algorithm).episodes_per_update,
            ),
            output,
            progress: Progress::new(config.target()),
            config: &config,
            evaluation: None,
        };
        let ended = driver::drive(
            &mut learner,
            &mut files,
            &config.cadence(),
            Some(&mut config.evaluator()?),
            resumed,
        );
        files.progress.finish();
        match ended.context("training failed")? {
            Ended::Reached(last) => {
                let summary = Summary::new(
                    &config,
                    true,
                    &last,
                    files.evaluation.as_ref(),
                    files.output.wall_s(),
                );
                files.output.finish(&summary, &learner.parameters())?;
                Ok(summary)
            }
            // Stopped by a signal between updates; the driver checkpointed the last one.
            Ended::Stopped(last) => {
                let last = last.unwrap_or_else(|| UpdateStats::none(learner.basis_size()));
                let wall_s = files.output.wall_s();
                let summary = Summary::new(&config, true, &last, None, wall_s);
                let signal = wire_run::stop_signal().unwrap_or("SIGTERM");
                files.output.finish_stopped(summary, signal)
            }
        }
    }
}

/// The in-process run's transport: its episodes from [`Rollouts`], its updates into the
/// run's files and the progress bar.
struct RunFiles<'a, L: Learner> {
    rollouts: Rollouts<'a, L>,
    output: RunOutput,
    progress: Progress,
    config: &'a RunConfig,
    /// The final policy's evaluation, once the target is reached.
    evaluation: Option<Evaluation>,
}

impl<L: Learner> Transport<L> for RunFiles<'_, L> {
    type Error = anyhow::Error;

    fn publish(&mut self, version: u64, snapshot: L::Snapshot) -> Result<()> {
        self.rollouts.publish(version, snapshot);
        Ok(())
    }

    /// `None` once SIGINT, SIGTERM or SIGHUP has arrived: the run stops between updates.
    fn next_batch(&mut self, update: u64) -> Result<Option<Vec<Episode>>> {
        if wire_run::stop_signal().is_some() {
            return Ok(None);
        }
        Ok(Some(self.rollouts.batch(update)?))
    }

    fn take_learned(&mut self) -> Option<L::Snapshot> {
        self.rollouts.take_learned()
    }

    fn updated(
        &mut self,
        _learner: &L,
        stats: &UpdateStats,
        evaluation: Option<&Evaluation>,
    ) -> Result<()> {
        self.output
            .row(stats, evaluation, AllotmentCounts::default())?;
        self.progress.update(stats, self.output.wall_s());
        Ok(())
    }

    fn checkpoint(&mut self, learner: &L, stats: &UpdateStats) -> Result<()> {
        let state = LearnerCheckpoint {
            preset: self.config.preset.clone(),
            stats: stats.clone(),
            wall_s: self.output.wall_s(),
            learner,
        };
        Ok(checkpoint::save(&self.output.checkpoint_path(), &state)?)
    }

    fn finished(
        &mut self,
        _learner: &L,
        _stats: &UpdateStats,
        evaluation: Option<&Evaluation>,
    ) -> Result<()> {
        self.evaluation = evaluation.copied();
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn value(text: &str) -> toml::Value {
        toml::Value::Table(text.parse().expect("TOML"))
    }

    #[test]
    fn the_first_key_that_differs_is_named_with_both_values() {
        let was = value("learning_rate = 0.1\n[policy]\nsigma = 0.5\nlayers = [1, 2]\n");
        assert_eq!(first_difference("algorithm", Some(&was), Some(&was)), None);
        let now = value("learning_rate = 0.1\n[policy]\nsigma = 0.7\nlayers = [1, 2]\n");
        assert_eq!(
            first_difference("algorithm", Some(&was), Some(&now)),
            Some(("algorithm.policy.sigma".into(), "0.5".into(), "0.7".into()))
        );
        let more = value(
            "learning_rate = 0.1\nforgetting = 0.9\n[policy]\nsigma = 0.5\nlayers = [1, 2]\n",
        );
        assert_eq!(
            first_difference("algorithm", Some(&was), Some(&more)),
            Some(("algorithm.forgetting".into(), "none".into(), "0.9".into()))
        );
    }

    #[test]
    fn a_resume_may_change_the_target_and_the_evaluation_but_not_the_learner() {
        let stored = config::resolve("pole-reinforce", &Overrides::default()).expect("preset");
        let longer = config::resolve(
            "pole-reinforce",
            &Overrides {
                steps: Some(1000),
                set: vec!["evaluation.episodes=3".into()],
                ..Overrides::default()
            },
        )
        .expect("preset");
        assert_eq!(refuse_learner_changes(&stored, &longer), Ok(()));
        let other = config::resolve(
            "pole-reinforce",
            &Overrides {
                episodes_per_step: Some(7),
                ..Overrides::default()
            },
        )
        .expect("preset");
        let refused = refuse_learner_changes(&stored, &other).expect_err("refused");
        assert!(
            refused.contains("`algorithm.episodes_per_step` cannot change")
                && refused.contains("7"),
            "{refused}"
        );
    }
}
