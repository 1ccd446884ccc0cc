//! Hosts joined over zenoh, on this machine's loopback: each "host" is its own process
//! tree with its own iceoryx2 domain (the learner host's `gprl run … --listen` and each
//! `gprl join`), so they meet only through the network. Needs `--features bridge`.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use common::*;
use gprl_wire::run::leftover_files;
use gprl_wire::RunId;
use serde_json::Value;

/// A port nobody listens on now.
fn free_port() -> u16 {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").expect("bind a port");
    listener.local_addr().expect("its address").port()
}

/// A running `gprl join`: killed and reaped, with every process of its host, on drop.
struct Joined {
    child: Child,
    out: PathBuf,
}

impl Joined {
    fn start(endpoint: &str, out: &Path, args: &[&str]) -> Self {
        // Into a file, not a pipe: a pipe nobody reads until the end could fill and block
        // the host's services.
        let log = std::fs::File::create(Self::log_of(out)).expect("create the host's log");
        let child = Command::new(GPRL)
            .arg("join")
            .arg(endpoint)
            .arg("--out")
            .arg(out)
            .args(args)
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .expect("start gprl join");
        Self {
            child,
            out: out.to_owned(),
        }
    }

    fn finish(mut self, limit: Duration) -> (ExitStatus, String) {
        let deadline = Instant::now() + limit;
        loop {
            if let Some(status) = self.child.try_wait().expect("wait") {
                let stderr = std::fs::read_to_string(Self::log_of(&self.out)).unwrap_or_default();
                return (status, stderr);
            }
            assert!(
                Instant::now() < deadline,
                "gprl join did not finish within {limit:?}"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    fn log_of(out: &Path) -> PathBuf {
        let name = out
            .file_name()
            .map_or("host".into(), |n| n.to_string_lossy().into_owned());
        out.with_file_name(format!("{name}.log"))
    }

    /// This host's own run id (its iceoryx2 domain), once written.
    fn local_run(&self) -> Option<RunId> {
        std::fs::read_to_string(self.out.join("run_id"))
            .ok()
            .and_then(|t| t.trim().parse().ok())
    }
}

impl Drop for Joined {
    fn drop(&mut self) {
        if self.child.try_wait().ok().flatten().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
        if let Some(run) = self.local_run() {
            for pid in processes_of_run(&run.to_string()) {
                // SAFETY: kill has no memory-safety preconditions; leftovers of this test.
                unsafe { libc::kill(pid, libc::SIGKILL) };
            }
        }
    }
}

/// Run the learner host and the joined hosts to the end; assert that every one exits 0
/// and leaves no process or file of its domain. Returns the learner host's summary.
fn run_across_hosts(
    scratch: &Scratch,
    preset: &str,
    learner_args: &[&str],
    joins: &[&[&str]],
) -> Value {
    run_across_hosts_after(scratch, preset, learner_args, |_| {}, joins)
}

/// [`run_across_hosts`], with `before` done (given the endpoint) before any host joins.
fn run_across_hosts_after(
    scratch: &Scratch,
    preset: &str,
    learner_args: &[&str],
    before: impl FnOnce(&str),
    joins: &[&[&str]],
) -> Value {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let out = scratch.path("learner");
    let args = [&["--listen", endpoint.as_str()][..], learner_args].concat();
    let learner = Launch::start(preset, &out, &args);
    let learner_run = learner.run_id(Duration::from_secs(30));
    before(&endpoint);
    let hosts: Vec<Joined> = joins
        .iter()
        .enumerate()
        .map(|(i, args)| Joined::start(&endpoint, &scratch.path(&format!("host{i}")), args))
        .collect();
    // The hosts first: the learner host's guard kills every process that names its run,
    // and a joined host's bridge does (`--learner-run`).
    let mut runs = vec![learner_run];
    for (i, host) in hosts.into_iter().enumerate() {
        let out = host.out.clone();
        let (status, host_stderr) = host.finish(Duration::from_secs(300));
        assert!(status.success(), "host {i} failed: {status}\n{host_stderr}");
        runs.extend(
            std::fs::read_to_string(out.join("run_id"))
                .ok()
                .and_then(|t| t.trim().parse::<RunId>().ok()),
        );
    }
    let (status, stderr) = learner.finish(Duration::from_secs(60));
    assert!(
        status.success(),
        "the learner host failed: {status}\n{stderr}"
    );
    assert_eq!(
        runs.len(),
        1 + joins.len(),
        "every host has a domain of its own"
    );
    for run in runs {
        assert_left_nothing(run);
    }
    summary(&out)
}

/// Every joined host's episodes arrived, once: published = forwarded = received; and the
/// learner host's own workers, if it has any, added theirs.
fn assert_every_episode_crossed(summary: &Value, workers: &[&[u64]], local_workers: bool) {
    let hosts = summary["hosts"].as_array().expect("a hosts list");
    assert_eq!(hosts.len(), workers.len(), "{summary}");
    let mut crossed = 0;
    for (host, expected) in hosts.iter().zip(workers) {
        let got: Vec<u64> = host["workers"]
            .as_array()
            .expect("workers")
            .iter()
            .map(|w| w.as_u64().expect("a worker number"))
            .collect();
        assert_eq!(got, *expected, "{host}");
        let published = count(host, "published");
        assert!(published > 0, "{host}");
        assert_eq!(count(host, "forwarded"), published, "{host}");
        assert_eq!(count(host, "received"), published, "{host}");
        assert_eq!(count(host, "refused") + count(host, "lost"), 0, "{host}");
        assert_eq!(host["closed"], Value::Bool(true), "{host}");
        crossed += published;
    }
    assert_eq!(count(summary, "duplicate_episodes"), 0, "{summary}");
    assert_eq!(count(summary, "dropped_episodes"), 0, "{summary}");
    assert_eq!(
        count(summary, "episodes_published"),
        count(summary, "episodes_received"),
        "{summary}"
    );
    if local_workers {
        assert!(
            crossed < count(summary, "episodes_received"),
            "the local worker took part"
        );
    } else {
        assert_eq!(crossed, count(summary, "episodes_received"), "{summary}");
    }
}

#[test]
fn one_local_and_two_joined_workers_learn_mountain_car() {
    let scratch = Scratch::new("bridge-learn");
    // The learner host does not say how many workers join: an off-policy run keeps open
    // slots for them (8 beside its own worker).
    let summary = run_across_hosts(
        &scratch,
        "mc-gp-q",
        &["--workers", "1", "--episodes", "40", "--seed", "3"],
        &[&["--workers", "2"]],
    );
    assert_every_episode_crossed(&summary, &[&[1, 2]], true);
    assert_eq!(count(&summary, "workers"), 1 + 8);
    // The untrained greedy policy never reaches the goal within the evaluation's 200
    // steps; after 40 episodes GP-Q does (docs/mountain-car.md: ~106 steps at 50).
    let steps = summary["eval_mean_steps"].as_f64().expect("an evaluation");
    assert!(
        steps < 170.0,
        "not learned: eval mean steps {steps}\n{summary}"
    );
}

#[test]
fn a_learner_host_that_waits_for_every_worker_must_say_how_many_join() {
    let scratch = Scratch::new("bridge-open-slots");
    for (preset, flags, reason) in [
        ("pole-gp-reinforce", &[][..], "an on-policy run"),
        ("mc-gp-q", &["--deterministic"][..], "a --deterministic run"),
    ] {
        let endpoint = format!("tcp/127.0.0.1:{}", free_port());
        let output = Command::new(GPRL)
            .args([
                "run",
                preset,
                "--listen",
                &endpoint,
                "--workers",
                "1",
                "--out",
            ])
            .arg(scratch.path(preset))
            .args(flags)
            .output()
            .expect("run gprl");
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert_eq!(output.status.code(), Some(2), "{preset}: {stderr}");
        assert!(
            stderr.contains(reason) && stderr.contains("--remote-workers M"),
            "{preset}: {stderr}"
        );
        assert!(
            !scratch.path(preset).exists(),
            "{preset}: refused before it wrote"
        );
    }
}

#[test]
fn two_runs_with_bridges_on_the_same_hosts_never_meet() {
    // Two learner hosts and two rollout hosts on this machine at once; each rollout host
    // joins only once both learner hosts listen, so the runs overlap.
    let (ready_a, wait_a) = std::sync::mpsc::channel();
    let (ready_b, wait_b) = std::sync::mpsc::channel();
    let run =
        |name: &str, ready: std::sync::mpsc::Sender<()>, wait: std::sync::mpsc::Receiver<()>| {
            let scratch = Scratch::new(name);
            let summary = run_across_hosts_after(
                &scratch,
                "mc-tabular-q",
                &[
                    "--workers",
                    "1",
                    "--remote-workers",
                    "1",
                    "--episodes",
                    "300",
                ],
                move |_| {
                    let _ = ready.send(());
                    // The other run failed to start if its end hung up: it fails its thread.
                    let _ = wait.recv_timeout(Duration::from_secs(60));
                },
                &[&["--workers", "1"]],
            );
            let id = std::fs::read_to_string(scratch.path("learner").join("run_id"));
            (summary, id.expect("the learner host's run id"))
        };
    let (a, b) = std::thread::scope(|scope| {
        let a = scope.spawn(|| run("bridge-two-runs-a", ready_a, wait_b));
        let b = scope.spawn(|| run("bridge-two-runs-b", ready_b, wait_a));
        (a.join().expect("run a"), b.join().expect("run b"))
    });
    // Each run counts its own host and nothing of the other's: an episode of the other
    // run would be refused or counted twice, a host of it listed.
    for (summary, _) in [&a, &b] {
        assert_every_episode_crossed(summary, &[&[1]], true);
        assert_eq!(count(summary, "episodes"), 300, "{summary}");
    }
    // Same preset, same seed: ids drawn from the configuration would be one id, and so
    // every key of the two runs.
    assert_ne!(a.1, b.1, "two runs, two ids");
}

#[test]
fn deterministic_across_the_bridge_equals_inprocess_bit_for_bit() {
    let scratch = Scratch::new("bridge-determinism");
    let preset = scratch.preset(
        "car",
        "[run]\nenv = \"mountain-car\"\nalgorithm = \"gp-q\"\nseed = 4\n\
         [evaluation]\nepisodes = 1\n",
    );
    let single = scratch.path("inprocess");
    let status = Command::new(GPRL)
        .args([
            "run",
            &preset,
            "--inprocess",
            "--workers",
            "3",
            "--episodes",
            "6",
            "--out",
        ])
        .arg(&single)
        .status()
        .expect("run in-process");
    assert!(status.success());
    let summary = run_across_hosts(
        &scratch,
        &preset,
        &[
            "--workers",
            "1",
            "--remote-workers",
            "2",
            "--episodes",
            "6",
            "--deterministic",
        ],
        &[
            &["--workers", "1"],
            &["--workers", "1", "--envs-per-worker", "2"],
        ],
    );
    assert_every_episode_crossed(&summary, &[&[1], &[2]], true);
    let bits = |p: Vec<f64>| p.into_iter().map(f64::to_bits).collect::<Vec<_>>();
    let across = bits(parameters(&scratch.path("learner")));
    assert!(across.iter().any(|&b| b != 0), "nothing was learned");
    assert_eq!(across, bits(parameters(&single)));
}

#[test]
fn a_host_without_the_credentials_is_refused() {
    let scratch = Scratch::new("bridge-auth");
    let auth = scratch.path("hosts.auth");
    std::fs::write(&auth, "rollout:s3cret-enough\n").expect("write the auth file");
    let wrong = scratch.path("wrong.auth");
    std::fs::write(&wrong, "rollout:guessed\n").expect("write the wrong auth file");
    let auth_arg = auth.to_string_lossy().into_owned();
    let preset = scratch.preset(
        "car",
        "[run]\nenv = \"mountain-car\"\nalgorithm = \"tabular-q\"\nseed = 5\n\
         [evaluation]\nepisodes = 2\n",
    );
    // Deterministic: the learner needs worker 1's episodes, so the run cannot end before
    // a host with the credentials joined.
    let summary = run_across_hosts_after(
        &scratch,
        &preset,
        &[
            "--workers",
            "1",
            "--remote-workers",
            "1",
            "--episodes",
            "8",
            "--deterministic",
            "--auth",
            &auth_arg,
        ],
        |endpoint| {
            for (name, extra) in [
                ("none", vec![]),
                (
                    "wrong",
                    vec!["--auth".to_owned(), wrong.to_string_lossy().into_owned()],
                ),
            ] {
                let mut args = vec!["--workers", "1", "--patience-s", "3"];
                args.extend(extra.iter().map(String::as_str));
                let refused = Joined::start(endpoint, &scratch.path(name), &args);
                let (status, stderr) = refused.finish(Duration::from_secs(30));
                assert_eq!(status.code(), Some(1), "{name}: {stderr}");
                assert!(
                    !scratch.path(name).join("config.toml").exists(),
                    "{name} got the run's configuration"
                );
            }
        },
        &[&["--workers", "1", "--auth", &auth_arg]],
    );
    assert_every_episode_crossed(&summary, &[&[1]], true);
    assert_eq!(summary["hosts"][0]["host"], Value::from(1), "{summary}");
}

/// Kill a whole "host": its launcher and every process of its domain, none in order (the
/// launcher is frozen first, so it neither replaces nor stops its children).
fn kill_host(launcher: &mut Child, run: RunId) {
    // SAFETY: kill has no memory-safety preconditions; these are this test's processes.
    unsafe { libc::kill(launcher.id() as libc::pid_t, libc::SIGSTOP) };
    for pid in processes_of_domain(run) {
        // SAFETY: as above.
        unsafe { libc::kill(pid, libc::SIGKILL) };
    }
    let _ = launcher.kill();
    let _ = launcher.wait();
}

/// The processes of domain `run` (`--run-id RUN`): not a rollout host's bridge, which
/// names the learner host's run in `--learner-run` but belongs to its own host.
fn processes_of_domain(run: RunId) -> Vec<libc::pid_t> {
    let id = run.to_string();
    processes_of_run(&id)
        .into_iter()
        .filter(|pid| {
            let cmdline = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap_or_default();
            let args: Vec<&[u8]> = cmdline.split(|&b| b == 0).collect();
            args.windows(2)
                .any(|pair| pair[0] == b"--run-id" && pair[1] == id.as_bytes())
        })
        .collect()
}

/// The hosts of the learner host's `bridge.json` (none while it is not written).
fn bridge_hosts(out: &Path) -> Vec<Value> {
    std::fs::read_to_string(out.join("bridge.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<Value>(&t).ok())
        .and_then(|v| v["hosts"].as_array().cloned())
        .unwrap_or_default()
}

/// Wait until the learner host's `bridge.json` says `check` of its hosts.
fn wait_for_hosts(out: &Path, limit: Duration, what: &str, check: impl Fn(&[Value]) -> bool) {
    let deadline = Instant::now() + limit;
    loop {
        let hosts = bridge_hosts(out);
        if check(&hosts) {
            return;
        }
        assert!(
            Instant::now() < deadline,
            "{what} not within {limit:?}: {hosts:?}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Once the learner host (output `out`) has received episodes from its first joined host,
/// `host`, kill that host whole and wait until the learner host sees it gone.
fn kill_the_first_host_once_it_forwards(out: &Path, host: &mut Joined) {
    wait_for_hosts(out, Duration::from_secs(60), "host 1 forwarding", |hosts| {
        hosts.first().is_some_and(|h| count(h, "received") > 0)
    });
    let run = host.local_run().expect("the host's domain");
    kill_host(&mut host.child, run);
    wait_for_hosts(out, Duration::from_secs(15), "host 1 gone", |hosts| {
        hosts
            .first()
            .is_some_and(|h| h["alive"] == Value::Bool(false))
    });
    // What the killed host left cannot be removed by itself; its domain is its own.
    assert!(gprl_wire::run::clean_dead_run(run).expect("clean the dead host"));
}

const LONG_CAR: &str = "[run]\nenv = \"mountain-car\"\nalgorithm = \"tabular-q\"\nseed = 5\n\
                        [evaluation]\nepisodes = 2\n";

/// A learner host listening on loopback with one worker slot for joined hosts, running
/// [`LONG_CAR`] with `learner_args`, in its own scratch directory `name`.
struct ListeningHost {
    // Dropped first: its processes are stopped before the scratch directory goes.
    learner: Launch,
    run: RunId,
    endpoint: String,
    /// The learner host's `--out`.
    out: PathBuf,
    scratch: Scratch,
}

impl ListeningHost {
    fn start(name: &str, learner_args: &[&str]) -> Self {
        Self::start_with(name, LONG_CAR, learner_args)
    }

    /// [`Self::start`] with a preset of its own (TOML text).
    fn start_with(name: &str, preset_text: &str, learner_args: &[&str]) -> Self {
        let scratch = Scratch::new(name);
        let preset = scratch.preset("run", preset_text);
        let endpoint = format!("tcp/127.0.0.1:{}", free_port());
        let out = scratch.path("learner");
        let args = [
            &["--listen", endpoint.as_str(), "--remote-workers", "1"][..],
            learner_args,
        ]
        .concat();
        let learner = Launch::start(&preset, &out, &args);
        let run = learner.run_id(Duration::from_secs(30));
        Self {
            learner,
            run,
            endpoint,
            out,
            scratch,
        }
    }

    /// A host of one worker joins as `name`; returned with its domain once its episodes
    /// cross.
    fn join_and_cross(&self, name: &str) -> (Joined, RunId) {
        let host = Joined::start(
            &self.endpoint,
            &self.scratch.path(name),
            &["--workers", "1"],
        );
        self.wait_until_received(Duration::from_secs(60), 0);
        let run = host.local_run().expect("the host's domain");
        (host, run)
    }

    /// Wait until the learner host counts more than `received` episodes of its first
    /// joined host.
    fn wait_until_received(&self, limit: Duration, received: u64) {
        wait_for_hosts(
            &self.out,
            limit,
            &format!("more than {received} episodes of host 1 received"),
            |hosts| {
                hosts
                    .first()
                    .is_some_and(|h| count(h, "received") > received)
            },
        );
    }
}

#[test]
fn a_killed_rollout_host_is_counted_and_a_new_one_takes_its_place() {
    // No local worker: the run waits while its one worker slot has no host.
    let listening = ListeningHost::start("bridge-host-killed", &["--episodes", "300"]);
    let host = |name: &str| {
        Joined::start(
            &listening.endpoint,
            &listening.scratch.path(name),
            &["--workers", "1"],
        )
    };
    let mut first = host("first");
    kill_the_first_host_once_it_forwards(&listening.out, &mut first);
    let second = host("second");
    let second_run = {
        let deadline = Instant::now() + Duration::from_secs(30);
        loop {
            if let Some(run) = second.local_run() {
                break run;
            }
            assert!(Instant::now() < deadline, "the second host never joined");
            std::thread::sleep(Duration::from_millis(20));
        }
    };
    let (status, host_stderr) = second.finish(Duration::from_secs(300));
    assert!(
        status.success(),
        "the second host failed: {status}\n{host_stderr}"
    );
    let (status, stderr) = listening.learner.finish(Duration::from_secs(60));
    assert!(
        status.success(),
        "the learner host failed: {status}\n{stderr}"
    );
    assert_eq!(leftover_files(second_run), Vec::<PathBuf>::new());
    let summary = summary(&listening.out);
    let hosts = summary["hosts"].as_array().expect("hosts");
    assert_eq!(hosts.len(), 2, "{summary}");
    let (killed, replacement) = (&hosts[0], &hosts[1]);
    assert_eq!(
        killed["workers"], replacement["workers"],
        "the same worker number"
    );
    assert_eq!(killed["closed"], Value::Bool(false), "{killed}");
    assert!(count(killed, "received") > 0, "{killed}");
    // Whatever it had forwarded and was not received is counted lost, never silently.
    assert!(
        count(killed, "received") + count(killed, "lost") >= count(killed, "forwarded"),
        "{killed}"
    );
    assert_eq!(replacement["closed"], Value::Bool(true), "{replacement}");
    assert_eq!(
        count(replacement, "received"),
        count(replacement, "published")
    );
    assert_eq!(count(&summary, "duplicate_episodes"), 0, "{summary}");
}

#[test]
fn a_rollout_host_whose_worker_dies_joins_again_and_the_run_ends() {
    // No local worker: the run waits while its one worker slot has no host.
    let listening = ListeningHost::start("bridge-host-worker-died", &["--episodes", "300"]);
    let (host, first_run) = listening.join_and_cross("host");
    let worker = bridge_hosts(&listening.out)[0]["workers"][0]
        .as_u64()
        .expect("the host's worker number") as u32;
    let pid = service_pid(first_run, "worker", worker).expect("the host's worker");
    kill(pid);
    wait_for_hosts(
        &listening.out,
        Duration::from_secs(60),
        "the host back under a new number, its episodes crossing",
        |hosts| hosts.len() == 2 && count(&hosts[1], "received") > 0,
    );
    let second_run = host.local_run().expect("the host's new domain");
    assert_ne!(second_run, first_run, "a domain of its own for each place");
    // Its first domain went when it left.
    assert_left_nothing(first_run);
    let (status, host_stderr) = host.finish(Duration::from_secs(300));
    assert!(status.success(), "the host failed: {status}\n{host_stderr}");
    assert!(
        host_stderr.contains(&format!("the worker {worker} of host 1 died"))
            && host_stderr.contains("joining again"),
        "{host_stderr}"
    );
    let (status, stderr) = listening.learner.finish(Duration::from_secs(60));
    assert!(
        status.success(),
        "the learner host failed: {status}\n{stderr}"
    );
    assert_left_nothing(second_run);
    let summary = summary(&listening.out);
    let hosts = summary["hosts"].as_array().expect("hosts");
    assert_eq!(hosts.len(), 2, "{summary}");
    let (before, after) = (&hosts[0], &hosts[1]);
    assert_eq!(
        before["workers"], after["workers"],
        "the same worker number"
    );
    // It left in order: its bridge forwarded what the dead worker had published and
    // said it closed; nothing it forwarded went missing.
    assert_eq!(before["closed"], Value::Bool(true), "{before}");
    assert_eq!(
        count(before, "received"),
        count(before, "forwarded"),
        "{before}"
    );
    assert_eq!(count(before, "lost"), 0, "{before}");
    assert_eq!(after["closed"], Value::Bool(true), "{after}");
    assert_eq!(
        count(after, "received"),
        count(after, "published"),
        "{after}"
    );
    assert_eq!(count(&summary, "duplicate_episodes"), 0, "{summary}");
}

/// REINFORCE on the pole, E = 4: one local worker, one joined.
const ON_POLICY_POLE: &str = "[run]\nenv = \"pole\"\nalgorithm = \"reinforce\"\nseed = 5\n\
                              steps = 3000\n[evaluation]\nepisodes = 2\n";

#[test]
fn an_on_policy_run_goes_on_when_a_rollout_host_dies_and_never_comes_back() {
    let scratch = Scratch::new("bridge-host-left");
    let preset = scratch.preset("pole", ON_POLICY_POLE);
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let out = scratch.path("learner");
    let learner = Launch::start(
        &preset,
        &out,
        &[
            "--listen",
            &endpoint,
            "--workers",
            "1",
            "--remote-workers",
            "1",
        ],
    );
    learner.run_id(Duration::from_secs(30));
    let mut host = Joined::start(&endpoint, &scratch.path("host"), &["--workers", "1"]);
    kill_the_first_host_once_it_forwards(&out, &mut host);
    // Nobody rejoins: the shares of the gone worker are written off and the local worker
    // collects the rest of the run's batches.
    let (status, stderr) = learner.finish(Duration::from_secs(120));
    assert!(
        status.success(),
        "the learner host failed: {status}\n{stderr}"
    );
    let summary = summary(&out);
    assert_eq!(count(&summary, "gradient_steps"), 3000, "{summary}");
    assert_eq!(count(&summary, "episodes"), 3000 * 4, "{summary}");
    assert_eq!(count(&summary, "duplicate_episodes"), 0, "{summary}");
    let by_worker = summary["episodes_published_by_worker"]
        .as_array()
        .expect("per worker")
        .iter()
        .map(|v| v.as_u64().expect("a count"))
        .collect::<Vec<u64>>();
    assert!(by_worker[0] > by_worker[1], "{summary}");
}

#[test]
fn rollout_hosts_stop_and_clean_up_when_the_learner_host_is_killed() {
    let mut listening = ListeningHost::start("bridge-learner-killed", &["--episodes", "100000"]);
    let (host, host_run) = listening.join_and_cross("host");
    kill_host(&mut listening.learner.child, listening.run);
    let killed = Instant::now();
    // The learner host's TCP connection closes with it: noticed at once, not after the
    // session lease.
    let (status, stderr) = host.finish(Duration::from_secs(10));
    assert_eq!(status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("the learner host is gone"), "{stderr}");
    assert!(killed.elapsed() < Duration::from_secs(10));
    assert_left_nothing(host_run);
    assert!(gprl_wire::run::clean_dead_run(listening.run).expect("clean the dead learner host"));
}

/// The pid of the bridge of domain `run` (`gprl bridge learner|rollout`, by `side`).
fn bridge_pid(run: RunId, side: &str) -> Option<libc::pid_t> {
    processes_of_run(&run.to_string()).into_iter().find(|pid| {
        let cmdline = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap_or_default();
        let args: Vec<&[u8]> = cmdline.split(|&b| b == 0).collect();
        args.get(1) == Some(&&b"bridge"[..]) && args.get(2) == Some(&side.as_bytes())
    })
}

/// The learner host's count of episodes received from its first joined host.
fn received_from_first_host(out: &Path) -> u64 {
    bridge_hosts(out)
        .first()
        .map_or(0, |h| count(h, "received"))
}

#[test]
fn a_bridge_stopped_for_five_seconds_resumes_and_loses_nothing() {
    // No local worker: every episode crosses, and nothing is learned while a bridge stands.
    let listening = ListeningHost::start("bridge-sigstop", &["--episodes", "600"]);
    let (host, host_run) = listening.join_and_cross("host");
    // First the rollout host's bridge, then the learner host's (the zenoh router).
    for (side, run) in [("rollout", host_run), ("learner", listening.run)] {
        let pid = bridge_pid(run, side).unwrap_or_else(|| panic!("no {side} bridge"));
        // SAFETY: kill has no memory-safety preconditions; this test's process.
        unsafe { libc::kill(pid, libc::SIGSTOP) };
        std::thread::sleep(Duration::from_secs(5));
        let stood = received_from_first_host(&listening.out);
        // SAFETY: as above.
        unsafe { libc::kill(pid, libc::SIGCONT) };
        // Episodes cross again after the pause.
        listening.wait_until_received(Duration::from_secs(30), stood);
    }
    let (status, host_stderr) = host.finish(Duration::from_secs(300));
    assert!(status.success(), "the host failed: {status}\n{host_stderr}");
    let (status, stderr) = listening.learner.finish(Duration::from_secs(60));
    assert!(
        status.success(),
        "the learner host failed: {status}\n{stderr}"
    );
    let summary = summary(&listening.out);
    // The pauses were waited out: the host was never taken for gone and never rejoined.
    assert_every_episode_crossed(&summary, &[&[0]], false);
    assert_eq!(leftover_files(host_run), Vec::<PathBuf>::new());
    assert_eq!(leftover_files(listening.run), Vec::<PathBuf>::new());
}

/// Start a long run of `preset` with one local worker and one joined host; once episodes
/// cross, kill the process `victim` picks (given the learner host's run and the joined
/// host's): the learner host stops with a reason that says `learner_says` (exit 1), and
/// the joined host stops, cleans up, and fails (exit 1) saying `host_says`.
fn a_death_stops_the_run(
    name: &str,
    preset: &str,
    extra: &[&str],
    victim: impl FnOnce(RunId, RunId) -> libc::pid_t,
    learner_says: &str,
    host_says: &str,
) {
    let args = [&["--workers", "1", "--episodes", "100000"][..], extra].concat();
    let listening = ListeningHost::start_with(name, preset, &args);
    let (host, host_run) = listening.join_and_cross("host");
    kill(victim(listening.run, host_run));
    // The host first: the learner host's guard kills every process that names its run,
    // a joined host's bridge among them, and a host whose learner-host bridge died waits
    // for it before it stops.
    let (status, host_stderr) = host.finish(Duration::from_secs(20));
    assert_eq!(status.code(), Some(1), "{host_stderr}");
    assert!(host_stderr.contains(host_says), "{host_stderr}");
    let (status, stderr) = listening.learner.finish(Duration::from_secs(30));
    assert_eq!(status.code(), Some(1), "{stderr}");
    assert!(stderr.contains(learner_says), "{stderr}");
    assert_left_nothing(listening.run);
    assert_left_nothing(host_run);
}

#[test]
fn a_dead_learner_host_bridge_is_replaced_and_its_host_stays() {
    // No local worker: every episode crosses, through the bridge that dies and then
    // through its replacement.
    let listening = ListeningHost::start("bridge-bridge-killed", &["--episodes", "600"]);
    let (host, host_run) = listening.join_and_cross("host");
    let dead = bridge_pid(listening.run, "learner").expect("the learner host's bridge");
    kill(dead);
    let deadline = Instant::now() + Duration::from_secs(30);
    while bridge_pid(listening.run, "learner").is_none_or(|pid| pid == dead) {
        assert!(Instant::now() < deadline, "no replacement bridge");
        std::thread::sleep(Duration::from_millis(20));
    }
    // Episodes cross again, through the replacement, from the host that never rejoined.
    let stood = received_from_first_host(&listening.out);
    listening.wait_until_received(Duration::from_secs(30), stood);
    let (status, host_stderr) = host.finish(Duration::from_secs(300));
    assert!(status.success(), "the host failed: {status}\n{host_stderr}");
    assert!(
        host_stderr.contains("the learner host's bridge is back"),
        "{host_stderr}"
    );
    let (status, stderr) = listening.learner.finish(Duration::from_secs(60));
    assert!(
        status.success(),
        "the learner host failed: {status}\n{stderr}"
    );
    assert!(stderr.contains("restarted the bridge"), "{stderr}");
    let summary = summary(&listening.out);
    assert_eq!(count(&summary, "bridge_restarts"), 1, "{summary}");
    let hosts = summary["hosts"].as_array().expect("a hosts list");
    assert_eq!(
        hosts.len(),
        1,
        "the host stayed, it never joined again: {summary}"
    );
    let host = &hosts[0];
    assert_eq!(host["closed"], Value::Bool(true), "{host}");
    assert_eq!(count(host, "forwarded"), count(host, "published"), "{host}");
    // `lost` is forwarded − received − refused by definition; what can fail is that it
    // matches what the learner itself is missing, and that nothing arrived twice.
    assert_eq!(count(&summary, "duplicate_episodes"), 0, "{summary}");
    assert_eq!(count(host, "refused"), 0, "{host}");
    // The dead bridge's receipts were kept to the episode: the learner has what the
    // bridges counted received (one more at most: an episode handed over in the instant
    // of the kill, before it was counted).
    let learner_has = count(&summary, "episodes_received");
    let received = count(host, "received");
    assert!(
        (received..=received + 1).contains(&learner_has),
        "the learner has {learner_has}, the bridges handed over {received}: {summary}"
    );
    assert_left_nothing(listening.run);
    assert_left_nothing(host_run);
}

#[test]
fn a_dead_bridge_stops_an_on_policy_run_with_its_reason() {
    // Nobody is left to say why: the joined host sees the learner host's bridge go and
    // waits for it in vain.
    a_death_stops_the_run(
        "bridge-bridge-killed-on-policy",
        ON_POLICY_POLE,
        &[],
        |run, _| bridge_pid(run, "learner").expect("the learner host's bridge"),
        "in an on-policy run with joined hosts",
        "the learner host is gone",
    );
}

#[test]
fn a_death_in_a_deterministic_run_with_joined_hosts_fails_the_joined_host_too() {
    // The learner host's bridge is alive to tell the joined host that the run failed and
    // why: `gprl join` must not exit 0 for a run that failed.
    a_death_stops_the_run(
        "bridge-deterministic-death",
        LONG_CAR,
        &["--deterministic"],
        |run, _| service_pid(run, "worker", 0).expect("the local worker"),
        "in a deterministic run with joined hosts",
        "the run failed on the learner host (the worker 0 died",
    );
}

#[test]
fn a_joined_worker_dying_in_a_deterministic_run_stops_the_run() {
    // The schedule binds episodes to the dead worker that no new one may write: the
    // learner host must stop and say why, not wait for them.
    a_death_stops_the_run(
        "bridge-deterministic-joined-death",
        LONG_CAR,
        &["--deterministic"],
        |_, host| service_pid(host, "worker", 1).expect("the joined worker"),
        "cannot go on",
        "a --deterministic run's schedule cannot take a new worker",
    );
}

/// `gprl bench bridge` (docs/bridge.md, "Numbers") in a short form: it measures the
/// bridge and both bare pairs, says what CPU each part took (within what the machine
/// has), and leaves neither domain behind nor its scratch directory.
#[test]
fn the_bridge_bench_measures_both_paths_and_leaves_nothing() {
    let bench = Command::new(GPRL)
        .args(["bench", "bridge", "--rounds", "1", "--episodes", "5000"])
        .args(["--samples", "5", "--steps", "50"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start gprl bench bridge");
    let pid = bench.id();
    let output = bench.wait_with_output().expect("gprl bench bridge");
    let (stdout, stderr) = (
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr),
    );
    assert!(
        output.status.success(),
        "{}\n{stdout}\n{stderr}",
        output.status
    );
    // The first word after `label` on the `nth` line that starts with it.
    let word_after = |text: &str, label: &str, nth: usize| -> String {
        let line = text
            .lines()
            .filter(|line| line.contains(label))
            .nth(nth)
            .unwrap_or_else(|| panic!("no line {nth} with {label:?} in\n{text}"));
        let rest = &line[line.find(label).expect("found") + label.len()..];
        rest.split([' ', ':', ',', ';'])
            .find(|word| !word.is_empty())
            .expect("a word after the label")
            .to_owned()
    };
    // Each path's rate (its first line), then its CPU an episode (its second).
    for path in [
        "across the bridge",
        "bare zenoh pair, two processes",
        "bare zenoh pair, one process",
    ] {
        for (nth, what) in [(0, "episodes a second"), (1, "µs of CPU an episode")] {
            let figure: f64 = word_after(&stdout, path, nth).parse().expect("a number");
            assert!(figure > 0.0, "{path}: {what} {figure}\n{stdout}");
        }
    }
    // What the bench says each path's processes used fits in this machine's cores over
    // the time it took (a count of the wrong processes, or since their start rather than
    // over the phase, would not), with a margin for the clock's 10 ms ticks.
    let cores = std::thread::available_parallelism().map_or(1, usize::from) as f64;
    for path in ["across the bridge", "bare zenoh pair, two processes"] {
        let per_second: f64 = word_after(&stdout, path, 0).parse().expect("a rate");
        let cpu_us: f64 = word_after(&stdout, path, 1).parse().expect("a CPU figure");
        let cores_used = per_second * cpu_us / 1e6;
        assert!(
            cores_used <= cores + 1.0,
            "{path}: {cores_used} cores of {cores}\n{stdout}"
        );
    }
    for part in [
        "the bench's worker and learner",
        "the rollout host's bridge",
        "the learner host's bridge",
    ] {
        let _: f64 = word_after(&stdout, part, 0).parse().expect("a CPU figure");
    }
    for domain in ["the learner host's domain", "the rollout host's"] {
        let run: RunId = word_after(&stderr, domain, 0).parse().expect("a run id");
        assert_left_nothing(run);
    }
    let scratch = std::env::temp_dir().join(format!("gprl-bench-bridge-{pid}"));
    assert!(!scratch.exists(), "{} left", scratch.display());
}
