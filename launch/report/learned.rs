//! A run's learned value function read back from its checkpoint: on a grid of the state
//! box, with greedy trajectories from the evaluation's start states (`gprl value-map`
//! and the report's Fig. 3).

use std::path::Path;

use anyhow::{Context, Result};
use gprl_rl::algorithm::{ActMode, Algorithm};
use gprl_rl::algorithms::AlgorithmVisitor;
use gprl_rl::env::Environment;
use gprl_rl::evaluation::EVALUATION_SEED;
use gprl_rl::rollout::run_seeded_episodes;
use gprl_rl::seeding::Stream;
use gprl_wire::checkpoint;

use crate::config::{self, Overrides, RunConfig};
use crate::exit::bad_input;
use crate::output::CHECKPOINT_FILE;
use crate::plot::Grid2;
use crate::report::figures::{write_heat_maps, ColourScale, HeatPanel};

/// The value function of a run on a grid, and greedy trajectories over it.
pub struct LearnedValues {
    pub config: RunConfig,
    pub grid: Grid2,
    /// State sequences of greedy episodes from the evaluation's first start states.
    pub paths: Vec<Vec<(f64, f64)>>,
    /// Mean length of those episodes.
    pub path_steps: f64,
    /// Training episodes before the checkpoint.
    pub episodes: u64,
}

impl LearnedValues {
    /// The map as a heat map with its colour bar; `scale` none: the map's own range.
    pub fn write_png(
        &self,
        path: &Path,
        title: &str,
        scale: Option<ColourScale>,
        size: (u32, u32),
    ) -> Result<()> {
        let scale = scale.unwrap_or_else(|| self.scale());
        let panel = self.panel(title);
        write_heat_maps(path, &[(vec![panel], scale)], size)
    }

    /// The heat-map panel of this map.
    pub fn panel(&self, title: &str) -> HeatPanel<'_> {
        let [x_label, y_label] = axis_labels(&self.config.run.env);
        HeatPanel {
            title: title.to_owned(),
            grid: &self.grid,
            x_label,
            y_label,
            paths: self.paths.clone(),
        }
    }

    /// The map's own range as a colour scale.
    pub fn scale(&self) -> ColourScale {
        let (low, high) = self
            .grid
            .values
            .iter()
            .filter(|v| v.is_finite())
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
                (a.min(v), b.max(v))
            });
        ColourScale {
            low,
            high,
            label: value_label(&self.config.run.algorithm),
            diverging: false,
        }
    }
}

/// Axis names with units for the environments' state components.
fn axis_labels(env: &str) -> [String; 2] {
    match env {
        "mountain-car" | "mountain-car-paper" => ["position (m)", "velocity (m/step)"],
        "pole" => ["angle θ (rad)", "angular velocity ω (rad/s)"],
        _ => ["state component 0", "state component 1"],
    }
    .map(str::to_owned)
}

/// What the map's values are.
pub fn value_label(algorithm: &str) -> String {
    match algorithm {
        "gp-q" | "tabular-q" => "max_a Q(s, a) (return)",
        _ => "V(s) (return)",
    }
    .to_owned()
}

/// Load the run in `run` from its checkpoint and evaluate its value function on a
/// `grid × grid` grid of the state box, with `paths` greedy trajectories.
pub fn learned_values(run: &Path, grid: usize, paths: usize) -> Result<LearnedValues> {
    if grid < 2 {
        return Err(bad_input("--grid: at least 2 points per axis"));
    }
    let checkpoint = run.join(CHECKPOINT_FILE);
    if !checkpoint.is_file() {
        return Err(bad_input(format!(
            "{}: no checkpoint (is it a run directory?)",
            run.display()
        )));
    }
    let config = config::resolve(
        &run.join("config.toml").to_string_lossy(),
        &Overrides::default(),
    )?;
    let env = config.make_env()?;
    let bounds = env.state_bounds();
    if bounds.len() != 2 {
        return Err(bad_input(format!(
            "{}: value maps are drawn for 2-D states only",
            config.run.env
        )));
    }
    if !config.algorithm.keeps_state_value() {
        return Err(bad_input(format!(
            "{}: this algorithm keeps no value function to draw",
            config.run.algorithm
        )));
    }
    let draw = DrawValue {
        checkpoint: &checkpoint,
        env,
        bounds: (bounds[0], bounds[1]),
        grid,
        eval_env: config.make_eval_env()?,
        paths,
    };
    let (grid, paths, episodes) = config.algorithm.visit(draw)?;
    let path_steps = paths
        .iter()
        .map(|p| p.len().saturating_sub(1))
        .sum::<usize>() as f64
        / paths.len().max(1) as f64;
    Ok(LearnedValues {
        config,
        grid,
        paths,
        path_steps,
        episodes,
    })
}

struct DrawValue<'a> {
    checkpoint: &'a Path,
    /// A training environment: the fresh learner the checkpoint is checked against.
    env: Box<dyn Environment>,
    bounds: ((f64, f64), (f64, f64)),
    grid: usize,
    eval_env: Box<dyn Environment>,
    paths: usize,
}

type Drawn = (Grid2, Vec<Vec<(f64, f64)>>, u64);

impl AlgorithmVisitor for DrawValue<'_> {
    type Output = Result<Drawn>;

    fn visit<L: Algorithm>(mut self, config: &L::Config) -> Result<Drawn> {
        // Checked as a resumed learner is (the CRC only catches accidents): a decoded
        // state whose shapes or values do not fit the run's configuration is refused with
        // the reason (exit 2), never drawn.
        let fresh =
            L::build(config, self.env.as_ref()).map_err(|err| bad_input(err.to_string()))?;
        let saved = checkpoint::load_learner(self.checkpoint, &fresh)?;
        let learner = saved.learner;
        if learner
            .state_value(&[self.bounds.0 .0, self.bounds.1 .0])
            .is_none()
        {
            return Err(bad_input("this algorithm keeps no value function to draw"));
        }
        let names = ["s0", "s1", "value"];
        let grid = Grid2::sample(names, self.bounds.0, self.bounds.1, self.grid, |x, y| {
            learner.state_value(&[x, y]).unwrap_or(f64::NAN)
        });
        let snapshot = learner.snapshot();
        let episodes = run_seeded_episodes(
            self.eval_env.as_mut(),
            || L::actor(&snapshot, ActMode::Greedy),
            EVALUATION_SEED,
            Stream::Evaluation,
            self.paths as u64,
        )
        .context("a greedy episode")?;
        let paths = episodes
            .iter()
            .map(|episode| {
                (0..=episode.len())
                    .map(|t| {
                        let s = episode.state(t);
                        (s[0], s[1])
                    })
                    .collect()
            })
            .collect();
        Ok((grid, paths, saved.stats.episodes))
    }
}
