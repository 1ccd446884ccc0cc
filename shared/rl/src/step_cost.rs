//! A simulator's cost per step, made up: every step of a wrapped environment takes a
//! given number of microseconds more, spent spinning (a core busy, as a physics engine
//! keeps it) or sleeping (the core free, as if the simulator ran on another machine).
//!
//! It is the `[simulator]` table of a run. The simulator service and the in-process
//! loop both build their training environments through [`StepCost::wrap`], so a cheap
//! environment can stand in for an expensive one (a MuJoCo step costs ~150 µs) in
//! scaling measurements (`docs/scaling.md`), and one worker can be made slow.

use std::time::{Duration, Instant};

use rand::RngCore;
use serde::{Deserialize, Serialize};

use crate::config::ConfigError;
use crate::env::{ActionSpace, EnvError, Environment, StepOutcome};

/// How the extra time of a step is spent.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CostMode {
    /// Busy-wait: the step holds a core for its whole cost.
    #[default]
    Spin,
    /// Sleep: the step takes the time but leaves the core to others (the kernel's timer
    /// slack adds some tens of µs to each sleep).
    Sleep,
}

/// The `[simulator]` table.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StepCost {
    /// Extra time per environment step, in µs (0: none).
    pub step_cost_us: u64,
    /// `spin` or `sleep`.
    pub step_cost_mode: CostMode,
    /// The workers whose simulators pay it (empty: every worker).
    pub step_cost_workers: Vec<u32>,
}

/// The longest extra cost a step may be given: one second.
const MAX_STEP_COST_US: u64 = 1_000_000;

impl StepCost {
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.step_cost_us > MAX_STEP_COST_US {
            return Err(ConfigError::new(
                "simulator.step_cost_us",
                format!(
                    "{} is above {MAX_STEP_COST_US} (one second)",
                    self.step_cost_us
                ),
            ));
        }
        Ok(())
    }

    /// No extra cost anywhere.
    pub fn is_none(&self) -> bool {
        self.step_cost_us == 0
    }

    /// The extra cost of a step of `worker`'s environments.
    pub fn of_worker(&self, worker: u32) -> Duration {
        let applies = self.step_cost_workers.is_empty() || self.step_cost_workers.contains(&worker);
        Duration::from_micros(if applies { self.step_cost_us } else { 0 })
    }

    /// `env` as `worker`'s simulator steps it: unchanged when it pays nothing.
    pub fn wrap(&self, worker: u32, env: Box<dyn Environment>) -> Box<dyn Environment> {
        let cost = self.of_worker(worker);
        if cost.is_zero() {
            env
        } else {
            Box::new(Costly {
                env,
                cost,
                mode: self.step_cost_mode,
            })
        }
    }
}

/// An environment whose steps take `cost` longer.
struct Costly {
    env: Box<dyn Environment>,
    cost: Duration,
    mode: CostMode,
}

impl Costly {
    fn pay(&self) {
        match self.mode {
            CostMode::Sleep => std::thread::sleep(self.cost),
            CostMode::Spin => {
                let started = Instant::now();
                while started.elapsed() < self.cost {
                    std::hint::spin_loop();
                }
            }
        }
    }
}

impl Environment for Costly {
    fn state_dim(&self) -> usize {
        self.env.state_dim()
    }

    fn action_space(&self) -> ActionSpace {
        self.env.action_space()
    }

    fn state_bounds(&self) -> Vec<(f64, f64)> {
        self.env.state_bounds()
    }

    fn reset(&mut self, rng: &mut dyn RngCore) -> Result<(), EnvError> {
        self.env.reset(rng)
    }

    fn reset_to(&mut self, state: &[f64]) -> Result<(), EnvError> {
        self.env.reset_to(state)
    }

    fn state(&self) -> &[f64] {
        self.env.state()
    }

    fn step(&mut self, action: &[f64]) -> Result<StepOutcome, EnvError> {
        self.pay();
        self.env.step(action)
    }

    fn elapsed_steps(&self) -> usize {
        self.env.elapsed_steps()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::envs::mountain_car::{self, MountainCar};
    use crate::seeding::{self, Stream};

    fn car() -> Box<dyn Environment> {
        Box::new(MountainCar::new(&mountain_car::Config::default()))
    }

    /// Step `env` 20 times from a seeded start: the states and the wall time taken.
    fn twenty_steps(env: &mut dyn Environment) -> (Vec<f64>, Duration) {
        env.reset(&mut seeding::rng(1, Stream::Reset, 0, 0))
            .unwrap();
        let started = Instant::now();
        let mut states = Vec::new();
        for t in 0..20 {
            env.step(&[(t % 3) as f64]).unwrap();
            states.extend_from_slice(env.state());
        }
        (states, started.elapsed())
    }

    #[test]
    fn a_costly_step_takes_its_time_and_changes_nothing_else() {
        let (plain, _) = twenty_steps(car().as_mut());
        for mode in [CostMode::Spin, CostMode::Sleep] {
            let cost = StepCost {
                step_cost_us: 500,
                step_cost_mode: mode,
                step_cost_workers: vec![1],
            };
            let mut slow = cost.wrap(1, car());
            let (states, took) = twenty_steps(slow.as_mut());
            assert_eq!(states, plain, "{mode:?}");
            assert!(
                took >= Duration::from_micros(20 * 500),
                "{mode:?}: {took:?}"
            );
            // Worker 0 is not listed: it pays nothing.
            assert_eq!(cost.of_worker(0), Duration::ZERO);
        }
        assert!(StepCost::default().is_none());
        let too_slow = StepCost {
            step_cost_us: MAX_STEP_COST_US + 1,
            ..StepCost::default()
        };
        assert_eq!(
            too_slow.validate().unwrap_err().key,
            "simulator.step_cost_us"
        );
    }
}
