//! What the integration tests that start real `gprl` processes share: scratch
//! directories, a guard around a running launcher, and the lookups of a run's processes
//! and files.

#![allow(dead_code)] // each test crate uses its own part

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use gprl_wire::RunId;
use serde_json::Value;

pub const GPRL: &str = env!("CARGO_BIN_EXE_gprl");

/// A scratch directory per test, removed when the test passes.
pub struct Scratch(pub PathBuf);

impl Scratch {
    pub fn new(name: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("gprl-ipc-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("create scratch dir");
        Self(dir)
    }

    pub fn path(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }

    /// A preset file for this test.
    pub fn preset(&self, name: &str, text: &str) -> String {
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
pub struct Launch {
    pub child: Child,
    pub out: PathBuf,
}

impl Launch {
    pub fn start(preset: &str, out: &Path, args: &[&str]) -> Self {
        Self::start_with_env(preset, out, args, &[])
    }

    /// As [`Launch::start`], with extra environment variables (the test-only faults).
    pub fn start_with_env(preset: &str, out: &Path, args: &[&str], env: &[(&str, &str)]) -> Self {
        let child = Self::command(preset, out, args)
            .envs(env.iter().copied())
            .stdout(Stdio::piped())
            .spawn()
            .expect("start gprl");
        Self {
            child,
            out: out.to_owned(),
        }
    }

    /// As [`Launch::start`], with `signal`'s disposition set in the launcher before it
    /// starts: `libc::SIG_IGN` as `nohup` leaves SIGHUP, `libc::SIG_DFL` as a terminal
    /// leaves SIGINT. Its stdout is not kept.
    pub fn start_with_disposition(
        preset: &str,
        out: &Path,
        args: &[&str],
        signal: libc::c_int,
        disposition: libc::sighandler_t,
    ) -> Self {
        use std::os::unix::process::CommandExt;
        let mut command = Self::command(preset, out, args);
        command.stdout(Stdio::null());
        // SAFETY: signal is async-signal-safe; it sets the child's disposition only.
        unsafe {
            command.pre_exec(move || {
                libc::signal(signal, disposition);
                Ok(())
            });
        }
        Self {
            child: command.spawn().expect("start gprl"),
            out: out.to_owned(),
        }
    }

    /// `gprl run PRESET --out OUT ARGS…` with its stderr kept, started with SIGHUP and
    /// SIGINT as a terminal leaves them (default), whatever this test binary inherited:
    /// under `nohup` SIGHUP comes ignored, in a non-interactive shell's background SIGINT
    /// does, and a launcher keeps an ignored signal ignored.
    fn command(preset: &str, out: &Path, args: &[&str]) -> Command {
        use std::os::unix::process::CommandExt;
        let mut command = Command::new(GPRL);
        command
            .arg("run")
            .arg(preset)
            .arg("--out")
            .arg(out)
            .args(args)
            .stderr(Stdio::piped());
        // SAFETY: signal is async-signal-safe; it sets the child's dispositions only.
        unsafe {
            command.pre_exec(|| {
                libc::signal(libc::SIGHUP, libc::SIG_DFL);
                libc::signal(libc::SIGINT, libc::SIG_DFL);
                Ok(())
            });
        }
        command
    }

    /// Wait for the launcher to exit (at most `limit`); its status and stderr.
    pub fn finish(mut self, limit: Duration) -> (ExitStatus, String) {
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
    pub fn run_id(&self, limit: Duration) -> RunId {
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

    pub fn signal(&self, signal: libc::c_int) {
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

/// Domain `run` has no file and no process left.
pub fn assert_left_nothing(run: RunId) {
    assert_eq!(
        gprl_wire::run::leftover_files(run),
        Vec::<PathBuf>::new(),
        "files of {run} left"
    );
    assert_eq!(
        processes_of_run(&run.to_string()),
        Vec::<libc::pid_t>::new(),
        "processes of {run} left"
    );
}

/// Live processes whose command line names the run (every service gets `--run-id ID`).
pub fn processes_of_run(id: &str) -> Vec<libc::pid_t> {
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

/// The `/proc` entries of live processes whose command line contains `text`.
pub fn processes_mentioning(text: &str) -> Vec<PathBuf> {
    std::fs::read_dir("/proc")
        .into_iter()
        .flatten()
        .flatten()
        .filter(|entry| {
            std::fs::read(entry.path().join("cmdline"))
                .is_ok_and(|c| String::from_utf8_lossy(&c).contains(text))
        })
        .map(|entry| entry.path())
        .collect()
}

pub fn summary(out: &Path) -> Value {
    let text = std::fs::read_to_string(out.join("summary.json")).expect("summary.json");
    serde_json::from_str(&text).expect("summary.json parses")
}

pub fn parameters(out: &Path) -> Vec<f64> {
    let text = std::fs::read_to_string(out.join("parameters.json")).expect("parameters.json");
    serde_json::from_str(&text).expect("parameters.json parses")
}

pub fn count(summary: &Value, key: &str) -> u64 {
    summary[key]
        .as_u64()
        .unwrap_or_else(|| panic!("summary.{key} is a count: {summary}"))
}

pub const POLE: &str = "[run]\nenv = \"pole\"\nalgorithm = \"reinforce\"\nseed = 11\nsteps = 100\n\
                        [evaluation]\nepisodes = 20\n";

/// Start a run that would take minutes and wait until it is learning.
pub fn long_run(scratch: &Scratch, name: &str) -> (Launch, RunId) {
    let preset = scratch.preset(name, POLE);
    let launch = Launch::start(
        &preset,
        &scratch.path(name),
        &["--workers", "2", "--steps", "1000000"],
    );
    let run = launch.run_id(Duration::from_secs(30));
    wait_for_rows(&scratch.path(name), 3, Duration::from_secs(30));
    (launch, run)
}

/// The pid of the run's live service `role` (`sim`, `worker`, `learner`) of worker
/// `worker` (ignored for the learner), if there is one.
pub fn service_pid(run: RunId, role: &str, worker: u32) -> Option<libc::pid_t> {
    let worker = worker.to_string();
    processes_of_run(&run.to_string()).into_iter().find(|pid| {
        let cmdline = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap_or_default();
        let args: Vec<String> = String::from_utf8_lossy(&cmdline)
            .split('\0')
            .map(str::to_owned)
            .collect();
        let is_role = args.get(1).is_some_and(|a| a == role);
        let of_worker = role == "learner"
            || args
                .windows(2)
                .any(|pair| pair[0] == "--worker" && pair[1] == worker);
        is_role && of_worker
    })
}

/// Wait until the run has a live `role` of `worker` other than `not` (a replacement).
pub fn wait_for_service(
    run: RunId,
    role: &str,
    worker: u32,
    not: Option<libc::pid_t>,
    limit: Duration,
) -> libc::pid_t {
    let deadline = Instant::now() + limit;
    loop {
        if let Some(pid) = service_pid(run, role, worker).filter(|pid| Some(*pid) != not) {
            return pid;
        }
        assert!(
            Instant::now() < deadline,
            "no {role} {worker} within {limit:?}"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Wait until `metrics.csv` in `out` has at least `rows` rows.
pub fn wait_for_rows(out: &Path, rows: usize, limit: Duration) {
    let metrics = out.join("metrics.csv");
    let deadline = Instant::now() + limit;
    while std::fs::read_to_string(&metrics).map_or(0, |t| t.lines().count().saturating_sub(1))
        < rows
    {
        assert!(
            Instant::now() < deadline,
            "fewer than {rows} updates after {limit:?}"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// The `step` column of `metrics.csv` in `out`.
pub fn metric_steps(out: &Path) -> Vec<u64> {
    let text = std::fs::read_to_string(out.join("metrics.csv")).expect("metrics.csv");
    text.lines()
        .skip(1)
        .map(|row| {
            row.split(',')
                .next()
                .and_then(|s| s.parse().ok())
                .unwrap_or_else(|| panic!("bad metrics row {row}"))
        })
        .collect()
}

pub fn kill(pid: libc::pid_t) {
    // SAFETY: kill has no memory-safety preconditions; the pid is a live service of a
    // run this test started.
    unsafe { libc::kill(pid, libc::SIGKILL) };
}
