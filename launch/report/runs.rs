//! Runs as a cache of results: a run is named by its preset, the overrides that differ
//! from the preset, and its seed, and lives in an ordinary run directory
//! (`ROOT/PRESET/OVERRIDES/seedS`). A run is **complete** when its `config.toml` is the
//! configuration this binary resolves for it and its `summary.json` (written last) parses
//! and says the run finished (a run stopped by a signal writes one with `status`
//! `stopped`); complete runs are never run again, a stopped one is resumed from its
//! checkpoint, anything else is run from scratch.
//!
//! Runs are `gprl run … --inprocess` child processes of this executable, as many at once
//! as there are cores: a run that is interrupted (Ctrl-C reaches the whole process group;
//! a sweep that dies sends its runs SIGTERM) stops with a checkpoint and a `stopped`
//! summary, which the next sweep resumes; one killed outright is made again.

use std::collections::{BTreeMap, HashSet, VecDeque};
use std::fs;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Mutex;
use std::time::Instant;

use anyhow::{anyhow, bail, Context, Result};
use toml::{Table, Value};

use crate::config::{self, Overrides};
use crate::exit::bad_input;

/// One run to have: a preset, `--set` overrides in order, a seed and optionally a target
/// that replaces the preset's.
#[derive(Clone, Debug, PartialEq)]
pub struct RunSpec {
    pub preset: String,
    pub sets: Vec<String>,
    pub seed: u64,
    pub episodes: Option<u64>,
    pub steps: Option<u64>,
}

impl RunSpec {
    pub fn new(preset: &str, sets: &[&str], seed: u64) -> Self {
        Self {
            preset: preset.to_owned(),
            sets: sets.iter().map(|s| (*s).to_owned()).collect(),
            seed,
            episodes: None,
            steps: None,
        }
    }

    pub fn episodes(mut self, episodes: u64) -> Self {
        self.episodes = Some(episodes);
        self.steps = None;
        self
    }

    pub fn steps(mut self, steps: u64) -> Self {
        self.steps = Some(steps);
        self.episodes = None;
        self
    }

    fn overrides(&self, sets: Vec<String>) -> Overrides {
        Overrides {
            set: sets,
            seed: Some(self.seed),
            episodes: self.episodes,
            steps: self.steps,
            ..Overrides::default()
        }
    }
}

/// A run with its directory and the configuration it resolves to.
#[derive(Clone, Debug)]
pub struct PlannedRun {
    pub spec: RunSpec,
    /// The overrides that change the preset, sorted by key: the run's name.
    pub sets: Vec<String>,
    pub dir: PathBuf,
    config_toml: String,
}

impl PlannedRun {
    /// Whether the directory holds this run, finished (a run a signal stopped has a
    /// summary too, which says `stopped`: it is not complete).
    pub fn is_complete(&self) -> bool {
        self.has_this_config() && crate::output::finished_summary(&self.dir).is_some()
    }

    /// Whether the directory's `config.toml` is this run's.
    fn has_this_config(&self) -> bool {
        fs::read_to_string(self.dir.join("config.toml")).is_ok_and(|text| text == self.config_toml)
    }

    /// Whether the directory holds this run, stopped by a signal with a checkpoint to
    /// continue from.
    fn is_stopped(&self) -> bool {
        let stopped = fs::read_to_string(self.dir.join("summary.json"))
            .ok()
            .and_then(|text| serde_json::from_str::<serde_json::Value>(&text).ok())
            .is_some_and(|summary| summary["status"] == "stopped");
        self.has_this_config() && stopped && self.dir.join(crate::output::CHECKPOINT_FILE).is_file()
    }

    /// A rough CPU cost, only to start the longest runs first (so that no long run is
    /// left alone on one core at the end). Per episode or update, as measured by
    /// `gprl report --seeds 1`: a marginal-likelihood fit each step ≈ 0.3 s, a GP-Q
    /// episode ≈ 0.02–0.06 s (one GP per action: twice), anything else ≈ 1 ms.
    pub fn estimated_cost(&self) -> f64 {
        let table: Table = self.config_toml.parse().unwrap_or_default();
        let get = |section: &str, key: &str| table.get(section).and_then(|t| t.get(key));
        let length = get("run", "episodes")
            .or_else(|| get("run", "steps"))
            .and_then(Value::as_integer)
            .unwrap_or(1) as f64;
        let per_unit = match get("run", "algorithm").and_then(Value::as_str) {
            Some("gp-reinforce")
                if get("algorithm", "fit_hyperparameters").and_then(Value::as_bool)
                    == Some(true) =>
            {
                0.3
            }
            Some("gp-q")
                if get("algorithm", "action_kernel").and_then(Value::as_str)
                    == Some("independent") =>
            {
                0.06
            }
            Some("gp-q") => 0.03,
            Some("gp-reinforce") => 0.01,
            _ => 0.001,
        };
        length * per_unit
    }

    /// The `gprl run` arguments that make this run.
    fn arguments(&self) -> Vec<String> {
        let mut args = vec![
            "run".to_owned(),
            self.spec.preset.clone(),
            "--inprocess".to_owned(),
            "--seed".to_owned(),
            self.spec.seed.to_string(),
            "--out".to_owned(),
            self.dir.to_string_lossy().into_owned(),
        ];
        if let Some(episodes) = self.spec.episodes {
            args.extend(["--episodes".to_owned(), episodes.to_string()]);
        }
        if let Some(steps) = self.spec.steps {
            args.extend(["--steps".to_owned(), steps.to_string()]);
        }
        for set in &self.sets {
            args.extend(["--set".to_owned(), set.clone()]);
        }
        args
    }
}

/// Resolve `spec` (every error is bad input, before anything runs) and place it under
/// `root`.
pub fn plan(root: &Path, spec: RunSpec) -> Result<PlannedRun> {
    let preset_config = config::resolve(&spec.preset, &Overrides::default())?;
    let preset_table: Table = preset_config
        .to_toml()?
        .parse()
        .context("read back the resolved preset")?;
    // The last value of each key wins, as in `gprl run`; a value the preset already has
    // changes nothing and is left out of the name.
    let mut by_key: BTreeMap<String, Value> = BTreeMap::new();
    for pair in &spec.sets {
        let (key, value) = pair
            .split_once('=')
            .ok_or_else(|| bad_input(format!("--set {pair}: expected key=value")))?;
        by_key.insert(key.trim().to_owned(), config::parse_value(value.trim()));
    }
    let sets: Vec<String> = by_key
        .into_iter()
        .filter(|(key, value)| lookup(&preset_table, key).is_none_or(|old| !same(old, value)))
        .map(|(key, value)| format!("{key}={}", value_text(&value)))
        .collect();
    let config = config::resolve(&spec.preset, &spec.overrides(sets.clone()))?;
    let mut name_parts = sets.clone();
    if spec
        .episodes
        .is_some_and(|n| preset_config.run.episodes != Some(n))
    {
        name_parts.insert(0, format!("episodes={}", spec.episodes.unwrap_or_default()));
    }
    if spec
        .steps
        .is_some_and(|n| preset_config.run.steps != Some(n))
    {
        name_parts.insert(0, format!("steps={}", spec.steps.unwrap_or_default()));
    }
    let dir = root
        .join(preset_stem(&spec.preset))
        .join(directory_name(&name_parts))
        .join(format!("seed{}", spec.seed));
    let config_toml = config.to_toml()?;
    Ok(PlannedRun {
        spec,
        sets,
        dir,
        config_toml,
    })
}

/// The name of a preset given by name or as a path to its file.
pub fn preset_stem(preset: &str) -> String {
    Path::new(preset)
        .file_stem()
        .and_then(|stem| stem.to_str())
        .unwrap_or(preset)
        .to_owned()
}

/// `key=value,key=value` with characters a path cannot hold replaced; `preset` for none.
fn directory_name(parts: &[String]) -> String {
    if parts.is_empty() {
        return "preset".to_owned();
    }
    let name: String = parts
        .join(",")
        .chars()
        .filter(|c| !c.is_whitespace())
        .map(|c| if c == '/' || c == '\0' { '_' } else { c })
        .collect();
    if name.len() <= 200 {
        return name;
    }
    // Long names (many or long values) keep their beginning and get a hash of the whole.
    let hash = parts
        .join(",")
        .bytes()
        .fold(0xcbf2_9ce4_8422_2325_u64, |h, b| {
            (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
        });
    let head: String = name.chars().take(180).collect();
    format!("{head}…{hash:016x}")
}

/// The value at a dotted key of a table.
fn lookup<'a>(table: &'a Table, key: &str) -> Option<&'a Value> {
    let mut parts = key.split('.');
    let mut value = table.get(parts.next()?)?;
    for part in parts {
        value = value.as_table()?.get(part)?;
    }
    Some(value)
}

/// Equal as configuration values: `1` and `1.0` are the same number.
fn same(a: &Value, b: &Value) -> bool {
    match (a, b) {
        (Value::Integer(i), Value::Float(f)) | (Value::Float(f), Value::Integer(i)) => {
            *i as f64 == *f
        }
        (Value::Array(x), Value::Array(y)) => {
            x.len() == y.len() && x.iter().zip(y).all(|(a, b)| same(a, b))
        }
        _ => a == b,
    }
}

/// A value as `--set` takes it back: strings bare, the rest as TOML.
fn value_text(value: &Value) -> String {
    match value {
        Value::String(text) => text.clone(),
        other => other.to_string(),
    }
}

/// What [`ensure`] did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Outcome {
    /// Runs that were complete already.
    pub reused: usize,
    /// Runs made now.
    pub ran: usize,
    /// CPU seconds (user + system) of the runs made now.
    pub cpu_seconds: f64,
}

/// Make every run of `runs` that is not complete, `jobs` at a time; print one line per
/// finished run to stderr. Runs named twice are made once.
pub fn ensure(runs: &[PlannedRun], jobs: usize) -> Result<Outcome> {
    let mut seen = HashSet::new();
    let unique: Vec<&PlannedRun> = runs.iter().filter(|r| seen.insert(&r.dir)).collect();
    let mut missing: Vec<&PlannedRun> = unique
        .iter()
        .copied()
        .filter(|r| !r.is_complete())
        .collect();
    // Longest first: the cores stay busy to the end (a stable sort keeps the given order
    // among equals).
    missing.sort_by(|a, b| b.estimated_cost().total_cmp(&a.estimated_cost()));
    let missing: VecDeque<&PlannedRun> = missing.into();
    let mut outcome = Outcome {
        reused: unique.len() - missing.len(),
        ran: missing.len(),
        cpu_seconds: 0.0,
    };
    eprintln!(
        "sweep: {} runs, {} complete already, {} to run ({} at a time)",
        unique.len(),
        outcome.reused,
        outcome.ran,
        jobs.max(1)
    );
    if missing.is_empty() {
        return Ok(outcome);
    }
    let exe = std::env::current_exe().context("find the gprl executable")?;
    let total = missing.len();
    let queue = Mutex::new(missing);
    let done = Mutex::new((0_usize, 0.0_f64));
    let failures = Mutex::new(Vec::<String>::new());
    std::thread::scope(|scope| {
        for _ in 0..jobs.max(1).min(total) {
            scope.spawn(|| {
                while let Some(run) = queue.lock().map_or(None, |mut q| q.pop_front()) {
                    let started = Instant::now();
                    let result = make(&exe, run);
                    let mut tally = done.lock().unwrap_or_else(|e| e.into_inner());
                    tally.0 += 1;
                    let count = tally.0;
                    match result {
                        Ok(cpu_seconds) => {
                            tally.1 += cpu_seconds;
                            eprintln!(
                                "[{count}/{total}] {} ({:.1} s, {cpu_seconds:.1} CPU-s)",
                                run.dir.display(),
                                started.elapsed().as_secs_f64()
                            );
                        }
                        Err(err) => {
                            eprintln!("[{count}/{total}] {} failed: {err:#}", run.dir.display());
                            failures
                                .lock()
                                .unwrap_or_else(|e| e.into_inner())
                                .push(format!("{}: {err:#}", run.dir.display()));
                        }
                    }
                }
            });
        }
    });
    outcome.cpu_seconds = done.into_inner().unwrap_or_else(|e| e.into_inner()).1;
    let failures = failures.into_inner().unwrap_or_else(|e| e.into_inner());
    if let Some(first) = failures.first() {
        bail!(
            "{} of {total} runs failed; the first: {first}",
            failures.len()
        );
    }
    Ok(outcome)
}

/// Make one run in its directory: a run of this configuration that a signal stopped is
/// resumed from its checkpoint (an in-process run resumed learns what it would have
/// learned uninterrupted: `tests/checkpoint_cli.rs`), anything else is run from scratch.
/// Returns the CPU seconds (user + system) it took.
fn make(exe: &Path, run: &PlannedRun) -> Result<f64> {
    if run.is_stopped() {
        let resume = [
            "run".to_owned(),
            "--resume".to_owned(),
            run.dir.to_string_lossy().into_owned(),
            "--inprocess".to_owned(),
        ];
        match run_gprl(exe, &resume) {
            Ok(cpu_seconds) if run.is_complete() => return Ok(cpu_seconds),
            // A checkpoint that is refused, or a resume that failed: start over.
            Ok(_) | Err(_) => {}
        }
    }
    if run.dir.exists() {
        // An interrupted or outdated run of the same name (or anything else at its place,
        // which `gprl run --out` would refuse): start it over.
        fs::remove_dir_all(&run.dir)
            .with_context(|| format!("remove the incomplete run {}", run.dir.display()))?;
    }
    let cpu_seconds = run_gprl(exe, &run.arguments())?;
    if !run.is_complete() {
        bail!("the run finished but its directory is not complete");
    }
    Ok(cpu_seconds)
}

/// `gprl ARGS` as a child that dies with this process; its CPU seconds, or its last line
/// of stderr when it fails.
fn run_gprl(exe: &Path, args: &[String]) -> Result<f64> {
    let mut command = Command::new(exe);
    command
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    let sweep = std::process::id() as libc::pid_t;
    // SAFETY: the closure runs in the child between fork and exec and calls only
    // async-signal-safe functions (prctl, getppid, _exit).
    unsafe {
        command.pre_exec(move || {
            // A sweep that dies (Ctrl-C, or killed) stops its runs as SIGTERM stops a
            // run: each checkpoints and writes a `stopped` summary before its next
            // update, and the next sweep resumes it.
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
            if libc::getppid() != sweep {
                libc::_exit(1);
            }
            Ok(())
        });
    }
    let mut child = command.spawn().context("start gprl run")?;
    let mut stderr_pipe = child.stderr.take().context("the run's stderr")?;
    let reader = std::thread::spawn(move || {
        let mut text = Vec::new();
        // A read error only loses the failure message.
        let _ = std::io::Read::read_to_end(&mut stderr_pipe, &mut text);
        text
    });
    let (status, cpu_seconds) = wait_with_usage(&child)?;
    let stderr = reader.join().unwrap_or_default();
    if !status.success() {
        let stderr = String::from_utf8_lossy(&stderr);
        let reason = stderr
            .lines()
            .rev()
            .find(|line| !line.trim().is_empty())
            .unwrap_or("no message");
        return Err(anyhow!("{} ({status})", reason.trim()));
    }
    Ok(cpu_seconds)
}

/// Reap `child` and return its exit status with the CPU seconds it used (`wait4`'s
/// resource usage: each run's own, which `getrusage` of the sweep cannot separate when
/// runs finish in parallel).
fn wait_with_usage(child: &std::process::Child) -> Result<(std::process::ExitStatus, f64)> {
    use std::os::unix::process::ExitStatusExt;
    let pid = libc::pid_t::try_from(child.id()).context("a child id out of range")?;
    let mut status: libc::c_int = 0;
    // SAFETY: rusage is plain data that wait4 fills in; zero is a valid value of it.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    loop {
        // SAFETY: pid is our own unreaped child; both pointers are to live locals.
        let reaped = unsafe { libc::wait4(pid, &mut status, 0, &mut usage) };
        if reaped == pid {
            break;
        }
        let err = std::io::Error::last_os_error();
        if err.kind() != std::io::ErrorKind::Interrupted {
            return Err(err).context("wait for gprl run");
        }
    }
    let seconds = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    Ok((
        std::process::ExitStatus::from_raw(status),
        seconds(usage.ru_utime) + seconds(usage.ru_stime),
    ))
}

/// Cores to run on: what the system offers.
pub fn default_jobs() -> usize {
    std::thread::available_parallelism().map_or(1, usize::from)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_run_is_named_by_what_it_changes_in_the_preset() {
        let root = Path::new("/tmp/r");
        let spec = RunSpec::new(
            "mc-gp-q",
            &[
                "algorithm.return_steps=1",
                "algorithm.forgetting=0.99", // the preset's own value
                "algorithm.epsilon=0.01",
                "algorithm.return_steps=2", // the last value wins
            ],
            3,
        );
        let run = plan(root, spec).expect("plan");
        assert_eq!(
            run.sets,
            ["algorithm.epsilon=0.01", "algorithm.return_steps=2"]
        );
        assert_eq!(
            run.dir,
            root.join("mc-gp-q/algorithm.epsilon=0.01,algorithm.return_steps=2/seed3")
        );
        assert!(run.config_toml.contains("seed = 3"));

        let defaults = plan(
            root,
            RunSpec::new("mc-gp-q", &["algorithm.forgetting=0.99"], 0),
        )
        .expect("plan");
        assert_eq!(defaults.dir, root.join("mc-gp-q/preset/seed0"));
        let longer = plan(root, RunSpec::new("mc-gp-q", &[], 0).episodes(300)).expect("plan");
        assert_eq!(longer.dir, root.join("mc-gp-q/episodes=300/seed0"));
        let same_target = plan(root, RunSpec::new("mc-gp-q", &[], 0).episodes(100)).expect("plan");
        assert_eq!(same_target.dir, defaults.dir);
        assert!(plan(root, RunSpec::new("mc-gp-q", &["algorithm.nope=1"], 0)).is_err());
    }

    #[test]
    fn integers_equal_floats_and_strings_go_back_bare() {
        assert!(same(&Value::Integer(1), &Value::Float(1.0)));
        assert!(!same(&Value::Integer(1), &Value::Float(0.99)));
        assert_eq!(value_text(&Value::String("ucb".into())), "ucb");
        assert_eq!(value_text(&config::parse_value("[0.3, 1.0]")), "[0.3, 1.0]");
    }

    #[test]
    fn a_run_without_a_summary_stopped_or_with_another_config_is_incomplete() {
        let dir = tempfile::tempdir().expect("temp dir");
        let run = plan(dir.path(), RunSpec::new("mc-tabular-q", &[], 1)).expect("plan");
        assert!(!run.is_complete());
        fs::create_dir_all(&run.dir).expect("mkdir");
        fs::write(run.dir.join("config.toml"), &run.config_toml).expect("write");
        assert!(!run.is_complete());
        fs::write(run.dir.join("summary.json"), "{\"episodes\": 3").expect("write");
        assert!(!run.is_complete(), "a half-written summary");
        fs::write(
            run.dir.join("summary.json"),
            "{\"status\": \"stopped\", \"stopped\": {\"signal\": \"SIGHUP\"}}",
        )
        .expect("write");
        assert!(!run.is_complete(), "a stopped run");
        fs::write(run.dir.join("summary.json"), "{\"status\": \"finished\"}").expect("write");
        assert!(run.is_complete());
        fs::write(run.dir.join("summary.json"), "{}").expect("write");
        assert!(run.is_complete(), "a summary from before `status`");
        fs::write(run.dir.join("config.toml"), "# another\n").expect("write");
        assert!(!run.is_complete());
    }
}
