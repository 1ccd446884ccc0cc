//! Hyperparameters by maximising the log marginal likelihood of a batch of points
//! (for use between episodes, O(n³)):
//!   log p(y | X, θ) = −½ yᵀK⁻¹y − ½ log|K| − (n/2) log 2π,  K = K_f(θ) + σ0² I,
//! with the analytic gradient ∂/∂θᵢ = ½ tr((ββᵀ − K⁻¹) ∂K/∂θᵢ), β = K⁻¹y.
//!
//! Fitting works in log space (every parameter is positive) inside box bounds: the
//! optimiser sees z with log θ = lo + (hi − lo)·sigmoid(z), so it never leaves the box.

use nalgebra::{Cholesky, DMatrix, DVector, Dyn};

use crate::batch::{check_batch, cholesky_jittered, kernel_matrix};
use crate::kernel::Kernel;
use crate::lbfgs::{minimize, LbfgsOptions};
use crate::GpError;

/// The log marginal likelihood and its gradient with respect to
/// `[kernel.log_params()…, log noise_var]`.
#[derive(Clone, Debug, PartialEq)]
pub struct MarginalLikelihood {
    pub value: f64,
    pub gradient: Vec<f64>,
}

/// log p(y | X) for the kernel and noise variance, with the log-space gradient.
/// `xs` is row-major with `kernel.dim()` values per row.
pub fn log_marginal_likelihood<K: Kernel>(
    kernel: &K,
    noise_var: f64,
    xs: &[f64],
    ys: &[f64],
) -> Result<MarginalLikelihood, GpError> {
    crate::kernel::check_positive("noise_var", noise_var)?;
    check_batch(kernel, xs, ys)?;
    let n = ys.len();
    let d = kernel.dim();
    let mut k = kernel_matrix(kernel, xs);
    for i in 0..n {
        k[(i, i)] += noise_var;
    }
    let chol = cholesky_jittered(k)?;
    let y = DVector::from_column_slice(ys);
    let beta = chol.solve(&y);
    let log_det: f64 = 2.0
        * chol
            .l_dirty()
            .diagonal()
            .iter()
            .map(|v| v.ln())
            .sum::<f64>();
    let value =
        -0.5 * y.dot(&beta) - 0.5 * log_det - 0.5 * n as f64 * (2.0 * std::f64::consts::PI).ln();

    // W = ββᵀ − K⁻¹; gradient i = ½ Σ_jk W_jk ∂K_jk/∂θᵢ (symmetric: off-diagonals twice).
    let k_inv = inverse_lower(&chol);
    let p = kernel.log_params().len();
    let mut gradient = vec![0.0; p + 1];
    let mut dk = vec![0.0; p];
    for i in 0..n {
        let xi = &xs[i * d..(i + 1) * d];
        for j in 0..=i {
            let w = beta[i] * beta[j] - k_inv[(i, j)];
            let weight = if i == j { 0.5 * w } else { w };
            kernel.grad_log_params(xi, &xs[j * d..(j + 1) * d], &mut dk);
            for (g, dkt) in gradient.iter_mut().zip(&dk) {
                *g += weight * dkt;
            }
        }
    }
    // ∂K/∂log σ0² = σ0² I.
    gradient[p] = 0.5
        * noise_var
        * (0..n)
            .map(|i| beta[i] * beta[i] - k_inv[(i, i)])
            .sum::<f64>();
    Ok(MarginalLikelihood { value, gradient })
}

/// The lower triangle (with the diagonal) of K⁻¹ from K's Cholesky factor L: bit for bit
/// what `Cholesky::inverse` puts there, in a third of its work. Column j of the inverse
/// solves L y = e_j, then Lᵀ x = y; rows above j of y are exact zeros, whose steps in the
/// full forward solve add only ±0 to the other rows, and rows j.. of x need only rows
/// j.. of y. The upper triangle is left zero (the gradient reads the lower one).
fn inverse_lower(chol: &Cholesky<f64, Dyn>) -> DMatrix<f64> {
    let l = chol.l_dirty();
    let n = l.nrows();
    let mut inverse = DMatrix::zeros(n, n);
    for j in 0..n {
        let mut column = inverse.column_mut(j);
        column[j] = 1.0;
        // The same operations as nalgebra's solves, on rows j.. only.
        for i in j..n {
            let coeff = column[i] / l[(i, i)];
            column[i] = coeff;
            column
                .rows_range_mut(i + 1..)
                .axpy(-coeff, &l.view_range(i + 1.., i), 1.0);
        }
        for i in (j..n).rev() {
            let dot = l
                .view_range(i + 1.., i)
                .dotc(&column.view_range(i + 1.., 0));
            column[i] = (column[i] - dot) / l[(i, i)];
        }
    }
    inverse
}

/// Box bounds and iteration limits for [`fit_hyperparameters`].
#[derive(Clone, Debug, PartialEq)]
pub struct FitOptions {
    /// (lower, upper) in natural units for every kernel parameter, in
    /// `kernel.log_params()` order; `None`: [`FitOptions::default_bounds`] for each.
    pub kernel_bounds: Option<Vec<(f64, f64)>>,
    /// (lower, upper) for the noise variance.
    pub noise_bounds: (f64, f64),
    pub max_iters: usize,
}

impl FitOptions {
    /// Bounds used for kernel parameters when none are given.
    pub const fn default_bounds() -> (f64, f64) {
        (1e-3, 1e3)
    }
}

impl Default for FitOptions {
    fn default() -> Self {
        FitOptions {
            kernel_bounds: None,
            noise_bounds: (1e-6, 1e2),
            max_iters: 200,
        }
    }
}

/// The fitted hyperparameters.
#[derive(Clone, Debug, PartialEq)]
pub struct Fitted<K> {
    pub kernel: K,
    pub noise_var: f64,
    /// The log marginal likelihood they reach.
    pub log_likelihood: f64,
    pub iterations: usize,
}

/// Maximise the log marginal likelihood over the kernel's parameters and the noise
/// variance, starting from the given ones (which must lie inside the bounds' box;
/// they are clamped into it).
pub fn fit_hyperparameters<K: Kernel>(
    kernel: &K,
    noise_var: f64,
    xs: &[f64],
    ys: &[f64],
    options: &FitOptions,
) -> Result<Fitted<K>, GpError> {
    crate::kernel::check_positive("noise_var", noise_var)?;
    check_batch(kernel, xs, ys)?;
    let p = kernel.log_params().len();
    let mut bounds = match &options.kernel_bounds {
        Some(b) => {
            crate::kernel::check_count(p, b.len())?;
            b.clone()
        }
        None => vec![FitOptions::default_bounds(); p],
    };
    bounds.push(options.noise_bounds);
    let log_bounds: Vec<(f64, f64)> = bounds
        .iter()
        .map(|&(lo, hi)| {
            crate::kernel::check_positive("lower bound", lo)?;
            crate::kernel::check_positive("upper bound", hi)?;
            if lo >= hi {
                return Err(GpError::InvalidHyperparameter {
                    name: "bounds",
                    value: lo,
                    reason: "lower bound must be below the upper bound",
                });
            }
            Ok((lo.ln(), hi.ln()))
        })
        .collect::<Result<_, GpError>>()?;

    let to_log = |z: &[f64]| -> Vec<f64> {
        z.iter()
            .zip(&log_bounds)
            .map(|(zi, (lo, hi))| lo + (hi - lo) / (1.0 + (-zi).exp()))
            .collect()
    };
    let mut start_log = kernel.log_params();
    start_log.push(noise_var.ln());
    let z0: Vec<f64> = start_log
        .iter()
        .zip(&log_bounds)
        .map(|(v, (lo, hi))| {
            let t = ((v - lo) / (hi - lo)).clamp(1e-6, 1.0 - 1e-6);
            (t / (1.0 - t)).ln()
        })
        .collect();

    // Minimise −log p as a function of z.
    let objective = |z: &[f64]| -> Option<(f64, Vec<f64>)> {
        let logs = to_log(z);
        let k = kernel.with_log_params(&logs[..p]).ok()?;
        let ml = log_marginal_likelihood(&k, logs[p].exp(), xs, ys).ok()?;
        let grad = ml
            .gradient
            .iter()
            .zip(z.iter().zip(&log_bounds))
            .map(|(g, (zi, (lo, hi)))| {
                let s = 1.0 / (1.0 + (-zi).exp());
                -g * (hi - lo) * s * (1.0 - s)
            })
            .collect();
        Some((-ml.value, grad))
    };
    let lbfgs = LbfgsOptions {
        max_iters: options.max_iters,
        grad_tol: 1e-6,
        f_tol: 1e-12,
        memory: 10,
    };
    let result = minimize(objective, &z0, lbfgs)
        .ok_or_else(|| GpError::Optimisation("the start point has no finite likelihood".into()))?;
    let logs = to_log(&result.x);
    Ok(Fitted {
        kernel: kernel.with_log_params(&logs[..p])?,
        noise_var: logs[p].exp(),
        log_likelihood: -result.f,
        iterations: result.iters,
    })
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};

    use super::*;
    use crate::kernel::SquaredExp;

    #[test]
    fn the_lower_inverse_is_nalgebras_bit_for_bit() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        for (n, noise) in [(1, 0.1), (2, 0.1), (9, 1e-6), (64, 0.1), (200, 0.01)] {
            let xs: Vec<f64> = (0..n * 3).map(|_| rng.random_range(-1.0..1.0)).collect();
            let kernel = SquaredExp::new(vec![0.3, 1.0, 0.5], 1.0).expect("kernel");
            let mut k = kernel_matrix(&kernel, &xs);
            for i in 0..n {
                k[(i, i)] += noise;
            }
            let chol = cholesky_jittered(k).expect("positive definite");
            let (full, lower) = (chol.inverse(), inverse_lower(&chol));
            for i in 0..n {
                for j in 0..=i {
                    assert_eq!(
                        full[(i, j)].to_bits(),
                        lower[(i, j)].to_bits(),
                        "n = {n}, ({i}, {j}): {} vs {}",
                        full[(i, j)],
                        lower[(i, j)]
                    );
                }
            }
        }
    }
}
