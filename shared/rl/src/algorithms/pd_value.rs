//! The value function of a fixed PD controller on `pole` (the paper's Fig. 1), two ways:
//!
//! - **fixed-resolution dynamic programming**: policy evaluation on a θ × ω grid,
//!   V(s) ← r(s, π(s)) + γ V(s'), with V(s') read off the grid by bilinear interpolation
//!   (periodic in θ, ω clamped to the grid), swept until it stops changing;
//! - **GP regression on Monte-Carlo returns**: the controller is run from states drawn
//!   uniformly over the grid's box, each labelled with its discounted return, and an exact
//!   GP with SE kernel on [cos θ, sin θ, ω/ω_max] (periodic in θ by construction) is fitted
//!   to them, its hyperparameters by marginal likelihood on a subsample.
//!
//! Both evaluate the infinite-horizon discounted value over the whole circle, without the
//! failure rule (Fig. 1 shows θ ∈ [0, 2π]); the Monte-Carlo returns are cut at a horizon
//! where γᴴ is negligible. [`unit_rmse`] compares the two after scaling each to [0, 1]:
//! value-based methods care about relative values (paper §2).

use std::f64::consts::TAU;

use gprl_gp::{fit_hyperparameters, FitOptions, GpError, OnlineGp, Sparsity, SquaredExp};
use rand::seq::index::sample;
use rand::{Rng, RngCore};

use crate::envs::pole::{wrapped_angle, Pole};

/// u = −kp·θ − kd·ω with θ wrapped to [−π, π) (the environment clips u to its limit).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PdController {
    pub kp: f64,
    pub kd: f64,
}

impl PdController {
    pub fn action(&self, state: [f64; 2]) -> f64 {
        -self.kp * wrapped_angle(state[0]) - self.kd * state[1]
    }
}

/// A θ × ω grid: θ_i = i·2π/n_theta (periodic, 2π is 0 again), ω_j evenly from −ω_max to
/// ω_max. Values are stored θ-major: index i·n_omega + j.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Grid {
    pub n_theta: usize,
    pub n_omega: usize,
    pub omega_max: f64,
}

impl Grid {
    pub fn len(&self) -> usize {
        self.n_theta * self.n_omega
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    pub fn theta(&self, i: usize) -> f64 {
        i as f64 * TAU / self.n_theta as f64
    }

    pub fn omega(&self, j: usize) -> f64 {
        -self.omega_max + j as f64 * 2.0 * self.omega_max / (self.n_omega - 1) as f64
    }

    /// Every grid state, in storage order.
    pub fn states(&self) -> impl Iterator<Item = [f64; 2]> + '_ {
        (0..self.n_theta)
            .flat_map(move |i| (0..self.n_omega).map(move |j| [self.theta(i), self.omega(j)]))
    }

    /// Bilinear interpolation of grid `values` at `state`: periodic in θ, ω clamped.
    pub fn interpolate(&self, values: &[f64], state: [f64; 2]) -> f64 {
        let u = state[0].rem_euclid(TAU) / TAU * self.n_theta as f64;
        let i0 = (u.floor() as usize) % self.n_theta;
        let i1 = (i0 + 1) % self.n_theta;
        let fu = u - u.floor();
        let omega = state[1].clamp(-self.omega_max, self.omega_max);
        let v = (omega + self.omega_max) / (2.0 * self.omega_max) * (self.n_omega - 1) as f64;
        let j0 = (v.floor() as usize).min(self.n_omega - 2);
        let fv = v - j0 as f64;
        let at = |i: usize, j: usize| values[i * self.n_omega + j];
        (1.0 - fu) * ((1.0 - fv) * at(i0, j0) + fv * at(i0, j0 + 1))
            + fu * ((1.0 - fv) * at(i1, j0) + fv * at(i1, j0 + 1))
    }
}

/// Result of the dynamic-programming evaluation.
#[derive(Clone, Debug, PartialEq)]
pub struct DpValues {
    pub values: Vec<f64>,
    pub sweeps: usize,
    /// Largest change in the last sweep.
    pub residual: f64,
}

/// Policy evaluation of `controller` on `grid` by fixed-resolution DP, until a sweep
/// changes no value by more than `tolerance` (or `max_sweeps`).
pub fn dp_values(
    pole: &Pole,
    controller: PdController,
    grid: &Grid,
    gamma: f64,
    tolerance: f64,
    max_sweeps: usize,
) -> DpValues {
    // The model is deterministic: one transition per grid state, computed once.
    let transitions: Vec<([f64; 2], f64, bool)> = grid
        .states()
        .map(|s| pole.transition(s, controller.action(s)))
        .collect();
    let mut values = vec![0.0; grid.len()];
    let mut next_values = vec![0.0; grid.len()];
    let (mut sweeps, mut residual) = (0, f64::INFINITY);
    while sweeps < max_sweeps && residual > tolerance {
        residual = 0.0;
        for (k, &(next, reward, failed)) in transitions.iter().enumerate() {
            let future = if failed {
                0.0
            } else {
                grid.interpolate(&values, next)
            };
            next_values[k] = reward + gamma * future;
            residual = residual.max((next_values[k] - values[k]).abs());
        }
        std::mem::swap(&mut values, &mut next_values);
        sweeps += 1;
    }
    DpValues {
        values,
        sweeps,
        residual,
    }
}

/// The discounted return of `controller` from `start`, over at most `horizon` steps.
pub fn mc_return(
    pole: &Pole,
    controller: PdController,
    start: [f64; 2],
    gamma: f64,
    horizon: usize,
) -> f64 {
    let (mut state, mut total, mut discount) = (start, 0.0, 1.0);
    for _ in 0..horizon {
        let (next, reward, failed) = pole.transition(state, controller.action(state));
        total += discount * reward;
        discount *= gamma;
        state = next;
        if failed {
            break;
        }
    }
    total
}

/// Settings of the GP evaluation.
#[derive(Clone, Debug, PartialEq)]
pub struct GpSettings {
    /// Start states sampled uniformly over the grid's box.
    pub samples: usize,
    /// Monte-Carlo horizon (γᴴ should be negligible).
    pub horizon: usize,
    /// Initial lengthscales of [cos θ, sin θ, ω/ω_max].
    pub lengthscales: Vec<f64>,
    /// Initial noise variance (of standardised returns).
    pub noise_var: f64,
    /// Points of the marginal-likelihood fit (0: keep the initial hyperparameters).
    pub fit_points: usize,
}

impl Default for GpSettings {
    fn default() -> Self {
        Self {
            samples: 800,
            horizon: 400,
            lengthscales: vec![0.5, 0.5, 0.3],
            noise_var: 0.01,
            fit_points: 300,
        }
    }
}

/// The GP evaluation: the fitted values on the grid, and what was fitted.
#[derive(Clone, Debug)]
pub struct GpValues {
    pub values: Vec<f64>,
    /// The sampled states and their Monte-Carlo returns.
    pub samples: Vec<([f64; 2], f64)>,
    pub lengthscales: Vec<f64>,
    pub signal_var: f64,
    pub noise_var: f64,
}

fn gp_input(state: [f64; 2], omega_max: f64) -> [f64; 3] {
    [state[0].cos(), state[0].sin(), state[1] / omega_max]
}

/// Regression of Monte-Carlo returns of `controller` from random states by an exact GP,
/// predicted on `grid`.
pub fn gp_values(
    pole: &Pole,
    controller: PdController,
    grid: &Grid,
    gamma: f64,
    settings: &GpSettings,
    rng: &mut dyn RngCore,
) -> Result<GpValues, GpError> {
    let samples: Vec<([f64; 2], f64)> = (0..settings.samples)
        .map(|_| {
            let state = [
                rng.random_range(0.0..TAU),
                rng.random_range(-grid.omega_max..=grid.omega_max),
            ];
            (
                state,
                mc_return(pole, controller, state, gamma, settings.horizon),
            )
        })
        .collect();
    let n = samples.len().max(1) as f64;
    let mean = samples.iter().map(|s| s.1).sum::<f64>() / n;
    let sd = (samples.iter().map(|s| (s.1 - mean).powi(2)).sum::<f64>() / n)
        .sqrt()
        .max(1e-9);
    let xs: Vec<f64> = samples
        .iter()
        .flat_map(|s| gp_input(s.0, grid.omega_max))
        .collect();
    let ys: Vec<f64> = samples.iter().map(|s| (s.1 - mean) / sd).collect();

    let mut kernel = SquaredExp::new(settings.lengthscales.clone(), 1.0)?;
    let mut noise_var = settings.noise_var;
    if settings.fit_points > 0 {
        let picked = sample(rng, ys.len(), settings.fit_points.min(ys.len()));
        let sub_x: Vec<f64> = picked
            .iter()
            .flat_map(|i| xs[3 * i..3 * i + 3].to_vec())
            .collect();
        let sub_y: Vec<f64> = picked.iter().map(|i| ys[i]).collect();
        let fitted =
            fit_hyperparameters(&kernel, noise_var, &sub_x, &sub_y, &FitOptions::default())?;
        (kernel, noise_var) = (fitted.kernel, fitted.noise_var);
    }
    let mut gp = OnlineGp::try_new(kernel, noise_var, Sparsity::Exact)?;
    for (x, &y) in xs.chunks_exact(3).zip(&ys) {
        gp.update(x, y)?;
    }
    let values = grid
        .states()
        .map(|s| mean + sd * gp.predict_mean(&gp_input(s, grid.omega_max)))
        .collect();
    Ok(GpValues {
        values,
        samples,
        lengthscales: gp.kernel().lengthscales().to_vec(),
        signal_var: gp.kernel().signal_var(),
        noise_var: gp.noise_var(),
    })
}

/// Each of `a` and `b` scaled to [0, 1] by its own minimum and maximum, then the RMSE.
pub fn unit_rmse(a: &[f64], b: &[f64]) -> f64 {
    let unit = |v: &[f64]| {
        let lo = v.iter().cloned().fold(f64::INFINITY, f64::min);
        let hi = v.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        let span = if hi > lo { hi - lo } else { 1.0 };
        v.iter().map(move |x| (x - lo) / span).collect::<Vec<_>>()
    };
    let (ua, ub) = (unit(a), unit(b));
    let sq: f64 = ua.iter().zip(&ub).map(|(x, y)| (x - y).powi(2)).sum();
    (sq / a.len().max(1) as f64).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::envs::pole::Config;
    use rand::rngs::StdRng;
    use rand::SeedableRng;

    fn whole_circle() -> Pole {
        Pole::new(Config {
            failure: false,
            ..Config::default()
        })
    }

    #[test]
    fn interpolation_is_exact_on_nodes_and_periodic_in_theta() {
        let grid = Grid {
            n_theta: 8,
            n_omega: 5,
            omega_max: 2.0,
        };
        let values: Vec<f64> = (0..grid.len()).map(|k| k as f64 * 0.5).collect();
        for (k, s) in grid.states().enumerate() {
            assert!((grid.interpolate(&values, s) - values[k]).abs() < 1e-12);
        }
        // Half way between the last θ column and θ = 2π ≡ 0.
        let s = [grid.theta(7) + TAU / 16.0, grid.omega(2)];
        let expected = 0.5 * (values[7 * 5 + 2] + values[2]);
        assert!((grid.interpolate(&values, s) - expected).abs() < 1e-12);
    }

    #[test]
    fn dp_agrees_with_monte_carlo_returns_of_the_controller() {
        let pole = whole_circle();
        let pd = PdController { kp: 15.0, kd: 4.0 };
        let grid = Grid {
            n_theta: 72,
            n_omega: 41,
            omega_max: 8.0,
        };
        let dp = dp_values(&pole, pd, &grid, 0.98, 1e-6, 5000);
        assert!(dp.residual <= 1e-6, "DP did not converge: {dp:?}");
        // Near upright the controller balances: value near 1/(1 − γ) = 50. Interpolation
        // error of a fixed-resolution grid makes a few percent acceptable.
        for s in [[0.0, 0.0], [0.3, -0.5], [6.0, 1.0], [3.0, 0.0]] {
            let mc = mc_return(&pole, pd, s, 0.98, 600);
            let v = grid.interpolate(&dp.values, s);
            assert!(
                (v - mc).abs() < 0.1 * 50.0,
                "at {s:?}: DP {v}, Monte Carlo {mc}"
            );
        }
        let v_up = grid.interpolate(&dp.values, [0.0, 0.0]);
        let v_down = grid.interpolate(&dp.values, [std::f64::consts::PI, 0.0]);
        assert!(v_up > 45.0 && v_down < v_up);
    }

    #[test]
    fn gp_and_dp_value_functions_agree_after_scaling() {
        let pole = whole_circle();
        let pd = PdController { kp: 15.0, kd: 4.0 };
        let grid = Grid {
            n_theta: 36,
            n_omega: 21,
            omega_max: 8.0,
        };
        let dp = dp_values(&pole, pd, &grid, 0.98, 1e-6, 5000);
        let settings = GpSettings {
            samples: 300,
            fit_points: 0,
            ..GpSettings::default()
        };
        let mut rng = StdRng::seed_from_u64(4);
        let gp = gp_values(&pole, pd, &grid, 0.98, &settings, &mut rng).unwrap();
        let rmse = unit_rmse(&dp.values, &gp.values);
        assert!(rmse < 0.15, "unit-range RMSE {rmse}");
        // And a value function with the wrong shape does not pass that bar.
        let flipped: Vec<f64> = dp.values.iter().map(|v| -v).collect();
        assert!(unit_rmse(&dp.values, &flipped) > 0.3);
    }
}
