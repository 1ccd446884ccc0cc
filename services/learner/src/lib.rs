//! The learner service: owns the GP and the learning algorithm, turns episodes into policy snapshots.
