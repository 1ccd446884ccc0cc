//! The plain-data messages that travel through shared memory.
//!
//! Every type is `#[repr(C)]` and [`ZeroCopySend`]: a sample is written once in place by
//! its producer and read in place by its consumers. The types carry explicit type names so
//! every process agrees on them, and they hold only numbers, so they can also be encoded
//! for a network later.

use gprl_rl::allotment::Ticket;
use gprl_rl::driver::{PolicyVersions, UpdateStats};
use gprl_rl::evaluation::Evaluation;
use iceoryx2::prelude::ZeroCopySend;

use crate::ports::{Header, Refusal};

/// The layout version of [`EpisodeHeader`] and its values; bumped when either changes.
/// Format 2: states and actions of any dimension, as a flat slice of `f64`
/// ([`crate::layout::EpisodeLayout`]). Format 3: the header carries the episode's ticket
/// (`epoch`, `incarnation`, `slot`: [`gprl_rl::allotment::Ticket`]). Format 4: the ticket
/// names the batch the episode belongs to (`batch`: one version ahead of the episode's
/// own when it was started ahead, `run.policy_lag = 1`).
pub const EPISODE_FORMAT: u32 = 4;

/// The low bits of an episode's `index` count within one start of a worker slot: the
/// `k`-th start of a slot (a replaced simulator, or the `k`-th host given a joined-host
/// slot) numbers its episodes from `k << EPISODE_RANGE_BITS`, so no index of a worker is
/// used twice (outside deterministic runs, where the schedule numbers them). The launcher
/// and the learner host's bridge, which give the ranges out, and a joined host, which
/// reads its start back from its range, name it here so that they cannot disagree.
pub const EPISODE_RANGE_BITS: u32 = 32;

/// Where the episode indices of a worker slot's `start`-th start (from 0) begin.
pub fn first_episode_of(start: u64) -> u64 {
    start << EPISODE_RANGE_BITS
}

/// Which start of its worker slot (its incarnation) numbers its episodes from
/// `first_episode`.
pub fn incarnation_of(first_episode: u64) -> u64 {
    first_episode >> EPISODE_RANGE_BITS
}

/// What travels in front of an episode's values.
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("gprl::EpisodeHeader")]
#[repr(C)]
pub struct EpisodeHeader {
    /// The layout of header and values ([`EPISODE_FORMAT`]): a process built from other
    /// sources is refused, not misread.
    pub format: u32,
    /// The run the episode belongs to (guards against a stale process of another run).
    pub run_id: u64,
    pub worker: u32,
    /// Components of every state.
    pub state_dim: u32,
    /// Components of every action (1 for a discrete action, its index).
    pub action_dim: u32,
    /// Index among the worker's episodes.
    pub index: u64,
    /// The snapshot version the episode was collected with.
    pub policy_version: u64,
    /// Number of actions taken.
    pub len: u64,
    /// Undiscounted return, as the worker computed it (checked on receipt).
    pub total_return: f64,
    /// The run seed the start state was drawn from, with (worker, index).
    pub env_seed: u64,
    /// 1 when the episode ended in a terminal state, 0 when it was truncated.
    pub terminated: u8,
    /// The ticket ([`gprl_rl::allotment::Ticket`]): the learner incarnation whose
    /// allotment the episode was started under (0 when the run allots nothing: off-policy
    /// or deterministic), …
    pub epoch: u64,
    /// … the version whose batch it belongs to, …
    pub batch: u64,
    /// … the worker incarnation that started it, …
    pub incarnation: u64,
    /// … and its slot within that worker's share of its version.
    pub slot: u32,
}

impl EpisodeHeader {
    /// The episode's ticket.
    pub fn ticket(&self) -> Ticket {
        Ticket {
            epoch: self.epoch,
            batch: self.batch,
            incarnation: self.incarnation,
            slot: self.slot,
        }
    }

    /// This header with `ticket` written into it.
    pub fn with_ticket(self, ticket: Ticket) -> Self {
        Self {
            epoch: ticket.epoch,
            batch: ticket.batch,
            incarnation: ticket.incarnation,
            slot: ticket.slot,
            ..self
        }
    }
}

/// What travels in front of a policy snapshot's bytes.
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("gprl::SnapshotHeader")]
#[repr(C)]
pub struct SnapshotHeader {
    pub run_id: u64,
    /// Number of learner updates the snapshot reflects (0 = initial policy).
    pub version: u64,
    /// Length of the bincode encoding that follows.
    pub len: u64,
    /// The learner incarnation that published it (random per learner process; 0 in a
    /// run that allots nothing).
    pub epoch: u64,
    /// Entries of the allotment that follow the encoding ([`crate::codec::SHARE_BYTES`]
    /// each, one per worker; 0: no allotment, every worker starts episodes at once).
    pub shares: u32,
}

/// In front of a simulator request's commands and a response's reports: the dimensions
/// say how the values that follow are laid out ([`crate::layout::SimLayout`]).
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("gprl::SimHeader")]
#[repr(C)]
pub struct SimHeader {
    pub run_id: u64,
    /// Request number; a response carries the number of the request it answers.
    pub sequence: u64,
    pub state_dim: u32,
    pub action_dim: u32,
}

/// In front of a report.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("gprl::ReportHeader")]
#[repr(C)]
pub struct ReportHeader {
    pub run_id: u64,
}

/// What the learner reports to the launcher after every update, and once more when it stops.
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("gprl::LearnerReport")]
#[repr(C)]
pub struct LearnerReport {
    /// Updates done so far.
    pub updates: u64,
    /// Episodes consumed by updates so far.
    pub episodes: u64,
    /// Environment steps in the consumed episodes.
    pub env_steps: u64,
    /// Mean return and length of this update's episodes.
    pub mean_return: f64,
    pub mean_steps: f64,
    pub basis_size: u64,
    /// Episodes received from all workers (consumed, stale, refused or still queued).
    pub received: u64,
    /// Episodes of an older policy version that an on-policy learner did not use.
    pub stale: u64,
    /// Episodes refused as malformed.
    pub refused: u64,
    /// Episodes whose (worker, index) had already arrived.
    pub duplicates: u64,
    /// Allotted episodes of a replaced worker incarnation's unfinished share, written off
    /// (arrived or not) so its replacement collects the share again.
    pub written_off: u64,
    /// Allotted slots the learner took from a slow worker before it started them and gave
    /// to one whose share was done.
    pub moved: u64,
    /// Seconds since the learner started.
    pub wall_s: f64,
    pub kind: ReportKind,
    /// 1 when the report carries a greedy evaluation of the policy after its update (every
    /// `Finished` report does): the three fields below, an [`Evaluation`].
    pub evaluated: u8,
    pub eval_mean_return: f64,
    pub eval_mean_steps: f64,
    pub eval_terminated_fraction: f64,
    /// 1 when the report's update says which policy versions its episodes had: the two
    /// fields below, a [`PolicyVersions`].
    pub versions_known: u8,
    pub oldest_policy_version: u64,
    pub newest_policy_version: u64,
}

impl LearnerReport {
    /// The counters of the update the report describes.
    pub fn stats(&self) -> UpdateStats {
        UpdateStats {
            updates: self.updates,
            episodes: self.episodes,
            env_steps: self.env_steps,
            mean_return: self.mean_return,
            mean_steps: self.mean_steps,
            basis_size: self.basis_size as usize,
            policy_versions: (self.versions_known != 0).then_some(PolicyVersions {
                oldest: self.oldest_policy_version,
                newest: self.newest_policy_version,
            }),
        }
    }

    /// The greedy evaluation the report carries, if one ran.
    pub fn evaluation(&self) -> Option<Evaluation> {
        (self.evaluated != 0).then_some(Evaluation {
            mean_return: self.eval_mean_return,
            mean_steps: self.eval_mean_steps,
            terminated_fraction: self.eval_terminated_fraction,
        })
    }

    /// Carry `evaluation` (`None`: the report carries none).
    pub fn with_evaluation(mut self, evaluation: Option<&Evaluation>) -> Self {
        if let Some(evaluation) = evaluation {
            self.evaluated = 1;
            self.eval_mean_return = evaluation.mean_return;
            self.eval_mean_steps = evaluation.mean_steps;
            self.eval_terminated_fraction = evaluation.terminated_fraction;
        }
        self
    }
}

/// Which moment a [`LearnerReport`] describes.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("gprl::ReportKind")]
#[repr(C)]
pub enum ReportKind {
    /// After an update.
    #[default]
    Update,
    /// The run's target was reached; the evaluation fields are filled in.
    Finished,
    /// The learner is stopping: the final counts.
    Closing,
}

/// What a worker reports to the launcher: its counts of published and discarded episodes.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("gprl::WorkerReport")]
#[repr(C)]
pub struct WorkerReport {
    pub worker: u32,
    /// 1 in the report a worker sends when it stops.
    pub closing: u8,
    pub published: u64,
    /// Environment steps in the published episodes.
    pub env_steps: u64,
    /// Complete episodes not published because they were collected with a policy version
    /// the learner no longer has (it restarted from an older checkpoint).
    pub discarded: u64,
    /// Episodes started and not finished when the report was sent: what is lost if the
    /// worker pair is replaced now (a simulator fault, a kill).
    pub in_flight: u64,
    /// Which start of the worker this is (0 first, 1 for its first replacement, …): the
    /// learner hears of a replacement from its reports.
    pub incarnation: u64,
    /// Under an allotment (on-policy runs), the one this worker obeys and what it started
    /// with it, so the learner can give a slow worker's unstarted slots to one whose
    /// share is done (`docs/design.md` §3.2): the allotment's learner epoch (0: none, or
    /// not known — the bridge does not carry these fields, so a joined host's workers
    /// neither give nor take slots) and version, …
    pub allotment_epoch: u64,
    pub allotment_version: u64,
    /// … this worker's share in it and that share's revision, …
    pub share: u32,
    pub share_revision: u32,
    /// … the episodes it started with it (at most the share it held then) and how many of
    /// its episodes are running now.
    pub started: u32,
    pub running: u32,
}

impl Header for EpisodeHeader {
    fn run_id(&self) -> u64 {
        self.run_id
    }

    fn format(&self) -> Result<(), Refusal> {
        if self.format == EPISODE_FORMAT {
            Ok(())
        } else {
            Err(Refusal::Format {
                expected: EPISODE_FORMAT,
                got: self.format,
            })
        }
    }
}

impl Header for SnapshotHeader {
    fn run_id(&self) -> u64 {
        self.run_id
    }
}

impl Header for SimHeader {
    fn run_id(&self) -> u64 {
        self.run_id
    }
}

impl Header for ReportHeader {
    fn run_id(&self) -> u64 {
        self.run_id
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_index_of_a_start_reads_back_as_that_start() {
        for start in [0, 1, 2, 1000] {
            let first = first_episode_of(start);
            let last = first + (1 << EPISODE_RANGE_BITS) - 1;
            assert_eq!(incarnation_of(first), start);
            assert_eq!(incarnation_of(last), start);
            assert_eq!(incarnation_of(last + 1), start + 1);
        }
    }
}
