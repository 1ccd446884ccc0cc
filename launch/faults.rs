//! Test-only fault switches, read from the environment of `gprl run` (its services inherit
//! it), so the integration tests can make a real service misbehave. Unset in real runs.
//!
//! - `GPRL_FAULT_NAN_EVERY=N` (N ≥ 1): every simulator reports a NaN reward for every N-th
//!   step it takes, as a diverging simulator would; such episodes must be refused and
//!   counted, never learned from.
//! - `GPRL_FAULT_CRASH=ROLE` (`sim`, `worker` or `learner`): every service of that role
//!   exits with status 3 as soon as it starts, a fault that repeats however often the
//!   service is restarted.
//! - `GPRL_FAULT_SPARE_EPISODE_PUBLISHER=1`: the launcher creates the run's services with
//!   the ports of one worker more than the run has, so that a stray process (a test's) can
//!   publish on the episode service, whose publisher places are otherwise all the
//!   workers'.

use anyhow::{bail, Result};

pub const NAN_EVERY: &str = "GPRL_FAULT_NAN_EVERY";
pub const CRASH: &str = "GPRL_FAULT_CRASH";
pub const SPARE_EPISODE_PUBLISHER: &str = "GPRL_FAULT_SPARE_EPISODE_PUBLISHER";

/// Whether the run's services get a spare publisher place for a stray process.
pub fn spare_episode_publisher() -> bool {
    std::env::var(SPARE_EPISODE_PUBLISHER).is_ok_and(|value| value == "1")
}

/// The step period of the NaN fault, if it is switched on.
pub fn nan_every() -> Result<Option<u64>> {
    let Ok(text) = std::env::var(NAN_EVERY) else {
        return Ok(None);
    };
    match text.parse::<u64>() {
        Ok(n) if n >= 1 => Ok(Some(n)),
        _ => bail!("{NAN_EVERY}={text}: expected a whole number of steps >= 1"),
    }
}

/// Exit at once if the crash fault names `role`.
pub fn crash_if_switched_on(role: &str) {
    if std::env::var(CRASH).is_ok_and(|r| r == role) {
        eprintln!("{role}: {CRASH}={role}: exiting at start");
        std::process::exit(3);
    }
}
