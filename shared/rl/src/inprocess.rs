//! The whole learning loop in one process: actors and learner wired by function calls,
//! following the same [`Schedule`] as a deterministic multi-process run, driven by the
//! same [`driver`] as the learner service.

use crate::algorithm::{ActMode, Algorithm, LearnError, Learner};
use crate::driver::{self, Cadence, Ended, Target, Transport, UpdateStats};
use crate::env::{EnvError, Environment};
use crate::episode::Episode;
use crate::evaluation::Evaluation;
use crate::rollout::run_seeded_episode;
use crate::schedule::Schedule;
use crate::seeding::Stream;

/// The episodes of the in-process loop: every update's batch collected in this process, by
/// the workers' environments, with actors of the latest published snapshot, in the
/// [`Schedule`]'s slots.
pub struct Rollouts<'a, L: Learner> {
    envs: &'a mut [Box<dyn Environment>],
    seed: u64,
    schedule: Schedule,
    /// The latest published snapshot and its version.
    snapshot: Option<(u64, L::Snapshot)>,
    /// What the actor of the last batch's first episode learned, when that actor was built
    /// from the snapshot of the version the learner is at when it learns the batch.
    learned: Option<L::Snapshot>,
}

impl<'a, L: Learner> Rollouts<'a, L> {
    /// `envs` holds one environment per worker of the layout (`envs.len()` is the worker
    /// count).
    pub fn new(
        envs: &'a mut [Box<dyn Environment>],
        seed: u64,
        episodes_per_update: usize,
    ) -> Self {
        let workers = u32::try_from(envs.len()).expect("worker count fits u32");
        Self {
            envs,
            seed,
            schedule: Schedule::new(workers, episodes_per_update),
            snapshot: None,
            learned: None,
        }
    }

    /// The policy the next batches are collected with; `version` is the number of updates
    /// it reflects.
    pub fn publish(&mut self, version: u64, snapshot: L::Snapshot) {
        self.snapshot = Some((version, snapshot));
    }

    /// The batch of update `update`, collected with the latest published snapshot.
    pub fn batch(&mut self, update: u64) -> Result<Vec<Episode>, EnvError> {
        let (version, snapshot) = self
            .snapshot
            .as_ref()
            .expect("the driver publishes a snapshot before it asks for a batch");
        // The learner learns this batch at version `update`: only an actor built from that
        // version's snapshot started from exactly the learner's model, and only the first
        // episode's (the learner has learned the first when it comes to the second).
        let adoptable = *version == update;
        self.learned = None;
        let mut episodes = Vec::new();
        for (n, slot) in self.schedule.update(update).enumerate() {
            let mut actor = L::actor(snapshot, ActMode::Explore);
            let env = self.envs[slot.worker as usize].as_mut();
            episodes.push(run_seeded_episode(
                env,
                &mut actor,
                self.seed,
                Stream::Reset,
                slot,
            )?);
            if n == 0 && adoptable {
                self.learned = L::into_learned(actor);
            }
        }
        Ok(episodes)
    }

    /// What the first episode of the last batch's actor learned, for the learner to adopt
    /// ([`Learner::learn_adopting`]).
    pub fn take_learned(&mut self) -> Option<L::Snapshot> {
        self.learned.take()
    }
}

/// Train `learner` (built from `config`) in this process. `envs` holds one environment
/// per worker of the layout (`envs.len()` is the worker count); `on_update` sees the
/// learner after every update.
pub fn train<A: Algorithm>(
    learner: &mut A,
    config: &A::Config,
    envs: &mut [Box<dyn Environment>],
    seed: u64,
    target: Target,
    on_update: impl FnMut(&A, &UpdateStats),
) -> Result<UpdateStats, LearnError> {
    train_from(learner, config, envs, seed, target, None, on_update)
}

/// [`train`], continuing after the update that `resumed` reports (a checkpointed learner
/// with its counters): the schedule and the random streams pick up exactly where they
/// were, so a resumed run learns what an uninterrupted one learns. Nothing is evaluated or
/// checkpointed: `gprl run` adds that (see [`crate::driver`]).
pub fn train_from<A: Algorithm>(
    learner: &mut A,
    config: &A::Config,
    envs: &mut [Box<dyn Environment>],
    seed: u64,
    target: Target,
    resumed: Option<UpdateStats>,
    on_update: impl FnMut(&A, &UpdateStats),
) -> Result<UpdateStats, LearnError> {
    let cadence = Cadence {
        seed,
        target,
        evaluate_every: 0,
        checkpoint_every: 0,
    };
    let mut transport = Watched {
        rollouts: Rollouts::new(envs, seed, A::batching(config).episodes_per_update),
        on_update,
    };
    match driver::drive(learner, &mut transport, &cadence, None, resumed)? {
        Ended::Reached(stats) => Ok(stats),
        Ended::Stopped(_) => unreachable!("in-process rollouts never stop a run"),
    }
}

/// [`Rollouts`] with a look at every update.
struct Watched<'a, L: Learner, F> {
    rollouts: Rollouts<'a, L>,
    on_update: F,
}

impl<L: Learner, F: FnMut(&L, &UpdateStats)> Transport<L> for Watched<'_, L, F> {
    type Error = LearnError;

    fn publish(&mut self, version: u64, snapshot: L::Snapshot) -> Result<(), LearnError> {
        self.rollouts.publish(version, snapshot);
        Ok(())
    }

    fn next_batch(&mut self, update: u64) -> Result<Option<Vec<Episode>>, LearnError> {
        Ok(Some(self.rollouts.batch(update)?))
    }

    fn take_learned(&mut self) -> Option<L::Snapshot> {
        self.rollouts.take_learned()
    }

    fn updated(
        &mut self,
        learner: &L,
        stats: &UpdateStats,
        _evaluation: Option<&Evaluation>,
    ) -> Result<(), LearnError> {
        (self.on_update)(learner, stats);
        Ok(())
    }

    fn checkpoint(&mut self, _learner: &L, _stats: &UpdateStats) -> Result<(), LearnError> {
        Ok(())
    }

    fn finished(
        &mut self,
        _learner: &L,
        _stats: &UpdateStats,
        _evaluation: Option<&Evaluation>,
    ) -> Result<(), LearnError> {
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algorithms::tabular_q::{self, TabularQ};
    use crate::envs::mountain_car::{self, MountainCar};

    fn envs(workers: usize) -> Vec<Box<dyn Environment>> {
        (0..workers)
            .map(|_| {
                Box::new(MountainCar::new(&mountain_car::Config::default())) as Box<dyn Environment>
            })
            .collect()
    }

    fn learner() -> TabularQ {
        TabularQ::new(&tabular_q::Config::default(), envs(1)[0].as_ref()).expect("default config")
    }

    #[test]
    fn a_resumed_run_learns_what_an_uninterrupted_one_learns() {
        let mut whole = learner();
        let end = train(
            &mut whole,
            &tabular_q::Config::default(),
            &mut envs(2),
            7,
            Target::Updates(6),
            |_, _| {},
        )
        .expect("train");

        let mut first = learner();
        let middle = train(
            &mut first,
            &tabular_q::Config::default(),
            &mut envs(2),
            7,
            Target::Updates(3),
            |_, _| {},
        )
        .expect("train");
        let mut resumed = first.clone();
        let mut seen = Vec::new();
        let resumed_end = train_from(
            &mut resumed,
            &tabular_q::Config::default(),
            &mut envs(2),
            7,
            Target::Updates(6),
            Some(middle),
            |_, s| seen.push(s.updates),
        )
        .expect("resume");

        assert_eq!(seen, vec![4, 5, 6]);
        assert_eq!(resumed_end, end);
        assert_eq!(resumed.parameters(), whole.parameters());
        assert_ne!(
            first.parameters(),
            whole.parameters(),
            "the second half must have learned something"
        );
    }
}
