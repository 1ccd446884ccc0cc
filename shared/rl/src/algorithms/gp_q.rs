//! GP Q-learning (paper §3.1, eqs. 5–7): Q(s, a) is an online sparse Gaussian process
//! over state-action inputs, trained on m-step returns.
//!
//! For a visited pair (s_t, a_t) the target is the m-step return (eq. 5)
//!
//!   Q^m_t = Σ_{i<m} γ^i r_{t+i} + γ^m max_a Q_pred(s_{t+m}, a)
//!
//! (no bootstrap past a terminal state; m = 1 is one-step TD), and the GP is shown the
//! label of eq. 6/7, y = Q_pred(s_t, a_t) + α · (Q^m_t − Q_pred(s_t, a_t)).
//!
//! As the paper writes it (preset `paper-mc-gp-q-as-written`: m = 1, no forgetting, no
//! replay) this does not
//! learn: every update shrinks the GP's posterior variance, so its effective learning rate
//! falls like 1/N and it ends up averaging stale targets. Three additions, each an option
//! here, make it learn (docs/design.md §6.3):
//! - **forgetting**: C ← λC before every update pulls the posterior back toward the prior
//!   and keeps the GP plastic;
//! - **m-step returns** (m = 5) carry the reward further per update;
//! - **backward replay**: after an episode, its pairs are folded in again from the last to
//!   the first with targets recomputed from the updated GP, so the goal's value travels
//!   back through the whole episode at once.
//!
//! Inputs: the state scaled to the unit box, then the action, either as a/(n−1) ∈ [0, 1]
//! with an SE factor (correlated actions) or as its index with a kernel that is 1 on equal
//! actions and 0 otherwise (independent actions). The zero prior mean is optimistic
//! against −1 step rewards, which is what explores; ε-greedy (the paper's, with a decay per
//! episode), optimistic UCB and Thompson sampling on the GP's predictive variance are the
//! alternatives. `prior_mean` moves the prior: an unvisited pair is then worth that much,
//! which tempers the optimism where the values are near 0 (next to the goal).
//!
//! **Fitted-Q refits** (`refit_every`, off by default): the learner keeps a uniform
//! sample of `refit_memory` of the episodes it has learned and, every `refit_every`
//! episodes, recomputes every kept pair's m-step return from the current GP and replaces
//! α and C by the GP fitted to those targets on the current basis (`OnlineGp::refit`),
//! `refit_sweeps` times over. The online GP weighs each target as it was when folded in,
//! however stale; the refit weighs every kept pair with today's bootstrap. With
//! `refit_until` the refits end after that many episodes and the kept episodes are let
//! go: refits make the first episodes count (a GP that has seen little gains most from
//! fresh targets), while refitting for the whole run lets a path of low values, consistent
//! with its own bootstrapped labels, persist (docs/gymnasium.md measures both).
//!
//! Split: during an episode the actor applies the online updates (the pair t − m once
//! step t is seen, the rest at the end) to its own copy of the GP and acts on it; when the
//! episode arrives the learner repeats the same updates on its authoritative GP with the
//! same code, then does the backward replay.

use gprl_gp::{ActionKernel, GpError, OnlineGp, Sparsity, SquaredExp, StateAction};
use rand::{Rng, RngCore};
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::algorithm::{
    check_batch, ActMode, Actor, Algorithm, Batching, InvalidState, LearnError, Learner, Shapes,
};
use crate::discrete::MAX_ACTIONS;
use crate::driver::UpdateStats;
use crate::config::{check_above_up_to, check_positive, check_range, ConfigError};
use crate::discrete::{action_index, argmax};
use crate::env::{ActionSpace, Environment, StepOutcome};
use crate::episode::Episode;
use crate::returns::m_step_return;
use crate::reward::RewardTransform;

/// How the action enters the kernel.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ActionCoupling {
    /// a/(n−1) as one more SE input with `action_lengthscale`: neighbouring actions share
    /// what they learn.
    Correlated,
    /// One GP per action sharing the basis and hyperparameters (kernel 0 across actions).
    Independent,
}

/// How the actor explores during training.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Exploration {
    /// A random action with probability ε, else the greedy one (ε = 0: greedy, with the
    /// optimistic prior doing the exploring).
    EpsilonGreedy,
    /// The action with the largest mean + `ucb_bonus`·sd (optimism in the face of
    /// uncertainty).
    Ucb,
    /// The action with the largest draw from each action's predictive distribution
    /// N(mean, `thompson_scale`²·var), drawn afresh at every step.
    Thompson,
}

/// How a state enters the kernel.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum StateScaling {
    /// Scaled from the environment's state bounds to the unit box (the lengthscales are
    /// fractions of each range); needs finite bounds.
    Bounds,
    /// As the environment reports it (the lengthscales are in the state's own units): for
    /// observations without bounds, e.g. CartPole's velocities.
    None,
}

/// Configuration of `gp-q`. The defaults are the best setting measured
/// (`docs/mountain-car.md`); `paper-mc-gp-q-as-written` is the paper as written.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Discount factor γ, in (0, 1].
    pub discount: f64,
    /// Learning rate α of eq. 6: the GP sees Q_pred + α (Q^m − Q_pred). In (0, 1].
    pub learning_rate: f64,
    /// m of the m-step return (1: one-step TD; ≥ the episode length: Monte Carlo).
    pub return_steps: usize,
    /// Forgetting λ: C ← λC before every GP update, in (0, 1] (1: no forgetting, as the
    /// paper).
    pub forgetting: f64,
    /// Fold each pair in online during the episode (the pair t − m once step t is seen).
    pub online_updates: bool,
    /// After each episode, fold its pairs in again from last to first with recomputed
    /// targets.
    pub backward_replay: bool,
    /// How the action enters the kernel: `correlated` or `independent`.
    pub action_kernel: ActionCoupling,
    /// SE lengthscale on the action input a/(n−1) when `action_kernel = "correlated"`.
    pub action_lengthscale: f64,
    /// `bounds` (the state scaled to the unit box) or `none` (the state as it is).
    pub state_scaling: StateScaling,
    /// SE lengthscales on the (scaled) state, one per state dimension (a single value
    /// applies to all).
    pub lengthscales: Vec<f64>,
    /// Signal variance of the SE kernel (the prior variance of Q).
    pub signal_var: f64,
    /// Observation noise variance σ0².
    pub noise_var: f64,
    /// The prior mean of Q: the GP models Q − `prior_mean`, so an unvisited pair is
    /// worth this much (0: optimistic against −1 step rewards).
    pub prior_mean: f64,
    /// Most basis vectors the GP keeps (KL-optimal deletion beyond).
    pub budget: usize,
    /// A point joins the basis only if its residual variance exceeds this fraction of its
    /// prior variance, in [0, 1).
    pub novelty_tol: f64,
    /// `epsilon-greedy`, `ucb` or `thompson`.
    pub exploration: Exploration,
    /// ε of the first episode for ε-greedy, in [0, 1].
    pub epsilon: f64,
    /// ε is multiplied by this after every episode, in [0, 1].
    pub epsilon_decay: f64,
    /// β of UCB: the bonus is β times the predictive standard deviation.
    pub ucb_bonus: f64,
    /// Thompson sampling draws from N(mean, scale²·var).
    pub thompson_scale: f64,
    /// The rewards as the GP learns them (`[algorithm.reward]`; default: as the
    /// environment pays them).
    pub reward: RewardTransform,
    /// Every this many learned episodes, refit the GP to the kept pairs' m-step returns
    /// recomputed from it (fitted Q); 0: never.
    pub refit_every: usize,
    /// The most episodes the learner keeps for the refits: a uniform sample of all it
    /// has learned (reservoir sampling).
    pub refit_memory: usize,
    /// Fitted-Q sweeps per refit: each recomputes the targets from the GP the previous
    /// one fitted.
    pub refit_sweeps: usize,
    /// Refit only during the first this many learned episodes, then let the kept
    /// episodes go and learn online alone (0: refit for the whole run).
    pub refit_until: u64,
}

impl Default for Config {
    fn default() -> Self {
        Self {
            discount: 0.99,
            learning_rate: 1.0,
            return_steps: 5,
            forgetting: 0.99,
            online_updates: true,
            backward_replay: true,
            action_kernel: ActionCoupling::Correlated,
            action_lengthscale: 1.0,
            state_scaling: StateScaling::Bounds,
            lengthscales: vec![0.07],
            signal_var: 1.0,
            noise_var: 1.0,
            prior_mean: 0.0,
            budget: 300,
            novelty_tol: 1e-2,
            exploration: Exploration::EpsilonGreedy,
            epsilon: 0.0,
            epsilon_decay: 0.99,
            ucb_bonus: 1.0,
            thompson_scale: 1.0,
            reward: RewardTransform::default(),
            refit_every: 0,
            refit_memory: 200,
            refit_sweeps: 1,
            refit_until: 0,
        }
    }
}

impl Config {
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_above_up_to("algorithm.discount", self.discount, 0.0, 1.0)?;
        check_range(
            "algorithm.learning_rate",
            self.learning_rate,
            f64::MIN_POSITIVE,
            1.0,
        )?;
        if self.return_steps == 0 {
            return Err(ConfigError::new(
                "algorithm.return_steps",
                "must be at least 1",
            ));
        }
        check_range(
            "algorithm.forgetting",
            self.forgetting,
            f64::MIN_POSITIVE,
            1.0,
        )?;
        check_positive("algorithm.action_lengthscale", self.action_lengthscale)?;
        if self.lengthscales.is_empty() {
            return Err(ConfigError::new(
                "algorithm.lengthscales",
                "needs at least one value",
            ));
        }
        for &l in &self.lengthscales {
            check_positive("algorithm.lengthscales", l)?;
        }
        check_positive("algorithm.signal_var", self.signal_var)?;
        check_positive("algorithm.noise_var", self.noise_var)?;
        check_range("algorithm.prior_mean", self.prior_mean, -1e9, 1e9)?;
        if self.budget == 0 {
            return Err(ConfigError::new(
                "algorithm.budget",
                "must be at least 1 basis vector",
            ));
        }
        check_range(
            "algorithm.novelty_tol",
            self.novelty_tol,
            0.0,
            1.0 - f64::EPSILON,
        )?;
        check_range("algorithm.epsilon", self.epsilon, 0.0, 1.0)?;
        check_range("algorithm.epsilon_decay", self.epsilon_decay, 0.0, 1.0)?;
        check_range("algorithm.ucb_bonus", self.ucb_bonus, 0.0, 1e6)?;
        check_range("algorithm.thompson_scale", self.thompson_scale, 0.0, 1e6)?;
        self.reward.validate("algorithm.reward")?;
        if self.refit_every > 0 {
            for (key, value) in [
                ("algorithm.refit_memory", self.refit_memory),
                ("algorithm.refit_sweeps", self.refit_sweeps),
            ] {
                if value == 0 {
                    return Err(ConfigError::new(key, "must be at least 1 with refits on"));
                }
            }
        }
        if !(self.online_updates || self.backward_replay) {
            return Err(ConfigError::new(
                "algorithm.online_updates",
                "with backward_replay also off nothing would ever be learned",
            ));
        }
        Ok(())
    }
}

/// The Q-function and everything needed to act with it and update it: the learner's
/// state and, cloned, the policy snapshot (the whole GP, so actors can update it too).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct QModel {
    gp: OnlineGp<StateAction<SquaredExp>>,
    config: Config,
    /// The box each state dimension is scaled from.
    bounds: Vec<(f64, f64)>,
    actions: usize,
    /// The ε of the next episode.
    epsilon: f64,
}

impl QModel {
    /// The invariants of a model that came from outside, for states of `state_dim`
    /// components: [`QModel::check_to_act`] and the GP's own numerical invariants.
    fn check(&self, state_dim: usize) -> Result<(), InvalidState> {
        self.check_to_act(state_dim)?;
        self.gp
            .check_state()
            .map_err(|err| InvalidState(format!("the GP: {err}")))
    }

    /// What an actor needs of a model from outside to act without harm: its shapes fit
    /// states of `state_dim` components, its configuration is valid (decoding has checked
    /// that every value is finite). A model that passes this and not [`QModel::check`]
    /// acts badly, never unsafely. Workers check every snapshot this way only: the GP's
    /// O(m³) check of every snapshot by every worker took three quarters of a 4-worker
    /// `mc-gp-q` run's CPU.
    fn check_to_act(&self, state_dim: usize) -> Result<(), InvalidState> {
        self.config.validate()?;
        InvalidState::same("the state bounds' dimension", self.bounds.len(), state_dim)?;
        InvalidState::same("the GP's input dimension", self.gp.dim(), state_dim + 1)?;
        InvalidState::unless((2..=MAX_ACTIONS).contains(&self.actions), || {
            format!("{} actions (a Discrete space has 2 to {MAX_ACTIONS})", self.actions)
        })?;
        let sparsity = Sparsity::Budget {
            max_basis: self.config.budget,
            novelty_tol: self.config.novelty_tol,
        };
        InvalidState::same("the GP's sparsity", self.gp.sparsity(), sparsity)?;
        InvalidState::unless((0.0..=1.0).contains(&self.epsilon), || {
            format!("epsilon {} is outside [0, 1]", self.epsilon)
        })
    }

    fn new(config: &Config, env: &dyn Environment) -> Result<Self, ConfigError> {
        config.validate()?;
        let actions = match env.action_space() {
            ActionSpace::Discrete { n } if n >= 2 => n,
            other => return Err(super::needs_discrete_actions("gp-q", &other)),
        };
        let bounds = env.state_bounds();
        if config.state_scaling == StateScaling::Bounds {
            if let Some(i) = bounds
                .iter()
                .position(|(low, high)| !(high - low).is_finite())
            {
                return Err(ConfigError::new(
                    "algorithm.state_scaling",
                    format!(
                        "state component {i} has no finite bounds to scale from: set \
                         state_scaling = \"none\" (lengthscales in the state's own units)"
                    ),
                ));
            }
        }
        let lengthscales = match config.lengthscales.as_slice() {
            [single] => vec![*single; bounds.len()],
            many if many.len() == bounds.len() => many.to_vec(),
            many => {
                return Err(ConfigError::new(
                    "algorithm.lengthscales",
                    format!(
                        "has {} values, the state has {} dimensions",
                        many.len(),
                        bounds.len()
                    ),
                ))
            }
        };
        let kernel_error = |e: GpError| ConfigError::new("algorithm", e.to_string());
        let state_kernel =
            SquaredExp::new(lengthscales, config.signal_var).map_err(kernel_error)?;
        let action_kernel = match config.action_kernel {
            ActionCoupling::Correlated => ActionKernel::continuous(vec![config.action_lengthscale]),
            ActionCoupling::Independent => ActionKernel::discrete(0.0),
        }
        .map_err(kernel_error)?;
        let sparsity = Sparsity::Budget {
            max_basis: config.budget,
            novelty_tol: config.novelty_tol,
        };
        let gp = OnlineGp::try_new(
            StateAction::new(state_kernel, action_kernel),
            config.noise_var,
            sparsity,
        )
        .map_err(kernel_error)?;
        Ok(Self {
            gp,
            config: config.clone(),
            bounds,
            actions,
            epsilon: config.epsilon,
        })
    }

    /// The GP input of (state, action): the state (scaled to the unit box, or as it is),
    /// then the action.
    fn input(&self, state: &[f64], action: usize) -> Vec<f64> {
        let mut x: Vec<f64> = match self.config.state_scaling {
            StateScaling::Bounds => state
                .iter()
                .zip(&self.bounds)
                .map(|(&s, &(low, high))| (s - low) / (high - low))
                .collect(),
            StateScaling::None => state.to_vec(),
        };
        x.push(match self.config.action_kernel {
            ActionCoupling::Correlated => action as f64 / (self.actions - 1) as f64,
            ActionCoupling::Independent => action as f64,
        });
        x
    }

    /// Q_pred(state, a) for every action.
    fn values(&self, state: &[f64]) -> Vec<f64> {
        (0..self.actions)
            .map(|a| self.q(&self.input(state, a)))
            .collect()
    }

    /// Q_pred at the GP input `x`: the prior mean plus the GP's.
    fn q(&self, x: &[f64]) -> f64 {
        self.config.prior_mean + self.gp.predict_mean(x)
    }

    fn max_value(&self, state: &[f64]) -> f64 {
        self.values(state)
            .into_iter()
            .fold(f64::NEG_INFINITY, f64::max)
    }

    /// The label of eq. 6/7 for the pair at `x` with m-step return `q_m`.
    fn label(&self, x: &[f64], q_m: f64) -> f64 {
        let q_pred = self.q(x);
        q_pred + self.config.learning_rate * (q_m - q_pred)
    }

    /// The GP input of the pair `t` of `steps` and its label relative to the prior mean:
    /// its m-step return bootstrapped from the current GP, blended by eq. 6.
    fn labelled_pair(&self, steps: &Steps<'_>, t: usize, terminated: bool) -> (Vec<f64>, f64) {
        let q_m = m_step_return(
            steps.rewards,
            terminated,
            t,
            self.config.return_steps,
            self.config.discount,
            |k| self.max_value(steps.state(k)),
        );
        let x = self.input(steps.state(t), action_index(steps.actions[t], self.actions));
        let y = self.label(&x, q_m) - self.config.prior_mean;
        (x, y)
    }

    /// Fold in the pair `t` of `steps`: its m-step return, label and GP update.
    fn update_pair(
        &mut self,
        steps: &Steps<'_>,
        t: usize,
        terminated: bool,
    ) -> Result<(), GpError> {
        let (x, y) = self.labelled_pair(steps, t, terminated);
        // Forgetting C ← λC rides along in the update's own passes over C.
        self.gp.update_forgetting(&x, y, self.config.forgetting)
    }

    /// Fitted Q over `memory`: label every kept pair from the current GP, refit α and C
    /// to those labels on the current basis, `refit_sweeps` times.
    fn refit(&mut self, memory: &Memory) -> Result<(), GpError> {
        let dim = self.gp.dim();
        for _ in 0..self.config.refit_sweeps {
            let pairs = memory.pairs();
            let mut xs = Vec::with_capacity(pairs * dim);
            let mut ys = Vec::with_capacity(pairs);
            for episode in &memory.episodes {
                let steps = Steps::of(episode);
                for t in 0..episode.len() {
                    let (x, y) = self.labelled_pair(&steps, t, episode.terminated);
                    xs.extend_from_slice(&x);
                    ys.push(y);
                }
            }
            self.gp.refit(&xs, &ys)?;
        }
        Ok(())
    }

    /// The online updates due once the last step of `steps` has been seen: the pair whose
    /// m-step window just closed, and at the end of the episode every pair still open.
    fn online_updates(&mut self, steps: &Steps<'_>, ended: Option<bool>) -> Result<(), GpError> {
        let (h, m) = (steps.rewards.len(), self.config.return_steps);
        let first = h.checked_sub(m);
        match ended {
            None => first.map_or(Ok(()), |t| self.update_pair(steps, t, false)),
            Some(terminated) => {
                (first.unwrap_or(0)..h).try_for_each(|t| self.update_pair(steps, t, terminated))
            }
        }
    }

    /// All of a finished episode's pairs again, from the last to the first.
    fn backward_replay(&mut self, steps: &Steps<'_>, terminated: bool) -> Result<(), GpError> {
        (0..steps.rewards.len())
            .rev()
            .try_for_each(|t| self.update_pair(steps, t, terminated))
    }

    fn choose(&self, state: &[f64], mode: ActMode, rng: &mut dyn RngCore) -> usize {
        if mode == ActMode::Greedy {
            return argmax(&self.values(state));
        }
        match self.config.exploration {
            Exploration::EpsilonGreedy => {
                if self.epsilon > 0.0 && rng.random::<f64>() < self.epsilon {
                    rng.random_range(0..self.actions)
                } else {
                    argmax(&self.values(state))
                }
            }
            Exploration::Ucb => {
                let scores: Vec<f64> = (0..self.actions)
                    .map(|a| {
                        let p = self.gp.predict(&self.input(state, a));
                        self.config.prior_mean + p.mean + self.config.ucb_bonus * p.var.sqrt()
                    })
                    .collect();
                argmax(&scores)
            }
            Exploration::Thompson => {
                let draws: Vec<f64> = (0..self.actions)
                    .map(|a| {
                        let p = self.gp.predict(&self.input(state, a));
                        let z: f64 = StandardNormal.sample(rng);
                        self.config.prior_mean
                            + p.mean
                            + self.config.thompson_scale * p.var.sqrt() * z
                    })
                    .collect();
                argmax(&draws)
            }
        }
    }
}

/// An episode's steps so far, as slices (a whole [`Episode`] or a prefix of one).
struct Steps<'a> {
    dim: usize,
    /// `rewards.len() + 1` states.
    states: &'a [f64],
    actions: &'a [f64],
    rewards: &'a [f64],
}

impl<'a> Steps<'a> {
    fn of(episode: &'a Episode) -> Self {
        Self::with_rewards(episode, &episode.rewards)
    }

    /// The episode's steps with the rewards as the learner sees them.
    fn with_rewards(episode: &'a Episode, rewards: &'a [f64]) -> Self {
        Self {
            dim: episode.state_dim,
            states: &episode.states,
            actions: &episode.actions,
            rewards,
        }
    }

    /// The first `h` steps.
    fn prefix(&self, h: usize) -> Self {
        Self {
            dim: self.dim,
            states: &self.states[..(h + 1) * self.dim],
            actions: &self.actions[..h],
            rewards: &self.rewards[..h],
        }
    }

    fn state(&self, t: usize) -> &'a [f64] {
        &self.states[t * self.dim..(t + 1) * self.dim]
    }
}

/// The episodes a learner keeps for its fitted-Q refits (`refit_every`), with the
/// rewards as the GP learns them: a uniform sample of every episode learned so far.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
struct Memory {
    episodes: Vec<Episode>,
    /// Episodes learned so far.
    learned: u64,
}

impl Memory {
    /// Offer `episode` to a memory of at most `capacity` episodes by reservoir sampling
    /// (Vitter's algorithm R): the k-th episode is kept with probability capacity/k, in the
    /// place of a uniformly drawn one, so every episode learned so far is kept with the
    /// same probability. Dropping the oldest instead lost the exploratory first episodes,
    /// the only data on the actions the greedy policy no longer takes, and the fit then
    /// collapsed (docs/gymnasium.md).
    fn offer(&mut self, episode: Episode, capacity: usize, rng: &mut dyn RngCore) {
        self.learned += 1;
        if self.episodes.len() < capacity {
            self.episodes.push(episode);
            return;
        }
        let slot = rng.random_range(0..self.learned);
        if let Some(kept) = usize::try_from(slot)
            .ok()
            .and_then(|slot| self.episodes.get_mut(slot))
        {
            *kept = episode;
        }
    }

    /// A memory decoded from a checkpoint holds episodes the learner can label.
    fn check(&self, state_dim: usize, capacity: usize) -> Result<(), InvalidState> {
        InvalidState::unless(check_batch(&self.episodes, Some(state_dim)).is_ok(), || {
            "a kept episode is malformed".to_owned()
        })?;
        InvalidState::unless(self.episodes.len() <= capacity, || {
            format!("{} kept episodes, more than refit_memory {capacity}", self.episodes.len())
        })
    }

    /// Pairs (steps) in the kept episodes.
    fn pairs(&self) -> usize {
        self.episodes.iter().map(Episode::len).sum()
    }
}

/// The GP Q-learner.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct GpQ {
    model: QModel,
    /// Only with refits on (`refit_every > 0`); never part of the snapshot.
    memory: Memory,
}

impl GpQ {
    pub fn new(config: &Config, env: &dyn Environment) -> Result<Self, ConfigError> {
        Ok(Self {
            model: QModel::new(config, env)?,
            memory: Memory::default(),
        })
    }

    /// Learn one episode. `adopted` is the GP its actor ended with, when the actor started
    /// from exactly this learner's GP: it already holds the episode's online updates.
    fn learn_episode(
        &mut self,
        episode: &Episode,
        adopted: Option<OnlineGp<StateAction<SquaredExp>>>,
        rng: &mut dyn RngCore,
    ) -> Result<(), GpError> {
        let rewards = self
            .model
            .config
            .reward
            .rewards(&episode.rewards, episode.terminated);
        let steps = Steps::with_rewards(episode, &rewards);
        let h = episode.len();
        if let Some(gp) = adopted {
            self.model.gp = gp;
        } else if self.model.config.online_updates {
            // Exactly the actor's sequence of online updates.
            for seen in 1..=h {
                let ended = (seen == h).then_some(episode.terminated);
                self.model.online_updates(&steps.prefix(seen), ended)?;
            }
        }
        if self.model.config.backward_replay {
            self.model.backward_replay(&steps, episode.terminated)?;
        }
        let (every, capacity, until) = (
            self.model.config.refit_every,
            self.model.config.refit_memory,
            self.model.config.refit_until,
        );
        if every > 0 && (until == 0 || self.memory.learned < until) {
            let kept = Episode {
                rewards: rewards.into_owned(),
                ..episode.clone()
            };
            self.memory.offer(kept, capacity, rng);
            if self.memory.learned % every as u64 == 0 {
                self.model.refit(&self.memory)?;
            }
            if self.memory.learned == until {
                self.memory = Memory {
                    learned: until,
                    ..Memory::default()
                };
            }
        }
        self.model.epsilon *= self.model.config.epsilon_decay;
        Ok(())
    }
}

impl GpQ {
    /// Learn `episodes` in order; `learned` is what the first one's actor learned
    /// ([`Learner::learn_adopting`]).
    fn learn_batch(
        &mut self,
        episodes: &[Episode],
        learned: Option<QModel>,
        rng: &mut dyn RngCore,
    ) -> Result<(), LearnError> {
        check_batch(episodes, Some(self.model.bounds.len()))?;
        let mut adopted = learned
            .filter(|model| episodes.first().is_some_and(|first| self.can_adopt(model, first)))
            .map(|model| model.gp);
        for episode in episodes {
            self.learn_episode(episode, adopted.take(), rng)
                .map_err(|e| LearnError::Model(Box::new(e)))?;
        }
        Ok(())
    }

    /// Whether `model` is this learner's model with exactly `episode`'s online updates
    /// applied: same configuration and scaling, and one GP update per step more. The
    /// caller vouches that the actor started from this learner's snapshot; this catches a
    /// model from elsewhere (another episode, another version), which is then recomputed.
    fn can_adopt(&self, model: &QModel, episode: &Episode) -> bool {
        let updates = |m: &QModel| m.gp.stats().updates;
        self.model.config.online_updates
            && model.config == self.model.config
            && model.bounds == self.model.bounds
            && updates(model) == updates(&self.model) + episode.len() as u64
    }
}

impl Algorithm for GpQ {
    const NAME: &'static str = "gp-q";
    const RENAMED_KEYS: &'static [(&'static str, &'static str)] =
        &[("state_lengthscales", "lengthscales")];
    type Config = Config;

    /// max_a Q(s, a) of the GP.
    fn keeps_state_value(_config: &Config) -> bool {
        true
    }

    fn validate(config: &Config) -> Result<(), ConfigError> {
        config.validate()
    }

    fn build(config: &Config, env: &dyn Environment) -> Result<Self, ConfigError> {
        Self::new(config, env)
    }

    fn batching(_config: &Config) -> Batching {
        Batching {
            episodes_per_update: 1,
            on_policy: false,
        }
    }
}

impl Learner for GpQ {
    type Snapshot = QModel;
    type Actor = GpQActor;

    fn snapshot(&self) -> QModel {
        self.model.clone()
    }

    fn actor(snapshot: &QModel, mode: ActMode) -> GpQActor {
        GpQActor {
            model: snapshot.clone(),
            mode,
            episode: None,
            failed: false,
            ended: false,
        }
    }

    fn check_snapshot(snapshot: &QModel, shapes: Shapes) -> Result<(), InvalidState> {
        InvalidState::same("the action slots (a Discrete index)", shapes.action_dim, 1)?;
        snapshot.check_to_act(shapes.state_dim)
    }

    fn check_restored(&self, fresh: &Self, _stats: &UpdateStats) -> Result<(), InvalidState> {
        self.model.check(fresh.model.bounds.len())?;
        self.memory
            .check(fresh.model.bounds.len(), self.model.config.refit_memory)?;
        InvalidState::same("the actions", self.model.actions, fresh.model.actions)?;
        InvalidState::same("the state bounds", &self.model.bounds, &fresh.model.bounds)
    }

    fn learn(&mut self, episodes: &[Episode], rng: &mut dyn RngCore) -> Result<(), LearnError> {
        self.learn_batch(episodes, None, rng)
    }

    /// The actor's GP, when it holds the online updates of a whole episode.
    fn into_learned(actor: GpQActor) -> Option<QModel> {
        let online = actor.mode == ActMode::Explore && actor.model.config.online_updates;
        (online && !actor.failed && actor.ended).then_some(actor.model)
    }

    fn learn_adopting(
        &mut self,
        episodes: &[Episode],
        learned: QModel,
        rng: &mut dyn RngCore,
    ) -> Result<(), LearnError> {
        self.learn_batch(episodes, Some(learned), rng)
    }

    fn snapshot_growth(&self) -> usize {
        // GP-Q's GP always has a budget (`algorithm.budget`).
        self.model.gp.serialized_growth().unwrap_or(0)
    }

    fn basis_size(&self) -> usize {
        self.model.gp.basis_len()
    }

    fn state_value(&self, state: &[f64]) -> Option<f64> {
        Some(self.model.max_value(state))
    }

    fn parameters(&self) -> Vec<f64> {
        let gp = &self.model.gp;
        let m = gp.basis_len();
        let mut parameters = gp.basis_points().to_vec();
        parameters.extend_from_slice(gp.alpha());
        parameters.extend((0..m).flat_map(|i| (0..=i).map(move |j| gp.c_entry(i, j))));
        parameters
    }
}

/// Acts on its own copy of the GP and, in training, keeps it up to date with the online
/// updates of the episode it is collecting.
pub struct GpQActor {
    model: QModel,
    mode: ActMode,
    /// The episode so far (training with online updates only).
    episode: Option<Episode>,
    /// A local update failed: act on the model as it was (the learner reports the error).
    failed: bool,
    /// The episode ended: every online update of it is in `model`.
    ended: bool,
}

impl Actor for GpQActor {
    fn act(&mut self, state: &[f64], rng: &mut dyn RngCore, action: &mut [f64]) {
        action[0] = self.model.choose(state, self.mode, rng) as f64;
    }

    fn observe(&mut self, state: &[f64], action: &[f64], outcome: &StepOutcome, next: &[f64]) {
        if self.mode == ActMode::Greedy || !self.model.config.online_updates || self.failed {
            return;
        }
        let episode = self
            .episode
            .get_or_insert_with(|| Episode::new(0, 0, 0, state, 1));
        let reward = self
            .model
            .config
            .reward
            .apply(outcome.reward, outcome.terminated);
        episode.push(action, reward, next);
        let ended = outcome.done().then_some(outcome.terminated);
        self.failed = self
            .model
            .online_updates(&Steps::of(episode), ended)
            .is_err();
        self.ended = outcome.done();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::driver::Target;
    use crate::envs::mountain_car::{self, MountainCar};
    use crate::inprocess::train;
    use crate::rollout::run_seeded_episode;
    use crate::schedule::Slot;
    use crate::seeding::{self, Stream};

    fn env() -> MountainCar {
        MountainCar::new(&mountain_car::Config { max_steps: 1000 })
    }

    /// A hand-made episode of `rewards` from (−0.5, 0) along a fixed path.
    fn episode(rewards: &[f64], terminated: bool) -> Episode {
        let mut episode = Episode::new(0, 0, 0, &[-0.5, 0.0], 1);
        for (t, &r) in rewards.iter().enumerate() {
            let t = t as f64 + 1.0;
            episode.push(&[2.0], r, &[-0.5 + 0.05 * t, 0.01 * t]);
        }
        episode.terminated = terminated;
        episode
    }

    #[test]
    fn label_blends_the_m_step_return_into_the_prediction() {
        let config = Config {
            learning_rate: 0.5,
            discount: 0.9,
            return_steps: 2,
            forgetting: 1.0,
            ..Config::default()
        };
        let mut model = QModel::new(&config, &env()).unwrap();
        let episode = episode(&[-1.0, -1.0, -1.0], false);
        let steps = Steps::of(&episode);
        let x0 = model.input(steps.state(0), 2);
        // Empty GP: Q_pred = 0 everywhere, so Q² = −1 − 0.9 = −1.9 and y = 0.5 · (−1.9).
        model.update_pair(&steps, 0, false).unwrap();
        // One observation y with k* = 1 (signal variance) and σ0² = 1 gives mean k*·y/(k*+σ0²).
        let y = 0.5 * (-1.0 - 0.9);
        assert!((model.gp.predict_mean(&x0) - y / 2.0).abs() < 1e-12);
        // Now Q_pred is non-zero: the label is Q_pred + α (Q^m − Q_pred) with Q^m bootstrapped
        // from the GP at s_3.
        let q_pred = model.gp.predict_mean(&model.input(steps.state(1), 2));
        let bootstrap = model.max_value(steps.state(3));
        let q_m = -1.0 - 0.9 + 0.81 * bootstrap;
        let x1 = model.input(steps.state(1), 2);
        assert_eq!(model.label(&x1, q_m), q_pred + 0.5 * (q_m - q_pred));
        assert!(q_pred != 0.0 && bootstrap != 0.0);
    }

    #[test]
    fn the_gp_learns_q_relative_to_the_prior_mean() {
        let config = Config {
            prior_mean: -50.0,
            return_steps: 1,
            forgetting: 1.0,
            ..Config::default()
        };
        let mut model = QModel::new(&config, &env()).unwrap();
        assert_eq!(model.values(&[-0.5, 0.0]), vec![-50.0; 3], "unvisited pairs");
        let episode = episode(&[-1.0, -1.0], false);
        let steps = Steps::of(&episode);
        let x0 = model.input(steps.state(0), 2);
        let bootstrap = model.max_value(steps.state(1));
        model.update_pair(&steps, 0, false).unwrap();
        // The label −1 + γ·(−50) = −50.5; one observation with k* = σ0² = 1 moves the mean
        // from the prior half way to it.
        let y = -1.0 + 0.99 * bootstrap;
        assert!((model.q(&x0) - (-50.0 + (y + 50.0) / 2.0)).abs() < 1e-12);
        // Far from the data the prior mean holds.
        assert!((model.q(&model.input(&[0.5, -0.07], 0)) + 50.0).abs() < 1e-9);
    }

    #[test]
    fn terminal_pairs_do_not_bootstrap() {
        let config = Config {
            return_steps: 3,
            forgetting: 1.0,
            ..Config::default()
        };
        let mut model = QModel::new(&config, &env()).unwrap();
        let episode = episode(&[-1.0, -1.0], true);
        let steps = Steps::of(&episode);
        let x1 = model.input(steps.state(1), 2);
        // Seed the GP near s_2 with a large value: a terminated episode must ignore it.
        let x2 = model.input(steps.state(2), 2);
        model.gp.update(&x2, -50.0).unwrap();
        let before = model.gp.predict_mean(&x1);
        model.update_pair(&steps, 1, true).unwrap();
        // With α = 1 the label is exactly r_1 = −1: the posterior mean moves toward −1.
        let after = model.gp.predict_mean(&x1);
        assert!(
            before < -1.0 && after > before,
            "before {before}, after {after}"
        );
    }

    #[test]
    fn online_updates_follow_the_m_step_windows() {
        // m = 2 over 4 steps: pair 0 after step 2, pair 1 after step 3, pairs 2 and 3 at the
        // end; then the replay folds in all four again.
        let episode = episode(&[-1.0, -1.0, -1.0, -1.0], true);
        let steps = Steps::of(&episode);
        let config = Config {
            return_steps: 2,
            ..Config::default()
        };
        let mut model = QModel::new(&config, &env()).unwrap();
        let mut counts = Vec::new();
        for seen in 1..=4 {
            model
                .online_updates(&steps.prefix(seen), (seen == 4).then_some(true))
                .unwrap();
            counts.push(model.gp.stats().updates);
        }
        assert_eq!(counts, vec![0, 1, 2, 4]);
        let mut learner = GpQ::new(&config, &env()).unwrap();
        let mut rng = seeding::rng(3, Stream::Learn, 0, 0);
        learner.learn_episode(&episode, None, &mut rng).unwrap();
        assert_eq!(learner.model.gp.stats().updates, 8);
        // Episodes shorter than m still fold in every pair at their end.
        let short = self::episode(&[-1.0], false);
        let mut model = QModel::new(
            &Config {
                return_steps: 5,
                ..Config::default()
            },
            &env(),
        )
        .unwrap();
        model
            .online_updates(&Steps::of(&short), Some(false))
            .unwrap();
        assert_eq!(model.gp.stats().updates, 1);
    }

    #[test]
    fn learner_repeats_the_actors_online_updates() {
        let config = Config {
            backward_replay: false,
            epsilon: 0.3,
            ..Config::default()
        };
        let mut learner = GpQ::new(&config, &env()).unwrap();
        let mut env = MountainCar::new(&mountain_car::Config { max_steps: 150 });
        for index in 0..2 {
            let mut actor = GpQ::actor(&learner.snapshot(), ActMode::Explore);
            let slot = Slot {
                worker: 0,
                index,
                policy_version: index,
            };
            let episode = run_seeded_episode(&mut env, &mut actor, 3, Stream::Reset, slot)
                .expect("mountain car cannot fail");
            let mut rng = seeding::rng(3, Stream::Learn, 0, index);
            learner.learn(&[episode], &mut rng).unwrap();
            let local = GpQ {
                model: actor.model,
                memory: Memory::default(),
            };
            assert_eq!(local.parameters(), learner.parameters());
            assert!(learner.basis_size() > 0);
        }
    }

    /// Episode `index` of worker 0 collected by an actor of `snapshot`, and what the actor
    /// learned.
    fn collected(snapshot: &QModel, index: u64) -> (Episode, Option<QModel>) {
        let mut env = MountainCar::new(&mountain_car::Config { max_steps: 150 });
        let mut actor = GpQ::actor(snapshot, ActMode::Explore);
        let slot = Slot {
            worker: 0,
            index,
            policy_version: 0,
        };
        let episode = run_seeded_episode(&mut env, &mut actor, 5, Stream::Reset, slot)
            .expect("mountain car cannot fail");
        (episode, GpQ::into_learned(actor))
    }

    #[test]
    fn adopting_the_actors_gp_learns_bit_for_bit_what_repeating_learns() {
        let config = Config {
            epsilon: 0.3,
            ..Config::default()
        };
        let mut repeating = GpQ::new(&config, &env()).unwrap();
        let mut adopting = repeating.clone();
        let mut rng = seeding::rng(5, Stream::Learn, 0, 0);
        for index in 0..3 {
            let (episode, learned) = collected(&adopting.snapshot(), index);
            let learned = learned.expect("a training actor with online updates");
            assert!(adopting.can_adopt(&learned, &episode), "episode {index}");
            adopting
                .learn_adopting(std::slice::from_ref(&episode), learned, &mut rng)
                .unwrap();
            repeating.learn(&[episode], &mut rng).unwrap();
            assert_eq!(adopting.parameters(), repeating.parameters());
            assert_eq!(adopting.model.epsilon, repeating.model.epsilon);
        }
        assert!(adopting.basis_size() > 0);
    }

    #[test]
    fn a_gp_from_another_version_is_not_adopted() {
        let mut learner = GpQ::new(&Config::default(), &env()).unwrap();
        let old = learner.snapshot();
        let mut rng = seeding::rng(5, Stream::Learn, 0, 0);
        let (first, _) = collected(&old, 0);
        learner.learn(&[first], &mut rng).unwrap();
        // An actor of the snapshot before that update: its GP lacks the first episode.
        let (second, stale) = collected(&old, 1);
        let stale = stale.expect("a training actor with online updates");
        assert!(!learner.can_adopt(&stale, &second));
        let mut repeating = learner.clone();
        learner
            .learn_adopting(std::slice::from_ref(&second), stale, &mut rng)
            .unwrap();
        repeating.learn(&[second], &mut rng).unwrap();
        assert_eq!(learner.parameters(), repeating.parameters());
        // A greedy actor learns nothing to adopt.
        let mut greedy = GpQ::actor(&learner.snapshot(), ActMode::Greedy);
        let mut action = [0.0];
        greedy.act(&[-0.5, 0.0], &mut rng, &mut action);
        assert!(GpQ::into_learned(greedy).is_none());
    }

    /// The largest Bellman residual |Q(s_t, a_t) − r_t − γ·max_a Q(s_{t+1}, a)| over the
    /// pairs of `episode` (one-step returns), for a learner's current GP.
    fn bellman_residual(learner: &GpQ, episode: &Episode) -> f64 {
        let model = &learner.model;
        let steps = Steps::of(episode);
        (0..episode.len())
            .map(|t| {
                let x = model.input(steps.state(t), action_index(steps.actions[t], 3));
                let next = if episode.terminated && t + 1 == episode.len() {
                    0.0
                } else {
                    model.max_value(steps.state(t + 1))
                };
                (model.q(&x) - episode.rewards[t] - model.config.discount * next).abs()
            })
            .fold(0.0, f64::max)
    }

    #[test]
    fn refits_reach_the_fixed_point_of_the_kept_pairs() {
        let online = Config {
            return_steps: 1,
            discount: 0.9,
            noise_var: 0.01,
            backward_replay: false,
            ..Config::default()
        };
        let refitting = Config {
            refit_every: 1,
            refit_sweeps: 40,
            ..online.clone()
        };
        let episode = episode(&[-1.0; 6], true);
        let mut without = GpQ::new(&online, &env()).unwrap();
        let mut with = GpQ::new(&refitting, &env()).unwrap();
        let mut rng = seeding::rng(1, Stream::Learn, 0, 0);
        without.learn(std::slice::from_ref(&episode), &mut rng).unwrap();
        with.learn(std::slice::from_ref(&episode), &mut rng).unwrap();
        // The online pass labels each pair with the GP as it was before the later pairs
        // were folded in: its targets are stale. Fitted Q relabels them all from the GP
        // it fits, until the labels are its own predictions.
        let (stale, fitted) = (
            bellman_residual(&without, &episode),
            bellman_residual(&with, &episode),
        );
        assert!(stale > 0.3, "online: {stale}");
        assert!(fitted < 0.05, "refitted: {fitted}");
        assert_eq!(with.basis_size(), without.basis_size(), "a refit keeps the basis");
    }

    #[test]
    fn the_memory_is_a_uniform_sample_of_every_episode() {
        // Episode k has k steps, so the kept lengths say which episodes were kept.
        let mut kept_count = [0u32; 40];
        let mut rng = seeding::rng(7, Stream::Learn, 0, 0);
        for _ in 0..500 {
            let mut memory = Memory::default();
            for k in 1..=40 {
                memory.offer(episode(&vec![-1.0; k], false), 10, &mut rng);
            }
            assert_eq!(memory.episodes.len(), 10);
            assert_eq!(memory.learned, 40);
            assert!(memory.check(2, 10).is_ok());
            for e in &memory.episodes {
                kept_count[e.len() - 1] += 1;
            }
        }
        // Each of the 40 is kept with probability 10/40: 125 of 500 times (sd ≈ 9.7).
        for (k, &n) in kept_count.iter().enumerate() {
            assert!((85..=165).contains(&n), "episode {}: kept {n} times", k + 1);
        }
        let mut memory = Memory::default();
        memory.offer(episode(&[-1.0; 3], false), 10, &mut rng);
        assert!(memory.check(2, 0).is_err(), "more kept than the capacity");
    }

    #[test]
    fn refits_stop_after_refit_until_and_let_the_episodes_go() {
        let config = Config {
            budget: 50,
            refit_every: 2,
            refit_memory: 10,
            refit_until: 4,
            ..Config::default()
        };
        let mut learner = GpQ::new(&config, &env()).unwrap();
        let mut rng = seeding::rng(5, Stream::Learn, 0, 0);
        let one = episode(&[-1.0; 3], false);
        for learned in 1..=3 {
            learner.learn(std::slice::from_ref(&one), &mut rng).unwrap();
            assert_eq!(learner.memory.episodes.len(), learned, "kept while refitting");
        }
        learner.learn(std::slice::from_ref(&one), &mut rng).unwrap();
        assert!(learner.memory.episodes.is_empty(), "let go at refit_until");
        assert_eq!(learner.memory.learned, 4);
        // From now on the learner learns online alone: as one that never refitted, from
        // the same GP.
        let mut online = learner.clone();
        online.model.config.refit_every = 0;
        for _ in 0..3 {
            learner.learn(std::slice::from_ref(&one), &mut rng).unwrap();
            online.learn(std::slice::from_ref(&one), &mut rng).unwrap();
        }
        assert!(learner.memory.episodes.is_empty());
        assert_eq!(learner.model.gp.alpha(), online.model.gp.alpha());
        assert!(learner.memory.check(2, config.refit_memory).is_ok());
    }

    fn trained(config: &Config, seed: u64, episodes: u64) -> GpQ {
        let mut learner = GpQ::new(config, &env()).unwrap();
        let mut envs: Vec<Box<dyn Environment>> = vec![Box::new(env())];
        train(
            &mut learner,
            config, &mut envs,
            seed,
            Target::Episodes(episodes),
            |_, _| {},
        )
        .unwrap();
        learner
    }

    #[test]
    fn the_state_value_is_the_greedy_actions_q() {
        let config = Config {
            budget: 50,
            ..Config::default()
        };
        let untrained = GpQ::new(&config, &env()).expect("default config");
        assert_eq!(
            untrained.state_value(&[-0.5, 0.0]),
            Some(0.0),
            "the zero prior"
        );
        let learner = trained(&config, 3, 2);
        let state = [-0.5, 0.01];
        let q = learner.model.values(&state);
        let value = learner.state_value(&state).expect("GP-Q keeps a value");
        assert_eq!(value, q.iter().copied().fold(f64::NEG_INFINITY, f64::max));
        assert!(value < 0.0, "two episodes of −1 per step: {value}");
    }

    #[test]
    fn same_seed_learns_the_same_gp() {
        for exploration in [
            Exploration::EpsilonGreedy,
            Exploration::Ucb,
            Exploration::Thompson,
        ] {
            let config = Config {
                exploration,
                epsilon: 0.2,
                budget: 50,
                ..Config::default()
            };
            let a = trained(&config, 11, 2);
            assert_eq!(
                a.parameters(),
                trained(&config, 11, 2).parameters(),
                "{exploration:?}"
            );
            assert_ne!(
                a.parameters(),
                trained(&config, 12, 2).parameters(),
                "{exploration:?}"
            );
        }
    }

    #[test]
    fn config_rejects_out_of_range_values() {
        let bad = [
            (
                Config {
                    discount: 0.0,
                    ..Config::default()
                },
                "algorithm.discount",
            ),
            (
                Config {
                    discount: 1.01,
                    ..Config::default()
                },
                "algorithm.discount",
            ),
            (
                Config {
                    learning_rate: -0.5,
                    ..Config::default()
                },
                "algorithm.learning_rate",
            ),
            (
                Config {
                    return_steps: 0,
                    ..Config::default()
                },
                "algorithm.return_steps",
            ),
            (
                Config {
                    forgetting: 1.5,
                    ..Config::default()
                },
                "algorithm.forgetting",
            ),
            (
                Config {
                    budget: 0,
                    ..Config::default()
                },
                "algorithm.budget",
            ),
            (
                Config {
                    novelty_tol: 1.0,
                    ..Config::default()
                },
                "algorithm.novelty_tol",
            ),
            (
                Config {
                    noise_var: 0.0,
                    ..Config::default()
                },
                "algorithm.noise_var",
            ),
            (
                Config {
                    prior_mean: f64::NAN,
                    ..Config::default()
                },
                "algorithm.prior_mean",
            ),
            (
                Config {
                    lengthscales: vec![],
                    ..Config::default()
                },
                "algorithm.lengthscales",
            ),
            (
                Config {
                    refit_every: 5,
                    refit_sweeps: 0,
                    ..Config::default()
                },
                "algorithm.refit_sweeps",
            ),
            (
                Config {
                    refit_every: 5,
                    refit_memory: 0,
                    ..Config::default()
                },
                "algorithm.refit_memory",
            ),
            (
                Config {
                    online_updates: false,
                    backward_replay: false,
                    ..Config::default()
                },
                "algorithm.online_updates",
            ),
        ];
        for (config, key) in bad {
            let err = config.validate().expect_err(key);
            assert_eq!(err.key, key, "{config:?}");
        }
        let three = Config {
            lengthscales: vec![0.1, 0.1, 0.1],
            ..Config::default()
        };
        let err = GpQ::new(&three, &env()).expect_err("three lengthscales, two dimensions");
        assert_eq!(err.key, "algorithm.lengthscales");
        assert!(GpQ::new(&Config::default(), &env()).is_ok());
    }
}
