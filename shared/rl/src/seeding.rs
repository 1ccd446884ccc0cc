//! Every random stream of a run derives from (run seed, stream, worker, episode), so a
//! run reproduces whichever process executes which episode.

use rand::rngs::StdRng;
use rand::SeedableRng;

/// The independent random streams of one episode (and of the learner).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u64)]
pub enum Stream {
    /// Start states of an episode (owned by whoever resets the environment).
    Reset = 1,
    /// The actor's exploration noise.
    Act = 2,
    /// The learner's own randomness (subsampling, initial parameters), per update.
    Learn = 3,
    /// Evaluation start states.
    Evaluation = 4,
}

/// SplitMix64's finaliser: a bijective mixer with good avalanche.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The random stream `stream` of episode `episode` of worker `worker` in the run `seed`.
/// For [`Stream::Learn`] pass the update index as `episode` and 0 as `worker`.
pub fn rng(seed: u64, stream: Stream, worker: u32, episode: u64) -> StdRng {
    let key = mix(mix(mix(mix(seed) ^ stream as u64) ^ u64::from(worker)) ^ episode);
    StdRng::seed_from_u64(key)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    #[test]
    fn streams_are_reproducible_and_distinct() {
        let draw = |s, w, e| rng(42, s, w, e).random::<u64>();
        assert_eq!(draw(Stream::Act, 1, 2), draw(Stream::Act, 1, 2));
        assert_ne!(draw(Stream::Act, 1, 2), draw(Stream::Reset, 1, 2));
        assert_ne!(draw(Stream::Act, 1, 2), draw(Stream::Act, 2, 1));
        assert_ne!(draw(Stream::Act, 0, 1), draw(Stream::Act, 1, 0));
    }
}
