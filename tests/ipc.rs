//! The multi-process system end to end: each test starts the real `gprl` binary, which
//! starts its simulator, worker and learner processes.
//!
//! Every run gets its own output directory and its own run id (hence its own service
//! names and shared-memory files); a guard kills and reaps the launcher, and any service
//! process of the run still alive, when a test ends, passing or failing.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use gprl_wire::run::leftover_files;
use gprl_wire::RunId;
use serde_json::Value;

const GPRL: &str = env!("CARGO_BIN_EXE_gprl");

/// A scratch directory per test, removed when the test passes.
struct Scratch(PathBuf);

impl Scratch {
    fn new(name: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("gprl-ipc-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("create scratch dir");
        Self(dir)
    }

    fn path(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }

    /// A preset file for this test.
    fn preset(&self, name: &str, text: &str) -> String {
        let path = self.path(&format!("{name}.toml"));
        std::fs::write(&path, text).expect("write preset");
        path.to_string_lossy().into_owned()
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

/// A running `gprl run`: killed and reaped, with every process of its run, on drop.
struct Launch {
    child: Child,
    out: PathBuf,
}

impl Launch {
    fn start(preset: &str, out: &Path, args: &[&str]) -> Self {
        let child = Command::new(GPRL)
            .arg("run")
            .arg(preset)
            .arg("--out")
            .arg(out)
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start gprl");
        Self {
            child,
            out: out.to_owned(),
        }
    }

    /// Wait for the launcher to exit (at most `limit`); its status and stderr.
    fn finish(mut self, limit: Duration) -> (ExitStatus, String) {
        let deadline = Instant::now() + limit;
        loop {
            if let Some(status) = self.child.try_wait().expect("wait") {
                let mut stderr = String::new();
                if let Some(mut pipe) = self.child.stderr.take() {
                    use std::io::Read;
                    let _ = pipe.read_to_string(&mut stderr);
                }
                return (status, stderr);
            }
            assert!(
                Instant::now() < deadline,
                "gprl run did not finish within {limit:?}"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// The run id, once the launcher has written it.
    fn run_id(&self, limit: Duration) -> RunId {
        let path = self.out.join("run_id");
        let deadline = Instant::now() + limit;
        loop {
            if let Some(id) = std::fs::read_to_string(&path)
                .ok()
                .and_then(|t| t.trim().parse().ok())
            {
                return id;
            }
            assert!(Instant::now() < deadline, "no run id after {limit:?}");
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    fn signal(&self, signal: libc::c_int) {
        // SAFETY: kill has no memory-safety preconditions; the pid is our unreaped child.
        unsafe { libc::kill(self.child.id() as libc::pid_t, signal) };
    }
}

impl Drop for Launch {
    fn drop(&mut self) {
        if self.child.try_wait().ok().flatten().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
        if let Ok(id) = std::fs::read_to_string(self.out.join("run_id")) {
            for pid in processes_of_run(id.trim()) {
                // SAFETY: as above; these are leftovers of this test's run.
                unsafe { libc::kill(pid, libc::SIGKILL) };
            }
        }
    }
}

/// Live processes whose command line names the run (every service gets `--run-id ID`).
fn processes_of_run(id: &str) -> Vec<libc::pid_t> {
    let Ok(entries) = std::fs::read_dir("/proc") else {
        return Vec::new();
    };
    entries
        .flatten()
        .filter_map(|entry| entry.file_name().to_str()?.parse::<libc::pid_t>().ok())
        .filter(|pid| {
            let cmdline = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap_or_default();
            let state = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
            let zombie = state
                .rsplit(')')
                .next()
                .is_some_and(|rest| rest.trim_start().starts_with('Z'));
            !zombie
                && String::from_utf8_lossy(&cmdline)
                    .split('\0')
                    .any(|arg| arg == id)
        })
        .collect()
}

fn summary(out: &Path) -> Value {
    let text = std::fs::read_to_string(out.join("summary.json")).expect("summary.json");
    serde_json::from_str(&text).expect("summary.json parses")
}

fn parameters(out: &Path) -> Vec<f64> {
    let text = std::fs::read_to_string(out.join("parameters.json")).expect("parameters.json");
    serde_json::from_str(&text).expect("parameters.json parses")
}

fn count(summary: &Value, key: &str) -> u64 {
    summary[key]
        .as_u64()
        .unwrap_or_else(|| panic!("summary.{key} is a count: {summary}"))
}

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
    assert_eq!(count(&summary, "duplicate_episodes"), 0, "{summary}");
    assert_eq!(count(&summary, "dropped_episodes"), 0, "{summary}");
    assert!(count(&summary, "episodes") <= count(&summary, "episodes_received"));
    if let Some(run) = run {
        assert_eq!(
            leftover_files(run),
            Vec::<PathBuf>::new(),
            "files of the run left behind"
        );
        assert_eq!(
            processes_of_run(&run.to_string()),
            Vec::<libc::pid_t>::new(),
            "processes left"
        );
    }
    summary
}

const POLE: &str = "[run]\nenv = \"pole\"\nalgorithm = \"reinforce\"\nseed = 11\nsteps = 100\n\
                    [evaluation]\nepisodes = 20\n";
const MOUNTAIN_CAR: &str = "[run]\nenv = \"mountain-car\"\nalgorithm = \"tabular-q\"\nseed = 5\n\
                            episodes = 24\n[evaluation]\nepisodes = 2\n";

#[test]
fn three_workers_learn_the_pole_and_every_episode_arrives_once() {
    let scratch = Scratch::new("three");
    let preset = scratch.preset("pole", POLE);
    let untrained = run_ok(
        &preset,
        &scratch.path("untrained"),
        &["--inprocess", "--steps", "1"],
    );
    let trained = run_ok(&preset, &scratch.path("trained"), &["--workers", "3"]);
    let before = untrained["eval_mean_return"].as_f64().expect("a number");
    let after = trained["eval_mean_return"].as_f64().expect("a number");
    // The untrained policy falls after ~18 steps (return ~13); 100 steps reach ~99.
    assert!(
        after > before + 40.0,
        "no clear improvement: {before} -> {after}"
    );
    assert_eq!(count(&trained, "workers"), 3);
    assert_eq!(count(&trained, "gradient_steps"), 100);
    // REINFORCE is on-policy: it used exactly E per step and counted the rest as stale.
    let episodes = count(&trained, "episodes");
    assert_eq!(episodes, 100 * 4);
    assert!(episodes + count(&trained, "stale_episodes") <= count(&trained, "episodes_received"));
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

/// Start a run that would take minutes and wait until it is learning.
fn long_run(scratch: &Scratch, name: &str) -> (Launch, RunId) {
    let preset = scratch.preset(name, POLE);
    let launch = Launch::start(
        &preset,
        &scratch.path(name),
        &["--workers", "2", "--steps", "1000000"],
    );
    let run = launch.run_id(Duration::from_secs(30));
    let metrics = scratch.path(name).join("metrics.csv");
    let deadline = Instant::now() + Duration::from_secs(30);
    while std::fs::read_to_string(&metrics).map_or(0, |t| t.lines().count()) < 3 {
        assert!(
            Instant::now() < deadline,
            "the run never reported an update"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    (launch, run)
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
fn a_worker_that_dies_stops_the_run_with_a_clear_message() {
    let scratch = Scratch::new("death");
    let (launch, run) = long_run(&scratch, "long");
    let worker = processes_of_run(&run.to_string())
        .into_iter()
        .find(|pid| {
            let cmdline = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap_or_default();
            cmdline.split(|&b| b == 0).nth(1) == Some(b"worker".as_slice())
        })
        .expect("a worker process");
    // SAFETY: kill has no memory-safety preconditions; the pid belongs to this test's run.
    unsafe { libc::kill(worker, libc::SIGKILL) };
    let (status, stderr) = launch.finish(Duration::from_secs(10));
    assert_eq!(status.code(), Some(1), "stderr: {stderr}");
    assert!(
        stderr.contains("worker") && stderr.contains("exited unexpectedly"),
        "stderr: {stderr}"
    );
    assert_eq!(
        processes_of_run(&run.to_string()),
        Vec::<libc::pid_t>::new()
    );
    assert_eq!(
        leftover_files(run),
        Vec::<PathBuf>::new(),
        "the killed worker's files were cleaned"
    );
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
