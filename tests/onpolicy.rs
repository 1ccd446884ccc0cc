//! On-policy collection across processes (`docs/design.md` §3.2), end to end with real
//! processes: a version's batch is the episodes allotted with it, so a run without
//! faults learns what the in-process loop learns, to the bit; a slow worker's
//! episodes still make its share of every update (none is stale), and a worker killed
//! mid-share has that share written off, counted and collected again by its
//! replacement, and the run finishes. The `Launch` guard kills and reaps whatever is
//! left when a test ends.

mod common;

use std::time::Duration;

use common::*;
use gprl_wire::run::leftover_files;

const WAIT: Duration = Duration::from_secs(60);

/// REINFORCE on the pole, E = 6 over 3 workers (shares of 2 each), worker 2's
/// environment sleeping 2 ms a step: ~20 times slower than the others at the start.
const SLOW_WORKER: &str = "[run]\nenv = \"pole\"\nalgorithm = \"reinforce\"\nseed = 3\n\
                           steps = 8\nworkers = 3\n[algorithm]\nepisodes_per_step = 6\n\
                           [evaluation]\nepisodes = 2\n[simulator]\nstep_cost_us = 2000\n\
                           step_cost_mode = \"sleep\"\nstep_cost_workers = [2]\n";

#[test]
fn a_slow_worker_still_collects_its_share_of_every_update_and_nothing_is_stale() {
    let scratch = Scratch::new("onpolicy-slow");
    let preset = scratch.preset("slow", SLOW_WORKER);
    let out = scratch.path("run");
    let launch = Launch::start(&preset, &out, &[]);
    let run = launch.run_id(WAIT);
    let (status, stderr) = launch.finish(WAIT);
    assert!(status.success(), "the run failed: {status}\n{stderr}");
    let summary = summary(&out);
    assert_eq!(count(&summary, "gradient_steps"), 8, "{summary}");
    assert_eq!(count(&summary, "episodes"), 8 * 6, "{summary}");
    // Taking the first 6 to arrive would have left nearly all of worker 2's episodes
    // stale; with the allotment every published episode belongs to a batch.
    assert_eq!(count(&summary, "stale_episodes"), 0, "{summary}");
    assert_eq!(count(&summary, "written_off_episodes"), 0, "{summary}");
    assert_eq!(
        count(&summary, "episodes_published"),
        count(&summary, "episodes_received"),
        "{summary}"
    );
    assert_eq!(count(&summary, "lost_episodes"), 0, "{summary}");
    let by_worker: Vec<u64> = summary["episodes_published_by_worker"]
        .as_array()
        .expect("per worker")
        .iter()
        .map(|v| v.as_u64().expect("a count"))
        .collect();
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
    // The whole share of the killed incarnation, whether its episodes had arrived or not.
    assert_eq!(count(&summary, "written_off_episodes"), 2, "{summary}");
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
fn without_faults_the_allotment_collects_what_the_inprocess_loop_does() {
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
        // environments a share's episodes end in any order.
        for envs in ["1", "3"] {
            let out = scratch.path(&format!("{algorithm}-services-{envs}"));
            let multi = learned(&preset, &out, &["--envs-per-worker", envs]);
            assert_eq!(multi, single, "{algorithm}, {envs} environments per worker");
            assert_eq!(count(&summary(&out), "stale_episodes"), 0);
        }
    }
}
