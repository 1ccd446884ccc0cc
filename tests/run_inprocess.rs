//! `gprl run --inprocess` as a user runs it: the real binary, real files.

use std::path::Path;
use std::process::{Command, Output};

const PRESET: &str = "\
# a small tabular run for tests
[run]
env = \"mountain-car-paper\"
algorithm = \"tabular-q\"
episodes = 12
checkpoint_every = 4
[evaluation]
episodes = 1
every = 3
";

fn gprl(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_gprl"))
        .args(args)
        .output()
        .expect("start gprl")
}

fn write_preset(dir: &Path) -> String {
    let path = dir.join("small.toml");
    std::fs::write(&path, PRESET).expect("write preset");
    path.to_string_lossy().into_owned()
}

fn stderr(output: &Output) -> String {
    String::from_utf8_lossy(&output.stderr).into_owned()
}

fn utf8(path: &Path) -> &str {
    path.to_str().expect("temp paths are UTF-8")
}

#[test]
fn a_run_leaves_config_metrics_summary_and_parameters() {
    let dir = tempfile::tempdir().expect("temp dir");
    let preset = write_preset(dir.path());
    let out = dir.path().join("run");
    let output = gprl(&[
        "run",
        &preset,
        "--inprocess",
        "--seed",
        "3",
        "--out",
        utf8(&out),
    ]);
    assert!(output.status.success(), "{}", stderr(&output));

    let metrics = std::fs::read_to_string(out.join("metrics.csv")).expect("metrics.csv");
    let mut lines = metrics.lines();
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    assert_eq!(
        header[..7],
        [
            "step",
            "episodes",
            "env_steps",
            "wall_s",
            "mean_return",
            "mean_steps",
            "basis_size"
        ]
    );
    let column = |name: &str| header.iter().position(|h| *h == name).expect(name);
    let rows: Vec<Vec<&str>> = lines.map(|line| line.split(',').collect()).collect();
    assert_eq!(rows.len(), 12, "one row per episode for Q-learning");
    assert_eq!(rows[2][0], "3");
    assert!(!rows[2][7].is_empty(), "evaluated every 3 updates");
    assert!(rows[0][7].is_empty());
    // In process, every episode is collected with the policy of the update before.
    for row in &rows {
        let step: u64 = row[0].parse().expect("step");
        let versions = (
            row[column("oldest_policy_version")].parse::<u64>(),
            row[column("newest_policy_version")].parse::<u64>(),
        );
        assert_eq!(versions, (Ok(step - 1), Ok(step - 1)), "{row:?}");
    }

    let summary = std::fs::read_to_string(out.join("summary.json")).expect("summary.json");
    let summary: serde_json::Value = serde_json::from_str(&summary).expect("summary is JSON");
    assert_eq!(summary["episodes"], 12);
    assert_eq!(summary["seed"], 3);
    assert_eq!(summary["env"], "mountain-car-paper");
    for key in [
        "env_steps_per_s",
        "eval_mean_steps",
        "stale_episodes",
        "learner_restarts",
    ] {
        assert!(summary.get(key).is_some(), "summary.json lacks {key}");
    }
    let config = std::fs::read_to_string(out.join("config.toml")).expect("config.toml");
    assert!(
        config.contains("seed = 3") && config.contains("learning_rate"),
        "{config}"
    );

    // The resolved config runs again as a preset of its own and learns the same.
    let again = dir.path().join("again");
    let resolved = out.join("config.toml");
    let output = gprl(&["run", utf8(&resolved), "--inprocess", "--out", utf8(&again)]);
    assert!(output.status.success(), "{}", stderr(&output));
    let parameters =
        |d: &Path| std::fs::read_to_string(d.join("parameters.json")).expect("parameters");
    assert_eq!(parameters(&out), parameters(&again));
}

#[test]
fn a_resumed_run_learns_exactly_what_an_uninterrupted_one_learns() {
    let dir = tempfile::tempdir().expect("temp dir");
    let preset = write_preset(dir.path());
    let (whole, parts) = (dir.path().join("whole"), dir.path().join("parts"));
    let run = |args: &[&str]| {
        let output = gprl(&[&["run"], args, &["--inprocess"]].concat());
        assert!(output.status.success(), "{}", stderr(&output));
    };
    run(&[&preset, "--out", utf8(&whole)]);
    run(&[&preset, "--episodes", "5", "--out", utf8(&parts)]);
    run(&["--resume", utf8(&parts), "--episodes", "12"]);

    let read = |d: &Path, f: &str| std::fs::read_to_string(d.join(f)).expect("run file");
    assert_eq!(
        read(&whole, "parameters.json"),
        read(&parts, "parameters.json")
    );
    assert_ne!(read(&whole, "parameters.json"), "[]\n");
    // Resumed from the checkpoint after episode 5: rows 1..=5 kept, 6..=12 written again.
    assert_eq!(read(&parts, "metrics.csv").lines().count(), 1 + 12);
}

#[test]
fn bad_configuration_exits_2_naming_the_key_before_anything_runs() {
    let dir = tempfile::tempdir().expect("temp dir");
    let preset = write_preset(dir.path());
    let out = dir.path().join("never");
    let cases: &[(&[&str], &str)] = &[
        (&["--set", "algorithm.discount=1.5"], "algorithm.discount"),
        (
            &["--set", "algorithm.learning_rate=-0.1"],
            "algorithm.learning_rate",
        ),
        (&["--set", "algorithm.no_such_key=1"], "no_such_key"),
        (&["--set", "run.seed=abc"], "run.seed"),
        (&["--set", "env.max_steps=0"], "env.max_steps"),
        (&["--set", "run.env=no-such-env"], "no-such-env"),
        (&["--set", "nonsense"], "key=value"),
        (
            &["--set", "run.episodes=3", "--set", "run.steps=3"],
            "not both",
        ),
    ];
    for (extra, expected) in cases {
        let base = ["run", preset.as_str(), "--inprocess", "--out", utf8(&out)];
        let output = gprl(&[&base[..], extra].concat());
        assert_eq!(
            output.status.code(),
            Some(2),
            "{extra:?}: {}",
            stderr(&output)
        );
        let message = stderr(&output);
        assert!(message.contains(expected), "{extra:?}: {message}");
        assert_eq!(message.trim().lines().count(), 1, "one line: {message}");
        assert!(!out.exists(), "{extra:?} wrote output before failing");
    }
    let output = gprl(&["run", "no-such-preset", "--inprocess"]);
    assert_eq!(output.status.code(), Some(2));
    let output = gprl(&["run", "--resume", utf8(dir.path()), "--inprocess"]);
    assert_eq!(output.status.code(), Some(2), "{}", stderr(&output));
}

/// An environment whose spaces do not fit the algorithm, or that this build cannot make,
/// is refused with one line before any service starts.
#[test]
fn unfit_or_unavailable_environments_exit_2_before_any_service_starts() {
    let dir = tempfile::tempdir().expect("temp dir");
    let out = dir.path().join("never");
    let reinforce_on_car = dir.path().join("reinforce-car.toml");
    std::fs::write(
        &reinforce_on_car,
        "[run]\nenv = \"mountain-car\"\nalgorithm = \"reinforce\"\nsteps = 1\n",
    )
    .expect("write preset");
    let mut cases: Vec<(Vec<&str>, &str)> = vec![
        (
            vec!["mc-gp-q", "--set", "run.env=pole"],
            "gp-q needs Discrete actions",
        ),
        (vec![utf8(&reinforce_on_car)], "reinforce needs Box actions"),
    ];
    if !cfg!(feature = "gymnasium") {
        cases.push((vec!["gym-cartpole-gp-q"], "run launch/setup-gymnasium.sh"));
    }
    for (args, expected) in cases {
        for mode in [&["--inprocess"][..], &[]] {
            let base = ["run", "--out", utf8(&out)];
            let output = gprl(&[&base[..], &args, mode].concat());
            let message = stderr(&output);
            assert_eq!(
                output.status.code(),
                Some(2),
                "{args:?} {mode:?}: {message}"
            );
            assert!(message.contains(expected), "{args:?}: {message}");
            assert_eq!(message.trim().lines().count(), 1, "one line: {message}");
            assert!(!out.exists(), "{args:?} {mode:?} started something");
        }
    }
}

#[test]
fn value_map_draws_the_learned_value_function_of_a_run() {
    let dir = tempfile::tempdir().expect("temp dir");
    let preset = write_preset(dir.path());
    let out = dir.path().join("run");
    let output = gprl(&["run", &preset, "--inprocess", "--out", utf8(&out)]);
    assert!(output.status.success(), "{}", stderr(&output));
    let output = gprl(&["value-map", utf8(&out), "--grid", "7"]);
    assert!(output.status.success(), "{}", stderr(&output));
    let csv = std::fs::read_to_string(out.join("value.csv")).expect("value.csv");
    let values: Vec<f64> = csv
        .lines()
        .skip(1)
        .map(|row| {
            row.rsplit(',')
                .next()
                .expect("value column")
                .parse()
                .expect("a number")
        })
        .collect();
    assert_eq!(values.len(), 49);
    // Twelve episodes of −1 rewards have pushed some cells below the zero initial value.
    assert!(values.iter().all(|v| v.is_finite()) && values.iter().any(|&v| v < 0.0));
    assert!(std::fs::read(out.join("value.png"))
        .expect("value.png")
        .starts_with(b"\x89PNG"));

    let output = gprl(&["value-map", utf8(dir.path())]);
    assert_eq!(
        output.status.code(),
        Some(2),
        "not a run directory: {}",
        stderr(&output)
    );
}
