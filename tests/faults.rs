//! Faults, end to end with real processes: a simulator that emits NaN, a launcher killed
//! with SIGKILL, configuration errors. Each run has its own output directory and run id;
//! the `Launch` guard kills and reaps whatever is left when a test ends.

mod common;

use std::time::{Duration, Instant};

use gprl_wire::run::leftover_files;

use common::*;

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
fn a_launcher_killed_with_sigkill_leaves_no_process_and_the_next_run_cleans_its_files() {
    let scratch = Scratch::new("sigkill");
    let (launch, dead) = long_run(&scratch, "killed");
    assert_eq!(processes_of_run(&dead.to_string()).len(), 5);
    let killed = Instant::now();
    launch.signal(libc::SIGKILL);
    let (status, _) = launch.finish(Duration::from_secs(5));
    assert!(!status.success());
    // Every service got SIGTERM from the kernel (PR_SET_PDEATHSIG) and stops by itself.
    while !processes_of_run(&dead.to_string()).is_empty() {
        assert!(
            killed.elapsed() < Duration::from_secs(2),
            "services outlived the launcher: {:?}",
            processes_of_run(&dead.to_string())
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    assert!(
        !leftover_files(dead).is_empty(),
        "a launcher killed with SIGKILL cannot clean up"
    );
    // Files younger than two seconds are left alone (their run may be starting).
    std::thread::sleep(Duration::from_millis(2100));
    let preset = scratch.preset("short", POLE);
    let out = scratch.path("next");
    let next = Launch::start(&preset, &out, &["--workers", "2", "--steps", "5"]);
    let (status, stderr) = next.finish(Duration::from_secs(120));
    assert!(status.success(), "the next run failed: {status}\n{stderr}");
    assert!(stderr.contains(&dead.to_string()), "stderr: {stderr}");
    assert_eq!(leftover_files(dead), Vec::<std::path::PathBuf>::new());
    assert_eq!(count(&summary(&out), "gradient_steps"), 5);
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
        let lingering: Vec<_> = std::fs::read_dir("/proc")
            .into_iter()
            .flatten()
            .flatten()
            .filter(|entry| {
                std::fs::read(entry.path().join("cmdline"))
                    .is_ok_and(|c| String::from_utf8_lossy(&c).contains(&out_text))
            })
            .collect();
        assert!(lingering.is_empty(), "--set {set} left {lingering:?}");
    }
}
