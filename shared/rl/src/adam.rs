//! Adam (Kingma and Ba, 2015) for gradient *ascent*: the step rule the Gaussian policies
//! can take instead of normalised steps (`algorithm.policy.adam = true`). Per parameter it
//! divides the step by a running estimate of the gradient's scale, so that parameters whose
//! features differ by orders of magnitude (a MuJoCo state's positions and velocities) move
//! at comparable rates.

use serde::{Deserialize, Serialize};

use crate::algorithm::InvalidState;

/// The moment estimates, kept by the learner (and its checkpoint) between steps.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Adam {
    first: Vec<f64>,
    second: Vec<f64>,
    steps: u64,
}

/// Adam's constants (the `[algorithm.policy]` keys `adam_beta1`, `adam_beta2`,
/// `adam_epsilon`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdamSettings {
    pub learning_rate: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub epsilon: f64,
}

impl Adam {
    /// The invariants of moments restored from a checkpoint, for `parameters` parameters
    /// after the learner's `steps` steps.
    pub fn check(&self, parameters: usize, steps: u64) -> Result<(), InvalidState> {
        let len = self.first.len();
        InvalidState::unless(
            self.second.len() == len && (len == 0 || len == parameters),
            || {
                format!(
                    "adam holds {len} and {} moments for {parameters} parameters",
                    self.second.len()
                )
            },
        )?;
        InvalidState::finite("adam.first", &self.first)?;
        InvalidState::finite("adam.second", &self.second)?;
        InvalidState::unless(self.second.iter().all(|v| *v >= 0.0), || {
            "adam.second holds a negative second moment".to_owned()
        })?;
        InvalidState::unless(self.steps <= steps, || {
            format!("adam took {} steps of the learner's {steps}", self.steps)
        })
    }

    /// The step to add to the parameters for `gradient` (ascent: along the gradient).
    pub fn step(&mut self, gradient: &[f64], settings: AdamSettings) -> Vec<f64> {
        if self.first.len() != gradient.len() {
            self.first = vec![0.0; gradient.len()];
            self.second = vec![0.0; gradient.len()];
            self.steps = 0;
        }
        self.steps += 1;
        let AdamSettings {
            learning_rate,
            beta1,
            beta2,
            epsilon,
        } = settings;
        let t = i32::try_from(self.steps).unwrap_or(i32::MAX);
        let (correct1, correct2) = (1.0 - beta1.powi(t), 1.0 - beta2.powi(t));
        gradient
            .iter()
            .zip(self.first.iter_mut().zip(&mut self.second))
            .map(|(&g, (m, v))| {
                *m = beta1 * *m + (1.0 - beta1) * g;
                *v = beta2 * *v + (1.0 - beta2) * g * g;
                learning_rate * (*m / correct1) / ((*v / correct2).sqrt() + epsilon)
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SETTINGS: AdamSettings = AdamSettings {
        learning_rate: 0.1,
        beta1: 0.9,
        beta2: 0.999,
        epsilon: 1e-8,
    };

    #[test]
    fn the_first_step_is_the_learning_rate_along_each_gradient_sign() {
        let mut adam = Adam::default();
        let step = adam.step(&[1e-3, -50.0, 0.0], SETTINGS);
        assert!((step[0] - 0.1).abs() < 1e-6 && (step[1] + 0.1).abs() < 1e-9);
        assert_eq!(step[2], 0.0);
    }

    #[test]
    fn it_climbs_a_badly_scaled_quadratic() {
        // f(x) = −(x₀ − 1)² − 1000 (x₁ + 2)²: scales three orders apart.
        let mut x = [0.0, 0.0];
        let mut adam = Adam::default();
        for _ in 0..2000 {
            let gradient = [-2.0 * (x[0] - 1.0), -2000.0 * (x[1] + 2.0)];
            let step = adam.step(&gradient, SETTINGS);
            x[0] += step[0];
            x[1] += step[1];
        }
        assert!(
            (x[0] - 1.0).abs() < 1e-2 && (x[1] + 2.0).abs() < 1e-2,
            "{x:?}"
        );
    }
}
