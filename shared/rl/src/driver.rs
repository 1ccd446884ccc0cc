//! The learning cadence, written once for every loop that trains a learner: learn on a
//! batch, publish the new snapshot, evaluate the greedy policy every
//! [`Cadence::evaluate_every`] updates, checkpoint every [`Cadence::checkpoint_every`],
//! and stop at the target.
//!
//! Where the episodes come from and where snapshots, reports and checkpoints go is the
//! [`Transport`]'s business: the in-process loop ([`crate::inprocess`]) collects the batch
//! by function calls, the learner service receives it over shared memory. Both run this
//! driver, so both learn the same from the same episodes.

use serde::{Deserialize, Serialize};

use crate::algorithm::{LearnError, Learner};
use crate::env::EnvError;
use crate::episode::Episode;
use crate::evaluation::{Evaluation, Evaluator};
use crate::seeding::{self, Stream};

/// When a run stops.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Target {
    /// After this many updates (gradient steps; episodes for Q-learning).
    Updates(u64),
    /// After the update that brings the episode count to at least this many.
    Episodes(u64),
}

/// What the driver reports after every update: also the counters a resumed run continues.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct UpdateStats {
    /// Updates done so far (1 after the first).
    pub updates: u64,
    /// Episodes consumed so far.
    pub episodes: u64,
    /// Environment steps in those episodes.
    pub env_steps: u64,
    /// Mean undiscounted return of this update's episodes.
    pub mean_return: f64,
    /// Mean length of this update's episodes.
    pub mean_steps: f64,
    pub basis_size: usize,
    /// The oldest and the newest policy version among this update's episodes: an
    /// on-policy update learns from one version (the one before it), an off-policy one
    /// from any. Not kept in checkpoints (`None` for counters restored from one).
    #[serde(skip)]
    pub policy_versions: Option<PolicyVersions>,
}

/// The range of policy versions an update's episodes were collected with.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PolicyVersions {
    pub oldest: u64,
    pub newest: u64,
}

impl PolicyVersions {
    /// The range of `batch`'s versions (`None` for an empty batch).
    pub fn of(batch: &[Episode]) -> Option<Self> {
        let versions = batch.iter().map(|episode| episode.policy_version);
        Some(Self {
            oldest: versions.clone().min()?,
            newest: versions.max()?,
        })
    }
}

impl UpdateStats {
    /// The counters before the first update.
    pub fn none(basis_size: usize) -> Self {
        Self {
            updates: 0,
            episodes: 0,
            env_steps: 0,
            mean_return: 0.0,
            mean_steps: 0.0,
            basis_size,
            policy_versions: None,
        }
    }

    /// Fold one update's episodes into the running totals.
    pub fn after(previous: Option<&UpdateStats>, batch: &[Episode], basis_size: usize) -> Self {
        let n = batch.len().max(1) as f64;
        let steps: usize = batch.iter().map(Episode::len).sum();
        Self {
            updates: previous.map_or(0, |p| p.updates) + 1,
            episodes: previous.map_or(0, |p| p.episodes) + batch.len() as u64,
            env_steps: previous.map_or(0, |p| p.env_steps) + steps as u64,
            mean_return: batch.iter().map(Episode::total_return).sum::<f64>() / n,
            mean_steps: steps as f64 / n,
            basis_size,
            policy_versions: PolicyVersions::of(batch),
        }
    }

    pub fn reached(&self, target: Target) -> bool {
        match target {
            Target::Updates(n) => self.updates >= n,
            Target::Episodes(n) => self.episodes >= n,
        }
    }
}

/// When the driver learns from which stream, evaluates, checkpoints and stops.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Cadence {
    /// The run seed: update `u` learns with the stream `(seed, Learn, 0, u)`.
    pub seed: u64,
    pub target: Target,
    /// Evaluate the greedy policy every this many updates (0: only at the target).
    pub evaluate_every: u64,
    /// Checkpoint every this many updates (0: only on the way out).
    pub checkpoint_every: u64,
}

/// Where a learner's episodes come from and where what it learned goes: the one part in
/// which the in-process loop and the learner service differ.
pub trait Transport<L: Learner> {
    type Error: From<LearnError> + From<EnvError>;

    /// Make `snapshot` the policy the next episodes are collected with; `version` is the
    /// number of updates it reflects.
    fn publish(&mut self, version: u64, snapshot: L::Snapshot) -> Result<(), Self::Error>;

    /// The episodes update `update` (0-based) learns from (the learner's
    /// `episodes_per_update`), in the order to learn them; `None` when the run is stopped
    /// before they came.
    fn next_batch(&mut self, update: u64) -> Result<Option<Vec<Episode>>, Self::Error>;

    /// What the actor of the batch's first episode learned, when it was built from the
    /// snapshot of the version the learner is at ([`Learner::learn_adopting`]); `None` by
    /// default.
    fn take_learned(&mut self) -> Option<L::Snapshot> {
        None
    }

    /// After every update, with the greedy evaluation when one ran.
    fn updated(
        &mut self,
        learner: &L,
        stats: &UpdateStats,
        evaluation: Option<&Evaluation>,
    ) -> Result<(), Self::Error>;

    /// Keep `learner` with its counters, to be continued from.
    fn checkpoint(&mut self, learner: &L, stats: &UpdateStats) -> Result<(), Self::Error>;

    /// The target is reached: `evaluation` is the final policy's (`None` without an
    /// evaluator).
    fn finished(
        &mut self,
        learner: &L,
        stats: &UpdateStats,
        evaluation: Option<&Evaluation>,
    ) -> Result<(), Self::Error>;
}

/// How a drive ended.
#[derive(Clone, Debug, PartialEq)]
pub enum Ended {
    /// The target is reached (possibly already by the checkpoint the learner resumed from).
    Reached(UpdateStats),
    /// The transport stopped the run first; the counters of the last update, if any ran.
    Stopped(Option<UpdateStats>),
}

/// Train `learner` through `transport` until the target or a stop, continuing after the
/// update `resumed` reports (a checkpointed learner with its counters; `None`: a fresh
/// start). Without an `evaluator` nothing is evaluated.
///
/// On the way out, reached or stopped, the learner is checkpointed unless the latest
/// checkpoint already holds its last update.
pub fn drive<L: Learner, T: Transport<L>>(
    learner: &mut L,
    transport: &mut T,
    cadence: &Cadence,
    mut evaluator: Option<&mut Evaluator>,
    resumed: Option<UpdateStats>,
) -> Result<Ended, T::Error> {
    let mut stats = resumed;
    let mut checkpointed = stats.as_ref().map(|s| s.updates);
    // The evaluation of the latest update, when the cadence ran one there.
    let mut latest_evaluation = None;
    let mut update = stats.as_ref().map_or(0, |s| s.updates);
    transport.publish(update, learner.snapshot())?;
    let last = loop {
        if let Some(current) = stats.as_ref().filter(|s| s.reached(cadence.target)) {
            break current.clone();
        }
        let Some(batch) = transport.next_batch(update)? else {
            if let Some(current) = stats.as_ref().filter(|s| checkpointed != Some(s.updates)) {
                transport.checkpoint(learner, current)?;
            }
            return Ok(Ended::Stopped(stats));
        };
        let mut learn_rng = seeding::rng(cadence.seed, Stream::Learn, 0, update);
        match transport.take_learned() {
            Some(learned) => learner.learn_adopting(&batch, learned, &mut learn_rng)?,
            None => learner.learn(&batch, &mut learn_rng)?,
        }
        update += 1;
        transport.publish(update, learner.snapshot())?;
        let current = UpdateStats::after(stats.as_ref(), &batch, learner.basis_size());
        latest_evaluation = evaluator
            .as_deref_mut()
            .filter(|_| every(cadence.evaluate_every, update))
            .map(|evaluator| evaluator.evaluate(learner))
            .transpose()?;
        transport.updated(learner, &current, latest_evaluation.as_ref())?;
        if every(cadence.checkpoint_every, update) {
            transport.checkpoint(learner, &current)?;
            checkpointed = Some(update);
        }
        stats = Some(current);
    };
    let evaluation = match latest_evaluation {
        Some(evaluation) => Some(evaluation),
        None => evaluator
            .map(|evaluator| evaluator.evaluate(learner))
            .transpose()?,
    };
    if checkpointed != Some(last.updates) {
        transport.checkpoint(learner, &last)?;
    }
    transport.finished(learner, &last, evaluation.as_ref())?;
    Ok(Ended::Reached(last))
}

/// Whether a task due every `period` updates (0: never) is due after update `update`.
fn every(period: u64, update: u64) -> bool {
    period > 0 && update % period == 0
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algorithms::tabular_q::{self, TabularQ};
    use crate::env::Environment;
    use crate::envs::mountain_car::{self, MountainCar};
    use crate::inprocess::Rollouts;

    /// What the driver asked of its transport.
    #[derive(Debug, PartialEq)]
    enum Call {
        Publish(u64),
        Updated { updates: u64, evaluated: bool },
        Checkpoint(u64),
        Finished { updates: u64, evaluated: bool },
    }

    /// In-process rollouts that stop the run before update `stop_at` (0-based), logging
    /// every call.
    struct Logged<'a> {
        rollouts: Rollouts<'a, TabularQ>,
        stop_at: u64,
        calls: Vec<Call>,
    }

    impl Transport<TabularQ> for Logged<'_> {
        type Error = LearnError;

        fn publish(&mut self, version: u64, snapshot: tabular_q::Table) -> Result<(), LearnError> {
            self.calls.push(Call::Publish(version));
            self.rollouts.publish(version, snapshot);
            Ok(())
        }

        fn next_batch(&mut self, update: u64) -> Result<Option<Vec<Episode>>, LearnError> {
            Ok((update < self.stop_at)
                .then(|| self.rollouts.batch(update))
                .transpose()?)
        }

        fn updated(
            &mut self,
            _: &TabularQ,
            stats: &UpdateStats,
            evaluation: Option<&Evaluation>,
        ) -> Result<(), LearnError> {
            self.calls.push(Call::Updated {
                updates: stats.updates,
                evaluated: evaluation.is_some(),
            });
            Ok(())
        }

        fn checkpoint(&mut self, _: &TabularQ, stats: &UpdateStats) -> Result<(), LearnError> {
            self.calls.push(Call::Checkpoint(stats.updates));
            Ok(())
        }

        fn finished(
            &mut self,
            _: &TabularQ,
            stats: &UpdateStats,
            evaluation: Option<&Evaluation>,
        ) -> Result<(), LearnError> {
            self.calls.push(Call::Finished {
                updates: stats.updates,
                evaluated: evaluation.is_some(),
            });
            Ok(())
        }
    }

    fn env() -> Box<dyn Environment> {
        Box::new(MountainCar::new(&mountain_car::Config::default()))
    }

    /// Drive a fresh tabular Q-learner to 5 updates, evaluating every 2 and checkpointing
    /// every 3, with a transport that stops before update `stop_at`.
    fn drive_logged(stop_at: u64, resumed: Option<UpdateStats>) -> (Ended, Vec<Call>) {
        let mut learner =
            TabularQ::new(&tabular_q::Config::default(), env().as_ref()).expect("default config");
        let mut envs = vec![env()];
        let mut transport = Logged {
            rollouts: Rollouts::new(&mut envs, 1, 1),
            stop_at,
            calls: Vec::new(),
        };
        let cadence = Cadence {
            seed: 1,
            target: Target::Updates(5),
            evaluate_every: 2,
            checkpoint_every: 3,
        };
        let mut evaluator = Evaluator::new(env(), 1);
        let ended = drive(
            &mut learner,
            &mut transport,
            &cadence,
            Some(&mut evaluator),
            resumed,
        )
        .expect("drive");
        (ended, transport.calls)
    }

    fn updated(updates: u64, evaluated: bool) -> Call {
        Call::Updated { updates, evaluated }
    }

    #[test]
    fn the_cadence_evaluates_checkpoints_and_finishes_on_time() {
        let (ended, calls) = drive_logged(u64::MAX, None);
        assert!(matches!(
            ended,
            Ended::Reached(UpdateStats { updates: 5, .. })
        ));
        use Call::*;
        assert_eq!(
            calls,
            vec![
                Publish(0),
                Publish(1),
                updated(1, false),
                Publish(2),
                updated(2, true),
                Publish(3),
                updated(3, false),
                Checkpoint(3),
                Publish(4),
                updated(4, true),
                Publish(5),
                updated(5, false),
                // The way out: the last update is not checkpointed yet, and the final
                // policy is evaluated because update 5 was not.
                Checkpoint(5),
                Finished {
                    updates: 5,
                    evaluated: true
                },
            ]
        );
    }

    #[test]
    fn a_stopped_run_keeps_its_last_update_once() {
        let (ended, calls) = drive_logged(4, None);
        assert!(matches!(
            ended,
            Ended::Stopped(Some(UpdateStats { updates: 4, .. }))
        ));
        assert_eq!(calls.last(), Some(&Call::Checkpoint(4)));
        assert!(!calls.iter().any(|c| matches!(c, Call::Finished { .. })));

        // Stopped right after a checkpoint: nothing new to keep.
        let (_, calls) = drive_logged(3, None);
        assert_eq!(calls.last(), Some(&Call::Checkpoint(3)));
        assert_eq!(
            calls
                .iter()
                .filter(|c| matches!(c, Call::Checkpoint(_)))
                .count(),
            1
        );

        // Stopped before the first update: nothing to keep at all.
        let (ended, calls) = drive_logged(0, None);
        assert_eq!(ended, Ended::Stopped(None));
        assert_eq!(calls, vec![Call::Publish(0)]);
    }

    #[test]
    fn a_learner_resumed_at_its_target_is_only_evaluated() {
        let (Ended::Reached(at_target), _) = drive_logged(u64::MAX, None) else {
            panic!("the run reaches its target");
        };
        let (ended, calls) = drive_logged(0, Some(at_target.clone()));
        assert_eq!(ended, Ended::Reached(at_target));
        assert_eq!(
            calls,
            vec![
                Call::Publish(5),
                Call::Finished {
                    updates: 5,
                    evaluated: true
                }
            ]
        );
    }
}
