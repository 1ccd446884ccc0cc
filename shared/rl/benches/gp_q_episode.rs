//! The cost of one GP Q-learning training episode on `mountain-car` at a full budget of
//! 300 basis vectors: the actor's episode (acting plus the online updates on its local GP
//! copy) and the learner's `learn` (the same online updates on its own GP, then the
//! backward replay) — two GP updates and a few predictions per step.
//!
//! The learner is first trained for 30 episodes, so the basis is full and the episodes
//! are near the greedy length (~100 steps). Besides the episode, one GP update and one
//! greedy action are timed in the same run, so the episode's cost reads as a ratio too.
//!
//! `cargo bench -p gprl-rl --bench gp_q_episode`

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, BatchSize, Criterion};
use gprl_rl::algorithms::gp_q::{Config, GpQ};
use gprl_rl::envs::mountain_car::{self, MountainCar};
use gprl_rl::inprocess::{train, Target};
use gprl_rl::rollout::{run_episode, Provenance};
use gprl_rl::seeding::{self, Stream};
use gprl_rl::{ActMode, Actor, Environment, Learner};

fn trained_learner() -> GpQ {
    let training = mountain_car::Config { max_steps: 1000 };
    let mut learner =
        GpQ::new(&Config::default(), &MountainCar::new(&training)).expect("default config");
    let mut envs: Vec<Box<dyn Environment>> = vec![Box::new(MountainCar::new(&training))];
    train(&mut learner, &mut envs, 0, Target::Episodes(30), |_, _| {}).expect("training");
    assert_eq!(learner.basis_size(), 300, "the budget should be full");
    learner
}

fn training_episode(c: &mut Criterion) {
    let learner = trained_learner();
    let mut env = MountainCar::new(&mountain_car::Config { max_steps: 1000 });
    let mut group = c.benchmark_group("gp_q_mountain_car_budget_300");
    group.sample_size(30);
    let mut index = 0u64;
    group.bench_function("training_episode", |b| {
        b.iter_batched(
            || learner.clone(),
            |mut learner| {
                index += 1;
                let mut actor = GpQ::actor(&learner.snapshot(), ActMode::Explore);
                let mut reset = seeding::rng(99, Stream::Reset, 0, index);
                let mut act = seeding::rng(99, Stream::Act, 0, index);
                let provenance = Provenance {
                    worker: 0,
                    index,
                    policy_version: 0,
                };
                let episode = run_episode(&mut env, &mut actor, &mut reset, &mut act, provenance);
                learner.learn(&[episode], &mut act).expect("learn");
                learner
            },
            BatchSize::LargeInput,
        )
    });
    let snapshot = learner.snapshot();
    group.bench_function("greedy_action", |b| {
        let mut actor = GpQ::actor(&snapshot, ActMode::Greedy);
        let mut rng = seeding::rng(99, Stream::Act, 0, 0);
        b.iter(|| actor.act(black_box(&[-0.5, 0.01]), &mut rng))
    });
    group.finish();
}

criterion_group!(benches, training_episode);
criterion_main!(benches);
