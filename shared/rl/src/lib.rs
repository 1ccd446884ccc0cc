//! Environments, policies, returns and the learning algorithms of gprl, all in one process.
//!
//! The crate is organised around two traits:
//! - [`Environment`]: a simulator that can be reset and stepped; the simulator service
//!   hosts a batch of them, single-process loops step one.
//! - [`Learner`] and its [`Actor`]: every learning algorithm is split into the part that
//!   learns from complete episodes (the learner process runs it) and the part that picks
//!   actions from a policy snapshot (the rollout workers run it). [`inprocess`] wires the
//!   two halves together by function calls, and the services wire them over shared memory;
//!   both follow the same [`schedule`] and run the same [`driver`].
//!
//! This crate knows nothing of processes or IPC.

pub mod adam;
pub mod algorithm;
pub mod algorithms;
pub mod allotment;
pub mod config;
pub mod discrete;
pub mod driver;
pub mod env;
pub mod envs;
pub mod episode;
pub mod evaluation;
pub mod inprocess;
pub mod returns;
pub mod reward;
pub mod rollout;
pub mod schedule;
pub mod seeding;
pub mod solved;
pub mod step_cost;

pub use algorithm::{ActMode, Actor, InvalidState, LearnError, Learner, Shapes};
pub use env::{ActionSpace, EnvError, Environment, StepOutcome};
pub use episode::Episode;
