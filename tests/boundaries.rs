//! Hostile input at the launcher's boundaries, with the real binary: sizes over their
//! ceiling (refused with exit 2 before anything is allocated, under a memory limit), an
//! output directory that holds a run or cannot be written, a file size limit reached
//! mid-run, SIGHUP, SIGINT and SIGTERM to a run with services and to one in process (a
//! stopped run's summary says so), the file modes of a run, stray processes that open a
//! run's services with the wrong types or another run's id, and one that publishes
//! malformed episodes.

mod common;

use std::os::unix::fs::PermissionsExt;
use std::os::unix::process::CommandExt;
use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use gprl_rl::Shapes;
use gprl_wire::codec;
use gprl_wire::messages::{EpisodeHeader, SnapshotHeader, EPISODE_FORMAT};
use gprl_wire::ports::Line;
use gprl_wire::run::leftover_files;
use gprl_wire::{Channel, Limits, RunId, ServiceNames};
use iceoryx2::prelude::ServiceName;

use common::*;

/// `gprl ARGS` to its end, with the soft resource limit `limit` (RLIMIT_AS, RLIMIT_FSIZE)
/// set to `bytes` if given.
fn gprl(args: &[&str], limit: Option<(libc::__rlimit_resource_t, u64)>) -> Output {
    let mut command = Command::new(GPRL);
    command.args(args).stdin(Stdio::null());
    if let Some((resource, bytes)) = limit {
        // SAFETY: setrlimit is async-signal-safe and changes only the child's limits.
        unsafe {
            command.pre_exec(move || {
                let limit = libc::rlimit {
                    rlim_cur: bytes,
                    rlim_max: bytes,
                };
                if libc::setrlimit(resource, &limit) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                Ok(())
            });
        }
    }
    command.output().expect("run gprl")
}

fn stderr(output: &Output) -> String {
    String::from_utf8_lossy(&output.stderr).into_owned()
}

/// No file of a run is in `dir`, and no process names it.
fn assert_nothing_started(dir: &Path) {
    for name in ["run_id", "config.toml", "metrics.csv", "checkpoint.bin"] {
        assert!(
            !dir.join(name).exists(),
            "{} exists",
            dir.join(name).display()
        );
    }
    // Every service is started with `--config DIR/config.toml`.
    let text = dir.join("config.toml").to_string_lossy().into_owned();
    let lingering = processes_mentioning(&text);
    assert!(lingering.is_empty(), "processes of {text}: {lingering:?}");
}

#[test]
fn sizes_over_their_ceiling_exit_2_naming_the_limit_before_anything_is_allocated() {
    let scratch = Scratch::new("ceilings");
    // The two measured failures first (an abort allocating 104 GB; a hang in
    // iceoryx2's reallocation), then the other sizes a user can type.
    let cases: [(&[&str], &str); 6] = [
        (
            &[
                "pole-reinforce",
                "--inprocess",
                "--set",
                "evaluation.episodes=1000000000",
                "--steps",
                "1",
            ],
            "evaluation.episodes = 1000000000 is over the limit of 100000",
        ),
        (
            &["pole-reinforce", "--envs-per-worker", "10000000"],
            "run.envs_per_worker = 10000000 is over the limit of 4096",
        ),
        (
            &["pole-reinforce", "--workers", "100000"],
            "run.workers = 100000 is over the limit of 256",
        ),
        (
            &["pole-gp-reinforce", "--set", "algorithm.budget=1000000000"],
            "algorithm.budget = 1000000000 is over the limit of 4096",
        ),
        (
            &["mc-gp-q", "--set", "algorithm.budget=1000000000"],
            "algorithm.budget = 1000000000 is over the limit of 4096",
        ),
        (
            &["pole-reinforce", "--set", "env.max_steps=1000000000000"],
            "env.max_steps = 1000000000000 is over the limit of 100000",
        ),
    ];
    for (index, (args, said)) in cases.into_iter().enumerate() {
        let out = scratch.path(&format!("run-{index}"));
        let out_text = out.to_string_lossy().into_owned();
        let all = [&["run"][..], args, &["--out", &out_text]].concat();
        // 1 GiB of address space: nothing of these sizes could be allocated in it.
        let started = Instant::now();
        let output = gprl(&all, Some((libc::RLIMIT_AS, 1 << 30)));
        let message = stderr(&output);
        assert_eq!(output.status.code(), Some(2), "{args:?}: {message}");
        assert!(message.contains(said), "{args:?}: {message}");
        assert_eq!(message.lines().count(), 1, "one line: {message}");
        assert!(started.elapsed() < Duration::from_secs(30), "{args:?}");
        assert!(!out.exists(), "{args:?} made {out_text}");
        assert_nothing_started(&out);
    }
}

fn quick_run(out: &Path, extra: &[&str]) -> Output {
    let out = out.to_string_lossy().into_owned();
    let args = [
        &[
            "run",
            "pole-reinforce",
            "--inprocess",
            "--steps",
            "2",
            "--set",
            "evaluation.episodes=2",
            "--out",
            &out,
        ][..],
        extra,
    ]
    .concat();
    gprl(&args, None)
}

#[test]
fn a_run_directory_is_never_overwritten_unless_told_to() {
    let scratch = Scratch::new("overwrite");
    let out = scratch.path("run");
    let first = quick_run(&out, &["--seed", "1"]);
    assert!(first.status.success(), "{}", stderr(&first));
    let files = [
        "metrics.csv",
        "summary.json",
        "parameters.json",
        "checkpoint.bin",
    ];
    let before: Vec<Vec<u8>> = files
        .iter()
        .map(|f| std::fs::read(out.join(f)).expect(f))
        .collect();
    // Over a finished run, in process and as services: refused, naming the run.
    for extra in [&["--seed", "2"][..], &["--seed", "2", "--workers", "2"][..]] {
        let extra: Vec<&str> = extra.to_vec();
        let args = if extra.len() > 2 {
            extra.clone()
        } else {
            [&extra[..], &["--inprocess"]].concat()
        };
        let refused = gprl(
            &[
                &["run", "pole-reinforce", "--steps", "2"][..],
                &args,
                &["--out", &out.to_string_lossy()],
            ]
            .concat(),
            None,
        );
        let message = stderr(&refused);
        assert_eq!(refused.status.code(), Some(2), "{message}");
        assert!(
            message.contains("holds a run already")
                && message.contains("`pole-reinforce`, finished: 8 episodes, 2 updates")
                && message.contains("--overwrite"),
            "{message}"
        );
    }
    let after: Vec<Vec<u8>> = files
        .iter()
        .map(|f| std::fs::read(out.join(f)).expect(f))
        .collect();
    assert!(before == after, "a refused run changed the files");
    // A stopped run (no summary) is named with its checkpoint, and --resume is offered.
    std::fs::remove_file(out.join("summary.json")).expect("remove summary");
    let refused = quick_run(&out, &["--seed", "2"]);
    let message = stderr(&refused);
    assert_eq!(refused.status.code(), Some(2), "{message}");
    assert!(
        message.contains("stopped, checkpoint at update 2") && message.contains("--resume"),
        "{message}"
    );
    // Told to overwrite: the new run replaces the old one's files.
    let replaced = quick_run(&out, &["--seed", "2", "--overwrite"]);
    assert!(replaced.status.success(), "{}", stderr(&replaced));
    assert_eq!(count(&summary(&out), "seed"), 2);
    // An empty directory, or one with other files, is not a run.
    let other = scratch.path("other");
    std::fs::create_dir_all(&other).expect("dir");
    std::fs::write(other.join("notes.txt"), "mine").expect("notes");
    let fresh = quick_run(&other, &[]);
    assert!(fresh.status.success(), "{}", stderr(&fresh));
    assert_eq!(
        std::fs::read_to_string(other.join("notes.txt")).expect("notes"),
        "mine"
    );
}

#[test]
fn an_output_directory_that_cannot_be_written_fails_before_any_service_starts() {
    let scratch = Scratch::new("unwritable");
    let file = scratch.path("a-file");
    std::fs::write(&file, "not a directory").expect("file");
    let through_file = file.join("run");
    let read_only = scratch.path("read-only");
    std::fs::create_dir_all(&read_only).expect("dir");
    std::fs::set_permissions(&read_only, std::fs::Permissions::from_mode(0o555)).expect("chmod");
    // Root writes into a 0555 directory anyway; /proc is not writable by anyone.
    let root = unsafe { libc::geteuid() } == 0;
    let unwritable = if root {
        Path::new("/proc").to_owned()
    } else {
        read_only.clone()
    };
    let cases = [
        (through_file.clone(), "cannot be created", None),
        (unwritable.clone(), "cannot be written", None),
        (
            scratch.path("small-files"),
            "the file size limit (ulimit -f) is 100000 bytes, and this run's shared-memory",
            Some((libc::RLIMIT_FSIZE, 100_000)),
        ),
        (
            scratch.path("small-shm-files"),
            "the file size limit (ulimit -f) is 2000000 bytes",
            Some((libc::RLIMIT_FSIZE, 2_000_000)),
        ),
    ];
    for (out, said, limit) in cases {
        let out_text = out.to_string_lossy().into_owned();
        // GP-Q with two workers: over 2 MB of shared memory (its snapshot holds the GP).
        let output = gprl(
            &["run", "mc-gp-q", "--workers", "2", "--out", &out_text],
            limit,
        );
        let message = stderr(&output);
        assert_eq!(output.status.code(), Some(2), "{out_text}: {message}");
        assert!(message.contains(said), "{out_text}: {message}");
        assert_nothing_started(&out);
    }
    std::fs::set_permissions(&read_only, std::fs::Permissions::from_mode(0o755)).expect("chmod");
}

#[test]
fn a_file_size_limit_reached_mid_run_stops_it_with_the_reason_and_keeps_the_checkpoint() {
    let scratch = Scratch::new("fsize");
    let preset = scratch.preset("pole", POLE);
    let out = scratch.path("run");
    let out_text = out.to_string_lossy().into_owned();
    // metrics.csv passes 24 kB after a few hundred updates; REINFORCE's checkpoint is
    // small. (In process: the services' segments in /dev/shm are files that the limit
    // bounds too, and a limit below them is refused before the run starts.)
    let started = Instant::now();
    let output = gprl(
        &[
            "run",
            &preset,
            "--inprocess",
            "--steps",
            "1000000",
            "--set",
            "run.checkpoint_every=5",
            "--out",
            &out_text,
        ],
        Some((libc::RLIMIT_FSIZE, 24_000)),
    );
    let message = stderr(&output);
    assert_eq!(output.status.code(), Some(1), "{message}");
    assert!(
        message.contains("metrics.csv") && message.contains("File too large"),
        "{message}"
    );
    assert!(started.elapsed() < Duration::from_secs(120));
    let kept = gprl_wire::checkpoint::load_counters(&out.join("checkpoint.bin"))
        .expect("the last good checkpoint");
    assert!(kept.stats.updates >= 5, "{:?}", kept.stats);
    // Without the limit, the run continues from it.
    let target = (kept.stats.updates + 3).to_string();
    let resumed = gprl(
        &[
            "run",
            "--resume",
            &out_text,
            "--inprocess",
            "--steps",
            &target,
        ],
        None,
    );
    assert!(resumed.status.success(), "{}", stderr(&resumed));
    assert_eq!(
        count(&summary(&out), "gradient_steps"),
        kept.stats.updates + 3
    );
}

/// Every file of a live run is its owner's only: no other user may write (or read) it.
fn assert_owner_only(run: RunId) {
    let files = leftover_files(run);
    assert!(
        files
            .iter()
            .any(|f| f.to_string_lossy().contains("global_mgmt")),
        "the node counter: {files:?}"
    );
    for file in files {
        let Ok(meta) = std::fs::symlink_metadata(&file) else {
            continue; // removed meanwhile
        };
        if meta.is_file() {
            let mode = meta.permissions().mode() & 0o777;
            assert_eq!(mode & 0o077, 0, "{} is {mode:o}", file.display());
        }
    }
}

#[test]
fn sighup_stops_the_run_like_sigterm_with_a_checkpoint_and_nothing_left_behind() {
    let scratch = Scratch::new("sighup");
    let (launch, run) = long_run(&scratch, "long");
    assert_owner_only(run);
    let out = launch.out.clone();
    launch.signal(libc::SIGHUP);
    let (status, stderr) = launch.finish(Duration::from_secs(10));
    assert!(!status.success(), "an interrupted run is not a success");
    assert!(
        stderr.contains("interrupted (SIGHUP)") && stderr.contains("--resume"),
        "{stderr}"
    );
    assert_eq!(
        processes_of_run(&run.to_string()),
        Vec::<libc::pid_t>::new()
    );
    assert_eq!(leftover_files(run), Vec::<std::path::PathBuf>::new());
    assert_stopped_with_checkpoint(&out, "SIGHUP");
    // The services stopped in order: every episode a worker published reached the
    // learner and is counted, as at a finished run's end.
    let summary = summary(&out);
    assert!(count(&summary, "episodes_published") > 0, "{summary}");
    assert_eq!(
        count(&summary, "episodes_received"),
        count(&summary, "episodes_published"),
        "{summary}"
    );
    assert_eq!(count(&summary, "lost_episodes"), 0, "{summary}");

    // Started the way `nohup` starts it (SIGHUP ignored), a run lives through a SIGHUP.
    let out = scratch.path("nohup");
    let preset = scratch.preset("nohup", POLE);
    let launch = Launch::start_with_disposition(
        &preset,
        &out,
        &["--workers", "2", "--steps", "1000000"],
        libc::SIGHUP,
        libc::SIG_IGN,
    );
    let run = launch.run_id(Duration::from_secs(30));
    wait_for_rows(&out, 3, Duration::from_secs(60));
    launch.signal(libc::SIGHUP);
    let learner = wait_for_service(run, "learner", 0, None, Duration::from_secs(5));
    // SAFETY: kill has no memory-safety preconditions; the pid is this test's run's.
    unsafe { libc::kill(learner, libc::SIGHUP) };
    let rows = metric_steps(&out).len();
    wait_for_rows(&out, rows + 3, Duration::from_secs(30));
    assert_eq!(
        service_pid(run, "learner", 0),
        Some(learner),
        "the learner lives"
    );
    launch.signal(libc::SIGINT);
    let (status, stderr) = launch.finish(Duration::from_secs(10));
    assert!(
        stderr.contains("interrupted (SIGINT)"),
        "{status}: {stderr}"
    );
    assert_eq!(leftover_files(run), Vec::<std::path::PathBuf>::new());
    assert_stopped_with_checkpoint(&out, "SIGINT");
}

/// The state letter of process `pid` (`R`, `S`, `T`, …) from `/proc/PID/stat`.
fn process_state(pid: libc::pid_t) -> Option<char> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    stat[stat.rfind(')')? + 1..].trim_start().chars().next()
}

/// `out` holds a run that `signal` stopped: its summary says so and has the counters of
/// the last update in `metrics.csv`, which its checkpoint holds too (so `--resume`
/// continues from there); no `parameters.json` (a finished run's).
fn assert_stopped_with_checkpoint(out: &Path, signal: &str) {
    let summary = summary(out);
    assert_eq!(summary["status"], "stopped", "{summary}");
    assert_eq!(summary["stopped"]["signal"], signal, "{summary}");
    let kept =
        gprl_wire::checkpoint::load_counters(&out.join("checkpoint.bin")).expect("a checkpoint");
    let rows = metric_steps(out);
    assert!(rows.len() >= 3, "{rows:?}");
    assert_eq!(rows.last().copied(), Some(kept.stats.updates), "{summary}");
    assert_eq!(count(&summary, "gradient_steps"), kept.stats.updates);
    assert_eq!(
        count(&summary["stopped"], "checkpoint_update"),
        kept.stats.updates
    );
    assert_eq!(count(&summary, "episodes"), kept.stats.episodes);
    assert!(summary["eval_mean_return"].is_null(), "{summary}");
    assert!(!out.join("parameters.json").exists());
}

#[test]
fn an_inprocess_run_stops_on_each_signal_with_a_checkpoint_and_a_stopped_summary() {
    let scratch = Scratch::new("inprocess-signals");
    let preset = scratch.preset("pole", POLE);
    for (signal, name) in [
        (libc::SIGHUP, "SIGHUP"),
        (libc::SIGINT, "SIGINT"),
        (libc::SIGTERM, "SIGTERM"),
    ] {
        let out = scratch.path(name);
        let launch = Launch::start_with_disposition(
            &preset,
            &out,
            &["--inprocess", "--steps", "1000000"],
            libc::SIGINT,
            libc::SIG_DFL,
        );
        wait_for_rows(&out, 3, Duration::from_secs(60));
        launch.signal(signal);
        let (status, stderr) = launch.finish(Duration::from_secs(10));
        assert_eq!(status.code(), Some(1), "{name}: {stderr}");
        assert!(
            stderr.contains(&format!("interrupted ({name})")) && stderr.contains("--resume"),
            "{name}: {stderr}"
        );
        assert_stopped_with_checkpoint(&out, name);
    }
    // A stopped run continues from its checkpoint, and then its summary is a finished one.
    let out = scratch.path("SIGTERM");
    let kept = metric_steps(&out).len() as u64;
    let target = (kept + 2).to_string();
    let out_text = out.to_string_lossy().into_owned();
    let resumed = gprl(
        &[
            "run",
            "--resume",
            &out_text,
            "--inprocess",
            "--steps",
            &target,
        ],
        None,
    );
    assert!(resumed.status.success(), "{}", stderr(&resumed));
    let summary = summary(&out);
    assert_eq!(summary["status"], "finished", "{summary}");
    assert!(summary.get("stopped").is_none(), "{summary}");
    assert_eq!(count(&summary, "gradient_steps"), kept + 2);
    assert_eq!(metric_steps(&out), (1..=kept + 2).collect::<Vec<_>>());
    assert!(out.join("parameters.json").is_file());
}

#[test]
fn stray_processes_with_the_wrong_types_or_another_runs_id_are_refused_and_the_run_goes_on() {
    let scratch = Scratch::new("stray");
    let preset = scratch.preset("pole", POLE);
    let out = scratch.path("run");
    let launch = Launch::start(&preset, &out, &["--workers", "2", "--steps", "400"]);
    let run = launch.run_id(Duration::from_secs(30));
    wait_for_rows(&out, 3, Duration::from_secs(60));
    {
        let node = gprl_wire::run::node(run, "stray").expect("a node in the run's domain");
        let episodes = format!("gprl/{run}/episodes");
        let name = || ServiceName::new(&episodes).expect("name");
        // The run's episodes opened as snapshots (other payload and header types): refused.
        let wrong: Line<u8, SnapshotHeader> = Line::new(name(), run.0, Limits::episode_sizing);
        let refused = Channel::open(&node, wrong).expect_err("wrong types are refused");
        assert!(refused.to_string().contains("open a service"), "{refused}");
        // The right types: it opens, but every publisher place is a worker's.
        let right: Line<f64, EpisodeHeader> = Line::new(name(), run.0, Limits::episode_sizing);
        let channel = Channel::open(&node, right).expect("the right types open");
        let refused = channel.sender(16).expect_err("no third publisher");
        assert!(
            refused.to_string().contains("publishers limit"),
            "{refused}"
        );
        // A reader of another run (a stray of an earlier run with a stale id) refuses every
        // snapshot: they name this run.
        let snapshots = ServiceName::new(&format!("gprl/{run}/snapshots")).expect("name");
        let foreign: Line<u8, SnapshotHeader> =
            Line::new(snapshots, run.0 ^ 1, Limits::snapshot_sizing);
        let receiver = Channel::open(&node, foreign)
            .expect("open")
            .receiver()
            .expect("a spare reader place");
        let deadline = Instant::now() + Duration::from_secs(30);
        let refusal = loop {
            match receiver.receive().expect("receive") {
                Some(Err(refused)) => break refused,
                Some(Ok(_)) => panic!("a snapshot of another run was accepted"),
                None => {
                    assert!(Instant::now() < deadline, "no snapshot reached the stray");
                    std::thread::sleep(Duration::from_millis(10));
                }
            }
        };
        assert!(
            refusal.reason.to_string().contains("belongs to run"),
            "{refusal:?}"
        );
    }
    // The run did not notice: it completes with every episode it published received.
    let (status, stderr) = launch.finish(Duration::from_secs(180));
    assert!(status.success(), "{stderr}");
    let summary = summary(&out);
    assert_eq!(count(&summary, "gradient_steps"), 400);
    assert_eq!(count(&summary, "lost_episodes"), 0, "{summary}");
    assert_eq!(count(&summary, "dropped_episodes"), 0, "{summary}");
    assert_eq!(leftover_files(run), Vec::<std::path::PathBuf>::new());
}

/// Episodes as a buggy or hostile process of the same user could publish them on a run
/// of [`POLE`] (2-D states, 1-D actions): each differs from a well-formed episode in one
/// way, and each is refused by the learner (`codec::read_episode_for` or the receiver's
/// run and format check).
fn hostile_episodes(run: RunId) -> Vec<(&'static str, EpisodeHeader, Vec<f64>)> {
    let header = EpisodeHeader {
        format: EPISODE_FORMAT,
        run_id: run.0,
        worker: 0,
        state_dim: 2,
        action_dim: 1,
        // Far above any index a worker of the run reaches.
        index: 1 << 50,
        policy_version: 0,
        len: 2,
        total_return: -2.0,
        env_seed: 0,
        terminated: 1,
        // No learner's ticket: the stray process knows no allotment.
        epoch: 0,
        batch: 0,
        incarnation: 0,
        slot: 0,
    };
    // Three states, two actions, two rewards.
    let values = vec![0.1, 0.0, 0.2, 0.1, 0.3, 0.2, 1.0, -1.0, -1.0, -1.0];
    let with = |at: usize, value: f64| {
        let mut changed = values.clone();
        changed[at] = value;
        changed
    };
    let shapes = Shapes {
        state_dim: 2,
        action_dim: 1,
    };
    assert!(
        codec::read_episode_for(&header, &values, shapes).is_ok(),
        "the episode they are made from is well-formed"
    );
    vec![
        (
            "more steps than values",
            EpisodeHeader { len: 3, ..header },
            values.clone(),
        ),
        (
            "fewer steps than values",
            EpisodeHeader { len: 1, ..header },
            values.clone(),
        ),
        (
            "a length that overflows",
            EpisodeHeader {
                len: u64::MAX,
                ..header
            },
            values.clone(),
        ),
        ("no steps", EpisodeHeader { len: 0, ..header }, Vec::new()),
        ("a NaN reward", header, with(8, f64::NAN)),
        ("an infinite state", header, with(2, f64::INFINITY)),
        ("a NaN action", header, with(6, f64::NAN)),
        (
            "a wrong return",
            EpisodeHeader {
                total_return: 5.0,
                ..header
            },
            values.clone(),
        ),
        (
            "a NaN return",
            EpisodeHeader {
                total_return: f64::NAN,
                ..header
            },
            values.clone(),
        ),
        (
            "another state dimension",
            EpisodeHeader {
                state_dim: 7,
                ..header
            },
            values.clone(),
        ),
        (
            "no action dimension",
            EpisodeHeader {
                action_dim: 0,
                ..header
            },
            values.clone(),
        ),
        (
            "a huge state dimension",
            EpisodeHeader {
                state_dim: u32::MAX,
                ..header
            },
            values.clone(),
        ),
        (
            "another run",
            EpisodeHeader {
                run_id: run.0 ^ 1,
                ..header
            },
            values.clone(),
        ),
        (
            "another layout",
            EpisodeHeader {
                format: EPISODE_FORMAT + 1,
                ..header
            },
            values.clone(),
        ),
    ]
}

#[test]
fn malformed_episodes_from_a_stray_publisher_are_refused_and_counted_and_the_run_completes() {
    let scratch = Scratch::new("hostile-episodes");
    let preset = scratch.preset("pole", POLE);
    let out = scratch.path("run");
    // The stray needs a publisher place: every one of a real run is a worker's.
    let launch = Launch::start_with_env(
        &preset,
        &out,
        &["--workers", "2", "--steps", "1000"],
        &[("GPRL_FAULT_SPARE_EPISODE_PUBLISHER", "1")],
    );
    let run = launch.run_id(Duration::from_secs(30));
    wait_for_rows(&out, 3, Duration::from_secs(60));
    let hostile = hostile_episodes(run);
    {
        let node = gprl_wire::run::node(run, "stray").expect("a node in the run's domain");
        let line = ServiceNames::new(run)
            .episodes()
            .expect("the episodes' name");
        let channel = Channel::open(&node, line).expect("the right types open");
        let sender = channel.sender(64).expect("the spare publisher place");
        for (what, header, values) in &hostile {
            let reached = sender.send_copy(*header, values).expect(what);
            assert_eq!(reached, 1, "{what}: the learner is the one receiver");
        }
        // A receiver reaches a sender's samples only while the sender lives: the stray
        // stays until the learner has made a few more updates (each takes every sample
        // waiting).
        let rows = metric_steps(&out).len();
        wait_for_rows(&out, rows + 5, Duration::from_secs(60));
    }
    let (status, stderr) = launch.finish(Duration::from_secs(180));
    assert!(status.success(), "{stderr}");
    let summary = summary(&out);
    let sent = hostile.len() as u64;
    // The learner refused every one, said why on the run's stderr, and went on learning.
    assert_eq!(count(&summary, "gradient_steps"), 1000, "{summary}");
    assert_eq!(count(&summary, "refused_episodes"), sent, "{summary}");
    assert_eq!(count(&summary, "dropped_episodes"), sent, "{summary}");
    assert_eq!(count(&summary, "lost_episodes"), 0, "{summary}");
    assert_eq!(
        count(&summary, "episodes_received"),
        count(&summary, "episodes_published") + sent,
        "{summary}"
    );
    let refusals: Vec<&str> = stderr
        .lines()
        .filter(|line| line.contains("refused episode"))
        .collect();
    assert_eq!(refusals.len() as u64, sent, "{stderr}");
    for reason in [
        "belongs to run",
        "format",
        "non-finite",
        "disagrees",
        "components",
    ] {
        assert!(
            refusals.iter().any(|line| line.contains(reason)),
            "no refusal says `{reason}`: {refusals:#?}"
        );
    }
    let parameters = parameters(&out);
    assert!(parameters.iter().all(|p| p.is_finite()), "{parameters:?}");
    assert_eq!(leftover_files(run), Vec::<std::path::PathBuf>::new());
}

#[test]
fn a_service_stopped_with_sigstop_is_continued_and_stops_cleanly_with_the_run() {
    let scratch = Scratch::new("sigstop");
    // Stopped, and stopping: the run ends the moment after the SIGSTOP was sent, while
    // the stop may still be pending (the worker has not run since), its state reading
    // running.
    for (name, wait_until_stopped) in [("stopped", true), ("stopping", false)] {
        let (launch, run) = long_run(&scratch, name);
        let out = launch.out.clone();
        let worker = wait_for_service(run, "worker", 0, None, Duration::from_secs(5));
        // SAFETY: kill has no memory-safety preconditions; the pid is this test's run's.
        unsafe { libc::kill(worker, libc::SIGSTOP) };
        let deadline = Instant::now() + Duration::from_secs(5);
        while wait_until_stopped && process_state(worker) != Some('T') {
            assert!(Instant::now() < deadline, "worker {worker} never stopped");
            std::thread::sleep(Duration::from_millis(5));
        }
        launch.signal(libc::SIGHUP);
        let (status, stderr) = launch.finish(Duration::from_secs(20));
        assert_eq!(status.code(), Some(1), "{name}: {stderr}");
        assert!(
            stderr.contains("interrupted (SIGHUP)") && !stderr.contains("did not stop cleanly"),
            "{name}: {stderr}"
        );
        assert_stopped_with_checkpoint(&out, "SIGHUP");
        assert_left_nothing(run);
    }
}

#[test]
fn a_learner_stopped_and_continued_learns_on_without_a_restart() {
    let scratch = Scratch::new("stop-continue");
    let preset = scratch.preset("pole", POLE);
    let out = scratch.path("run");
    let launch = Launch::start(&preset, &out, &["--workers", "2", "--steps", "1500"]);
    let run = launch.run_id(Duration::from_secs(30));
    wait_for_rows(&out, 3, Duration::from_secs(60));
    let learner = wait_for_service(run, "learner", 0, None, Duration::from_secs(5));
    // SIGSTOP and SIGCONT (a debugger, Ctrl-Z and `fg` of a service, a chaos test): a
    // continued process's waits are interrupted, which is not a request to stop.
    for _ in 0..20 {
        // SAFETY: kill has no memory-safety preconditions; the pid is this test's run's.
        unsafe { libc::kill(learner, libc::SIGSTOP) };
        std::thread::sleep(Duration::from_millis(20));
        // SAFETY: as above.
        unsafe { libc::kill(learner, libc::SIGCONT) };
        std::thread::sleep(Duration::from_millis(30));
    }
    let (status, stderr) = launch.finish(Duration::from_secs(180));
    assert!(status.success(), "{stderr}");
    let summary = summary(&out);
    assert_eq!(count(&summary, "learner_restarts"), 0, "{stderr}");
    assert_eq!(count(&summary, "gradient_steps"), 1500);
    assert_eq!(leftover_files(run), Vec::<std::path::PathBuf>::new());
}
