//! `gprl sweep PRESET`: one study in one command — a grid of `--set` values (and listed
//! variants) × seeds over a preset, each point an ordinary run directory under `--out`,
//! run in parallel over the cores and skipped when it is already complete (see
//! `report::runs`). Prints each point's final greedy evaluation, mean ± sd over seeds.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;
use toml::Value;

use crate::config;
use crate::exit::bad_input;
use crate::report::data::Run;
use crate::report::runs::{self, PlannedRun, RunSpec};
use crate::report::stats::mean_sd;

#[derive(Args)]
pub struct SweepArgs {
    /// A preset name (`gprl presets`) or a path to a TOML file.
    pub preset: String,
    /// An override every run gets, e.g. `--set evaluation.every=10`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// A grid axis: the key and a TOML array of its values, e.g.
    /// `--grid 'algorithm.learning_rate=[1, 2, 4]'`; several axes multiply.
    #[arg(long, value_name = "KEY=[V, …]")]
    pub grid: Vec<String>,
    /// One configuration of a list (overrides separated by `;`), e.g.
    /// `--variant 'algorithm.m=0' --variant 'algorithm.keep_gp=true; algorithm.forgetting=0.9'`;
    /// the grid applies to each. Without any: the preset itself.
    #[arg(long, value_name = "KEY=VALUE; …")]
    pub variant: Vec<String>,
    /// Seeds per point: first-seed, first-seed + 1, ….
    #[arg(long, default_value_t = 1)]
    pub seeds: u64,
    #[arg(long, default_value_t = 0)]
    pub first_seed: u64,
    /// Training episodes of every run (replaces the preset's target).
    #[arg(long, conflicts_with = "steps")]
    pub episodes: Option<u64>,
    /// Updates (gradient steps) of every run.
    #[arg(long)]
    pub steps: Option<u64>,
    /// Root of the run directories (`OUT/PRESET/OVERRIDES/seedS`).
    #[arg(long, default_value = "runs/sweep")]
    pub out: PathBuf,
    /// Runs at a time (default: the number of cores).
    #[arg(long)]
    pub jobs: Option<usize>,
}

pub fn run(args: SweepArgs) -> Result<()> {
    if args.seeds == 0 {
        return Err(bad_input("--seeds: at least 1"));
    }
    if args.jobs == Some(0) {
        return Err(bad_input("--jobs: at least 1"));
    }
    let points = points(&args.variant, &args.grid)?;
    let mut planned: Vec<Vec<PlannedRun>> = Vec::new();
    for point in &points {
        let sets: Vec<&str> = args.set.iter().chain(point).map(String::as_str).collect();
        let runs = (args.first_seed..args.first_seed + args.seeds)
            .map(|seed| {
                let mut spec = RunSpec::new(&args.preset, &sets, seed);
                spec.episodes = args.episodes;
                spec.steps = args.steps;
                runs::plan(&args.out, spec)
            })
            .collect::<Result<Vec<_>>>()?;
        planned.push(runs);
    }
    let all: Vec<PlannedRun> = planned.iter().flatten().cloned().collect();
    runs::ensure(&all, args.jobs.unwrap_or_else(runs::default_jobs))?;
    println!("| configuration | seeds | greedy steps at the end | greedy return at the end |");
    println!("|---|---|---|---|");
    for (point, runs) in points.iter().zip(&planned) {
        let loaded = runs
            .iter()
            .map(|run| Run::load(&run.dir))
            .collect::<Result<Vec<_>>>()?;
        let steps: Vec<f64> = loaded.iter().map(|r| r.summary.eval_mean_steps).collect();
        let returns: Vec<f64> = loaded.iter().map(|r| r.summary.eval_mean_return).collect();
        // The point as asked for (a value the preset has already is still named).
        let name = if point.is_empty() {
            "the preset".to_owned()
        } else {
            point.join(", ")
        };
        println!(
            "| {name} | {} | {} | {} |",
            runs.len(),
            mean_sd(&steps, 1),
            mean_sd(&returns, 2)
        );
    }
    Ok(())
}

/// Every point of the sweep: each variant (or the preset alone) times the grid's product.
fn points(variants: &[String], grid: &[String]) -> Result<Vec<Vec<String>>> {
    let mut points: Vec<Vec<String>> = if variants.is_empty() {
        vec![Vec::new()]
    } else {
        variants
            .iter()
            .map(|variant| {
                variant
                    .split(';')
                    .map(str::trim)
                    .filter(|set| !set.is_empty())
                    .map(str::to_owned)
                    .collect()
            })
            .collect()
    };
    for axis in grid {
        let (key, values) = axis
            .split_once('=')
            .ok_or_else(|| bad_input(format!("--grid {axis}: expected KEY=[V, …]")))?;
        let Value::Array(values) = config::parse_value(values.trim()) else {
            return Err(bad_input(format!(
                "--grid {axis}: the values must be a TOML array, e.g. [1, 2]"
            )));
        };
        if values.is_empty() {
            return Err(bad_input(format!("--grid {axis}: no values")));
        }
        points = points
            .iter()
            .flat_map(|point| {
                values.iter().map(move |value| {
                    let text = match value {
                        Value::String(text) => text.clone(),
                        other => other.to_string(),
                    };
                    let mut next = point.clone();
                    next.push(format!("{}={text}", key.trim()));
                    next
                })
            })
            .collect();
    }
    Ok(points)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn variants_times_grid_axes() {
        let product = points(
            &["a.x=1; a.y=2".to_owned(), "a.x=3".to_owned()],
            &["b.z=[0.5, 1]".to_owned(), "b.w=[\"p\", \"q\"]".to_owned()],
        )
        .expect("points");
        assert_eq!(product.len(), 2 * 2 * 2);
        assert_eq!(product[0], ["a.x=1", "a.y=2", "b.z=0.5", "b.w=p"]);
        assert_eq!(product[7], ["a.x=3", "b.z=1", "b.w=q"]);
        assert_eq!(
            points(&[], &[]).expect("points"),
            vec![Vec::<String>::new()]
        );
        assert!(points(&[], &["b.z=1".to_owned()]).is_err());
    }
}
