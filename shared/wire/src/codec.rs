//! Episodes to samples and back, and policy snapshots to bytes and back.
//!
//! Everything that arrives from another process is checked before anyone uses it: a
//! sample whose lengths disagree or that holds a non-finite number is refused with a
//! [`RefusedEpisode`] that says why, never turned into an [`Episode`].

use gprl_rl::allotment::Share;
use gprl_rl::{Episode, Learner, Shapes};
use serde::de::DeserializeOwned;
use serde::Serialize;

use crate::decode;
use crate::layout::EpisodeLayout;
use crate::messages::{EpisodeHeader, SnapshotHeader, EPISODE_FORMAT};
use crate::ports::Header;
use crate::WireError;

/// Why an episode sample was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RefusedEpisode {
    #[error("state dimension {state_dim} or action dimension {action_dim} is 0")]
    NoDimension { state_dim: u32, action_dim: u32 },
    #[error("header says {len} steps ({expected} values), the sample holds {values} values")]
    Length {
        len: u64,
        expected: usize,
        values: usize,
    },
    #[error("step {step} holds a non-finite number")]
    NonFinite { step: usize },
    #[error("header return {header} disagrees with the rewards' sum {sum}")]
    Return { header: f64, sum: f64 },
    #[error("an empty episode (no action taken)")]
    Empty,
    #[error(
        "its states have {state_dim} components and its actions {action_dim}, this run's \
         have {expected_state_dim} and {expected_action_dim}"
    )]
    Shapes {
        state_dim: u32,
        action_dim: u32,
        expected_state_dim: usize,
        expected_action_dim: usize,
    },
}

/// The header of `episode` as it goes on the wire.
pub fn episode_header(episode: &Episode, run_id: u64, env_seed: u64) -> EpisodeHeader {
    EpisodeHeader {
        format: EPISODE_FORMAT,
        run_id,
        worker: episode.worker,
        state_dim: episode.state_dim as u32,
        action_dim: episode.action_dim as u32,
        index: episode.index,
        policy_version: episode.policy_version,
        len: episode.len() as u64,
        total_return: episode.total_return(),
        env_seed,
        terminated: u8::from(episode.terminated),
        // No allotment: a sender that has one writes it with `with_ticket`.
        epoch: 0,
        batch: 0,
        incarnation: 0,
        slot: 0,
    }
}

/// The layout of `episode`'s values on the wire.
pub fn layout_of(episode: &Episode) -> EpisodeLayout {
    EpisodeLayout {
        state_dim: episode.state_dim,
        action_dim: episode.action_dim,
        len: episode.len(),
    }
}

/// Write `episode` into a loaned slice of `layout_of(episode).values()` values.
pub fn write_episode(episode: &Episode, values: &mut [f64]) {
    let (states, actions, rewards) = layout_of(episode).split_mut(values);
    states.copy_from_slice(&episode.states);
    actions.copy_from_slice(&episode.actions);
    rewards.copy_from_slice(&episode.rewards);
}

/// Read an episode from a received header and values, checking everything the receiver
/// did not (it checked the run and the format: [`Header`]).
pub fn read_episode(header: &EpisodeHeader, values: &[f64]) -> Result<Episode, RefusedEpisode> {
    debug_assert!(header.format().is_ok());
    if header.state_dim == 0 || header.action_dim == 0 {
        return Err(RefusedEpisode::NoDimension {
            state_dim: header.state_dim,
            action_dim: header.action_dim,
        });
    }
    if header.len == 0 {
        return Err(RefusedEpisode::Empty);
    }
    let layout = EpisodeLayout::of(header);
    if layout.values() != values.len() {
        return Err(RefusedEpisode::Length {
            len: header.len,
            expected: layout.values(),
            values: values.len(),
        });
    }
    let (states, actions, rewards) = layout.split(values);
    // The first step that holds a non-finite number: its reward, its action, the state
    // before it or the state after it.
    let first_bad = |values: &[f64], per_step: usize| {
        values
            .iter()
            .position(|v| !v.is_finite())
            .map(|i| i / per_step)
    };
    let bad = [
        first_bad(rewards, 1),
        first_bad(actions, layout.action_dim),
        first_bad(states, layout.state_dim).map(|t| t.saturating_sub(1)),
    ];
    if let Some(step) = bad.into_iter().flatten().min() {
        return Err(RefusedEpisode::NonFinite { step });
    }
    let mut episode = Episode::new(
        header.worker,
        header.index,
        header.policy_version,
        &states[..layout.state_dim],
        layout.action_dim,
    );
    episode.states = states.to_vec();
    episode.actions = actions.to_vec();
    episode.rewards = rewards.to_vec();
    episode.terminated = header.terminated != 0;
    let sum = episode.total_return();
    if !header.total_return.is_finite()
        || (sum - header.total_return).abs() > 1e-9 * (1.0 + sum.abs())
    {
        return Err(RefusedEpisode::Return {
            header: header.total_return,
            sum,
        });
    }
    Ok(episode)
}

/// [`read_episode`] for a run whose environment has `shapes`: an episode of other
/// dimensions is refused here, before a learner sees it.
pub fn read_episode_for(
    header: &EpisodeHeader,
    values: &[f64],
    shapes: Shapes,
) -> Result<Episode, RefusedEpisode> {
    if header.state_dim as usize != shapes.state_dim
        || header.action_dim as usize != shapes.action_dim
    {
        return Err(RefusedEpisode::Shapes {
            state_dim: header.state_dim,
            action_dim: header.action_dim,
            expected_state_dim: shapes.state_dim,
            expected_action_dim: shapes.action_dim,
        });
    }
    read_episode(header, values)
}

/// The bincode encoding of a snapshot (what the learner publishes).
pub fn encode_snapshot<S: Serialize>(snapshot: &S) -> Result<Vec<u8>, WireError> {
    bincode::serde::encode_to_vec(snapshot, bincode::config::standard())
        .map_err(|e| WireError::Snapshot(e.to_string()))
}

/// The most bytes `learner`'s snapshots will take encoded: the current snapshot's, and
/// the values it may still gain ([`Learner::snapshot_growth`]). The snapshot service is
/// sized for this, so the shared-memory estimate holds for every algorithm and budget.
pub fn snapshot_capacity<L: Learner>(learner: &L) -> Result<usize, WireError> {
    // bincode writes an f64 in 8 bytes; the lengths and counters that grow with it are
    // variable-length integers, a few bytes more each at most.
    const LENGTHS_SLACK: usize = 64;
    let now = encode_snapshot(&learner.snapshot())?.len();
    Ok(now + 8 * learner.snapshot_growth() + LENGTHS_SLACK)
}

/// Bytes of one allotment entry behind a snapshot's encoding: the share's worker
/// incarnation (u64), its episodes (u32) and its revision (u32), little-endian.
pub const SHARE_BYTES: usize = 16;

/// The bytes `shares` allotment entries add to a snapshot sample.
pub fn allotment_bytes(shares: u32) -> usize {
    SHARE_BYTES * shares as usize
}

/// The allotment entries of a snapshot for `workers` workers at most: one share per
/// worker for the open batch and, with `run.policy_lag = 1`, one for the batch ahead.
pub fn most_shares(workers: u32) -> u32 {
    workers.saturating_mul(2)
}

/// `snapshot` followed by `shares`, as a snapshot sample carries them.
pub fn snapshot_sample(snapshot: &[u8], shares: &[Share]) -> Vec<u8> {
    let mut bytes = Vec::with_capacity(snapshot.len() + SHARE_BYTES * shares.len());
    bytes.extend_from_slice(snapshot);
    for share in shares {
        bytes.extend_from_slice(&share.incarnation.to_le_bytes());
        bytes.extend_from_slice(&share.episodes.to_le_bytes());
        bytes.extend_from_slice(&share.revision.to_le_bytes());
    }
    bytes
}

/// A snapshot sample's encoding and allotment, checked against its header: `None` when
/// the lengths disagree.
pub fn split_snapshot_sample<'a>(
    header: &SnapshotHeader,
    items: &'a [u8],
) -> Option<(&'a [u8], Vec<Share>)> {
    let len = usize::try_from(header.len).ok()?;
    let tail = SHARE_BYTES.checked_mul(header.shares as usize)?;
    if len.checked_add(tail)? != items.len() {
        return None;
    }
    let (snapshot, allotment) = items.split_at(len);
    let shares = allotment
        .chunks_exact(SHARE_BYTES)
        .map(|entry| {
            let (incarnation, counts) = entry.split_at(8);
            let (episodes, revision) = counts.split_at(4);
            Share {
                incarnation: u64::from_le_bytes(incarnation.try_into().unwrap_or_default()),
                episodes: u32::from_le_bytes(episodes.try_into().unwrap_or_default()),
                revision: u32::from_le_bytes(revision.try_into().unwrap_or_default()),
            }
        })
        .collect();
    Some((snapshot, shares))
}

/// A snapshot decoded from the bytes of a sample (bounded: [`crate::decode`]).
pub fn decode_snapshot<S: DeserializeOwned>(bytes: &[u8]) -> Result<S, WireError> {
    decode::decode_exact(bytes).map_err(WireError::Snapshot)
}

/// `L`'s policy snapshot from the bytes of a sample, decoded and checked for an
/// environment of `shapes` ([`Learner::check_snapshot`]): an actor built from it is safe.
pub fn decode_policy<L: Learner>(bytes: &[u8], shapes: Shapes) -> Result<L::Snapshot, WireError> {
    let snapshot = decode_snapshot(bytes)?;
    L::check_snapshot(&snapshot, shapes).map_err(|err| WireError::Snapshot(err.to_string()))?;
    Ok(snapshot)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample_of(episode: &Episode) -> (EpisodeHeader, Vec<f64>) {
        let header = episode_header(episode, 7, 42);
        let mut values = vec![0.0; layout_of(episode).values()];
        write_episode(episode, &mut values);
        (header, values)
    }

    fn episode() -> Episode {
        let mut episode = Episode::new(2, 5, 3, &[0.1, -0.2], 1);
        episode.push(&[1.0], -1.0, &[0.2, -0.1]);
        episode.push(&[2.0], -0.5, &[0.3, 0.0]);
        episode.terminated = true;
        episode
    }

    #[test]
    fn an_episode_survives_the_wire_exactly() {
        let original = episode();
        let (header, values) = sample_of(&original);
        assert_eq!(read_episode(&header, &values), Ok(original));
    }

    #[test]
    fn a_wide_episode_with_float32_observations_survives_bit_for_bit() {
        // HalfCheetah's shapes: 17-D observations (float32, as gymnasium gives them), 6-D
        // actions.
        let observation = |t: u32| -> Vec<f64> {
            (0..17)
                .map(|i| f64::from((t * 17 + i) as f32 * 0.1f32))
                .collect()
        };
        let mut original = Episode::new(1, 9, 4, &observation(0), 6);
        for t in 1..=30 {
            let action: Vec<f64> = (0..6).map(|i| f64::from(i) * 0.1 - f64::from(t)).collect();
            original.push(&action, 0.5 * f64::from(t), &observation(t));
        }
        let (header, values) = sample_of(&original);
        assert_eq!((header.state_dim, header.action_dim), (17, 6));
        let received = read_episode(&header, &values).expect("well formed");
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&received.states), bits(&original.states));
        assert_eq!(received.action(3), original.action(3));
        assert_eq!(received, original);
    }

    #[test]
    fn inconsistent_or_non_finite_samples_are_refused() {
        let (header, values) = sample_of(&episode());
        assert!(matches!(
            read_episode(&header, &values[..values.len() - 1]),
            Err(RefusedEpisode::Length { .. })
        ));
        // The states come first, two values each: state 2, component 1.
        let mut bad = values.clone();
        bad[2 * 2 + 1] = f64::INFINITY;
        assert_eq!(
            read_episode(&header, &bad),
            Err(RefusedEpisode::NonFinite { step: 1 })
        );
        // Then the actions, then the rewards.
        let mut bad = values.clone();
        bad[3 * 2 + 2] = -3.0;
        assert!(matches!(
            read_episode(&header, &bad),
            Err(RefusedEpisode::Return { .. })
        ));
        let future = EpisodeHeader {
            format: EPISODE_FORMAT + 1,
            ..header
        };
        assert_eq!(
            future.format(),
            Err(crate::ports::Refusal::Format {
                expected: EPISODE_FORMAT,
                got: EPISODE_FORMAT + 1
            })
        );
        let wide = EpisodeHeader {
            state_dim: 9,
            ..header
        };
        assert!(matches!(
            read_episode(&wide, &values),
            Err(RefusedEpisode::Length { .. })
        ));
        let absurd = EpisodeHeader {
            len: u64::MAX,
            ..header
        };
        assert!(matches!(
            read_episode(&absurd, &values),
            Err(RefusedEpisode::Length { .. })
        ));
        let none = EpisodeHeader {
            action_dim: 0,
            ..header
        };
        assert!(matches!(
            read_episode(&none, &values),
            Err(RefusedEpisode::NoDimension { .. })
        ));
    }

    #[test]
    fn a_gp_q_snapshot_stays_within_its_capacity_while_its_basis_fills() {
        use gprl_rl::algorithms::gp_q::{Config, GpQ};
        use gprl_rl::envs::mountain_car::{self, MountainCar};
        use rand::{Rng, SeedableRng};

        let env = MountainCar::new(&mountain_car::Config::default());
        let budget = 24;
        let config = Config {
            budget,
            ..Config::default()
        };
        let mut learner = GpQ::new(&config, &env).expect("valid");
        let capacity = snapshot_capacity(&learner).expect("encodes");
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let mut random_state = || [rng.random_range(-1.2..0.6), rng.random_range(-0.07..0.07)];
        let mut index = 0;
        while learner.basis_size() < budget {
            let mut episode = Episode::new(0, index, 0, &random_state(), 1);
            for t in 0..20 {
                episode.push(&[(t % 3) as f64], -1.0, &random_state());
            }
            learner
                .learn(&[episode], &mut rand::rngs::StdRng::seed_from_u64(index))
                .expect("learns");
            index += 1;
            let bytes = encode_snapshot(&learner.snapshot()).expect("encodes").len();
            assert!(bytes <= capacity, "{bytes} bytes > capacity {capacity}");
        }
        let full = encode_snapshot(&learner.snapshot()).expect("encodes").len();
        assert!(
            capacity - full < 128,
            "capacity {capacity}, full {full}: not tight"
        );
    }

    #[test]
    fn snapshots_round_trip_and_garbage_is_an_error() {
        let snapshot = (3u64, vec![0.5f64, -1.25, f64::MAX]);
        let bytes = encode_snapshot(&snapshot).expect("encodes");
        assert_eq!(
            decode_snapshot::<(u64, Vec<f64>)>(&bytes).expect("decodes"),
            snapshot
        );
        assert!(decode_snapshot::<(u64, Vec<f64>)>(&bytes[..bytes.len() - 1]).is_err());
    }

    #[test]
    fn an_allotment_travels_behind_the_snapshot_and_a_length_mismatch_is_refused() {
        let shares = [
            Share {
                incarnation: 0,
                episodes: 2,
                revision: 0,
            },
            Share {
                incarnation: 1 << 40,
                episodes: u32::MAX,
                revision: 7,
            },
        ];
        let bytes = snapshot_sample(b"policy", &shares);
        let mut header = SnapshotHeader {
            len: 6,
            shares: 2,
            ..SnapshotHeader::default()
        };
        let (snapshot, read) = split_snapshot_sample(&header, &bytes).expect("fits");
        assert_eq!((snapshot, read.as_slice()), (&b"policy"[..], &shares[..]));
        header.shares = 3;
        assert!(split_snapshot_sample(&header, &bytes).is_none());
        header.shares = u32::MAX;
        header.len = u64::MAX;
        assert!(split_snapshot_sample(&header, &bytes).is_none());
        let plain = SnapshotHeader {
            len: 6,
            ..SnapshotHeader::default()
        };
        assert_eq!(
            split_snapshot_sample(&plain, b"policy").map(|s| s.1),
            Some(vec![])
        );
    }
}
