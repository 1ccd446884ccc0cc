//! Episodic REINFORCE (Williams 1992; the paper's eq. 7) with a linear Gaussian policy.
//!
//! The policy draws a torque a ~ N(wᵀφ(s), σ²). One gradient step uses the E episodes
//! collected with the current policy:
//!
//!   g = (1/E) Σ_episodes Σ_t ∇_w log π(a_t | s_t) · (G_t − b_t),
//!
//! with G_t the discounted return-to-go and b_t an optional baseline, then moves
//! w ← w + α·g/|g| (normalised steps, the default) or w ← w + α·g (optionally clipped).
//!
//! The Gaussian policy, its actor, the gradient sum and the step rule are public: GP-
//! REINFORCE ([`super::gp_reinforce`]) is the same algorithm with another weight in place
//! of G_t − b_t.

use rand::RngCore;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::adam::{Adam, AdamSettings};
use crate::algorithm::{
    check_batch, ActMode, Actor, Algorithm, Batching, InvalidState, LearnError, Learner, Shapes,
};
use crate::driver::UpdateStats;
use crate::config::{check_positive, check_range, ConfigError};
use crate::env::{ActionSpace, Environment};
use crate::envs::pole::wrapped_angle;
use crate::episode::Episode;
use crate::returns::returns_to_go;

/// What the policy's mean is linear in.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Features {
    /// φ(s) = [θ wrapped to [−π, π), ω, 1] for an angle-and-velocity state (`pole`):
    /// wrapping puts upright at 0 from both sides, so a linear policy is a PD controller.
    AngleVelocityBias,
    /// φ(s) = [s₁, …, s_d, 1]: the raw state and a bias.
    StateBias,
}

impl Features {
    /// Number of features for a state of `state_dim` components.
    pub fn len(self, state_dim: usize) -> usize {
        match self {
            Features::AngleVelocityBias => 3,
            Features::StateBias => state_dim + 1,
        }
    }

    /// φ(s), bias last.
    pub fn of(self, state: &[f64]) -> Vec<f64> {
        match self {
            Features::AngleVelocityBias => vec![wrapped_angle(state[0]), state[1], 1.0],
            Features::StateBias => state.iter().copied().chain([1.0]).collect(),
        }
    }
}

/// What is subtracted from the return-to-go G_t.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Baseline {
    /// Nothing: the plain estimator of eq. 7.
    None,
    /// The mean of all returns-to-go in the batch.
    BatchMean,
    /// b_t = the mean return-to-go at the same time step t over the *other* episodes of
    /// the batch that lasted that long (leave-one-out keeps the estimate unbiased).
    TimeMean,
}

/// The Gaussian policy and its gradient steps, shared by REINFORCE and GP-REINFORCE
/// (the table `[algorithm.policy]`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PolicyConfig {
    /// Features the policy mean is linear in: `angle-velocity-bias` ([wrapped θ, ω, 1])
    /// or `state-bias` ([s, 1]).
    pub features: Features,
    /// Exploration noise σ of the Gaussian policy at the first gradient step.
    pub sigma: f64,
    /// σ after `sigma_decay_steps` gradient steps (linear schedule).
    pub sigma_final: f64,
    /// Gradient steps over which σ moves linearly from `sigma` to `sigma_final`
    /// (0 = σ stays at `sigma`).
    pub sigma_decay_steps: usize,
    /// Learn log σ by the policy gradient too (then the schedule above is not used).
    pub learn_sigma: bool,
    /// Step size α.
    pub learning_rate: f64,
    /// Normalised steps w ← w + α·g/|g|: the step length is α whatever the gradient's
    /// scale, only its direction is estimated.
    pub normalise_steps: bool,
    /// Without normalised steps: clip the gradient to this norm first (0 = no clipping).
    pub max_grad_norm: f64,
    /// Adam steps (learning rate `learning_rate`) in place of the rule above: per
    /// parameter, the step is scaled by the gradient's running magnitude.
    pub adam: bool,
    pub adam_beta1: f64,
    pub adam_beta2: f64,
    pub adam_epsilon: f64,
    /// Episodes collected with the policy one version back (`run.policy_lag = 1`) enter
    /// the gradient with per-step importance weights π/μ, each capped here (IMPALA's ρ̄);
    /// 0 takes them uncorrected, as if on-policy (the ablation).
    pub importance_cap: f64,
}

impl Default for PolicyConfig {
    fn default() -> Self {
        Self {
            features: Features::AngleVelocityBias,
            sigma: 3.0,
            sigma_final: 3.0,
            sigma_decay_steps: 0,
            learn_sigma: false,
            learning_rate: 3.0,
            normalise_steps: true,
            max_grad_norm: 0.0,
            adam: false,
            adam_beta1: 0.9,
            adam_beta2: 0.999,
            adam_epsilon: 1e-8,
            importance_cap: 1.0,
        }
    }
}

impl PolicyConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_range("algorithm.policy.sigma", self.sigma, 1e-6, 1e6)?;
        check_range("algorithm.policy.sigma_final", self.sigma_final, 1e-6, 1e6)?;
        check_positive("algorithm.policy.learning_rate", self.learning_rate)?;
        check_range(
            "algorithm.policy.max_grad_norm",
            self.max_grad_norm,
            0.0,
            1e12,
        )?;
        check_range(
            "algorithm.policy.adam_beta1",
            self.adam_beta1,
            0.0,
            0.999_999,
        )?;
        check_range(
            "algorithm.policy.adam_beta2",
            self.adam_beta2,
            0.0,
            0.999_999_999,
        )?;
        check_range(
            "algorithm.policy.importance_cap",
            self.importance_cap,
            0.0,
            1e6,
        )?;
        check_range(
            "algorithm.policy.adam_epsilon",
            self.adam_epsilon,
            1e-300,
            1.0,
        )?;
        Ok(())
    }

    /// The scheduled σ at gradient step `step`.
    fn scheduled_sigma(&self, step: u64) -> f64 {
        if self.sigma_decay_steps == 0 {
            return self.sigma;
        }
        let progress = (step as f64 / self.sigma_decay_steps as f64).min(1.0);
        self.sigma + (self.sigma_final - self.sigma) * progress
    }
}

/// Check that `features` fit `env` (continuous actions, the right state dimension);
/// `algorithm` names the one asking.
pub fn check_env(
    algorithm: &str,
    features: Features,
    env: &dyn Environment,
) -> Result<(), ConfigError> {
    let space = env.action_space();
    if !matches!(space, ActionSpace::Continuous { .. }) {
        return Err(super::needs_box_actions(algorithm, &space));
    }
    if features == Features::AngleVelocityBias && env.state_dim() != 2 {
        return Err(ConfigError::new(
            "algorithm.policy.features",
            format!(
                "`angle-velocity-bias` needs a 2-component state, the environment has {}",
                env.state_dim()
            ),
        ));
    }
    Ok(())
}

/// The policy a ~ N(W φ(s), σ² I): the snapshot REINFORCE publishes. `W` has one row of
/// weights per action component (row-major in `weights`); σ is shared by the components.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GaussianPolicy {
    pub features: Features,
    pub action_dim: usize,
    pub weights: Vec<f64>,
    pub sigma: f64,
}

impl GaussianPolicy {
    /// The zero policy (mean action 0 everywhere).
    pub fn zero(features: Features, state_dim: usize, action_dim: usize, sigma: f64) -> Self {
        Self {
            features,
            action_dim,
            weights: vec![0.0; action_dim * features.len(state_dim)],
            sigma,
        }
    }

    /// The snapshot check of both policy-gradient learners: a policy for `shapes`
    /// ([`Learner::check_snapshot`]).
    pub fn check(&self, shapes: Shapes) -> Result<(), InvalidState> {
        InvalidState::unless(
            self.features != Features::AngleVelocityBias || shapes.state_dim == 2,
            || format!("angle-velocity-bias features of a {}-D state", shapes.state_dim),
        )?;
        InvalidState::same("policy.action_dim", self.action_dim, shapes.action_dim)?;
        let weights = self.features.len(shapes.state_dim) * shapes.action_dim;
        InvalidState::same("policy.weights' length", self.weights.len(), weights)?;
        self.check_values()
    }

    /// The check of a restored policy: the shapes of `fresh`'s, valid values.
    pub fn check_like(&self, fresh: &GaussianPolicy) -> Result<(), InvalidState> {
        InvalidState::same("policy.features", self.features, fresh.features)?;
        InvalidState::same("policy.action_dim", self.action_dim, fresh.action_dim)?;
        InvalidState::same(
            "policy.weights' length",
            self.weights.len(),
            fresh.weights.len(),
        )?;
        self.check_values()
    }

    /// Finite weights, σ within the range a step keeps it in.
    fn check_values(&self) -> Result<(), InvalidState> {
        InvalidState::finite("policy.weights", &self.weights)?;
        InvalidState::unless(
            self.sigma.is_finite() && (1e-6..=1e6).contains(&self.sigma),
            || format!("policy.sigma = {} is outside [1e-6, 1e6]", self.sigma),
        )
    }

    /// The weight rows, one per action component.
    fn rows(&self) -> std::slice::ChunksExact<'_, f64> {
        self.weights
            .chunks_exact(self.weights.len() / self.action_dim.max(1))
    }

    /// The mean action W φ(s), written into `mean` (one slot per action component).
    pub fn mean_into(&self, state: &[f64], mean: &mut [f64]) {
        let phi = self.features.of(state);
        for (m, row) in mean.iter_mut().zip(self.rows()) {
            *m = phi.iter().zip(row).map(|(p, w)| p * w).sum();
        }
    }

    /// The mean action W φ(s).
    pub fn mean(&self, state: &[f64]) -> Vec<f64> {
        let mut mean = vec![0.0; self.action_dim];
        self.mean_into(state, &mut mean);
        mean
    }

    /// The standardised deviations z_j = (a_j − μ_j)/σ of an action from the mean.
    fn deviations(&self, state: &[f64], action: &[f64]) -> Vec<f64> {
        self.mean(state)
            .iter()
            .zip(action)
            .map(|(m, a)| (a - m) / self.sigma)
            .collect()
    }

    /// ∇ log π(a | s) with respect to [W (row-major), log σ]:
    /// ∂/∂W_j = z_j φ / σ, ∂/∂log σ = Σ_j (z_j² − 1).
    pub fn grad_log_prob(&self, state: &[f64], action: &[f64]) -> Vec<f64> {
        let phi = self.features.of(state);
        let z = self.deviations(state, action);
        let mut grad = Vec::with_capacity(self.weights.len() + 1);
        for &z_j in &z {
            grad.extend(phi.iter().map(|p| z_j * p / self.sigma));
        }
        grad.push(z.iter().map(|z_j| z_j * z_j - 1.0).sum());
        grad
    }

    /// log π(a | s).
    pub fn log_prob(&self, state: &[f64], action: &[f64]) -> f64 {
        let log_norm = self.sigma.ln() + 0.5 * (2.0 * std::f64::consts::PI).ln();
        self.deviations(state, action)
            .iter()
            .map(|z_j| -0.5 * z_j * z_j - log_norm)
            .sum()
    }
}

/// Acts with a [`GaussianPolicy`]: samples in [`ActMode::Explore`], the mean in
/// [`ActMode::Greedy`]. The action is not clipped here; the environment clips what it
/// applies, and the episode keeps the sampled action, so ∇ log π stays exact.
pub struct PolicyActor {
    policy: GaussianPolicy,
    mode: ActMode,
}

impl PolicyActor {
    pub fn new(policy: &GaussianPolicy, mode: ActMode) -> Self {
        Self {
            policy: policy.clone(),
            mode,
        }
    }
}

impl Actor for PolicyActor {
    fn act(&mut self, state: &[f64], rng: &mut dyn RngCore, action: &mut [f64]) {
        self.policy.mean_into(state, action);
        if self.mode == ActMode::Explore {
            for a in action.iter_mut() {
                let noise: f64 = StandardNormal.sample(rng);
                *a += self.policy.sigma * noise;
            }
        }
    }
}

/// (1/E) Σ_episodes Σ_t ∇ log π(a_t | s_t) · weight(episode, t), over [w, log σ].
pub fn policy_gradient(
    policy: &GaussianPolicy,
    episodes: &[Episode],
    weights: &[Vec<f64>],
) -> Vec<f64> {
    let mut gradient = vec![0.0; policy.weights.len() + 1];
    for (episode, episode_weights) in episodes.iter().zip(weights) {
        for (t, &weight) in episode_weights.iter().enumerate() {
            let grad = policy.grad_log_prob(episode.state(t), episode.action(t));
            for (g, d) in gradient.iter_mut().zip(grad) {
                *g += d * weight;
            }
        }
    }
    let n = episodes.len().max(1) as f64;
    gradient.iter_mut().for_each(|g| *g /= n);
    gradient
}

/// Correct the step weights of the episodes collected with the policy one version back.
///
/// A run with `run.policy_lag = 1` lets a worker start episodes of the next batch before
/// the next policy exists (`docs/design.md` §3.2): the batch of version `version` then
/// holds episodes of `version` and of `version − 1`, drawn from `behaviour` (μ) where the
/// gradient is of `policy` (π). Step t of such an episode is weighted by its own
/// importance ratio ρ_t = π(a_t|s_t)/μ(a_t|s_t), capped at `cap` — the truncated weight
/// of IMPALA's policy gradient. The product of the ratios over the steps before t would
/// also correct for the states μ visited, but one version's step already moves it far
/// from 1 over a hundred steps (capped, most of a lagged episode then counts for nothing):
/// the per-step weight trades that part of the correction for a batch that keeps its
/// size. `cap` = 0 leaves the weights as they are (the ablation). Returns how many
/// episodes were corrected.
pub fn correct_for_lag(
    policy: &GaussianPolicy,
    behaviour: Option<&GaussianPolicy>,
    version: u64,
    episodes: &[Episode],
    weights: &mut [Vec<f64>],
    cap: f64,
) -> usize {
    let Some(behaviour) = behaviour.filter(|_| cap > 0.0 && version > 0) else {
        return 0;
    };
    let mut corrected = 0;
    for (episode, episode_weights) in episodes.iter().zip(weights) {
        if episode.policy_version + 1 != version {
            continue;
        }
        corrected += 1;
        for (t, weight) in episode_weights.iter_mut().enumerate() {
            let (state, action) = (episode.state(t), episode.action(t));
            let log_ratio = policy.log_prob(state, action) - behaviour.log_prob(state, action);
            *weight *= log_ratio.exp().min(cap);
        }
    }
    corrected
}

/// The batch's gradient of `policy` at version `version` from its step weights, the
/// weights of the episodes lagging one version corrected first ([`correct_for_lag`], with
/// `config`'s cap; `previous` is the policy of version `version − 1`).
pub fn lag_corrected_gradient(
    policy: &GaussianPolicy,
    previous: Option<&GaussianPolicy>,
    version: u64,
    config: &PolicyConfig,
    episodes: &[Episode],
    mut weights: Vec<Vec<f64>>,
) -> Vec<f64> {
    correct_for_lag(policy, previous, version, episodes, &mut weights, config.importance_cap);
    policy_gradient(policy, episodes, &weights)
}

/// Move `policy` along `gradient` (over [w, log σ]) as `config` says, then set σ for
/// gradient step `next_step` (its schedule, or the learned log σ).
pub fn take_step(
    policy: &mut GaussianPolicy,
    config: &PolicyConfig,
    mut gradient: Vec<f64>,
    next_step: u64,
    adam: &mut Adam,
) {
    if !config.learn_sigma {
        gradient.pop();
        gradient.push(0.0);
    }
    let norm = gradient.iter().map(|g| g * g).sum::<f64>().sqrt();
    if config.adam {
        if !norm.is_finite() {
            return;
        }
        if config.max_grad_norm > 0.0 && norm > config.max_grad_norm {
            let shrink = config.max_grad_norm / norm;
            gradient.iter_mut().for_each(|g| *g *= shrink);
        }
        let settings = AdamSettings {
            learning_rate: config.learning_rate,
            beta1: config.adam_beta1,
            beta2: config.adam_beta2,
            epsilon: config.adam_epsilon,
        };
        let step = adam.step(&gradient, settings);
        let (log_sigma_step, weight_steps) = step.split_last().expect("gradient has log σ");
        for (w, s) in policy.weights.iter_mut().zip(weight_steps) {
            *w += s;
        }
        policy.sigma = if config.learn_sigma {
            (policy.sigma.ln() + log_sigma_step).exp().clamp(1e-6, 1e6)
        } else {
            config.scheduled_sigma(next_step)
        };
        return;
    }
    let scale = if !norm.is_finite() || norm == 0.0 {
        0.0
    } else if config.normalise_steps {
        config.learning_rate / norm
    } else if config.max_grad_norm > 0.0 && norm > config.max_grad_norm {
        config.learning_rate * config.max_grad_norm / norm
    } else {
        config.learning_rate
    };
    let (log_sigma_step, weight_steps) = gradient.split_last().expect("gradient has log σ");
    for (w, g) in policy.weights.iter_mut().zip(weight_steps) {
        *w += scale * g;
    }
    policy.sigma = if config.learn_sigma {
        (policy.sigma.ln() + scale * log_sigma_step)
            .exp()
            .clamp(1e-6, 1e6)
    } else {
        config.scheduled_sigma(next_step)
    };
}

/// REINFORCE's settings (the table `[algorithm]`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Episodes E per gradient step (the paper: 4, compared with 20).
    pub episodes_per_step: usize,
    /// Discount γ of the return-to-go.
    pub discount: f64,
    /// Baseline subtracted from the return-to-go: `none`, `batch-mean` or `time-mean`.
    pub baseline: Baseline,
    /// The Gaussian policy and its step rule.
    pub policy: PolicyConfig,
}

impl Default for Config {
    fn default() -> Self {
        Self {
            episodes_per_step: 4,
            discount: 0.98,
            baseline: Baseline::TimeMean,
            policy: PolicyConfig::default(),
        }
    }
}

impl Config {
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.episodes_per_step == 0 {
            return Err(ConfigError::new(
                "algorithm.episodes_per_step",
                "must be at least 1",
            ));
        }
        check_range("algorithm.discount", self.discount, 0.0, 1.0)?;
        if self.baseline == Baseline::TimeMean && self.episodes_per_step < 2 {
            return Err(ConfigError::new(
                "algorithm.baseline",
                "`time-mean` leaves one episode out and needs episodes_per_step ≥ 2",
            ));
        }
        self.policy.validate()
    }
}

/// The weights G_t − b_t of every step of every episode.
pub fn baselined_returns(returns: &[Vec<f64>], baseline: Baseline) -> Vec<Vec<f64>> {
    match baseline {
        Baseline::None => returns.to_vec(),
        Baseline::BatchMean => {
            let count: usize = returns.iter().map(Vec::len).sum();
            let mean = returns.iter().flatten().sum::<f64>() / count.max(1) as f64;
            returns
                .iter()
                .map(|g| g.iter().map(|r| r - mean).collect())
                .collect()
        }
        Baseline::TimeMean => {
            let horizon = returns.iter().map(Vec::len).max().unwrap_or(0);
            let mut sum = vec![0.0; horizon];
            let mut count = vec![0usize; horizon];
            for g in returns {
                for (t, r) in g.iter().enumerate() {
                    sum[t] += r;
                    count[t] += 1;
                }
            }
            returns
                .iter()
                .map(|g| {
                    g.iter()
                        .enumerate()
                        .map(|(t, r)| {
                            let others = count[t] - 1;
                            let b = if others == 0 {
                                0.0
                            } else {
                                (sum[t] - r) / others as f64
                            };
                            r - b
                        })
                        .collect()
                })
                .collect()
        }
    }
}

/// The REINFORCE learner: owns the policy.
#[derive(Serialize, Deserialize)]
pub struct Reinforce {
    config: Config,
    policy: GaussianPolicy,
    steps: u64,
    /// Adam's moments (untouched without `policy.adam`).
    adam: Adam,
    /// The policy before the last step: lagged episodes were collected with it. Not
    /// checkpointed: a restarted learner's first batches hold no lagged episode.
    #[serde(skip)]
    previous: Option<GaussianPolicy>,
}

impl Reinforce {
    pub fn new(config: &Config, env: &dyn Environment) -> Result<Self, ConfigError> {
        config.validate()?;
        check_env("reinforce", config.policy.features, env)?;
        let policy = GaussianPolicy::zero(
            config.policy.features,
            env.state_dim(),
            env.action_space().dim(),
            config.policy.sigma,
        );
        Ok(Self {
            config: config.clone(),
            policy,
            steps: 0,
            adam: Adam::default(),
            previous: None,
        })
    }

    pub fn policy(&self) -> &GaussianPolicy {
        &self.policy
    }

    /// The gradient estimate of one batch (over [w, log σ]), without taking a step.
    pub fn gradient(&self, episodes: &[Episode]) -> Vec<f64> {
        let gamma = self.config.discount;
        let returns: Vec<Vec<f64>> = episodes
            .iter()
            .map(|e| returns_to_go(&e.rewards, gamma))
            .collect();
        let weights = baselined_returns(&returns, self.config.baseline);
        lag_corrected_gradient(
            &self.policy,
            self.previous.as_ref(),
            self.steps,
            &self.config.policy,
            episodes,
            weights,
        )
    }
}

impl Algorithm for Reinforce {
    const NAME: &'static str = "reinforce";
    type Config = Config;

    fn validate(config: &Config) -> Result<(), ConfigError> {
        config.validate()
    }

    fn build(config: &Config, env: &dyn Environment) -> Result<Self, ConfigError> {
        Self::new(config, env)
    }

    fn batching(config: &Config) -> Batching {
        Batching {
            episodes_per_update: config.episodes_per_step,
            on_policy: true,
        }
    }
}

impl Learner for Reinforce {
    type Snapshot = GaussianPolicy;
    type Actor = PolicyActor;

    fn snapshot(&self) -> GaussianPolicy {
        self.policy.clone()
    }

    fn actor(snapshot: &GaussianPolicy, mode: ActMode) -> PolicyActor {
        PolicyActor::new(snapshot, mode)
    }

    fn check_snapshot(snapshot: &GaussianPolicy, shapes: Shapes) -> Result<(), InvalidState> {
        snapshot.check(shapes)
    }

    fn check_restored(&self, fresh: &Self, stats: &UpdateStats) -> Result<(), InvalidState> {
        self.config.validate()?;
        self.policy.check_like(&fresh.policy)?;
        InvalidState::same("the learner's steps", self.steps, stats.updates)?;
        self.adam.check(self.policy.weights.len() + 1, self.steps)
    }

    fn learn(&mut self, episodes: &[Episode], _rng: &mut dyn RngCore) -> Result<(), LearnError> {
        check_batch(episodes, None)?;
        let gradient = self.gradient(episodes);
        self.steps += 1;
        self.previous = Some(self.policy.clone());
        take_step(
            &mut self.policy,
            &self.config.policy,
            gradient,
            self.steps,
            &mut self.adam,
        );
        Ok(())
    }

    fn basis_size(&self) -> usize {
        0
    }

    fn parameters(&self) -> Vec<f64> {
        self.policy
            .weights
            .iter()
            .copied()
            .chain([self.policy.sigma.ln()])
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::driver::Target;
    use crate::envs::pole::{Config as PoleConfig, Pole};
    use crate::inprocess::train;

    #[test]
    fn lagged_episodes_are_weighted_by_their_capped_per_step_ratios() {
        let policy = |w: f64| GaussianPolicy {
            features: Features::StateBias,
            action_dim: 1,
            weights: vec![w, 0.0],
            sigma: 1.0,
        };
        let (target, behaviour) = (policy(1.0), policy(0.0));
        // Version 3's batch: one episode collected with version 2 (behaviour), one with 3.
        let episode = |version: u64| {
            let mut e = Episode::new(0, version, version, &[1.0], 1);
            e.push(&[2.0], -1.0, &[1.0]); // π favours it: ratio e^{1.5}
            e.push(&[-1.0], -1.0, &[1.0]); // μ favours it: ratio e^{-1.5}
            e
        };
        let episodes = [episode(2), episode(3)];
        let ratio = |a: f64| (target.log_prob(&[1.0], &[a]) - behaviour.log_prob(&[1.0], &[a])).exp();
        let weights = || vec![vec![1.0, 1.0]; 2];
        for (cap, first, second) in [(1.0, 1.0, ratio(-1.0)), (100.0, ratio(2.0), ratio(-1.0))] {
            let mut w = weights();
            let corrected = correct_for_lag(&target, Some(&behaviour), 3, &episodes, &mut w, cap);
            assert_eq!(corrected, 1);
            assert!((w[0][0] - first).abs() < 1e-12, "{cap}: {w:?}");
            assert!((w[0][1] - second).abs() < 1e-12, "{cap}: {w:?}");
            assert_eq!(w[1], vec![1.0, 1.0], "the on-policy episode keeps its weights");
        }
        // No correction without the behaviour policy, or with the cap 0 (the ablation).
        for (behaviour, cap) in [(None, 1.0), (Some(&behaviour), 0.0)] {
            let mut w = weights();
            assert_eq!(correct_for_lag(&target, behaviour, 3, &episodes, &mut w, cap), 0);
            assert_eq!(w, weights());
        }
    }

    #[test]
    fn grad_log_prob_matches_finite_differences() {
        // Two action components, so the rows of W and the shared σ are all exercised.
        let policy = GaussianPolicy {
            features: Features::AngleVelocityBias,
            action_dim: 2,
            weights: vec![-3.0, 0.7, 0.4, 1.1, -0.2, 0.9],
            sigma: 1.7,
        };
        let state = [5.9, -0.8]; // wraps to −0.38
        let action = [1.3, -0.4];
        let analytic = policy.grad_log_prob(&state, &action);
        assert_eq!(analytic.len(), 7);
        let h = 1e-6;
        for (i, &analytic_i) in analytic.iter().enumerate() {
            let shifted = |delta: f64| {
                let mut p = policy.clone();
                if i < p.weights.len() {
                    p.weights[i] += delta;
                } else {
                    p.sigma = (p.sigma.ln() + delta).exp();
                }
                p.log_prob(&state, &action)
            };
            let numeric = (shifted(h) - shifted(-h)) / (2.0 * h);
            assert!(
                (numeric - analytic_i).abs() < 1e-6 * (1.0 + numeric.abs()),
                "component {i}: analytic {analytic_i} vs numeric {numeric}"
            );
        }
    }

    #[test]
    fn time_mean_baseline_leaves_each_episode_out() {
        let returns = vec![vec![3.0, 1.0], vec![5.0], vec![1.0, 3.0]];
        let weights = baselined_returns(&returns, Baseline::TimeMean);
        assert_eq!(weights[0], vec![3.0 - 3.0, 1.0 - 3.0]);
        assert_eq!(weights[1], vec![5.0 - 2.0]);
        assert_eq!(weights[2], vec![1.0 - 4.0, 3.0 - 1.0]);
    }

    #[test]
    fn normalised_steps_have_the_learning_rate_as_length() {
        let config = PolicyConfig {
            learning_rate: 0.5,
            ..PolicyConfig::default()
        };
        let mut policy = GaussianPolicy::zero(Features::AngleVelocityBias, 2, 1, 3.0);
        let mut adam = Adam::default();
        take_step(
            &mut policy,
            &config,
            vec![3.0, 4.0, 0.0, 100.0],
            1,
            &mut adam,
        );
        let expected = [0.3, 0.4, 0.0];
        assert!(policy
            .weights
            .iter()
            .zip(expected)
            .all(|(w, e)| (w - e).abs() < 1e-12));
        assert_eq!(policy.sigma, 3.0, "σ is not learned by default");
        assert_eq!(adam, Adam::default(), "Adam's moments stay untouched");
    }

    #[test]
    fn adam_steps_move_every_weight_by_the_learning_rate_at_first() {
        let config = PolicyConfig {
            learning_rate: 0.1,
            adam: true,
            sigma: 0.5,
            sigma_final: 0.5,
            ..PolicyConfig::default()
        };
        let mut policy = GaussianPolicy::zero(Features::StateBias, 2, 1, 0.5);
        let mut adam = Adam::default();
        // Gradients four orders of magnitude apart move their weights alike.
        take_step(
            &mut policy,
            &config,
            vec![1e-3, -10.0, 0.0, 100.0],
            1,
            &mut adam,
        );
        assert!(
            (policy.weights[0] - 0.1).abs() < 1e-6,
            "{:?}",
            policy.weights
        );
        assert!(
            (policy.weights[1] + 0.1).abs() < 1e-6,
            "{:?}",
            policy.weights
        );
        assert_eq!(policy.weights[2], 0.0);
        assert_eq!(policy.sigma, 0.5);
    }

    #[test]
    fn reinforce_improves_the_zero_policy_on_pole() {
        let config = Config {
            episodes_per_step: 20,
            ..Config::default()
        };
        let env = Pole::new(PoleConfig::default());
        let mut learner = Reinforce::new(&config, &env).unwrap();
        let mut envs: Vec<Box<dyn Environment>> = vec![Box::new(env)];
        let mut returns = Vec::new();
        train(
            &mut learner,
            &config, &mut envs,
            7,
            Target::Updates(30),
            |_, stats| returns.push(stats.mean_return),
        )
        .unwrap();
        let first: f64 = returns[..3].iter().sum::<f64>() / 3.0;
        let last: f64 = returns[returns.len() - 3..].iter().sum::<f64>() / 3.0;
        // The zero policy returns about 14; balancing for 100 steps returns up to 100.
        assert!(first < 25.0 && last > 50.0, "first {first}, last {last}");
        // A balancing policy pushes against the lean and the fall: negative P and D gains.
        assert!(learner.policy().weights[0] < 0.0 && learner.policy().weights[1] < 0.0);
    }
}
