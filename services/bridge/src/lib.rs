//! The bridge: one process per host that carries a run's episodes, policy snapshots and
//! worker reports between the learner host's iceoryx2 domain and a rollout host's, over
//! zenoh (`docs/bridge.md`, `docs/design.md` §11).
//!
//! - [`codec`]: the bytes on the network (episodes, snapshots, the JSON control messages);
//! - [`keys`]: every key of a run, each with the run's id in it;
//! - [`status`]: the per-host counts a learner-host bridge writes for the launcher;
//! - [`ledger`] and [`receipts`]: what a learner-host bridge must not forget when it dies
//!   (the slots it gave out, every host's counts), read back by its replacement;
//! - [`pieces`]: messages larger than one zenoh message may be, cut and joined;
//! - with the `zenoh` feature: `network` (the sessions: only the given address, episodes
//!   on zenoh's low-latency transport and the rest on its queued one, senders that wait
//!   and never drop, queues of stated capacity, user/password authentication),
//!   `learner_side` and `rollout_side` (the two bridges' loops), `joining` (what a
//!   joining host's launcher asks and watches) and `bare` (zenoh alone, the yardstick of
//!   `gprl bench bridge`).
//!
//! zenoh takes minutes to build, so without the `zenoh` feature this crate holds only
//! the parts that need no network, and `cargo test --workspace` does not build zenoh.

pub mod codec;
mod error;
pub mod keys;
pub mod ledger;
pub mod pieces;
pub mod receipts;
pub mod status;

#[cfg(feature = "zenoh")]
pub mod bare;
#[cfg(feature = "zenoh")]
pub mod joining;
#[cfg(feature = "zenoh")]
pub mod learner_side;
#[cfg(feature = "zenoh")]
pub mod network;
#[cfg(feature = "zenoh")]
pub mod rollout_side;

pub use error::BridgeError;
