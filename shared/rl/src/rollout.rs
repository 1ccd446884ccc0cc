//! Run one episode of an actor in an environment.

use rand::RngCore;

use crate::algorithm::Actor;
use crate::env::Environment;
use crate::episode::Episode;

/// Who collects an episode and with which snapshot: recorded in the episode.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Provenance {
    pub worker: u32,
    pub index: u64,
    pub policy_version: u64,
}

/// Reset `env` from `reset_rng`, then let `actor` act (drawing from `act_rng`) until the
/// episode terminates or is truncated by the environment's step limit.
pub fn run_episode(
    env: &mut dyn Environment,
    actor: &mut impl Actor,
    reset_rng: &mut dyn RngCore,
    act_rng: &mut dyn RngCore,
    provenance: Provenance,
) -> Episode {
    env.reset(reset_rng);
    let mut episode = Episode::new(
        provenance.worker,
        provenance.index,
        provenance.policy_version,
        env.state(),
    );
    let mut state = env.state().to_vec();
    loop {
        let action = actor.act(&state, act_rng);
        let outcome = env.step(action);
        let next = env.state();
        actor.observe(&state, action, &outcome, next);
        episode.push(action, outcome.reward, next);
        state.copy_from_slice(next);
        if outcome.done() {
            episode.terminated = outcome.terminated;
            return episode;
        }
    }
}
