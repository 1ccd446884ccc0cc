//! A rollout host's bridge: it puts its host's episodes and worker reports on the network
//! for the learner host and publishes the learner's snapshots into its host's iceoryx2
//! domain. Its host has a run id of its own (its own iceoryx2 domain); on the network
//! every message carries the learner host's run id, which the bridge writes in.
//!
//! On SIGTERM (its launcher sends it once the workers stopped) it forwards what the
//! workers still sent, sends its closing report and exits.
//!
//! While the learner host's bridge is away (its liveliness token went: it died and is
//! being replaced) it forwards nothing: the episodes wait in its iceoryx2 buffer, and the
//! workers wait on it, instead of going out to nobody.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use gprl_wire::messages::SnapshotHeader;
use gprl_wire::{run as wire_run, Channel, RunId, RunNode, ServiceNames};
use zenoh::sample::SampleKind;
use zenoh::Wait;

use crate::codec::{self, EpisodeBatch, HostReport, WorkerCounts};
use crate::keys::Keys;
use crate::network::{
    self, Credentials, Endpoint, Inbox, Message, Side, Transport, CONTROL_QUEUE, SNAPSHOT_QUEUE,
};
use crate::BridgeError;

/// How often the host's counts go to the learner host while they change.
const REPORT_EVERY: Duration = Duration::from_millis(200);
/// How often they go while nothing changes: a learner-host bridge that replaced a dead
/// one hears the counts it may have missed.
const REPORT_AT_LEAST_EVERY: Duration = Duration::from_secs(1);
/// After SIGTERM: how long nothing may arrive before the bridge takes the workers' output
/// as complete.
const QUIET_BEFORE_CLOSING: Duration = Duration::from_millis(200);
/// How often the snapshot publisher connects late readers (it has history 1).
const CONNECT_EVERY: Duration = Duration::from_millis(20);
/// How long the loop waits for an episode when nothing happened.
const IDLE: Duration = Duration::from_millis(1);

/// What a rollout host's bridge is given.
pub struct RolloutBridge {
    /// The learner host's run (in every key and every message on the network).
    pub run: RunId,
    /// This host's own run id: its iceoryx2 domain.
    pub local: RunId,
    pub host: u32,
    pub connect: Endpoint,
    pub credentials: Option<Credentials>,
    /// The largest encoded snapshot of the run's learner (the local sender is made for it).
    pub snapshot_bytes: usize,
    /// How long an idle loop polls for the workers' next episode before it sleeps (as
    /// every service does, `--spin-us`): a burst then costs no sleep and wake-up apiece.
    pub spin: Duration,
}

impl RolloutBridge {
    /// Forward until SIGTERM or SIGINT; returns the episodes forwarded.
    pub fn run(self, node: &RunNode) -> Result<u64, BridgeError> {
        let names = ServiceNames::new(self.local);
        let episode_channel = Channel::open(node, names.episodes()?)?;
        let episodes_from_workers = episode_channel.receiver()?;
        let report_channel = Channel::open(node, names.worker_reports()?)?;
        let reports_from_workers = report_channel.receiver()?;
        let snapshot_channel = Channel::open(node, names.snapshots()?)?;

        // Two sessions with the learner host: the episodes, the bulk of the traffic, go on
        // one of zenoh's low-latency transport; the rest on one of its queued transport,
        // whose blocked sends give up after BLOCK_BEFORE_CLOSE (the learner host sends
        // its snapshots to every host that way, so a frozen host cannot stall the others).
        let connect = Side::Connect(self.connect.clone());
        let session = network::open(&connect, self.credentials.as_ref(), Transport::Universal)?;
        let episode_session =
            network::open(&connect, self.credentials.as_ref(), Transport::LowLatency)?;
        let keys = Keys::new(self.run);
        let mut snapshots_in = Inbox::declare(&session, keys.snapshots(), SNAPSHOT_QUEUE)?;
        let episodes_out = network::publisher(&episode_session, keys.episodes(self.host))?;
        let reports_out = network::publisher(&session, keys.reports(self.host))?;
        let _alive = session
            .liveliness()
            .declare_token(keys.host_alive(self.host))
            .wait()
            .map_err(|e| BridgeError::network("declare the host's liveliness", e))?;
        let learner_alive = network::liveliness(&session, keys.learner_alive())?;
        let mut learner_away = false;

        let snapshots_to_workers = snapshot_channel.sender(self.snapshot_bytes)?;
        let mut version: Option<u64> = None;
        let mut workers: BTreeMap<u32, WorkerCounts> = BTreeMap::new();
        let mut forwarded = 0u64;
        let mut batch = EpisodeBatch::new();
        // Network messages the episodes went in (for the log: how much batching did).
        let mut messages = 0u64;
        let mut last_report = Instant::now();
        let mut last_connect = Instant::now();
        let mut last_query: Option<Instant> = None;
        let mut changed = true;
        let mut stopping_quiet_since: Option<Instant> = None;
        let mut turn = 0u64;
        loop {
            turn += 1;
            let mut busy = false;

            // The newest snapshot, from the subscription or (until one came) by asking.
            let mut newest: Vec<Vec<u8>> = snapshots_in
                .take(SNAPSHOT_QUEUE)?
                .into_iter()
                .map(Message::into_bytes)
                .collect();
            if version.is_none()
                && last_query.is_none_or(|t| t.elapsed() > Duration::from_millis(200))
            {
                last_query = Some(Instant::now());
                // No answer, or an error one ("no snapshot yet"): asked again 200 ms later.
                if let Ok(answers) = network::ask(
                    &session,
                    &keys.latest_snapshot(),
                    None,
                    Duration::from_millis(500),
                ) {
                    newest.extend(answers.into_iter().flatten());
                }
            }
            for message in newest {
                busy = true;
                let (header, bytes) = match codec::decode_snapshot(&message) {
                    Ok(decoded) if decoded.0.run_id == self.run.0 => decoded,
                    Ok(_) => {
                        eprintln!("bridge: refused a snapshot of another run");
                        continue;
                    }
                    Err(err) => {
                        eprintln!("bridge: refused a snapshot: {err}");
                        continue;
                    }
                };
                if version.is_some_and(|v| header.version < v) {
                    continue;
                }
                version = Some(header.version);
                let local = SnapshotHeader {
                    run_id: self.local.0,
                    ..header
                };
                snapshots_to_workers.send_copy(local, bytes)?;
            }
            if version.is_some() && last_connect.elapsed() >= CONNECT_EVERY {
                snapshots_to_workers.update_connections()?;
                last_connect = Instant::now();
            }

            for sample in network::take_samples(&learner_alive, CONTROL_QUEUE)? {
                learner_away = sample.kind() == SampleKind::Delete;
            }

            // The workers' episodes, with the run's id, to the learner host: every one
            // already waiting goes in one message (never waiting for more), in as many
            // messages as BATCH_BYTES makes it.
            let mut forward = |batch: &mut EpisodeBatch| -> Result<(), BridgeError> {
                let (bytes, count) = batch.take();
                network::put(&episodes_out, bytes)?;
                forwarded += u64::from(count);
                messages += 1;
                Ok(())
            };
            // While the learner host's bridge is away they wait in the iceoryx2 buffer.
            let arrivals = || match learner_away {
                true => Ok(None),
                false => episodes_from_workers.receive(),
            };
            while let Some(arrival) = arrivals()? {
                busy = true;
                match arrival {
                    Ok(sample) => {
                        if !batch.has_room_for(sample.items().len()) {
                            forward(&mut batch)?;
                        }
                        let header = gprl_wire::messages::EpisodeHeader {
                            run_id: self.run.0,
                            ..*sample.header()
                        };
                        batch.push(&header, sample.items());
                        changed = true;
                    }
                    Err(refused) => eprintln!("bridge: refused an episode: {}", refused.reason),
                }
            }
            if !batch.is_empty() {
                forward(&mut batch)?;
            }
            while let Some(arrival) = reports_from_workers.receive()? {
                busy = true;
                match arrival {
                    Ok(sample) => {
                        for report in sample.items() {
                            workers.insert(report.worker, WorkerCounts::from(report));
                        }
                        changed = true;
                    }
                    Err(refused) => eprintln!("bridge: refused a report: {}", refused.reason),
                }
            }
            let report = |closing| HostReport {
                host: self.host,
                forwarded,
                workers: workers.values().copied().collect(),
                closing,
            };
            let since_report = last_report.elapsed();
            if (changed && since_report >= REPORT_EVERY) || since_report >= REPORT_AT_LEAST_EVERY {
                network::put(&reports_out, codec::to_json(&report(false)))?;
                last_report = Instant::now();
                changed = false;
            }

            // Looked at every 64th turn: the check is a zero sleep, ~60 µs of timer slack.
            if stopping_quiet_since.is_some() || wire_run::stop_requested_every(node, turn) {
                let quiet = stopping_quiet_since.get_or_insert_with(Instant::now);
                if busy {
                    *quiet = Instant::now();
                } else if quiet.elapsed() >= QUIET_BEFORE_CLOSING {
                    network::put(&reports_out, codec::to_json(&report(true)))?;
                    // Give the last messages time to leave before the session closes.
                    std::thread::sleep(Duration::from_millis(200));
                    drop(episode_session);
                    drop(session);
                    eprintln!("bridge: forwarded {forwarded} episodes in {messages} messages");
                    return Ok(forwarded);
                }
            }
            if learner_away {
                // Episodes wait, so a wait for one would return at once.
                std::thread::sleep(IDLE);
            } else if !busy {
                // Idle: wait for the workers' next episode, or for IDLE (then the network
                // is looked at again).
                episodes_from_workers.wait(self.spin, IDLE)?;
            }
        }
    }
}
