//! Tabular Q-learning on a grid of state cells: the paper's baseline on mountain car.
//!
//! The state space is cut into the cells of a grid of centres (the paper: 20 positions ×
//! 12 velocities); a state belongs to the cell of its nearest centre. Every transition
//! moves one table entry toward the one-step target:
//!
//!   Q(c, a) ← Q(c, a) + α · (r + γ · max_b Q(c', b) − Q(c, a)),
//!
//! with no bootstrap past a terminal state. Actions are ε-greedy, with ε decaying per
//! episode as in the MATLAB demo the paper extended: ε_k = ε₀ · decay^k after k episodes.
//! The table starts at zero, which is optimistic against the −1 step rewards: untried
//! actions look best, and that drives most of the exploration.
//!
//! Split: the actor updates its own copy of the table during the episode (so the episode
//! acts on what it just learned); the learner repeats exactly the same updates when the
//! whole episode arrives.

use rand::{Rng, RngCore};
use serde::{Deserialize, Serialize};

use crate::algorithm::{
    check_batch, ActMode, Actor, Algorithm, Batching, InvalidState, LearnError, Learner, Shapes,
};
use crate::discrete::MAX_ACTIONS;
use crate::driver::UpdateStats;
use crate::config::{check_above_up_to, check_positive, check_range, ConfigError};
use crate::discrete::{action_index, argmax};
use crate::env::{ActionSpace, Environment, StepOutcome};
use crate::episode::Episode;

/// Configuration of `tabular-q`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Learning rate α of the table update, in (0, 1].
    pub learning_rate: f64,
    /// Discount factor γ, in (0, 1].
    pub discount: f64,
    /// Exploration rate ε₀ of the first episode, in [0, 1].
    pub epsilon: f64,
    /// ε is multiplied by this after every episode, in [0, 1].
    pub epsilon_decay: f64,
    /// Number of grid centres along each state dimension.
    pub cells: Vec<usize>,
    /// The first (lowest) centre along each dimension; empty: the environment's lower
    /// state bound.
    pub first_centre: Vec<f64>,
    /// Distance between neighbouring centres along each dimension; empty: the centres
    /// spread evenly from `first_centre` to the environment's upper state bound.
    pub centre_spacing: Vec<f64>,
}

/// The defaults: the best of a sweep over α ∈ {0.1, 0.5, 1}, γ ∈ {0.99, 1}, ε₀ ∈ {0, 0.01,
/// 0.1} on `mountain-car-paper` (10 seeds, docs/mountain-car.md).
impl Default for Config {
    fn default() -> Self {
        Self {
            learning_rate: 0.5,
            discount: 0.99,
            epsilon: 0.01,
            epsilon_decay: 0.99,
            cells: vec![20, 12],
            first_centre: Vec::new(),
            centre_spacing: Vec::new(),
        }
    }
}

impl Config {
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_range(
            "algorithm.learning_rate",
            self.learning_rate,
            f64::MIN_POSITIVE,
            1.0,
        )?;
        check_above_up_to("algorithm.discount", self.discount, 0.0, 1.0)?;
        check_range("algorithm.epsilon", self.epsilon, 0.0, 1.0)?;
        check_range("algorithm.epsilon_decay", self.epsilon_decay, 0.0, 1.0)?;
        if self.cells.is_empty() || self.cells.contains(&0) {
            return Err(ConfigError::new(
                "algorithm.cells",
                "needs at least one cell per dimension",
            ));
        }
        if !(self.first_centre.is_empty() || self.first_centre.len() == self.cells.len()) {
            return Err(ConfigError::new(
                "algorithm.first_centre",
                "must be empty or have one value per entry of `cells`",
            ));
        }
        if let Some(bad) = self.first_centre.iter().find(|c| !c.is_finite()) {
            return Err(ConfigError::new(
                "algorithm.first_centre",
                format!("{bad} is not finite"),
            ));
        }
        if !(self.centre_spacing.is_empty() || self.centre_spacing.len() == self.cells.len()) {
            return Err(ConfigError::new(
                "algorithm.centre_spacing",
                "must be empty or have one value per entry of `cells`",
            ));
        }
        for &spacing in &self.centre_spacing {
            check_positive("algorithm.centre_spacing", spacing)?;
        }
        Ok(())
    }
}

/// The grid of centres: which cell a state belongs to.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Grid {
    pub cells: Vec<usize>,
    pub first_centre: Vec<f64>,
    pub spacing: Vec<f64>,
}

impl Grid {
    /// The grid of `config` for states in `bounds`.
    pub fn new(config: &Config, bounds: &[(f64, f64)]) -> Self {
        let first_centre = if config.first_centre.is_empty() {
            bounds.iter().map(|&(low, _)| low).collect()
        } else {
            config.first_centre.clone()
        };
        let spacing = if config.centre_spacing.is_empty() {
            config
                .cells
                .iter()
                .zip(bounds.iter().zip(&first_centre))
                .map(|(&n, (&(_, high), &first))| {
                    if n > 1 {
                        (high - first) / (n - 1) as f64
                    } else {
                        1.0
                    }
                })
                .collect()
        } else {
            config.centre_spacing.clone()
        };
        Self {
            cells: config.cells.clone(),
            first_centre,
            spacing,
        }
    }

    pub fn len(&self) -> usize {
        self.cells.iter().product()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The index of the nearest centre along each dimension (ties to the lower index).
    pub fn coordinates(&self, state: &[f64]) -> Vec<usize> {
        state
            .iter()
            .zip(&self.cells)
            .zip(self.first_centre.iter().zip(&self.spacing))
            .map(|((&x, &n), (&first, &spacing))| {
                let centre = |i: usize| first + i as f64 * spacing;
                // Round to the nearest index, then settle a near-tie by the actual distances.
                let guess = ((x - first) / spacing).round().clamp(0.0, (n - 1) as f64) as usize;
                let lower = guess.saturating_sub(1);
                let upper = (guess + 1).min(n - 1);
                (lower..=upper)
                    .min_by(|&i, &j| (x - centre(i)).abs().total_cmp(&(x - centre(j)).abs()))
                    .unwrap_or(guess)
            })
            .collect()
    }

    /// The flat cell index of `state` (row-major, first dimension slowest).
    pub fn cell(&self, state: &[f64]) -> usize {
        self.coordinates(state)
            .iter()
            .zip(&self.cells)
            .fold(0, |flat, (&i, &n)| flat * n + i)
    }
}

/// The table and everything needed to act and update: this is also the snapshot.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Table {
    pub grid: Grid,
    pub actions: usize,
    /// `values[cell * actions + a]`.
    pub values: Vec<f64>,
    pub learning_rate: f64,
    pub discount: f64,
    /// The ε of the next episode.
    pub epsilon: f64,
}

impl Table {
    /// The invariants of a table that came from outside, for states of `state_dim`
    /// components.
    fn check(&self, state_dim: usize) -> Result<(), InvalidState> {
        let grid = &self.grid;
        InvalidState::same("the grid's dimension", grid.cells.len(), state_dim)?;
        InvalidState::same("the grid's centres", grid.first_centre.len(), state_dim)?;
        InvalidState::same("the grid's spacings", grid.spacing.len(), state_dim)?;
        InvalidState::unless(grid.cells.iter().all(|&n| n >= 1), || {
            format!("the grid has a dimension of no cells ({:?})", grid.cells)
        })?;
        InvalidState::unless((1..=MAX_ACTIONS).contains(&self.actions), || {
            format!("{} actions (a Discrete space has 1 to {MAX_ACTIONS})", self.actions)
        })?;
        let entries = grid
            .cells
            .iter()
            .try_fold(self.actions, |n, &cells| n.checked_mul(cells));
        InvalidState::unless(entries == Some(self.values.len()), || {
            format!(
                "{} values for a grid of {:?} cells and {} actions",
                self.values.len(),
                grid.cells,
                self.actions
            )
        })?;
        InvalidState::finite("the grid's centres", &grid.first_centre)?;
        InvalidState::unless(grid.spacing.iter().all(|s| s.is_finite() && *s > 0.0), || {
            format!("the grid's spacings {:?} are not all positive", grid.spacing)
        })?;
        InvalidState::finite("the Q-values", &self.values)?;
        for (name, value, low_open) in [
            ("learning rate", self.learning_rate, true),
            ("discount", self.discount, false),
            ("epsilon", self.epsilon, false),
        ] {
            let low_ok = if low_open { value > 0.0 } else { value >= 0.0 };
            InvalidState::unless(low_ok && value <= 1.0, || {
                format!("the table's {name} {value} is outside [0, 1]")
            })?;
        }
        Ok(())
    }

    fn row(&self, cell: usize) -> &[f64] {
        &self.values[cell * self.actions..(cell + 1) * self.actions]
    }

    /// The best action in `cell` (ties to the lower index, as the demo's `max`).
    fn greedy(&self, cell: usize) -> usize {
        argmax(self.row(cell))
    }

    fn max_value(&self, cell: usize) -> f64 {
        self.row(cell)[self.greedy(cell)]
    }

    /// The one-step Q-learning update for one transition.
    fn update(
        &mut self,
        state: &[f64],
        action: usize,
        reward: f64,
        terminated: bool,
        next: &[f64],
    ) {
        let cell = self.grid.cell(state);
        let bootstrap = if terminated {
            0.0
        } else {
            self.max_value(self.grid.cell(next))
        };
        let target = reward + self.discount * bootstrap;
        let entry = &mut self.values[cell * self.actions + action];
        *entry += self.learning_rate * (target - *entry);
    }
}

/// The tabular Q-learner.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TabularQ {
    table: Table,
    epsilon_decay: f64,
}

impl TabularQ {
    pub fn new(config: &Config, env: &dyn Environment) -> Result<Self, ConfigError> {
        config.validate()?;
        let actions = match env.action_space() {
            ActionSpace::Discrete { n } => n,
            other => return Err(super::needs_discrete_actions("tabular-q", &other)),
        };
        let bounds = env.state_bounds();
        if config.cells.len() != bounds.len() {
            return Err(ConfigError::new(
                "algorithm.cells",
                format!(
                    "has {} entries, the environment has {} state dimensions",
                    config.cells.len(),
                    bounds.len()
                ),
            ));
        }
        let grid = Grid::new(config, &bounds);
        let values = vec![0.0; grid.len() * actions];
        Ok(Self {
            table: Table {
                grid,
                actions,
                values,
                learning_rate: config.learning_rate,
                discount: config.discount,
                epsilon: config.epsilon,
            },
            epsilon_decay: config.epsilon_decay,
        })
    }
}

impl Algorithm for TabularQ {
    const NAME: &'static str = "tabular-q";
    type Config = Config;

    fn validate(config: &Config) -> Result<(), ConfigError> {
        config.validate()
    }

    fn build(config: &Config, env: &dyn Environment) -> Result<Self, ConfigError> {
        Self::new(config, env)
    }

    fn batching(_config: &Config) -> Batching {
        Batching {
            episodes_per_update: 1,
            on_policy: false,
        }
    }

    fn keeps_state_value(_config: &Config) -> bool {
        true
    }
}

impl Learner for TabularQ {
    type Snapshot = Table;
    type Actor = TabularActor;

    fn check_snapshot(snapshot: &Table, shapes: Shapes) -> Result<(), InvalidState> {
        InvalidState::same("the action slots (a Discrete index)", shapes.action_dim, 1)?;
        snapshot.check(shapes.state_dim)
    }

    fn check_restored(&self, fresh: &Self, _stats: &UpdateStats) -> Result<(), InvalidState> {
        self.table.check(fresh.table.grid.cells.len())?;
        InvalidState::same("the actions", self.table.actions, fresh.table.actions)?;
        InvalidState::unless((0.0..=1.0).contains(&self.epsilon_decay), || {
            format!("epsilon decay {} is outside [0, 1]", self.epsilon_decay)
        })
    }

    fn snapshot(&self) -> Table {
        self.table.clone()
    }

    fn actor(snapshot: &Table, mode: ActMode) -> TabularActor {
        TabularActor {
            table: snapshot.clone(),
            mode,
        }
    }

    fn learn(&mut self, episodes: &[Episode], _rng: &mut dyn RngCore) -> Result<(), LearnError> {
        check_batch(episodes, Some(self.table.grid.cells.len()))?;
        for episode in episodes {
            for t in 0..episode.len() {
                let last = t + 1 == episode.len();
                let action = action_index(episode.actions[t], self.table.actions);
                self.table.update(
                    episode.state(t),
                    action,
                    episode.rewards[t],
                    last && episode.terminated,
                    episode.state(t + 1),
                );
            }
            self.table.epsilon *= self.epsilon_decay;
        }
        Ok(())
    }

    fn basis_size(&self) -> usize {
        0
    }

    fn parameters(&self) -> Vec<f64> {
        self.table.values.clone()
    }

    fn state_value(&self, state: &[f64]) -> Option<f64> {
        Some(self.table.max_value(self.table.grid.cell(state)))
    }
}

/// Acts ε-greedily on its copy of the table and updates that copy online.
pub struct TabularActor {
    table: Table,
    mode: ActMode,
}

impl Actor for TabularActor {
    fn act(&mut self, state: &[f64], rng: &mut dyn RngCore, action: &mut [f64]) {
        let explore = self.mode == ActMode::Explore && rng.random::<f64>() < self.table.epsilon;
        let chosen = if explore {
            rng.random_range(0..self.table.actions)
        } else {
            self.table.greedy(self.table.grid.cell(state))
        };
        action[0] = chosen as f64;
    }

    fn observe(&mut self, state: &[f64], action: &[f64], outcome: &StepOutcome, next: &[f64]) {
        if self.mode == ActMode::Explore {
            let action = action_index(action[0], self.table.actions);
            self.table
                .update(state, action, outcome.reward, outcome.terminated, next);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::driver::Target;
    use crate::envs::mountain_car_paper::{self, MountainCarPaper};
    use crate::inprocess::train;

    /// The paper's grid as the `paper-mc-tabular-q` preset writes it.
    fn paper_config() -> Config {
        Config {
            first_centre: vec![-1.5, -0.07],
            centre_spacing: vec![0.1025, 0.14 / 11.0],
            ..Config::default()
        }
    }

    fn paper_env() -> MountainCarPaper {
        MountainCarPaper::new(&mountain_car_paper::Config::default())
    }

    #[test]
    fn paper_grid_maps_states_to_nearest_centres() {
        let grid = Grid::new(&paper_config(), &paper_env().state_bounds());
        assert_eq!(grid.len(), 240);
        assert_eq!(grid.coordinates(&[-1.5, -0.07]), vec![0, 0]);
        assert_eq!(grid.coordinates(&[0.52, 0.07]), vec![19, 11]);
        // Position centres 4 and 5 lie at −1.09 and −0.9875.
        assert_eq!(grid.coordinates(&[-1.04, 0.0])[0], 4);
        assert_eq!(grid.coordinates(&[-1.03, 0.0])[0], 5);
        // Velocity centres 5 and 6 lie at ∓0.00636.
        assert_eq!(grid.coordinates(&[0.0, -0.0001])[1], 5);
        assert_eq!(grid.coordinates(&[0.0, 0.0001])[1], 6);
        // The start (−0.5, 0): nearest position centre −0.475 (index 10).
        assert_eq!(grid.coordinates(&mountain_car_paper::START)[0], 10);
        assert_eq!(
            grid.cell(&[-1.5 + 3.0 * 0.1025, -0.07 + 7.0 * 0.14 / 11.0]),
            3 * 12 + 7
        );
        // Nearest centre, checked against a brute-force search over all 240 centres.
        for k in 0..500 {
            let state = [
                -1.5 + 2.02 * (k as f64 * 0.618).fract(),
                -0.07 + 0.14 * (k as f64 * 0.377).fract(),
            ];
            let distance = |i: usize, j: usize| {
                let dp = state[0] - (-1.5 + i as f64 * 0.1025);
                let dv = state[1] - (-0.07 + j as f64 * 0.14 / 11.0);
                dp * dp + dv * dv
            };
            let best = (0..20)
                .flat_map(|i| (0..12).map(move |j| (i, j)))
                .min_by(|a, b| distance(a.0, a.1).total_cmp(&distance(b.0, b.1)))
                .unwrap();
            assert_eq!(
                grid.coordinates(&state),
                vec![best.0, best.1],
                "state {state:?}"
            );
        }
    }

    #[test]
    fn default_grid_spans_the_state_bounds() {
        let grid = Grid::new(&Config::default(), &[(-1.2, 0.6), (-0.07, 0.07)]);
        assert_eq!(grid.coordinates(&[-1.2, -0.07]), vec![0, 0]);
        assert_eq!(grid.coordinates(&[0.6, 0.07]), vec![19, 11]);
        assert_eq!(
            grid.coordinates(&[-1.2 + 1.8 / 19.0 * 7.4, 0.0]),
            vec![7, 5]
        );
    }

    #[test]
    fn update_moves_toward_the_one_step_target() {
        let mut learner = TabularQ::new(
            &Config {
                learning_rate: 0.5,
                discount: 0.9,
                ..paper_config()
            },
            &paper_env(),
        )
        .unwrap();
        let table = &mut learner.table;
        let (s, next) = ([-0.5, 0.0], [-0.2, 0.03]);
        let next_cell = table.grid.cell(&next);
        table.values[next_cell * 3 + 2] = -4.0;
        table.values[next_cell * 3] = -6.0;
        table.values[next_cell * 3 + 1] = -8.0;
        table.update(&s, 1, -1.0, false, &next);
        // Q ← 0 + 0.5 · (−1 + 0.9 · max(−6, −8, −4) − 0)
        assert_eq!(
            table.values[table.grid.cell(&s) * 3 + 1],
            0.5 * (-1.0 + 0.9 * -4.0)
        );
        // A terminal transition ignores the next cell.
        table.update(&s, 2, 100.0, true, &next);
        assert_eq!(table.values[table.grid.cell(&s) * 3 + 2], 50.0);
    }

    #[test]
    fn config_rejects_out_of_range_values() {
        let bad = [
            (
                Config {
                    learning_rate: -0.1,
                    ..Config::default()
                },
                "algorithm.learning_rate",
            ),
            (
                Config {
                    discount: 0.0,
                    ..Config::default()
                },
                "algorithm.discount",
            ),
            (
                Config {
                    discount: 1.5,
                    ..Config::default()
                },
                "algorithm.discount",
            ),
            (
                Config {
                    epsilon: 2.0,
                    ..Config::default()
                },
                "algorithm.epsilon",
            ),
            (
                Config {
                    cells: vec![20, 0],
                    ..Config::default()
                },
                "algorithm.cells",
            ),
            (
                Config {
                    first_centre: vec![0.0],
                    ..Config::default()
                },
                "algorithm.first_centre",
            ),
            (
                Config {
                    centre_spacing: vec![0.1, -0.1],
                    ..Config::default()
                },
                "algorithm.centre_spacing",
            ),
        ];
        for (config, key) in bad {
            let err = config.validate().expect_err(key);
            assert_eq!(err.key, key, "{config:?}");
        }
        assert!(paper_config().validate().is_ok());
        let wrong_dims = Config {
            cells: vec![20],
            ..Config::default()
        };
        let err = TabularQ::new(&wrong_dims, &paper_env())
            .expect_err("one cell count, two dimensions");
        assert_eq!(err.key, "algorithm.cells");
    }

    fn trained(seed: u64, episodes: u64) -> TabularQ {
        let mut learner = TabularQ::new(&paper_config(), &paper_env()).unwrap();
        let mut envs: Vec<Box<dyn Environment>> = vec![Box::new(paper_env())];
        train(
            &mut learner,
            &paper_config(), &mut envs,
            seed,
            Target::Episodes(episodes),
            |_, _| {},
        )
        .unwrap();
        learner
    }

    #[test]
    fn same_seed_learns_the_same_table() {
        let a = trained(7, 5);
        assert_eq!(a.parameters(), trained(7, 5).parameters());
        assert!(a.parameters().iter().any(|&v| v != 0.0));
        assert_eq!(a.table.epsilon, 0.01 * 0.99f64.powi(5));
    }

    #[test]
    fn learner_repeats_the_actors_online_updates() {
        // The actor's local table after an episode equals the learner's after `learn`.
        let mut learner = TabularQ::new(&paper_config(), &paper_env()).unwrap();
        let mut actor = TabularQ::actor(&learner.snapshot(), ActMode::Explore);
        let mut env = paper_env();
        let mut rng = crate::seeding::rng(1, crate::seeding::Stream::Act, 0, 0);
        let provenance = crate::rollout::Provenance {
            worker: 0,
            index: 0,
            policy_version: 0,
        };
        let episode = crate::rollout::run_episode(
            &mut env,
            &mut actor,
            &mut rng.clone(),
            &mut rng,
            provenance,
        )
        .expect("the paper's car cannot fail");
        learner.learn(&[episode], &mut rng).unwrap();
        assert_eq!(actor.table.values, learner.table.values);
    }
}
