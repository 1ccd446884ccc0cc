//! Greedy evaluation that any learner can be put through.

use crate::algorithm::{ActMode, Learner};
use crate::env::{EnvError, Environment};
use crate::rollout::seeded_episodes;
use crate::seeding::Stream;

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
/// the evaluation cap), from start states drawn from [`EVALUATION_SEED`]. The episodes
/// are run and summed one at a time: an evaluation holds one episode, however many it
/// runs.
pub fn evaluate<L: Learner>(
    learner: &L,
    env: &mut dyn Environment,
    episodes: usize,
) -> Result<Evaluation, EnvError> {
    let snapshot = learner.snapshot();
    let (mut total_return, mut total_steps, mut terminated) = (0.0, 0usize, 0usize);
    for episode in seeded_episodes(
        env,
        || L::actor(&snapshot, ActMode::Greedy),
        EVALUATION_SEED,
        Stream::Evaluation,
        episodes as u64,
    ) {
        let episode = episode?;
        total_return += episode.total_return();
        total_steps += episode.len();
        terminated += usize::from(episode.terminated);
    }
    let n = episodes.max(1) as f64;
    Ok(Evaluation {
        mean_return: total_return / n,
        mean_steps: total_steps as f64 / n,
        terminated_fraction: terminated as f64 / n,
    })
}

/// An environment set aside for evaluation (its step limit is the evaluation cap) and the
/// number of episodes each evaluation runs.
pub struct Evaluator {
    env: Box<dyn Environment>,
    episodes: usize,
}

impl Evaluator {
    pub fn new(env: Box<dyn Environment>, episodes: usize) -> Self {
        Self { env, episodes }
    }

    /// [`evaluate`] the learner's greedy policy.
    pub fn evaluate<L: Learner>(&mut self, learner: &L) -> Result<Evaluation, EnvError> {
        evaluate(learner, self.env.as_mut(), self.episodes)
    }
}
