//! The cost of one GP Q-learning training episode on `mountain-car` at a full budget of
//! 300 basis vectors: the actor's episode (acting plus the online updates on its local GP
//! copy) and the learner's `learn` (the same online updates on its own GP, then the
//! backward replay) — two GP updates and a few predictions per step.
//!
//! Two variants in the same run: `training_episode`, where the learner repeats the
//! actor's online updates, and `training_episode_adopting`, where it adopts the actor's GP
//! (`Learner::learn_adopting`, what the in-process loop does) and only replays. The
//! same episodes (same seeds) are timed in both, and the learner ends bit for bit the
//! same (checked). `snapshot_round_trip` times the bincode encoding and decoding of
//! the actor's model, what shipping it from a worker to the learner would cost on top
//! of the bytes (docs/design.md §10).
//!
//! The learner is first trained for 30 episodes, so the basis is full and the episodes
//! are near the greedy length (~100 steps). Besides the episode, one greedy action (three
//! mean predictions) is timed in the same run, so the episode's cost reads as a ratio too.
//!
//! Times are the benchmark thread's CPU time (`CLOCK_THREAD_CPUTIME_ID`), not wall time:
//! this machine is shared, and with more runnable processes than cores wall time
//! measures the other processes as much as this one.
//!
//! `cargo bench -p gprl-rl --bench gp_q_episode`

use std::hint::black_box;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, Criterion};
use gprl_rl::algorithms::gp_q::{Config, GpQ, QModel};
use gprl_rl::driver::Target;
use gprl_rl::envs::mountain_car::{self, MountainCar};
use gprl_rl::inprocess::train;
use gprl_rl::rollout::run_seeded_episode;
use gprl_rl::schedule::Slot;
use gprl_rl::seeding::{self, Stream};
use gprl_rl::{ActMode, Actor, Environment, Learner};

/// CPU time consumed by this thread so far.
fn thread_cpu_time() -> Duration {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; the clock id is a constant libc knows.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    assert_eq!(rc, 0, "clock_gettime(CLOCK_THREAD_CPUTIME_ID) failed");
    Duration::new(ts.tv_sec as u64, ts.tv_nsec as u32)
}

fn trained_learner() -> GpQ {
    let training = mountain_car::Config { max_steps: 1000 };
    let mut learner =
        GpQ::new(&Config::default(), &MountainCar::new(&training)).expect("default config");
    let mut envs: Vec<Box<dyn Environment>> = vec![Box::new(MountainCar::new(&training))];
    train(
        &mut learner,
        &Config::default(),
        &mut envs,
        0,
        Target::Episodes(30),
        |_, _| {},
    )
    .expect("training");
    assert_eq!(learner.basis_size(), 300, "the budget should be full");
    learner
}

/// CPU time of the actor's episode and of the learner's update, summed over episodes.
#[derive(Default)]
struct Spent {
    episodes: usize,
    steps: usize,
    actor: Duration,
    learner: Duration,
}

impl Spent {
    fn report(&self, name: &str) {
        let per_step = |d: Duration| d.as_secs_f64() * 1e6 / self.steps as f64;
        println!(
            "{name}: {} episodes, mean {:.1} steps; CPU per step: actor {:.1} µs, learner {:.1} µs",
            self.episodes,
            self.steps as f64 / self.episodes as f64,
            per_step(self.actor),
            per_step(self.learner),
        );
    }
}

/// One training episode from `learner`'s snapshot and the learner's update on it,
/// adopting the actor's GP or not; returns the CPU time of both together.
fn timed_episode(
    learner: &mut GpQ,
    env: &mut MountainCar,
    index: u64,
    adopt: bool,
    spent: &mut Spent,
) -> Duration {
    let started = thread_cpu_time();
    let mut actor = GpQ::actor(&learner.snapshot(), ActMode::Explore);
    let slot = Slot {
        worker: 0,
        index,
        policy_version: 0,
    };
    let episode = run_seeded_episode(env, &mut actor, 99, Stream::Reset, slot)
        .expect("mountain car cannot fail");
    let acted = thread_cpu_time();
    let mut rng = seeding::rng(99, Stream::Learn, 0, index);
    match GpQ::into_learned(actor).filter(|_| adopt) {
        Some(learned) => learner.learn_adopting(std::slice::from_ref(&episode), learned, &mut rng),
        None => learner.learn(std::slice::from_ref(&episode), &mut rng),
    }
    .expect("learn");
    let learned = thread_cpu_time();
    spent.episodes += 1;
    spent.steps += episode.len();
    spent.actor += acted - started;
    spent.learner += learned - acted;
    learned - started
}

fn training_episode(c: &mut Criterion) {
    let learner = trained_learner();
    let mut env = MountainCar::new(&mountain_car::Config { max_steps: 1000 });
    let mut group = c.benchmark_group("gp_q_mountain_car_budget_300");
    group.sample_size(30);
    let mut spent = [Spent::default(), Spent::default()];
    for (adopt, name) in [
        (false, "training_episode"),
        (true, "training_episode_adopting"),
    ] {
        // Both variants see the same episodes: the index sequence restarts.
        let mut index = 0u64;
        let spent = &mut spent[usize::from(adopt)];
        group.bench_function(name, |b| {
            b.iter_custom(|iterations| {
                (0..iterations)
                    .map(|_| {
                        // Every episode starts from the same trained learner (cloning is
                        // not timed).
                        let mut learner = learner.clone();
                        index += 1;
                        let took = timed_episode(&mut learner, &mut env, index, adopt, spent);
                        black_box(learner);
                        took
                    })
                    .sum()
            })
        });
    }
    // The per-step figures, so that runs whose episodes differ in length compare too.
    spent[0].report("learner repeats the online updates");
    spent[1].report("learner adopts the actor's GP");
    let (mut repeating, mut adopting) = (learner.clone(), learner.clone());
    for index in 1..=3 {
        timed_episode(
            &mut repeating,
            &mut env,
            index,
            false,
            &mut Spent::default(),
        );
        timed_episode(&mut adopting, &mut env, index, true, &mut Spent::default());
    }
    assert_eq!(
        repeating.parameters(),
        adopting.parameters(),
        "adopting the actor's GP must learn bit for bit what repeating its updates learns"
    );

    let snapshot = learner.snapshot();
    let bytes =
        bincode::serde::encode_to_vec(&snapshot, bincode::config::standard()).expect("encode");
    println!("snapshot at budget 300: {} bytes", bytes.len());
    group.bench_function("snapshot_round_trip", |b| {
        b.iter_custom(|iterations| {
            let started = thread_cpu_time();
            for _ in 0..iterations {
                let bytes = bincode::serde::encode_to_vec(
                    black_box(&snapshot),
                    bincode::config::standard(),
                )
                .expect("encode");
                let (decoded, _): (QModel, usize) =
                    bincode::serde::decode_from_slice(&bytes, bincode::config::standard())
                        .expect("decode");
                black_box(decoded);
            }
            thread_cpu_time() - started
        })
    });
    group.bench_function("greedy_action", |b| {
        let mut actor = GpQ::actor(&snapshot, ActMode::Greedy);
        let mut rng = seeding::rng(99, Stream::Act, 0, 0);
        let mut action = [0.0];
        b.iter_custom(|iterations| {
            let started = thread_cpu_time();
            for _ in 0..iterations {
                actor.act(black_box(&[-0.5, 0.01]), &mut rng, &mut action);
                black_box(action);
            }
            thread_cpu_time() - started
        })
    });
    group.finish();
}

criterion_group!(benches, training_episode);
criterion_main!(benches);
