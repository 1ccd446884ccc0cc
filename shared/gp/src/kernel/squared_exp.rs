//! The squared-exponential kernel with ARD lengthscales, the default:
//! k(a, b) = σ_f² · exp(−½ Σᵢ ((aᵢ − bᵢ)/ℓᵢ)²).

use serde::{Deserialize, Serialize};

use super::ard::Ard;
use super::Kernel;
use crate::simd::{dispatch, exp_nonpositive, MulAdd};
use crate::GpError;

/// Squared exponential (RBF) kernel with one lengthscale per input coordinate.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct SquaredExp {
    ard: Ard,
}

impl SquaredExp {
    /// A kernel on `lengthscales.len()` coordinates. Every lengthscale and the signal
    /// variance must be finite and positive.
    pub fn new(lengthscales: Vec<f64>, signal_var: f64) -> Result<Self, GpError> {
        Ok(SquaredExp {
            ard: Ard::new(lengthscales, signal_var)?,
        })
    }

    /// The same lengthscale on every one of `dim` coordinates.
    pub fn isotropic(dim: usize, lengthscale: f64, signal_var: f64) -> Result<Self, GpError> {
        Self::new(vec![lengthscale; dim], signal_var)
    }

    pub fn lengthscales(&self) -> &[f64] {
        &self.ard.lengthscales
    }

    pub fn signal_var(&self) -> f64 {
        self.ard.signal_var
    }
}

impl Kernel for SquaredExp {
    fn dim(&self) -> usize {
        self.ard.dim()
    }

    #[inline]
    fn eval(&self, a: &[f64], b: &[f64]) -> f64 {
        self.ard.signal_var * (-0.5 * self.ard.scaled_sq_dist(a, b)).exp()
    }

    fn diag(&self, _x: &[f64]) -> f64 {
        self.ard.signal_var
    }

    fn eval_rows(&self, rows: &[f64], x: &[f64], out: &mut [f64]) {
        se_rows(
            &self.ard.inv_lengthscales,
            self.ard.signal_var,
            self.dim(),
            rows,
            x,
            out,
        );
    }

    fn squared_exp_parts(&self) -> Option<(&[f64], f64)> {
        Some((&self.ard.inv_lengthscales, self.ard.signal_var))
    }

    fn log_params(&self) -> Vec<f64> {
        self.ard.log_params()
    }

    fn param_names(&self) -> Vec<String> {
        self.ard.param_names()
    }

    fn with_log_params(&self, log_params: &[f64]) -> Result<Self, GpError> {
        Ok(SquaredExp {
            ard: self.ard.with_log_params(log_params)?,
        })
    }

    fn grad_log_params(&self, a: &[f64], b: &[f64], grad: &mut [f64]) {
        // ∂k/∂log ℓᵢ = k · ((aᵢ − bᵢ)/ℓᵢ)², ∂k/∂log σ_f² = k.
        let dim = self.dim();
        self.ard.scaled_sq_terms(a, b, &mut grad[..dim]);
        let k = self.eval(a, b);
        for g in &mut grad[..dim] {
            *g *= k;
        }
        grad[dim] = k;
    }
}

dispatch! {
    /// σ_f² exp(−½ Σᵢ ((rowᵢ − xᵢ)/ℓᵢ)²) for every row of `stride` values, over the
    /// first `inv.len()` coordinates of each (`inv` holds 1/ℓᵢ).
    pub(crate) fn se_rows(inv: &[f64], signal_var: f64, stride: usize, rows: &[f64], x: &[f64], out: &mut [f64]) -> () = se_rows_body
}

#[inline(always)]
fn se_rows_body<F: MulAdd>(
    inv: &[f64],
    signal_var: f64,
    stride: usize,
    rows: &[f64],
    x: &[f64],
    out: &mut [f64],
) {
    let d = inv.len();
    let x = &x[..d];
    for (row, value) in rows.chunks_exact(stride).zip(out.iter_mut()) {
        let mut sum = 0.0;
        for t in 0..d {
            let z = (row[t] - x[t]) * inv[t];
            sum = F::mul_add(z, z, sum);
        }
        *value = sum;
    }
    // Exponentials in a separate, call-free loop over contiguous values: it vectorises.
    for value in out.iter_mut() {
        *value = signal_var * exp_nonpositive::<F>(-0.5 * *value);
    }
}
