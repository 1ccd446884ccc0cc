//! The environments.
