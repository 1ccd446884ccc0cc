//! Covariance functions behind one trait.
//!
//! A [`Kernel`] knows its input dimension, evaluates k(a, b), and exposes its
//! hyperparameters in log space together with the derivative of k with respect to each
//! of them, which is what marginal-likelihood fitting needs. Three families are here:
//! squared exponential with ARD lengthscales (the default), Matérn 5/2 with ARD
//! lengthscales, and the product kernel for state-action inputs.

mod ard;
mod matern52;
mod squared_exp;
mod state_action;

pub use matern52::Matern52;
pub use squared_exp::SquaredExp;
pub use state_action::{ActionKernel, StateAction};

use crate::GpError;

/// A positive-definite covariance function on points of `dim()` coordinates.
///
/// Implementations must be cheap to clone and must give `eval(a, b) == eval(b, a)`.
pub trait Kernel: Clone + std::fmt::Debug + Send + Sync {
    /// Number of coordinates of an input point.
    fn dim(&self) -> usize;

    /// k(a, b). Both slices have `dim()` coordinates (not checked here: callers check
    /// once per point with [`Kernel::check_input`]).
    fn eval(&self, a: &[f64], b: &[f64]) -> f64;

    /// k(x, x), the prior variance at x.
    fn diag(&self, x: &[f64]) -> f64 {
        self.eval(x, x)
    }

    /// k(bᵢ, x) for every row bᵢ of `rows` (row-major, `dim()` values per row) into `out`.
    fn eval_rows(&self, rows: &[f64], x: &[f64], out: &mut [f64]) {
        for (row, value) in rows.chunks_exact(self.dim()).zip(out.iter_mut()) {
            *value = self.eval(row, x);
        }
    }

    /// For a squared-exponential kernel: its reciprocal lengthscales and signal variance,
    /// so that a product with another SE factor can be evaluated as one SE (one `exp`
    /// per point; see [`StateAction`]). `None` for every other kernel.
    fn squared_exp_parts(&self) -> Option<(&[f64], f64)> {
        None
    }

    /// Refuse a point of the wrong dimension or with a non-finite coordinate.
    fn check_input(&self, x: &[f64]) -> Result<(), GpError> {
        if x.len() != self.dim() {
            return Err(GpError::DimensionMismatch {
                expected: self.dim(),
                got: x.len(),
            });
        }
        match x.iter().position(|v| !v.is_finite()) {
            Some(index) => Err(GpError::NonFiniteInput {
                index,
                value: x[index],
            }),
            None => Ok(()),
        }
    }

    /// The hyperparameters that fitting may change, as logarithms.
    fn log_params(&self) -> Vec<f64>;

    /// Human-readable names of [`Kernel::log_params`], same order.
    fn param_names(&self) -> Vec<String>;

    /// The same kernel with new log-space hyperparameters (validated).
    fn with_log_params(&self, log_params: &[f64]) -> Result<Self, GpError>;

    /// ∂k(a, b)/∂(log θᵢ) for every hyperparameter θᵢ of [`Kernel::log_params`] into `grad`.
    fn grad_log_params(&self, a: &[f64], b: &[f64], grad: &mut [f64]);
}

/// Check that a hyperparameter is finite and strictly positive.
pub(crate) fn check_positive(name: &'static str, value: f64) -> Result<f64, GpError> {
    if value.is_finite() && value > 0.0 {
        Ok(value)
    } else {
        Err(GpError::InvalidHyperparameter {
            name,
            value,
            reason: "must be finite and > 0",
        })
    }
}

/// Check that a parameter vector has the expected length.
pub(crate) fn check_count(expected: usize, got: usize) -> Result<(), GpError> {
    if expected == got {
        Ok(())
    } else {
        Err(GpError::ParameterCount { expected, got })
    }
}
