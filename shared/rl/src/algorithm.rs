//! The split of every learning algorithm into a [`Learner`] (learns from complete
//! episodes, owns the model) and an [`Actor`] (acts from a policy snapshot).
//!
//! The learner publishes snapshots; actors are built from them, anywhere: in the same
//! process (see [`crate::inprocess`]) or in a rollout worker that received the snapshot over
//! shared memory. Both paths run exactly the same code.

use std::fmt::Debug;

use rand::RngCore;
use serde::de::DeserializeOwned;
use serde::Serialize;

use crate::config::ConfigError;
use crate::driver::UpdateStats;
use crate::env::{EnvError, Environment, StepOutcome};
use crate::episode::Episode;

/// How an actor picks its actions.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ActMode {
    /// Training: explore as the algorithm prescribes (ε-greedy, Gaussian noise, …) and
    /// apply the algorithm's online updates to the actor's local model copy.
    Explore,
    /// Evaluation: the greedy / mean action, no exploration, no local updates.
    Greedy,
}

/// The acting half of an algorithm.
pub trait Actor {
    /// Choose the action for `state` and write it into `action` (one slot per component
    /// of the environment's action space).
    fn act(&mut self, state: &[f64], rng: &mut dyn RngCore, action: &mut [f64]);

    /// See the transition that followed the last action. Online algorithms (Q-learning)
    /// update their local copy of the model here, so that the rest of the episode acts on
    /// what was just learned; the learner repeats the same updates when the whole episode
    /// arrives, so its model stays the authority.
    fn observe(&mut self, _state: &[f64], _action: &[f64], _outcome: &StepOutcome, _next: &[f64]) {}
}

/// How a learner wants its episodes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Batching {
    /// Episodes consumed by one update (one gradient step, or 1 for Q-learning).
    pub episodes_per_update: usize,
    /// On-policy learners use only episodes collected with the current snapshot version;
    /// the others count as stale.
    pub on_policy: bool,
}

/// Why an update was refused.
#[derive(Debug, thiserror::Error)]
pub enum LearnError {
    #[error("episode {index} of worker {worker} is malformed or has a non-finite number")]
    MalformedEpisode { worker: u32, index: u64 },
    #[error("the model refused an update: {0}")]
    Model(#[source] Box<dyn std::error::Error + Send + Sync>),
    /// The environment failed while an episode for the update was collected.
    #[error(transparent)]
    Environment(#[from] EnvError),
}

/// The check every [`Learner::learn`] starts with: the whole batch is refused, before
/// anything is learned from it, if one episode is malformed, has a non-finite number, or
/// has another state dimension than `state_dim` (`None`: the learner takes any).
pub fn check_batch(episodes: &[Episode], state_dim: Option<usize>) -> Result<(), LearnError> {
    let fits = |e: &Episode| e.is_well_formed() && state_dim.is_none_or(|dim| dim == e.state_dim);
    match episodes.iter().find(|e| !fits(e)) {
        Some(bad) => Err(LearnError::MalformedEpisode {
            worker: bad.worker,
            index: bad.index,
        }),
        None => Ok(()),
    }
}

/// Why a learner or a snapshot that came from outside (a checkpoint file, another
/// process's shared memory) was refused: which part is wrong and how.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct InvalidState(pub String);

impl InvalidState {
    /// Refuse `what` unless `ok`.
    pub fn unless(ok: bool, what: impl FnOnce() -> String) -> Result<(), InvalidState> {
        if ok {
            Ok(())
        } else {
            Err(InvalidState(what()))
        }
    }

    /// Refuse `name` unless every value is finite.
    pub fn finite(name: &str, values: &[f64]) -> Result<(), InvalidState> {
        match values.iter().position(|v| !v.is_finite()) {
            Some(i) => Err(InvalidState(format!(
                "{name}[{i}] = {} is not finite",
                values[i]
            ))),
            None => Ok(()),
        }
    }

    /// Refuse `name` unless it is `expected` (a shape that must not differ).
    pub fn same<T: PartialEq + Debug>(
        name: &str,
        found: T,
        expected: T,
    ) -> Result<(), InvalidState> {
        Self::unless(found == expected, || {
            format!("{name} is {found:?}, expected {expected:?}")
        })
    }
}

impl From<ConfigError> for InvalidState {
    fn from(err: ConfigError) -> Self {
        InvalidState(err.to_string())
    }
}

/// The environment's shapes as the wire carries them: what an actor will be handed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shapes {
    pub state_dim: usize,
    /// Action slots per step (1 for a Discrete action: its index).
    pub action_dim: usize,
}

/// The learning half of an algorithm: owns the model, consumes complete episodes.
///
/// A learner is plain data as a whole (`Serialize + DeserializeOwned`): the learner
/// service checkpoints it and a restarted learner continues from it. It holds no random
/// state of its own; every update gets its stream from [`crate::seeding`].
pub trait Learner: Serialize + DeserializeOwned {
    /// What an actor needs to act: plain data that can cross a process boundary.
    type Snapshot: Clone + Serialize + DeserializeOwned + Send + 'static;
    type Actor: Actor;

    /// The current policy snapshot.
    fn snapshot(&self) -> Self::Snapshot;

    /// An actor for one episode, built from a snapshot.
    fn actor(snapshot: &Self::Snapshot, mode: ActMode) -> Self::Actor;

    /// One update from [`Algorithm::batching`]'s `episodes_per_update` complete episodes,
    /// in the order given. `rng` is the learner's stream for this update.
    fn learn(&mut self, episodes: &[Episode], rng: &mut dyn RngCore) -> Result<(), LearnError>;

    /// What `actor` learned on its own copy of the model during its episode, as a snapshot
    /// the learner can adopt ([`Learner::learn_adopting`]) instead of repeating that work;
    /// `None` (the default) when the actor learned nothing the learner would repeat.
    fn into_learned(_actor: Self::Actor) -> Option<Self::Snapshot> {
        None
    }

    /// [`Learner::learn`], given `learned`: what the actor of `episodes[0]` learned
    /// ([`Learner::into_learned`]), that actor having been built from exactly this learner's
    /// current snapshot. The learner may take from it what it would otherwise compute
    /// again; what it learns must be bit for bit what `learn` learns (the default ignores
    /// `learned`).
    fn learn_adopting(
        &mut self,
        episodes: &[Episode],
        _learned: Self::Snapshot,
        rng: &mut dyn RngCore,
    ) -> Result<(), LearnError> {
        self.learn(episodes, rng)
    }

    /// How many more `f64` values a snapshot may come to hold than the current one (a
    /// GP's basis filling up to its budget); 0 for snapshots of a fixed size. The wire
    /// sizes the snapshot service from it.
    fn snapshot_growth(&self) -> usize {
        0
    }

    /// Check a snapshot that came from outside (another process's shared memory) before
    /// an actor is built from it, for an environment of `shapes`: its shapes agree with
    /// each other and with the environment's, its values are finite and in range. An actor
    /// built from a snapshot that passes never panics on states and actions of `shapes`.
    fn check_snapshot(snapshot: &Self::Snapshot, shapes: Shapes) -> Result<(), InvalidState>;

    /// Check a learner decoded from a checkpoint before it learns: its shapes and settings
    /// agree with `fresh` (a learner built from the run's configuration for its
    /// environment), its values are finite and in range, its model's own invariants hold,
    /// and its counters agree with the checkpoint's `stats`.
    fn check_restored(&self, fresh: &Self, stats: &UpdateStats) -> Result<(), InvalidState>;

    /// Size of the GP's basis set (0 for learners without a GP).
    fn basis_size(&self) -> usize;

    /// Every learned number, flattened: compared between runs that must learn the same.
    fn parameters(&self) -> Vec<f64>;

    /// The learned value of a state, for algorithms that keep one (the greedy
    /// `max_a Q(s, a)` of a Q-learner, a critic's `V(s)`): what `gprl value-map` draws.
    fn state_value(&self, _state: &[f64]) -> Option<f64> {
        None
    }
}

/// An algorithm as the registry ([`crate::algorithms`]) knows it: its name, its
/// `[algorithm]` table, and the answers the launcher needs before any learner exists.
/// Each algorithm's file implements it once; one line of the registry lists it.
pub trait Algorithm: Learner + Send + 'static {
    /// Its name in `run.algorithm`.
    const NAME: &'static str;
    /// Keys its table once had, each with the key that replaced it: an old name is
    /// refused with the new one.
    const RENAMED_KEYS: &'static [(&'static str, &'static str)] = &[];
    /// Its `[algorithm]` table (serde with `deny_unknown_fields` and `default`).
    type Config: Clone + Debug + PartialEq + Serialize + DeserializeOwned;

    /// Check `config` on its own, before any environment exists; errors name their key
    /// in full (`algorithm.discount`).
    fn validate(config: &Self::Config) -> Result<(), ConfigError>;

    /// A learner for `env` (`config` is validated first).
    fn build(config: &Self::Config, env: &dyn Environment) -> Result<Self, ConfigError>;

    /// How its learners want their episodes under `config`.
    fn batching(config: &Self::Config) -> Batching;

    /// Whether its learners keep a state value ([`Learner::state_value`]) under `config`.
    fn keeps_state_value(_config: &Self::Config) -> bool {
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn episode(index: u64, start: &[f64]) -> Episode {
        let mut episode = Episode::new(0, index, 0, start, 1);
        episode.push(&[1.0], -1.0, start);
        episode
    }

    #[test]
    fn a_batch_with_one_bad_episode_is_refused_whole() {
        let good = [episode(0, &[0.0, 0.0]), episode(1, &[0.5, 0.1])];
        assert!(check_batch(&good, Some(2)).is_ok());
        assert!(check_batch(&good, None).is_ok());
        assert!(matches!(
            check_batch(&good, Some(3)),
            Err(LearnError::MalformedEpisode { index: 0, .. })
        ));
        let mut bad = good.clone();
        bad[1].rewards[0] = f64::NAN;
        assert!(matches!(
            check_batch(&bad, None),
            Err(LearnError::MalformedEpisode { index: 1, .. })
        ));
    }
}
