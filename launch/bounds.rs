//! The ceiling on every size a user can type, in one table ([`BOUNDS`]): a configuration
//! over any of them is refused with exit status 2, naming the key, its value and the
//! limit, before anything is allocated or started. Each ceiling keeps what the size
//! allocates within a stated bound (the `why` of each row, copied into the configuration
//! reference, `docs/design.md` §9.1); `/dev/shm`'s own room is checked after these, when
//! the services are sized.

use toml::{Table, Value};

use crate::config::RunConfig;
use crate::exit::bad_input;

/// One ceiling: `size` reads the size from the resolved configuration (its algorithm's
/// table as TOML beside it; `None`: the key does not apply), `max` is the most allowed.
pub struct Bound {
    pub key: &'static str,
    pub max: u64,
    pub why: &'static str,
    size: fn(&RunConfig, &Table) -> Option<u64>,
}

/// The largest GP basis (`algorithm.budget`, and an exact GP's points per step).
const MOST_BASIS: u64 = 4096;
/// The longest episode, in steps: training and evaluation.
const MOST_STEPS: u64 = 100_000;

pub const BOUNDS: &[Bound] = &[
    Bound {
        key: "run.workers",
        max: 256,
        why: "two processes per worker (a worker and its simulator), and iceoryx2 ports and \
              a data segment per worker in /dev/shm",
        size: |c, _| Some(c.run.workers.into()),
    },
    Bound {
        key: "run.envs_per_worker",
        max: 4096,
        why: "a simulator's request and response carry one entry per environment, \
              preallocated in shared memory",
        size: |c, _| Some(c.run.envs_per_worker.into()),
    },
    Bound {
        key: "run.workers × run.envs_per_worker",
        max: 65_536,
        why: "environments of the run in all, each a live simulator state",
        size: |c, _| Some(u64::from(c.run.workers) * u64::from(c.run.envs_per_worker)),
    },
    Bound {
        key: "env.max_steps",
        max: MOST_STEPS,
        why: "an episode travels and is learned from whole: (max_steps + 1) × (state + \
              action + 1) × 8 bytes, 19 MB at 17 state and 6 action dimensions",
        size: |c, _| Some(c.env.max_steps() as u64),
    },
    Bound {
        key: "evaluation.max_steps",
        max: MOST_STEPS,
        why: "as env.max_steps: an evaluation episode is held whole while it runs",
        size: |c, _| c.evaluation.max_steps.map(|n| n as u64),
    },
    Bound {
        key: "evaluation.episodes",
        max: 100_000,
        why: "evaluated one at a time (the memory of one episode); the ceiling bounds the \
              time an evaluation takes",
        size: |c, _| Some(c.evaluation.episodes as u64),
    },
    Bound {
        key: "algorithm.episodes_per_step",
        max: 10_000,
        why: "an update's batch holds its episodes whole",
        size: |_, a| integer(a, "episodes_per_step"),
    },
    Bound {
        key: "algorithm.episodes_per_step × env.max_steps",
        max: 10_000_000,
        why: "the steps of one batch at most: 10⁷ × (state + action + 1) × 8 bytes, 480 MB \
              at pole's dimensions",
        size: |c, a| Some(integer(a, "episodes_per_step")? * c.env.max_steps() as u64),
    },
    Bound {
        key: "algorithm.budget",
        max: MOST_BASIS,
        why: "the GP keeps two budget × budget matrices (C and Q): 268 MB at 4096, and \
              GP-Q's snapshot carries them",
        size: |_, a| integer(a, "budget"),
    },
    Bound {
        key: "algorithm.episodes_per_step × env.max_steps (exact GP, algorithm.budget = 0)",
        max: MOST_BASIS,
        why: "an exact GP keeps every point of the batch as a basis vector",
        size: |c, a| {
            let exact = integer(a, "budget")? == 0;
            exact.then(|| integer(a, "episodes_per_step").map(|e| e * c.env.max_steps() as u64))?
        },
    },
    Bound {
        key: "algorithm.fit_points",
        max: MOST_BASIS,
        why: "the marginal-likelihood fit factorises a fit_points × fit_points kernel matrix",
        size: |_, a| integer(a, "fit_points"),
    },
    Bound {
        key: "algorithm.cells (their product)",
        max: 10_000_000,
        why: "the Q table holds cells × actions values",
        size: |_, a| {
            a.get("cells")?
                .as_array()?
                .iter()
                .try_fold(1u64, |product, n| {
                    Some(product.saturating_mul(u64::try_from(n.as_integer()?).ok()?))
                })
        },
    },
];

/// An integer key of the algorithm's table.
fn integer(algorithm: &Table, key: &str) -> Option<u64> {
    algorithm
        .get(key)
        .and_then(Value::as_integer)
        .and_then(|n| u64::try_from(n).ok())
}

/// Refuse a configuration with any size over its ceiling (exit 2).
pub fn check(config: &RunConfig) -> anyhow::Result<()> {
    // The algorithm's keys as the configuration names them, whichever algorithm it is.
    let algorithm = Value::try_from(&config.algorithm)
        .ok()
        .and_then(|value| value.as_table().cloned())
        .unwrap_or_default();
    // A GP kept across gradient steps without a budget grows with every step.
    if integer(&algorithm, "budget") == Some(0)
        && algorithm.get("keep_gp").and_then(Value::as_bool) == Some(true)
    {
        return Err(bad_input(
            "algorithm.budget = 0 with algorithm.keep_gp = true: an exact GP kept across \
             gradient steps grows without bound; set a budget (at most 4096)",
        ));
    }
    for bound in BOUNDS {
        if let Some(size) = (bound.size)(config, &algorithm) {
            if size > bound.max {
                return Err(bad_input(format!(
                    "{} = {size} is over the limit of {} ({})",
                    bound.key, bound.max, bound.why
                )));
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{resolve, Overrides};

    fn with(preset: &str, set: &[&str]) -> anyhow::Result<RunConfig> {
        resolve(
            preset,
            &Overrides {
                set: set.iter().map(|s| (*s).to_owned()).collect(),
                ..Overrides::default()
            },
        )
    }

    #[test]
    fn every_preset_is_within_every_bound() {
        // (The gymnasium presets need Python to resolve their step limits.)
        for (name, _) in crate::config::PRESETS {
            if !name.starts_with("gym-") {
                with(name, &[]).unwrap_or_else(|err| panic!("{name}: {err:#}"));
            }
        }
    }

    #[test]
    fn a_size_over_its_bound_is_refused_naming_key_value_and_limit_and_one_at_it_passes() {
        let cases = [
            ("pole-reinforce", "run.workers", 256, "run.workers"),
            (
                "pole-reinforce",
                "run.envs_per_worker",
                4096,
                "run.envs_per_worker",
            ),
            ("pole-reinforce", "env.max_steps", 100_000, "env.max_steps"),
            (
                "pole-reinforce",
                "evaluation.episodes",
                100_000,
                "evaluation.episodes",
            ),
            (
                "pole-reinforce",
                "evaluation.max_steps",
                100_000,
                "evaluation.max_steps",
            ),
            (
                "pole-reinforce",
                "algorithm.episodes_per_step",
                10_000,
                "algorithm.episodes_per_step",
            ),
            ("mc-gp-q", "algorithm.budget", 4096, "algorithm.budget"),
            (
                "pole-gp-reinforce",
                "algorithm.budget",
                4096,
                "algorithm.budget",
            ),
            (
                "pole-gp-reinforce",
                "algorithm.fit_points",
                4096,
                "algorithm.fit_points",
            ),
        ];
        for (preset, key, max, named) in cases {
            with(preset, &[&format!("{key}={max}")])
                .unwrap_or_else(|err| panic!("{preset} {key}={max}: {err:#}"));
            let over = max + 1;
            let err = with(preset, &[&format!("{key}={over}")]).expect_err(key);
            assert!(
                err.chain().any(|c| c.is::<crate::exit::BadInput>()),
                "{err}"
            );
            let message = err.to_string();
            assert!(
                message.starts_with(&format!("{named} = {over} is over the limit")),
                "{message}"
            );
        }
    }

    #[test]
    fn products_of_sizes_are_bounded_too() {
        let refused = [
            (
                "pole-reinforce",
                vec!["run.workers=256", "run.envs_per_worker=257"],
                "run.workers × run.envs_per_worker = 65792",
            ),
            (
                "pole-reinforce",
                vec!["algorithm.episodes_per_step=10000", "env.max_steps=1001"],
                "algorithm.episodes_per_step × env.max_steps = 10010000",
            ),
            (
                "pole-gp-reinforce",
                vec!["algorithm.budget=0", "algorithm.episodes_per_step=41"],
                "exact GP",
            ),
            (
                "pole-gp-reinforce",
                vec!["algorithm.budget=0", "algorithm.keep_gp=true"],
                "grows without bound",
            ),
            (
                "mc-tabular-q",
                vec!["algorithm.cells=[10000, 10000]"],
                "algorithm.cells (their product) = 100000000",
            ),
        ];
        for (preset, set, said) in refused {
            let err = with(preset, &set).expect_err(said);
            assert!(err.to_string().contains(said), "{set:?}: {err}");
        }
        // The report's exact-GP ablation (E = 4, 100 steps) stays allowed.
        with("pole-gp-reinforce", &["algorithm.budget=0"]).expect("an exact GP of 400 points");
    }
}
