//! Batch operations on the current basis: re-factorising Q = K_B⁻¹ (washes out the
//! rounding that thousands of rank-1 updates accumulate) and the **refit** of α and C
//! from a set of points in one batch, which undoes what online deletion loses.
//!
//! The refit is the projected-process (DTC) posterior on the basis B: with
//! K_B = K(B, B), K_BX = K(B, X) and Σ = (K_B + σ0⁻² K_BX K_XB)⁻¹,
//!   mean(x) = k(B, x)ᵀ α with α = σ0⁻² Σ K_BX y,
//!   var(x) = k* − kᵀ K_B⁻¹ k + kᵀ Σ k, so C = Σ − K_B⁻¹.
//! Cost O(n·m²) for K_BX K_XB plus O(m³) for the factorisations.

use nalgebra::{DMatrix, DVector};

use crate::batch::{check_batch, cholesky_jittered, cross_matrix, kernel_matrix};
use crate::kernel::Kernel;
use crate::online::{OnlineGp, Sparsity};
use crate::GpError;

impl<K: Kernel> OnlineGp<K> {
    /// Recompute Q = K_B⁻¹ from the basis (budget mode; exact mode keeps no Q and
    /// returns at once). O(m³); the automatic schedule is `set_refactor_every`.
    pub fn refactor(&mut self) -> Result<(), GpError> {
        if self.sparsity == Sparsity::Exact || self.basis_len() == 0 {
            return Ok(());
        }
        let kb = kernel_matrix(&self.kernel, &self.basis);
        let inverse = cholesky_jittered(kb)?.inverse();
        self.q.fill_from(self.basis_len(), |i, j| {
            0.5 * (inverse[(i, j)] + inverse[(j, i)])
        });
        self.stats.refactorisations += 1;
        self.stats.changes_since_refactor = 0;
        Ok(())
    }

    /// Replace α and C by the DTC posterior on the current basis given the points `xs`
    /// (row-major, `dim()` values per row) with targets `ys`; also refreshes Q. The
    /// basis is kept as it is. On error the GP is unchanged.
    pub fn refit(&mut self, xs: &[f64], ys: &[f64]) -> Result<(), GpError> {
        if let Some(err) = &self.config_error {
            return Err(err.clone());
        }
        check_batch(&self.kernel, xs, ys)?;
        let m = self.basis_len();
        if m == 0 {
            return Err(GpError::EmptyBasis);
        }
        let kb = kernel_matrix(&self.kernel, &self.basis);
        let kbx = cross_matrix(&self.kernel, &self.basis, xs);
        let inv_noise = 1.0 / self.noise_var;
        let a: DMatrix<f64> = &kb + (&kbx * kbx.transpose()) * inv_noise;
        let a_chol = cholesky_jittered(a)?;
        let kb_inv = cholesky_jittered(kb)?.inverse();
        let sigma = a_chol.inverse();
        let alpha = a_chol.solve(&(&kbx * DVector::from_column_slice(ys))) * inv_noise;

        self.alpha.clear();
        self.alpha.extend(alpha.iter());
        let sym = |mat: &DMatrix<f64>, i: usize, j: usize| 0.5 * (mat[(i, j)] + mat[(j, i)]);
        self.c
            .fill_from(m, |i, j| sym(&sigma, i, j) - sym(&kb_inv, i, j));
        if self.sparsity != Sparsity::Exact {
            self.q.fill_from(m, |i, j| sym(&kb_inv, i, j));
            self.stats.refactorisations += 1;
            self.stats.changes_since_refactor = 0;
        }
        Ok(())
    }
}
