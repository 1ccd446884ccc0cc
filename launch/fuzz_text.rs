//! A seeded mutator of the text files the binary reads (presets and `--config` files,
//! `--set` values, `gprl gp`'s CSV files, `gprl replay`'s action files), for the tests
//! that fuzz their parsers on the stable toolchain (`docs/fuzzing.md`): the seeds are the
//! project's own files, the mutations what a fuzzer tries first.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// Tokens that have broken parsers: sizes at and past every integer width, non-finite and
/// subnormal floats, empty and unbalanced TOML, separators.
pub const HOSTILE_TOKENS: &[&str] = &[
    "0",
    "-1",
    "1e309",
    "-1e309",
    "nan",
    "inf",
    "-inf",
    "1e-320",
    "4294967296",
    "9223372036854775807",
    "-9223372036854775808",
    "18446744073709551616",
    "1152921504606846976",
    "\"\"",
    "[]",
    "[1e308, -1e308]",
    "{}",
    "{ a = 1 }",
    "true",
    "=",
    "[",
    "]",
    ",",
    ",,",
    "\"\\u0000\"",
    "0x7fffffff",
    "1_000",
    "\n",
    "#",
    "'''",
    "[run]",
    "[[run]]",
    "",
];

/// `cases` mutations of `seed`, reproducible from `rng_seed`.
pub fn mutations(seed: &str, cases: usize, rng_seed: u64) -> Vec<Vec<u8>> {
    let mut rng = StdRng::seed_from_u64(rng_seed);
    (0..cases)
        .map(|_| mutate(seed.as_bytes(), &mut rng))
        .collect()
}

fn mutate(seed: &[u8], rng: &mut StdRng) -> Vec<u8> {
    let mut bytes = seed.to_vec();
    for _ in 0..rng.random_range(1..=3) {
        let at = rng.random_range(0..=bytes.len());
        match rng.random_range(0..6) {
            // Replace the token (a run of non-separators) at `at` by a hostile one.
            0 | 1 => {
                let is_separator = |b: u8| b" \t\n,=[]{}\"".contains(&b);
                let start = bytes[..at]
                    .iter()
                    .rposition(|&b| is_separator(b))
                    .map_or(0, |i| i + 1);
                let end = bytes[at..]
                    .iter()
                    .position(|&b| is_separator(b))
                    .map_or(bytes.len(), |i| at + i);
                let token = HOSTILE_TOKENS[rng.random_range(0..HOSTILE_TOKENS.len())];
                bytes.splice(start..end, token.bytes());
            }
            2 => {
                let token = HOSTILE_TOKENS[rng.random_range(0..HOSTILE_TOKENS.len())];
                bytes.splice(at..at, token.bytes());
            }
            3 => bytes.truncate(at),
            4 => {
                let end = (at + rng.random_range(1..40)).min(bytes.len());
                bytes.drain(at..end);
            }
            _ => {
                let random: Vec<u8> = (0..rng.random_range(1..8)).map(|_| rng.random()).collect();
                bytes.splice(at..at, random);
            }
        }
    }
    bytes
}

/// The check every fuzzed command's error must pass: one line, and blamed on the input
/// (exit status 2), not a failure of gprl.
pub fn assert_refused_in_one_line(err: &anyhow::Error, input: &[u8]) {
    let message = format!("{err:#}");
    let shown = String::from_utf8_lossy(input);
    assert!(
        !message.contains('\n'),
        "not one line: {message}\ninput:\n{shown}"
    );
    assert!(
        err.chain().any(|cause| cause.is::<crate::exit::BadInput>()),
        "not blamed on the input (exit 1): {message}\ninput:\n{shown}"
    );
}
