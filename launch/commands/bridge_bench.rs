//! `gprl bench bridge`: episodes across the bridge against zenoh alone, in one run
//! (`docs/bridge.md`, "Numbers").
//!
//! Two "hosts" on loopback, each an iceoryx2 domain of its own, as `gprl run --listen`
//! and `gprl join` make them: this process creates both domains' services, starts the
//! learner host's bridge and a rollout host's bridge (the real `gprl bridge` processes),
//! joins the run as a rollout host's launcher does, then publishes mountain-car episodes
//! of `--steps` steps as the rollout host's worker and receives them as the learner.
//! Beside it, two bare zenoh pairs (a router and a client session with the bridge's
//! settings) move the same bytes, one message per episode as a user of zenoh would (the
//! rollout host's bridge puts the episodes waiting for it in one message): one pair with
//! both sessions in this process, one whose client (the publisher) is a process of its
//! own (`gprl bridge bare-sender`), as the bridge's zenoh part is two sessions in two
//! processes. Measured:
//!
//! - throughput: `--episodes` episodes as fast as backpressure lets them, episodes/s and
//!   MB/s, bridge over each bare pair;
//! - latency: `--samples` episodes one at a time, each from its publication to the
//!   learner's receipt; zenoh's one-way time and round trip for the same bytes.
//!
//! Each round measures the bridge, then the pairs, so that all see the same machine.

use std::cell::Cell;
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use gprl_bridge::bare::{AcrossProcesses, BarePair};
use gprl_bridge::codec::episode_bytes_on_network;
use gprl_bridge::joining::Membership;
use gprl_bridge::network::Endpoint;
use gprl_bridge::status::BridgeStatus;
use gprl_wire::layout::EpisodeLayout;
use gprl_wire::messages::{EpisodeHeader, SnapshotHeader, EPISODE_FORMAT};
use gprl_wire::{
    run as wire_run, Channel, Limits, Receiver, RunId, RunNode, RunServices, Sender, ServiceNames,
};

use super::bench::BridgeBenchArgs;
use crate::config::{self, Overrides};
use crate::exit::bad_input;
use crate::supervisor::remote::{RemoteHosts, BRIDGE_GRACE};
use crate::supervisor::run::limits_of;
use crate::supervisor::{cpu, Children, ServiceArgs};

const PRESET: &str = "mc-tabular-q";
/// How long the bench waits for one episode before it calls it lost.
const PATIENCE: Duration = Duration::from_secs(30);
const STATE_DIM: usize = 2;
const ACTION_DIM: usize = 1;

pub fn run(args: &BridgeBenchArgs) -> Result<()> {
    if args.episodes == 0 || args.samples == 0 || args.rounds == 0 || args.steps == 0 {
        return Err(bad_input(
            "--episodes, --samples, --rounds and --steps: at least 1",
        ));
    }
    let mut config = config::resolve(
        PRESET,
        &Overrides {
            workers: Some(1),
            ..Overrides::default()
        },
    )?;
    config.run.workers = 1;
    if config.env.max_steps() < args.steps {
        return Err(bad_input(format!(
            "--steps: at most {} ({PRESET}'s step limit)",
            config.env.max_steps()
        )));
    }
    let layout = EpisodeLayout {
        state_dim: STATE_DIM,
        action_dim: ACTION_DIM,
        len: args.steps,
    };
    let values: Vec<f64> = (0..layout.values())
        .map(|i| (i as f64 * 0.618).sin())
        .collect();
    let network_bytes = episode_bytes_on_network(values.len());

    let scratch = Scratch::new()?;
    let hosts = Hosts::start(&config, &scratch.0)?;
    eprintln!(
        "bench bridge: {} steps an episode, {network_bytes} bytes on the network; the \
         learner host's domain {}, the rollout host's {}; load {}",
        args.steps,
        hosts.learner_run,
        hosts.rollout_run,
        load()
    );
    let measured = measure_rounds(args, &hosts, &values, network_bytes);
    // The bridges stop and both domains go, whatever the measurement did.
    let stopped = hosts.stop();
    let rounds = measured?;
    stopped?;
    print_figures(args, network_bytes, &rounds);
    print_plan_inputs();
    println!("load after: {}", load());
    Ok(())
}

/// The rounds, each across the bridge and then over the bare pair.
///
/// The bench's ends in the two domains are made once for all rounds and live until the
/// last is measured, as a run's processes do: a worker made afresh each round, and
/// dropped as soon as it had sent its burst, now and then lost the samples the rollout
/// host's bridge had not taken yet, and the round waited for them in vain
/// (docs/bridge.md, "Numbers").
fn measure_rounds(
    args: &BridgeBenchArgs,
    hosts: &Hosts,
    values: &[f64],
    network_bytes: usize,
) -> Result<Vec<Round>> {
    let header = hosts.header_of(args.steps);
    let (requests, asked) = mpsc::channel::<u64>();
    let (done, sent) = mpsc::channel::<Result<()>>();
    let rollout_run = hosts.rollout_run;
    let episodes = args.episodes;
    let burst = values.to_vec();
    // Not joined: a worker stuck on a full buffer (a bridge that stands) must not keep
    // the bench from saying why it stopped; it ends with the process.
    std::thread::spawn(move || {
        // A worker of the rollout host: a node and a sender of its own, for the whole
        // bench; each request sends `episodes` numbered from the one asked.
        let values = burst;
        let worker = (|| -> Result<_> {
            let node = wire_run::node(rollout_run, "bench-worker")?;
            let channel = Channel::open(&node, ServiceNames::new(rollout_run).episodes()?)?;
            let sender = channel.sender(values.len())?;
            Ok((node, channel, sender))
        })();
        for first in asked {
            let result = match &worker {
                Ok((_, _, sender)) => (0..episodes as u64)
                    .try_for_each(|i| deliver(sender, header(first + i), &values))
                    .context("the bench's worker"),
                Err(err) => Err(anyhow::anyhow!("the bench's worker: {err:#}")),
            };
            if done.send(result).is_err() {
                break;
            }
        }
    });
    let ends = Ends::open(hosts, values.len(), (requests, sent))?;
    let mut rounds = Vec::new();
    for round in 0..args.rounds {
        let bridged = hosts.measure(&ends, values, header, episodes, args.samples)?;
        let bare = measure_bare(network_bytes, episodes, args.samples)?;
        let (across, across_cpu) = cpu_over(
            &[
                ("its publisher", hosts.far_end.process.pids()),
                ("its subscriber", vec![std::process::id()]),
            ],
            || Ok(hosts.far_end.pair.throughput(network_bytes, episodes)?),
        )?;
        let per_s = |d: Duration| episodes as f64 / d.as_secs_f64();
        eprintln!(
            "round {}: bridge {:.0} episodes/s, bare {:.0} messages/s in one process, \
             {:.0} across two",
            round + 1,
            per_s(bridged.throughput),
            per_s(bare.throughput),
            per_s(across)
        );
        rounds.push(Round {
            bridged,
            bare,
            across,
            across_cpu,
        });
    }
    // Dropping the request channel (with `ends`) ends the worker thread.
    Ok(rounds)
}

/// The bench's ends: where the learner would read, the rollout host's worker (its main
/// thread's sender for the timed episodes, and the thread that sends the bursts).
struct Ends {
    _learner_channel: Channel<f64, EpisodeHeader>,
    inbox: Receiver<f64, EpisodeHeader>,
    _rollout_channel: Channel<f64, EpisodeHeader>,
    outbox: Sender<f64, EpisodeHeader>,
    /// Ask the worker thread for a burst (its first index); its answer.
    burst: (mpsc::Sender<u64>, mpsc::Receiver<Result<()>>),
}

impl Ends {
    fn open(
        hosts: &Hosts,
        values: usize,
        burst: (mpsc::Sender<u64>, mpsc::Receiver<Result<()>>),
    ) -> Result<Self> {
        let learner_channel = Channel::open(
            &hosts.learner_node,
            ServiceNames::new(hosts.learner_run).episodes()?,
        )?;
        let rollout_channel = Channel::open(
            &hosts.rollout_node,
            ServiceNames::new(hosts.rollout_run).episodes()?,
        )?;
        Ok(Self {
            inbox: learner_channel.receiver()?,
            _learner_channel: learner_channel,
            outbox: rollout_channel.sender(values)?,
            _rollout_channel: rollout_channel,
            burst,
        })
    }
}

/// One round: the bridge, the bare pair in one process, the bare pair across two (its
/// throughput and the CPU it took).
struct Round {
    bridged: Figures,
    bare: Figures,
    across: Duration,
    across_cpu: PartsCpu,
}

/// The CPU seconds each part of a path (its processes) used over a throughput phase.
type PartsCpu = Vec<(&'static str, f64)>;

/// Run `phase` and say what CPU each of `parts` (a name and its processes) used meanwhile.
fn cpu_over<T>(
    parts: &[(&'static str, Vec<u32>)],
    phase: impl FnOnce() -> Result<T>,
) -> Result<(T, PartsCpu)> {
    let used = |pids: &[u32]| -> f64 {
        pids.iter()
            .filter_map(|&pid| cpu::of_process(pid))
            .map(|t| t.total_s())
            .sum()
    };
    let before: Vec<f64> = parts.iter().map(|(_, pids)| used(pids)).collect();
    let value = phase()?;
    let spent = parts
        .iter()
        .zip(before)
        .map(|((name, pids), before)| (*name, used(pids) - before))
        .collect();
    Ok((value, spent))
}

/// One round's figures of one side.
struct Figures {
    throughput: Duration,
    /// The CPU each part of the path used over the throughput phase.
    cpu: PartsCpu,
    /// Publication to receipt (bridge), put to arrival (bare).
    one_way: Vec<Duration>,
    /// zenoh's round trip (bare only).
    round_trip: Vec<Duration>,
}

fn measure_bare(bytes: usize, episodes: usize, samples: usize) -> Result<Figures> {
    let endpoint = Endpoint::free_on_loopback()?;
    let pair = BarePair::open(&endpoint)?;
    let (throughput, cpu) = cpu_over(&[("both its sessions", vec![std::process::id()])], || {
        Ok(pair.throughput(bytes, episodes)?)
    })?;
    Ok(Figures {
        throughput,
        cpu,
        one_way: pair.one_way(bytes, samples)?,
        round_trip: pair.round_trips(bytes, samples)?,
    })
}

/// The two hosts' domains and bridges.
struct Hosts {
    learner_run: RunId,
    rollout_run: RunId,
    /// Where the episode indices of the one joined worker start.
    first_episode: u64,
    worker: u32,
    /// The next episode number of the bench's worker (the rounds go on from each other).
    next_index: Cell<u64>,
    learner_bridge: Children<String>,
    rollout_bridge: Children<String>,
    far_end: FarEnd,
    /// The learner host's bridge's `--out` (its `bridge.json`).
    out: PathBuf,
    // Held for their lifetime: the domains' services.
    _learner_services: RunServices,
    _rollout_services: RunServices,
    learner_node: RunNode,
    rollout_node: RunNode,
}

impl Hosts {
    fn start(config: &config::RunConfig, dir: &Path) -> Result<Self> {
        // Room for two publishers of episodes on the rollout host: the bench's worker
        // thread (throughput) and its main thread (latency).
        let limits = Limits {
            workers: 2,
            ..limits_of(config)?
        };
        let config_path = dir.join("config.toml");
        std::fs::write(&config_path, config.to_toml()?)
            .with_context(|| format!("write {}", config_path.display()))?;
        let endpoint = Endpoint::free_on_loopback()?;

        let learner_run = RunId::fresh();
        let learner_node = wire_run::node(learner_run, "bench")?;
        let learner_services =
            RunServices::create(&learner_node, &ServiceNames::new(learner_run), limits)
                .context("create the learner host's services")?;
        let mut learner_bridge = Children::new(learner_run, BRIDGE_GRACE);
        let remote = RemoteHosts {
            listen: endpoint.to_string(),
            local_workers: 0,
            open_slots: false,
            auth: None,
        };
        learner_bridge.spawn(
            "the learner host's bridge".into(),
            "bridge learner",
            &service_args(learner_run, &config_path),
            &remote.bridge_args(config, dir),
        )?;

        let patience = Duration::from_secs(30);
        // A snapshot, as a learner publishes one before the first episodes arrive (the
        // rollout host's bridge asks for it until it has one).
        wait_until(patience, "the learner host's bridge to start", || {
            Ok(learner_services.snapshots.receivers() > 0)
        })?;
        let snapshot = vec![7u8; 1024];
        learner_services
            .snapshots
            .sender(snapshot.len())?
            .send_copy(
                SnapshotHeader {
                    run_id: learner_run.0,
                    version: 1,
                    len: snapshot.len() as u64,
                    ..SnapshotHeader::default()
                },
                &snapshot,
            )?;
        let membership = Membership::connect(&endpoint, None, patience)?;
        let welcome = membership.join(&endpoint, 1, patience)?;
        let (Some(&worker), Some(&first_episode)) =
            (welcome.workers.first(), welcome.first_episodes.first())
        else {
            bail!("the learner host's bridge gave no worker");
        };

        let rollout_run = RunId::fresh();
        let rollout_node = wire_run::node(rollout_run, "bench")?;
        let rollout_services =
            RunServices::create(&rollout_node, &ServiceNames::new(rollout_run), limits)
                .context("create the rollout host's services")?;
        let mut rollout_bridge = Children::new(rollout_run, BRIDGE_GRACE);
        rollout_bridge.spawn(
            "the rollout host's bridge".into(),
            "bridge rollout",
            &service_args(rollout_run, &config_path),
            &[
                "--learner-run".into(),
                learner_run.to_string(),
                "--host".into(),
                welcome.host.to_string(),
                "--connect".into(),
                endpoint.to_string(),
            ],
        )?;
        // The rollout bridge subscribes to its host's episodes before anything is sent.
        wait_until(patience, "the rollout host's bridge to start", || {
            Ok(rollout_services.episodes.receivers() > 0)
        })?;
        let far_end = FarEnd::start(learner_run, &config_path)?;
        Ok(Self {
            learner_run,
            rollout_run,
            first_episode,
            worker,
            next_index: Cell::new(0),
            learner_bridge,
            rollout_bridge,
            far_end,
            out: dir.to_owned(),
            _learner_services: learner_services,
            _rollout_services: rollout_services,
            learner_node,
            rollout_node,
        })
    }

    /// The header of the bench worker's episode number `index` (of `steps` steps).
    fn header_of(&self, steps: usize) -> impl Fn(u64) -> EpisodeHeader + Copy + Send {
        let (run_id, worker, first_episode) = (self.rollout_run.0, self.worker, self.first_episode);
        move |index: u64| EpisodeHeader {
            format: EPISODE_FORMAT,
            run_id,
            worker,
            state_dim: STATE_DIM as u32,
            action_dim: ACTION_DIM as u32,
            index: first_episode + index,
            len: steps as u64,
            total_return: -(steps as f64),
            ..EpisodeHeader::default()
        }
    }

    /// One round across the bridge: `episodes` as fast as they go, then `samples` one at
    /// a time. The episode numbers go on from round to round (the learner host's bridge
    /// passes every one; only the learner would refuse a repeat).
    fn measure(
        &self,
        ends: &Ends,
        values: &[f64],
        header: impl Fn(u64) -> EpisodeHeader,
        episodes: usize,
        samples: usize,
    ) -> Result<Figures> {
        let receive = |what: &str| -> Result<u64> {
            let deadline = Instant::now() + PATIENCE;
            loop {
                if let Some(arrival) = ends.inbox.receive()? {
                    let sample = arrival.map_err(|r| anyhow::anyhow!("refused: {}", r.reason))?;
                    return Ok(sample.header().index);
                }
                if Instant::now() > deadline {
                    // Never a silent loss: which one, and what the bridges counted.
                    bail!(
                        "{what} did not cross the bridge within {PATIENCE:?}; the learner \
                         host's bridge counts {}",
                        self.bridge_counts()
                    );
                }
                ends.inbox
                    .wait(Duration::from_micros(50), Duration::from_millis(1))?;
            }
        };
        // Warm up: one episode through, so that every connection stands.
        let mut next = self.next_index.get();
        deliver(&ends.outbox, header(next), values)?;
        next += 1;
        receive("the round's first episode")?;

        let parts = [
            ("the bench's worker and learner", vec![std::process::id()]),
            ("the rollout host's bridge", self.rollout_bridge.pids()),
            ("the learner host's bridge", self.learner_bridge.pids()),
        ];
        let (throughput, cpu) = cpu_over(&parts, || {
            let start = Instant::now();
            let (ask, answer) = &ends.burst;
            ask.send(next)
                .map_err(|_| anyhow::anyhow!("the bench's worker thread is gone"))?;
            let received = (0..episodes).try_for_each(|i| {
                receive(&format!("episode {} of {episodes} of the round", i + 1)).map(drop)
            });
            // The worker's failure explains a receiver that waited in vain.
            answer
                .recv()
                .map_err(|_| anyhow::anyhow!("the bench's worker thread is gone"))??;
            received?;
            Ok(start.elapsed())
        })?;
        next += episodes as u64;

        let mut one_way = Vec::with_capacity(samples);
        for i in 0..samples as u64 {
            let sent = Instant::now();
            deliver(&ends.outbox, header(next + i), values)?;
            let index = receive(&format!("timed episode {} of {samples}", i + 1))?;
            if index != self.first_episode + next + i {
                bail!("episode {index} arrived, {} expected", next + i);
            }
            one_way.push(sent.elapsed());
        }
        self.next_index.set(next + samples as u64);
        Ok(Figures {
            throughput,
            cpu,
            one_way,
            round_trip: Vec::new(),
        })
    }

    /// What the learner host's `bridge.json` says of the bench's host, as written last.
    fn bridge_counts(&self) -> String {
        BridgeStatus::load(&self.out)
            .ok()
            .and_then(|status| status.hosts.into_iter().next())
            .map_or_else(
                || "nothing yet".to_owned(),
                |host| {
                    format!(
                        "forwarded {}, received {}, refused {}",
                        host.forwarded, host.received, host.refused
                    )
                },
            )
    }

    /// Stop the rollout host's bridge (it sends its closing report), then the learner
    /// host's, and remove both domains.
    fn stop(mut self) -> Result<()> {
        let mut unclean = self.rollout_bridge.stop_where(|_| true);
        unclean.extend(self.learner_bridge.stop_where(|_| true));
        unclean.extend(self.far_end.stop());
        let (learner, rollout) = (self.learner_run, self.rollout_run);
        drop(self);
        for run in [learner, rollout] {
            wire_run::clean_dead_nodes(run).and_then(|_| wire_run::release_domain(run))?;
        }
        if !unclean.is_empty() {
            bail!("bridges did not stop cleanly: {}", unclean.join(", "));
        }
        Ok(())
    }
}

/// The bare pair across two processes: its router here, its publisher a `gprl bridge
/// bare-sender` process, made once for all rounds as the bridges are.
struct FarEnd {
    pair: AcrossProcesses,
    process: Children<String>,
}

impl FarEnd {
    fn start(run: RunId, config: &Path) -> Result<Self> {
        let endpoint = Endpoint::free_on_loopback()?;
        let pair = AcrossProcesses::listen(&endpoint, run)?;
        let mut process = Children::new(run, BRIDGE_GRACE);
        process.spawn(
            "the bare pair's publisher".into(),
            "bridge bare-sender",
            &service_args(run, config),
            &["--connect".into(), endpoint.to_string()],
        )?;
        Ok(Self { pair, process })
    }

    /// Tell the publisher to exit and reap it; SIGTERM if it has not exited within
    /// [`PATIENCE`].
    fn stop(&mut self) -> Vec<String> {
        let mut unclean = Vec::new();
        match self.pair.close() {
            Ok(()) => {
                let deadline = Instant::now() + PATIENCE;
                while Instant::now() < deadline {
                    match self.process.reap() {
                        Ok(exits) if exits.is_empty() => {
                            std::thread::sleep(Duration::from_millis(10))
                        }
                        Ok(exits) => {
                            unclean.extend(
                                exits
                                    .into_iter()
                                    .filter(|exit| !exit.status.success())
                                    .map(|exit| format!("{} ({})", exit.role, exit.status)),
                            );
                            return unclean;
                        }
                        Err(err) => {
                            unclean.push(format!("{err:#}"));
                            break;
                        }
                    }
                }
            }
            Err(err) => unclean.push(format!("the bare pair's publisher: {err}")),
        }
        unclean.extend(self.process.stop_where(|_| true));
        unclean
    }
}

/// Send an episode as a real worker does (`deliver_episode` in `gprl-worker`): again
/// while it reaches nobody. A sender that the rollout host's bridge has not connected to
/// yet (iceoryx2 connects a subscriber to a new publisher when it next looks) has its
/// first samples queued and, once that queue is full, the rest dropped without an error,
/// each `send` reaching 0 receivers; a burst that started in that moment lost all but one
/// buffer's worth, and the round waited for them in vain (docs/bridge.md, "The stall").
fn deliver(
    sender: &Sender<f64, EpisodeHeader>,
    header: EpisodeHeader,
    values: &[f64],
) -> Result<()> {
    let deadline = Instant::now() + PATIENCE;
    let mut tries = 0u64;
    while sender.send_copy(header, values)? == 0 {
        tries += 1;
        if tries == 1 {
            // Said, so that a run shows when the moment above happened.
            eprintln!(
                "bench bridge: episode {} reached no receiver; sent again",
                header.index
            );
        }
        if Instant::now() > deadline {
            bail!(
                "episode {} reached no receiver within {PATIENCE:?}",
                header.index
            );
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    Ok(())
}

fn wait_until(limit: Duration, what: &str, done: impl Fn() -> Result<bool>) -> Result<()> {
    let deadline = Instant::now() + limit;
    while !done()? {
        if Instant::now() > deadline {
            bail!("waited {limit:?} for {what}");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    Ok(())
}

fn service_args(run: RunId, config: &Path) -> ServiceArgs {
    ServiceArgs {
        run_id: run.to_string(),
        config: config.to_owned(),
        spin_us: 20,
    }
}

/// The load averages (`/proc/loadavg`), for the record.
fn load() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|t| t.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "unknown".into())
}

/// A directory of its own under the system's temporary directory, removed on drop.
struct Scratch(PathBuf);

impl Scratch {
    fn new() -> Result<Self> {
        let dir = std::env::temp_dir().join(format!("gprl-bench-bridge-{}", std::process::id()));
        std::fs::create_dir_all(&dir).with_context(|| format!("create {}", dir.display()))?;
        Ok(Self(dir))
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn print_figures(args: &BridgeBenchArgs, bytes: usize, rounds: &[Round]) {
    let bridge: Vec<&Figures> = rounds.iter().map(|r| &r.bridged).collect();
    let bare: Vec<&Figures> = rounds.iter().map(|r| &r.bare).collect();
    let per_s = |f: &Figures| args.episodes as f64 / f.throughput.as_secs_f64();
    println!(
        "\n{} rounds; {} episodes of {} steps a round ({bytes} bytes each on the network), \
         {} timed one at a time",
        rounds.len(),
        args.episodes,
        args.steps,
        args.samples
    );
    println!("throughput (median of rounds)          episodes/s      MB/s");
    let (bridge_rate, bare_rate) = (median(&bridge, per_s), median(&bare, per_s));
    let across_rate = median_of(
        rounds
            .iter()
            .map(|r| args.episodes as f64 / r.across.as_secs_f64()),
    );
    let mb = |rate: f64| rate * bytes as f64 / 1e6;
    println!(
        "  bare zenoh pair, one process         {bare_rate:>10.0} {:>9.1}",
        mb(bare_rate)
    );
    println!(
        "  bare zenoh pair, two processes       {across_rate:>10.0} {:>9.1}",
        mb(across_rate)
    );
    println!(
        "  across the bridge                    {bridge_rate:>10.0} {:>9.1}   {:.0} % of the \
         one-process pair, {:.0} % of the two-process pair",
        mb(bridge_rate),
        100.0 * bridge_rate / bare_rate,
        100.0 * bridge_rate / across_rate
    );
    let ratios: Vec<String> = rounds
        .iter()
        .map(|r| {
            format!(
                "{:.0} %",
                100.0 * r.across.as_secs_f64() / r.bridged.throughput.as_secs_f64()
            )
        })
        .collect();
    println!(
        "  the bridge over the two-process pair, round by round: {}",
        ratios.join(", ")
    );
    println!(
        "CPU an episode while they moved, µs (medians of rounds; the clock counts 10 ms ticks)"
    );
    for (name, parts) in [
        (
            "across the bridge",
            rounds.iter().map(|r| &r.bridged.cpu).collect::<Vec<_>>(),
        ),
        (
            "bare zenoh pair, two processes",
            rounds.iter().map(|r| &r.across_cpu).collect(),
        ),
        (
            "bare zenoh pair, one process",
            rounds.iter().map(|r| &r.bare.cpu).collect(),
        ),
    ] {
        println!("  {name:<32} {}", cpu_per_episode(&parts, args.episodes));
    }
    println!("latency, µs (all rounds pooled)   median       p99");
    for (name, side, round_trip) in [
        ("bare zenoh, one way", &bare, false),
        ("bare zenoh, round trip", &bare, true),
        ("bridge, publish to learner", &bridge, false),
    ] {
        let mut all: Vec<Duration> = side
            .iter()
            .flat_map(|f| {
                if round_trip {
                    &f.round_trip
                } else {
                    &f.one_way
                }
            })
            .copied()
            .collect();
        all.sort();
        let at = |q: f64| all[((all.len() - 1) as f64 * q).round() as usize].as_secs_f64() * 1e6;
        println!("  {name:<28} {:>9.0} {:>9.0}", at(0.5), at(0.99));
    }
}

/// The CPU a path took an episode (median over rounds), in all and by part: "24.1: the
/// rollout host's bridge 7.7, …".
fn cpu_per_episode(rounds: &[&PartsCpu], episodes: usize) -> String {
    let per_episode = |seconds: f64| seconds * 1e6 / episodes as f64;
    let total = median_of(
        rounds
            .iter()
            .map(|parts| per_episode(parts.iter().map(|(_, s)| s).sum())),
    );
    let parts: Vec<String> = rounds
        .first()
        .map(|first| {
            first
                .iter()
                .enumerate()
                .map(|(i, (name, _))| {
                    let part = median_of(rounds.iter().map(|parts| per_episode(parts[i].1)));
                    format!("{name} {part:.1}")
                })
                .collect()
        })
        .unwrap_or_default();
    format!("{total:>5.1}: {}", parts.join(", "))
}

/// The median over rounds of `value`.
fn median(rounds: &[&Figures], value: impl Fn(&Figures) -> f64) -> f64 {
    median_of(rounds.iter().map(|f| value(f)))
}

fn median_of(values: impl Iterator<Item = f64>) -> f64 {
    let mut values: Vec<f64> = values.collect();
    values.sort_by(f64::total_cmp);
    values[values.len() / 2]
}

/// What docs/bridge.md's plan for many hosts is computed from, per preset: the bytes on
/// the network of an episode (per step, and at the step limit) and of the largest
/// snapshot the learner publishes (`codec::snapshot_capacity`, the size its service is
/// made for).
fn print_plan_inputs() {
    println!("per preset                     bytes/step  episode at the limit  largest snapshot");
    for (name, _) in config::PRESETS {
        // The gymnasium presets need a gprl built with Python: not listed then.
        let Ok(limits) =
            config::resolve(name, &Overrides::default()).and_then(|config| limits_of(&config))
        else {
            continue;
        };
        let per_step = 8 * (limits.state_dim + limits.action_dim + 1);
        println!(
            "  {name:<28} {per_step:>10} {:>12} ({:>4} steps) {:>14}",
            episode_bytes_on_network(limits.episode_values()),
            limits.max_episode_steps,
            limits.snapshot_bytes
        );
    }
}
