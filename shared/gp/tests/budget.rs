//! Budget mode: the budget holds, forgetting works, and the product kernel is a product.

mod common;

use common::{rng, smooth, uniform_points};
use gprl_gp::{ActionKernel, Kernel, OnlineGp, Sparsity, SquaredExp, StateAction};
use proptest::prelude::*;

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    #[test]
    fn budget_is_never_exceeded(max_basis in 1usize..40, tol in 0.0f64..0.1, d in 1usize..4,
                                n in 1usize..300, seed in any::<u64>()) {
        let mut r = rng(seed);
        let kernel = SquaredExp::isotropic(d, 0.6, 1.0).unwrap();
        let mut gp = OnlineGp::new(kernel, 0.05, Sparsity::Budget { max_basis, novelty_tol: tol });
        let xs = uniform_points(&mut r, n, d, -2.0, 2.0);
        for x in xs.chunks(d) {
            gp.update(x, smooth(x)).unwrap();
            prop_assert!(gp.basis_len() <= max_basis);
            prop_assert!(gp.basis_len() >= 1);
        }
        let p = gp.predict(&xs[..d]);
        prop_assert!(p.mean.is_finite() && p.var > 0.0);
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(16))]

    /// `update_forgetting` folds C ← λC into the update's passes; it must give what
    /// scaling first and then updating gives, through full, reduced and replacing
    /// updates and pruning alike (budget mode) and in exact mode.
    #[test]
    fn forgetting_folded_into_the_update_equals_scaling_first(
        max_basis in 1usize..30, exact in any::<bool>(), lambda in 0.9f64..=1.0,
        n in 1usize..150, seed in any::<u64>(),
    ) {
        let mut r = rng(seed);
        let kernel = SquaredExp::isotropic(2, 0.5, 1.0).unwrap();
        let sparsity = if exact {
            Sparsity::Exact
        } else {
            Sparsity::Budget { max_basis, novelty_tol: 1e-2 }
        };
        let mut folded = OnlineGp::new(kernel.clone(), 0.05, sparsity);
        let mut separate = OnlineGp::new(kernel, 0.05, sparsity);
        let xs = uniform_points(&mut r, n, 2, -2.0, 2.0);
        let probe = [0.3, -0.4];
        for x in xs.chunks(2) {
            folded.update_forgetting(x, smooth(x), lambda).unwrap();
            separate.scale_covariance(lambda).unwrap();
            separate.update(x, smooth(x)).unwrap();
            prop_assert_eq!(folded.stats(), separate.stats());
            prop_assert_eq!(folded.basis_points(), separate.basis_points());
            let (a, b) = (folded.predict(&probe), separate.predict(&probe));
            prop_assert!((a.mean - b.mean).abs() <= 1e-9 * a.mean.abs().max(1.0));
            prop_assert!((a.var - b.var).abs() <= 1e-9 * a.var.max(1e-3));
        }
        prop_assert!(folded.update_forgetting(&probe, 0.0, 1.5).is_err());
    }
}

#[test]
fn forgetting_scales_c_towards_the_prior() {
    let kernel = SquaredExp::new(vec![0.5], 2.0).unwrap();
    let mut gp = OnlineGp::new(kernel, 0.01, Sparsity::Exact);
    for i in 0..10 {
        let x = [i as f64 * 0.2];
        gp.update(&x, x[0]).unwrap();
    }
    let before = gp.predict(&[0.5]);
    gp.scale_covariance(0.5).unwrap();
    let half = gp.predict(&[0.5]);
    assert_eq!(half.mean, before.mean);
    // var = k* + kᵀCk, so halving C halves the variance reduction.
    assert!(((2.0 - half.var) - 0.5 * (2.0 - before.var)).abs() < 1e-12);
    gp.scale_covariance(0.0).unwrap();
    assert_eq!(gp.predict(&[0.5]).var, 2.0);
}

#[test]
fn state_action_kernel_is_the_product_of_its_parts() {
    let state = SquaredExp::new(vec![0.3, 0.7], 1.5).unwrap();
    let continuous = StateAction::new(state.clone(), ActionKernel::continuous(vec![0.4]).unwrap());
    let action_se = SquaredExp::new(vec![0.4], 1.0).unwrap();
    let (a, b) = ([0.1, -0.2, 0.5], [0.4, 0.3, -0.1]);
    let want = state.eval(&a[..2], &b[..2]) * action_se.eval(&a[2..], &b[2..]);
    assert!((continuous.eval(&a, &b) - want).abs() < 1e-15);
    assert_eq!(continuous.dim(), 3);

    let discrete = StateAction::new(state.clone(), ActionKernel::discrete(0.3).unwrap());
    let (s, t) = ([0.1, -0.2, 2.0], [0.4, 0.3, 2.0]);
    assert_eq!(discrete.eval(&s, &t), state.eval(&s[..2], &t[..2]));
    let u = [0.4, 0.3, 1.0];
    assert!((discrete.eval(&s, &u) - 0.3 * state.eval(&s[..2], &u[..2])).abs() < 1e-15);
    assert_eq!(discrete.diag(&s), 1.5);
}

#[test]
fn state_action_rows_agree_with_pointwise_evaluation() {
    // eval_rows takes a one-exp shortcut for SE state kernels; it must be the product.
    let state = SquaredExp::new(vec![0.3, 0.7], 1.5).unwrap();
    let kernels = [
        StateAction::new(state.clone(), ActionKernel::continuous(vec![0.4]).unwrap()),
        StateAction::new(state, ActionKernel::discrete(0.3).unwrap()),
    ];
    let mut r = rng(5);
    let rows = uniform_points(&mut r, 40, 3, -1.0, 1.0);
    for kernel in &kernels {
        let mut rows = rows.clone();
        for row in rows.chunks_mut(3) {
            row[2] = (row[2] * 2.0).round();
        }
        let x = [0.2, -0.1, 1.0];
        let mut out = vec![0.0; 40];
        kernel.eval_rows(&rows, &x, &mut out);
        for (row, value) in rows.chunks(3).zip(&out) {
            let want = kernel.eval(row, &x);
            assert!(
                (value - want).abs() <= 1e-14 * want.max(1e-300),
                "{value} vs {want}"
            );
        }
    }
    let matern = StateAction::new(
        gprl_gp::Matern52::new(vec![0.3, 0.7], 1.5).unwrap(),
        ActionKernel::continuous(vec![0.4]).unwrap(),
    );
    let mut out = vec![0.0; 40];
    matern.eval_rows(&rows, &[0.2, -0.1, 0.5], &mut out);
    assert_eq!(out[7], matern.eval(&rows[21..24], &[0.2, -0.1, 0.5]));
}

#[test]
fn a_budget_beyond_the_preallocation_grows_c_and_q_together() {
    // Lengthscale 0.01 on points 0.1 apart: every point is novel, nothing is deleted,
    // so the budget GP must agree with the exact one while its matrices re-allocate.
    let kernel = SquaredExp::new(vec![0.01], 1.0).unwrap();
    let budget = Sparsity::Budget {
        max_basis: 5000,
        novelty_tol: 1e-3,
    };
    let mut sparse = OnlineGp::new(kernel.clone(), 0.1, budget);
    let mut exact = OnlineGp::new(kernel, 0.1, Sparsity::Exact);
    for i in 0..1040 {
        let x = [i as f64 * 0.1];
        sparse.update(&x, (i as f64).sin()).unwrap();
        exact.update(&x, (i as f64).sin()).unwrap();
    }
    assert_eq!(sparse.basis_len(), 1040);
    for i in [0, 500, 1030, 1039] {
        let x = [i as f64 * 0.1 + 0.003];
        let (a, b) = (sparse.predict(&x), exact.predict(&x));
        assert!((a.mean - b.mean).abs() < 1e-12 && (a.var - b.var).abs() < 1e-12);
    }
}
