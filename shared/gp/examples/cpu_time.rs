//! Thread-CPU time per operation of the online GP at budgets 50, 200 and 500 in 3-D.
//!
//! Criterion measures wall time, which on a shared, oversubscribed machine includes the
//! time other processes hold the core. This measures `CLOCK_THREAD_CPUTIME_ID` around
//! many repetitions instead, so the numbers are what the operations cost this thread.
//! Same scenarios as `benches/online.rs`.
//!
//! Run: `cargo run --release -p gprl-gp --example cpu_time`.

use gprl_gp::{OnlineGp, Sparsity, SquaredExp};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use std::hint::black_box;

const DIM: usize = 3;

fn thread_cpu_seconds() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid timespec for clock_gettime to write into.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    assert_eq!(rc, 0, "clock_gettime failed");
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

/// Median over `rounds` of the mean CPU time per call over `reps` calls, in µs.
fn cpu_us(rounds: usize, reps: usize, mut f: impl FnMut()) -> f64 {
    let mut samples: Vec<f64> = (0..rounds)
        .map(|_| {
            let start = thread_cpu_seconds();
            for _ in 0..reps {
                f();
            }
            (thread_cpu_seconds() - start) / reps as f64 * 1e6
        })
        .collect();
    samples.sort_by(f64::total_cmp);
    samples[rounds / 2]
}

fn point(rng: &mut StdRng) -> [f64; DIM] {
    std::array::from_fn(|_| rng.random_range(-1.0..1.0))
}

fn target(x: &[f64]) -> f64 {
    x.iter().map(|v| (3.0 * v).sin()).sum()
}

fn main() -> Result<(), gprl_gp::GpError> {
    println!("budget,op,cpu_us,flops,gflop_per_s");
    for budget in [50usize, 200, 500] {
        let mut rng = StdRng::seed_from_u64(budget as u64);
        let kernel = SquaredExp::isotropic(DIM, 0.1, 1.0)?;
        let sparsity = Sparsity::Budget {
            max_basis: budget,
            novelty_tol: 1e-4,
        };
        let mut gp = OnlineGp::try_new(kernel, 0.01, sparsity)?;
        while gp.basis_len() < budget {
            let x = point(&mut rng);
            gp.update(&x, target(&x))?;
        }
        gp.refactor()?;
        let m2 = (budget * budget) as f64;
        let stream: Vec<[f64; DIM]> = (0..4096).map(|_| point(&mut rng)).collect();
        let replacing: Vec<([f64; DIM], f64)> = stream
            .iter()
            .map(|x| (*x, 10.0 * target(x)))
            .filter(|(x, y)| {
                let mut trial = gp.clone();
                trial.update(x, *y).is_ok() && trial.stats().full_updates > gp.stats().full_updates
            })
            .take(64)
            .collect();

        // Replacing update: clone outside the timed region, one update inside.
        let mut total = 0.0;
        let mut count = 0;
        for _ in 0..20 {
            for (x, y) in &replacing {
                let mut g = gp.clone();
                let start = thread_cpu_seconds();
                g.update(black_box(x), *y)?;
                total += thread_cpu_seconds() - start;
                count += 1;
            }
        }
        let replace_us = total / count as f64 * 1e6;
        let report = |op: &str, us: f64, flops: f64| {
            println!("{budget},{op},{us:.3},{flops:.0},{:.2}", flops / us * 1e-3);
        };
        report("update_novel_deleting", replace_us, 9.0 * m2);

        let on_basis = gp.basis_point(0).to_vec();
        let mut reduced = gp.clone();
        let us = cpu_us(15, 200, || {
            reduced.update(black_box(&on_basis), 0.5).expect("valid")
        });
        report("update_reduced", us, 5.0 * m2);

        let mut i = 0;
        let mean_flops = (2 + 3 * DIM) as f64 * budget as f64;
        let us = cpu_us(15, 2000, || {
            i += 1;
            black_box(gp.predict_mean(black_box(&stream[i % stream.len()])));
        });
        report("predict_mean", us, mean_flops);
        let us = cpu_us(15, 500, || {
            i += 1;
            black_box(gp.predict(black_box(&stream[i % stream.len()])));
        });
        report("predict", us, m2 + mean_flops);
    }
    Ok(())
}
