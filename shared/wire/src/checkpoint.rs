//! Checkpoint files: a fixed header (magic, format version, body length, CRC-32 of the
//! body) and a bincode 2 body, written atomically so that a crash or a full disk never
//! leaves a half-written file where the last good checkpoint was.

use std::fs::{self, File};
use std::io::Write;
use std::path::{Path, PathBuf};

use gprl_rl::driver::UpdateStats;
use gprl_rl::Learner;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

/// The first bytes of every checkpoint file.
const MAGIC: &[u8; 8] = b"GPRLCKPT";
/// Bumped whenever the body's layout changes; older files are refused, not misread.
pub const FORMAT_VERSION: u32 = 2;
/// Magic, version (u32), body length (u64), CRC-32 (u32), all little-endian.
pub const HEADER_LEN: usize = 8 + 4 + 8 + 4;

/// What a learner leaves behind to be continued from: the learner itself (model, policy,
/// optimiser state) and the run's counters. Random streams need no state: they derive from
/// the run seed and the counters.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct LearnerCheckpoint<L> {
    /// The preset the run started from.
    pub preset: String,
    /// Counters after the last update the learner folded in.
    pub stats: UpdateStats,
    /// Wall-clock seconds the run had taken at the checkpoint.
    pub wall_s: f64,
    pub learner: L,
}

/// Why a checkpoint could not be written or read. Every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    // `cause`, not `source`: the message carries it, so an error chain prints it once.
    #[error("checkpoint {path}: {cause}")]
    Io {
        path: PathBuf,
        cause: std::io::Error,
    },
    #[error("checkpoint {path} is not a gprl checkpoint (bad magic bytes)")]
    NotACheckpoint { path: PathBuf },
    #[error(
        "checkpoint {path} has format version {found}, this gprl reads version {FORMAT_VERSION}"
    )]
    IncompatibleVersion { path: PathBuf, found: u32 },
    #[error("checkpoint {path} is truncated: {found} bytes, the header promises {expected}")]
    Truncated {
        path: PathBuf,
        expected: u64,
        found: u64,
    },
    #[error("checkpoint {path} is corrupted: checksum mismatch")]
    Corrupted { path: PathBuf },
    #[error("checkpoint {path} does not decode: {reason}")]
    Decode { path: PathBuf, reason: String },
    #[error("checkpoint {path} holds an invalid learner: {reason}")]
    Invalid { path: PathBuf, reason: String },
    #[error("checkpoint {path}: cannot encode the state: {reason}")]
    Encode { path: PathBuf, reason: String },
}

fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> CheckpointError + '_ {
    move |cause| CheckpointError::Io {
        path: path.to_owned(),
        cause,
    }
}

/// Encode `state` into the bytes of a checkpoint file.
pub fn encode<T: Serialize>(state: &T) -> Result<Vec<u8>, bincode::error::EncodeError> {
    let body = bincode::serde::encode_to_vec(state, bincode::config::standard())?;
    Ok(frame(&body))
}

/// The bytes of a checkpoint file around `body`: the header with its length and CRC.
pub fn frame(body: &[u8]) -> Vec<u8> {
    let mut bytes = Vec::with_capacity(HEADER_LEN + body.len());
    bytes.extend_from_slice(MAGIC);
    bytes.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    bytes.extend_from_slice(&(body.len() as u64).to_le_bytes());
    bytes.extend_from_slice(&crc32fast::hash(body).to_le_bytes());
    bytes.extend_from_slice(body);
    bytes
}

/// Decode the bytes of a checkpoint file; `path` only names the file in errors.
pub fn decode<T: DeserializeOwned>(bytes: &[u8], path: &Path) -> Result<T, CheckpointError> {
    let body = verified_body(bytes, path)?;
    let (state, used) = decode_prefix(body, path)?;
    if used != body.len() {
        return Err(CheckpointError::Decode {
            path: path.to_owned(),
            reason: format!("{} trailing bytes after the state", body.len() - used),
        });
    }
    Ok(state)
}

/// The counters at the front of a [`LearnerCheckpoint`], read without knowing the
/// learner's type: whoever supervises a run learns where its checkpoint stands.
#[derive(Clone, Debug, Deserialize)]
pub struct CheckpointCounters {
    pub preset: String,
    pub stats: UpdateStats,
    pub wall_s: f64,
}

/// Read and verify the checkpoint at `path` (the whole file is checked), and decode only
/// its counters.
pub fn load_counters(path: &Path) -> Result<CheckpointCounters, CheckpointError> {
    let bytes = fs::read(path).map_err(io_error(path))?;
    let body = verified_body(&bytes, path)?;
    Ok(decode_prefix(body, path)?.0)
}

/// The body of a checkpoint file, after its header and checksum were verified.
fn verified_body<'a>(bytes: &'a [u8], path: &Path) -> Result<&'a [u8], CheckpointError> {
    let path_buf = || path.to_owned();
    if bytes.len() < HEADER_LEN || &bytes[..8] != MAGIC {
        return if bytes.len() < HEADER_LEN && MAGIC.starts_with(&bytes[..bytes.len().min(8)]) {
            Err(CheckpointError::Truncated {
                path: path_buf(),
                expected: HEADER_LEN as u64,
                found: bytes.len() as u64,
            })
        } else {
            Err(CheckpointError::NotACheckpoint { path: path_buf() })
        };
    }
    let version = u32::from_le_bytes(array(&bytes[8..12]));
    if version != FORMAT_VERSION {
        return Err(CheckpointError::IncompatibleVersion {
            path: path_buf(),
            found: version,
        });
    }
    let body_len = u64::from_le_bytes(array(&bytes[12..20]));
    let checksum = u32::from_le_bytes(array(&bytes[20..24]));
    let body = &bytes[HEADER_LEN..];
    if body.len() as u64 != body_len {
        return Err(CheckpointError::Truncated {
            path: path_buf(),
            expected: HEADER_LEN as u64 + body_len,
            found: bytes.len() as u64,
        });
    }
    if crc32fast::hash(body) != checksum {
        return Err(CheckpointError::Corrupted { path: path_buf() });
    }
    Ok(body)
}

/// Decode a `T` from the front of `body`; returns it with the bytes it used.
fn decode_prefix<T: DeserializeOwned>(
    body: &[u8],
    path: &Path,
) -> Result<(T, usize), CheckpointError> {
    crate::decode::decode_prefix(body).map_err(|err| CheckpointError::Decode {
        path: path.to_owned(),
        reason: crate::decode::describe(&err),
    })
}

/// A fixed-size array from a slice of exactly that length.
fn array<const N: usize>(slice: &[u8]) -> [u8; N] {
    slice.try_into().expect("header fields have fixed lengths")
}

/// Write `state` to `path` atomically: into a temporary file beside it, fsync, rename
/// over `path`, fsync the directory. Until the rename, the previous file stays intact.
pub fn save<T: Serialize>(path: &Path, state: &T) -> Result<(), CheckpointError> {
    let bytes = encode(state).map_err(|err| CheckpointError::Encode {
        path: path.to_owned(),
        reason: err.to_string(),
    })?;
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let mut name = path.file_name().unwrap_or_default().to_owned();
    name.push(".tmp");
    let temporary = dir.join(name);
    let result = (|| {
        let mut file = File::create(&temporary)?;
        file.write_all(&bytes)?;
        file.sync_all()?;
        fs::rename(&temporary, path)?;
        File::open(dir)?.sync_all()
    })();
    if result.is_err() {
        // Best effort: a failed write must not leave its debris behind.
        let _ = fs::remove_file(&temporary);
    }
    result.map_err(io_error(path))
}

/// Read and verify the checkpoint at `path`.
pub fn load<T: DeserializeOwned>(path: &Path) -> Result<T, CheckpointError> {
    let bytes = fs::read(path).map_err(io_error(path))?;
    decode(&bytes, path)
}

/// Read, verify and check the learner checkpoint at `path` before a learner starts from
/// it: the CRC only catches accidents, so the decoded state must also pass its
/// invariants ([`check_learner`]) against `fresh`, a learner built from the run's
/// configuration.
pub fn load_learner<L: Learner>(
    path: &Path,
    fresh: &L,
) -> Result<LearnerCheckpoint<L>, CheckpointError> {
    let bytes = fs::read(path).map_err(io_error(path))?;
    decode_learner(&bytes, path, fresh)
}

/// [`load_learner`] of the bytes of a checkpoint file; `path` only names it in errors.
pub fn decode_learner<L: Learner>(
    bytes: &[u8],
    path: &Path,
    fresh: &L,
) -> Result<LearnerCheckpoint<L>, CheckpointError> {
    let checkpoint: LearnerCheckpoint<L> = decode(bytes, path)?;
    check_learner(&checkpoint, fresh).map_err(|reason| CheckpointError::Invalid {
        path: path.to_owned(),
        reason,
    })?;
    Ok(checkpoint)
}

/// The invariants of a decoded learner checkpoint: counters that agree with each other
/// and with the learner, and the learner's own ([`Learner::check_restored`]).
pub fn check_learner<L: Learner>(
    checkpoint: &LearnerCheckpoint<L>,
    fresh: &L,
) -> Result<(), String> {
    let stats = &checkpoint.stats;
    if stats.episodes < stats.updates || stats.env_steps < stats.episodes {
        return Err(format!(
            "counters disagree: {} updates, {} episodes, {} environment steps (every update \
             takes an episode, every episode a step)",
            stats.updates, stats.episodes, stats.env_steps
        ));
    }
    for (name, value) in [
        ("mean return", stats.mean_return),
        ("mean steps", stats.mean_steps),
        ("wall-clock seconds", checkpoint.wall_s),
    ] {
        if !value.is_finite() {
            return Err(format!("the {name} {value} is not finite"));
        }
    }
    if checkpoint.wall_s < 0.0 || stats.mean_steps < 0.0 {
        return Err("a negative time or episode length".to_owned());
    }
    if stats.basis_size != checkpoint.learner.basis_size() {
        return Err(format!(
            "the counters' basis size {} is not the learner's {}",
            stats.basis_size,
            checkpoint.learner.basis_size()
        ));
    }
    checkpoint
        .learner
        .check_restored(fresh, stats)
        .map_err(|err| err.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    #[derive(Debug, PartialEq, Serialize, Deserialize)]
    struct State {
        weights: Vec<f64>,
        updates: u64,
    }

    fn state() -> State {
        State {
            weights: vec![0.1, -2.5, f64::MIN_POSITIVE, 1e300],
            updates: 42,
        }
    }

    #[test]
    fn round_trip_is_exact() {
        let dir = tempfile::tempdir().expect("temp dir");
        let path = dir.path().join("learner.ckpt");
        save(&path, &state()).expect("save");
        assert_eq!(load::<State>(&path).expect("load"), state());
        assert!(!dir.path().join("learner.ckpt.tmp").exists());
    }

    #[test]
    fn truncated_flipped_and_foreign_files_are_refused() {
        let path = Path::new("test.ckpt");
        let bytes = encode(&state()).expect("encode");
        let truncated = &bytes[..bytes.len() - 1];
        assert!(matches!(
            decode::<State>(truncated, path),
            Err(CheckpointError::Truncated { .. })
        ));
        assert!(matches!(
            decode::<State>(&bytes[..5], path),
            Err(CheckpointError::Truncated { .. })
        ));
        for position in [HEADER_LEN, bytes.len() / 2, bytes.len() - 1] {
            let mut flipped = bytes.clone();
            flipped[position] ^= 0x10;
            assert!(matches!(
                decode::<State>(&flipped, path),
                Err(CheckpointError::Corrupted { .. })
            ));
        }
        let mut other_version = bytes.clone();
        other_version[8] = 99;
        assert!(matches!(
            decode::<State>(&other_version, path),
            Err(CheckpointError::IncompatibleVersion { found: 99, .. })
        ));
        assert!(matches!(
            decode::<State>(b"hello world, not a file!", path),
            Err(CheckpointError::NotACheckpoint { .. })
        ));
        let message = decode::<State>(truncated, path)
            .expect_err("refused")
            .to_string();
        assert!(message.contains("test.ckpt"), "{message}");
    }

    #[test]
    fn the_counters_of_a_learner_checkpoint_read_without_the_learner_type() {
        let dir = tempfile::tempdir().expect("temp dir");
        let path = dir.path().join("checkpoint.bin");
        let stats = UpdateStats {
            updates: 7,
            episodes: 28,
            env_steps: 900,
            mean_return: -1.5,
            mean_steps: 32.0,
            basis_size: 12,
            policy_versions: None,
        };
        let checkpoint = LearnerCheckpoint {
            preset: "pole-reinforce".to_owned(),
            stats: stats.clone(),
            wall_s: 3.25,
            learner: state(),
        };
        save(&path, &checkpoint).expect("save");
        let counters = load_counters(&path).expect("counters");
        assert_eq!(counters.preset, "pole-reinforce");
        assert_eq!(counters.stats, stats);
        assert_eq!(counters.wall_s, 3.25);
        let mut bytes = fs::read(&path).expect("read");
        let last = bytes.len() - 1;
        bytes[last] ^= 1;
        fs::write(&path, bytes).expect("write");
        assert!(matches!(
            load_counters(&path),
            Err(CheckpointError::Corrupted { .. })
        ));
    }

    #[test]
    fn a_failed_save_keeps_the_previous_checkpoint() {
        let dir = tempfile::tempdir().expect("temp dir");
        let path = dir.path().join("learner.ckpt");
        save(&path, &state()).expect("first save");
        // A state that cannot be encoded (a map with non-string keys is fine for bincode,
        // so use a serialiser error instead): a Serialize impl that always fails.
        struct Unencodable;
        impl Serialize for Unencodable {
            fn serialize<S: serde::Serializer>(&self, _: S) -> Result<S::Ok, S::Error> {
                Err(serde::ser::Error::custom("refuses"))
            }
        }
        assert!(save(&path, &Unencodable).is_err());
        assert_eq!(
            load::<State>(&path).expect("previous checkpoint intact"),
            state()
        );
    }
}
