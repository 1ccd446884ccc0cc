//! `gprl replay`: step an environment from a given state (`--init`), or a gymnasium
//! environment from `reset(seed=N)` (`--seed`), with given actions and print the
//! trajectory as CSV, `t,action,s0,s1,…,reward,terminated,truncated`, row 0 the start.
//!
//! Floats are printed the shortest way that parses back to the same `f64` (Python's
//! `repr` style), so a trace recorded elsewhere can be compared byte for byte. The replay
//! stops when the episode ends (terminated, or truncated by the step limit).

use std::fmt::Write as _;
use std::io::Write as _;
use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use gprl_rl::envs::EnvConfig;
use gprl_rl::{ActionSpace, EnvError, Environment};
use serde::de::IntoDeserializer;

use crate::exit::bad_input;

#[derive(Args)]
pub struct ReplayArgs {
    /// The environment: a built-in one by name (e.g. `mountain-car`) with its default
    /// configuration, or `gymnasium:ID` (e.g. `gymnasium:MountainCar-v0`).
    #[arg(long)]
    env: String,
    /// The start state, comma-separated (`S1,S2[,…]`).
    #[arg(long, allow_hyphen_values = true, required_unless_present = "seed")]
    init: Option<String>,
    /// Start a gymnasium environment with `reset(seed=N)` instead.
    #[arg(long, conflicts_with = "init")]
    seed: Option<u64>,
    /// A file of actions: whitespace-separated, or one per line with a Box action's
    /// components comma-separated (discrete actions as their index).
    #[arg(long)]
    actions: PathBuf,
    /// Step limit of the replayed episode (default: the environment's own).
    #[arg(long)]
    max_steps: Option<usize>,
}

pub fn run(args: ReplayArgs) -> anyhow::Result<()> {
    if args.max_steps == Some(0) {
        return Err(bad_input("--max-steps: must be at least 1"));
    }
    let mut env = match args.env.strip_prefix("gymnasium:") {
        Some(id) => gymnasium_env(id, args.max_steps, args.seed)?,
        None => {
            if args.seed.is_some() {
                return Err(bad_input(
                    "--seed: only gymnasium:ID environments start from a seed (use --init)",
                ));
            }
            EnvConfig::from_table(&args.env, toml::Table::new().into_deserializer())
                .map_err(|e| bad_input(format!("--env: {e}")))?
                .build(args.max_steps)
                .map_err(|e| bad_input(format!("--env: {e}")))?
        }
    };
    if let Some(init) = &args.init {
        let init = parse_floats(init, ',').map_err(|e| bad_input(format!("--init: {e}")))?;
        env.reset_to(&init)
            .map_err(|e| bad_input(format!("--init: {e}")))?;
    }
    let text = std::fs::read_to_string(&args.actions)
        .map_err(|e| bad_input(format!("--actions {}: {e}", args.actions.display())))?;
    let actions = parse_actions(&text)
        .and_then(|actions| check_actions(&actions, &env.action_space()).map(|()| actions))
        .map_err(|e| bad_input(format!("--actions {}: {e}", args.actions.display())))?;
    // The environment's own failure (a gymnasium environment that raised): not input.
    let (trace, unused) = replay(env.as_mut(), &actions).context("replay")?;
    std::io::stdout()
        .lock()
        .write_all(trace.as_bytes())
        .context("writing the trace")?;
    if unused > 0 {
        eprintln!("note: the episode ended with {unused} action(s) left unused");
    }
    Ok(())
}

/// `gymnasium.make(id)` with its registered step limit (or `max_steps`), reset with
/// `seed=N` when given.
#[cfg(feature = "gymnasium")]
fn gymnasium_env(
    id: &str,
    max_steps: Option<usize>,
    seed: Option<u64>,
) -> anyhow::Result<Box<dyn Environment>> {
    use gprl_rl::envs::gymnasium::{Backend, Config};
    let mut config = Config {
        id: id.to_owned(),
        ..Config::default()
    };
    let refused = |e: EnvError| bad_input(format!("--env: {e}"));
    gprl_gym::PythonBackend
        .resolve(&mut config)
        .map_err(refused)?;
    let mut env =
        gprl_gym::GymEnv::make(&config, max_steps).map_err(|e| refused(EnvError::from(e)))?;
    if let Some(seed) = seed {
        env.reset_seeded(seed).context("reset")?;
    }
    Ok(Box::new(env))
}

#[cfg(not(feature = "gymnasium"))]
fn gymnasium_env(
    _id: &str,
    _max_steps: Option<usize>,
    _seed: Option<u64>,
) -> anyhow::Result<Box<dyn Environment>> {
    Err(bad_input(format!(
        "--env: {}",
        gprl_rl::envs::gymnasium::NO_BACKEND
    )))
}

/// Numbers separated by `separator` (or, for `' '`, any whitespace).
fn parse_floats(text: &str, separator: char) -> Result<Vec<f64>, String> {
    let items: Vec<&str> = if separator == ' ' {
        text.split_whitespace().collect()
    } else {
        text.split(separator).map(str::trim).collect()
    };
    items
        .iter()
        .map(|item| match item.parse::<f64>() {
            Ok(value) if value.is_finite() => Ok(value),
            _ => Err(format!("`{item}` is not a finite number")),
        })
        .collect()
}

/// The actions of a file: a line with commas is one action of those components; any
/// other line holds whitespace-separated one-component actions.
fn parse_actions(text: &str) -> Result<Vec<Vec<f64>>, String> {
    let mut actions = Vec::new();
    for line in text.lines().filter(|line| !line.trim().is_empty()) {
        if line.contains(',') {
            actions.push(parse_floats(line, ',')?);
        } else {
            actions.extend(parse_floats(line, ' ')?.into_iter().map(|a| vec![a]));
        }
    }
    Ok(actions)
}

fn check_actions(actions: &[Vec<f64>], space: &ActionSpace) -> Result<(), String> {
    for (t, action) in actions.iter().enumerate() {
        let valid = match space {
            ActionSpace::Discrete { n } => {
                matches!(action.as_slice(), [a] if a.fract() == 0.0 && (0.0..*n as f64).contains(a))
            }
            ActionSpace::Continuous { low, .. } => action.len() == low.len(),
        };
        if !valid {
            return Err(format!(
                "action {t} is {action:?}, not one of the environment's actions"
            ));
        }
    }
    Ok(())
}

/// Replay `actions` in the started `env`; the CSV trace and the number of actions left
/// unused. A one-component action is the column `action`, a Box action of k components
/// the columns `a0,…,a(k−1)`.
fn replay(env: &mut dyn Environment, actions: &[Vec<f64>]) -> Result<(String, usize), EnvError> {
    let space = env.action_space();
    let discrete = matches!(space, ActionSpace::Discrete { .. });
    let mut out = String::from("t");
    if space.dim() == 1 {
        out.push_str(",action");
    } else {
        (0..space.dim()).for_each(|i| write!(out, ",a{i}").expect("writing to a String"));
    }
    for i in 0..env.state_dim() {
        write!(out, ",s{i}").expect("writing to a String");
    }
    out.push_str(",reward,terminated,truncated\n");
    let no_action = vec![""; space.dim()].join(",");
    push_row(&mut out, 0, &no_action, env.state(), "", false, false);
    for (t, action) in actions.iter().enumerate() {
        let outcome = env.step(action)?;
        let action: Vec<String> = action
            .iter()
            .map(|&a| {
                if discrete {
                    format!("{}", a as i64)
                } else {
                    repr(a)
                }
            })
            .collect();
        let reward = repr(outcome.reward);
        push_row(
            &mut out,
            t + 1,
            &action.join(","),
            env.state(),
            &reward,
            outcome.terminated,
            outcome.truncated,
        );
        if outcome.done() {
            return Ok((out, actions.len() - t - 1));
        }
    }
    Ok((out, 0))
}

fn push_row(
    out: &mut String,
    t: usize,
    action: &str,
    state: &[f64],
    reward: &str,
    terminated: bool,
    truncated: bool,
) {
    write!(out, "{t},{action}").expect("writing to a String");
    for &s in state {
        write!(out, ",{}", repr(s)).expect("writing to a String");
    }
    writeln!(
        out,
        ",{reward},{},{}",
        u8::from(terminated),
        u8::from(truncated)
    )
    .expect("writing to a String");
}

/// The shortest decimal that parses back to `x`, written as Python's `repr` writes it:
/// `0.0`, `-1.0`, `0.0625`, `1e-05`, `1.5e+16`.
fn repr(x: f64) -> String {
    // Rust's `Debug` already gives the shortest round-trip digits, a `.0` on integers, and
    // switches to exponent notation at the same magnitudes as Python (below 1e-4, from
    // 1e16); Python writes the exponent with a sign and at least two digits.
    let debug = format!("{x:?}");
    match debug.split_once('e') {
        None => debug,
        Some((mantissa, exponent)) => {
            let (sign, digits) = match exponent.strip_prefix('-') {
                Some(digits) => ('-', digits),
                None => ('+', exponent),
            };
            let mantissa = mantissa.strip_suffix(".0").unwrap_or(mantissa);
            format!("{mantissa}e{sign}{digits:0>2}")
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn floats_print_like_python_and_parse_back() {
        let cases = [
            (0.0, "0.0"),
            (-1.0, "-1.0"),
            (100.0, "100.0"),
            (-0.57428595944616, "-0.57428595944616"),
            (0.0001, "0.0001"),
            (1e-5, "1e-05"),
            (-2.5e-7, "-2.5e-07"),
            (1.5e16, "1.5e+16"),
            (1e16, "1e+16"),
            (1e-300, "1e-300"),
        ];
        for (x, text) in cases {
            assert_eq!(repr(x), text);
            assert_eq!(repr(x).parse::<f64>().unwrap().to_bits(), x.to_bits());
        }
    }

    #[test]
    fn gymnasium_trace_replays_byte_for_byte() {
        let reference = include_str!("../../shared/rl/tests/data/mc_energy_trace.csv");
        let actions_text = include_str!("../../shared/rl/tests/data/mc_energy_actions.txt");
        let actions = parse_actions(actions_text).unwrap();
        let config =
            EnvConfig::from_table("mountain-car", toml::Table::new().into_deserializer()).unwrap();
        let mut env = config.build(None).unwrap();
        env.reset_to(&[-0.57428595944616, 0.0]).unwrap();
        let (trace, unused) = replay(env.as_mut(), &actions).unwrap();
        assert_eq!(unused, 0);
        assert_eq!(trace, reference);
    }

    #[test]
    fn replay_stops_at_the_goal_and_counts_the_rest() {
        let config =
            EnvConfig::from_table("mountain-car-paper", toml::Table::new().into_deserializer())
                .unwrap();
        let mut env = config.build(None).unwrap();
        env.reset_to(&[0.44, 0.03]).unwrap();
        let actions = parse_actions("2\n2\n2\n").unwrap();
        let (trace, unused) = replay(env.as_mut(), &actions).unwrap();
        assert_eq!(unused, 2);
        let last = trace.lines().last().unwrap();
        assert!(
            last.starts_with("1,2,") && last.ends_with(",100.0,1,0"),
            "{last}"
        );
    }

    #[test]
    fn bad_input_is_refused() {
        assert!(parse_floats("0.1,x", ',').is_err());
        assert!(parse_floats("0 1 nan", ' ').is_err());
        let discrete = ActionSpace::Discrete { n: 3 };
        let one = |a: f64| vec![vec![a]];
        assert!(check_actions(&parse_actions("0 1\n2").unwrap(), &discrete).is_ok());
        assert!(check_actions(&one(3.0), &discrete).is_err());
        assert!(check_actions(&one(0.5), &discrete).is_err());
        assert!(check_actions(&one(-1.0), &discrete).is_err());
        assert!(check_actions(&[vec![0.0, 1.0]], &discrete).is_err());
        let boxed = ActionSpace::Continuous {
            low: vec![-1.0; 2],
            high: vec![1.0; 2],
        };
        let two = parse_actions("0.5, -1\n3,4\n").unwrap();
        assert_eq!(two, vec![vec![0.5, -1.0], vec![3.0, 4.0]]);
        assert!(check_actions(&two, &boxed).is_ok());
        assert!(check_actions(&one(0.5), &boxed).is_err());
        let config =
            EnvConfig::from_table("mountain-car", toml::Table::new().into_deserializer()).unwrap();
        let mut env = config.build(None).unwrap();
        assert!(env.reset_to(&[-0.5]).is_err());
        assert!(env.reset_to(&[-2.0, 0.0]).is_err());
        assert!(
            EnvConfig::from_table("no-such-env", toml::Table::new().into_deserializer()).is_err()
        );
    }

    /// Action files mutated from the ones the project's tests replay (`crate::fuzz_text`),
    /// in every built-in environment: replayed, or refused with one line. Never a panic.
    #[test]
    fn mutated_action_files_replay_or_are_refused_in_one_line() {
        use crate::fuzz_text::mutations;
        let seeds = [
            ("mountain-car", "2 2 0 1 2\n0\n1 1 1\n"),
            ("mountain-car-paper", "0 0 2 2 1\n"),
            ("pole", "1.5 -3 0 10 -10\n0.25\n"),
        ];
        let (mut replayed, mut refused) = (0, 0);
        for (index, (name, seed)) in seeds.into_iter().enumerate() {
            let config = EnvConfig::from_table(name, toml::Table::new().into_deserializer())
                .expect("a built-in environment");
            for bytes in mutations(seed, 400, 100 + index as u64) {
                let text = String::from_utf8_lossy(&bytes);
                let mut env = config.build(Some(50)).expect("builds");
                let outcome = parse_actions(&text)
                    .and_then(|actions| {
                        check_actions(&actions, &env.action_space())?;
                        Ok(actions)
                    })
                    .and_then(|actions| {
                        env.reset_to(&[-0.5, 0.0]).map_err(|e| e.to_string())?;
                        replay(env.as_mut(), &actions).map_err(|e| e.to_string())
                    });
                match outcome {
                    Ok(_) => replayed += 1,
                    Err(reason) => {
                        refused += 1;
                        assert!(!reason.contains('\n'), "{reason}");
                    }
                }
            }
        }
        eprintln!("replay: {replayed} replayed, {refused} refused");
        assert!(replayed > 0 && refused > 0);
    }
}
