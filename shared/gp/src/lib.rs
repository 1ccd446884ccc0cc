//! Online sparse Gaussian processes: kernels, the Csató–Opper online update with a
//! budget of basis vectors, batch refit and hyperparameter fitting. Pure computation;
//! knows nothing of reinforcement learning, processes or files.
//!
//! ```
//! use gprl_gp::{OnlineGp, SquaredExp, Sparsity};
//! # fn main() -> Result<(), gprl_gp::GpError> {
//! let kernel = SquaredExp::new(vec![0.5, 0.5, 1.0], 1.0)?;
//! let mut gp = OnlineGp::new(kernel, 0.01, Sparsity::Budget { max_basis: 200, novelty_tol: 1e-4 });
//! gp.update(&[0.1, 0.2, 1.0], 0.7)?;
//! let p = gp.predict(&[0.1, 0.2, 1.0]);
//! assert!((p.mean - 0.7).abs() < 0.01 && p.var < 0.02);
//! assert_eq!(gp.basis_len(), 1);
//! # Ok(()) }
//! ```
//!
//! Files: `kernel/` (the [`Kernel`] trait, SE, Matérn 5/2, state-action product),
//! `online.rs` (state, full and reduced update, prediction), `sparsify.rs` (deletion,
//! pruning), `refit.rs` (DTC refit, re-factorisation), `hyper.rs` (marginal
//! likelihood and fitting), `state.rs` (serialisation), `sym.rs` (triangle storage).

mod batch;
mod error;
mod hyper;
pub mod kernel;
mod lbfgs;
mod online;
mod refit;
mod simd;
mod sparsify;
mod state;
mod sym;

pub use error::GpError;
pub use hyper::{
    fit_hyperparameters, log_marginal_likelihood, FitOptions, Fitted, MarginalLikelihood,
};
pub use kernel::{ActionKernel, Kernel, Matern52, SquaredExp, StateAction};
pub use online::{
    OnlineGp, Prediction, Sparsity, Stats, DEFAULT_PRUNE_FRACTION,
    DEFAULT_REFACTOR_EVERY_PER_BASIS, VARIANCE_FLOOR,
};
