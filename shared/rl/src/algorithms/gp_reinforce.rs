//! GP-REINFORCE (the paper's §3.2): episodic REINFORCE whose Monte-Carlo returns are
//! replaced by an m-step return bootstrapped from a Gaussian-process critic.
//!
//! One gradient step, from the E episodes of the current policy:
//!
//! 1. Every visited state-action pair x_t = [φ(s_t) without bias, clip(a_t)/a_max, t/T]
//!    is labelled with its discounted return-to-go G_t, standardised over the batch.
//! 2. An online sparse GP f (SE kernel with one lengthscale per input, i.e. the product
//!    of a state, an action and a time kernel) is trained on those pairs — fresh each
//!    step as in the paper, or kept across steps with forgetting (`keep_gp`).
//! 3. Q^m(s_t, a_t) = Σ_{i<m} γⁱ r_{t+i} + γᵐ f(s_{t+m}, a_{t+m}); nothing counts beyond
//!    the episode's last step, so m = 0 is the pure GP critic and m ≥ H Monte Carlo.
//! 4. The weight of ∇ log π(a_t | s_t) in the REINFORCE sum is
//!    - `advantage` (default): Q^m(s_t, a_t) − V(s_t), with V(s) = f(s, μ(s)) the same GP
//!      at the policy's mean action. This state-value baseline is where the whole gain
//!      comes from (docs/design.md §6.5);
//!    - `paper`: Q^m(s_t, a_t) minus REINFORCE's own baseline (`baseline`), the paper
//!      as written, which gains little over plain REINFORCE.
//! 5. The step itself is REINFORCE's ([`take_step`]).
//!
//! Options the paper leaves open: the GP's hyperparameters can be fitted by marginal
//! likelihood on a subsample of each batch (`fit_hyperparameters`), and the GP can be kept
//! across gradient steps instead of starting afresh (`keep_gp`, the paper's future work),
//! its covariance shrunk by `forgetting` before each batch so old-policy data fade.

use gprl_gp::{fit_hyperparameters, FitOptions, OnlineGp, Sparsity, SquaredExp};
use rand::seq::index::sample;
use rand::RngCore;
use serde::{Deserialize, Serialize};

use crate::adam::Adam;
use crate::algorithm::{
    check_batch, ActMode, Algorithm, Batching, InvalidState, LearnError, Learner, Shapes,
};
use crate::driver::UpdateStats;
use crate::algorithms::reinforce::{
    baselined_returns, check_env, lag_corrected_gradient, take_step, Baseline, Features, GaussianPolicy,
    PolicyActor, PolicyConfig,
};
use crate::config::{check_positive, check_range, ConfigError};
use crate::env::{ActionSpace, Environment};
use crate::episode::Episode;
use crate::returns::{m_step_return, returns_to_go};

/// What multiplies ∇ log π in the gradient sum.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Form {
    /// Q^m(s, a) − V(s), V(s) = f(s, μ(s)): the GP as critic and as baseline.
    Advantage,
    /// Q^m(s, a) minus REINFORCE's baseline: the paper as written.
    Paper,
}

/// GP-REINFORCE's settings (the table `[algorithm]`, policy in `[algorithm.policy]`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Episodes E per gradient step (the paper: 4).
    pub episodes_per_step: usize,
    /// Discount γ of returns and of the m-step return.
    pub discount: f64,
    /// `advantage` (Q^m − V, V from the same GP) or `paper` (Q^m minus `baseline`).
    pub form: Form,
    /// REINFORCE's baseline subtracted from Q^m in the `paper` form (`none`, `batch-mean`,
    /// `time-mean`); unused in the `advantage` form.
    pub baseline: Baseline,
    /// m of the m-step return: rewards summed before bootstrapping from the GP (0 = pure
    /// GP critic; at least the episode length = Monte Carlo).
    pub return_steps: usize,
    /// SE lengthscales of the GP inputs: one per policy feature except the bias (for
    /// `pole`: wrapped θ, ω), then the action clip(a)/a_max, then (if `time_scale` > 0)
    /// the time t/time_scale.
    pub lengthscales: Vec<f64>,
    /// Signal variance of the SE kernel (labels are standardised, so 1 fits).
    pub signal_var: f64,
    /// Noise variance σ0² of the labels (in standardised units).
    pub noise_var: f64,
    /// Time input t/time_scale (the step limit is a natural scale: returns-to-go shrink
    /// towards the horizon); 0 leaves time out.
    pub time_scale: f64,
    /// Basis budget of the online sparse GP (0 = exact GP, every point a basis vector).
    pub budget: usize,
    /// Novelty tolerance: a point whose residual variance given the basis is below this
    /// fraction of its prior variance does not join the basis.
    pub novelty_tol: f64,
    /// After the online pass, refit α and C on the final basis from all of the batch's
    /// points in one batch (undoes what online deletion loses).
    pub refit: bool,
    /// Fit lengthscales, signal and noise variance by marginal likelihood each step, on a
    /// random subsample of the batch (the prototype found this hurts: the GP memorises
    /// each episode's returns).
    pub fit_hyperparameters: bool,
    /// Size of that subsample.
    pub fit_points: usize,
    /// Keep the GP across gradient steps instead of training a fresh one each step.
    pub keep_gp: bool,
    /// With `keep_gp`: C ← forgetting·C before every batch (1 = no forgetting).
    pub forgetting: f64,
    /// The Gaussian policy and its step rule.
    pub policy: PolicyConfig,
}

impl Default for Config {
    fn default() -> Self {
        Self {
            episodes_per_step: 4,
            discount: 0.98,
            form: Form::Advantage,
            baseline: Baseline::TimeMean,
            return_steps: 5,
            lengthscales: vec![0.3, 1.0, 1.0, 0.2],
            signal_var: 1.0,
            noise_var: 0.1,
            time_scale: 100.0,
            budget: 50,
            novelty_tol: 0.05,
            refit: false,
            fit_hyperparameters: false,
            fit_points: 200,
            keep_gp: false,
            forgetting: 0.5,
            // Its gradient directions are better than REINFORCE's, so it takes longer
            // steps (docs/pole.md: the step-size sweep).
            policy: PolicyConfig {
                learning_rate: 4.0,
                ..PolicyConfig::default()
            },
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
        if self.form == Form::Paper
            && self.baseline == Baseline::TimeMean
            && self.episodes_per_step < 2
        {
            return Err(ConfigError::new(
                "algorithm.baseline",
                "`time-mean` leaves one episode out and needs episodes_per_step ≥ 2",
            ));
        }
        for &l in &self.lengthscales {
            check_positive("algorithm.lengthscales", l)?;
        }
        // With [wrapped θ, ω, 1] features the input count is known without the
        // environment (`new` checks the general case).
        let time = usize::from(self.time_scale > 0.0);
        if self.policy.features == Features::AngleVelocityBias
            && self.lengthscales.len() != 3 + time
        {
            return Err(ConfigError::new(
                "algorithm.lengthscales",
                format!(
                    "needs {} values (wrapped θ, ω, action{}), got {}",
                    3 + time,
                    if time == 1 { ", time" } else { "" },
                    self.lengthscales.len()
                ),
            ));
        }
        check_positive("algorithm.signal_var", self.signal_var)?;
        check_positive("algorithm.noise_var", self.noise_var)?;
        check_range("algorithm.time_scale", self.time_scale, 0.0, 1e9)?;
        check_range("algorithm.novelty_tol", self.novelty_tol, 0.0, 0.999)?;
        if self.fit_hyperparameters && self.fit_points < 2 {
            return Err(ConfigError::new(
                "algorithm.fit_points",
                "must be at least 2",
            ));
        }
        check_range("algorithm.forgetting", self.forgetting, 0.0, 1.0)?;
        self.policy.validate()
    }

    fn sparsity(&self) -> Sparsity {
        if self.budget == 0 {
            Sparsity::Exact
        } else {
            Sparsity::Budget {
                max_basis: self.budget,
                novelty_tol: self.novelty_tol,
            }
        }
    }
}

/// The GP critic and the affine map between its standardised labels and returns.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct Critic {
    gp: OnlineGp<SquaredExp>,
    label_mean: f64,
    label_scale: f64,
}

impl Critic {
    /// The predicted return at input `x`.
    fn value(&self, x: &[f64]) -> f64 {
        self.label_mean + self.label_scale * self.gp.predict_mean(x)
    }
}

/// The GP-REINFORCE learner: owns the policy (and, with `keep_gp`, the critic).
#[derive(Serialize, Deserialize)]
pub struct GpReinforce {
    config: Config,
    policy: GaussianPolicy,
    /// The environment's action box: GP action inputs are clip(a)/a_max per component.
    action_low: Vec<f64>,
    action_high: Vec<f64>,
    steps: u64,
    /// Adam's moments (untouched without `policy.adam`).
    adam: Adam,
    /// The critic of the last gradient step: trained on further with `keep_gp`, else
    /// only kept to answer `state_value`.
    critic: Option<Critic>,
    /// Basis size of the last critic.
    last_basis: usize,
    /// The policy before the last step: lagged episodes were collected with it (see
    /// [`lag_corrected_gradient`]). Not checkpointed: a restarted learner's first batches hold no
    /// lagged episode.
    #[serde(skip)]
    previous: Option<GaussianPolicy>,
}

/// What the critic says about every step of one episode.
#[derive(Clone, Debug, PartialEq)]
pub struct Critique {
    /// f(s_t, a_t): the GP's return estimate at the action taken.
    pub q_hat: Vec<f64>,
    /// Q^m(s_t, a_t) = Σ_{i<m} γⁱ r_{t+i} + γᵐ f(s_{t+m}, a_{t+m}).
    pub q_m: Vec<f64>,
    /// V(s_t) = f(s_t, μ(s_t)): the GP at the policy's mean action.
    pub value: Vec<f64>,
}

/// Per-step GP inputs of one episode: at the taken action and at the policy mean.
struct EpisodeInputs {
    taken: Vec<f64>,
    mean_action: Vec<f64>,
}

impl GpReinforce {
    pub fn new(config: &Config, env: &dyn Environment) -> Result<Self, ConfigError> {
        config.validate()?;
        check_env("gp-reinforce", config.policy.features, env)?;
        let ActionSpace::Continuous { low, high } = env.action_space() else {
            unreachable!("check_env accepts continuous actions only");
        };
        let action_dim = low.len();
        let policy = GaussianPolicy::zero(
            config.policy.features,
            env.state_dim(),
            action_dim,
            config.policy.sigma,
        );
        let features = config.policy.features.len(env.state_dim());
        let inputs = features - 1 + action_dim + usize::from(config.time_scale > 0.0);
        if config.lengthscales.len() != inputs {
            return Err(ConfigError::new(
                "algorithm.lengthscales",
                format!(
                    "needs {inputs} values (state features, {action_dim} action component(s){}), got {}",
                    if config.time_scale > 0.0 {
                        ", time"
                    } else {
                        ""
                    },
                    config.lengthscales.len()
                ),
            ));
        }
        // Build the kernel once here so that a bad value fails before anything runs.
        SquaredExp::new(config.lengthscales.clone(), config.signal_var)
            .map_err(|e| ConfigError::new("algorithm.lengthscales", e.to_string()))?;
        Ok(Self {
            config: config.clone(),
            policy,
            action_low: low,
            action_high: high,
            steps: 0,
            adam: Adam::default(),
            critic: None,
            last_basis: 0,
            previous: None,
        })
    }

    pub fn policy(&self) -> &GaussianPolicy {
        &self.policy
    }

    /// Number of GP inputs.
    fn input_dim(&self) -> usize {
        self.config.lengthscales.len()
    }

    /// Append the GP input for `state`, `action` at step `t` to `out`.
    fn push_input(&self, out: &mut Vec<f64>, state: &[f64], action: &[f64], t: usize) {
        let phi = self.policy.features.of(state);
        out.extend_from_slice(&phi[..phi.len() - 1]);
        for ((&a, &low), &high) in action.iter().zip(&self.action_low).zip(&self.action_high) {
            // An unbounded component is not scaled.
            let a_max = low.abs().max(high.abs());
            let a_max = if a_max.is_finite() && a_max > 0.0 {
                a_max
            } else {
                1.0
            };
            out.push(a.clamp(low, high) / a_max);
        }
        if self.config.time_scale > 0.0 {
            out.push(t as f64 / self.config.time_scale);
        }
    }

    fn inputs(&self, episode: &Episode) -> EpisodeInputs {
        let d = self.input_dim();
        let mut taken = Vec::with_capacity(episode.len() * d);
        let mut mean_action = Vec::with_capacity(episode.len() * d);
        for t in 0..episode.len() {
            let state = episode.state(t);
            self.push_input(&mut taken, state, episode.action(t), t);
            self.push_input(&mut mean_action, state, &self.policy.mean(state), t);
        }
        EpisodeInputs { taken, mean_action }
    }

    /// Train the critic on `xs` (row-major) labelled with the returns `ys`: a fresh GP,
    /// or the kept one after forgetting.
    fn train_critic(
        &mut self,
        xs: &[f64],
        ys: &[f64],
        rng: &mut dyn RngCore,
    ) -> Result<Critic, LearnError> {
        let model = |e: gprl_gp::GpError| LearnError::Model(Box::new(e));
        let kept = if self.config.keep_gp {
            self.critic.take()
        } else {
            None
        };
        let mut critic = match kept {
            Some(mut critic) => {
                critic
                    .gp
                    .scale_covariance(self.config.forgetting)
                    .map_err(model)?;
                critic
            }
            None => {
                // Standardise with this batch's statistics (kept critics keep the first
                // batch's, so that old and new labels share one scale).
                let n = ys.len().max(1) as f64;
                let mean = ys.iter().sum::<f64>() / n;
                let var = ys.iter().map(|y| (y - mean).powi(2)).sum::<f64>() / n;
                let scale = if var.sqrt() > 1e-9 { var.sqrt() } else { 1.0 };
                let mut kernel =
                    SquaredExp::new(self.config.lengthscales.clone(), self.config.signal_var)
                        .map_err(model)?;
                let mut noise_var = self.config.noise_var;
                if self.config.fit_hyperparameters {
                    (kernel, noise_var) =
                        self.fitted_hyperparameters(kernel, noise_var, xs, ys, mean, scale, rng)?;
                }
                Critic {
                    gp: OnlineGp::try_new(kernel, noise_var, self.config.sparsity())
                        .map_err(model)?,
                    label_mean: mean,
                    label_scale: scale,
                }
            }
        };
        let d = self.input_dim();
        let labels: Vec<f64> = ys
            .iter()
            .map(|y| (y - critic.label_mean) / critic.label_scale)
            .collect();
        for (x, &y) in xs.chunks_exact(d).zip(&labels) {
            critic.gp.update(x, y).map_err(model)?;
        }
        if self.config.refit {
            critic.gp.refit(xs, &labels).map_err(model)?;
        }
        Ok(critic)
    }

    /// Marginal-likelihood fit of the kernel and noise on a random subsample.
    #[allow(clippy::too_many_arguments)]
    fn fitted_hyperparameters(
        &self,
        kernel: SquaredExp,
        noise_var: f64,
        xs: &[f64],
        ys: &[f64],
        mean: f64,
        scale: f64,
        rng: &mut dyn RngCore,
    ) -> Result<(SquaredExp, f64), LearnError> {
        let d = self.input_dim();
        let n = ys.len();
        let picked = sample(rng, n, self.config.fit_points.min(n));
        let mut sub_x = Vec::with_capacity(picked.len() * d);
        let mut sub_y = Vec::with_capacity(picked.len());
        for i in picked {
            sub_x.extend_from_slice(&xs[i * d..(i + 1) * d]);
            sub_y.push((ys[i] - mean) / scale);
        }
        let fitted =
            fit_hyperparameters(&kernel, noise_var, &sub_x, &sub_y, &FitOptions::default())
                .map_err(|e| LearnError::Model(Box::new(e)))?;
        Ok((fitted.kernel, fitted.noise_var))
    }

    /// Train the critic on a batch and compute, for every step of every episode, the
    /// critic's f(s_t, a_t), the m-step return Q^m(s_t, a_t) and V(s_t) = f(s_t, μ(s_t)).
    /// With `keep_gp` the trained critic is kept for the next batch.
    pub fn critique(
        &mut self,
        episodes: &[Episode],
        rng: &mut dyn RngCore,
    ) -> Result<Vec<Critique>, LearnError> {
        let gamma = self.config.discount;
        let inputs: Vec<EpisodeInputs> = episodes.iter().map(|e| self.inputs(e)).collect();
        let returns: Vec<Vec<f64>> = episodes
            .iter()
            .map(|e| returns_to_go(&e.rewards, gamma))
            .collect();
        let xs: Vec<f64> = inputs
            .iter()
            .flat_map(|i| i.taken.iter().copied())
            .collect();
        let ys: Vec<f64> = returns.iter().flatten().copied().collect();
        let critic = self.train_critic(&xs, &ys, rng)?;
        self.last_basis = critic.gp.basis_len();

        let d = self.input_dim();
        let m = self.config.return_steps;
        let critiques = episodes
            .iter()
            .zip(&inputs)
            .map(|(episode, input)| {
                let q_hat: Vec<f64> = input
                    .taken
                    .chunks_exact(d)
                    .map(|x| critic.value(x))
                    .collect();
                let value: Vec<f64> = input
                    .mean_action
                    .chunks_exact(d)
                    .map(|x| critic.value(x))
                    .collect();
                // `terminated = true`: nothing counts beyond the last step, as in the
                // paper and as in the Monte-Carlo labels.
                let q_m = (0..episode.len())
                    .map(|t| m_step_return(&episode.rewards, true, t, m, gamma, |k| q_hat[k]))
                    .collect();
                Critique { q_hat, q_m, value }
            })
            .collect();
        self.critic = Some(critic);
        Ok(critiques)
    }

    /// The gradient estimate of one batch (over [w, log σ]) without taking a step.
    pub fn gradient(
        &mut self,
        episodes: &[Episode],
        rng: &mut dyn RngCore,
    ) -> Result<Vec<f64>, LearnError> {
        let critiques = self.critique(episodes, rng)?;
        let weights: Vec<Vec<f64>> = match self.config.form {
            Form::Advantage => critiques
                .iter()
                .map(|c| c.q_m.iter().zip(&c.value).map(|(q, v)| q - v).collect())
                .collect(),
            Form::Paper => {
                let q_m: Vec<Vec<f64>> = critiques.into_iter().map(|c| c.q_m).collect();
                baselined_returns(&q_m, self.config.baseline)
            }
        };
        Ok(lag_corrected_gradient(
            &self.policy,
            self.previous.as_ref(),
            self.steps,
            &self.config.policy,
            episodes,
            weights,
        ))
    }
}

impl Algorithm for GpReinforce {
    const NAME: &'static str = "gp-reinforce";
    const RENAMED_KEYS: &'static [(&'static str, &'static str)] =
        &[("m", "return_steps"), ("max_basis", "budget")];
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

    /// The critic's V(s) = f(s, μ(s)), once an update has trained one.
    fn keeps_state_value(_config: &Config) -> bool {
        true
    }
}

impl Learner for GpReinforce {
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
        InvalidState::same(
            "the critic's input dimension (algorithm.lengthscales)",
            self.input_dim(),
            fresh.input_dim(),
        )?;
        self.policy.check_like(&fresh.policy)?;
        InvalidState::same("the action box's low", &self.action_low, &fresh.action_low)?;
        InvalidState::same("the action box's high", &self.action_high, &fresh.action_high)?;
        InvalidState::same("the learner's steps", self.steps, stats.updates)?;
        self.adam.check(self.policy.weights.len() + 1, self.steps)?;
        let Some(critic) = &self.critic else {
            return InvalidState::same("the last critic's basis size", self.last_basis, 0);
        };
        InvalidState::same("the critic's input dimension", critic.gp.dim(), self.input_dim())?;
        InvalidState::same(
            "the critic's sparsity",
            critic.gp.sparsity(),
            self.config.sparsity(),
        )?;
        InvalidState::same(
            "the last critic's basis size",
            self.last_basis,
            critic.gp.basis_len(),
        )?;
        InvalidState::finite("the critic's label scaling", &[critic.label_mean])?;
        InvalidState::unless(
            critic.label_scale.is_finite() && critic.label_scale > 0.0,
            || format!("the critic's label scale {} is not positive", critic.label_scale),
        )?;
        critic
            .gp
            .check_state()
            .map_err(|err| InvalidState(format!("the critic's GP: {err}")))
    }

    fn learn(&mut self, episodes: &[Episode], rng: &mut dyn RngCore) -> Result<(), LearnError> {
        check_batch(episodes, None)?;
        let gradient = self.gradient(episodes, rng)?;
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
        self.last_basis
    }

    /// V(s) = f(s, μ(s)) at the start of an episode (t = 0), from the last critic.
    fn state_value(&self, state: &[f64]) -> Option<f64> {
        let critic = self.critic.as_ref()?;
        let mut x = Vec::with_capacity(self.input_dim());
        self.push_input(&mut x, state, &self.policy.mean(state), 0);
        Some(critic.value(&x))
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
    use crate::evaluation::evaluate;
    use crate::inprocess::train;
    use crate::seeding::{self, Stream};

    /// Two hand-made episodes of `pole`-shaped states: one terminated after 3 steps, one
    /// truncated after 4.
    fn hand_made() -> Vec<Episode> {
        let mut a = Episode::new(0, 0, 0, &[0.1, 0.0], 1);
        a.push(&[1.0], 0.9, &[0.2, 0.5]);
        a.push(&[-2.0], 0.7, &[0.5, 1.0]);
        a.push(&[0.5], 0.2, &[1.6, 2.0]);
        a.terminated = true;
        let mut b = Episode::new(0, 1, 0, &[6.2, -0.3], 1);
        b.push(&[3.0], 1.0, &[6.25, 0.1]);
        b.push(&[-1.0], 1.0, &[6.27, 0.2]);
        b.push(&[0.0], 0.95, &[0.01, 0.3]);
        b.push(&[2.0], 0.9, &[0.05, 0.2]);
        vec![a, b]
    }

    fn learner(return_steps: usize) -> GpReinforce {
        let config = Config {
            return_steps,
            ..Config::default()
        };
        GpReinforce::new(&config, &Pole::new(PoleConfig::default())).unwrap()
    }

    #[test]
    fn m_step_returns_on_hand_made_episodes() {
        let episodes = hand_made();
        let gamma = Config::default().discount;
        let mut rng = seeding::rng(1, Stream::Learn, 0, 0);
        let close = |a: f64, b: f64| (a - b).abs() < 1e-9;

        // m = 0: the critic's own estimates.
        let c0 = learner(0).critique(&episodes, &mut rng).unwrap();
        for c in &c0 {
            assert!(c.q_m.iter().zip(&c.q_hat).all(|(q, f)| close(*q, *f)));
        }
        // The critic is trained on the returns-to-go (3.7 down to 0.9 in the second
        // episode): with noise it smooths them, but it must follow them down.
        let g = returns_to_go(&episodes[1].rewards, gamma);
        assert!(
            c0[1]
                .q_hat
                .iter()
                .zip(&g)
                .all(|(f, g)| (f - g).abs() < 0.75),
            "{c0:?}"
        );
        assert!(c0[1].q_hat.windows(2).all(|w| w[0] > w[1]), "{c0:?}");

        // m = 1: one reward, then the critic at the next step; the last step has nothing
        // beyond it (terminated or truncated alike).
        let c1 = learner(1).critique(&episodes, &mut rng).unwrap();
        for (c, e) in c1.iter().zip(&episodes) {
            let h = e.len();
            for t in 0..h - 1 {
                assert!(close(c.q_m[t], e.rewards[t] + gamma * c.q_hat[t + 1]));
            }
            assert!(close(c.q_m[h - 1], e.rewards[h - 1]));
        }

        // m = H: the Monte-Carlo return-to-go.
        let ch = learner(4).critique(&episodes, &mut rng).unwrap();
        for (c, e) in ch.iter().zip(&episodes) {
            let g = returns_to_go(&e.rewards, gamma);
            assert!(c.q_m.iter().zip(&g).all(|(q, g)| close(*q, *g)));
        }

        // V is f at the policy's mean action (0 for the zero policy), not at the action
        // taken (1.0 in the first step).
        assert_ne!(c0[0].value[0], c0[0].q_hat[0]);
    }

    fn trained(seed: u64, steps: u64) -> (GpReinforce, Vec<f64>) {
        let env = Pole::new(PoleConfig::default());
        let mut learner = GpReinforce::new(&Config::default(), &env).unwrap();
        let mut envs: Vec<Box<dyn Environment>> = vec![Box::new(env)];
        let mut returns = Vec::new();
        train(
            &mut learner,
            &Config::default(), &mut envs,
            seed,
            Target::Updates(steps),
            |_, stats| returns.push(stats.mean_return),
        )
        .unwrap();
        (learner, returns)
    }

    #[test]
    fn runs_are_deterministic_per_seed() {
        let (a, _) = trained(11, 3);
        let (b, _) = trained(11, 3);
        let (c, _) = trained(12, 3);
        assert_eq!(a.parameters(), b.parameters());
        assert_ne!(a.parameters(), c.parameters());
    }

    #[test]
    fn gp_reinforce_learns_to_balance_within_a_few_dozen_steps() {
        let env = Pole::new(PoleConfig::default());
        let (learner, _) = trained(3, 25);
        let zero = GpReinforce::new(&Config::default(), &env).unwrap();
        let mut eval_env = Pole::new(PoleConfig::default());
        let before = evaluate(&zero, &mut eval_env, 50).unwrap().mean_return;
        let after = evaluate(&learner, &mut eval_env, 50).unwrap().mean_return;
        // The zero policy returns about 14 (falls after ~18 steps); in the study the
        // default reaches about 98 within 10 steps on every seed.
        assert!(before < 20.0, "zero policy {before}");
        assert!(after > 70.0, "after 25 steps {after}");
    }

    #[test]
    fn the_kept_critic_with_forgetting_and_the_fit_both_run() {
        let episodes = hand_made();
        let env = Pole::new(PoleConfig::default());
        let config = Config {
            keep_gp: true,
            forgetting: 0.5,
            ..Config::default()
        };
        let mut kept = GpReinforce::new(&config, &env).unwrap();
        let mut rng = seeding::rng(1, Stream::Learn, 0, 0);
        kept.gradient(&episodes, &mut rng).unwrap();
        let first_basis = kept.basis_size();
        kept.gradient(&episodes, &mut rng).unwrap();
        assert!(kept.basis_size() >= first_basis);
        assert!(kept.state_value(&[0.0, 0.0]).is_some_and(f64::is_finite));

        let config = Config {
            fit_hyperparameters: true,
            fit_points: 5,
            ..Config::default()
        };
        let mut fitted = GpReinforce::new(&config, &env).unwrap();
        let g = fitted.gradient(&episodes, &mut rng).unwrap();
        assert!(g.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn mismatched_lengthscales_are_refused() {
        let env = Pole::new(PoleConfig::default());
        let config = Config {
            lengthscales: vec![1.0, 1.0],
            ..Config::default()
        };
        let err = GpReinforce::new(&config, &env).err().unwrap();
        assert_eq!(err.key, "algorithm.lengthscales");
    }
}
