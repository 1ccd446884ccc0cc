//! `gprl sweep` with the real binary: a finished sweep run again does no work, a sweep
//! interrupted by Ctrl-C (SIGINT to its process group, as a terminal sends it) and
//! started again makes only the runs that were missing, and a run a signal stopped (its
//! summary says `stopped`) is resumed by the next sweep and learns what it would have.

mod common;

use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant, SystemTime};

use common::{Scratch, GPRL};

fn sweep_command(out: &Path, args: &[&str]) -> Command {
    let mut command = Command::new(GPRL);
    command.arg("sweep").args(args).arg("--out").arg(out);
    command
}

fn sweep(out: &Path, args: &[&str]) -> Output {
    let output = sweep_command(out, args).output().expect("run gprl sweep");
    assert!(
        output.status.success(),
        "gprl sweep failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    output
}

/// Every `seedN` run directory under `root`.
fn run_dirs(root: &Path) -> Vec<PathBuf> {
    let mut dirs = Vec::new();
    let mut stack = vec![root.to_owned()];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).into_iter().flatten().flatten() {
            let path = entry.path();
            if path.is_dir() {
                if path
                    .file_name()
                    .is_some_and(|n| n.to_string_lossy().starts_with("seed"))
                {
                    dirs.push(path);
                } else {
                    stack.push(path);
                }
            }
        }
    }
    dirs.sort();
    dirs
}

/// The summaries of finished runs, with their modification times and contents (a run
/// stopped by a signal writes one that says `stopped`).
fn summaries(root: &Path) -> Vec<(PathBuf, SystemTime, String)> {
    run_dirs(root)
        .into_iter()
        .filter_map(|dir| {
            let path = dir.join("summary.json");
            let modified = std::fs::metadata(&path).ok()?.modified().ok()?;
            let text = std::fs::read_to_string(&path).ok()?;
            let summary: serde_json::Value = serde_json::from_str(&text).ok()?;
            (summary["status"] == "finished").then_some((dir, modified, text))
        })
        .collect()
}

fn stderr(output: &Output) -> String {
    String::from_utf8_lossy(&output.stderr).into_owned()
}

#[test]
fn a_finished_sweep_run_again_does_no_work() {
    let scratch = Scratch::new("sweep-finished");
    let root = scratch.path("runs");
    let args = [
        "mc-tabular-q",
        "--episodes",
        "20",
        "--seeds",
        "2",
        "--grid",
        "algorithm.learning_rate=[0.1, 0.5]",
    ];
    let first = sweep(&root, &args);
    assert!(
        stderr(&first).contains("4 runs, 0 complete already, 4 to run"),
        "{}",
        stderr(&first)
    );
    let made = summaries(&root);
    assert_eq!(made.len(), 4, "{made:?}");
    let table = String::from_utf8_lossy(&first.stdout).into_owned();
    assert!(
        table.contains("| algorithm.learning_rate=0.1 | 2 |"),
        "{table}"
    );

    let again = sweep(&root, &args);
    assert!(
        stderr(&again).contains("4 runs, 4 complete already, 0 to run"),
        "{}",
        stderr(&again)
    );
    assert_eq!(summaries(&root), made, "a complete run was touched");
    assert_eq!(String::from_utf8_lossy(&again.stdout), table);

    // A run whose summary is gone is incomplete: only it is made again.
    std::fs::remove_file(made[1].0.join("summary.json")).expect("remove a summary");
    let repaired = sweep(&root, &args);
    assert!(
        stderr(&repaired).contains("4 runs, 3 complete already, 1 to run"),
        "{}",
        stderr(&repaired)
    );
    let after = summaries(&root);
    assert_eq!(after.len(), 4);
    for (index, (dir, modified, text)) in made.iter().enumerate() {
        if index != 1 {
            assert_eq!(&after[index], &(dir.clone(), *modified, text.clone()));
        }
    }
}

/// The sweep in its own process group, killed with it on drop.
struct Running(Child);

impl Running {
    fn start(out: &Path, args: &[&str]) -> Self {
        let mut command = sweep_command(out, args);
        command
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .process_group(0);
        // A foreground job of a terminal takes SIGINT's default action; a test binary
        // started in the background by a non-interactive shell inherits SIGINT ignored,
        // and so would the sweep (which then finishes every run and succeeds).
        // SAFETY: runs in the child between fork and exec; `signal` is async-signal-safe.
        unsafe {
            command.pre_exec(|| {
                libc::signal(libc::SIGINT, libc::SIG_DFL);
                Ok(())
            });
        }
        Self(command.spawn().expect("start gprl sweep"))
    }

    /// Ctrl-C: SIGINT to the whole process group.
    fn interrupt(&self) {
        // SAFETY: kill has no memory-safety preconditions; the group is our child's.
        unsafe { libc::kill(-(self.0.id() as libc::pid_t), libc::SIGINT) };
    }

    fn group_alive(&self) -> bool {
        // SAFETY: signal 0 only checks that the group still has a member.
        unsafe { libc::kill(-(self.0.id() as libc::pid_t), 0) == 0 }
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        // SAFETY: as above; whatever is left of the group is this test's.
        unsafe { libc::kill(-(self.0.id() as libc::pid_t), libc::SIGKILL) };
        let _ = self.0.wait();
    }
}

#[test]
fn an_interrupted_sweep_makes_only_the_missing_runs_when_started_again() {
    let scratch = Scratch::new("sweep-interrupted");
    let root = scratch.path("runs");
    // Six GP-Q runs of a few seconds each, one at a time.
    let args = ["mc-gp-q", "--episodes", "6", "--seeds", "6", "--jobs", "1"];
    let mut running = Running::start(&root, &args);
    let deadline = Instant::now() + Duration::from_secs(300);
    // Interrupt once a run has finished and the next one has started.
    while summaries(&root).is_empty() || run_dirs(&root).len() == summaries(&root).len() {
        assert!(Instant::now() < deadline, "no run finished");
        assert!(
            running.0.try_wait().expect("wait").is_none(),
            "the sweep ended before it was interrupted"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    running.interrupt();
    let status = running.0.wait().expect("wait for the sweep");
    assert!(!status.success(), "an interrupted sweep does not succeed");
    let deadline = Instant::now() + Duration::from_secs(10);
    while running.group_alive() {
        assert!(
            Instant::now() < deadline,
            "a run outlived the interrupted sweep"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let done = summaries(&root);
    assert!(
        !done.is_empty() && done.len() < 6,
        "the interrupt came after {} of 6 runs",
        done.len()
    );
    // The run in progress left its directory, without a finished summary.
    assert!(run_dirs(&root).len() > done.len(), "{:?}", run_dirs(&root));

    let resumed = sweep(&root, &args);
    let expected = format!(
        "6 runs, {} complete already, {} to run",
        done.len(),
        6 - done.len()
    );
    assert!(stderr(&resumed).contains(&expected), "{}", stderr(&resumed));
    let all = summaries(&root);
    assert_eq!(all.len(), 6);
    for finished in &done {
        assert!(all.contains(finished), "{:?} was made again", finished.0);
    }
}

#[test]
fn a_run_stopped_by_a_signal_is_resumed_by_the_next_sweep_and_learns_the_same() {
    let scratch = Scratch::new("sweep-stopped");
    let root = scratch.path("runs");
    let args = [
        "mc-gp-q",
        "--episodes",
        "20",
        "--set",
        "evaluation.episodes=2",
        "--seeds",
        "1",
    ];
    // The run as the sweep names and makes it (`report::runs`), stopped by SIGTERM after
    // a few episodes.
    let dir = root.join("mc-gp-q/episodes=20,evaluation.episodes=2/seed0");
    let mut command = Command::new(GPRL);
    command
        .args(["run", "mc-gp-q", "--inprocess", "--seed", "0", "--out"])
        .arg(&dir)
        .args(["--episodes", "20", "--set", "evaluation.episodes=2"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .process_group(0);
    let mut run = Running(command.spawn().expect("start gprl run"));
    let rows = || {
        std::fs::read_to_string(dir.join("metrics.csv"))
            .map_or(0, |text| text.lines().count().saturating_sub(1))
    };
    let deadline = Instant::now() + Duration::from_secs(120);
    while rows() < 3 {
        assert!(Instant::now() < deadline, "no episodes after 120 s");
        std::thread::sleep(Duration::from_millis(10));
    }
    // SAFETY: kill has no memory-safety preconditions; the pid is our unreaped child.
    unsafe { libc::kill(run.0.id() as libc::pid_t, libc::SIGTERM) };
    let status = run.0.wait().expect("wait for the run");
    assert!(!status.success());
    let stopped: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("summary.json")).expect("a stopped summary"),
    )
    .expect("parses");
    assert_eq!(stopped["status"], "stopped", "{stopped}");
    let at = stopped["episodes"].as_u64().expect("episodes");
    assert!((3..20).contains(&at), "stopped after {at} episodes");
    assert!(summaries(&root).is_empty());
    let metrics = || std::fs::read_to_string(dir.join("metrics.csv")).expect("metrics");
    let before = metrics();

    let resumed = sweep(&root, &args);
    assert!(
        stderr(&resumed).contains("1 runs, 0 complete already, 1 to run"),
        "{}",
        stderr(&resumed)
    );
    assert_eq!(run_dirs(&root), vec![dir.clone()]);
    assert_eq!(summaries(&root).len(), 1, "the resumed run finished");
    // Resumed, not made again: the rows before the stop are the stopped run's (their wall
    // clock too), and what it learned is what an uninterrupted run learns.
    let after = metrics();
    assert!(after.starts_with(&before), "{before}\n---\n{after}");
    let steps: Vec<u64> = after
        .lines()
        .skip(1)
        .map(|row| {
            row.split(',')
                .next()
                .and_then(|s| s.parse().ok())
                .expect("step")
        })
        .collect();
    assert_eq!(steps, (1..=20).collect::<Vec<u64>>());
    let whole = scratch.path("whole");
    let uninterrupted = Command::new(GPRL)
        .args(["run", "mc-gp-q", "--inprocess", "--seed", "0", "--out"])
        .arg(&whole)
        .args(["--episodes", "20", "--set", "evaluation.episodes=2"])
        .output()
        .expect("run gprl");
    assert!(uninterrupted.status.success(), "{}", stderr(&uninterrupted));
    let parameters =
        |dir: &Path| std::fs::read_to_string(dir.join("parameters.json")).expect("parameters");
    assert_eq!(parameters(&dir), parameters(&whole));
}
