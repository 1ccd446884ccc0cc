//! The RMSE-versus-budget curve of online KL deletion and of a batch refit on the
//! final basis, relative to the exact GP (the table in shared/gp/README.md).
//!
//! 2 000 noisy points (noise σ = 0.1) of f(x) = sin(2x₁)cos(1.5x₂) + 0.3x₁ on [−2, 2]²,
//! SE kernel with lengthscale 0.6, signal variance 1, noise variance 0.01, points fed
//! in random order; RMSE against the noiseless truth on 1 000 test points.
//!
//! Run: `cargo run --release -p gprl-gp --example rmse_budget`.

use gprl_gp::{OnlineGp, Sparsity, SquaredExp};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};

fn truth(x: &[f64]) -> f64 {
    (2.0 * x[0]).sin() * (1.5 * x[1]).cos() + 0.3 * x[0]
}

fn points(rng: &mut StdRng, n: usize) -> Vec<f64> {
    (0..2 * n).map(|_| rng.random_range(-2.0..2.0)).collect()
}

fn rmse(predict: impl Fn(&[f64]) -> f64, test: &[f64]) -> f64 {
    let n = test.len() / 2;
    let sum: f64 = test
        .chunks(2)
        .map(|x| (predict(x) - truth(x)).powi(2))
        .sum();
    (sum / n as f64).sqrt()
}

fn main() -> Result<(), gprl_gp::GpError> {
    let mut rng = StdRng::seed_from_u64(2010);
    let xs = points(&mut rng, 2000);
    let noise = Normal::new(0.0, 0.1).expect("valid normal");
    let ys: Vec<f64> = xs
        .chunks(2)
        .map(|x| truth(x) + noise.sample(&mut rng))
        .collect();
    let test = points(&mut rng, 1000);
    let kernel = SquaredExp::new(vec![0.6, 0.6], 1.0)?;
    let noise_var = 0.01;

    let mut exact = OnlineGp::try_new(kernel.clone(), noise_var, Sparsity::Exact)?;
    for (x, &y) in xs.chunks(2).zip(&ys) {
        exact.update(x, y)?;
    }
    let exact_rmse = rmse(|x| exact.predict_mean(x), &test);
    println!("exact GP (2000 basis vectors): RMSE {exact_rmse:.5}");
    println!(
        "novelty_tol,budget,basis,deletions,online_rmse,online_x_exact,refit_rmse,refit_x_exact"
    );
    for tol in [1e-2, 1e-4] {
        for budget in [20, 40, 60, 80, 100, 150, 200, 400] {
            let sparsity = Sparsity::Budget {
                max_basis: budget,
                novelty_tol: tol,
            };
            let mut gp = OnlineGp::try_new(kernel.clone(), noise_var, sparsity)?;
            for (x, &y) in xs.chunks(2).zip(&ys) {
                gp.update(x, y)?;
            }
            let online = rmse(|x| gp.predict_mean(x), &test);
            let mut refit = gp.clone();
            refit.refit(&xs, &ys)?;
            let batch = rmse(|x| refit.predict_mean(x), &test);
            println!(
                "{tol:e},{budget},{},{},{online:.5},{:.2},{batch:.5},{:.2}",
                gp.basis_len(),
                gp.stats().deletions,
                online / exact_rmse,
                batch / exact_rmse
            );
        }
    }
    Ok(())
}
