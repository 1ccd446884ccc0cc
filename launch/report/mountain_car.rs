//! The mountain-car studies: the paper's comparison (tabular Q vs GP-Q on the paper's
//! car), GP-Q's targets, the ablation, the tabular Q sweep, gymnasium's MountainCar-v0
//! criterion, the learning curves and the value maps of Fig. 3.

use std::path::Path;

use anyhow::{Context, Result};

use super::curves::{self, Axis, Measure};
use super::data::Run;
use super::figures::{write_heat_maps, write_line_charts};
use super::learned::learned_values;
use super::page::{table, Page};
use super::stats::{convergence, mean, mean_sd};
use super::{runs_note, Group, Length, Scale};

/// The paper as written, on top of the defaults.
const AS_WRITTEN: [&str; 5] = [
    "algorithm.return_steps=1",
    "algorithm.forgetting=1.0",
    "algorithm.backward_replay=false",
    "algorithm.action_kernel=independent",
    "algorithm.epsilon=0.01",
];

/// One addition after another, each row keeping the ones above.
const ADDITIONS: [(&str, &str, &[&str]); 6] = [
    (
        "paper as written (m = 1, no forgetting, no replay, independent actions, ε₀ = 0.01)",
        "as the paper writes it (1-step TD, ε-greedy)",
        &[],
    ),
    (
        "+ forgetting λ = 0.99",
        "+ forgetting C ← 0.99·C",
        &["algorithm.forgetting=0.99"],
    ),
    ("+ m = 5", "+ 5-step returns", &["algorithm.return_steps=5"]),
    (
        "+ backward replay",
        "+ backward replay of each episode",
        &["algorithm.backward_replay=true"],
    ),
    (
        "+ correlated action kernel",
        "+ correlated action kernel",
        &["algorithm.action_kernel=correlated"],
    ),
    (
        "+ ε = 0 (optimistic prior only) = defaults",
        "+ optimistic zero prior instead of ε-greedy (the defaults)",
        &["algorithm.epsilon=0.0"],
    ),
];

/// Variance-driven exploration on top of the defaults.
const EXPLORATION: [(&str, &[&str]); 3] = [
    (
        "defaults, exploration UCB β = 0.5",
        &["algorithm.exploration=ucb", "algorithm.ucb_bonus=0.5"],
    ),
    (
        "defaults, exploration UCB β = 2",
        &["algorithm.exploration=ucb", "algorithm.ucb_bonus=2.0"],
    ),
    (
        "defaults, exploration Thompson",
        &["algorithm.exploration=thompson"],
    ),
];

const CARS: [(&str, &str, &str); 2] = [
    ("mc-gp-q", "mountain-car", "gymnasium's MountainCar-v0"),
    (
        "paper-mc-gp-q",
        "mountain-car-paper",
        "the paper's MATLAB car",
    ),
];

pub struct Study {
    root: std::path::PathBuf,
    scale: Scale,
    /// Episodes of the comparison and of the learning curves (300).
    long: u64,
    /// Episodes of the ablation and the targets (100).
    short: u64,
    comparison: [Group; 2],
    gym_curves: [Group; 2],
    /// Per car: the ablation rows, then the exploration rows.
    ablation: Vec<Vec<Group>>,
    criterion: Group,
    tabular_sweep: Vec<(String, Group)>,
}

impl Study {
    pub fn plan(root: &Path, scale: Scale) -> Result<Self> {
        let long = scale.pick(300, 30);
        let short = scale.pick(100, 20);
        let seeds = scale.seeds;
        let group = |label: &str, preset: &str, sets: &[&str], episodes: u64| {
            Group::new(root, label, preset, sets, seeds, Length::Episodes(episodes))
        };
        let comparison = [
            group(
                "Tabular Q (20×12 grid)",
                "paper-mc-tabular-q",
                &["evaluation.every=1"],
                long,
            )?,
            group(
                "GP-Q (this project's defaults)",
                "paper-mc-gp-q",
                &["evaluation.every=1"],
                long,
            )?,
        ];
        let gym_curves = [
            group(
                "Tabular Q (20×12 grid)",
                "mc-tabular-q",
                &["evaluation.every=10"],
                long,
            )?,
            group("GP-Q (defaults)", "mc-gp-q", &["evaluation.every=10"], long)?,
        ];
        let mut ablation = Vec::new();
        for (preset, _, _) in CARS {
            let mut rows = Vec::new();
            let mut sets: Vec<&str> = AS_WRITTEN.to_vec();
            sets.push("evaluation.every=10");
            for (label, _, added) in ADDITIONS {
                sets.extend_from_slice(added);
                rows.push(group(label, preset, &sets, short)?);
            }
            for (label, change) in EXPLORATION {
                let mut sets = change.to_vec();
                sets.push("evaluation.every=10");
                rows.push(group(label, preset, &sets, short)?);
            }
            ablation.push(rows);
        }
        let criterion = group(
            "GP-Q (defaults), 200-step episodes",
            "mc-gp-q",
            &["env.max_steps=200"],
            scale.pick(200, 30),
        )?;
        let mut tabular_sweep = Vec::new();
        for rate in ["0.1", "0.5", "1.0"] {
            for discount in ["0.99", "1.0"] {
                for epsilon in ["0.0", "0.01", "0.1"] {
                    let sets = [
                        format!("algorithm.learning_rate={rate}"),
                        format!("algorithm.discount={discount}"),
                        format!("algorithm.epsilon={epsilon}"),
                        "evaluation.every=1".to_owned(),
                    ];
                    let sets: Vec<&str> = sets.iter().map(String::as_str).collect();
                    tabular_sweep.push((
                        format!("{rate}|{discount}|{epsilon}"),
                        group("tabular", "paper-mc-tabular-q", &sets, long)?,
                    ));
                }
            }
        }
        Ok(Self {
            root: root.to_owned(),
            scale,
            long,
            short,
            comparison,
            gym_curves,
            ablation,
            criterion,
            tabular_sweep,
        })
    }

    pub fn groups(&self) -> Vec<&Group> {
        let mut groups: Vec<&Group> = self.comparison.iter().chain(&self.gym_curves).collect();
        groups.extend(self.ablation.iter().flatten());
        groups.push(&self.criterion);
        groups.extend(self.tabular_sweep.iter().map(|(_, g)| g));
        groups
    }

    pub fn write(&self, page: &mut Page, out: &Path) -> Result<()> {
        page.heading(2, "Mountain car");
        self.comparison_section(page, out)?;
        self.targets_and_ablation(page, out)?;
        self.criterion_section(page)?;
        self.value_maps(page, out)?;
        self.tabular_sweep_section(page)?;
        Ok(())
    }

    fn comparison_section(&self, page: &mut Page, out: &Path) -> Result<()> {
        let long = self.long;
        page.heading(3, "The paper's comparison (mountain-car-paper)");
        page.text(&format!(
            "Greedy steps from the fixed start after every training episode, {long} episodes, \
             {} seeds. \"Converged\" is the first episode after which the 10-episode moving \
             average of the greedy steps stays within 10 % of its final value. Mean ± sd over \
             seeds.",
            self.scale.seeds
        ));
        let mut rows = Vec::new();
        let mut short_rows = Vec::new();
        let papers = ["61 episodes, 358 steps", "146 episodes, 171 steps"];
        let short_names = ["tabular Q (20×12 grid)", "GP Q-learning (defaults)"];
        for ((group, paper), short_name) in self.comparison.iter().zip(papers).zip(short_names) {
            let runs = group.load()?;
            let (mut converged, mut finals, mut lasts) = (Vec::new(), Vec::new(), Vec::new());
            for run in &runs {
                let steps: Vec<f64> = run.evaluations().map(|(_, steps, _)| steps).collect();
                let (episode, last_average) = convergence(&steps, 10, 0.10);
                converged.push(episode as f64);
                finals.push(last_average);
                lasts.push(*steps.last().context("a run without evaluations")?);
            }
            rows.push(vec![
                group.label.clone(),
                mean_sd(&converged, 1),
                mean_sd(&finals, 1),
                mean_sd(&lasts, 1),
                paper.to_owned(),
            ]);
            short_rows.push(vec![
                short_name.to_owned(),
                mean_sd(&converged, 0),
                format!("{} ({long} episodes)", mean_sd(&finals, 0)),
                paper.to_owned(),
            ]);
        }
        let last_header = format!("greedy steps at {long}");
        page.block(
            "mc-paper-comparison",
            &table(
                &[
                    "method",
                    "converged (episode)",
                    "final 10-episode average (greedy steps)",
                    &last_header,
                    "paper",
                ],
                &rows,
            ),
        );
        page.block(
            "mc-comparison",
            &table(
                &[
                    "method",
                    "converged (episode)",
                    "greedy steps at the end (final 10-episode average)",
                    "the paper",
                ],
                &short_rows,
            ),
        );
        runs_note(page, &self.root, &self.comparison);

        // Learning curves on both cars.
        for (car, groups, file) in [
            (
                "mountain-car-paper",
                &self.comparison,
                "mc-curves-paper.png",
            ),
            ("mountain-car", &self.gym_curves, "mc-curves-gym.png"),
        ] {
            let loaded: Vec<(String, Vec<Run>)> = groups
                .iter()
                .map(|g| Ok((g.label.clone(), g.load()?)))
                .collect::<Result<_>>()?;
            let by_episodes = curves::chart(
                &format!("{car}: greedy steps vs training episodes"),
                &loaded,
                Axis::Episodes,
                Measure::GreedySteps,
            );
            let by_steps = curves::chart(
                &format!("{car}: greedy steps vs env steps"),
                &loaded,
                Axis::EnvSteps,
                Measure::GreedySteps,
            );
            write_line_charts(&out.join(file), &[by_episodes, by_steps], (1600, 620))?;
            page.figure(
                file,
                &format!(
                    "Learning curves on {car}: the greedy policy's mean episode length, mean over \
                     {} seeds with a 95 % confidence band, against training episodes (left) and \
                     against the environment steps spent in training (right).",
                    self.scale.seeds
                ),
            );
        }
        Ok(())
    }

    fn targets_and_ablation(&self, page: &mut Page, out: &Path) -> Result<()> {
        let short = self.short;
        let half = short / 2;
        page.heading(3, "GP Q-learning: the targets and the ablation");
        let mut ablation_cells: Vec<Vec<String>> = vec![Vec::new(); ADDITIONS.len() + 2];
        for ((preset, car, car_name), rows) in CARS.iter().zip(&self.ablation) {
            // The defaults are the last addition.
            let defaults = &rows[ADDITIONS.len() - 1];
            let runs = defaults.load()?;
            let points: Vec<u64> = (1..=10)
                .map(|k| k * short / 10)
                .filter(|&e| runs.iter().all(|r| r.eval_steps_at_episode(e).is_some()))
                .collect();
            let values_at = |e: u64| -> Vec<f64> {
                runs.iter()
                    .filter_map(|r| r.eval_steps_at_episode(e))
                    .collect()
            };
            page.text(&format!(
                "`{preset}` ({car_name}), the defaults: greedy steps (mean ± sd over {} seeds)",
                self.scale.seeds
            ));
            let header: Vec<String> = std::iter::once("episodes".to_owned())
                .chain(points.iter().map(u64::to_string))
                .collect();
            let header: Vec<&str> = header.iter().map(String::as_str).collect();
            let cells: Vec<String> = std::iter::once("greedy steps".to_owned())
                .chain(points.iter().map(|&e| mean_sd(&values_at(e), 1)))
                .collect();
            page.block(&format!("mc-targets-{car}"), &table(&header, &[cells]));
            let at_end = values_at(short);
            let worst = at_end.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let wall: Vec<f64> = runs.iter().map(|r| r.summary.wall_s).collect();
            page.text(&format!(
                "worst seed at {short}: {worst:.1}; mean wall time {:.1} s per run",
                mean(&wall)
            ));
            if *car == "mountain-car" {
                let (at_half, at_end) = (values_at(half), values_at(short));
                page.block(
                    "mc-targets",
                    &format!(
                        "On gymnasium's MountainCar-v0 (bit for bit), GP Q-learning's greedy policy \
                         needs {} steps after {half} training episodes and {} after {short} \
                         ({} seeds).",
                        mean_sd(&at_half, 1),
                        mean_sd(&at_end, 1),
                        self.scale.seeds
                    ),
                );
            }
            let mut targets = defaults.clone();
            targets.label = "the defaults".to_owned();
            runs_note(page, &self.root, std::slice::from_ref(&targets));

            // The ablation table of this car.
            page.text(&format!(
                "`{preset}`: the ablation, each row adding one thing to the row above, then \
                 variance-driven exploration on top of the defaults (mean ± sd over {} seeds)",
                self.scale.seeds
            ));
            let at_half_header = format!("greedy steps at {half}");
            let at_end_header = format!("greedy steps at {short}");
            let mut table_rows = Vec::new();
            let mut loaded_rows = Vec::new();
            for (index, group) in rows.iter().enumerate() {
                let runs = group.load()?;
                let at = |e: u64| -> Result<Vec<f64>> {
                    runs.iter()
                        .map(|r| {
                            r.eval_steps_at_episode(e).with_context(|| {
                                format!("{}: no evaluation at episode {e}", r.dir.display())
                            })
                        })
                        .collect()
                };
                let (a, b) = (at(half)?, at(short)?);
                table_rows.push(vec![group.label.clone(), mean_sd(&a, 1), mean_sd(&b, 1)]);
                let cell = format!("{:.0} / {:.0}", mean(&a), mean(&b));
                let slot = index.min(ADDITIONS.len());
                if index <= ADDITIONS.len() {
                    ablation_cells[slot].push(cell);
                } else if index == ADDITIONS.len() + 1 {
                    // UCB β = 2 joins UCB β = 0.5 in one README cell.
                    if let Some(previous) = ablation_cells[ADDITIONS.len()].last_mut() {
                        *previous = format!("{previous}, {cell}");
                    }
                } else {
                    ablation_cells[ADDITIONS.len() + 1].push(cell);
                }
                loaded_rows.push((group.label.clone(), runs));
            }
            page.block(
                &format!("mc-ablation-{car}"),
                &table(&["setting", &at_half_header, &at_end_header], &table_rows),
            );
            runs_note(page, &self.root, rows);
            let split = ADDITIONS.len();
            let file = format!("mc-ablation-{car}.png");
            let ablation_chart = curves::chart(
                &format!("{car}: the ablation, one addition per line"),
                &loaded_rows[..split],
                Axis::Episodes,
                Measure::GreedySteps,
            );
            let mut exploration: Vec<(String, Vec<Run>)> = vec![(
                "defaults (optimistic prior)".to_owned(),
                loaded_rows[split - 1].1.clone(),
            )];
            exploration.extend(loaded_rows[split..].iter().cloned());
            let exploration_chart = curves::chart(
                &format!("{car}: exploration on top of the defaults"),
                &exploration,
                Axis::Episodes,
                Measure::GreedySteps,
            );
            write_line_charts(
                &out.join(&file),
                &[ablation_chart, exploration_chart],
                (1600, 640),
            )?;
            page.figure(
                &file,
                &format!(
                    "The ablation on {car} as learning curves: greedy steps against training \
                     episodes, mean over {} seeds with a 95 % band. Left: the paper as written, \
                     then one addition after another; right: the defaults against exploration \
                     by the GP's variance.",
                    self.scale.seeds
                ),
            );
        }
        let labels: Vec<&str> = ADDITIONS
            .iter()
            .map(|(_, readme, _)| *readme)
            .chain([
                "defaults, exploring by UCB (β = 0.5 / 2)",
                "defaults, exploring by Thompson sampling",
            ])
            .collect();
        let rows: Vec<Vec<String>> = labels
            .iter()
            .zip(&ablation_cells)
            .map(|(label, cells)| {
                std::iter::once((*label).to_owned())
                    .chain(cells.iter().cloned())
                    .collect()
            })
            .collect();
        page.block(
            "mc-ablation",
            &format!(
                "The ablation, each row adding one thing to the row above (greedy steps at {half} \
                 / {short} training episodes, mean of {} seeds; caps 200 and 1000):\n\n{}",
                self.scale.seeds,
                table(
                    &["GP Q-learning", "mountain-car", "mountain-car-paper"],
                    &rows
                )
            ),
        );
        Ok(())
    }

    fn criterion_section(&self, page: &mut Page) -> Result<()> {
        page.heading(3, "Gymnasium's criterion for MountainCar-v0");
        let runs = self.criterion.load()?;
        let episodes = runs.first().map_or(0, |r| r.summary.episodes);
        page.text(&format!(
            "Gymnasium counts MountainCar-v0 as solved by the first window of 100 consecutive \
             training episodes whose mean return is ≥ −110; the leaderboard's figure is the \
             number of episodes before that window. GP-Q with the defaults, trained with \
             gymnasium's 200-step limit (`--set env.max_steps=200` on `mountain-car`, which is \
             gymnasium's car bit for bit), {episodes} episodes per seed; `summary.json`'s \
             `solved_at_episode` is the episode that ends the window. The best published figure \
             found: tile-coded SARSA(λ), \"solved within 75 episodes\" (gym's leaderboard, \
             <https://github.com/openai/gym/wiki/Leaderboard>)."
        ));
        let mut rows = Vec::new();
        let mut solved = Vec::new();
        for run in &runs {
            let cell = match run.summary.solved_at_episode {
                Some(at) => {
                    solved.push(at);
                    vec![
                        run.summary.seed.to_string(),
                        at.to_string(),
                        at.saturating_sub(100).to_string(),
                    ]
                }
                None => vec![
                    run.summary.seed.to_string(),
                    format!("not within {episodes}"),
                    "–".to_owned(),
                ],
            };
            rows.push(cell);
        }
        page.text(&table(
            &["seed", "window ends at episode", "episodes before it"],
            &rows,
        ));
        let sentence = match (solved.iter().min(), solved.iter().max()) {
            (Some(first), Some(last)) => format!(
                "With gymnasium's 200-step limit GP Q-learning meets gymnasium's MountainCar-v0 \
                 criterion (mean return ≥ −110 over 100 consecutive training episodes) on {} of \
                 {} seeds, with windows ending at episodes {first}–{last}: {}–{} episodes before \
                 the window (tile-coded SARSA(λ), the best published figure found: \"solved \
                 within 75 episodes\").",
                solved.len(),
                runs.len(),
                first - 100,
                last - 100
            ),
            _ => format!(
                "With gymnasium's 200-step limit GP Q-learning does not meet gymnasium's \
                 MountainCar-v0 criterion within {episodes} episodes on any of {} seeds.",
                runs.len()
            ),
        };
        page.block("mc-criterion", &sentence);
        runs_note(page, &self.root, std::slice::from_ref(&self.criterion));
        Ok(())
    }

    fn value_maps(&self, page: &mut Page, out: &Path) -> Result<()> {
        page.heading(3, "Fig. 3: the learned value functions");
        let grid = self.scale.pick(60, 24);
        for (car, groups) in [
            ("mountain-car", &self.gym_curves),
            ("mountain-car-paper", &self.comparison),
        ] {
            let maps = groups
                .iter()
                .map(|g| learned_values(&g.runs[0].dir, grid, 3))
                .collect::<Result<Vec<_>>>()?;
            let titles: Vec<String> = groups
                .iter()
                .zip(&maps)
                .map(|(g, m)| {
                    format!(
                        "{}, seed {}, {} episodes",
                        g.label, g.runs[0].spec.seed, m.episodes
                    )
                })
                .collect();
            let panels: Vec<_> = maps
                .iter()
                .zip(&titles)
                .map(|(map, title)| (vec![map.panel(title)], map.scale()))
                .collect();
            let file = format!("fig3-{car}.png");
            write_heat_maps(&out.join(&file), &panels, (1700, 680))?;
            let steps: Vec<String> = maps
                .iter()
                .map(|m| format!("{:.0}", m.path_steps))
                .collect();
            page.figure(
                &file,
                &format!(
                    "max_a Q(s, a) on {car} after training, tabular Q (left) and GP-Q (right), \
                     each on its own colour scale; white lines: greedy episodes from the \
                     evaluation's first start states (circle: start, cross: end; {} and {} steps \
                     on average). Runs: `{}`, `{}`.",
                    steps[0],
                    steps[1],
                    groups[0].runs[0].dir.display(),
                    groups[1].runs[0].dir.display()
                ),
            );
        }
        Ok(())
    }

    fn tabular_sweep_section(&self, page: &mut Page) -> Result<()> {
        page.heading(3, "Tabular Q-learning's settings (mountain-car-paper)");
        page.text(&format!(
            "The mean over {} seeds of the final 10-episode moving average of the greedy steps \
             after {} episodes, for learning rate α × discount γ × initial ε₀ (ε decaying ×0.99 \
             per episode); the defaults are α = 0.5, γ = 0.99, ε₀ = 0.01. (ε₀ = 0 is \
             deterministic on this car: every seed is the same run.)",
            self.scale.seeds, self.long
        ));
        let mut rows: Vec<Vec<String>> = Vec::new();
        for (key, group) in &self.tabular_sweep {
            let rate = key.split('|').next().unwrap_or_default().to_owned();
            let runs = group.load()?;
            let finals: Vec<f64> = runs
                .iter()
                .map(|run| {
                    let steps: Vec<f64> = run.evaluations().map(|(_, s, _)| s).collect();
                    convergence(&steps, 10, 0.10).1
                })
                .collect();
            if rows.last().is_none_or(|row| row[0] != rate) {
                rows.push(vec![rate]);
            }
            if let Some(row) = rows.last_mut() {
                row.push(format!("{:.1}", mean(&finals)));
            }
        }
        page.block(
            "mc-tabular-settings",
            &table(
                &[
                    "α \\ (γ, ε₀)",
                    "0.99, 0",
                    "0.99, 0.01",
                    "0.99, 0.1",
                    "1, 0",
                    "1, 0.01",
                    "1, 0.1",
                ],
                &rows,
            ),
        );
        page.text(&format!(
            "Runs: `{}/paper-mc-tabular-q/…`; one command: `gprl sweep paper-mc-tabular-q --seeds \
             {} --episodes {} --set evaluation.every=1 --grid 'algorithm.learning_rate=[0.1, 0.5, \
             1.0]' --grid 'algorithm.discount=[0.99, 1.0]' --grid 'algorithm.epsilon=[0.0, 0.01, \
             0.1]' --out {}`.",
            self.root.display(),
            self.scale.seeds,
            self.long,
            self.root.display()
        ));
        Ok(())
    }
}
