//! The Matérn 5/2 kernel with ARD lengthscales: with r² = Σᵢ ((aᵢ − bᵢ)/ℓᵢ)²,
//! k(a, b) = σ_f² · (1 + √5 r + 5r²/3) · exp(−√5 r). Rougher than the SE kernel
//! (twice differentiable sample paths), often a better fit for value functions with kinks.

use serde::{Deserialize, Serialize};

use super::ard::Ard;
use super::Kernel;
use crate::GpError;

const SQRT5: f64 = 2.236_067_977_499_79;

/// Matérn ν = 5/2 kernel with one lengthscale per input coordinate.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct Matern52 {
    ard: Ard,
}

impl Matern52 {
    /// A kernel on `lengthscales.len()` coordinates; all parameters finite and positive.
    pub fn new(lengthscales: Vec<f64>, signal_var: f64) -> Result<Self, GpError> {
        Ok(Matern52 {
            ard: Ard::new(lengthscales, signal_var)?,
        })
    }

    pub fn lengthscales(&self) -> &[f64] {
        &self.ard.lengthscales
    }

    pub fn signal_var(&self) -> f64 {
        self.ard.signal_var
    }

    #[inline]
    fn of_sq_dist(&self, r2: f64) -> f64 {
        let r = r2.sqrt();
        self.ard.signal_var * (1.0 + SQRT5 * r + 5.0 / 3.0 * r2) * (-SQRT5 * r).exp()
    }
}

impl Kernel for Matern52 {
    fn dim(&self) -> usize {
        self.ard.dim()
    }

    #[inline]
    fn eval(&self, a: &[f64], b: &[f64]) -> f64 {
        self.of_sq_dist(self.ard.scaled_sq_dist(a, b))
    }

    fn diag(&self, _x: &[f64]) -> f64 {
        self.ard.signal_var
    }

    fn log_params(&self) -> Vec<f64> {
        self.ard.log_params()
    }

    fn param_names(&self) -> Vec<String> {
        self.ard.param_names()
    }

    fn with_log_params(&self, log_params: &[f64]) -> Result<Self, GpError> {
        Ok(Matern52 {
            ard: self.ard.with_log_params(log_params)?,
        })
    }

    fn grad_log_params(&self, a: &[f64], b: &[f64], grad: &mut [f64]) {
        // dk/dr = −(5/3) σ_f² r (1 + √5 r) e^{−√5 r} and ∂r/∂log ℓᵢ = −tᵢ/r with
        // tᵢ = ((aᵢ − bᵢ)/ℓᵢ)², so ∂k/∂log ℓᵢ = (5/3) σ_f² (1 + √5 r) e^{−√5 r} tᵢ
        // (no singularity at r = 0); ∂k/∂log σ_f² = k.
        let dim = self.dim();
        self.ard.scaled_sq_terms(a, b, &mut grad[..dim]);
        let r2: f64 = grad[..dim].iter().sum();
        let r = r2.sqrt();
        let factor = 5.0 / 3.0 * self.ard.signal_var * (1.0 + SQRT5 * r) * (-SQRT5 * r).exp();
        for g in &mut grad[..dim] {
            *g *= factor;
        }
        grad[dim] = self.of_sq_dist(r2);
    }
}
