//! The fuzz targets' regression tests: every corpus input and every input that once
//! crashed a target (`fuzz/corpus/<target>/`, `fuzz/crashes/<target>/`) goes through its
//! target again, and a seeded mutator runs each target over changed seeds (the stable
//! stand-in for a fuzzer's first minutes; `docs/fuzzing.md` runs AFL over the same
//! targets).

use std::fs;
use std::path::{Path, PathBuf};

use rand::{Rng, SeedableRng};

type Target = fn(&[u8]) -> Result<(), String>;

const TARGETS: [(&str, Target); 3] = [
    ("episode", gprl_fuzz::episode),
    ("snapshot", gprl_fuzz::snapshot),
    ("checkpoint", gprl_fuzz::checkpoint),
];

fn inputs(kind: &str, target: &str) -> Vec<(PathBuf, Vec<u8>)> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join(kind)
        .join(target);
    let Ok(entries) = fs::read_dir(&dir) else {
        return Vec::new();
    };
    let mut files: Vec<_> = entries
        .map(|entry| entry.expect("a directory entry").path())
        .filter(|path| path.is_file())
        .map(|path| {
            let bytes = fs::read(&path).expect("readable");
            (path, bytes)
        })
        .collect();
    files.sort();
    files
}

#[test]
fn every_corpus_seed_the_project_wrote_is_accepted() {
    for (name, target) in TARGETS {
        let seeds = inputs("corpus", name);
        assert!(seeds.len() >= 4, "{name}: {} seeds", seeds.len());
        for (path, bytes) in seeds {
            // Seeds are real checkpoints, snapshots and episodes: refusing one is a false
            // alarm of the invariants.
            if let Err(err) = target(&bytes) {
                panic!("{}: refused: {err}", path.display());
            }
        }
    }
}

#[test]
fn every_crash_input_is_refused_or_handled_without_a_panic() {
    for (name, target) in TARGETS {
        for (path, bytes) in inputs("crashes", name) {
            let outcome = target(&bytes);
            if let Err(err) = outcome {
                assert!(!err.contains('\n'), "{}: one line: {err}", path.display());
            }
        }
    }
}

/// A seed with a few bytes changed, cut short, or grown: what a fuzzer tries first.
fn mutate(seed: &[u8], rng: &mut impl Rng) -> Vec<u8> {
    let mut bytes = seed.to_vec();
    match rng.random_range(0..10) {
        0 => bytes.truncate(rng.random_range(0..=bytes.len())),
        1 => bytes.extend((0..rng.random_range(1..64)).map(|_| rng.random::<u8>())),
        _ => {
            for _ in 0..rng.random_range(1..=4) {
                if bytes.len() > 1 {
                    let at = rng.random_range(1..bytes.len());
                    bytes[at] = match rng.random_range(0..4) {
                        0 => 0,
                        1 => 0xff,
                        2 => bytes[at] ^ (1 << rng.random_range(0..8)),
                        _ => rng.random(),
                    };
                }
            }
        }
    }
    bytes
}

#[test]
fn mutated_seeds_are_refused_in_one_line_or_handled_never_a_panic() {
    let cases: usize = std::env::var("GPRL_FUZZ_CASES")
        .ok()
        .and_then(|n| n.parse().ok())
        .unwrap_or(300);
    let mut rng = rand::rngs::StdRng::seed_from_u64(15);
    for (name, target) in TARGETS {
        let seeds = inputs("corpus", name);
        let (mut refused, mut accepted) = (0, 0);
        for case in 0..cases {
            let (path, seed) = &seeds[case % seeds.len()];
            let bytes = mutate(seed, &mut rng);
            match target(&bytes) {
                Ok(()) => accepted += 1,
                Err(err) => {
                    refused += 1;
                    assert!(!err.contains('\n'), "{}: {err}", path.display());
                }
            }
        }
        eprintln!("{name}: {cases} mutated seeds, {refused} refused, {accepted} accepted");
    }
}

/// The measurement: GP-REINFORCE checkpoints with a few random body bytes changed
/// and the CRC recomputed (150 of them), each resumed from as a learner would be.
#[test]
fn tampered_gp_reinforce_checkpoints_with_a_valid_crc_are_counted() {
    let seeds: Vec<_> = inputs("corpus", "checkpoint")
        .into_iter()
        .filter(|(path, _)| path.to_string_lossy().contains("gp-reinforce"))
        .collect();
    assert!(!seeds.is_empty());
    let mut rng = rand::rngs::StdRng::seed_from_u64(150);
    let (mut refused, mut resumed, mut decoded) = (0, 0, 0);
    for case in 0..150 {
        let mut bytes = seeds[case % seeds.len()].1.clone();
        for _ in 0..rng.random_range(1..=4) {
            let at = rng.random_range(1..bytes.len());
            bytes[at] = rng.random();
        }
        // What resuming checked before the invariants: the header, the CRC and bincode.
        let file = gprl_wire::checkpoint::frame(&bytes[1..]);
        let path = Path::new("checkpoint.bin");
        type Saved = gprl_wire::checkpoint::LearnerCheckpoint<
            gprl_rl::algorithms::gp_reinforce::GpReinforce,
        >;
        if gprl_wire::checkpoint::decode::<Saved>(&file, path).is_ok() {
            decoded += 1;
        }
        match gprl_fuzz::checkpoint(&bytes) {
            Ok(()) => resumed += 1,
            Err(_) => refused += 1,
        }
    }
    eprintln!(
        "GP-REINFORCE checkpoints, 1-4 random body bytes changed, CRC recomputed: 150 tried; \
         {decoded} decode (what resuming accepted before), {refused} refused, {resumed} \
         resumed from"
    );
    assert!(resumed <= decoded);
    assert_eq!(refused + resumed, 150);
}
