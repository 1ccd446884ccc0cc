//! Marginal likelihood: analytic gradient against central finite differences, and
//! fitting recovers the lengthscales of data drawn from a GP.

mod common;

use common::{gram, rng, uniform_points};
use gprl_gp::{
    fit_hyperparameters, log_marginal_likelihood, ActionKernel, FitOptions, Kernel, Matern52,
    SquaredExp, StateAction,
};
use nalgebra::{DMatrix, DVector};
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};

fn check_gradient<K: Kernel>(kernel: &K, noise: f64, xs: &[f64], ys: &[f64]) {
    let ml = log_marginal_likelihood(kernel, noise, xs, ys).unwrap();
    let mut params = kernel.log_params();
    params.push(noise.ln());
    let at = |p: &[f64]| {
        let k = kernel.with_log_params(&p[..p.len() - 1]).unwrap();
        log_marginal_likelihood(&k, p[p.len() - 1].exp(), xs, ys)
            .unwrap()
            .value
    };
    let h = 1e-5;
    for i in 0..params.len() {
        let (mut up, mut down) = (params.clone(), params.clone());
        up[i] += h;
        down[i] -= h;
        let fd = (at(&up) - at(&down)) / (2.0 * h);
        let an = ml.gradient[i];
        assert!(
            (fd - an).abs() <= 1e-5 * an.abs().max(1.0),
            "parameter {i}: analytic {an} vs finite difference {fd}"
        );
    }
}

fn data(d: usize, n: usize, seed: u64) -> (Vec<f64>, Vec<f64>) {
    let mut r = rng(seed);
    let xs = uniform_points(&mut r, n, d, -2.0, 2.0);
    let ys = xs
        .chunks(d)
        .map(|x| x.iter().map(|v| v.sin()).sum::<f64>() + 0.1 * r.random_range(-1.0..1.0))
        .collect();
    (xs, ys)
}

#[test]
fn gradient_matches_finite_differences_for_every_kernel() {
    let (xs, ys) = data(3, 60, 1);
    check_gradient(
        &SquaredExp::new(vec![0.7, 1.3, 0.9], 1.4).unwrap(),
        0.05,
        &xs,
        &ys,
    );
    check_gradient(
        &Matern52::new(vec![0.7, 1.3, 0.9], 0.8).unwrap(),
        0.2,
        &xs,
        &ys,
    );
    let continuous = StateAction::new(
        SquaredExp::new(vec![0.7, 1.3], 1.1).unwrap(),
        ActionKernel::continuous(vec![0.6]).unwrap(),
    );
    check_gradient(&continuous, 0.1, &xs, &ys);
    let mut discrete_xs = xs.clone();
    for row in discrete_xs.chunks_mut(3) {
        row[2] = (row[2] + 2.0).floor().min(2.0);
    }
    let discrete = StateAction::new(
        Matern52::new(vec![0.7, 1.3], 1.1).unwrap(),
        ActionKernel::discrete(0.4).unwrap(),
    );
    check_gradient(&discrete, 0.1, &discrete_xs, &ys);
}

#[test]
fn fitting_recovers_known_lengthscales() {
    let truth = SquaredExp::new(vec![0.4, 1.6], 1.0).unwrap();
    let noise = 0.01;
    let mut r = rng(5);
    let n = 300;
    let xs = uniform_points(&mut r, n, 2, -3.0, 3.0);
    let k = gram(&truth, &xs, &xs) + DMatrix::identity(n, n) * noise;
    let l = k.cholesky().unwrap().unpack();
    let z = DVector::from_fn(n, |_, _| StandardNormal.sample(&mut r));
    let ys: Vec<f64> = (l * z).iter().copied().collect();

    let start = SquaredExp::new(vec![1.0, 1.0], 0.5).unwrap();
    let fitted = fit_hyperparameters(&start, 0.1, &xs, &ys, &FitOptions::default()).unwrap();
    let ls = fitted.kernel.lengthscales();
    eprintln!(
        "fitted {ls:?} signal {} noise {} in {} iterations",
        fitted.kernel.signal_var(),
        fitted.noise_var,
        fitted.iterations
    );
    assert!((ls[0] / 0.4 - 1.0).abs() < 0.2, "lengthscale 0: {}", ls[0]);
    assert!((ls[1] / 1.6 - 1.0).abs() < 0.25, "lengthscale 1: {}", ls[1]);
    assert!(
        (fitted.noise_var / noise - 1.0).abs() < 0.5,
        "noise {}",
        fitted.noise_var
    );
    let start_ml = log_marginal_likelihood(&start, 0.1, &xs, &ys)
        .unwrap()
        .value;
    assert!(fitted.log_likelihood > start_ml);
}

#[test]
fn bounds_are_respected() {
    let (xs, ys) = data(1, 80, 9);
    let start = SquaredExp::new(vec![0.5], 1.0).unwrap();
    let options = FitOptions {
        kernel_bounds: Some(vec![(2.0, 5.0), (0.1, 10.0)]),
        noise_bounds: (0.5, 1.0),
        max_iters: 100,
    };
    let fitted = fit_hyperparameters(&start, 0.1, &xs, &ys, &options).unwrap();
    let l = fitted.kernel.lengthscales()[0];
    assert!((2.0..=5.0).contains(&l), "{l}");
    assert!(
        (0.5..=1.0).contains(&fitted.noise_var),
        "{}",
        fitted.noise_var
    );
    let bad = FitOptions {
        kernel_bounds: Some(vec![(1.0, 2.0)]),
        ..FitOptions::default()
    };
    assert!(fit_hyperparameters(&start, 0.1, &xs, &ys, &bad).is_err());
}
