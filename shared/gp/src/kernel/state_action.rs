//! The product kernel for state-action inputs (paper, ref. 12):
//! k((s, a), (s', a')) = k_s(s, s') · k_a(a, a').
//!
//! An input point is the state coordinates followed by the action coordinates. The
//! action part carries no signal variance of its own (the state kernel's is the only
//! one, so the product has no redundant scale). It is either a unit-variance SE kernel
//! on continuous action coordinates or a kernel on discrete actions (their index as
//! one coordinate): 1 for equal actions, a fixed correlation ρ ∈ [0, 1) between
//! different ones (ρ = 0 makes the actions independent GPs sharing hyperparameters).

use serde::{Deserialize, Serialize};

use super::ard::Ard;
use super::squared_exp::se_rows;
use super::{check_count, Kernel, SquaredExp};
use crate::GpError;

/// The action factor of a [`StateAction`] kernel.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "ActionSpec", into = "ActionSpec")]
pub struct ActionKernel {
    part: ActionPart,
}

#[derive(Clone, Debug, PartialEq)]
enum ActionPart {
    /// exp(−½ Σ ((aᵢ − a'ᵢ)/ℓᵢ)²); the `Ard` signal variance is fixed at 1.
    Continuous(Ard),
    /// 1 if a == a', else ρ.
    Discrete { correlation: f64 },
}

/// The serialised form of an [`ActionKernel`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
enum ActionSpec {
    Continuous { lengthscales: Vec<f64> },
    Discrete { correlation: f64 },
}

impl TryFrom<ActionSpec> for ActionKernel {
    type Error = GpError;
    fn try_from(spec: ActionSpec) -> Result<Self, GpError> {
        match spec {
            ActionSpec::Continuous { lengthscales } => ActionKernel::continuous(lengthscales),
            ActionSpec::Discrete { correlation } => ActionKernel::discrete(correlation),
        }
    }
}

impl From<ActionKernel> for ActionSpec {
    fn from(kernel: ActionKernel) -> Self {
        match kernel.part {
            ActionPart::Continuous(ard) => ActionSpec::Continuous {
                lengthscales: ard.lengthscales,
            },
            ActionPart::Discrete { correlation } => ActionSpec::Discrete { correlation },
        }
    }
}

impl ActionKernel {
    /// Unit-variance SE kernel on `lengthscales.len()` continuous action coordinates.
    pub fn continuous(lengthscales: Vec<f64>) -> Result<Self, GpError> {
        Ok(ActionKernel {
            part: ActionPart::Continuous(Ard::new(lengthscales, 1.0)?),
        })
    }

    /// Kernel on a discrete action index: 1 on equal actions, `correlation` ∈ [0, 1)
    /// between different ones.
    pub fn discrete(correlation: f64) -> Result<Self, GpError> {
        if !(correlation.is_finite() && (0.0..1.0).contains(&correlation)) {
            return Err(GpError::InvalidHyperparameter {
                name: "action correlation",
                value: correlation,
                reason: "must be in [0, 1)",
            });
        }
        Ok(ActionKernel {
            part: ActionPart::Discrete { correlation },
        })
    }

    /// Number of action coordinates (1 for a discrete action).
    pub fn dim(&self) -> usize {
        match &self.part {
            ActionPart::Continuous(ard) => ard.dim(),
            ActionPart::Discrete { .. } => 1,
        }
    }

    #[inline]
    fn eval(&self, a: &[f64], b: &[f64]) -> f64 {
        match &self.part {
            ActionPart::Continuous(ard) => (-0.5 * ard.scaled_sq_dist(a, b)).exp(),
            ActionPart::Discrete { correlation } => {
                if a[0] == b[0] {
                    1.0
                } else {
                    *correlation
                }
            }
        }
    }

    /// Fittable parameters: the log lengthscales of a continuous part, none for a
    /// discrete one (ρ is a modelling choice, kept fixed).
    fn log_params(&self) -> Vec<f64> {
        match &self.part {
            ActionPart::Continuous(ard) => ard.lengthscales.iter().map(|l| l.ln()).collect(),
            ActionPart::Discrete { .. } => Vec::new(),
        }
    }

    fn param_count(&self) -> usize {
        match &self.part {
            ActionPart::Continuous(ard) => ard.dim(),
            ActionPart::Discrete { .. } => 0,
        }
    }

    fn with_log_params(&self, p: &[f64]) -> Result<Self, GpError> {
        check_count(self.param_count(), p.len())?;
        match &self.part {
            ActionPart::Continuous(_) => Self::continuous(p.iter().map(|v| v.exp()).collect()),
            ActionPart::Discrete { .. } => Ok(self.clone()),
        }
    }

    /// ∂k_a/∂log ℓᵢ = k_a · ((aᵢ − a'ᵢ)/ℓᵢ)² (continuous); nothing for discrete.
    fn grad_log_params(&self, a: &[f64], b: &[f64], grad: &mut [f64]) {
        if let ActionPart::Continuous(ard) = &self.part {
            ard.scaled_sq_terms(a, b, grad);
            let k = self.eval(a, b);
            for g in grad.iter_mut() {
                *g *= k;
            }
        }
    }
}

/// k((s, a), (s', a')) = k_s(s, s') · k_a(a, a'); inputs are `[s…, a…]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StateAction<S = SquaredExp> {
    pub state: S,
    pub action: ActionKernel,
}

impl<S: Kernel> StateAction<S> {
    pub fn new(state: S, action: ActionKernel) -> Self {
        StateAction { state, action }
    }

    fn split<'a>(&self, x: &'a [f64]) -> (&'a [f64], &'a [f64]) {
        x.split_at(self.state.dim())
    }
}

impl<S: Kernel> Kernel for StateAction<S> {
    fn dim(&self) -> usize {
        self.state.dim() + self.action.dim()
    }

    #[inline]
    fn eval(&self, a: &[f64], b: &[f64]) -> f64 {
        let (sa, aa) = self.split(a);
        let (sb, ab) = self.split(b);
        self.state.eval(sa, sb) * self.action.eval(aa, ab)
    }

    fn diag(&self, x: &[f64]) -> f64 {
        let (s, _) = self.split(x);
        self.state.diag(s)
    }

    /// With an SE state kernel the rows are done in one vectorised sweep: a continuous
    /// action factor is one more set of SE coordinates, σ² e^(−½d_s²)·e^(−½d_a²) =
    /// σ² e^(−½(d_s² + d_a²)) (one `exp` per row instead of two; equal up to rounding),
    /// and a discrete one multiplies the state SE by ρ where the actions differ.
    fn eval_rows(&self, rows: &[f64], x: &[f64], out: &mut [f64]) {
        let Some((inv_state, signal_var)) = self.state.squared_exp_parts() else {
            for (row, value) in rows.chunks_exact(self.dim()).zip(out.iter_mut()) {
                *value = self.eval(row, x);
            }
            return;
        };
        let d = self.dim();
        match &self.action.part {
            ActionPart::Continuous(ard) => {
                let mut inv = [0.0; 16];
                let mut heap;
                let inv: &mut [f64] = if d <= inv.len() {
                    &mut inv[..d]
                } else {
                    heap = vec![0.0; d];
                    &mut heap
                };
                let (s, a) = inv.split_at_mut(inv_state.len());
                s.copy_from_slice(inv_state);
                a.copy_from_slice(&ard.inv_lengthscales);
                se_rows(inv, signal_var, d, rows, x, out);
            }
            ActionPart::Discrete { correlation } => {
                se_rows(inv_state, signal_var, d, rows, x, out);
                let action = x[d - 1];
                for (row, value) in rows.chunks_exact(d).zip(out.iter_mut()) {
                    if row[d - 1] != action {
                        *value *= correlation;
                    }
                }
            }
        }
    }

    fn log_params(&self) -> Vec<f64> {
        let mut p = self.state.log_params();
        p.extend(self.action.log_params());
        p
    }

    fn param_names(&self) -> Vec<String> {
        let mut names: Vec<String> = self
            .state
            .param_names()
            .into_iter()
            .map(|n| format!("state.{n}"))
            .collect();
        names.extend((0..self.action.param_count()).map(|i| format!("action.lengthscale[{i}]")));
        names
    }

    fn with_log_params(&self, log_params: &[f64]) -> Result<Self, GpError> {
        let n_state = self.state.log_params().len();
        check_count(n_state + self.action.param_count(), log_params.len())?;
        let (ps, pa) = log_params.split_at(n_state);
        Ok(StateAction {
            state: self.state.with_log_params(ps)?,
            action: self.action.with_log_params(pa)?,
        })
    }

    fn grad_log_params(&self, a: &[f64], b: &[f64], grad: &mut [f64]) {
        // Product rule: ∂(k_s k_a) = (∂k_s) k_a for state parameters, k_s (∂k_a) for action ones.
        let (sa, aa) = self.split(a);
        let (sb, ab) = self.split(b);
        let n_state = grad.len() - self.action.param_count();
        let (gs, ga) = grad.split_at_mut(n_state);
        let ks = self.state.eval(sa, sb);
        let ka = self.action.eval(aa, ab);
        self.state.grad_log_params(sa, sb, gs);
        for g in gs.iter_mut() {
            *g *= ka;
        }
        self.action.grad_log_params(aa, ab, ga);
        for g in ga.iter_mut() {
            *g *= ks;
        }
    }
}
