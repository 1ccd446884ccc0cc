//! The wire every gprl process shares: the message types in shared memory, the run's
//! services and the ports that send and receive on them, and the checkpoint codec.
//!
//! - [`messages`]: the `#[repr(C)]` plain-data types that live in shared memory;
//! - [`layout`]: how episodes and simulator lines of any dimension lie in flat slices;
//! - [`run`]: a run's id, its iceoryx2 configuration and nodes, and its leftover files;
//! - [`services`]: the run's services by name and payload, and the launcher's set of them;
//! - [`sizing`]: the limits each service is created with;
//! - [`shm`]: the shared memory a run will take, checked before it starts;
//! - [`ports`]: channels and their ends ([`Sender`], [`Receiver`]);
//! - [`error`]: what goes wrong, and which iceoryx2 errors mean a limit is reached;
//! - [`codec`]: episodes to samples and back (checked), snapshots to bytes and back;
//! - [`checkpoint`]: checkpoint files (header, CRC, bincode body, atomic save).
//!
//! Every process links this one crate, so every process agrees on the types.

pub mod checkpoint;
pub mod codec;
pub mod decode;
pub mod error;
pub mod layout;
pub mod messages;
pub mod ports;
pub mod run;
pub mod services;
pub mod shm;
pub mod sizing;

pub use codec::RefusedEpisode;
pub use error::{Limit, WireError};
pub use ports::{Channel, Received, Receiver, Refused, RunNode, Sender};
pub use run::RunId;
pub use services::{RunServices, ServiceNames};
pub use sizing::Limits;
