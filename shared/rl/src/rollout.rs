//! Run one episode of an actor in an environment.

use rand::RngCore;

use crate::algorithm::Actor;
use crate::env::{EnvError, Environment};
use crate::episode::Episode;
use crate::schedule::Slot;
use crate::seeding::{self, Stream};

/// Who collects an episode and with which snapshot: recorded in the episode.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Provenance {
    pub worker: u32,
    pub index: u64,
    pub policy_version: u64,
}

impl From<Slot> for Provenance {
    fn from(slot: Slot) -> Self {
        Self {
            worker: slot.worker,
            index: slot.index,
            policy_version: slot.policy_version,
        }
    }
}

/// Reset `env` from `reset_rng`, then let `actor` act (drawing from `act_rng`) until the
/// episode terminates or is truncated by the environment's step limit. An environment
/// that fails loses the episode.
pub fn run_episode(
    env: &mut dyn Environment,
    actor: &mut impl Actor,
    reset_rng: &mut dyn RngCore,
    act_rng: &mut dyn RngCore,
    provenance: Provenance,
) -> Result<Episode, EnvError> {
    env.reset(reset_rng)?;
    let action_dim = env.action_space().dim();
    let mut episode = Episode::new(
        provenance.worker,
        provenance.index,
        provenance.policy_version,
        env.state(),
        action_dim,
    );
    let mut state = env.state().to_vec();
    let mut action = vec![0.0; action_dim];
    loop {
        actor.act(&state, act_rng, &mut action);
        let outcome = env.step(&action)?;
        let next = env.state();
        actor.observe(&state, &action, &outcome, next);
        episode.push(&action, outcome.reward, next);
        state.copy_from_slice(next);
        if outcome.done() {
            episode.terminated = outcome.terminated;
            return Ok(episode);
        }
    }
}

/// Run the episode `slot` of the run seeded `seed`: its start state drawn from the
/// stream `starts` ([`Stream::Reset`] in training, [`Stream::Evaluation`] for the fixed
/// evaluation starts) and its exploration noise from [`Stream::Act`], both keyed by the
/// slot's (worker, index). The episode is therefore the same whichever loop or process
/// runs it; the services draw the same two streams, split between simulator and worker.
pub fn run_seeded_episode(
    env: &mut dyn Environment,
    actor: &mut impl Actor,
    seed: u64,
    starts: Stream,
    slot: Slot,
) -> Result<Episode, EnvError> {
    let mut reset_rng = seeding::rng(seed, starts, slot.worker, slot.index);
    let mut act_rng = seeding::rng(seed, Stream::Act, slot.worker, slot.index);
    run_episode(env, actor, &mut reset_rng, &mut act_rng, slot.into())
}

/// The first `count` episodes of a single worker (worker 0, policy version 0) of the run
/// seeded `seed`, each from [`run_seeded_episode`] with a fresh actor from `new_actor`:
/// how evaluation, benchmarks and studies collect a batch from a fixed policy.
pub fn run_seeded_episodes<A: Actor>(
    env: &mut dyn Environment,
    new_actor: impl FnMut() -> A,
    seed: u64,
    starts: Stream,
    count: u64,
) -> Result<Vec<Episode>, EnvError> {
    seeded_episodes(env, new_actor, seed, starts, count).collect()
}

/// [`run_seeded_episodes`], one episode at a time: each is run when the iterator is
/// advanced, so a caller that only sums them holds one episode at once.
pub fn seeded_episodes<'e, A: Actor>(
    env: &'e mut dyn Environment,
    mut new_actor: impl FnMut() -> A + 'e,
    seed: u64,
    starts: Stream,
    count: u64,
) -> impl Iterator<Item = Result<Episode, EnvError>> + 'e {
    (0..count).map(move |index| {
        let slot = Slot {
            worker: 0,
            index,
            policy_version: 0,
        };
        run_seeded_episode(env, &mut new_actor(), seed, starts, slot)
    })
}
