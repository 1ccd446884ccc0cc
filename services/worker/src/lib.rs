//! The rollout worker service: acts with the latest policy snapshot and publishes complete episodes.
