//! Faults, end to end with real processes and real signals: services killed with SIGKILL
//! mid-run (each replaced, the run completes), a deterministic run killed anywhere or
//! resumed after its launcher died (it learns exactly what the uninterrupted run learns),
//! a service that keeps dying, a simulator that emits NaN, configuration errors (a launcher
//! killed with SIGKILL has its own test binary, `stale_runs.rs`). Each run has its own
//! output directory and run id; the `Launch` guard kills and reaps whatever is left when a
//! test ends.

mod common;

use std::time::{Duration, Instant};

use gprl_wire::run::leftover_files;
use gprl_wire::RunId;

use common::*;

/// Long enough that the kills land mid-run (a few seconds of updates), short enough for CI.
const STEPS: u64 = 1500;
const WAIT: Duration = Duration::from_secs(60);

/// `metrics.csv` has one row per update, 1 to `steps`, each once.
fn assert_every_update_once(out: &std::path::Path, steps: u64) {
    let rows = metric_steps(out);
    let expected: Vec<u64> = (1..=steps).collect();
    if rows != expected {
        let repeated = rows.windows(2).filter(|w| w[1] <= w[0]).count();
        let missing: Vec<_> = expected.iter().filter(|s| !rows.contains(s)).collect();
        panic!(
            "{} rows for {steps} updates: {repeated} out of order or repeated, missing {missing:?}",
            rows.len()
        );
    }
}

/// The run finished: it left no process and no file behind.
fn assert_clean(run: RunId) {
    assert_eq!(
        processes_of_run(&run.to_string()),
        Vec::<libc::pid_t>::new()
    );
    assert_eq!(leftover_files(run), Vec::<std::path::PathBuf>::new());
}

/// Start a pole run of [`STEPS`] updates with 2 workers (and `extra` flags) and wait until
/// it has made `rows` updates; returns the launch, its run id and output directory.
fn start_learning(
    scratch: &Scratch,
    extra: &[&str],
    rows: usize,
) -> (Launch, RunId, std::path::PathBuf) {
    let preset = scratch.preset("pole", POLE);
    let out = scratch.path("run");
    let steps = STEPS.to_string();
    let args = [&["--workers", "2", "--steps", &steps][..], extra].concat();
    let launch = Launch::start(&preset, &out, &args);
    let run = launch.run_id(WAIT);
    wait_for_rows(&out, rows, WAIT);
    (launch, run, out)
}

/// Kill the run's `role` of `worker` and wait until the launcher has replaced it.
fn kill_and_see_it_replaced(run: RunId, role: &str, worker: u32, limit: Duration) {
    let victim = wait_for_service(run, role, worker, None, WAIT);
    kill(victim);
    wait_for_service(run, role, worker, Some(victim), limit);
}

#[test]
fn a_killed_worker_and_a_killed_simulator_are_replaced_and_no_published_episode_is_lost() {
    let scratch = Scratch::new("kill-pair");
    let (launch, run, out) = start_learning(&scratch, &[], 50);
    // The launcher reaps a dead child and replaces its pair within a tick.
    kill_and_see_it_replaced(run, "worker", 0, Duration::from_secs(1));
    kill_and_see_it_replaced(run, "sim", 1, Duration::from_secs(1));
    let (status, stderr) = launch.finish(Duration::from_secs(180));
    assert!(status.success(), "the run failed: {status}\n{stderr}");
    assert!(stderr.contains("the worker 0 died"), "{stderr}");
    assert!(stderr.contains("the simulator 1 died"), "{stderr}");
    let summary = summary(&out);
    assert_eq!(count(&summary, "worker_restarts"), 1, "{summary}");
    assert_eq!(count(&summary, "simulator_restarts"), 1, "{summary}");
    assert_eq!(count(&summary, "learner_restarts"), 0, "{summary}");
    assert_eq!(count(&summary, "gradient_steps"), STEPS);
    // The episodes in flight died with their processes; every published one arrived, once.
    // A worker killed between sending an episode and reporting it is one short in the
    // workers' count: the learner may have received up to one more per kill.
    let published = count(&summary, "episodes_published");
    let received = count(&summary, "episodes_received");
    assert!(
        published <= received && received <= published + 2,
        "{summary}"
    );
    assert_eq!(count(&summary, "lost_episodes"), 0, "{summary}");
    assert_eq!(count(&summary, "duplicate_episodes"), 0, "{summary}");
    assert_every_update_once(&out, STEPS);
    assert_clean(run);
}

#[test]
fn a_killed_learner_restarts_from_its_checkpoint_and_the_run_completes() {
    let scratch = Scratch::new("kill-learner");
    let (launch, run, out) = start_learning(&scratch, &[], 100);
    kill_and_see_it_replaced(run, "learner", 0, Duration::from_secs(1));
    let (status, stderr) = launch.finish(Duration::from_secs(180));
    assert!(status.success(), "the run failed: {status}\n{stderr}");
    assert!(
        stderr.contains("the learner died") && stderr.contains("from the checkpoint of update"),
        "{stderr}"
    );
    let summary = summary(&out);
    assert_eq!(count(&summary, "learner_restarts"), 1, "{summary}");
    assert_eq!(count(&summary, "gradient_steps"), STEPS);
    // At most one checkpoint interval of learning is lost: the metrics went back to the
    // checkpoint and every update from there was reported again, once.
    assert_every_update_once(&out, STEPS);
    // What the dead learner held: the episodes since its last report and its buffer
    // (2 workers × 16), never more than a checkpoint interval's (10 updates × 4).
    let published = count(&summary, "episodes_published");
    let received = count(&summary, "episodes_received");
    let lost = count(&summary, "lost_episodes");
    assert_eq!(published, received + lost, "{summary}");
    assert!(lost <= 10 * 4 + 2 * 16, "{summary}");
    assert!(parameters(&out).iter().all(|p| p.is_finite()));
    assert_clean(run);
}

/// What the in-process loop learns in [`STEPS`] updates with 2 workers: the reference for
/// the deterministic runs below.
fn uninterrupted_parameters(scratch: &Scratch) -> Vec<f64> {
    let preset = scratch.preset("pole", POLE);
    let out = scratch.path("uninterrupted");
    let steps = STEPS.to_string();
    let launch = Launch::start(
        &preset,
        &out,
        &["--inprocess", "--workers", "2", "--steps", &steps],
    );
    let (status, stderr) = launch.finish(WAIT);
    assert!(status.success(), "{stderr}");
    parameters(&out)
}

#[test]
fn a_deterministic_run_killed_anywhere_learns_exactly_what_the_uninterrupted_run_learns() {
    let scratch = Scratch::new("kill-deterministic");
    let expected = uninterrupted_parameters(&scratch);
    let (launch, run, out) = start_learning(&scratch, &["--deterministic"], 100);
    // Every service is replaced, the learner first.
    kill_and_see_it_replaced(run, "learner", 0, Duration::from_secs(2));
    wait_for_rows(&out, 300, WAIT);
    kill(wait_for_service(run, "worker", 1, None, WAIT));
    let (status, stderr) = launch.finish(Duration::from_secs(180));
    assert!(status.success(), "the run failed: {status}\n{stderr}");
    let summary = summary(&out);
    assert_eq!(count(&summary, "learner_restarts"), 1, "{summary}");
    assert_eq!(count(&summary, "worker_restarts"), 1, "{summary}");
    assert_eq!(parameters(&out), expected, "{stderr}");
    assert_every_update_once(&out, STEPS);
    assert_clean(run);
}

#[test]
fn resume_after_the_launcher_was_killed_learns_exactly_what_the_uninterrupted_run_learns() {
    let scratch = Scratch::new("resume");
    let expected = uninterrupted_parameters(&scratch);
    let (launch, run, out) = start_learning(&scratch, &["--deterministic"], 100);
    launch.signal(libc::SIGKILL);
    let _ = launch.finish(Duration::from_secs(5));
    // Its services stop by themselves (parent-death signal); the learner checkpoints.
    let deadline = Instant::now() + Duration::from_secs(3);
    while !processes_of_run(&run.to_string()).is_empty() {
        assert!(Instant::now() < deadline, "services outlived the launcher");
        std::thread::sleep(Duration::from_millis(10));
    }
    assert!(!out.join("summary.json").exists());
    let resumed = std::process::Command::new(GPRL)
        .args(["run", "--resume"])
        .arg(&out)
        .output()
        .expect("run gprl");
    let stderr = String::from_utf8_lossy(&resumed.stderr);
    assert!(resumed.status.success(), "resume failed: {stderr}");
    assert_eq!(parameters(&out), expected);
    assert_eq!(count(&summary(&out), "gradient_steps"), STEPS);
    // The updates the learner made between the launcher's death and its own have no row
    // (no launcher lived to write them), except the checkpoint's; the rest is complete.
    let rows = metric_steps(&out);
    assert!(rows.windows(2).all(|w| w[0] < w[1]), "rows out of order");
    assert_eq!(rows.first(), Some(&1));
    assert_eq!(rows.last(), Some(&STEPS));
    assert_eq!(leftover_files(run), Vec::<std::path::PathBuf>::new());
}

#[test]
fn a_service_that_keeps_dying_stops_the_run_with_a_clear_message() {
    let scratch = Scratch::new("crash-loop");
    let preset = scratch.preset("pole", POLE);
    let out = scratch.path("run");
    let launch = Launch::start_with_env(
        &preset,
        &out,
        &["--workers", "2"],
        &[("GPRL_FAULT_CRASH", "worker")],
    );
    let run = launch.run_id(WAIT);
    let (status, stderr) = launch.finish(Duration::from_secs(30));
    assert_eq!(status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("died 3 times within 10 s") && stderr.contains("run is stopped"),
        "{stderr}"
    );
    assert_clean(run);
}

#[test]
fn a_simulator_emitting_nan_leads_to_dropped_counted_episodes_and_finite_parameters() {
    let scratch = Scratch::new("nan");
    let preset = scratch.preset("pole", POLE);
    let out = scratch.path("nan");
    // Every 300th step of each simulator reports a NaN reward: most episodes (20-100 steps)
    // arrive clean, a few carry the NaN, so the run still reaches its target.
    let launch = Launch::start_with_env(
        &preset,
        &out,
        &["--workers", "2", "--steps", "20"],
        &[("GPRL_FAULT_NAN_EVERY", "300")],
    );
    let (status, stderr) = launch.finish(Duration::from_secs(120));
    assert!(status.success(), "the run failed: {status}\n{stderr}");
    let summary = summary(&out);
    let dropped = count(&summary, "dropped_episodes");
    assert!(dropped > 0, "no episode was dropped: {summary}");
    assert!(
        stderr.contains("refused episode") && stderr.contains("non-finite"),
        "the reason is not logged: {stderr}"
    );
    // Accounting: everything published arrived; what was refused is what was dropped.
    assert_eq!(
        count(&summary, "episodes_published"),
        count(&summary, "episodes_received"),
        "{summary}"
    );
    assert_eq!(
        stderr.matches("refused episode").count() as u64,
        dropped,
        "{summary}"
    );
    assert_eq!(count(&summary, "gradient_steps"), 20);
    let parameters = parameters(&out);
    assert!(!parameters.is_empty());
    assert!(
        parameters.iter().all(|p| p.is_finite()),
        "a non-finite parameter was learned: {parameters:?}"
    );
    assert!(summary["eval_mean_return"]
        .as_f64()
        .is_some_and(f64::is_finite));
}

#[test]
fn configuration_errors_exit_2_naming_the_key_before_any_process_starts() {
    let scratch = Scratch::new("config");
    // Two workers, so a valid configuration would start services (no `--workers` flag:
    // it would override the bad `--set`s).
    let preset = scratch.preset(
        "pole",
        "[run]\nenv = \"pole\"\nalgorithm = \"reinforce\"\nseed = 11\nsteps = 5\nworkers = 2\n",
    );
    let bad = [
        ("run.workers=0", "run.workers"),
        ("run.nonsense=1", "run.nonsense"),
        ("run.workers=abc", "run.workers"),
        ("run.envs_per_worker=0", "run.envs_per_worker"),
    ];
    for (set, key) in bad {
        let out = scratch.path(&format!("bad-{}", key.replace('.', "-")));
        let launch = Launch::start(&preset, &out, &["--set", set]);
        let (status, stderr) = launch.finish(Duration::from_secs(30));
        assert_eq!(status.code(), Some(2), "--set {set}: {stderr}");
        assert!(
            stderr.contains(key),
            "--set {set} does not name {key}: {stderr}"
        );
        // The output directory (with the run id and the config the services read) is
        // made before any service starts: no directory, no service.
        assert!(!out.exists(), "--set {set} created {}", out.display());
        let out_text = out.to_string_lossy().into_owned();
        let lingering = processes_mentioning(&out_text);
        assert!(lingering.is_empty(), "--set {set} left {lingering:?}");
    }
}

#[test]
fn a_run_too_big_for_dev_shm_exits_2_saying_what_to_change() {
    let scratch = Scratch::new("shm");
    let preset = scratch.preset("pole", POLE);
    let out = scratch.path("run");
    let launch = Launch::start(
        &preset,
        &out,
        // Within every ceiling of the configuration (launch/bounds.rs), but 1 TB of
        // episode buffers.
        &[
            "--workers",
            "256",
            "--envs-per-worker",
            "256",
            "--set",
            "env.max_steps=100000",
        ],
    );
    let (status, stderr) = launch.finish(Duration::from_secs(30));
    assert_eq!(status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("/dev/shm") && stderr.contains("envs_per_worker"),
        "{stderr}"
    );
    let run: RunId = std::fs::read_to_string(out.join("run_id"))
        .expect("run id")
        .trim()
        .parse()
        .expect("a run id");
    assert_clean(run);
}
