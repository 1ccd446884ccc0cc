//! On-policy collection across processes (`docs/design.md` §3.2), end to end with real
//! processes: a version's batch is the episodes allotted with it, so a run without
//! faults where no slot moved learns what the in-process loop learns, to the bit; a slow
//! worker's episodes still make its share of every update (none is stale), or, with
//! `run.take_over_slots`, the others take over the slots it has not started and every
//! batch is still whole; and a worker killed mid-share has that share written off,
//! counted and collected again by its replacement, and the run finishes; with
//! `run.policy_lag = 1`, workers done with their share collect the next batch's with the
//! policy they hold, and those episodes enter that batch. The `Launch`
//! guard kills and reaps whatever is left when a test ends.

mod common;

use std::time::Duration;

use common::*;
use gprl_wire::run::leftover_files;

const WAIT: Duration = Duration::from_secs(60);

/// REINFORCE on the pole, E = 6 over 3 workers (shares of 2 each), worker 2's
/// environment sleeping 2 ms a step: ~20 times slower than the others at the start.
/// Nobody takes over its slots and nobody goes on with the next batch: each worker
/// collects its share.
const SLOW_WORKER: &str = "[run]\nenv = \"pole\"\nalgorithm = \"reinforce\"\nseed = 3\n\
                           steps = 8\nworkers = 3\ntake_over_slots = false\npolicy_lag = 0\n\
                           [algorithm]\nepisodes_per_step = 6\n\
                           [evaluation]\nepisodes = 2\n[simulator]\nstep_cost_us = 2000\n\
                           step_cost_mode = \"sleep\"\nstep_cost_workers = [2]\n";

#[test]
fn a_slow_worker_still_collects_its_share_of_every_update_and_nothing_is_stale() {
    let scratch = Scratch::new("onpolicy-slow");
    let out = scratch.path("run");
    // Taking the first 6 to arrive would have left nearly all of worker 2's episodes
    // stale; with the allotment every published episode belongs to a batch.
    let (summary, run) = run_every_episode_learned(&scratch, SLOW_WORKER, &out, 8, 6);
    assert_eq!(count(&summary, "moved_slots"), 0, "{summary}");
    let by_worker = published_by_worker(&summary);
    // Each worker published its share of the 8 updates (2 each) and at most the share of
    // the version published with the target (collected, not learned from): nothing was
    // stale, so every other one of them entered its version's update.
    assert_eq!(by_worker.len(), 3, "{summary}");
    for (worker, &published) in by_worker.iter().enumerate() {
        assert!(
            (8 * 2..=9 * 2).contains(&published),
            "worker {worker}: {published}\n{summary}"
        );
    }
    assert_eq!(leftover_files(run), Vec::<std::path::PathBuf>::new());
}

#[test]
fn with_a_policy_lag_the_fast_workers_go_on_and_their_episodes_enter_the_next_batch() {
    let scratch = Scratch::new("onpolicy-lag");
    let out = scratch.path("run");
    let lagged = SLOW_WORKER.replace("policy_lag = 0", "policy_lag = 1");
    let (summary, run) = run_every_episode_learned(&scratch, &lagged, &out, 8, 6);
    // Update u learned from the batch of version u − 1: episodes of that version and,
    // started ahead by a worker done with its share, of the one before (all of them, when
    // every worker got there before the version); never older, never newer.
    let oldest = metrics_column(&out, "oldest_policy_version");
    let newest = metrics_column(&out, "newest_policy_version");
    let steps = metrics_column(&out, "step");
    for ((step, old), new) in steps.iter().zip(&oldest).zip(&newest) {
        assert!(
            *old + 2 >= *step && old <= new && *new < *step,
            "update {step}: {old}..{new}"
        );
    }
    // Waiting for the slow worker, the others started their shares of the next batch.
    assert!(
        steps
            .iter()
            .zip(&oldest)
            .any(|(step, old)| old + 2 == *step),
        "no lagged episode was learned from: {oldest:?}\n{summary}"
    );
    assert_eq!(leftover_files(run), Vec::<std::path::PathBuf>::new());
}

/// Run `preset_text` to the end into `out`; assert that it made `steps` updates of
/// `episodes` each and that every episode it started entered its batch: none stale, lost,
/// twice or written off. Returns the summary and the run's id.
fn run_every_episode_learned(
    scratch: &Scratch,
    preset_text: &str,
    out: &std::path::Path,
    steps: u64,
    episodes: u64,
) -> (serde_json::Value, gprl_wire::RunId) {
    let preset = scratch.preset("preset", preset_text);
    let launch = Launch::start(&preset, out, &[]);
    let run = launch.run_id(WAIT);
    let (status, stderr) = launch.finish(WAIT);
    assert!(status.success(), "the run failed: {status}\n{stderr}");
    let summary = summary(out);
    assert_eq!(count(&summary, "gradient_steps"), steps, "{summary}");
    assert_eq!(count(&summary, "episodes"), steps * episodes, "{summary}");
    for key in [
        "stale_episodes",
        "written_off_episodes",
        "duplicate_episodes",
        "lost_episodes",
    ] {
        assert_eq!(count(&summary, key), 0, "{key}: {summary}");
    }
    assert_eq!(
        count(&summary, "episodes_published"),
        count(&summary, "episodes_received"),
        "{summary}"
    );
    (summary, run)
}

fn published_by_worker(summary: &serde_json::Value) -> Vec<u64> {
    summary["episodes_published_by_worker"]
        .as_array()
        .expect("per worker")
        .iter()
        .map(|v| v.as_u64().expect("a count"))
        .collect()
}

/// The column `name` of `metrics.csv` in `out`, one value per update.
fn metrics_column(out: &std::path::Path, name: &str) -> Vec<u64> {
    let text = std::fs::read_to_string(out.join("metrics.csv")).expect("metrics.csv");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("a header").split(',').collect();
    let column = header
        .iter()
        .position(|h| *h == name)
        .unwrap_or_else(|| panic!("no {name} column"));
    lines
        .map(|row| {
            row.split(',')
                .nth(column)
                .and_then(|v| v.parse().ok())
                .unwrap_or_else(|| panic!("bad metrics row {row}"))
        })
        .collect()
}

/// REINFORCE on the pole, E = 12 over 3 workers (shares of 4), worker 2's environment
/// sleeping 2 ms a step: its first episode of a version takes ≥ 36 ms, the others' whole
/// shares a few.
const TAKEN_OVER: &str = "[run]\nenv = \"pole\"\nalgorithm = \"reinforce\"\nseed = 3\n\
                          steps = 6\nworkers = 3\n[algorithm]\nepisodes_per_step = 12\n\
                          [evaluation]\nepisodes = 2\n[simulator]\nstep_cost_us = 2000\n\
                          step_cost_mode = \"sleep\"\nstep_cost_workers = [2]\n";

#[test]
fn the_others_take_over_a_slow_workers_unstarted_slots_and_every_batch_is_whole() {
    let scratch = Scratch::new("onpolicy-take-over");
    let out = scratch.path("run");
    let (summary, run) = run_every_episode_learned(&scratch, TAKEN_OVER, &out, 6, 12);
    let moved = count(&summary, "moved_slots");
    assert!(moved > 0, "no slot moved: {summary}");
    let by_update = metrics_column(&out, "moved_slots");
    assert_eq!(by_update.len(), 6);
    assert!(by_update.windows(2).all(|w| w[0] <= w[1]), "{by_update:?}");
    assert!(by_update[5] > 0 && by_update[5] <= moved, "{by_update:?}");
    // The slow worker collected fewer than its 6 × 4: what it did not start, the others
    // did (with every batch whole, they published the rest).
    let by_worker = published_by_worker(&summary);
    assert!(by_worker[2] < 6 * 4, "{by_worker:?}");
    assert_eq!(leftover_files(run), Vec::<std::path::PathBuf>::new());
}

/// REINFORCE on the pole, E = 4 over 2 workers (shares of 2), worker 1 sleeping 20 ms a
/// step, so its share (two episodes of ≥ 18 steps at the start) takes most of each
/// update's time.
const KILLED_WORKER: &str = "[run]\nenv = \"pole\"\nalgorithm = \"reinforce\"\nseed = 4\n\
                             steps = 5\nworkers = 2\n[algorithm]\nepisodes_per_step = 4\n\
                             [evaluation]\nepisodes = 2\n[simulator]\nstep_cost_us = 20000\n\
                             step_cost_mode = \"sleep\"\nstep_cost_workers = [1]\n";

#[test]
fn a_worker_killed_mid_share_has_the_share_written_off_and_the_run_finishes() {
    let scratch = Scratch::new("onpolicy-kill");
    let preset = scratch.preset("kill", KILLED_WORKER);
    let out = scratch.path("run");
    let launch = Launch::start(&preset, &out, &[]);
    let run = launch.run_id(WAIT);
    wait_for_rows(&out, 2, WAIT);
    // Version 2 went out just before its row: worker 1 is collecting its share now.
    std::thread::sleep(Duration::from_millis(50));
    let victim = wait_for_service(run, "worker", 1, None, WAIT);
    kill(victim);
    wait_for_service(run, "worker", 1, Some(victim), Duration::from_secs(5));
    let (status, stderr) = launch.finish(WAIT);
    assert!(status.success(), "the run failed: {status}\n{stderr}");
    assert!(stderr.contains("the worker 1 died"), "{stderr}");
    let summary = summary(&out);
    assert_eq!(count(&summary, "worker_restarts"), 1, "{summary}");
    assert_eq!(count(&summary, "gradient_steps"), 5, "{summary}");
    assert_eq!(count(&summary, "episodes"), 5 * 4, "{summary}");
    // The whole share of the killed incarnation in the open batch, whether its episodes
    // had arrived or not: 2, or 1 when worker 0 had taken over the slot it had not started
    // yet; and its share of the batch allotted ahead (2) unless it had finished it.
    let written_off = count(&summary, "written_off_episodes");
    assert!((1..=4).contains(&written_off), "{summary}");
    assert_eq!(count(&summary, "stale_episodes"), 0, "{summary}");
    // A worker killed between sending an episode and reporting it is one short.
    let published = count(&summary, "episodes_published");
    let received = count(&summary, "episodes_received");
    assert!(
        published <= received && received <= published + 1,
        "{summary}"
    );
    assert_eq!(count(&summary, "lost_episodes"), 0, "{summary}");
    assert_eq!(count(&summary, "duplicate_episodes"), 0, "{summary}");
    assert_eq!(metric_steps(&out), (1..=5).collect::<Vec<u64>>());
    assert_eq!(leftover_files(run), Vec::<std::path::PathBuf>::new());
}

/// Run `args` on `preset` to the end and return its parameters.
fn learned(preset: &str, out: &std::path::Path, args: &[&str]) -> Vec<f64> {
    let launch = Launch::start(preset, out, args);
    let (status, stderr) = launch.finish(WAIT);
    assert!(
        status.success(),
        "gprl run {args:?} failed: {status}\n{stderr}"
    );
    parameters(out)
}

#[test]
fn without_faults_or_lag_the_allotment_collects_what_the_inprocess_loop_does() {
    let scratch = Scratch::new("onpolicy-same");
    for algorithm in ["reinforce", "gp-reinforce"] {
        let text = format!(
            "[run]\nenv = \"pole\"\nalgorithm = \"{algorithm}\"\nseed = 6\nsteps = 6\n\
             workers = 3\n[evaluation]\nepisodes = 1\n"
        );
        let preset = scratch.preset(algorithm, &text);
        let single = learned(
            &preset,
            &scratch.path(&format!("{algorithm}-in")),
            &["--inprocess"],
        );
        assert!(!single.iter().all(|&p| p == 0.0), "nothing was learned");
        // Not --deterministic: the workers run free within their shares; with several
        // environments a share's episodes end in any order. A moved slot is collected by
        // another worker (the same in distribution, not the same episode), so with
        // slots taken over the parameters are the same only where none moved.
        for (envs, take_over) in [("1", "false"), ("3", "false"), ("1", "true")] {
            let out = scratch.path(&format!("{algorithm}-services-{envs}-{take_over}"));
            let set = format!("run.take_over_slots={take_over}");
            let multi = learned(
                &preset,
                &out,
                &[
                    "--envs-per-worker",
                    envs,
                    "--set",
                    &set,
                    "--set",
                    "run.policy_lag=0",
                ],
            );
            let summary = summary(&out);
            assert_eq!(count(&summary, "stale_episodes"), 0);
            assert_eq!(
                count(&summary, "episodes"),
                count(&summary, "gradient_steps") * 4
            );
            if count(&summary, "moved_slots") == 0 {
                assert_eq!(multi, single, "{algorithm}, {envs} environments per worker");
            }
        }
    }
}
