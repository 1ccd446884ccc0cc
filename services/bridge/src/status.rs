//! What a learner host's bridge knows about the rollout hosts, written to `bridge.json`
//! in the run's directory (atomically) while it runs and as it stops; the launcher puts
//! its `hosts` list into `summary.json`. And the other way, [`RunFailure`]: the launcher
//! leaves the reason a run failed for its bridge, which tells the rollout hosts.

use std::io::Write;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::BridgeError;

/// The file in the run's directory.
pub const STATUS_FILE: &str = "bridge.json";

/// One rollout host, over all the times it joined.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct HostStatus {
    /// The number the learner host gave it.
    pub host: u32,
    /// The run's worker numbers it runs.
    pub workers: Vec<u32>,
    /// Episodes its workers published into its own iceoryx2 domain (their reports).
    pub published: u64,
    /// Episodes its bridge took from there and put on the network (its reports).
    pub forwarded: u64,
    /// Episodes the learner host's bridge received from it and handed to the learner.
    pub received: u64,
    /// Episodes from it that could not be read (counted and logged, never passed on).
    pub refused: u64,
    /// Episodes lost when it went away: forwarded but not received, or in flight in its
    /// workers.
    pub lost: u64,
    /// Whether it sent its closing report (it stopped in order).
    pub closed: bool,
    /// Whether it is connected now.
    pub alive: bool,
}

/// Every rollout host the run has seen.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct BridgeStatus {
    pub hosts: Vec<HostStatus>,
}

impl BridgeStatus {
    /// Write the status to `dir/bridge.json` through a temporary file, so a reader never
    /// sees half of it.
    pub fn save(&self, dir: &Path) -> Result<(), BridgeError> {
        let text = serde_json::to_string_pretty(self).unwrap_or_default();
        write_atomically(dir, STATUS_FILE, text.as_bytes(), false)
    }

    pub fn load(dir: &Path) -> Result<Self, BridgeError> {
        let path = dir.join(STATUS_FILE);
        let text = std::fs::read(&path).map_err(|source| BridgeError::Io {
            action: format!("read {}", path.display()),
            source,
        })?;
        crate::codec::from_json("bridge status", &text)
    }
}

/// Write `dir/name` through a temporary file, so a reader never sees half of it; `sync`:
/// on disk, not only in the page cache, before returning.
pub(crate) fn write_atomically(
    dir: &Path,
    name: &str,
    bytes: &[u8],
    sync: bool,
) -> Result<(), BridgeError> {
    let path = dir.join(name);
    let temporary = dir.join(format!("{name}.tmp"));
    let write = || -> std::io::Result<()> {
        let mut file = std::fs::File::create(&temporary)?;
        file.write_all(bytes)?;
        if sync {
            file.sync_all()?;
        }
        std::fs::rename(&temporary, &path)?;
        if sync {
            std::fs::File::open(dir)?.sync_all()?;
        }
        Ok(())
    };
    write().map_err(|source| BridgeError::Io {
        action: format!("write {}", path.display()),
        source,
    })
}

/// Why the learner host's run failed, in the file `run_failed` of the run's directory:
/// the launcher writes it before it stops the bridge, and the stopping bridge tells every
/// rollout host that the run failed instead of that it ended (their `gprl join` exits 1).
pub struct RunFailure;

impl RunFailure {
    /// The file in the run's directory.
    pub const FILE: &'static str = "run_failed";

    /// Leave `reason` for the bridge that is about to be stopped.
    pub fn note(dir: &Path, reason: &str) -> Result<(), BridgeError> {
        let path = dir.join(Self::FILE);
        std::fs::write(&path, reason).map_err(|source| BridgeError::Io {
            action: format!("write {}", path.display()),
            source,
        })
    }

    /// Remove what an earlier run in the same directory left (a resumed run starts clean).
    pub fn clear(dir: &Path) -> Result<(), BridgeError> {
        let path = dir.join(Self::FILE);
        match std::fs::remove_file(&path) {
            Err(source) if source.kind() != std::io::ErrorKind::NotFound => Err(BridgeError::Io {
                action: format!("remove {}", path.display()),
                source,
            }),
            _ => Ok(()),
        }
    }

    /// The reason the run failed, if the launcher left one.
    pub fn reason(dir: &Path) -> Option<String> {
        std::fs::read_to_string(dir.join(Self::FILE)).ok()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_status_file_round_trips() {
        let dir = tempfile::tempdir().unwrap();
        let status = BridgeStatus {
            hosts: vec![HostStatus {
                host: 1,
                workers: vec![1, 2],
                published: 5,
                forwarded: 5,
                received: 4,
                ..Default::default()
            }],
        };
        status.save(dir.path()).unwrap();
        assert_eq!(BridgeStatus::load(dir.path()).unwrap(), status);
        assert!(!dir.path().join("bridge.json.tmp").exists());
    }

    #[test]
    fn a_failure_is_noted_read_and_cleared() {
        let dir = tempfile::tempdir().unwrap();
        assert_eq!(RunFailure::reason(dir.path()), None);
        RunFailure::clear(dir.path()).unwrap();
        RunFailure::note(dir.path(), "the worker 0 died").unwrap();
        assert_eq!(
            RunFailure::reason(dir.path()).as_deref(),
            Some("the worker 0 died")
        );
        RunFailure::clear(dir.path()).unwrap();
        assert_eq!(RunFailure::reason(dir.path()), None);
    }
}
