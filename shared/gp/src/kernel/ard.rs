//! ARD (one lengthscale per coordinate) parameters shared by the stationary kernels:
//! validated lengthscales, a signal variance, and the scaled squared distance
//! Σᵢ ((aᵢ − bᵢ)/ℓᵢ)² that both the SE and the Matérn kernel are functions of.

use serde::{Deserialize, Serialize};

use super::{check_count, check_positive};
use crate::GpError;

/// The plain, serialised form: what a user writes and what a checkpoint stores.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct ArdSpec {
    pub lengthscales: Vec<f64>,
    pub signal_var: f64,
}

/// Validated ARD parameters with the reciprocal lengthscales kept for speed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "ArdSpec", into = "ArdSpec")]
pub(crate) struct Ard {
    pub lengthscales: Vec<f64>,
    pub signal_var: f64,
    pub inv_lengthscales: Vec<f64>,
}

impl TryFrom<ArdSpec> for Ard {
    type Error = GpError;
    fn try_from(spec: ArdSpec) -> Result<Self, GpError> {
        Ard::new(spec.lengthscales, spec.signal_var)
    }
}

impl From<Ard> for ArdSpec {
    fn from(ard: Ard) -> Self {
        ArdSpec {
            lengthscales: ard.lengthscales,
            signal_var: ard.signal_var,
        }
    }
}

impl Ard {
    pub fn new(lengthscales: Vec<f64>, signal_var: f64) -> Result<Self, GpError> {
        if lengthscales.is_empty() {
            return Err(GpError::InvalidHyperparameter {
                name: "lengthscales",
                value: 0.0,
                reason: "at least one lengthscale is needed",
            });
        }
        for &l in &lengthscales {
            check_positive("lengthscale", l)?;
        }
        check_positive("signal_var", signal_var)?;
        let inv_lengthscales = lengthscales.iter().map(|l| 1.0 / l).collect();
        Ok(Ard {
            lengthscales,
            signal_var,
            inv_lengthscales,
        })
    }

    pub fn dim(&self) -> usize {
        self.lengthscales.len()
    }

    /// Σᵢ ((aᵢ − bᵢ)/ℓᵢ)².
    #[inline]
    pub fn scaled_sq_dist(&self, a: &[f64], b: &[f64]) -> f64 {
        let mut sum = 0.0;
        for ((ai, bi), inv) in a.iter().zip(b).zip(&self.inv_lengthscales) {
            let d = (ai - bi) * inv;
            sum += d * d;
        }
        sum
    }

    /// The per-coordinate terms ((aᵢ − bᵢ)/ℓᵢ)² into `out` (for gradients).
    pub fn scaled_sq_terms(&self, a: &[f64], b: &[f64], out: &mut [f64]) {
        for (((o, ai), bi), inv) in out.iter_mut().zip(a).zip(b).zip(&self.inv_lengthscales) {
            let d = (ai - bi) * inv;
            *o = d * d;
        }
    }

    /// [log ℓ₁, …, log ℓ_d, log σ_f²].
    pub fn log_params(&self) -> Vec<f64> {
        let mut p: Vec<f64> = self.lengthscales.iter().map(|l| l.ln()).collect();
        p.push(self.signal_var.ln());
        p
    }

    pub fn param_names(&self) -> Vec<String> {
        let mut names: Vec<String> = (0..self.dim())
            .map(|i| format!("lengthscale[{i}]"))
            .collect();
        names.push("signal_var".to_string());
        names
    }

    pub fn with_log_params(&self, p: &[f64]) -> Result<Self, GpError> {
        check_count(self.dim() + 1, p.len())?;
        let (ls, sv) = p.split_at(self.dim());
        Ard::new(ls.iter().map(|v| v.exp()).collect(), sv[0].exp())
    }
}
