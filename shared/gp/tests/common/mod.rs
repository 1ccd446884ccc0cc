//! Test helpers: a straightforward batch GP (Cholesky of K + σ²I), a direct DTC
//! posterior, and data generators. Written independently of the crate's own batch code.
#![allow(dead_code)]

use gprl_gp::Kernel;
use nalgebra::{DMatrix, DVector};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

pub fn gram<K: Kernel>(kernel: &K, a: &[f64], b: &[f64]) -> DMatrix<f64> {
    let d = kernel.dim();
    let (na, nb) = (a.len() / d, b.len() / d);
    DMatrix::from_fn(na, nb, |i, j| {
        kernel.eval(&a[i * d..(i + 1) * d], &b[j * d..(j + 1) * d])
    })
}

/// Exact GP posterior (mean, latent variance) at the rows of `test`.
pub fn batch_gp<K: Kernel>(
    kernel: &K,
    noise: f64,
    xs: &[f64],
    ys: &[f64],
    test: &[f64],
) -> Vec<(f64, f64)> {
    let n = ys.len();
    let k = gram(kernel, xs, xs) + DMatrix::identity(n, n) * noise;
    let chol = k.cholesky().expect("K + σ²I is positive definite");
    let weights = chol.solve(&DVector::from_column_slice(ys));
    let ks = gram(kernel, xs, test);
    let d = kernel.dim();
    (0..test.len() / d)
        .map(|t| {
            let kt = ks.column(t).into_owned();
            let mean = kt.dot(&weights);
            let v = chol.solve(&kt);
            let x = &test[t * d..(t + 1) * d];
            (mean, kernel.eval(x, x) - kt.dot(&v))
        })
        .collect()
}

/// DTC posterior on basis `b` from data (xs, ys), computed the textbook way.
pub fn dtc<K: Kernel>(
    kernel: &K,
    noise: f64,
    b: &[f64],
    xs: &[f64],
    ys: &[f64],
    test: &[f64],
) -> Vec<(f64, f64)> {
    let kb = gram(kernel, b, b);
    let kbx = gram(kernel, b, xs);
    let a = &kb + &kbx * kbx.transpose() / noise;
    let a_inv = a.try_inverse().expect("invertible");
    let kb_inv = kb.clone().try_inverse().expect("invertible");
    let w = &a_inv * (&kbx * DVector::from_column_slice(ys)) / noise;
    let kbt = gram(kernel, b, test);
    let d = kernel.dim();
    (0..test.len() / d)
        .map(|t| {
            let k = kbt.column(t).into_owned();
            let x = &test[t * d..(t + 1) * d];
            let var = kernel.eval(x, x) - (k.transpose() * &kb_inv * &k)[0]
                + (k.transpose() * &a_inv * &k)[0];
            (k.dot(&w), var)
        })
        .collect()
}

/// `n` uniform points in [lo, hi]^d, row-major.
pub fn uniform_points(rng: &mut StdRng, n: usize, d: usize, lo: f64, hi: f64) -> Vec<f64> {
    (0..n * d).map(|_| rng.random_range(lo..hi)).collect()
}

/// A smooth test function of any dimension.
pub fn smooth(x: &[f64]) -> f64 {
    x.iter()
        .enumerate()
        .map(|(i, v)| (1.3 * v + i as f64).sin())
        .sum::<f64>()
        + 0.3 * x.iter().map(|v| v * v).sum::<f64>().sqrt()
}

pub fn rng(seed: u64) -> StdRng {
    StdRng::seed_from_u64(seed)
}

/// Relative difference |a − b| / max(|a|, |b|, floor).
pub fn rel(a: f64, b: f64, floor: f64) -> f64 {
    (a - b).abs() / a.abs().max(b.abs()).max(floor)
}
