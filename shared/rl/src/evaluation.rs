//! Greedy evaluation that any learner can be put through.

use crate::algorithm::{ActMode, Learner};
use crate::env::Environment;
use crate::rollout::{run_episode, Provenance};
use crate::seeding::{self, Stream};

/// Seed of the evaluation start states: fixed, so every run is judged on the same starts.
pub const EVALUATION_SEED: u64 = 0x5EED_E7A1;

/// The greedy policy's results over a fixed set of start states.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Evaluation {
    pub mean_return: f64,
    /// Mean episode length (a capped episode counts its cap).
    pub mean_steps: f64,
    /// Fraction of episodes that ended in a terminal state.
    pub terminated_fraction: f64,
}

/// Run the learner's greedy policy for `episodes` episodes in `env` (whose step limit is
/// the evaluation cap), from start states drawn from [`EVALUATION_SEED`].
pub fn evaluate<L: Learner>(learner: &L, env: &mut dyn Environment, episodes: usize) -> Evaluation {
    let snapshot = learner.snapshot();
    let (mut total_return, mut total_steps, mut terminated) = (0.0, 0usize, 0usize);
    for index in 0..episodes as u64 {
        let mut actor = L::actor(&snapshot, ActMode::Greedy);
        let mut reset_rng = seeding::rng(EVALUATION_SEED, Stream::Evaluation, 0, index);
        let mut act_rng = seeding::rng(EVALUATION_SEED, Stream::Act, 0, index);
        let provenance = Provenance {
            worker: 0,
            index,
            policy_version: 0,
        };
        let episode = run_episode(env, &mut actor, &mut reset_rng, &mut act_rng, provenance);
        total_return += episode.total_return();
        total_steps += episode.len();
        terminated += usize::from(episode.terminated);
    }
    let n = episodes.max(1) as f64;
    Evaluation {
        mean_return: total_return / n,
        mean_steps: total_steps as f64 / n,
        terminated_fraction: terminated as f64 / n,
    }
}
