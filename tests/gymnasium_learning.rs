//! The gymnasium presets learn: each `gym-*` preset, run in process by the real `gprl`
//! binary (built with `--features gymnasium`) on a few seeds and a small budget, reaches a
//! greedy level that a broken recipe (a wrong reward transform, lengthscale, exploration
//! or step limit) would not. The full 10-seed figures are in docs/gymnasium.md
//! ("Learning"), from launch/experiments/gym_learning.py.

#![cfg(feature = "gymnasium")]

mod common;

use std::path::Path;
use std::process::Command;

use common::*;

/// `gprl run PRESET --inprocess --seed SEED ARGS` to its end.
fn run(preset: &str, seed: u64, out: &Path, args: &[&str]) {
    let seed = seed.to_string();
    let output = Command::new(GPRL)
        .args(["run", preset, "--inprocess", "--seed", &seed, "--out"])
        .arg(out)
        .args(args)
        .output()
        .expect("start gprl");
    assert!(
        output.status.success(),
        "gprl run {preset} --seed {seed} {args:?} failed: {}\n{}",
        output.status,
        String::from_utf8_lossy(&output.stderr)
    );
}

/// The greedy evaluations of a run's metrics.csv: (count, greedy mean return), the count
/// being `column` (`episodes` or `step`).
fn evaluations(out: &Path, column: &str) -> Vec<(u64, f64)> {
    let text = std::fs::read_to_string(out.join("metrics.csv")).expect("metrics.csv");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("a header").split(',').collect();
    let at = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .unwrap_or_else(|| panic!("metrics.csv has no column {name}: {header:?}"))
    };
    let (count, greedy) = (at(column), at("eval_mean_return"));
    lines
        .filter_map(|line| {
            let fields: Vec<&str> = line.split(',').collect();
            let value = fields[greedy];
            (!value.is_empty()).then(|| {
                (
                    fields[count].parse().expect("a count"),
                    value.parse().expect("a return"),
                )
            })
        })
        .collect()
}

/// The greedy return of the evaluation at exactly `count`.
fn greedy_at(evaluations: &[(u64, f64)], count: u64) -> f64 {
    evaluations
        .iter()
        .find(|(c, _)| *c == count)
        .unwrap_or_else(|| panic!("no evaluation at {count}: {evaluations:?}"))
        .1
}

#[test]
fn cartpole_gp_q_balances_the_pole_within_50_episodes() {
    let scratch = Scratch::new("gym-learn-cartpole");
    for seed in [1, 2, 3] {
        let out = scratch.path(&format!("seed{seed}"));
        run("gym-cartpole-gp-q", seed, &out, &["--episodes", "50"]);
        let greedy = greedy_at(&evaluations(&out, "episodes"), 50);
        assert!(
            greedy >= 450.0,
            "seed {seed}: greedy {greedy} after 50 episodes"
        );
    }
}

#[test]
fn acrobot_gp_q_swings_up_within_50_episodes() {
    let scratch = Scratch::new("gym-learn-acrobot");
    for seed in [1, 2] {
        let out = scratch.path(&format!("seed{seed}"));
        run("gym-acrobot-gp-q", seed, &out, &["--episodes", "50"]);
        let greedy = greedy_at(&evaluations(&out, "episodes"), 50);
        // A random policy rarely swings up within the 500-step limit (−500).
        assert!(
            greedy >= -150.0,
            "seed {seed}: greedy {greedy} after 50 episodes"
        );
    }
}

#[test]
fn inverted_pendulum_gp_reinforce_reaches_950_within_25_gradient_steps() {
    let scratch = Scratch::new("gym-learn-pendulum");
    // Seeds 4 and 5 reach it at steps 18 and 16 (the median of seeds 1–10 is 23).
    for seed in [4, 5] {
        let out = scratch.path(&format!("seed{seed}"));
        run(
            "gym-inverted-pendulum-gp-reinforce",
            seed,
            &out,
            &["--steps", "25"],
        );
        let evaluations = evaluations(&out, "step");
        assert!(
            evaluations.iter().any(|&(_, greedy)| greedy >= 950.0),
            "seed {seed}: {evaluations:?}"
        );
    }
}

#[test]
fn mountaincar_gp_q_reaches_the_goal_within_110_steps_from_episode_50() {
    let scratch = Scratch::new("gym-learn-mountaincar");
    let out = scratch.path("seed1");
    // Under gymnasium's own 200-step limit, with the refits of the first 100 episodes.
    run("gym-mountaincar-gp-q", 1, &out, &["--episodes", "100"]);
    let evaluations = evaluations(&out, "episodes");
    // −1 per step: a greedy return of −110 is a mean of 110 steps to the goal.
    for &(episodes, greedy) in evaluations.iter().filter(|(e, _)| *e >= 50) {
        assert!(greedy >= -110.0, "episode {episodes}: {evaluations:?}");
    }
}
