//! The typed errors of the crate. Every fallible operation checks its input before it
//! touches any state, so an `Err` always leaves the GP exactly as it was.

use thiserror::Error;

/// Why a GP operation refused its input.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum GpError {
    /// An input point has the wrong number of coordinates for the kernel.
    #[error("input has {got} coordinates, the kernel expects {expected}")]
    DimensionMismatch { expected: usize, got: usize },
    /// A coordinate of an input point is NaN or infinite.
    #[error("input coordinate {index} is not finite ({value})")]
    NonFiniteInput { index: usize, value: f64 },
    /// A target value is NaN or infinite.
    #[error("target value is not finite ({0})")]
    NonFiniteTarget(f64),
    /// A hyperparameter (lengthscale, signal or noise variance, correlation, …) is out of
    /// its range: `name` says which one and `reason` what the range is.
    #[error("hyperparameter {name} = {value} is invalid: {reason}")]
    InvalidHyperparameter {
        name: &'static str,
        value: f64,
        reason: &'static str,
    },
    /// A budget of zero basis vectors was asked for.
    #[error("the basis budget must be at least 1")]
    ZeroBudget,
    /// The novelty tolerance must be finite and in [0, 1).
    #[error("novelty tolerance {0} is invalid: it must be finite and in [0, 1)")]
    InvalidNoveltyTol(f64),
    /// The forgetting factor λ of `C ← λC` must be in [0, 1].
    #[error("forgetting factor {0} is invalid: it must be in [0, 1]")]
    InvalidForgetting(f64),
    /// Points and targets of a batch operation do not line up.
    #[error("batch has {points} values of points for {targets} targets at dimension {dim}")]
    BatchShape {
        points: usize,
        targets: usize,
        dim: usize,
    },
    /// A batch operation needs at least one point.
    #[error("the batch of points is empty")]
    EmptyBatch,
    /// A basis index outside the basis.
    #[error("basis index {index} is out of range (basis size {len})")]
    BasisIndex { index: usize, len: usize },
    /// A batch operation needs a basis, and the GP has none yet.
    #[error("the GP has no basis vectors yet")]
    EmptyBasis,
    /// A kernel matrix was not positive definite even with jitter.
    #[error("the kernel matrix is not positive definite")]
    NotPositiveDefinite,
    /// A saved state that does not describe a valid GP.
    #[error("invalid saved GP state: {0}")]
    InvalidState(String),
    /// A parameter vector of the wrong length for the kernel.
    #[error("expected {expected} kernel parameters, got {got}")]
    ParameterCount { expected: usize, got: usize },
    /// The hyperparameter optimiser failed.
    #[error("hyperparameter optimisation failed: {0}")]
    Optimisation(String),
}
