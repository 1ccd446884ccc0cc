//! Serialisation of the whole GP state — kernel, noise variance, sparsity settings,
//! basis, α, C, Q and counters — as plain serde data. C and Q travel as packed lower
//! triangles (half the bytes of the square buffers), and loading validates every
//! shape, so a corrupt checkpoint is an error, never a broken GP. The values are
//! stored bit for bit, so a save/load round trip gives bit-identical predictions.

use serde::de::{DeserializeOwned, Error as _};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::kernel::Kernel;
use crate::online::{validate_config, OnlineGp, Scratch, Sparsity, Stats, MAX_PREALLOCATED};
use crate::sym::SymMatrix;
use crate::GpError;

#[derive(Serialize)]
struct StateRef<'a, K> {
    kernel: &'a K,
    noise_var: f64,
    sparsity: Sparsity,
    prune_tol: f64,
    refactor_every: u64,
    basis: &'a [f64],
    alpha: &'a [f64],
    c_packed: Vec<f64>,
    q_packed: Vec<f64>,
    stats: Stats,
}

#[derive(Deserialize)]
struct State<K> {
    kernel: K,
    noise_var: f64,
    sparsity: Sparsity,
    prune_tol: f64,
    refactor_every: u64,
    basis: Vec<f64>,
    alpha: Vec<f64>,
    c_packed: Vec<f64>,
    q_packed: Vec<f64>,
    stats: Stats,
}

impl<K: Kernel + Serialize> Serialize for OnlineGp<K> {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        StateRef {
            kernel: &self.kernel,
            noise_var: self.noise_var,
            sparsity: self.sparsity,
            prune_tol: self.prune_tol,
            refactor_every: self.refactor_every,
            basis: &self.basis,
            alpha: &self.alpha,
            c_packed: self.c.to_packed(),
            q_packed: self.q.to_packed(),
            stats: self.stats,
        }
        .serialize(serializer)
    }
}

impl<K: Kernel> OnlineGp<K> {
    /// How many more `f64` values the serialised state holds once the basis is full than
    /// it holds now (a basis vector's inputs and α, and C's and Q's packed rows); `None`
    /// without a budget, whose basis has no bound.
    pub fn serialized_growth(&self) -> Option<usize> {
        let Sparsity::Budget { max_basis, .. } = self.sparsity else {
            return None;
        };
        let values = |m: usize| m * (self.kernel.dim() + 1) + m * (m + 1);
        Some(values(max_basis).saturating_sub(values(self.basis_len())))
    }
}

impl<'de, K: Kernel + DeserializeOwned> Deserialize<'de> for OnlineGp<K> {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        let state = State::<K>::deserialize(deserializer)?;
        state.into_gp().map_err(D::Error::custom)
    }
}

impl<K: Kernel> State<K> {
    fn into_gp(self) -> Result<OnlineGp<K>, String> {
        validate_config(self.noise_var, &self.sparsity).map_err(|e| e.to_string())?;
        let m = self.alpha.len();
        let d = self.kernel.dim();
        if self.basis.len() != m * d {
            return Err(format!(
                "{} basis values for {m} vectors of dimension {d}",
                self.basis.len()
            ));
        }
        let capacity = match self.sparsity {
            Sparsity::Exact => m.max(16),
            Sparsity::Budget { max_basis, .. } => {
                if m > max_basis {
                    return Err(format!("{m} basis vectors exceed the budget {max_basis}"));
                }
                max_basis.saturating_add(1).min(MAX_PREALLOCATED).max(m)
            }
        };
        let c = SymMatrix::from_packed(m, &self.c_packed, capacity)
            .ok_or_else(|| format!("C has {} values for m = {m}", self.c_packed.len()))?;
        let q = match self.sparsity {
            Sparsity::Exact if self.q_packed.is_empty() => SymMatrix::with_capacity(0),
            Sparsity::Exact => return Err("exact mode keeps no Q".to_string()),
            Sparsity::Budget { .. } => SymMatrix::from_packed(m, &self.q_packed, capacity)
                .ok_or_else(|| format!("Q has {} values for m = {m}", self.q_packed.len()))?,
        };
        let all_finite = [&self.basis, &self.alpha, &self.c_packed, &self.q_packed]
            .iter()
            .all(|v| v.iter().all(|x| x.is_finite()));
        if !all_finite {
            return Err("non-finite values in the state".to_string());
        }
        if !(self.prune_tol.is_finite() && (0.0..1.0).contains(&self.prune_tol)) {
            return Err(format!(
                "prune tolerance {} is not in [0, 1)",
                self.prune_tol
            ));
        }
        Ok(OnlineGp {
            kernel: self.kernel,
            noise_var: self.noise_var,
            sparsity: self.sparsity,
            prune_tol: self.prune_tol,
            refactor_every: self.refactor_every,
            basis: self.basis,
            alpha: self.alpha,
            c,
            q,
            stats: self.stats,
            config_error: None,
            scratch: Scratch::default(),
        })
    }
}

impl<K: Kernel> OnlineGp<K> {
    /// Check what a decoded state must satisfy beyond the shapes that loading checks: its
    /// counters agree with each other and with the basis, the posterior variance is not
    /// negative at any basis point (C is a covariance correction, not any symmetric
    /// matrix), and, in budget mode, Q is the inverse of the basis' kernel matrix. A state
    /// this GP wrote itself always passes; one with changed values mostly does not.
    ///
    /// It costs O(m³) for m basis vectors (tens of milliseconds at m = 300): a check for
    /// a state that a learner will go on from, not for every copy that is only read.
    pub fn check_state(&self) -> Result<(), GpError> {
        let invalid = |reason: String| Err(GpError::InvalidState(reason));
        let m = self.basis_len();
        let stats = self.stats;
        if stats.full_updates.checked_add(stats.reduced_updates) != Some(stats.updates) {
            return invalid(format!(
                "{} updates are not {} full + {} reduced",
                stats.updates, stats.full_updates, stats.reduced_updates
            ));
        }
        // Every basis vector came in by a full update; a removal follows an update (a
        // point added and dropped at once counts as reduced, its deletion still counts).
        if m as u64 > stats.full_updates
            || stats.deletions.saturating_add(stats.prunings) > stats.updates
        {
            return invalid(format!(
                "{m} basis vectors from {} full updates, {} deletions and {} prunings in {} \
                 updates",
                stats.full_updates, stats.deletions, stats.prunings, stats.updates
            ));
        }
        let d = self.dim();
        let c_scale = self.c_scale();
        let mut k = vec![0.0; m];
        let mut ck = vec![0.0; m];
        let mut diag = vec![0.0; m];
        for i in 0..m {
            let x = &self.basis[i * d..(i + 1) * d];
            self.kernel.eval_rows(&self.basis, x, &mut k);
            let prior = self.kernel.diag(x);
            // k(x, x) + kᵀCk, with a tolerance for the rounding of m-term sums.
            let scale = prior + k.iter().map(|v| v.abs()).sum::<f64>().powi(2) * c_scale;
            let variance = prior + self.c.quad_form(&k);
            if variance.is_nan() || variance < -1e-6 * scale {
                return invalid(format!(
                    "the posterior variance at basis point {i} is {variance:.3e} (negative)"
                ));
            }
            if self.q.len() == m && m > 0 {
                // Row i of Q K_B must be row i of the identity.
                self.q.mul_vec(&k, &mut ck, &mut diag);
                let row_scale = ck.iter().map(|v| v.abs()).fold(1.0, f64::max);
                for (j, &v) in ck.iter().enumerate() {
                    let expected = if i == j { 1.0 } else { 0.0 };
                    let error = (v - expected).abs();
                    if error.is_nan() || error > 1e-4 * row_scale {
                        return invalid(format!(
                            "Q is not the inverse of the basis kernel matrix \
                             ((Q K)[{j}][{i}] = {v:.6e})"
                        ));
                    }
                }
            }
        }
        Ok(())
    }

    /// The largest |C_ij|: the scale of kᵀCk's rounding.
    fn c_scale(&self) -> f64 {
        let m = self.basis_len();
        (0..m)
            .flat_map(|i| (0..=i).map(move |j| (i, j)))
            .map(|(i, j)| self.c.get(i, j).abs())
            .fold(0.0, f64::max)
    }
}
