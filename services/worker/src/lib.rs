//! The rollout worker service: acts with the latest policy snapshot in its simulator's K
//! environments and publishes every complete episode as one zero-copy sample.
//!
//! The loop, one simulator request per turn:
//! 1. take the newest snapshot, if the learner published one: its allotment at once, its
//!    policy decoded only when an episode is about to start (a worker that starts an
//!    episode every few updates decodes one snapshot in a few, not every one);
//! 2. start the episodes that may start: at once (off-policy learners), as many as the
//!    snapshot's allotment gives this worker incarnation (on-policy learners: the batch of
//!    a version is exactly the episodes started with it, `docs/design.md` §3.2), or in
//!    `--deterministic` mode only with the policy version the schedule gives them;
//! 3. choose an action for every running episode and send all of them in one request;
//! 4. fold the response into the episodes, and publish each one that ended.
//!
//! Every episode is acted exactly as the in-process loop acts it: an actor built from the
//! snapshot with `ActMode::Explore`, drawing from `seeding::rng(seed, Stream::Act, worker,
//! index)`, observing every transition.
//!
//! When the learner is gone (killed, and not yet replaced) or has not connected to this
//! worker yet, a finished episode waits in the worker until a learner takes it: it is
//! never sent into the void. A learner that restarts from a checkpoint publishes an older
//! version than the worker holds; an episode collected with a version newer than the
//! latest snapshot belongs to a future the learner lost, and is discarded (counted)
//! instead of published.

use std::time::Duration;

use gprl_rl::allotment::{Share, Ticket};
use gprl_rl::schedule::Schedule;
use gprl_rl::seeding::{self, Stream};
use gprl_rl::{ActMode, Actor, Episode, Learner, Shapes, StepOutcome};
use gprl_wire::codec::{
    decode_policy, episode_header, layout_of, split_snapshot_sample, write_episode,
};
use gprl_wire::layout::{EpisodeLayout, Report, SimLayout};
use gprl_wire::messages::{EpisodeHeader, ReportHeader, SimHeader, SnapshotHeader, WorkerReport};
use gprl_wire::{
    run, Channel, Received, Receiver, RunId, RunNode, Sender, ServiceNames, WireError,
};
use rand::rngs::StdRng;

/// How a worker is set up.
#[derive(Clone, Copy, Debug)]
pub struct WorkerOptions {
    pub run: RunId,
    pub worker: u32,
    /// Which start of this worker this is (0, then 1 for its first replacement, …): an
    /// allotment names the incarnation each share belongs to.
    pub incarnation: u64,
    /// Environments in this worker's simulator.
    pub envs: usize,
    pub state_dim: usize,
    /// Components of an action (1 for a discrete action).
    pub action_dim: usize,
    /// The environment's step limit (the longest episode).
    pub max_episode_steps: usize,
    pub seed: u64,
    /// `Some` in deterministic mode: episodes start only with the version this schedule
    /// gives them.
    pub schedule: Option<Schedule>,
    /// How long to poll for a response before sleeping on the event service.
    pub spin: Duration,
    /// Whether snapshots allot the next version's batch too (`run.policy_lag = 1`): a
    /// worker whose share is started goes on with its share of that batch.
    pub policy_lag: bool,
}

/// What a worker did, when it stops.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct WorkerStats {
    pub published: u64,
    /// Complete episodes of a policy version the restarted learner no longer has.
    pub discarded: u64,
    pub env_steps: u64,
    pub requests: u64,
}

#[derive(Debug, thiserror::Error)]
pub enum WorkerError {
    #[error(transparent)]
    Wire(#[from] WireError),
    #[error("the simulator answered request {got}, expected {expected}")]
    OutOfOrder { expected: u64, got: u64 },
    #[error("the simulator answered with {got} values, the worker expects {expected}")]
    WrongBatch { expected: usize, got: usize },
    #[error("snapshot version {got} arrived while episode {index} waits for version {wanted}")]
    ScheduleBroken { index: u64, wanted: u64, got: u64 },
    #[error("the simulator stepped environment {0} that the worker held, or held one it stepped")]
    Desynchronised(usize),
}

impl WorkerOptions {
    /// The layout of this worker's simulator line.
    fn layout(&self) -> SimLayout {
        SimLayout {
            envs: self.envs,
            state_dim: self.state_dim,
            action_dim: self.action_dim,
        }
    }

    /// The shapes a snapshot must fit to act in this worker's environments.
    fn shapes(&self) -> Shapes {
        Shapes {
            state_dim: self.state_dim,
            action_dim: self.action_dim,
        }
    }

    /// Values of this worker's longest episode.
    fn longest_episode_values(&self) -> usize {
        EpisodeLayout::most_values(self.state_dim, self.action_dim, self.max_episode_steps)
    }
}

/// How long to sleep on an event service at most before looking for a stop request.
const BLOCK: Duration = Duration::from_millis(100);

/// One environment of the simulator, seen from the worker.
#[allow(clippy::large_enum_variant)] // a handful of slots, never moved in bulk
enum Slot<A> {
    /// Not started yet (before the simulator's first response).
    Idle,
    /// Started in the simulator; waits for the policy version it may be collected with.
    Waiting(Episode),
    Running(Running<A>),
}

struct Running<A> {
    episode: Episode,
    actor: A,
    act_rng: StdRng,
    /// The state the next action is chosen for.
    state: Vec<f64>,
    /// The action sent in the pending request.
    action: Vec<f64>,
    /// The allotment it was started under.
    ticket: Ticket,
}

/// The episodes started in the simulator and not finished yet.
fn in_flight<A>(slots: &[Slot<A>]) -> u64 {
    slots.iter().filter(|s| !matches!(s, Slot::Idle)).count() as u64
}

/// The latest policy the worker acts with.
struct Policy<S> {
    version: u64,
    snapshot: S,
    /// The learner incarnation that published it.
    epoch: u64,
    /// Its allotment, one share per worker (empty: start episodes without one).
    shares: Vec<Share>,
    /// With a policy lag, the allotment of the next version's batch (else empty).
    ahead: Vec<Share>,
}

impl<S> Policy<S> {
    /// This worker incarnation's share of the policy's allotment (`None`: no allotment, no
    /// limit; a share of 0 episodes when the allotment gives it none).
    fn share(&self, options: &WorkerOptions) -> Option<Share> {
        share_of(&self.shares, options)
    }

    /// Its share of the batch ahead (`None`: nothing is allotted ahead).
    fn share_ahead(&self, options: &WorkerOptions) -> Option<Share> {
        share_of(&self.ahead, options)
    }
}

/// This worker incarnation's share in `shares` (`None` when `shares` is empty).
fn share_of(shares: &[Share], options: &WorkerOptions) -> Option<Share> {
    if shares.is_empty() {
        return None;
    }
    let share = shares.get(options.worker as usize).copied();
    Some(
        share
            .filter(|s| s.incarnation == options.incarnation)
            .unwrap_or_default(),
    )
}

/// A snapshot's allotment entries split into the open batch's and, with a policy lag,
/// the batch ahead's (the second half).
fn split_allotment(mut shares: Vec<Share>, options: &WorkerOptions) -> (Vec<Share>, Vec<Share>) {
    if !options.policy_lag {
        return (shares, Vec::new());
    }
    let ahead = shares.split_off(shares.len() / 2);
    (shares, ahead)
}

/// The newest snapshot sample not decoded yet: its header, its encoding and its
/// allotment (the open batch's shares, and the batch ahead's).
struct Pending {
    header: SnapshotHeader,
    bytes: Vec<u8>,
    allotment: (Vec<Share>, Vec<Share>),
}

/// The policy episodes start with, and a newer snapshot waiting to be decoded.
struct Held<S> {
    policy: Policy<S>,
    pending: Option<Pending>,
}

impl<S> Held<S> {
    /// Take the newest sample: the same allotment published again (a share changed) is
    /// obeyed at once, with the policy already decoded; a new version waits, undecoded.
    fn take(&mut self, newest: Pending) {
        let policy = &mut self.policy;
        if (newest.header.epoch, newest.header.version) == (policy.epoch, policy.version) {
            (policy.shares, policy.ahead) = newest.allotment;
            self.pending = None;
        } else {
            self.pending = Some(newest);
        }
    }

    /// The newest version the learner published (decoded or not).
    fn newest_version(&self) -> u64 {
        self.pending
            .as_ref()
            .map_or(self.policy.version, |p| p.header.version)
    }

    /// Decode the waiting snapshot and act with it from now on; one that is refused
    /// leaves the worker with the policy it has.
    fn decode<L: Learner<Snapshot = S>>(&mut self, shapes: Shapes) {
        if let Some(policy) = self.pending.take().and_then(|p| p.decode::<L>(shapes)) {
            self.policy = policy;
        }
    }
}

impl Pending {
    /// The policy this snapshot holds; `None` (said on stderr) when it does not decode or
    /// does not fit `shapes`.
    fn decode<L: Learner>(self, shapes: Shapes) -> Option<Policy<L::Snapshot>> {
        match decode_policy::<L>(&self.bytes, shapes) {
            Ok(snapshot) => Some(Policy {
                version: self.header.version,
                snapshot,
                epoch: self.header.epoch,
                shares: self.allotment.0,
                ahead: self.allotment.1,
            }),
            Err(err) => {
                eprintln!(
                    "worker: refused snapshot version {}: {err}",
                    self.header.version
                );
                None
            }
        }
    }
}

/// What a worker's report says of the allotment it obeys (all 0 without one).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
struct Standing {
    epoch: u64,
    version: u64,
    share: Share,
    started: u32,
    running: u32,
}

impl Standing {
    fn of<S, A>(
        policy: &Policy<S>,
        serving: &Serving,
        slots: &[Slot<A>],
        options: &WorkerOptions,
    ) -> Self {
        let Some(share) = policy.share(options) else {
            return Self::default();
        };
        Self {
            epoch: policy.epoch,
            version: policy.version,
            share,
            started: serving.started,
            running: slots
                .iter()
                .filter(|s| matches!(s, Slot::Running(_)))
                .count() as u32,
        }
    }
}

/// The episodes started under one allotment (a learner incarnation's version): of its
/// batch, and of the batch ahead.
#[derive(Default)]
struct Serving {
    epoch: u64,
    version: u64,
    started: u32,
    started_ahead: u32,
}

impl Serving {
    /// Follow `policy`: a new allotment starts the count again — except that what was
    /// started ahead of it is started of it; the same one published again (a share moved
    /// to another worker's replacement) keeps it.
    fn follow<S>(&mut self, policy: &Policy<S>) {
        if (self.epoch, self.version) != (policy.epoch, policy.version) {
            let next = self.epoch == policy.epoch && self.version + 1 == policy.version;
            *self = Serving {
                epoch: policy.epoch,
                version: policy.version,
                started: if next { self.started_ahead } else { 0 },
                started_ahead: 0,
            };
        }
    }
}

/// Collect episodes with the learner `L`'s actors until a stop signal (SIGINT, SIGTERM,
/// SIGHUP).
pub fn work<L: Learner>(options: WorkerOptions) -> Result<WorkerStats, WorkerError> {
    let node = run::node(options.run, &format!("worker-{}", options.worker))?;
    let names = ServiceNames::new(options.run);
    let requests_channel = Channel::open(&node, names.sim_requests(options.worker)?)?;
    let requests = requests_channel.sender(options.layout().request_values())?;
    let responses = Channel::open(&node, names.sim_responses(options.worker)?)?.receiver()?;
    let episode_channel = Channel::open(&node, names.episodes()?)?;
    let episodes = episode_channel.sender(options.longest_episode_values())?;
    let snapshots = Channel::open(&node, names.snapshots()?)?.receiver()?;
    let reports = Channel::open(&node, names.worker_reports()?)?.sender(1)?;
    let mut reporter = Reporter {
        reports: &reports,
        options: &options,
        said: Standing::default(),
    };
    let mut stats = WorkerStats::default();
    // Hello: the launcher reaches this sender's reports only once it has looked while the
    // worker lives (docs/design.md §7.4), so it waits for this one before it stops us.
    reporter.report(&stats, 0, Standing::default(), false)?;

    // Handshake: the first snapshot proves the learner listens for episodes (it subscribes
    // before it publishes), and a subscriber on the request line proves the simulator is up.
    let Some(policy) = wait_for_snapshot::<L>(&node, &snapshots, &mut reporter, &options)? else {
        return Ok(stats);
    };
    let mut held = Held {
        policy,
        pending: None,
    };
    while requests_channel.receivers() == 0 {
        if run::stop_requested(&node) {
            return Ok(stats);
        }
        std::thread::sleep(Duration::from_millis(1));
    }

    let mut slots: Vec<Slot<L::Actor>> = (0..options.envs).map(|_| Slot::Idle).collect();
    let mut sequence = 0u64;
    let mut serving = Serving::default();
    'turns: loop {
        if let Some(newest) = newest_snapshot(&snapshots, &options)? {
            held.take(newest);
        }
        // Decoded only now that an episode may start with it.
        if held.pending.is_some() && slots.iter().any(|s| matches!(s, Slot::Waiting(_))) {
            held.decode::<L>(options.shapes());
        }
        let policy = &held.policy;
        serving.follow(policy);
        start_episodes::<L>(&mut slots, policy, &mut serving, &options)?;
        // Under an allotment the learner hears at once what was started and which
        // revision of the share is obeyed: it moves slots by that (docs/design.md §3.2).
        let standing = Standing::of(policy, &serving, &slots, &options);
        if standing != reporter.said {
            reporter.report(&stats, in_flight(&slots), standing, false)?;
        }
        let any_running = slots.iter().any(|s| matches!(s, Slot::Running(_)));
        if !any_running && sequence > 0 {
            // Every episode waits for a version not published yet: this worker's share
            // is done, or the schedule's version is still to come. Say we are alive
            // (a restarted learner needs every worker's incarnation before it allots).
            reporter.report(&stats, in_flight(&slots), standing, false)?;
            snapshots.wait(options.spin, BLOCK)?;
            if run::stop_requested(&node) {
                break;
            }
            continue;
        }

        send_request(&requests, &mut slots, &options, sequence)?;
        let Some(response) = wait_for_response(&node, &responses, options.spin)? else {
            break;
        };
        if response.header().sequence != sequence {
            return Err(WorkerError::OutOfOrder {
                expected: sequence,
                got: response.header().sequence,
            });
        }
        let layout = options.layout();
        if SimLayout::of_response(response.header(), response.items().len()) != Some(layout) {
            return Err(WorkerError::WrongBatch {
                expected: layout.response_values(),
                got: response.items().len(),
            });
        }
        // An episode that ends in this response is followed at once by the next one.
        let running = in_flight(&slots);
        let env_reports = layout.reports(response.items());
        for (env, (slot, report)) in slots.iter_mut().zip(env_reports).enumerate() {
            if let Some((finished, ticket)) = fold_report(slot, report, &options, env)? {
                if finished.policy_version > held.newest_version() {
                    stats.discarded += 1;
                    reporter.report(&stats, running, standing, false)?;
                    continue;
                }
                let delivered = deliver_episode(
                    &node,
                    &episode_channel,
                    &episodes,
                    &finished,
                    ticket,
                    &options,
                )?;
                if !delivered {
                    // A stop request came first: the episode is not delivered and not
                    // counted; stop cleanly.
                    break 'turns;
                }
                stats.env_steps += finished.len() as u64;
                stats.published += 1;
                reporter.report(&stats, running, standing, false)?;
            }
        }
        sequence += 1;
        stats.requests += 1;
        if run::stop_requested_every(&node, stats.requests) {
            break;
        }
    }
    let standing = reporter.said;
    reporter.report(&stats, in_flight(&slots), standing, true)?;
    Ok(stats)
}

/// Publish `episode` until a learner has it; `false` when a stop request comes first.
///
/// Two moments need the wait: no learner subscribes (it died, its replacement is
/// starting), or a learner subscribes but has not connected to this worker yet (a new
/// worker, a new learner): iceoryx2 then queues a few samples for it and drops the rest
/// (`send` reaches 0 receivers), so a dropped episode is sent again.
fn deliver_episode(
    node: &RunNode,
    channel: &Channel<f64, EpisodeHeader>,
    episodes: &Sender<f64, EpisodeHeader>,
    episode: &Episode,
    ticket: Ticket,
    options: &WorkerOptions,
) -> Result<bool, WorkerError> {
    loop {
        if channel.receivers() > 0 {
            match publish_episode(episodes, episode, ticket, options) {
                Ok(0) => {}
                Ok(_) => return Ok(true),
                // A stop request cut short the wait for room at the learner.
                Err(_) if run::stop_requested(node) => return Ok(false),
                Err(err) => return Err(err),
            }
        }
        if run::stop_requested(node) {
            return Ok(false);
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// Block until the first snapshot arrives and decodes (`None` when a stop request comes
/// first), saying hello every [`BLOCK`] meanwhile.
fn wait_for_snapshot<L: Learner>(
    node: &RunNode,
    snapshots: &Receiver<u8, SnapshotHeader>,
    reporter: &mut Reporter<'_>,
    options: &WorkerOptions,
) -> Result<Option<Policy<L::Snapshot>>, WorkerError> {
    loop {
        if let Some(policy) =
            newest_snapshot(snapshots, options)?.and_then(|p| p.decode::<L>(options.shapes()))
        {
            return Ok(Some(policy));
        }
        snapshots.wait(Duration::ZERO, BLOCK)?;
        reporter.report(&WorkerStats::default(), 0, Standing::default(), false)?;
        if run::stop_requested(node) {
            return Ok(None);
        }
    }
}

/// The newest snapshot sample waiting in the buffer, if any, with its lengths checked
/// (one whose lengths disagree with its header is refused); not decoded. The buffer holds
/// one sample (only the latest matters, `snapshot_sizing`), so a drain copies one or two.
fn newest_snapshot(
    snapshots: &Receiver<u8, SnapshotHeader>,
    options: &WorkerOptions,
) -> Result<Option<Pending>, WorkerError> {
    let mut newest = None;
    while let Some(arrival) = snapshots.receive()? {
        match arrival {
            Ok(sample) => {
                let header = *sample.header();
                match split_snapshot_sample(&header, sample.items()) {
                    Some((bytes, shares)) => {
                        newest = Some(Pending {
                            header,
                            bytes: bytes.to_vec(),
                            allotment: split_allotment(shares, options),
                        })
                    }
                    None => eprintln!(
                        "worker: refused snapshot version {}: {} bytes, its header says {} and \
                         {} shares",
                        header.version,
                        sample.items().len(),
                        header.len,
                        header.shares
                    ),
                }
            }
            Err(refused) => eprintln!(
                "worker: refused snapshot version {}: {}",
                refused.header.version, refused.reason
            ),
        }
    }
    Ok(newest)
}

/// Give every waiting episode that may start now an actor built from the current policy
/// (under an allotment, no more than this worker's share, and then its share of the
/// batch ahead; `serving` counts them).
fn start_episodes<L: Learner>(
    slots: &mut [Slot<L::Actor>],
    policy: &Policy<L::Snapshot>,
    serving: &mut Serving,
    options: &WorkerOptions,
) -> Result<(), WorkerError> {
    // Most turns start nothing: look before gathering the waiting slots.
    if next_ticket(policy, serving, options).is_none()
        || !slots.iter().any(|s| matches!(s, Slot::Waiting(_)))
    {
        return Ok(());
    }
    // Lowest index first: a share is then the worker's next episodes in the order the
    // simulator numbered them, the ones the schedule gives the version, however many
    // environments finished in whatever order (docs/design.md §3.2).
    let mut waiting: Vec<(u64, usize)> = slots
        .iter()
        .enumerate()
        .filter_map(|(at, slot)| match slot {
            Slot::Waiting(episode) => Some((episode.index, at)),
            _ => None,
        })
        .collect();
    waiting.sort_unstable();
    for (_, at) in waiting {
        let slot = &mut slots[at];
        let Slot::Waiting(episode) = slot else {
            continue;
        };
        if let Some(schedule) = options.schedule {
            let wanted = schedule
                .slot(schedule.global(options.worker, episode.index))
                .policy_version;
            if policy.version > wanted {
                return Err(WorkerError::ScheduleBroken {
                    index: episode.index,
                    wanted,
                    got: policy.version,
                });
            }
            if policy.version < wanted {
                continue;
            }
        }
        let Some(ticket) = next_ticket(policy, serving, options) else {
            break;
        };
        if ticket.batch == policy.version {
            serving.started += 1;
        } else {
            serving.started_ahead += 1;
        }
        let mut episode = std::mem::replace(episode, placeholder());
        episode.policy_version = policy.version;
        let state = episode.state(0).to_vec();
        let act_rng = seeding::rng(options.seed, Stream::Act, options.worker, episode.index);
        let actor = L::actor(&policy.snapshot, ActMode::Explore);
        *slot = Slot::Running(Running {
            episode,
            actor,
            act_rng,
            state,
            action: vec![0.0; options.action_dim],
            ticket,
        });
    }
    Ok(())
}

/// The ticket of the next episode this worker may start with `policy`: the next slot of
/// its share, or once that is all started, of its share of the batch ahead; `None` when
/// it may start none. Without an allotment, every episode may start (the ticket is 0s).
fn next_ticket<S>(
    policy: &Policy<S>,
    serving: &Serving,
    options: &WorkerOptions,
) -> Option<Ticket> {
    let ticket = |batch, slot| Ticket {
        epoch: policy.epoch,
        batch,
        incarnation: options.incarnation,
        slot,
    };
    let Some(share) = policy.share(options) else {
        return Some(ticket(policy.version, serving.started));
    };
    if serving.started < share.episodes {
        return Some(ticket(policy.version, serving.started));
    }
    let ahead = policy.share_ahead(options)?;
    (serving.started_ahead < ahead.episodes)
        .then(|| ticket(policy.version + 1, serving.started_ahead))
}

/// Choose the actions of all running episodes and send them as one request (the others
/// hold).
fn send_request<A: Actor>(
    requests: &Sender<f64, SimHeader>,
    slots: &mut [Slot<A>],
    options: &WorkerOptions,
    sequence: u64,
) -> Result<(), WorkerError> {
    let layout = options.layout();
    let header = layout.header(options.run.0, sequence);
    requests.send_slice(layout.request_values(), header, |values| {
        for (slot, mut command) in slots.iter_mut().zip(layout.commands_mut(values)) {
            if let Slot::Running(running) = slot {
                let action = &mut running.action;
                running
                    .actor
                    .act(&running.state, &mut running.act_rng, action);
                command.step().copy_from_slice(action);
            }
        }
        Ok::<_, WireError>(())
    })?;
    Ok(())
}

/// Block until the simulator's response arrives (`None` on a stop request).
fn wait_for_response(
    node: &RunNode,
    responses: &Receiver<f64, SimHeader>,
    spin: Duration,
) -> Result<Option<Received<f64, SimHeader>>, WorkerError> {
    loop {
        match responses.receive()? {
            Some(Ok(response)) => return Ok(Some(response)),
            Some(Err(refused)) => eprintln!(
                "worker: refused response {}: {}",
                refused.header.sequence, refused.reason
            ),
            None => {
                responses.wait(spin, BLOCK)?;
                if !responses.has_samples()? && run::stop_requested(node) {
                    return Ok(None);
                }
            }
        }
    }
}

/// Fold one environment's report into its slot; return the episode, with its ticket, if
/// it just ended.
fn fold_report<A: Actor>(
    slot: &mut Slot<A>,
    report: Report<'_>,
    options: &WorkerOptions,
    env: usize,
) -> Result<Option<(Episode, Ticket)>, WorkerError> {
    let mut finished = None;
    match slot {
        Slot::Running(running) => {
            if !report.stepped() {
                return Err(WorkerError::Desynchronised(env));
            }
            let outcome = StepOutcome {
                reward: report.reward(),
                terminated: report.terminated(),
                truncated: report.truncated(),
            };
            let next = report.state();
            // A non-finite number from the simulator must not reach the actor's model
            // (its actions would turn non-finite too); the episode still carries it, so
            // the learner refuses and counts the whole episode.
            let finite = outcome.reward.is_finite() && next.iter().all(|v| v.is_finite());
            if finite {
                running
                    .actor
                    .observe(&running.state, &running.action, &outcome, next);
            }
            running.episode.push(&running.action, outcome.reward, next);
            running.state.copy_from_slice(next);
            if outcome.done() {
                running.episode.terminated = outcome.terminated;
                let done = std::mem::replace(&mut running.episode, placeholder());
                finished = Some((done, running.ticket));
                *slot = Slot::Idle;
            }
        }
        _ if report.stepped() => return Err(WorkerError::Desynchronised(env)),
        _ => {}
    }
    if let Some((index, start)) = report.started() {
        *slot = Slot::Waiting(Episode::new(
            options.worker,
            index,
            0,
            start,
            options.action_dim,
        ));
    }
    Ok(finished)
}

/// What stands in a slot for a moment while its episode is moved out.
fn placeholder() -> Episode {
    Episode::new(0, 0, 0, &[], 0)
}

/// Publish a complete episode as one sample, written in place; returns the number of
/// subscribers it reached.
fn publish_episode(
    episodes: &Sender<f64, EpisodeHeader>,
    episode: &Episode,
    ticket: Ticket,
    options: &WorkerOptions,
) -> Result<usize, WorkerError> {
    let header = episode_header(episode, options.run.0, options.seed).with_ticket(ticket);
    let reached = episodes.send_slice(layout_of(episode).values(), header, |values| {
        write_episode(episode, values);
        Ok::<_, WireError>(())
    })?;
    Ok(reached)
}

/// The worker's report line, and the standing it reported last.
struct Reporter<'a> {
    reports: &'a Sender<WorkerReport, ReportHeader>,
    options: &'a WorkerOptions,
    said: Standing,
}

impl Reporter<'_> {
    fn report(
        &mut self,
        stats: &WorkerStats,
        in_flight: u64,
        standing: Standing,
        closing: bool,
    ) -> Result<(), WorkerError> {
        let options = self.options;
        let report = WorkerReport {
            worker: options.worker,
            closing: u8::from(closing),
            published: stats.published,
            env_steps: stats.env_steps,
            discarded: stats.discarded,
            in_flight,
            incarnation: options.incarnation,
            allotment_epoch: standing.epoch,
            allotment_version: standing.version,
            share: standing.share.episodes,
            share_revision: standing.share.revision,
            started: standing.started,
            running: standing.running,
        };
        let header = ReportHeader {
            run_id: options.run.0,
        };
        self.reports.send_copy(header, &[report])?;
        self.said = standing;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngCore, SeedableRng};

    /// A transition an actor saw: state, action, reward, next state.
    type Seen = (Vec<f64>, Vec<f64>, f64, Vec<f64>);

    /// An actor that remembers what it observed.
    #[derive(Default)]
    struct Recorder {
        observed: Vec<Seen>,
    }

    impl Actor for Recorder {
        fn act(&mut self, _state: &[f64], _rng: &mut dyn RngCore, action: &mut [f64]) {
            action.fill(1.0);
        }

        fn observe(&mut self, state: &[f64], action: &[f64], outcome: &StepOutcome, next: &[f64]) {
            self.observed.push((
                state.to_vec(),
                action.to_vec(),
                outcome.reward,
                next.to_vec(),
            ));
        }
    }

    fn options() -> WorkerOptions {
        WorkerOptions {
            run: RunId(7),
            worker: 3,
            incarnation: 0,
            envs: 1,
            state_dim: 2,
            action_dim: 2,
            max_episode_steps: 10,
            seed: 1,
            schedule: None,
            spin: Duration::ZERO,
            policy_lag: false,
        }
    }

    fn running(start: [f64; 2], action: [f64; 2]) -> Slot<Recorder> {
        Slot::Running(Running {
            episode: Episode::new(3, 5, 2, &start, 2),
            actor: Recorder::default(),
            act_rng: StdRng::seed_from_u64(0),
            state: start.to_vec(),
            action: action.to_vec(),
            ticket: Ticket::default(),
        })
    }

    /// One environment's report, as the simulator writes it.
    fn report(write: impl FnOnce(&mut gprl_wire::layout::ReportMut<'_>)) -> Vec<f64> {
        let layout = options().layout();
        let mut values = vec![0.0; layout.response_values()];
        write(&mut layout.reports_mut(&mut values).next().expect("one"));
        values
    }

    fn view(values: &[f64]) -> Report<'_> {
        options().layout().reports(values).next().expect("one")
    }

    fn stepped(state: [f64; 2], reward: f64) -> Vec<f64> {
        report(|r| {
            r.stepped(reward, false, false);
            r.state(&state);
        })
    }

    #[test]
    fn a_step_is_observed_and_pushed_and_the_episode_goes_on() {
        let mut slot = running([0.1, 0.2], [2.0, -2.0]);
        let values = stepped([0.3, 0.4], -1.0);
        let finished = fold_report(&mut slot, view(&values), &options(), 0).expect("in step");
        assert!(finished.is_none());
        let Slot::Running(running) = &slot else {
            panic!("still running")
        };
        assert_eq!(running.state, vec![0.3, 0.4]);
        assert_eq!(running.episode.len(), 1);
        assert_eq!(running.episode.action(0), &[2.0, -2.0]);
        assert_eq!(running.episode.state(1), &[0.3, 0.4]);
        assert_eq!(
            running.actor.observed,
            vec![(vec![0.1, 0.2], vec![2.0, -2.0], -1.0, vec![0.3, 0.4])]
        );
    }

    #[test]
    fn an_ending_step_hands_out_the_episode_and_a_started_one_waits_for_its_policy() {
        let mut slot = running([0.1, 0.2], [0.0, 0.0]);
        let values = report(|r| {
            r.stepped(-1.0, true, false);
            r.state(&[0.5, 0.01]);
            r.started(9, &[-0.5, 0.0]);
        });
        let (finished, _) = fold_report(&mut slot, view(&values), &options(), 0)
            .expect("in step")
            .expect("the episode ended");
        assert!(finished.terminated);
        assert_eq!((finished.worker, finished.index), (3, 5));
        assert_eq!(finished.total_return(), -1.0);
        let Slot::Waiting(next) = &slot else {
            panic!("the next episode waits")
        };
        assert_eq!((next.worker, next.index, next.len()), (3, 9, 0));
        assert_eq!((next.state_dim, next.action_dim), (2, 2));
        assert_eq!(next.state(0), &[-0.5, 0.0]);
    }

    #[test]
    fn a_non_finite_step_is_carried_to_the_learner_but_not_observed() {
        let mut slot = running([0.1, 0.2], [1.0, 1.0]);
        let values = stepped([0.3, 0.4], f64::NAN);
        fold_report(&mut slot, view(&values), &options(), 0).expect("in step");
        let Slot::Running(running) = &slot else {
            panic!("still running")
        };
        assert!(running.actor.observed.is_empty());
        assert!(running.episode.rewards[0].is_nan());
    }

    #[test]
    fn a_simulator_out_of_step_with_the_worker_is_an_error() {
        let mut idle: Slot<Recorder> = Slot::Idle;
        let values = stepped([0.0, 0.0], 0.0);
        assert!(matches!(
            fold_report(&mut idle, view(&values), &options(), 4),
            Err(WorkerError::Desynchronised(4))
        ));
        let mut slot = running([0.1, 0.2], [1.0, 1.0]);
        let held = report(|r| r.state(&[0.1, 0.2]));
        assert!(matches!(
            fold_report(&mut slot, view(&held), &options(), 1),
            Err(WorkerError::Desynchronised(1))
        ));
    }

    fn policy(epoch: u64, version: u64, shares: Vec<Share>) -> Policy<()> {
        Policy {
            version,
            snapshot: (),
            epoch,
            shares,
            ahead: Vec::new(),
        }
    }

    #[test]
    fn a_share_is_this_incarnations_and_a_republished_allotment_keeps_the_count() {
        let mine = options(); // worker 3, incarnation 0
        let shares = |incarnation| {
            let mut shares = vec![Share::default(); 4];
            shares[3] = Share {
                incarnation,
                episodes: 2,
                revision: 0,
            };
            shares
        };
        let episodes = |policy: Policy<()>| policy.share(&mine).map(|s| s.episodes);
        assert_eq!(
            episodes(policy(1, 0, vec![])),
            None,
            "no allotment: no limit"
        );
        assert_eq!(episodes(policy(1, 0, shares(0))), Some(2));
        assert_eq!(episodes(policy(1, 0, shares(1))), Some(0), "a successor's");
        assert_eq!(episodes(policy(1, 0, shares(0)[..2].to_vec())), Some(0));

        let mut serving = Serving::default();
        serving.follow(&policy(1, 5, shares(0)));
        serving.started = 2;
        // The same allotment published again (another worker's share moved): go on.
        serving.follow(&policy(1, 5, shares(0)));
        assert_eq!(serving.started, 2);
        // A new version, or a restarted learner's same version: a new share.
        serving.follow(&policy(1, 6, shares(0)));
        assert_eq!(serving.started, 0);
        serving.started = 1;
        serving.follow(&policy(2, 6, shares(0)));
        assert_eq!(serving.started, 0);
    }
}
