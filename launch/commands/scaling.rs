//! `gprl scaling PRESET`: how many workers one learner keeps fed (`docs/scaling.md`).
//!
//! Runs the preset as services with 1, 2, 4, … workers (`--workers`), each run's
//! simulators made to cost `--step-cost-us` per step (`simulator.step_cost_us`). From the
//! one-worker run's own accounting (`summary.json`'s `processes`) it takes the costs of
//! an episode — the wall time a worker pair needs for one, and the CPU seconds the
//! learner, the workers and the simulators spend on one — and predicts the episodes per
//! second of every W as the least of three bounds:
//!
//! - the workers: W / (wall time of one episode with one worker);
//! - the learner: 1 / (learner CPU per episode);
//! - the cores: cores / (CPU of all processes per episode), only where the step cost
//!   spins (a sleeping step leaves its core to others).
//!
//! It writes `scaling.csv` (one row per W, measured beside predicted, with each run's
//! episode accounting) and `scaling.png` into `--out`, and fails if any run lost or
//! duplicated an episode.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{bail, Context, Result};
use clap::Args;
use gprl_rl::step_cost::CostMode;
use plotters::prelude::SeriesLabelPosition;
use serde_json::Value;

use crate::exit::bad_input;
use crate::report::figures::{write_line_charts, LineChart, Series};

#[derive(Args)]
pub struct ScalingArgs {
    /// The preset to run.
    pub preset: String,
    /// The worker counts, comma-separated; the first must be 1 (the model's costs).
    #[arg(long, value_delimiter = ',', default_value = "1,2,4,8,16")]
    pub workers: Vec<u32>,
    /// Episodes per run.
    #[arg(long, default_value_t = 200)]
    pub episodes: u64,
    /// Extra cost of every environment step, in µs (`simulator.step_cost_us`).
    #[arg(long, default_value_t = 0)]
    pub step_cost_us: u64,
    /// `spin` or `sleep` (`simulator.step_cost_mode`).
    #[arg(long, default_value = "sleep")]
    pub step_cost_mode: String,
    /// The cores the model may count on (default: this machine's).
    #[arg(long)]
    pub cores: Option<f64>,
    /// More `--set key=value` for every run.
    #[arg(long = "set")]
    pub set: Vec<String>,
    /// Where the runs, scaling.csv and scaling.png go.
    #[arg(long, default_value = "runs/scaling")]
    pub out: PathBuf,
}

/// What a MuJoCo environment's step costs (the model's second row per preset).
const MUJOCO_STEP_S: f64 = 150e-6;

/// What one run measured.
#[derive(Clone, Debug)]
struct Measured {
    workers: u32,
    /// Episodes learned per second between the first and the last update.
    episodes_per_s: f64,
    learned: u64,
    published: u64,
    received: u64,
    duplicates: u64,
    lost: u64,
    dropped: u64,
    mean_steps: f64,
    /// CPU seconds of the learner(s), the workers and the simulators.
    learner_cpu_s: f64,
    workers_cpu_s: f64,
    simulators_cpu_s: f64,
}

/// The per-episode costs of the one-worker run: the model's inputs.
#[derive(Clone, Copy, Debug)]
struct Costs {
    /// Wall seconds one worker pair takes per episode.
    episode_wall_s: f64,
    learner_cpu_s: f64,
    /// Worker plus simulator.
    pair_cpu_s: f64,
}

impl Costs {
    fn of(one: &Measured) -> Self {
        let published = one.published.max(1) as f64;
        Self {
            episode_wall_s: 1.0 / one.episodes_per_s,
            learner_cpu_s: one.learner_cpu_s / one.learned.max(1) as f64,
            pair_cpu_s: (one.workers_cpu_s + one.simulators_cpu_s) / published,
        }
    }

    /// The three bounds on episodes per second with `workers` workers.
    fn bounds(&self, workers: u32, cores: Option<f64>) -> [f64; 3] {
        let cpu = cores.map_or(f64::INFINITY, |c| {
            c / (self.learner_cpu_s + self.pair_cpu_s)
        });
        [
            f64::from(workers) / self.episode_wall_s,
            1.0 / self.learner_cpu_s,
            cpu,
        ]
    }

    fn predicted(&self, workers: u32, cores: Option<f64>) -> f64 {
        self.bounds(workers, cores)
            .into_iter()
            .fold(f64::INFINITY, f64::min)
    }

    /// Workers one learner keeps fed: where the worker bound meets the learner's.
    fn workers_fed(&self) -> f64 {
        self.episode_wall_s / self.learner_cpu_s
    }

    /// The same on a machine with a core for every process, where a worker pair's episode
    /// takes its CPU time plus `extra_s` of simulator time per step (no waiting for a core).
    fn workers_fed_on_own_cores(&self, steps: f64, extra_s: f64) -> f64 {
        (self.pair_cpu_s + steps * extra_s) / self.learner_cpu_s
    }
}

pub fn run(args: ScalingArgs) -> Result<()> {
    if args.workers.first() != Some(&1) {
        return Err(bad_input(
            "--workers: the first count must be 1 (its run gives the model's costs)",
        ));
    }
    serde_json::from_value::<CostMode>(Value::String(args.step_cost_mode.clone()))
        .map_err(|_| bad_input("--step-cost-mode: `spin` or `sleep`"))?;
    // The measured CPU times say what a step costs a core (a spinning step does, a
    // sleeping one does not), so the cores bound holds in either mode.
    let cores =
        Some(args.cores.unwrap_or_else(|| {
            std::thread::available_parallelism().map_or(1.0, |n| n.get() as f64)
        }));
    std::fs::create_dir_all(&args.out).with_context(|| format!("create {}", args.out.display()))?;
    let mut runs = Vec::new();
    for &workers in &args.workers {
        let dir = args.out.join(format!("w{workers}"));
        runs.push(run_one(&args, workers, &dir)?);
        let m = runs.last().expect("just pushed");
        eprintln!(
            "W = {workers}: {:.1} episodes/s, {} learned, {} published, {} received",
            m.episodes_per_s, m.learned, m.published, m.received
        );
    }
    let costs = Costs::of(&runs[0]);
    let mut csv = String::from(
        "workers,episodes_per_s,predicted_episodes_per_s,worker_bound,learner_bound,\
         cpu_bound,learned,published,received,duplicates,lost,dropped,mean_steps,\
         learner_cpu_s,workers_cpu_s,simulators_cpu_s\n",
    );
    for m in &runs {
        let [w, l, c] = costs.bounds(m.workers, cores);
        writeln!(
            csv,
            "{},{:.2},{:.2},{w:.2},{l:.2},{c:.2},{},{},{},{},{},{},{:.1},{:.3},{:.3},{:.3}",
            m.workers,
            m.episodes_per_s,
            costs.predicted(m.workers, cores),
            m.learned,
            m.published,
            m.received,
            m.duplicates,
            m.lost,
            m.dropped,
            m.mean_steps,
            m.learner_cpu_s,
            m.workers_cpu_s,
            m.simulators_cpu_s,
        )
        .expect("writing to a String cannot fail");
    }
    let csv_path = args.out.join("scaling.csv");
    std::fs::write(&csv_path, &csv).with_context(|| format!("write {}", csv_path.display()))?;
    let mujoco = Costs {
        episode_wall_s: costs.episode_wall_s + runs[0].mean_steps * MUJOCO_STEP_S,
        ..costs
    };
    eprintln!(
        "costs per episode (one worker, {:.1} steps): {:.2} ms wall per worker pair, learner \
         {:.2} ms CPU, worker + simulator {:.2} ms CPU; one learner keeps {:.1} workers fed, \
         {:.1} with {} µs more per step (MuJoCo)",
        runs[0].mean_steps,
        costs.episode_wall_s * 1e3,
        costs.learner_cpu_s * 1e3,
        costs.pair_cpu_s * 1e3,
        costs.workers_fed(),
        mujoco.workers_fed(),
        MUJOCO_STEP_S * 1e6,
    );
    let steps = runs[0].mean_steps;
    eprintln!(
        "on a core per process: one learner keeps {:.1} workers fed, {:.1} with {} µs more \
         per step (MuJoCo)",
        costs.workers_fed_on_own_cores(steps, args.step_cost_us as f64 * 1e-6),
        costs.workers_fed_on_own_cores(steps, args.step_cost_us as f64 * 1e-6 + MUJOCO_STEP_S),
        MUJOCO_STEP_S * 1e6,
    );
    draw(&args, &runs, &costs, cores)?;
    print!("{csv}");
    let broken: Vec<String> = runs
        .iter()
        .filter(|m| m.duplicates > 0 || m.lost > 0 || m.dropped > 0 || m.received < m.published)
        .map(|m| format!("W = {}", m.workers))
        .collect();
    if !broken.is_empty() {
        bail!(
            "episodes lost or duplicated in {}: see {}",
            broken.join(", "),
            csv_path.display()
        );
    }
    Ok(())
}

/// One `gprl run` of the preset with `workers` workers into `dir`, and what it measured;
/// a finished run already there is reused (delete `dir` to measure again), a stopped or
/// killed one is made again.
fn run_one(args: &ScalingArgs, workers: u32, dir: &Path) -> Result<Measured> {
    if crate::output::finished_summary(dir).is_some() {
        return measured(workers, dir);
    }
    let exe = std::env::current_exe().context("find the gprl executable")?;
    let mut command = Command::new(exe);
    command
        .args(["run", &args.preset, "--workers", &workers.to_string()])
        .args(["--episodes", &args.episodes.to_string()])
        .args(["--out", &dir.to_string_lossy(), "--overwrite"])
        .args([
            "--set",
            &format!("simulator.step_cost_us={}", args.step_cost_us),
        ])
        .args([
            "--set",
            &format!("simulator.step_cost_mode={}", args.step_cost_mode),
        ]);
    for pair in &args.set {
        command.args(["--set", pair]);
    }
    let status = command.status().context("start gprl run")?;
    if !status.success() {
        bail!("gprl run with {workers} workers failed ({status})");
    }
    measured(workers, dir)
}

/// Read a finished run's `summary.json` and `metrics.csv`.
fn measured(workers: u32, dir: &Path) -> Result<Measured> {
    let path = dir.join("summary.json");
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("read {}", path.display()))?;
    let summary: Value =
        serde_json::from_str(&text).with_context(|| format!("parse {}", path.display()))?;
    let count = |key: &str| summary[key].as_u64().unwrap_or(0);
    let children = summary["processes"]["children"]
        .as_array()
        .context("summary.json has no processes")?;
    let cpu_of = |prefix: &str| -> f64 {
        children
            .iter()
            .filter(|c| c["role"].as_str().is_some_and(|r| r.starts_with(prefix)))
            .filter_map(|c| c["cpu_s"].as_f64())
            .sum()
    };
    let (episodes_per_s, mean_steps) = steady_rate(&dir.join("metrics.csv"))?;
    Ok(Measured {
        workers,
        episodes_per_s,
        learned: count("episodes"),
        published: count("episodes_published"),
        received: count("episodes_received"),
        duplicates: count("duplicate_episodes"),
        lost: count("lost_episodes"),
        dropped: count("dropped_episodes"),
        mean_steps,
        learner_cpu_s: cpu_of("learner"),
        workers_cpu_s: cpu_of("worker"),
        simulators_cpu_s: cpu_of("simulator"),
    })
}

/// Episodes per second between the first and the last row of `metrics.csv` (the start-up
/// of the processes left out), and the mean episode length over those rows.
fn steady_rate(path: &Path) -> Result<(f64, f64)> {
    let text = std::fs::read_to_string(path).with_context(|| format!("read {}", path.display()))?;
    let mut rows = text.lines().skip(1).map(|line| {
        let field = |i: usize| line.split(',').nth(i).and_then(|v| v.parse::<f64>().ok());
        // episodes, env_steps, wall_s
        (field(1), field(2), field(3))
    });
    let first = rows.next();
    let last = rows.last();
    match (first, last) {
        (Some((Some(e0), Some(s0), Some(t0))), Some((Some(e1), Some(s1), Some(t1)))) if t1 > t0 => {
            Ok(((e1 - e0) / (t1 - t0), (s1 - s0) / (e1 - e0).max(1.0)))
        }
        _ => bail!("{}: too few updates to measure a rate", path.display()),
    }
}

fn draw(args: &ScalingArgs, runs: &[Measured], costs: &Costs, cores: Option<f64>) -> Result<()> {
    let line = |label: &str, value: &dyn Fn(&Measured) -> f64| Series {
        label: label.to_owned(),
        points: runs
            .iter()
            .map(|m| (f64::from(m.workers), value(m), 0.0))
            .collect(),
    };
    let bound = |i: usize| move |m: &Measured| costs.bounds(m.workers, cores)[i];
    let mut series = vec![
        line("measured", &|m| m.episodes_per_s),
        line("model: the least bound", &|m| {
            costs.predicted(m.workers, cores)
        }),
        line("bound: the workers", &bound(0)),
        line("bound: the learner", &bound(1)),
    ];
    series.push(line("bound: the cores", &bound(2)));
    let highest = runs
        .iter()
        .map(|m| m.episodes_per_s.max(costs.predicted(m.workers, cores)))
        .fold(0.0, f64::max);
    // A bound far above everything measured would only flatten the chart: drop it there.
    let top = highest * 1.15;
    for line in &mut series {
        line.points.retain(|&(_, y, _)| y <= top);
    }
    let chart = LineChart {
        title: format!(
            "{}: {} µs per step ({})",
            args.preset, args.step_cost_us, args.step_cost_mode
        ),
        x_label: "workers".into(),
        y_label: "episodes learned per second".into(),
        series,
        y_range: Some((0.0, top)),
        legend: SeriesLabelPosition::UpperLeft,
    };
    write_line_charts(&args.out.join("scaling.png"), &[chart], (900, 600))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn one_worker() -> Measured {
        Measured {
            workers: 1,
            episodes_per_s: 20.0,
            learned: 100,
            published: 100,
            received: 100,
            duplicates: 0,
            lost: 0,
            dropped: 0,
            mean_steps: 100.0,
            learner_cpu_s: 0.5,
            workers_cpu_s: 0.3,
            simulators_cpu_s: 0.2,
        }
    }

    #[test]
    fn the_model_is_the_least_of_its_bounds() {
        let costs = Costs::of(&one_worker());
        // 50 ms per episode per worker, 5 ms of learner CPU, 10 ms of CPU in all.
        assert!((costs.workers_fed() - 10.0).abs() < 1e-9);
        assert!(
            (costs.predicted(4, None) - 80.0).abs() < 1e-9,
            "worker-bound"
        );
        assert!(
            (costs.predicted(16, None) - 200.0).abs() < 1e-9,
            "learner-bound"
        );
        assert!(
            (costs.predicted(16, Some(1.0)) - 100.0).abs() < 1e-9,
            "core-bound"
        );
        // 5 ms of pair CPU per episode against 5 ms of the learner's; 100 steps × 150 µs more.
        assert!((costs.workers_fed_on_own_cores(100.0, 0.0) - 1.0).abs() < 1e-9);
        assert!((costs.workers_fed_on_own_cores(100.0, 150e-6) - 4.0).abs() < 1e-9);
    }
}
