//! The multi-process system end to end: each test starts the real `gprl` binary, which
//! starts its simulator, worker and learner processes.
//!
//! Every run gets its own output directory and its own run id (hence its own service
//! names and shared-memory files); a guard kills and reaps the launcher, and any service
//! process of the run still alive, when a test ends, passing or failing.

mod common;

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use common::*;
use gprl_wire::run::leftover_files;
use serde_json::Value;

/// Run to the end; assert success, that nothing was lost or duplicated, and that the run
/// left no file behind.
fn run_ok(preset: &str, out: &Path, args: &[&str]) -> Value {
    let launch = Launch::start(preset, out, args);
    let services = !args.contains(&"--inprocess");
    let run = services.then(|| launch.run_id(Duration::from_secs(30)));
    let (status, stderr) = launch.finish(Duration::from_secs(120));
    assert!(
        status.success(),
        "gprl run {args:?} failed: {status}\n{stderr}"
    );
    let summary = summary(out);
    assert_eq!(
        count(&summary, "episodes_published"),
        count(&summary, "episodes_received"),
        "{summary}"
    );
    assert_eq!(count(&summary, "lost_episodes"), 0, "{summary}");
    assert_eq!(count(&summary, "duplicate_episodes"), 0, "{summary}");
    assert_eq!(count(&summary, "dropped_episodes"), 0, "{summary}");
    assert!(count(&summary, "episodes") <= count(&summary, "episodes_received"));
    if let Some(run) = run {
        assert_left_nothing(run);
    }
    summary
}

const MOUNTAIN_CAR: &str = "[run]\nenv = \"mountain-car\"\nalgorithm = \"tabular-q\"\nseed = 5\n\
                            episodes = 24\n[evaluation]\nepisodes = 2\n";

/// GP-REINFORCE learns the pole from every seed (docs/pole.md: 10 of 10 within a dozen
/// steps). The learning check runs `--deterministic`: an asynchronous on-policy learner
/// takes the first E episodes of a version to arrive, which favours short (failing)
/// episodes, and under load that bias made the improvement check fail now and then.
const GP_POLE: &str =
    "[run]\nenv = \"pole\"\nalgorithm = \"gp-reinforce\"\nseed = 11\nsteps = 30\n\
                       [evaluation]\nepisodes = 20\n";

#[test]
fn three_workers_learn_the_pole_and_every_episode_arrives_once() {
    let scratch = Scratch::new("three");
    let preset = scratch.preset("pole", GP_POLE);
    let untrained = run_ok(
        &preset,
        &scratch.path("untrained"),
        &["--inprocess", "--steps", "1"],
    );
    let trained = run_ok(
        &preset,
        &scratch.path("trained"),
        &["--workers", "3", "--deterministic"],
    );
    let before = untrained["eval_mean_return"].as_f64().expect("a number");
    let after = trained["eval_mean_return"].as_f64().expect("a number");
    // The untrained policy falls after ~18 steps (return ~13); 30 steps reach ~95.
    assert!(
        after > before + 40.0,
        "no clear improvement: {before} -> {after}"
    );
    assert_eq!(count(&trained, "workers"), 3);
    assert_eq!(count(&trained, "gradient_steps"), 30);
    // GP-REINFORCE is on-policy: every update learned from exactly the E episodes it
    // allotted, and in a run without faults none is stale or written off.
    let episodes = count(&trained, "episodes");
    assert_eq!(episodes, 30 * 4);
    assert_eq!(count(&trained, "stale_episodes"), 0);
    assert_eq!(count(&trained, "written_off_episodes"), 0);
    assert!(episodes <= count(&trained, "episodes_received"));
}

fn assert_same_parameters(multi: &[f64], single: &[f64]) {
    assert_eq!(multi.len(), single.len());
    assert!(!multi.iter().all(|&p| p == 0.0), "nothing was learned");
    for (i, (a, b)) in multi.iter().zip(single).enumerate() {
        assert!(
            (a - b).abs() <= 1e-12,
            "parameter {i}: services {a}, in-process {b}"
        );
    }
}

/// The environment and the run length each algorithm is checked on.
fn determinism_case(algorithm: &str) -> (&'static str, &'static str) {
    match algorithm {
        "tabular-q" => ("mountain-car", "--episodes=24"),
        "gp-q" => ("mountain-car", "--episodes=6"),
        "reinforce" | "gp-reinforce" => ("pole", "--steps=6"),
        other => panic!("add a determinism case for the new algorithm `{other}`"),
    }
}

#[test]
fn deterministic_services_learn_what_the_inprocess_loop_learns() {
    let scratch = Scratch::new("determinism");
    // Every registered algorithm: a new one joins this check automatically.
    for &algorithm in gprl_rl::algorithms::AlgorithmConfig::NAMES {
        let (env, length) = determinism_case(algorithm);
        let text = format!(
            "[run]\nenv = \"{env}\"\nalgorithm = \"{algorithm}\"\nseed = 4\nsteps = 1\n\
             [evaluation]\nepisodes = 1\n"
        );
        let preset = scratch.preset(algorithm, &text);
        let layout = ["--workers", "3", length];
        let single = scratch.path(&format!("{algorithm}-inprocess"));
        run_ok(&preset, &single, &[&layout[..], &["--inprocess"]].concat());
        // Several environments per simulator change which process runs an episode, not
        // what the episode is.
        for envs in ["1", "2"] {
            let multi = scratch.path(&format!("{algorithm}-services-{envs}"));
            let flags = ["--deterministic", "--envs-per-worker", envs];
            run_ok(&preset, &multi, &[&layout[..], &flags].concat());
            assert_same_parameters(&parameters(&multi), &parameters(&single));
        }
    }
}

/// `metrics.csv` without its wall-clock column.
fn metrics_without_time(out: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(out.join("metrics.csv")).expect("metrics.csv");
    text.lines()
        .map(|row| {
            let mut cells: Vec<&str> = row.split(',').collect();
            cells.remove(3); // wall_s
            cells.join(",")
        })
        .collect()
}

#[test]
fn deterministic_services_write_the_metrics_of_the_inprocess_loop_evaluations_included() {
    let scratch = Scratch::new("metrics");
    let preset = scratch.preset("pole", GP_POLE);
    let layout = [
        "--workers",
        "2",
        "--steps",
        "6",
        "--set",
        "evaluation.every=2",
    ];
    let single = scratch.path("inprocess");
    run_ok(&preset, &single, &[&layout[..], &["--inprocess"]].concat());
    let multi = scratch.path("services");
    run_ok(
        &preset,
        &multi,
        &[&layout[..], &["--deterministic"]].concat(),
    );
    let rows = metrics_without_time(&single);
    assert_eq!(rows.len(), 7, "{rows:?}");
    // Every second row carries an evaluation.
    assert!(
        rows[2].split(',').nth(6).is_some_and(|c| !c.is_empty()),
        "{rows:?}"
    );
    assert_eq!(metrics_without_time(&multi), rows);
}

#[test]
fn one_and_four_workers_both_complete() {
    let scratch = Scratch::new("scaling");
    let preset = scratch.preset("pole", POLE);
    for workers in ["1", "4"] {
        let out = scratch.path(&format!("w{workers}"));
        let summary = run_ok(&preset, &out, &["--workers", workers, "--steps", "15"]);
        assert_eq!(summary["workers"].as_u64(), workers.parse().ok());
        assert_eq!(count(&summary, "gradient_steps"), 15);
    }
}

#[test]
fn sigint_stops_every_service_and_leaves_no_shared_memory() {
    let scratch = Scratch::new("sigint");
    let (launch, run) = long_run(&scratch, "long");
    assert_eq!(
        processes_of_run(&run.to_string()).len(),
        5,
        "learner + 2 simulators + 2 workers"
    );
    assert!(!leftover_files(run).is_empty(), "a live run has its files");
    let interrupted = Instant::now();
    launch.signal(libc::SIGINT);
    let (status, stderr) = launch.finish(Duration::from_secs(5));
    let took = interrupted.elapsed();
    assert!(!status.success(), "an interrupted run is not a success");
    assert!(stderr.contains("interrupted"), "stderr: {stderr}");
    assert!(took < Duration::from_secs(2), "took {took:?} to stop");
    assert_eq!(
        processes_of_run(&run.to_string()),
        Vec::<libc::pid_t>::new()
    );
    assert_eq!(leftover_files(run), Vec::<PathBuf>::new());
}

#[test]
fn two_runs_at_once_do_not_see_each_other() {
    let scratch = Scratch::new("isolation");
    let pole = scratch.preset("pole", POLE);
    let car = scratch.preset("car", MOUNTAIN_CAR);
    let pole_args = ["--workers", "2", "--steps", "10", "--deterministic"];
    let car_args = ["--workers", "2", "--episodes", "24", "--deterministic"];
    // Both at the same time, each deterministic: any episode crossing over would change
    // what the other learns.
    let pole_run = std::thread::spawn({
        let (pole, out) = (pole.clone(), scratch.path("pole"));
        move || run_ok(&pole, &out, &pole_args)
    });
    let car_summary = run_ok(&car, &scratch.path("car"), &car_args);
    let pole_summary = pole_run.join().expect("the pole run");
    assert_eq!(count(&car_summary, "episodes"), 24);
    assert_eq!(count(&pole_summary, "gradient_steps"), 10);
    run_ok(
        &pole,
        &scratch.path("pole-alone"),
        &[&pole_args[..2], &["--steps", "10", "--inprocess"]].concat(),
    );
    run_ok(
        &car,
        &scratch.path("car-alone"),
        &[&car_args[..2], &["--episodes", "24", "--inprocess"]].concat(),
    );
    assert_same_parameters(
        &parameters(&scratch.path("pole")),
        &parameters(&scratch.path("pole-alone")),
    );
    assert_same_parameters(
        &parameters(&scratch.path("car")),
        &parameters(&scratch.path("car-alone")),
    );
}
