//! The learner service: the only owner of the model (the GP and its sparsification, or
//! the policy parameters). It takes complete episodes from all workers and runs the same
//! [`driver`] as the in-process loop (learn, publish a new versioned snapshot, evaluate,
//! checkpoint, stop at the target); this crate is the driver's [`Transport`] over shared
//! memory, in three parts: admit (wait for episodes, sort out refused, duplicate and stale
//! ones, queue the rest), update (hand the driver its batches, publish its snapshots) and
//! report.
//!
//! - It waits for E episodes per update (E = the algorithm's `episodes_per_update`).
//!   Off-policy learners take the first E to arrive, from any workers. On-policy ones
//!   allot the E episodes of each version to the workers as they publish it (`allotted.rs`):
//!   the batch is exactly the episodes started with the version, whatever order they
//!   finish in; an episode outside the allotment is counted as stale. A worker whose
//!   share is done takes over a slower one's unstarted slots (cut first, moved once the
//!   slower one confirms the cut), so a slow share holds a version back less.
//! - In deterministic mode it consumes episodes in the [`Schedule`]'s order, holding
//!   early arrivals back, so it learns exactly what `inprocess::train` learns.
//! - It reports progress to the launcher after every update, a `Finished` report with the
//!   evaluation when the target is reached, and a `Closing` report with its final counts
//!   when it is stopped (it keeps counting arrivals until then, so the launcher can check
//!   that nothing was lost).
//! - It checkpoints every N updates and when it is stopped, atomically (see
//!   `gprl_wire::checkpoint`); a learner started from a checkpoint continues its version
//!   numbering, so a killed learner's replacement picks up where the checkpoint stands.

mod allotted;

use std::collections::{BTreeMap, HashSet, VecDeque};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use allotted::{Allotment, Heard, Progress, TakenOver};
use gprl_rl::algorithm::Batching;
use gprl_rl::allotment::{Share, Ticket};
use gprl_rl::driver::{self, Cadence, Ended, Transport, UpdateStats};
use gprl_rl::evaluation::{Evaluation, Evaluator};
use gprl_rl::schedule::Schedule;
use gprl_rl::{Episode, LearnError, Learner, Shapes};
use gprl_wire::checkpoint::{self, LearnerCheckpoint};
use gprl_wire::codec::{
    allotment_bytes, encode_snapshot, most_shares, read_episode_for, snapshot_capacity,
    snapshot_sample,
};
use gprl_wire::messages::{
    EpisodeHeader, LearnerReport, ReportHeader, ReportKind, SnapshotHeader, WorkerReport,
};
use gprl_wire::ports::Ipc;
use gprl_wire::{run, Channel, Receiver, RunId, RunNode, Sender, ServiceNames, WireError};
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;

/// How the learner is set up.
#[derive(Clone, Debug)]
pub struct LearnerOptions {
    pub run: RunId,
    pub workers: u32,
    /// How the algorithm wants its episodes.
    pub batching: Batching,
    /// When to learn, evaluate, checkpoint and stop: the run's, as in-process.
    pub cadence: Cadence,
    pub deterministic: bool,
    /// On-policy: a worker whose share of a version is done takes over unstarted slots of
    /// a slower one (`docs/design.md` §3.2).
    pub take_over_slots: bool,
    /// On-policy: every snapshot allots the next version's batch too, which workers start
    /// with the policy they hold once their share is started (`run.policy_lag = 1`).
    pub policy_lag: bool,
    /// How long to poll for episodes before sleeping on the event service.
    pub spin: Duration,
    /// The counters of the checkpoint the learner was restored from (`None`: a fresh start).
    pub resumed: Option<ResumedFrom>,
    pub checkpoints: Checkpoints,
    /// The environment's shapes: an episode of others is refused.
    pub shapes: Shapes,
}

/// Where a restored learner stands.
#[derive(Clone, Debug)]
pub struct ResumedFrom {
    pub stats: UpdateStats,
    /// Wall-clock seconds of the run before the checkpoint.
    pub wall_s: f64,
}

/// Where the learner checkpoints (when: [`Cadence::checkpoint_every`], and when stopped).
#[derive(Clone, Debug)]
pub struct Checkpoints {
    pub path: PathBuf,
    /// The run's preset, recorded in each checkpoint.
    pub preset: String,
}

#[derive(Debug, thiserror::Error)]
pub enum LearnerError {
    #[error(transparent)]
    Wire(#[from] WireError),
    #[error("the learner refused an update: {0}")]
    Learn(#[from] LearnError),
    #[error(transparent)]
    Checkpoint(#[from] gprl_wire::checkpoint::CheckpointError),
    /// The evaluation environment failed.
    #[error("evaluation: {0}")]
    Environment(#[from] gprl_rl::EnvError),
}

/// How often the learner looks after its snapshot readers when nothing arrives: a reader
/// that subscribed late gets the latest snapshot on the next look.
const HOUSEKEEPING: Duration = Duration::from_millis(20);

/// How long a learner waits to hear every worker before it allots without the silent
/// ones.
const UNHEARD_GRACE: Duration = Duration::from_secs(5);

/// The counts behind every report.
#[derive(Debug, Default)]
struct Counts {
    received: u64,
    stale: u64,
    refused: u64,
    duplicates: u64,
    written_off: u64,
    moved: u64,
}

/// The (worker, index) of the latest episodes, to catch one arriving twice. Bounded, so a
/// long run's learner does not grow with every episode it ever received: a duplicate would
/// come from a wire fault, moments after the original, not hours later.
#[derive(Default)]
struct RecentEpisodes {
    order: VecDeque<(u32, u64)>,
    set: HashSet<(u32, u64)>,
}

impl RecentEpisodes {
    const CAPACITY: usize = 4096;

    /// Whether this is the first arrival of the episode among the recent ones.
    fn first_arrival(&mut self, worker: u32, index: u64) -> bool {
        if !self.set.insert((worker, index)) {
            return false;
        }
        self.order.push_back((worker, index));
        if self.order.len() > Self::CAPACITY {
            if let Some(oldest) = self.order.pop_front() {
                self.set.remove(&oldest);
            }
        }
        true
    }
}

/// Episodes that arrived and wait to be consumed.
enum Queue {
    /// Any order: the first E usable episodes make an update (E the second field).
    Arrival(VecDeque<Episode>, usize),
    /// Schedule order: keyed by global episode index.
    Scheduled(Schedule, BTreeMap<u64, Episode>),
    /// On-policy: the episodes allotted with the version published last (boxed: two
    /// open batches are large beside the other queues).
    Allotted(Box<Allotment>),
}

impl Queue {
    /// Queue `episode`; an episode the queue has no place for comes back (stale).
    fn push(&mut self, ticket: Ticket, episode: Episode) -> Result<(), Episode> {
        match self {
            Queue::Arrival(queue, _) => queue.push_back(episode),
            Queue::Scheduled(schedule, pending) => {
                pending.insert(schedule.global(episode.worker, episode.index), episode);
            }
            Queue::Allotted(allotment) => return allotment.admit(ticket, episode),
        }
        Ok(())
    }

    /// The batch of update `update`, if all of it is here.
    fn next_batch(&mut self, update: u64) -> Option<Vec<Episode>> {
        match self {
            Queue::Arrival(queue, size) => {
                let size = *size;
                (queue.len() >= size).then(|| queue.drain(..size).collect())
            }
            Queue::Scheduled(schedule, pending) => {
                let globals: Vec<u64> = schedule
                    .update(update)
                    .map(|s| schedule.global(s.worker, s.index))
                    .collect();
                if !globals.iter().all(|g| pending.contains_key(g)) {
                    return None;
                }
                Some(globals.iter().filter_map(|g| pending.remove(g)).collect())
            }
            Queue::Allotted(allotment) => allotment.take_batch(),
        }
    }
}

/// Learn from the workers' episodes until a stop signal (SIGINT, SIGTERM, SIGHUP), with
/// the run's [`Cadence`]; `evaluator` judges the greedy policy, `finished` runs once, when the
/// target is reached (save the parameters).
pub fn learn<L: Learner>(
    learner: &mut L,
    options: LearnerOptions,
    mut evaluator: Evaluator,
    finished: impl FnOnce(&L),
) -> Result<UpdateStats, LearnerError> {
    let started = Instant::now();
    let node = run::node(options.run, "learner")?;
    let names = ServiceNames::new(options.run);
    // Subscribe before the first snapshot goes out: a worker that has a snapshot knows
    // its episodes reach the learner.
    let episodes = Channel::open(&node, names.episodes()?)?.receiver()?;
    let reports = Channel::open(&node, names.learner_reports()?)?.sender(1)?;
    // Before any worker starts: a replacement's first report says it replaced one.
    let worker_reports = Channel::open(&node, names.worker_reports()?)?.receiver()?;
    // Made for the largest snapshot at once, as the launcher sized the service.
    let largest = snapshot_capacity(learner)? + allotment_bytes(most_shares(options.workers));
    let snapshots = Channel::open(&node, names.snapshots()?)?.sender(largest)?;

    let waitset = WaitSetBuilder::new()
        .create::<ipc::Service>()
        .map_err(|e| WireError::ipc("create a waitset", e))?;
    let _arrivals = episodes.attach_to(&waitset)?;
    let _housekeeping = waitset
        .attach_interval(HOUSEKEEPING)
        .map_err(|e| WireError::ipc("attach an interval", e))?;

    let batching = options.batching;
    let queue = if options.deterministic {
        Queue::Scheduled(
            Schedule::new(options.workers, batching.episodes_per_update),
            BTreeMap::new(),
        )
    } else if batching.on_policy {
        // A restarted learner publishes version numbers its predecessor used: the epoch
        // tells their allotments apart. Never 0, the epoch of a run without allotments.
        let epoch = RunId::fresh().0 | 1;
        Queue::Allotted(Box::new(Allotment::new(
            epoch,
            options.workers,
            batching.episodes_per_update,
            options.take_over_slots,
            options.policy_lag,
        )))
    } else {
        Queue::Arrival(VecDeque::new(), batching.episodes_per_update)
    };
    let mut service = Service {
        node: &node,
        episodes: &episodes,
        worker_reports: &worker_reports,
        waitset: &waitset,
        snapshots: &snapshots,
        reports: &reports,
        options: &options,
        started,
        queue,
        snapshot: Vec::new(),
        seen: RecentEpisodes::default(),
        counts: Counts::default(),
        turn: 0,
        version: 0,
        finished: Some(finished),
    };
    let resumed = options.resumed.as_ref().map(|r| r.stats.clone());
    let ended = driver::drive(
        learner,
        &mut service,
        &options.cadence,
        Some(&mut evaluator),
        resumed,
    )?;
    let last = match ended {
        Ended::Reached(last) => {
            // Target reached: arrivals are only counted from now on, until the stop.
            while service.admit()? {}
            Some(last)
        }
        Ended::Stopped(last) => last,
    };
    // Stopped: count what is still in the buffer, then say goodbye with the final counts.
    while let Some(_sample) = episodes.receive()? {
        service.counts.received += 1;
    }
    let last = last.unwrap_or_else(|| UpdateStats::none(learner.basis_size()));
    service.report(&last, ReportKind::Closing, None)?;
    Ok(last)
}

/// What a worker's report says of the allotment it obeys.
fn progress_of(report: &WorkerReport) -> Progress {
    Progress {
        incarnation: report.incarnation,
        epoch: report.allotment_epoch,
        version: report.allotment_version,
        revision: report.share_revision,
        started: report.started,
        running: report.running,
    }
}

/// The learner's ports and what it knows of the episodes that arrived: the driver's
/// [`Transport`] over shared memory.
struct Service<'a, F> {
    node: &'a RunNode,
    episodes: &'a Receiver<f64, EpisodeHeader>,
    worker_reports: &'a Receiver<WorkerReport, ReportHeader>,
    waitset: &'a WaitSet<Ipc>,
    snapshots: &'a Sender<u8, SnapshotHeader>,
    reports: &'a Sender<LearnerReport, ReportHeader>,
    options: &'a LearnerOptions,
    started: Instant,
    queue: Queue,
    /// The encoding of the latest snapshot (published again when its allotment changes).
    snapshot: Vec<u8>,
    seen: RecentEpisodes,
    counts: Counts,
    /// Turns of [`Service::admit`] so far.
    turn: u64,
    /// The version of the latest snapshot published.
    version: u64,
    /// `Some` until the target is reached.
    finished: Option<F>,
}

impl<F> Service<'_, F> {
    /// One turn of waiting for episodes: spin briefly, then sleep on the waitset; admit
    /// whatever arrived. `false` when the learner is asked to stop.
    fn admit(&mut self) -> Result<bool, LearnerError> {
        self.turn += 1;
        if run::stop_requested_every(self.node, self.turn) {
            return Ok(false);
        }
        let episodes = self.episodes;
        // Short yielding spin: under load the next episode is often microseconds away.
        let spin_until = Instant::now() + self.options.spin;
        while !episodes.has_samples()? && Instant::now() < spin_until {
            std::thread::yield_now();
        }
        if !episodes.has_samples()? {
            let outcome = self
                .waitset
                .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, HOUSEKEEPING)
                .map_err(|e| WireError::ipc("wait on the waitset", e))?;
            self.snapshots.update_connections()?;
            // Any handled signal interrupts the wait (a SIGCONT after SIGSTOP too): only a
            // stop request ends the run.
            let interrupted_by_stop =
                outcome == WaitSetRunResult::Interrupt && run::stop_requested(self.node);
            if interrupted_by_stop || outcome == WaitSetRunResult::TerminationRequest {
                return Ok(false);
            }
        }
        episodes.drain_wakeups()?;

        let mut reallotted = false;
        while let Some(arrival) = episodes.receive()? {
            self.counts.received += 1;
            let read = match &arrival {
                Ok(sample) => {
                    read_episode_for(sample.header(), sample.items(), self.options.shapes)
                        .map(|episode| (episode, sample.header().ticket()))
                        .map_err(|reason| (*sample.header(), reason.to_string()))
                }
                Err(refused) => Err((refused.header, refused.reason.to_string())),
            };
            drop(arrival);
            match read {
                Ok((episode, ticket)) => self.sort(episode, ticket),
                Err((header, reason)) => {
                    // The reason goes to the run's stderr: a refused episode is a fault
                    // of a simulator or of the wire, and the user must hear of it.
                    eprintln!(
                        "learner: refused episode {} of worker {}: {reason}",
                        header.index, header.worker
                    );
                    self.counts.refused += 1;
                    // Its slot cannot be filled: the worker collects another.
                    if let (Queue::Allotted(allotment), Some(_)) = (&mut self.queue, &self.finished)
                    {
                        reallotted |= allotment.refused(
                            header.worker,
                            header.policy_version,
                            header.ticket(),
                        );
                    }
                }
            }
        }
        // After the episodes: a replacement reports only once its predecessor is dead, so
        // everything the predecessor sent is counted before its share is written off.
        self.hear_workers(reallotted)?;
        Ok(true)
    }

    /// Read the workers' reports: a worker heard as a new incarnation takes over its
    /// predecessor's unfinished share, and one whose share is done takes over unstarted
    /// slots of a slower one. The allotment is published again when it changed
    /// (`reallotted`: already, for a refused episode's slot).
    fn hear_workers(&mut self, mut reallotted: bool) -> Result<(), LearnerError> {
        while let Some(arrival) = self.worker_reports.receive()? {
            let Ok(sample) = arrival else {
                continue; // another run's: the launcher logs those
            };
            let Some(report) = sample.items().first().copied() else {
                continue;
            };
            // After the target the open allotment is never learned from: nothing to redo.
            if let (Queue::Allotted(allotment), Some(_)) = (&mut self.queue, &self.finished) {
                let replaced = allotment.heard(report.worker, report.incarnation);
                let left = if report.closing != 0 {
                    // Stopped before the target: a worker whose host left the run (the
                    // bridge says so for it), or one whose pair is being replaced. Its
                    // share goes to the others rather than wait for a replacement.
                    allotment.left(report.worker, report.incarnation)
                } else {
                    allotment.progressed(report.worker, progress_of(&report));
                    Heard::Nothing
                };
                for written_off in [replaced, left] {
                    if let Heard::Reallotted(episodes) = written_off {
                        self.counts.written_off += u64::from(episodes);
                        reallotted = true;
                    }
                }
            }
        }
        if let (Queue::Allotted(allotment), Some(_)) = (&mut self.queue, &self.finished) {
            loop {
                match allotment.take_over() {
                    TakenOver::Nothing => break,
                    TakenOver::Cut => {
                        reallotted = true;
                        break;
                    }
                    TakenOver::Moved(slots) => {
                        self.counts.moved += u64::from(slots);
                        reallotted = true;
                    }
                }
            }
        }
        if reallotted {
            if let Queue::Allotted(allotment) = &self.queue {
                let shares = allotment.shares();
                let epoch = allotment.epoch();
                self.send_snapshot(self.version, epoch, &shares)?;
            }
        }
        Ok(())
    }

    fn send_snapshot(&self, version: u64, epoch: u64, shares: &[Share]) -> Result<(), WireError> {
        let header = SnapshotHeader {
            run_id: self.options.run.0,
            version,
            len: self.snapshot.len() as u64,
            epoch,
            shares: shares.len() as u32,
        };
        if shares.is_empty() {
            self.snapshots.send_copy(header, &self.snapshot)?;
        } else {
            self.snapshots
                .send_copy(header, &snapshot_sample(&self.snapshot, shares))?;
        }
        Ok(())
    }

    /// Count a well-formed episode as a duplicate, stale, or after the target, or queue it.
    fn sort(&mut self, episode: Episode, ticket: Ticket) {
        if !self.seen.first_arrival(episode.worker, episode.index) {
            self.counts.duplicates += 1;
        } else if self.finished.is_none() {
            // Target reached: only counted from now on.
        } else if self.queue.push(ticket, episode).is_err() {
            self.counts.stale += 1;
        }
    }

    fn report(
        &self,
        stats: &UpdateStats,
        kind: ReportKind,
        evaluation: Option<&Evaluation>,
    ) -> Result<(), WireError> {
        let counts = &self.counts;
        let report = LearnerReport {
            updates: stats.updates,
            episodes: stats.episodes,
            env_steps: stats.env_steps,
            mean_return: stats.mean_return,
            mean_steps: stats.mean_steps,
            basis_size: stats.basis_size as u64,
            received: counts.received,
            stale: counts.stale,
            refused: counts.refused,
            duplicates: counts.duplicates,
            written_off: counts.written_off,
            moved: counts.moved,
            wall_s: self.started.elapsed().as_secs_f64(),
            kind,
            versions_known: stats.policy_versions.is_some().into(),
            oldest_policy_version: stats.policy_versions.map_or(0, |v| v.oldest),
            newest_policy_version: stats.policy_versions.map_or(0, |v| v.newest),
            ..LearnerReport::default()
        };
        let header = ReportHeader {
            run_id: self.options.run.0,
        };
        self.reports
            .send_copy(header, &[report.with_evaluation(evaluation)])?;
        Ok(())
    }
}

impl<L: Learner, F: FnOnce(&L)> Transport<L> for Service<'_, F> {
    type Error = LearnerError;

    fn publish(&mut self, version: u64, snapshot: L::Snapshot) -> Result<(), LearnerError> {
        self.snapshot = encode_snapshot(&snapshot)?;
        self.version = version;
        // An allotment names each worker's incarnation: hear every worker first (a
        // restarted learner does not know them; the workers report at least every 100 ms
        // while idle, and after every episode). A learner restarted from a checkpoint
        // gives up on one not heard within a grace period: it is gone (a joined host that
        // died while no learner listened), and the others go on without it. A fresh run
        // waits for every worker, joined hosts' too, however long they take to come.
        let waiting_since = Instant::now();
        while matches!(&self.queue, Queue::Allotted(a) if !a.heard_every_worker()) {
            if !self.admit()? {
                return Ok(()); // stopped: next_batch says so
            }
            if let Queue::Allotted(allotment) = &mut self.queue {
                if self.options.resumed.is_some() && waiting_since.elapsed() > UNHEARD_GRACE {
                    let unheard = allotment.depart_unheard();
                    eprintln!(
                        "learner: allotting without worker(s) {unheard:?}: not heard within {} s",
                        UNHEARD_GRACE.as_secs()
                    );
                }
            }
        }
        let (epoch, shares) = match &mut self.queue {
            Queue::Allotted(allotment) => (allotment.epoch(), allotment.open(version)),
            _ => (0, Vec::new()),
        };
        self.send_snapshot(version, epoch, &shares)?;
        Ok(())
    }

    fn next_batch(&mut self, update: u64) -> Result<Option<Vec<Episode>>, LearnerError> {
        loop {
            if let Some(batch) = self.queue.next_batch(update) {
                return Ok(Some(batch));
            }
            if !self.admit()? {
                return Ok(None);
            }
        }
    }

    fn updated(
        &mut self,
        _learner: &L,
        stats: &UpdateStats,
        evaluation: Option<&Evaluation>,
    ) -> Result<(), LearnerError> {
        Ok(self.report(stats, ReportKind::Update, evaluation)?)
    }

    fn checkpoint(&mut self, learner: &L, stats: &UpdateStats) -> Result<(), LearnerError> {
        let earlier_wall_s = self.options.resumed.as_ref().map_or(0.0, |r| r.wall_s);
        let state = LearnerCheckpoint {
            preset: self.options.checkpoints.preset.clone(),
            stats: stats.clone(),
            wall_s: earlier_wall_s + self.started.elapsed().as_secs_f64(),
            learner,
        };
        // A failed checkpoint costs only what a later crash would lose: say so, go on.
        if let Err(err) = checkpoint::save(&self.options.checkpoints.path, &state) {
            eprintln!("learner: could not checkpoint: {err}");
        }
        Ok(())
    }

    fn finished(
        &mut self,
        learner: &L,
        stats: &UpdateStats,
        evaluation: Option<&Evaluation>,
    ) -> Result<(), LearnerError> {
        if let Some(finished) = self.finished.take() {
            finished(learner);
        }
        Ok(self.report(stats, ReportKind::Finished, evaluation)?)
    }
}

#[cfg(test)]
mod tests {
    use super::RecentEpisodes;

    #[test]
    fn a_repeated_episode_is_caught_and_the_memory_of_them_is_bounded() {
        let mut seen = RecentEpisodes::default();
        assert!(seen.first_arrival(0, 7));
        assert!(seen.first_arrival(1, 7));
        assert!(!seen.first_arrival(0, 7));
        for index in 0..3 * RecentEpisodes::CAPACITY as u64 {
            assert!(seen.first_arrival(2, index));
            assert!(!seen.first_arrival(2, index));
        }
        assert_eq!(seen.set.len(), RecentEpisodes::CAPACITY);
        assert_eq!(seen.order.len(), RecentEpisodes::CAPACITY);
    }
}
