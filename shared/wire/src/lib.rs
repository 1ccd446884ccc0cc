//! iceoryx2 message types, service names and the checkpoint codec shared by every gprl process.
pub mod checkpoint;
