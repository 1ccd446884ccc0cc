//! Fuzz targets: each takes arbitrary bytes as a hostile process or file could hand them
//! to gprl, and must return (an error naming what was wrong, or `Ok`) without a panic, an
//! abort or an allocation beyond the decode bounds (`gprl_wire::decode`). The AFL
//! harness (`fuzz/afl`) and the regression tests (`fuzz/tests`) call the same functions;
//! `docs/fuzzing.md` says how to run them.
//!
//! The first byte of a snapshot or checkpoint input picks the algorithm
//! ([`ALGORITHMS`]), so one corpus covers all four.

use std::path::Path;

use gprl_rl::algorithm::{ActMode, Actor, Learner, Shapes};
use gprl_rl::algorithms::gp_q::{self, GpQ};
use gprl_rl::algorithms::gp_reinforce::{self, GpReinforce};
use gprl_rl::algorithms::reinforce::{self, Reinforce};
use gprl_rl::algorithms::tabular_q::{self, TabularQ};
use gprl_rl::envs::mountain_car::{self, MountainCar};
use gprl_rl::envs::pole::{self, Pole};
use gprl_rl::rollout::{run_episode, Provenance};
use gprl_rl::{Environment, Episode};
use gprl_wire::checkpoint::{self, LearnerCheckpoint};
use gprl_wire::codec::{self, read_episode_for};
use gprl_wire::messages::{EpisodeHeader, EPISODE_FORMAT};
use gprl_wire::ports::Header;
use rand::SeedableRng;

/// The algorithms by the first byte of an input (modulo their number), each on the
/// environment its presets use.
pub const ALGORITHMS: [&str; 4] = ["tabular-q", "gp-q", "reinforce", "gp-reinforce"];

/// The run id the episode target's receiver expects.
pub const RUN_ID: u64 = 0x6770_726c_f022;

fn rng(seed: u64) -> rand::rngs::StdRng {
    rand::rngs::StdRng::seed_from_u64(seed)
}

/// An algorithm with its environment, as the targets exercise it.
pub trait Subject: Learner {
    fn env() -> Box<dyn Environment>;
    fn fresh(env: &dyn Environment) -> Self;
}

macro_rules! subject {
    ($learner:ty, $config:expr, $env:expr) => {
        impl Subject for $learner {
            fn env() -> Box<dyn Environment> {
                Box::new($env)
            }
            fn fresh(env: &dyn Environment) -> Self {
                <$learner>::new(&$config, env).expect("the default configuration is valid")
            }
        }
    };
}

subject!(
    TabularQ,
    tabular_q::Config::default(),
    MountainCar::new(&mountain_car::Config::default())
);
subject!(
    GpQ,
    gp_q::Config {
        budget: 20,
        ..gp_q::Config::default()
    },
    MountainCar::new(&mountain_car::Config::default())
);
subject!(
    Reinforce,
    reinforce::Config::default(),
    Pole::new(pole::Config::default())
);
subject!(
    GpReinforce,
    gp_reinforce::Config {
        budget: 20,
        ..gp_reinforce::Config::default()
    },
    Pole::new(pole::Config::default())
);

/// Call `$body` with the algorithm type the first byte picks (`$L`) and the rest.
macro_rules! by_algorithm {
    ($bytes:expr, |$L:ident, $rest:ident| $body:expr) => {{
        let Some((&which, $rest)) = $bytes.split_first() else {
            return Err("empty input".to_owned());
        };
        match usize::from(which) % ALGORITHMS.len() {
            0 => {
                type $L = TabularQ;
                $body
            }
            1 => {
                type $L = GpQ;
                $body
            }
            2 => {
                type $L = Reinforce;
                $body
            }
            _ => {
                type $L = GpReinforce;
                $body
            }
        }
    }};
}

fn shapes(env: &dyn Environment) -> Shapes {
    Shapes {
        state_dim: env.state_dim(),
        action_dim: env.action_space().dim(),
    }
}

/// A few short episodes of `learner`'s own policy in `env`: a batch it must learn from.
fn good_batch<L: Learner>(learner: &L, env: &mut dyn Environment, episodes: usize) -> Vec<Episode> {
    (0..episodes)
        .map(|index| {
            let mut actor = L::actor(&learner.snapshot(), ActMode::Explore);
            run_episode(
                env,
                &mut actor,
                &mut rng(index as u64),
                &mut rng(100 + index as u64),
                Provenance {
                    worker: 0,
                    index: index as u64,
                    policy_version: 0,
                },
            )
            .expect("the environment steps")
        })
        .collect()
}

/// Act a few steps with an actor of `snapshot` in `L`'s environment.
fn act_with<L: Subject>(snapshot: &L::Snapshot, env: &mut dyn Environment) {
    for mode in [ActMode::Explore, ActMode::Greedy] {
        let mut actor = L::actor(snapshot, mode);
        let _ = run_episode(
            env,
            &mut Capped(&mut actor, 20),
            &mut rng(1),
            &mut rng(2),
            Provenance {
                worker: 0,
                index: 0,
                policy_version: 0,
            },
        );
    }
}

/// An actor that acts for `.1` more steps, then holds the action at zero and stops
/// observing (the environment's own step limit ends the episode).
struct Capped<'a, A>(&'a mut A, usize);

impl<A: Actor> Actor for Capped<'_, A> {
    fn act(&mut self, state: &[f64], rng: &mut dyn rand::RngCore, action: &mut [f64]) {
        if self.1 > 0 {
            self.1 -= 1;
            self.0.act(state, rng, action);
        } else {
            action.fill(0.0);
        }
    }
    fn observe(
        &mut self,
        state: &[f64],
        action: &[f64],
        outcome: &gprl_rl::StepOutcome,
        next: &[f64],
    ) {
        if self.1 > 0 {
            self.0.observe(state, action, outcome, next);
        }
    }
}

/// The episode header and values an input stands for: the header's fields in order,
/// little-endian (short inputs are zero-padded), then the values, 8 bytes each.
pub fn episode_sample(bytes: &[u8]) -> (EpisodeHeader, Vec<f64>) {
    const HEADER: usize = 4 + 8 + 4 + 4 + 4 + 8 + 8 + 8 + 8 + 8 + 1;
    let mut head = [0u8; HEADER];
    let n = bytes.len().min(HEADER);
    head[..n].copy_from_slice(&bytes[..n]);
    let mut at = 0;
    let mut take = |len: usize| {
        let mut field = [0u8; 8];
        field[..len].copy_from_slice(&head[at..at + len]);
        at += len;
        u64::from_le_bytes(field)
    };
    let header = EpisodeHeader {
        format: take(4) as u32,
        run_id: take(8),
        worker: take(4) as u32,
        state_dim: take(4) as u32,
        action_dim: take(4) as u32,
        index: take(8),
        policy_version: take(8),
        len: take(8),
        total_return: f64::from_bits(take(8)),
        env_seed: take(8),
        terminated: take(1) as u8,
        // The ticket only sorts an episode into its batch; a hostile one is stale at worst.
        ..EpisodeHeader::default()
    };
    let values = bytes[n..]
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
        .collect();
    (header, values)
}

/// The bytes of [`episode_sample`]'s input for a header and values.
pub fn episode_bytes(header: &EpisodeHeader, values: &[f64]) -> Vec<u8> {
    let mut bytes = Vec::new();
    bytes.extend_from_slice(&header.format.to_le_bytes());
    bytes.extend_from_slice(&header.run_id.to_le_bytes());
    bytes.extend_from_slice(&header.worker.to_le_bytes());
    bytes.extend_from_slice(&header.state_dim.to_le_bytes());
    bytes.extend_from_slice(&header.action_dim.to_le_bytes());
    bytes.extend_from_slice(&header.index.to_le_bytes());
    bytes.extend_from_slice(&header.policy_version.to_le_bytes());
    bytes.extend_from_slice(&header.len.to_le_bytes());
    bytes.extend_from_slice(&header.total_return.to_le_bytes());
    bytes.extend_from_slice(&header.env_seed.to_le_bytes());
    bytes.push(header.terminated);
    for v in values {
        bytes.extend_from_slice(&v.to_le_bytes());
    }
    bytes
}

/// An episode sample as a buggy or hostile process could leave it in shared memory, as
/// the learner receives it: the receiver's run and format checks, the codec's checks,
/// then (if it passes) a learner of the kind the header's index picks (GP-Q, GP-REINFORCE)
/// learns from it beside good episodes, and goes on learning from a good batch afterwards.
pub fn episode(bytes: &[u8]) -> Result<(), String> {
    let (header, values) = episode_sample(bytes);
    if header.run_id != RUN_ID {
        return Err(format!("foreign run {:016x}", header.run_id));
    }
    if header.format != EPISODE_FORMAT {
        header.format().map_err(|e| e.to_string())?;
    }
    match header.index % 2 {
        0 => learn_then_recover::<GpQ>(&header, &values),
        _ => learn_then_recover::<GpReinforce>(&header, &values),
    }
}

fn learn_then_recover<L: Subject>(header: &EpisodeHeader, values: &[f64]) -> Result<(), String> {
    let mut env = L::env();
    let episode =
        read_episode_for(header, values, shapes(env.as_ref())).map_err(|e| e.to_string())?;
    let mut learner = L::fresh(env.as_ref());
    let batching = learner_batch::<L>(&learner, env.as_mut(), &episode);
    let refused = learner
        .learn(&batching, &mut rng(7))
        .map_err(|e| e.to_string());
    // Whatever the hostile episode did, the learner goes on learning from good ones.
    let good = good_batch(&learner, env.as_mut(), batching.len());
    learner
        .learn(&good, &mut rng(8))
        .unwrap_or_else(|err| panic!("a good batch after a hostile episode: {err}"));
    assert!(
        learner.parameters().iter().all(|p| p.is_finite()),
        "the parameters stayed finite"
    );
    refused
}

/// The hostile episode in a batch of the learner's size, beside good episodes.
fn learner_batch<L: Subject>(
    learner: &L,
    env: &mut dyn Environment,
    hostile: &Episode,
) -> Vec<Episode> {
    let mut batch = good_batch(learner, env, 3);
    batch.insert(0, hostile.clone());
    batch
}

/// A policy snapshot's bytes as a worker receives them: decoded within the bounds and
/// checked for the worker's environment; one that passes must act without a panic.
pub fn snapshot(bytes: &[u8]) -> Result<(), String> {
    by_algorithm!(bytes, |L, rest| snapshot_of::<L>(rest))
}

fn snapshot_of<L: Subject>(bytes: &[u8]) -> Result<(), String> {
    let mut env = L::env();
    let snapshot =
        codec::decode_policy::<L>(bytes, shapes(env.as_ref())).map_err(|e| e.to_string())?;
    act_with::<L>(&snapshot, env.as_mut());
    Ok(())
}

/// A checkpoint body (the bytes after the header) with its CRC made valid, as a learner
/// resumes from it: decoded within the bounds and checked against a fresh learner; one
/// that passes must learn, publish and act without a panic.
pub fn checkpoint(bytes: &[u8]) -> Result<(), String> {
    by_algorithm!(bytes, |L, rest| checkpoint_of::<L>(rest))
}

fn checkpoint_of<L: Subject>(body: &[u8]) -> Result<(), String> {
    let mut env = L::env();
    let fresh = L::fresh(env.as_ref());
    let file = checkpoint::frame(body);
    let restored = checkpoint::decode_learner(&file, Path::new("checkpoint.bin"), &fresh)
        .map_err(|e| e.to_string())?;
    let mut learner = restored.learner;
    let batch = good_batch(&learner, env.as_mut(), 4);
    learner
        .learn(&batch, &mut rng(3))
        .map_err(|e| e.to_string())?;
    act_with::<L>(&learner.snapshot(), env.as_mut());
    Ok(())
}

/// The seeds of every corpus, from real learners: checkpoint bodies and snapshots of
/// each algorithm after a few updates, and real episode samples. `(target, name, bytes)`.
pub fn seeds() -> Vec<(&'static str, String, Vec<u8>)> {
    let mut seeds = Vec::new();
    seeds_of::<TabularQ>(0, &mut seeds);
    seeds_of::<GpQ>(1, &mut seeds);
    seeds_of::<Reinforce>(2, &mut seeds);
    seeds_of::<GpReinforce>(3, &mut seeds);
    seeds
}

fn seeds_of<L: Subject>(which: u8, seeds: &mut Vec<(&'static str, String, Vec<u8>)>) {
    let mut env = L::env();
    let mut learner = L::fresh(env.as_ref());
    let name = ALGORITHMS[usize::from(which)];
    let mut stats = None;
    for update in 0..3u64 {
        let batch = good_batch(&learner, env.as_mut(), 4);
        learner.learn(&batch, &mut rng(update)).expect("learns");
        stats = Some(gprl_rl::driver::UpdateStats::after(
            stats.as_ref(),
            &batch,
            learner.basis_size(),
        ));
        let state = LearnerCheckpoint {
            preset: format!("fuzz-{name}"),
            stats: stats.clone().expect("set"),
            wall_s: update as f64,
            learner: &learner,
        };
        let file = checkpoint::encode(&state).expect("encodes");
        let body = file[checkpoint::HEADER_LEN..].to_vec();
        seeds.push((
            "checkpoint",
            format!("{name}-{update}"),
            [vec![which], body].concat(),
        ));
        let snapshot = codec::encode_snapshot(&learner.snapshot()).expect("encodes");
        seeds.push((
            "snapshot",
            format!("{name}-{update}"),
            [vec![which], snapshot].concat(),
        ));
        if which == 1 || which == 3 {
            for (i, episode) in batch.iter().take(2).enumerate() {
                let header = EpisodeHeader {
                    index: u64::from(which == 3),
                    ..codec::episode_header(episode, RUN_ID, 0)
                };
                let mut values = vec![0.0; codec::layout_of(episode).values()];
                codec::write_episode(episode, &mut values);
                seeds.push((
                    "episode",
                    format!("{name}-{update}-{i}"),
                    episode_bytes(&header, &values),
                ));
            }
        }
    }
}
