//! iceoryx2 message types, service names and the checkpoint codec shared by every gprl
//! process.
//!
//! - [`messages`]: the `#[repr(C)]` plain-data types that live in shared memory;
//! - [`run`]: a run's id, its iceoryx2 configuration, service names and leftover files;
//! - [`channels`]: the services with their limits, and the sending and receiving ends;
//! - [`codec`]: episodes to samples and back (checked), snapshots to bytes and back;
//! - [`checkpoint`]: checkpoint files (header, CRC, bincode body, atomic save).
//!
//! Every process links this one crate, so every process agrees on the types.

pub mod channels;
pub mod checkpoint;
pub mod codec;
pub mod messages;
pub mod run;

pub use channels::{Access, Limits, Receiver, RunServices, Sender};
pub use codec::RefusedEpisode;
pub use run::{RunId, ServiceNames};

/// What can go wrong on the wire.
#[derive(Debug, thiserror::Error)]
pub enum WireError {
    #[error("iceoryx2 failed to {action}: {detail}")]
    Ipc {
        action: &'static str,
        detail: String,
    },
    #[error("`{0}` is not a run id (16 hex digits)")]
    BadRunId(String),
    #[error("a state of {0} components does not fit the wire (at most {max})", max = messages::MAX_STATE_DIM)]
    StateTooLarge(usize),
    #[error("policy snapshot codec: {0}")]
    Snapshot(String),
}

impl WireError {
    pub fn ipc(action: &'static str, detail: impl std::fmt::Debug) -> Self {
        Self::Ipc {
            action,
            detail: format!("{detail:?}"),
        }
    }
}
