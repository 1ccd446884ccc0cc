//! Dense batch helpers on nalgebra for the O(n·m²)/O(n³) operations (refit,
//! re-factorisation, marginal likelihood): kernel matrices and a Cholesky
//! factorisation that adds a little jitter when rounding makes a kernel matrix
//! indefinite.

use nalgebra::{Cholesky, DMatrix, Dyn};

use crate::kernel::Kernel;
use crate::GpError;

/// K(X, X) for the rows of `xs` (row-major, `kernel.dim()` values per row).
pub(crate) fn kernel_matrix<K: Kernel>(kernel: &K, xs: &[f64]) -> DMatrix<f64> {
    let d = kernel.dim();
    let n = xs.len() / d;
    let mut k = DMatrix::zeros(n, n);
    for i in 0..n {
        let xi = &xs[i * d..(i + 1) * d];
        for j in 0..=i {
            let v = kernel.eval(xi, &xs[j * d..(j + 1) * d]);
            k[(i, j)] = v;
            k[(j, i)] = v;
        }
    }
    k
}

/// K(A, X): rows of `a` against rows of `xs`.
pub(crate) fn cross_matrix<K: Kernel>(kernel: &K, a: &[f64], xs: &[f64]) -> DMatrix<f64> {
    let d = kernel.dim();
    let (na, nx) = (a.len() / d, xs.len() / d);
    let mut k = DMatrix::zeros(na, nx);
    for j in 0..nx {
        let xj = &xs[j * d..(j + 1) * d];
        for i in 0..na {
            k[(i, j)] = kernel.eval(&a[i * d..(i + 1) * d], xj);
        }
    }
    k
}

/// Cholesky factor of `m`, retrying with jitter 1e-12, 1e-11, …, 1e-6 times the mean
/// diagonal if rounding made it indefinite.
pub(crate) fn cholesky_jittered(m: DMatrix<f64>) -> Result<Cholesky<f64, Dyn>, GpError> {
    let n = m.nrows();
    let scale = if n == 0 { 1.0 } else { m.trace() / n as f64 };
    if let Some(chol) = Cholesky::new(m.clone()) {
        return Ok(chol);
    }
    let mut jitter = 1e-12 * scale;
    while jitter <= 1e-6 * scale {
        let mut shifted = m.clone();
        for i in 0..n {
            shifted[(i, i)] += jitter;
        }
        if let Some(chol) = Cholesky::new(shifted) {
            return Ok(chol);
        }
        jitter *= 10.0;
    }
    Err(GpError::NotPositiveDefinite)
}

/// Check a batch of points and targets against the kernel.
pub(crate) fn check_batch<K: Kernel>(kernel: &K, xs: &[f64], ys: &[f64]) -> Result<(), GpError> {
    let d = kernel.dim();
    if xs.len() != ys.len() * d {
        return Err(GpError::BatchShape {
            points: xs.len(),
            targets: ys.len(),
            dim: d,
        });
    }
    if ys.is_empty() {
        return Err(GpError::EmptyBatch);
    }
    for x in xs.chunks_exact(d) {
        kernel.check_input(x)?;
    }
    match ys.iter().find(|y| !y.is_finite()) {
        Some(&y) => Err(GpError::NonFiniteTarget(y)),
        None => Ok(()),
    }
}
