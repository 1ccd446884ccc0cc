//! Criterion benchmarks of the online GP at budgets 50, 200 and 500 in 3-D:
//! an update of a novel point at a full basis (score, then replace a basis vector or
//! project), a reduced update (point not novel), a mean prediction and a mean+variance
//! prediction. Points are pre-drawn so the timing holds only GP work.
//!
//! Run: `cargo bench -p gprl-gp --bench online`.

use criterion::{criterion_group, criterion_main, BatchSize, BenchmarkId, Criterion, Throughput};
use gprl_gp::{Kernel, OnlineGp, Sparsity, SquaredExp};
use nalgebra::{DMatrix, DVector};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use std::hint::black_box;

const DIM: usize = 3;
const BUDGETS: [usize; 3] = [50, 200, 500];

fn point(rng: &mut StdRng) -> [f64; DIM] {
    std::array::from_fn(|_| rng.random_range(-1.0..1.0))
}

fn target(x: &[f64]) -> f64 {
    x.iter().map(|v| (3.0 * v).sin()).sum()
}

/// A GP with a full basis. Lengthscale 0.1 on [−1, 1]³ makes almost every new point novel.
fn full_gp(budget: usize, rng: &mut StdRng) -> OnlineGp {
    let kernel = SquaredExp::isotropic(DIM, 0.1, 1.0).expect("valid kernel");
    let sparsity = Sparsity::Budget {
        max_basis: budget,
        novelty_tol: 1e-4,
    };
    let mut gp = OnlineGp::new(kernel, 0.01, sparsity);
    while gp.basis_len() < budget {
        let x = point(rng);
        gp.update(&x, target(&x)).expect("valid point");
    }
    gp
}

fn bench_online(c: &mut Criterion) {
    let mut group = c.benchmark_group("online");
    for budget in BUDGETS {
        let mut rng = StdRng::seed_from_u64(budget as u64);
        let mut gp = full_gp(budget, &mut rng);
        // Start every measured update far from the next scheduled re-factorisation.
        gp.refactor().expect("factorisable basis");
        let stream: Vec<[f64; DIM]> = (0..4096).map(|_| point(&mut rng)).collect();
        let m2 = (budget * budget) as u64;

        // Novel points that make the full basis drop one of its vectors (not the new
        // point itself, which would be the cheaper reduced update): found by trying.
        let replacing: Vec<([f64; DIM], f64)> = stream
            .iter()
            .map(|x| (*x, 10.0 * target(x)))
            .filter(|(x, y)| {
                let mut trial = gp.clone();
                trial.update(x, *y).expect("valid point");
                trial.stats().full_updates > gp.stats().full_updates
            })
            .take(256)
            .collect();
        assert!(!replacing.is_empty(), "no replacing point found");

        // Ck, Qk (2m² each), rank-3 on C's triangle (3m²), rank-2 on Q's (2m²).
        group.throughput(Throughput::Elements(9 * m2));
        let mut i = 0;
        group.bench_function(BenchmarkId::new("update_novel_deleting", budget), |b| {
            b.iter_batched_ref(
                || {
                    i += 1;
                    (gp.clone(), replacing[i % replacing.len()])
                },
                |(g, (x, y))| g.update(black_box(x), *y).expect("valid point"),
                BatchSize::LargeInput,
            )
        });

        // A point on a basis vector: reduced update. Ck, Qk (2m² each), rank-1 on C (m²).
        group.throughput(Throughput::Elements(5 * m2));
        let on_basis: Vec<f64> = gp.basis_point(0).to_vec();
        let mut reduced = gp.clone();
        let mut i = 0;
        group.bench_function(BenchmarkId::new("update_reduced", budget), |b| {
            b.iter(|| {
                reduced
                    .update(black_box(&on_basis), 0.5)
                    .expect("valid point")
            })
        });

        // The same reduced update with nalgebra's generic dense code (full symmetric
        // matrices, gemv and ger), as the in-run reference for the ratio.
        let m = gp.basis_len();
        let mut c_full = DMatrix::from_fn(m, m, |i, j| gp.c_entry(i, j));
        let q_full = DMatrix::from_fn(m, m, |i, j| gp.q_entry(i, j).expect("budget mode"));
        let k_vec = DVector::from_fn(m, |i, _| gp.kernel().eval(gp.basis_point(i), &on_basis));
        let mut ck = DVector::zeros(m);
        let mut e = DVector::zeros(m);
        group.throughput(Throughput::Elements(6 * m2));
        group.bench_function(
            BenchmarkId::new("nalgebra_reduced_reference", budget),
            |b| {
                b.iter(|| {
                    ck.gemv(1.0, &c_full, black_box(&k_vec), 0.0);
                    e.gemv(1.0, &q_full, &k_vec, 0.0);
                    ck += &e;
                    c_full.ger(-1e-9, &ck, &ck, 1.0);
                })
            },
        );

        // Mean: m kernel values (3-D distance, one exp) and a dot product.
        group.throughput(Throughput::Elements((2 + 3 * DIM as u64) * budget as u64));
        group.bench_function(BenchmarkId::new("predict_mean", budget), |b| {
            b.iter(|| {
                let x = &stream[i % stream.len()];
                i += 1;
                gp.predict_mean(black_box(x))
            })
        });

        // Mean and variance: plus the quadratic form on C's triangle (m²).
        group.throughput(Throughput::Elements(
            m2 + (2 + 3 * DIM as u64) * budget as u64,
        ));
        group.bench_function(BenchmarkId::new("predict", budget), |b| {
            b.iter(|| {
                let x = &stream[i % stream.len()];
                i += 1;
                gp.predict(black_box(x))
            })
        });
    }
    group.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default()
        .sample_size(30)
        .warm_up_time(std::time::Duration::from_millis(500))
        .measurement_time(std::time::Duration::from_secs(2));
    targets = bench_online
}
criterion_main!(benches);
