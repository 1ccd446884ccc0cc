//! Exact mode against a batch Cholesky GP: same posterior mean and latent variance.

mod common;

use common::{batch_gp, rel, rng, smooth, uniform_points};
use gprl_gp::{Matern52, OnlineGp, Sparsity, SquaredExp};
use proptest::prelude::*;
use rand::Rng;

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    #[test]
    fn exact_mode_equals_batch_gp(d in 1usize..=6, n in 1usize..=300, seed in any::<u64>(),
                                  noise in 0.05f64..1.0, ls in 0.5f64..2.0) {
        let mut r = rng(seed);
        let lengthscales: Vec<f64> = (0..d).map(|_| ls * r.random_range(0.7..1.4)).collect();
        let kernel = SquaredExp::new(lengthscales, r.random_range(0.5..2.0)).unwrap();
        let xs = uniform_points(&mut r, n, d, -2.0, 2.0);
        let ys: Vec<f64> = xs.chunks(d).map(|x| smooth(x) + 0.1 * r.random_range(-1.0..1.0)).collect();
        let mut gp = OnlineGp::new(kernel.clone(), noise, Sparsity::Exact);
        for (x, &y) in xs.chunks(d).zip(&ys) {
            gp.update(x, y).unwrap();
        }
        prop_assert_eq!(gp.basis_len(), n);
        let test = uniform_points(&mut r, 20, d, -2.5, 2.5);
        let want = batch_gp(&kernel, noise, &xs, &ys, &test);
        // Near dense data the latent variance is k* minus a reduction of nearly the same
        // size; both computations round that difference at the scale of k*, so its
        // error is measured against k* (the prior variance) where the variance is
        // smaller (e.g. 2.5e-12 on a variance of 0.002 with 165 points in 1-D).
        let prior_var = kernel.signal_var();
        for (x, (mean, var)) in test.chunks(d).zip(want) {
            let p = gp.predict(x);
            prop_assert!(rel(p.mean, mean, 1e-3) < 1e-9, "mean {} vs {}", p.mean, mean);
            prop_assert!(rel(p.var, var, prior_var) < 1e-9, "var {} vs {}", p.var, var);
        }
    }
}

#[test]
fn exact_mode_with_matern_kernel_equals_batch_gp() {
    let mut r = rng(7);
    let kernel = Matern52::new(vec![0.8, 1.2], 1.5).unwrap();
    let xs = uniform_points(&mut r, 150, 2, -2.0, 2.0);
    let ys: Vec<f64> = xs.chunks(2).map(smooth).collect();
    let mut gp = OnlineGp::new(kernel.clone(), 0.1, Sparsity::Exact);
    for (x, &y) in xs.chunks(2).zip(&ys) {
        gp.update(x, y).unwrap();
    }
    let test = uniform_points(&mut r, 30, 2, -2.0, 2.0);
    for (x, (mean, var)) in test.chunks(2).zip(batch_gp(&kernel, 0.1, &xs, &ys, &test)) {
        let p = gp.predict(x);
        assert!(rel(p.mean, mean, 1e-3) < 1e-9, "mean {} vs {mean}", p.mean);
        assert!(rel(p.var, var, 1e-3) < 1e-9, "var {} vs {var}", p.var);
    }
}
