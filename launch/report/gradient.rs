//! Why GP-REINFORCE learns faster: its gradient estimates at the zero policy, compared
//! with the true gradient (REINFORCE over very many episodes) by their cosine; and the
//! wall time of one GP-REINFORCE gradient step. The estimators are the pole presets with
//! overrides, as the runs are.

use std::time::Instant;

use anyhow::{bail, Context, Result};
use gprl_rl::algorithm::ActMode;
use gprl_rl::algorithms::gp_reinforce::GpReinforce;
use gprl_rl::algorithms::reinforce::{GaussianPolicy, PolicyActor, Reinforce};
use gprl_rl::algorithms::AlgorithmConfig;
use gprl_rl::env::Environment;
use gprl_rl::episode::Episode;
use gprl_rl::rollout::run_seeded_episodes;
use gprl_rl::seeding::{self, Stream};

use super::page::{table, Page};
use super::stats::mean;
use super::Scale;
use crate::config::{self, Overrides};

/// (label, README label, preset, overrides).
const ESTIMATORS: [(&str, Option<&str>, &str, &[&str]); 8] = [
    (
        "REINFORCE(E = 4)",
        Some("REINFORCE(4)"),
        "pole-reinforce",
        &[],
    ),
    (
        "REINFORCE(E = 20)",
        Some("REINFORCE(20)"),
        "pole-reinforce",
        &["algorithm.episodes_per_step=20"],
    ),
    (
        "GP-REINFORCE(E = 4), paper form",
        Some("the paper's form"),
        "pole-gp-reinforce",
        &["algorithm.form=paper"],
    ),
    (
        "GP-REINFORCE(E = 4), GP baseline",
        None,
        "pole-gp-reinforce",
        &[],
    ),
    (
        "… m = 0 (pure critic)",
        None,
        "pole-gp-reinforce",
        &["algorithm.return_steps=0"],
    ),
    (
        "… m = 1000 (Monte Carlo Q, GP only as baseline)",
        None,
        "pole-gp-reinforce",
        &["algorithm.return_steps=1000"],
    ),
    (
        "… hyperparameters fitted by marginal likelihood",
        None,
        "pole-gp-reinforce",
        &["algorithm.fit_hyperparameters=true"],
    ),
    (
        "… the GP kept across steps",
        None,
        "pole-gp-reinforce",
        &["algorithm.keep_gp=true"],
    ),
];

/// Seed of the episodes behind the true gradient.
const TRUTH_SEED: u64 = 999_999;

/// One gradient estimator.
enum Estimator {
    Reinforce(Box<Reinforce>),
    Gp(Box<GpReinforce>),
}

impl Estimator {
    fn new(preset: &str, sets: &[&str], env: &dyn Environment) -> Result<(Self, usize)> {
        let overrides = Overrides {
            set: sets.iter().map(|s| (*s).to_owned()).collect(),
            ..Overrides::default()
        };
        let config = config::resolve(preset, &overrides)?;
        Ok(match config.algorithm {
            AlgorithmConfig::Reinforce(c) => {
                let e = c.episodes_per_step;
                (Self::Reinforce(Box::new(Reinforce::new(&c, env)?)), e)
            }
            AlgorithmConfig::GpReinforce(c) => {
                let e = c.episodes_per_step;
                (Self::Gp(Box::new(GpReinforce::new(&c, env)?)), e)
            }
            other => bail!("{preset}: {} has no policy gradient", other.name()),
        })
    }

    fn policy(&self) -> &GaussianPolicy {
        match self {
            Self::Reinforce(r) => r.policy(),
            Self::Gp(g) => g.policy(),
        }
    }

    /// The weight components of the gradient estimate of `batch` (σ is fixed).
    fn gradient(&mut self, batch: &[Episode], seed: u64) -> Result<Vec<f64>> {
        let mut gradient = match self {
            Self::Reinforce(r) => r.gradient(batch),
            Self::Gp(g) => {
                let mut rng = seeding::rng(seed, Stream::Learn, 0, 0);
                g.gradient(batch, &mut rng)
                    .context("GP-REINFORCE gradient")?
            }
        };
        gradient.pop();
        Ok(gradient)
    }
}

/// `count` episodes of `policy` (exploring) from the run seed `seed`.
fn episodes(
    env: &mut dyn Environment,
    policy: &GaussianPolicy,
    seed: u64,
    count: u64,
) -> Result<Vec<Episode>> {
    run_seeded_episodes(
        env,
        || PolicyActor::new(policy, ActMode::Explore),
        seed,
        Stream::Reset,
        count,
    )
    .context("collect episodes")
}

fn cosine(a: &[f64], b: &[f64]) -> f64 {
    let dot: f64 = a.iter().zip(b).map(|(x, y)| x * y).sum();
    let norm = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
    dot / (norm(a) * norm(b))
}

pub fn write(page: &mut Page, scale: Scale) -> Result<()> {
    let batches = scale.pick(200, 10);
    let truth_episodes = scale.pick(100_000, 2_000);
    let mut env = config::resolve("pole-reinforce", &Overrides::default())?.make_env()?;
    let (truth_estimator, _) = Estimator::new("pole-reinforce", &[], env.as_ref())?;
    let zero = truth_estimator.policy().clone();
    let mut truth_estimator = truth_estimator;
    let truth_batch = episodes(env.as_mut(), &zero, TRUTH_SEED, truth_episodes)?;
    let truth = truth_estimator.gradient(&truth_batch, 0)?;
    page.heading(3, "The mechanism: gradient estimates at the zero policy");
    page.text(&format!(
        "{batches} independent batches at w = 0 per estimator; the cosine of each estimate \
         (weight components) to the true gradient, estimated by REINFORCE from {truth_episodes} \
         episodes (g ≈ [{}]). Sd over batches (population).",
        truth
            .iter()
            .map(|g| format!("{g:.3}"))
            .collect::<Vec<_>>()
            .join(", ")
    ));
    let mut rows = Vec::new();
    let mut by_label = Vec::new();
    for (label, readme_label, preset, sets) in ESTIMATORS {
        let (mut estimator, per_batch) = Estimator::new(preset, sets, env.as_ref())?;
        let values = (0..batches)
            .map(|b| {
                let batch = episodes(env.as_mut(), &zero, b, per_batch as u64)?;
                Ok(cosine(&estimator.gradient(&batch, b)?, &truth))
            })
            .collect::<Result<Vec<f64>>>()?;
        let m = mean(&values);
        let population_sd =
            (values.iter().map(|v| (v - m).powi(2)).sum::<f64>() / values.len() as f64).sqrt();
        rows.push(vec![
            label.to_owned(),
            format!("{m:.3}"),
            format!("{population_sd:.3}"),
        ]);
        by_label.push((readme_label, m));
    }
    page.block(
        "pole-cosines",
        &table(&["estimator", "mean cosine", "sd"], &rows),
    );
    let gp = by_label[3].1;
    let others: Vec<String> = by_label
        .iter()
        .filter_map(|(label, m)| label.map(|l| format!("{m:.3} for {l}")))
        .collect();
    page.block(
        "pole-cosine",
        &format!(
            "The gain is the GP used as a state-value baseline V(s) = f(s, μ(s)): the gradient \
             estimate's mean cosine to the true gradient at the zero policy is {gp:.3} with it, \
             against {}.",
            match others.as_slice() {
                [a, b, c] => format!("{a}, {b} and {c}"),
                _ => others.join(", "),
            }
        ),
    );

    // The wall time of one gradient step, on batches of a mid-training policy (long
    // episodes: up to 100 steps each).
    let steps = scale.pick(500, 20);
    let (mut estimator, per_batch) = Estimator::new("pole-gp-reinforce", &[], env.as_ref())?;
    let policy = GaussianPolicy {
        weights: vec![-15.0, -4.0, 0.0],
        ..estimator.policy().clone()
    };
    let batches: Vec<Vec<Episode>> = (0..steps)
        .map(|s| episodes(env.as_mut(), &policy, s, per_batch as u64))
        .collect::<Result<_>>()?;
    let points: usize = batches.iter().flatten().map(Episode::len).sum();
    let started = Instant::now();
    for (s, batch) in batches.iter().enumerate() {
        estimator.gradient(batch, s as u64)?;
    }
    let seconds = started.elapsed().as_secs_f64();
    page.heading(3, "Speed of one GP-REINFORCE(E = 4) gradient step");
    page.text(&format!(
        "{:.2} ms per gradient step (wall time, mean of {steps}; {:.0} state-action pairs per \
         step; the critic's training on the batch, its predictions and the gradient), measured \
         during this report on the shared machine. `cargo bench -p gprl-rl --bench pole_step` \
         measures it beside REINFORCE's step.",
        1e3 * seconds / steps as f64,
        points as f64 / steps as f64
    ));
    Ok(())
}
