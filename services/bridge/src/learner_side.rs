//! The learner host's bridge: it listens for rollout hosts, gives each that joins the
//! run's id, its resolved configuration and free worker numbers, sends the learner's
//! snapshots to them, and hands their episodes and worker reports to the learner host's
//! iceoryx2 domain. As it is stopped (SIGTERM, once the learner reached its target) it
//! tells every rollout host to stop — or that the run failed, when the launcher left
//! the reason ([`RunFailure`]) — and waits for their closing reports, so that the counts
//! it writes (`bridge.json`) are final.
//!
//! The launcher replaces a bridge that died (`resume`): the replacement reads back the
//! [`Ledger`] and the [`Receipts`] its predecessor left, listens on the same endpoint, and
//! gives every host it took over [`HOST_RETURN`] to reconnect (zenoh's client does so on
//! its own) before it frees that host's slots.

use std::collections::VecDeque;
use std::ops::Range;
use std::path::PathBuf;
use std::rc::Rc;
use std::time::{Duration, Instant};

use gprl_wire::messages::{EpisodeHeader, ReportHeader, WorkerReport};
use gprl_wire::{run as wire_run, Channel, RunId, RunNode, Sender, ServiceNames};
use zenoh::handlers::FifoChannel;
use zenoh::sample::SampleKind;
use zenoh::Wait;

use crate::codec::{self, Control, HostReport, JoinReply, JoinRequest, Welcome};
use crate::keys::{self, Keys};
use crate::ledger::{Host, Ledger};
use crate::network::{
    self, Credentials, Endpoint, Inbox, Message, Side, Transport, CONTROL_QUEUE, EPISODE_QUEUE,
};
use crate::receipts::Receipts;
use crate::status::{BridgeStatus, HostStatus, RunFailure};
use crate::BridgeError;

/// How long a stopping bridge waits for the rollout hosts' closing reports.
pub const CLOSING_WAIT: Duration = Duration::from_secs(10);
/// How long a replacement waits for a host it took over to reconnect: longer than a
/// rollout host waits for the learner host's bridge to come back
/// (`joining::LEARNER_RETURN`), so a host that does come back is never freed first.
pub const HOST_RETURN: Duration = Duration::from_secs(10);
/// How often the status file is rewritten while something changes.
const SAVE_EVERY: Duration = Duration::from_millis(200);
/// How long the loop waits for an episode when nothing happened.
const IDLE: Duration = Duration::from_millis(1);
/// Episodes handed to the learner between two wake-ups of it: one wake-up (a system call
/// on each side) for a burst, yet the learner is awake long before its buffer (at least
/// 16 episodes, `Limits::episode_sizing`) is full and makes this bridge wait.
const WAKE_EVERY: usize = 8;

/// What the learner host's bridge is given.
pub struct LearnerBridge {
    pub run: RunId,
    pub listen: Endpoint,
    pub credentials: Option<Credentials>,
    pub preset: String,
    /// The run's resolved configuration, as the launcher wrote it.
    pub config_toml: String,
    /// The run's worker numbers that joined hosts run.
    pub remote_workers: Vec<u32>,
    /// A deterministic run binds every episode to the schedule: a slot cannot be joined
    /// twice there.
    pub deterministic: bool,
    /// The most values one episode has (the learner host's episode sender is made for it).
    pub episode_values: usize,
    /// Where `bridge.json` goes.
    pub out: PathBuf,
    /// How long an idle loop polls for the next episode before it sleeps (as every
    /// service does, `--spin-us`): a burst then costs no sleep and wake-up apiece.
    pub spin: Duration,
    /// This bridge replaces one that died: it takes over the ledger it left in `out`.
    pub resume: bool,
}

/// A checked episode that waits to be handed to the learner: where it lies in the
/// message it came in.
struct Waiting {
    host: u32,
    header: EpisodeHeader,
    message: Rc<Message>,
    at: Range<usize>,
}

impl LearnerBridge {
    /// Run until SIGTERM or SIGINT, then close in order; returns the final counts.
    pub fn run(self, node: &RunNode) -> Result<BridgeStatus, BridgeError> {
        let names = ServiceNames::new(self.run);
        let episode_channel = Channel::open(node, names.episodes()?)?;
        let episodes_to_learner = episode_channel.sender(self.episode_values)?;
        let report_channel = Channel::open(node, names.worker_reports()?)?;
        let reports_to_launcher = report_channel.sender(1)?;
        let snapshot_channel = Channel::open(node, names.snapshots()?)?;
        let snapshots_from_learner = snapshot_channel.receiver()?;

        let session = network::open(
            &Side::Listen(self.listen.clone()),
            self.credentials.as_ref(),
            Transport::LowLatency,
        )?;
        let keys = Keys::new(self.run);
        let joins = session
            .declare_queryable(keys::JOIN)
            .with(FifoChannel::new(CONTROL_QUEUE))
            .wait()
            .map_err(|e| BridgeError::network("declare the joining queryable", e))?;
        let latest_queries = session
            .declare_queryable(keys.latest_snapshot())
            .with(FifoChannel::new(CONTROL_QUEUE))
            .wait()
            .map_err(|e| BridgeError::network("declare the snapshot queryable", e))?;
        let mut episodes_in = Inbox::declare(&session, keys.all_episodes(), EPISODE_QUEUE)?;
        let mut reports_in = Inbox::declare(&session, keys.all_reports(), CONTROL_QUEUE)?;
        let hosts_alive = network::liveliness(&session, keys.all_hosts_alive())?;
        let snapshots_out = network::publisher(&session, keys.snapshots())?;
        let control_out = network::publisher(&session, keys.control())?;
        let _alive = session
            .liveliness()
            .declare_token(keys.learner_alive())
            .wait()
            .map_err(|e| BridgeError::network("declare the learner's liveliness", e))?;

        let receipts = Receipts::open(&self.out, !self.resume)?;
        let mut ledger = self.ledger(&receipts)?;
        ledger.save(&self.out, true)?;
        // Checked episodes not yet handed over, as they came (their values are copied
        // from the zenoh message into the loaned iceoryx2 sample as they go).
        let mut pending: VecDeque<Waiting> = VecDeque::new();
        let mut latest_snapshot: Option<Vec<u8>> = None;
        let mut closing_since: Option<Instant> = None;
        // What the rollout hosts are told as this bridge stops.
        let mut end = Control::Stop;
        let mut last_stop_sent: Option<Instant> = None;
        let mut last_save = Instant::now();
        let mut changed = true;
        // An episode that arrived while the loop waited for one.
        let mut woken_by = None;
        let report_header = ReportHeader { run_id: self.run.0 };

        let mut turn = 0u64;
        loop {
            turn += 1;
            let mut busy = false;

            // Rollout hosts asking to join.
            while let Ok(Some(query)) = joins.try_recv() {
                busy = true;
                let request = query
                    .payload()
                    .map(|p| codec::from_json::<JoinRequest>("join request", &p.to_bytes()));
                let reply = match request {
                    Some(Ok(request)) => self.admit(&request, closing_since.is_some(), &mut ledger),
                    Some(Err(err)) => JoinReply::Refused(err.to_string()),
                    None => JoinReply::Refused("an empty join request".into()),
                };
                if let JoinReply::Welcome(welcome) = &reply {
                    eprintln!(
                        "bridge: host {} joined with workers {:?}",
                        welcome.host, welcome.workers
                    );
                    changed = true;
                }
                if let Err(err) = network::reply(&query, keys::JOIN, codec::to_json(&reply)) {
                    eprintln!("bridge: could not answer a join request: {err}");
                }
            }

            // The learner's snapshots, to every rollout host.
            while let Some(arrival) = snapshots_from_learner.receive()? {
                busy = true;
                match arrival {
                    Ok(sample) => {
                        let bytes = codec::encode_snapshot(sample.header(), sample.items());
                        network::put(&snapshots_out, bytes.clone())?;
                        latest_snapshot = Some(bytes);
                    }
                    Err(refused) => eprintln!("bridge: refused a snapshot: {}", refused.reason),
                }
            }
            while let Ok(Some(query)) = latest_queries.try_recv() {
                busy = true;
                let answered = match &latest_snapshot {
                    Some(bytes) => network::reply(&query, &keys.latest_snapshot(), bytes.clone()),
                    None => query
                        .reply_err("no snapshot yet")
                        .wait()
                        .map_err(|e| BridgeError::network("answer a query", e)),
                };
                if let Err(err) = answered {
                    eprintln!("bridge: could not answer a snapshot query: {err}");
                }
            }

            // Episodes from the rollout hosts, checked, then to the learner. A message
            // (a batch of episodes) is taken from zenoh while fewer than EPISODE_QUEUE
            // episodes wait here.
            while pending.len() < EPISODE_QUEUE {
                let message = match woken_by.take() {
                    Some(message) => message,
                    None => match episodes_in.take(1)?.pop() {
                        Some(message) => message,
                        None => break,
                    },
                };
                busy = true;
                changed = true;
                let Some(host_id) = keys::host_of(message.key()) else {
                    eprintln!(
                        "bridge: episodes on an unknown key {}: dropped",
                        message.key()
                    );
                    continue;
                };
                let host = ledger
                    .hosts
                    .entry(host_id)
                    .or_insert_with(|| unknown(host_id));
                let message = Rc::new(message);
                let episodes = match codec::split_batch(message.bytes()) {
                    Ok(episodes) => episodes,
                    Err(refused) => {
                        host.count_refused(host_id, refused.announced, &receipts);
                        eprintln!(
                            "bridge: refused {} episode(s) of host {host_id}: {}",
                            refused.announced, refused.error
                        );
                        continue;
                    }
                };
                for at in episodes {
                    match codec::decode_episode_header(&message.bytes()[at.clone()]) {
                        Ok(header)
                            if header.run_id == self.run.0
                                && host.status.workers.contains(&header.worker) =>
                        {
                            pending.push_back(Waiting {
                                host: host_id,
                                header,
                                message: Rc::clone(&message),
                                at,
                            });
                        }
                        Ok(header) => {
                            host.count_refused(host_id, 1, &receipts);
                            eprintln!(
                                "bridge: refused an episode of host {host_id}: run {:016x} \
                                 worker {} is not one of its workers in this run",
                                header.run_id, header.worker
                            );
                        }
                        Err(err) => {
                            host.count_refused(host_id, 1, &receipts);
                            eprintln!("bridge: refused an episode of host {host_id}: {err}");
                        }
                    }
                }
            }
            let mut unannounced = 0;
            while let Some(next) = pending.front() {
                let bytes = &next.message.bytes()[next.at.clone()];
                let reached = episodes_to_learner
                    .send_le_bytes_unannounced(next.header, codec::episode_value_bytes(bytes))?;
                // No receiver yet (the learner is starting or being replaced): try again
                // later, as a worker does; the episode is never sent into the void.
                if reached == 0 {
                    break;
                }
                if let Some(host) = ledger.hosts.get_mut(&next.host) {
                    host.count_received(next.host, 1, &receipts);
                }
                pending.pop_front();
                busy = true;
                changed = true;
                unannounced += 1;
                if unannounced == WAKE_EVERY {
                    episodes_to_learner.wake_receivers()?;
                    unannounced = 0;
                }
            }
            if unannounced > 0 {
                episodes_to_learner.wake_receivers()?;
            }

            // Host reports: their workers' counts go to the launcher as worker reports.
            for message in reports_in.take(CONTROL_QUEUE)? {
                busy = true;
                let report: HostReport = match codec::from_json("host report", message.bytes()) {
                    Ok(report) => report,
                    Err(err) => {
                        eprintln!("bridge: {err}");
                        continue;
                    }
                };
                let Some(host) = ledger.hosts.get_mut(&report.host) else {
                    eprintln!(
                        "bridge: a report of host {}, which never joined",
                        report.host
                    );
                    continue;
                };
                host.status.forwarded = report.forwarded;
                host.status.closed = report.closing;
                let counts: Vec<_> = report
                    .workers
                    .iter()
                    .filter(|c| host.status.workers.contains(&c.worker))
                    .copied()
                    .collect();
                for c in &counts {
                    host.workers.insert(c.worker, *c);
                }
                host.status.published = host.workers.values().map(|w| w.published).sum();
                for c in &counts {
                    let cumulative = WorkerReport::from(&ledger.cumulative(c));
                    reports_to_launcher.send_copy(report_header, &[cumulative])?;
                }
                changed = true;
            }

            // Hosts that went away: their slots are free for a host that (re)joins.
            while let Ok(Some(sample)) = hosts_alive.try_recv() {
                busy = true;
                let Some(host_id) = keys::host_of(sample.key_expr().as_str()) else {
                    continue;
                };
                let Some(host) = ledger.hosts.get_mut(&host_id) else {
                    continue;
                };
                match sample.kind() {
                    SampleKind::Put => {
                        if host.awaited_until.take().is_some() {
                            eprintln!("bridge: host {host_id} is back");
                        }
                        host.status.alive = true;
                    }
                    SampleKind::Delete => {
                        if !host.status.closed {
                            eprintln!(
                                "bridge: host {host_id} is gone; its workers {:?} are free",
                                host.status.workers
                            );
                        }
                        self.depart(
                            host_id,
                            closing_since.is_some(),
                            &mut ledger,
                            &reports_to_launcher,
                        )?;
                    }
                }
                changed = true;
            }
            // Hosts a replaced bridge left that did not come back in time.
            if turn % 64 == 0 {
                let now = Instant::now();
                let overdue: Vec<u32> = ledger
                    .hosts
                    .iter()
                    .filter(|(_, h)| h.awaited_until.is_some_and(|t| now >= t))
                    .map(|(&id, _)| id)
                    .collect();
                for host_id in overdue {
                    eprintln!(
                        "bridge: host {host_id} did not come back within {} s; its workers are free",
                        HOST_RETURN.as_secs()
                    );
                    self.depart(
                        host_id,
                        closing_since.is_some(),
                        &mut ledger,
                        &reports_to_launcher,
                    )?;
                    changed = true;
                }
            }

            // Stopping: tell the hosts, wait for their closing reports (or the deadline).
            // Looked at every 64th turn: the check is a zero sleep, ~60 µs of timer slack.
            if closing_since.is_none() && wire_run::stop_requested_every(node, turn) {
                closing_since = Some(Instant::now());
                if let Some(reason) = RunFailure::reason(&self.out) {
                    eprintln!("bridge: the run failed; telling the rollout hosts");
                    end = Control::Failed(reason);
                }
            }
            if let Some(since) = closing_since {
                if last_stop_sent.is_none_or(|t| t.elapsed() > Duration::from_millis(500)) {
                    network::put(&control_out, codec::to_json(&end))?;
                    last_stop_sent = Some(Instant::now());
                }
                // A host that closed has forwarded its last episode; they come on a
                // session of their own, so its report and its going may come first.
                let settled = ledger.hosts.values().all(|h| {
                    if h.status.closed {
                        h.status.received + h.status.refused >= h.status.forwarded
                    } else {
                        !h.status.alive
                    }
                });
                if (settled && pending.is_empty()) || since.elapsed() > CLOSING_WAIT {
                    if !settled {
                        eprintln!(
                            "bridge: not every rollout host closed within {} s",
                            CLOSING_WAIT.as_secs()
                        );
                    }
                    let status = ledger.status();
                    status.save(&self.out)?;
                    ledger.save(&self.out, false)?;
                    return Ok(status);
                }
            }

            if changed && last_save.elapsed() >= SAVE_EVERY {
                ledger.status().save(&self.out)?;
                ledger.save(&self.out, false)?;
                last_save = Instant::now();
                changed = false;
            }
            if !busy {
                // Idle: wait for the next episode (the latency of every episode), or for
                // IDLE (then the other inputs are looked at again).
                woken_by = episodes_in.wait(self.spin, IDLE)?;
            }
        }
    }

    /// The ledger to start from: a fresh one, or the one a dead bridge left, whose hosts
    /// are given [`HOST_RETURN`] to reconnect.
    fn ledger(&self, receipts: &Receipts) -> Result<Ledger, BridgeError> {
        if !self.resume || !self.out.join(crate::ledger::FILE).exists() {
            // A bridge that died before its first save had answered no join.
            return Ok(Ledger::new(&self.remote_workers));
        }
        let mut ledger = Ledger::load(&self.out, receipts)?;
        let until = Instant::now() + HOST_RETURN;
        let mut awaited = Vec::new();
        for (id, host) in &mut ledger.hosts {
            if host.status.alive && !host.status.closed {
                host.status.alive = false;
                host.awaited_until = Some(until);
                awaited.push(*id);
            }
        }
        eprintln!("bridge: took over from a bridge that died; waiting for hosts {awaited:?}");
        Ok(ledger)
    }

    /// Give a joining host free worker slots, or say why not. The ledger is on disk
    /// before the host hears of its slots.
    fn admit(&self, request: &JoinRequest, closing: bool, ledger: &mut Ledger) -> JoinReply {
        if request.network_format != codec::NETWORK_FORMAT {
            return JoinReply::Refused(format!(
                "network format {} asked, this learner host speaks {}",
                request.network_format,
                codec::NETWORK_FORMAT
            ));
        }
        if closing {
            return JoinReply::Refused("the run is ending".into());
        }
        let admission = match ledger.admit(request.workers, self.deterministic) {
            Ok(admission) => admission,
            Err(reason) => return JoinReply::Refused(reason),
        };
        if let Err(err) = ledger.save(&self.out, true) {
            ledger.depart(admission.host);
            return JoinReply::Refused(format!("the learner host cannot keep its ledger: {err}"));
        }
        JoinReply::Welcome(Welcome {
            run_id: self.run.to_string(),
            preset: self.preset.clone(),
            config_toml: self.config_toml.clone(),
            host: admission.host,
            workers: admission.workers,
            first_episodes: admission.first_episodes,
        })
    }

    /// Host `host_id` is gone: free its slots (on disk at once) and tell the launcher of
    /// the workers that did not stop in order. In a deterministic run a host that goes
    /// before the run's end (`run_ending`: this bridge was told to stop), in order or
    /// not, ends the run: the schedule binds episodes to its workers that nobody else may
    /// make, so this bridge fails and its launcher stops the run with the reason.
    fn depart(
        &self,
        host_id: u32,
        run_ending: bool,
        ledger: &mut Ledger,
        reports: &Sender<WorkerReport, ReportHeader>,
    ) -> Result<(), BridgeError> {
        let workers = ledger
            .hosts
            .get(&host_id)
            .map(|host| host.status.workers.clone())
            .unwrap_or_default();
        let header = ReportHeader { run_id: self.run.0 };
        for gone in ledger.depart(host_id) {
            reports.send_copy(header, &[WorkerReport::from(&gone)])?;
        }
        ledger.save(&self.out, true)?;
        if self.deterministic && !run_ending && !workers.is_empty() {
            return Err(BridgeError::ScheduleBroken {
                host: host_id,
                workers,
            });
        }
        Ok(())
    }
}

/// A host the bridge never admitted (its episodes are refused: it has no workers).
fn unknown(host: u32) -> Host {
    Host {
        status: HostStatus {
            host,
            ..Default::default()
        },
        ..Default::default()
    }
}
