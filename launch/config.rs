//! The resolved configuration of a run: a preset, then `--config FILE` over it, then every
//! `--set key=value`, then the command-line flags; read into typed structs, validated
//! whole before anything runs. Every error names the key and exits with status 2.

use std::fs;
use std::path::Path;

use anyhow::{Context, Result};
use gprl_rl::algorithms::AlgorithmConfig;
use gprl_rl::driver::{Cadence, Target};
use gprl_rl::envs::EnvConfig;
use gprl_rl::evaluation::Evaluator;
use gprl_rl::schedule::Schedule;
use gprl_rl::step_cost::StepCost;
use gprl_rl::Environment;
use serde::{Deserialize, Serialize};
use toml::{Table, Value};

use crate::exit::bad_input;

include!(concat!(env!("OUT_DIR"), "/presets.rs"));

/// The `[run]` table: what to run and for how long.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunSettings {
    /// Environment name (`gprl presets` lists them).
    pub env: String,
    /// Algorithm name.
    pub algorithm: String,
    /// Seed every random stream of the run derives from.
    #[serde(default)]
    pub seed: u64,
    /// Stop after this many episodes (exactly one of `episodes` and `steps`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub episodes: Option<u64>,
    /// Stop after this many updates (gradient steps).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub steps: Option<u64>,
    /// Rollout workers (each with its own simulator).
    #[serde(default = "one")]
    pub workers: u32,
    /// Environments each simulator hosts.
    #[serde(default = "one")]
    pub envs_per_worker: u32,
    /// Consume episodes in schedule order so that a multi-process run reproduces the
    /// in-process one.
    #[serde(default)]
    pub deterministic: bool,
    /// On-policy learners: a worker whose share of a version is done takes over unstarted
    /// slots of a slower one (false: every worker collects exactly its share).
    #[serde(default = "yes")]
    pub take_over_slots: bool,
    /// On-policy learners: how many versions an episode may lag behind the update it
    /// enters (0 or 1). With 1 every snapshot also allots the next version's batch, and a
    /// worker whose share is started goes on with it, with the policy it holds: it never
    /// waits for the update; such an episode enters with capped importance weights
    /// (`algorithm.policy.importance_cap`). With 0 a run without faults in which no slot
    /// moved learns exactly what the in-process loop learns.
    #[serde(default = "one")]
    pub policy_lag: u32,
    /// Checkpoint the learner every this many updates (0: only at the end of the run).
    #[serde(default = "ten")]
    pub checkpoint_every: u64,
}

fn yes() -> bool {
    true
}

fn ten() -> u64 {
    10
}

fn one() -> u32 {
    1
}

/// The `[evaluation]` table: how the greedy policy is judged.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvaluationSettings {
    /// Episodes of the greedy policy, from fixed start states.
    pub episodes: usize,
    /// Step cap of an evaluation episode (a capped episode counts its cap); none: the
    /// environment's own `max_steps`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_steps: Option<usize>,
    /// Evaluate every this many updates (0: only at the end of the run).
    pub every: u64,
}

impl Default for EvaluationSettings {
    fn default() -> Self {
        Self {
            episodes: 100,
            max_steps: None,
            every: 0,
        }
    }
}

/// Everything a run needs, typed and validated.
#[derive(Clone, Debug, PartialEq)]
pub struct RunConfig {
    /// The preset it started from.
    pub preset: String,
    pub run: RunSettings,
    pub env: EnvConfig,
    pub algorithm: AlgorithmConfig,
    pub evaluation: EvaluationSettings,
    /// The `[simulator]` table: a made-up cost per environment step.
    pub simulator: StepCost,
}

impl RunConfig {
    /// A training environment. An environment that cannot be made (for instance a
    /// gymnasium id that does not exist) is the configuration's fault: exit 2.
    pub fn make_env(&self) -> Result<Box<dyn Environment>> {
        self.env
            .build(None)
            .map_err(|e| bad_input(format!("run.env `{}`: {e}", self.run.env)))
    }

    /// A training environment of `worker`'s simulator, with the `[simulator]` step cost.
    pub fn make_worker_env(&self, worker: u32) -> Result<Box<dyn Environment>> {
        Ok(self.simulator.wrap(worker, self.make_env()?))
    }

    /// An evaluation environment, with the evaluation's step limit.
    pub fn make_eval_env(&self) -> Result<Box<dyn Environment>> {
        self.env
            .build(self.evaluation.max_steps)
            .map_err(|e| bad_input(format!("run.env `{}`: {e}", self.run.env)))
    }

    pub fn target(&self) -> Target {
        match (self.run.episodes, self.run.steps) {
            (Some(n), _) => Target::Episodes(n),
            (None, Some(n)) => Target::Updates(n),
            (None, None) => unreachable!("validated: one of run.episodes and run.steps is set"),
        }
    }

    /// When the learner learns, evaluates, checkpoints and stops: the same in-process and
    /// in the learner service.
    pub fn cadence(&self) -> Cadence {
        Cadence {
            seed: self.run.seed,
            target: self.target(),
            evaluate_every: self.evaluation.every,
            checkpoint_every: self.run.checkpoint_every,
        }
    }

    /// Which worker collects which episode with which policy version, in a deterministic
    /// run (`None` otherwise).
    pub fn deterministic_schedule(&self) -> Option<Schedule> {
        self.run.deterministic.then(|| {
            Schedule::new(
                self.run.workers,
                self.algorithm.batching().episodes_per_update,
            )
        })
    }

    /// The greedy evaluation of `[evaluation]`, on an environment of its own.
    pub fn evaluator(&self) -> Result<Evaluator> {
        Ok(Evaluator::new(
            self.make_eval_env()?,
            self.evaluation.episodes,
        ))
    }

    /// The fully resolved configuration as TOML: `gprl run --config` of it reproduces the run.
    pub fn to_toml(&self) -> Result<String> {
        #[derive(Serialize)]
        struct Resolved<'a> {
            run: &'a RunSettings,
            env: &'a EnvConfig,
            algorithm: &'a AlgorithmConfig,
            evaluation: &'a EvaluationSettings,
            #[serde(skip_serializing_if = "StepCost::is_none")]
            simulator: &'a StepCost,
        }
        let resolved = Resolved {
            run: &self.run,
            env: &self.env,
            algorithm: &self.algorithm,
            evaluation: &self.evaluation,
            simulator: &self.simulator,
        };
        let body =
            toml::to_string_pretty(&resolved).context("serialise the resolved configuration")?;
        Ok(format!(
            "# gprl run configuration, resolved from preset `{}`\n{body}",
            self.preset
        ))
    }
}

/// What the command line contributes on top of the preset.
#[derive(Clone, Debug, Default)]
pub struct Overrides {
    pub config_file: Option<std::path::PathBuf>,
    /// `key=value` pairs, in order.
    pub set: Vec<String>,
    pub seed: Option<u64>,
    pub episodes: Option<u64>,
    pub steps: Option<u64>,
    pub workers: Option<u32>,
    pub envs_per_worker: Option<u32>,
    pub episodes_per_step: Option<u64>,
    pub deterministic: bool,
}

/// The TOML text of a preset: a name from `launch/presets/`, or a path to a TOML file.
pub fn preset_text(preset: &str) -> Result<String> {
    if let Some((_, text)) = PRESETS.iter().find(|(name, _)| *name == preset) {
        return Ok((*text).to_owned());
    }
    let path = Path::new(preset);
    if path.extension().is_some_and(|ext| ext == "toml") && path.is_file() {
        return fs::read_to_string(path)
            .with_context(|| format!("read preset file {}", path.display()));
    }
    let known: Vec<&str> = PRESETS.iter().map(|(name, _)| *name).collect();
    Err(bad_input(format!(
        "unknown preset `{preset}` (known: {}; or a path to a .toml file)",
        known.join(", ")
    )))
}

/// The first comment line of a preset: what `gprl presets` shows.
pub fn preset_summary(text: &str) -> &str {
    text.lines()
        .find_map(|line| line.strip_prefix('#'))
        .map_or("", str::trim)
}

/// Resolve a preset and the overrides into a validated configuration.
pub fn resolve(preset: &str, overrides: &Overrides) -> Result<RunConfig> {
    let mut table = parse_toml(&preset_text(preset)?, &format!("preset `{preset}`"))?;
    if let Some(file) = &overrides.config_file {
        let text = fs::read_to_string(file)
            .map_err(|err| bad_input(format!("cannot read --config {}: {err}", file.display())))?;
        merge(&mut table, parse_toml(&text, &file.display().to_string())?);
    }
    for pair in &overrides.set {
        let (key, value) = pair
            .split_once('=')
            .ok_or_else(|| bad_input(format!("--set {pair}: expected key=value")))?;
        set(&mut table, key.trim(), parse_value(value.trim()))?;
    }
    apply_flags(&mut table, overrides)?;
    from_table(preset, table)
}

fn parse_toml(text: &str, origin: &str) -> Result<Table> {
    text.parse::<Table>()
        .map_err(|err| bad_input(format!("{origin} is not valid TOML: {}", err.message())))
}

/// A `--set` value: TOML if it parses as one (`0.5`, `true`, `[1, 2]`), else a string.
pub fn parse_value(text: &str) -> Value {
    format!("v = {text}")
        .parse::<Table>()
        .ok()
        .and_then(|mut table| table.remove("v"))
        .unwrap_or_else(|| Value::String(text.to_owned()))
}

/// Deep-merge `over` into `base`: tables merge key by key, anything else replaces.
fn merge(base: &mut Table, over: Table) {
    for (key, value) in over {
        match (base.get_mut(&key), value) {
            (Some(Value::Table(inner)), Value::Table(over_inner)) => merge(inner, over_inner),
            (_, value) => {
                base.insert(key, value);
            }
        }
    }
}

/// Set a dotted key such as `algorithm.learning_rate`.
fn set(table: &mut Table, key: &str, value: Value) -> Result<()> {
    let parts: Vec<&str> = key.split('.').collect();
    if parts.len() < 2 || parts.iter().any(|part| part.is_empty()) {
        return Err(bad_input(format!(
            "--set {key}: keys name a table and a field, e.g. algorithm.learning_rate"
        )));
    }
    let (field, tables) = parts.split_last().expect("at least two parts");
    let mut current = table;
    for part in tables {
        let entry = current
            .entry((*part).to_owned())
            .or_insert_with(|| Value::Table(Table::new()));
        current = entry
            .as_table_mut()
            .ok_or_else(|| bad_input(format!("--set {key}: `{part}` is not a table")))?;
    }
    current.insert((*field).to_owned(), value);
    Ok(())
}

fn apply_flags(table: &mut Table, overrides: &Overrides) -> Result<()> {
    let run = table
        .entry("run")
        .or_insert_with(|| Value::Table(Table::new()))
        .as_table_mut()
        .ok_or_else(|| bad_input("`run` must be a table"))?;
    let as_int = |n: u64| Value::Integer(i64::try_from(n).unwrap_or(i64::MAX));
    if let Some(seed) = overrides.seed {
        run.insert("seed".into(), as_int(seed));
    }
    // A target on the command line replaces the preset's, whichever kind it was.
    if let Some(episodes) = overrides.episodes {
        run.remove("steps");
        run.insert("episodes".into(), as_int(episodes));
    }
    if let Some(steps) = overrides.steps {
        run.remove("episodes");
        run.insert("steps".into(), as_int(steps));
    }
    if let Some(workers) = overrides.workers {
        run.insert("workers".into(), as_int(workers.into()));
    }
    if let Some(k) = overrides.envs_per_worker {
        run.insert("envs_per_worker".into(), as_int(k.into()));
    }
    if overrides.deterministic {
        run.insert("deterministic".into(), Value::Boolean(true));
    }
    if let Some(e) = overrides.episodes_per_step {
        set(table, "algorithm.episodes_per_step", as_int(e))?;
    }
    Ok(())
}

/// Read a table (a whole `Value`) into `T`, naming the failing key as `prefix.path`.
fn typed<T: serde::de::DeserializeOwned>(prefix: &str, value: Value) -> Result<T> {
    serde_path_to_error::deserialize(value).map_err(|err| {
        let path = err.path().to_string();
        let key = if path == "." {
            prefix.to_owned()
        } else {
            format!("{prefix}.{path}")
        };
        bad_input(format!("{key}: {}", err.inner().message()))
    })
}

fn from_table(preset: &str, mut table: Table) -> Result<RunConfig> {
    for key in table.keys() {
        if !matches!(
            key.as_str(),
            "run" | "env" | "algorithm" | "evaluation" | "simulator"
        ) {
            return Err(bad_input(format!(
                "unknown table `{key}` (a configuration has run, env, algorithm, evaluation, \
                 simulator)"
            )));
        }
    }
    let mut take = |name: &str| {
        table
            .remove(name)
            .unwrap_or_else(|| Value::Table(Table::new()))
    };
    let run: RunSettings = typed("run", take("run"))?;
    let env_table = take("env");
    let algorithm_table = take("algorithm");
    let evaluation: EvaluationSettings = typed("evaluation", take("evaluation"))?;
    let simulator: StepCost = typed("simulator", take("simulator"))?;
    simulator
        .validate()
        .map_err(|err| bad_input(err.to_string()))?;

    let mut env = read_registered("env", &run.env, env_table, |name, table| {
        EnvConfig::from_table(name, table)
    })?;
    env.resolve()
        .map_err(|e| bad_input(format!("run.env `{}`: {e}", run.env)))?;
    if let Value::Table(keys) = &algorithm_table {
        AlgorithmConfig::refuse_renamed(&run.algorithm, keys.keys().map(String::as_str))
            .map_err(|err| bad_input(err.to_string()))?;
    }
    let algorithm = read_registered(
        "algorithm",
        &run.algorithm,
        algorithm_table,
        |name, table| AlgorithmConfig::from_table(name, table),
    )?;

    let config = RunConfig {
        preset: preset.to_owned(),
        run,
        env,
        algorithm,
        evaluation,
        simulator,
    };
    validate(&config)?;
    Ok(config)
}

/// Read the `[env]` or `[algorithm]` table of the kind `name` with its registry.
fn read_registered<T>(
    table_name: &str,
    name: &str,
    value: Value,
    read: impl FnOnce(&str, TrackedValue<'_>) -> Result<T, toml::de::Error>,
) -> Result<T> {
    let mut track = serde_path_to_error::Track::new();
    let result = read(
        name,
        serde_path_to_error::Deserializer::new(value, &mut track),
    );
    result.map_err(|err| {
        let path = track.path().to_string();
        let key = if path == "." {
            table_name.to_owned()
        } else {
            format!("{table_name}.{path}")
        };
        bad_input(format!("{key}: {}", err.message()))
    })
}

/// A TOML value that records the path of the key being read.
type TrackedValue<'a> = serde_path_to_error::Deserializer<'a, 'a, Value>;

fn validate(config: &RunConfig) -> Result<()> {
    let run = &config.run;
    match (run.episodes, run.steps) {
        (Some(_), Some(_)) => {
            return Err(bad_input(
                "run: set one of `episodes` and `steps`, not both",
            ))
        }
        (None, None) => {
            return Err(bad_input(
                "run: set `episodes` or `steps` (or pass --episodes / --steps)",
            ))
        }
        (Some(0), _) | (_, Some(0)) => return Err(bad_input("run: the target must be at least 1")),
        _ => {}
    }
    if run.workers == 0 {
        return Err(bad_input("run.workers: at least 1 worker"));
    }
    if run.envs_per_worker == 0 {
        return Err(bad_input(
            "run.envs_per_worker: at least 1 environment per worker",
        ));
    }
    if run.policy_lag > 1 {
        return Err(bad_input(format!(
            "run.policy_lag: 0 or 1 (an episode lags its update by at most one version), not {}",
            run.policy_lag
        )));
    }
    if config.evaluation.episodes == 0 {
        return Err(bad_input("evaluation.episodes: at least 1 episode"));
    }
    if config.evaluation.max_steps == Some(0) {
        return Err(bad_input("evaluation.max_steps: at least 1 step"));
    }
    // The errors name their keys in full (`algorithm.discount: …`).
    config
        .env
        .validate()
        .map_err(|err| bad_input(err.to_string()))?;
    config
        .algorithm
        .validate()
        .map_err(|err| bad_input(err.to_string()))?;
    crate::bounds::check(config)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table(text: &str) -> Table {
        text.parse().expect("test TOML parses")
    }

    #[test]
    fn set_values_parse_as_toml_or_fall_back_to_strings() {
        assert_eq!(parse_value("0.5"), Value::Float(0.5));
        assert_eq!(parse_value("3"), Value::Integer(3));
        assert_eq!(parse_value("true"), Value::Boolean(true));
        assert_eq!(
            parse_value("mountain-car"),
            Value::String("mountain-car".into())
        );
        assert_eq!(
            parse_value("[1, 2]"),
            Value::Array(vec![Value::Integer(1), Value::Integer(2)])
        );
    }

    #[test]
    fn set_reaches_nested_keys_and_refuses_bare_ones() {
        let mut t = table("[algorithm]\nrate = 1.0\n");
        set(&mut t, "algorithm.rate", Value::Float(0.5)).expect("nested key");
        set(&mut t, "env.max_steps", Value::Integer(10)).expect("new table");
        assert_eq!(t["algorithm"]["rate"], Value::Float(0.5));
        assert_eq!(t["env"]["max_steps"], Value::Integer(10));
        assert!(set(&mut t, "rate", Value::Float(1.0)).is_err());
        assert!(set(&mut t, "algorithm.rate.x", Value::Float(1.0)).is_err());
    }

    #[test]
    fn merge_is_deep() {
        let mut base = table("[run]\nseed = 1\nepisodes = 5\n[env]\nmax_steps = 7\n");
        merge(&mut base, table("[run]\nseed = 2\n"));
        assert_eq!(base["run"]["seed"], Value::Integer(2));
        assert_eq!(base["run"]["episodes"], Value::Integer(5));
        assert_eq!(base["env"]["max_steps"], Value::Integer(7));
    }

    #[test]
    fn command_line_target_replaces_the_presets() {
        let mut t = table("[run]\nepisodes = 5\n");
        let overrides = Overrides {
            steps: Some(3),
            ..Overrides::default()
        };
        apply_flags(&mut t, &overrides).expect("flags apply");
        assert_eq!(t["run"].get("episodes"), None);
        assert_eq!(t["run"]["steps"], Value::Integer(3));
    }

    #[test]
    fn an_old_key_name_is_refused_with_the_new_one() {
        let renamed = [
            ("gp-reinforce", "m", "algorithm.return_steps"),
            ("gp-reinforce", "max_basis", "algorithm.budget"),
            ("gp-q", "state_lengthscales", "algorithm.lengthscales"),
        ];
        for (algorithm, old, new) in renamed {
            let text = format!(
                "[run]\nenv = 'pole'\nalgorithm = '{algorithm}'\nsteps = 1\n[algorithm]\n{old} = 1\n"
            );
            let err = from_table("test", table(&text)).expect_err("an old name");
            assert!(
                err.chain().any(|c| c.is::<crate::exit::BadInput>()),
                "{err}"
            );
            let message = err.to_string();
            assert!(
                message.starts_with(&format!("algorithm.{old}:")) && message.contains(new),
                "{message}"
            );
        }
    }

    #[test]
    fn bad_run_tables_name_the_key() {
        let err = typed::<RunSettings>(
            "run",
            Value::Table(table("env = 'x'\nalgorithm = 'y'\nseeed = 3\n")),
        )
        .expect_err("unknown key");
        assert!(err.to_string().contains("seeed"), "{err}");
        let err = typed::<RunSettings>(
            "run",
            Value::Table(table("env = 'x'\nalgorithm = 'y'\nseed = 'a'\n")),
        )
        .expect_err("wrong type");
        assert!(err.to_string().starts_with("run.seed"), "{err}");
    }

    #[test]
    fn unknown_presets_are_bad_input() {
        let err = preset_text("no-such-preset").expect_err("unknown");
        assert!(err.chain().any(|cause| cause.is::<crate::exit::BadInput>()));
    }

    /// Every preset, mutated (`crate::fuzz_text`), as a `--config` file and as `--set`
    /// values: resolved, or refused with one line that blames the input. Never a panic.
    #[test]
    fn mutated_presets_and_set_values_resolve_or_are_refused_in_one_line() {
        use crate::fuzz_text::{assert_refused_in_one_line, mutations, HOSTILE_TOKENS};
        let dir = tempfile::tempdir().expect("temp dir");
        let (mut resolved, mut refused) = (0, 0);
        for (index, (name, text)) in PRESETS.iter().enumerate() {
            for (case, bytes) in mutations(text, 150, index as u64).into_iter().enumerate() {
                let file = dir.path().join(format!("{name}-{case}.toml"));
                fs::write(&file, &bytes).expect("write");
                let overrides = Overrides {
                    config_file: Some(file.clone()),
                    ..Overrides::default()
                };
                match resolve(name, &overrides) {
                    Ok(_) => resolved += 1,
                    Err(err) => {
                        refused += 1;
                        assert_refused_in_one_line(&err, &bytes);
                    }
                }
            }
            // Every key of the preset, set to every hostile token.
            let keys: Vec<String> = table(text)
                .iter()
                .filter_map(|(section, value)| Some((section, value.as_table()?)))
                .flat_map(|(section, keys)| keys.keys().map(move |key| format!("{section}.{key}")))
                .collect();
            for key in &keys {
                for token in HOSTILE_TOKENS {
                    let overrides = Overrides {
                        set: vec![format!("{key}={token}")],
                        ..Overrides::default()
                    };
                    match resolve(name, &overrides) {
                        Ok(_) => resolved += 1,
                        Err(err) => {
                            refused += 1;
                            assert_refused_in_one_line(
                                &err,
                                format!("--set {key}={token}").as_bytes(),
                            );
                        }
                    }
                }
            }
        }
        eprintln!("config: {resolved} resolved, {refused} refused");
        assert!(refused > 0 && resolved > 0);
    }
}
