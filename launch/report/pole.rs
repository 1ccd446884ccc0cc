//! The pole-balancing studies (paper §4): REINFORCE against GP-REINFORCE in gradient
//! steps to a common threshold, one step size for all, and the ablations of
//! GP-REINFORCE — all `gprl run` presets with overrides, evaluated after every step.

use std::path::{Path, PathBuf};

use anyhow::Result;

use super::curves::{self, Axis, Measure};
use super::data::Run;
use super::figures::write_line_charts;
use super::page::{table, Page};
use super::stats::{mean, quantile, short};
use super::{runs_note, Group, Length, Scale};

/// Greedy evaluation after every gradient step from 50 fixed starts.
const EVALUATION: [&str; 2] = ["evaluation.episodes=50", "evaluation.every=1"];

/// The four methods of the comparison: (label, short label, preset, overrides, E).
const METHODS: [(&str, &str, &str, &[&str], u64); 4] = [
    (
        "REINFORCE(E = 4)",
        "REINFORCE, E = 4",
        "pole-reinforce",
        &[],
        4,
    ),
    (
        "REINFORCE(E = 20)",
        "REINFORCE, E = 20",
        "pole-reinforce",
        &["algorithm.episodes_per_step=20"],
        20,
    ),
    (
        "GP-REINFORCE(E = 4), paper form",
        "GP-REINFORCE, E = 4, the paper's form",
        "pole-gp-reinforce",
        &["algorithm.form=paper"],
        4,
    ),
    (
        "GP-REINFORCE(E = 4), GP baseline",
        "GP-REINFORCE, E = 4, GP state-value baseline (default)",
        "pole-gp-reinforce",
        &[],
        4,
    ),
];

/// The reference method of the threshold: REINFORCE(E = 20).
const REFERENCE: usize = 1;

/// Ablations of GP-REINFORCE(E = 4): (label, preset overrides).
const ABLATIONS: [(&str, &[&str]); 14] = [
    ("default (m = 5, fresh GP each step)", &[]),
    ("m = 0", &["algorithm.return_steps=0"]),
    ("m = 1", &["algorithm.return_steps=1"]),
    ("m = 20", &["algorithm.return_steps=20"]),
    (
        "m = 1000 (≥ H: Monte Carlo)",
        &["algorithm.return_steps=1000"],
    ),
    (
        "hyperparameters fitted (ML, 200-point subsample, every step)",
        &["algorithm.fit_hyperparameters=true"],
    ),
    (
        "keep the GP, forgetting C ← 0.5·C",
        &["algorithm.keep_gp=true", "algorithm.forgetting=0.5"],
    ),
    (
        "keep the GP, forgetting C ← 0.9·C",
        &["algorithm.keep_gp=true", "algorithm.forgetting=0.9"],
    ),
    (
        "keep the GP, no forgetting",
        &["algorithm.keep_gp=true", "algorithm.forgetting=1.0"],
    ),
    (
        "batch refit of α, C on the final basis",
        &["algorithm.refit=true"],
    ),
    (
        "no time input",
        &[
            "algorithm.time_scale=0.0",
            "algorithm.lengthscales=[0.3, 1.0, 1.0]",
        ],
    ),
    ("exact GP (no budget)", &["algorithm.budget=0"]),
    (
        "paper form, m = 0",
        &["algorithm.form=paper", "algorithm.return_steps=0"],
    ),
    (
        "paper form, m = 1000 (= REINFORCE(4))",
        &["algorithm.form=paper", "algorithm.return_steps=1000"],
    ),
];

pub struct Study {
    root: PathBuf,
    scale: Scale,
    steps: u64,
    methods: Vec<Group>,
    /// Per step size: the four methods at it.
    rates: Vec<(f64, Vec<Group>)>,
    ablations: Vec<Group>,
}

/// Seeds reaching the threshold, and the first step reaching it per seed (inf: never).
struct Hits {
    steps: Vec<f64>,
    finals: Vec<f64>,
}

impl Hits {
    fn of(runs: &[Run], threshold: f64) -> Self {
        let steps = runs
            .iter()
            .map(|run| {
                run.evaluations()
                    .position(|(_, _, ret)| ret >= threshold)
                    .map_or(f64::INFINITY, |i| (i + 1) as f64)
            })
            .collect();
        Self {
            steps,
            finals: runs.iter().map(final_return).collect(),
        }
    }

    fn reached(&self) -> usize {
        self.steps.iter().filter(|s| s.is_finite()).count()
    }

    fn median(&self) -> f64 {
        quantile(&self.steps, 0.5)
    }

    fn seeds(&self) -> String {
        format!("{}/{}", self.reached(), self.steps.len())
    }

    fn mean_if_all(&self) -> String {
        if self.reached() == self.steps.len() {
            format!("{:.1}", mean(&self.steps))
        } else {
            "–".to_owned()
        }
    }

    fn iqr(&self) -> String {
        format!(
            "{}–{}",
            short(quantile(&self.steps, 0.25)),
            short(quantile(&self.steps, 0.75))
        )
    }
}

/// The mean greedy return of a run's last five evaluations.
fn final_return(run: &Run) -> f64 {
    let returns: Vec<f64> = run.evaluations().map(|(_, _, ret)| ret).collect();
    mean(&returns[returns.len().saturating_sub(5)..])
}

/// 90 % of the best final return over the seeds of REINFORCE(E = 20).
fn threshold(reference: &[Run]) -> (f64, f64) {
    let best = reference
        .iter()
        .map(final_return)
        .fold(f64::NEG_INFINITY, f64::max);
    (best, 0.9 * best)
}

impl Study {
    pub fn plan(root: &Path, scale: Scale) -> Result<Self> {
        let steps = scale.pick(60, 8);
        let group = |label: &str, preset: &str, sets: &[&str]| {
            let mut all = EVALUATION.to_vec();
            all.extend_from_slice(sets);
            Group::new(root, label, preset, &all, scale.seeds, Length::Steps(steps))
        };
        let methods = METHODS
            .iter()
            .map(|(label, _, preset, sets, _)| group(label, preset, sets))
            .collect::<Result<Vec<_>>>()?;
        let mut rates = Vec::new();
        for rate in scale.pick(vec![1.0, 2.0, 3.0, 4.0, 6.0], vec![2.0, 4.0]) {
            let set = format!("algorithm.policy.learning_rate={rate:?}");
            let groups = METHODS
                .iter()
                .map(|(label, _, preset, sets, _)| {
                    let mut sets = sets.to_vec();
                    sets.push(&set);
                    group(label, preset, &sets)
                })
                .collect::<Result<Vec<_>>>()?;
            rates.push((rate, groups));
        }
        let ablations = ABLATIONS
            .iter()
            .map(|(label, sets)| group(label, "pole-gp-reinforce", sets))
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            root: root.to_owned(),
            scale,
            steps,
            methods,
            rates,
            ablations,
        })
    }

    pub fn groups(&self) -> Vec<&Group> {
        self.methods
            .iter()
            .chain(self.rates.iter().flat_map(|(_, g)| g))
            .chain(&self.ablations)
            .collect()
    }

    pub fn write(&self, page: &mut Page, out: &Path) -> Result<()> {
        let seeds = self.scale.seeds;
        let steps = self.steps;
        page.heading(2, "Pole balancing");
        page.text(&format!(
            "After every gradient step the greedy (mean-action) policy runs from 50 fixed start \
             states; \"steps to threshold\" is the first gradient step whose mean return reaches \
             90 % of the best final return (mean of the last 5 of {steps} steps) over the seeds \
             of REINFORCE(E = 20). {seeds} seeds per method, {steps} steps; \"inf\": not reached."
        ));
        let loaded: Vec<Vec<Run>> = self
            .methods
            .iter()
            .map(Group::load)
            .collect::<Result<_>>()?;
        let (best, limit) = threshold(&loaded[REFERENCE]);
        page.heading(3, "The comparison (paper §4)");
        page.text("Each method at its default step size (REINFORCE α = 3, GP-REINFORCE α = 4).");
        page.block(
            "pole-threshold",
            &format!(
                "Threshold: 0.9 × {best:.2} = {limit:.2} (90 % of the best final return of \
                 REINFORCE(E = 20) over the seeds)."
            ),
        );
        let mut rows = Vec::new();
        let mut short_rows = Vec::new();
        for ((label, short_label, _, _, per_step), runs) in METHODS.iter().zip(&loaded) {
            let hits = Hits::of(runs, limit);
            let episodes = hits.median() * *per_step as f64;
            rows.push(vec![
                (*label).to_owned(),
                hits.seeds(),
                short(hits.median()),
                hits.mean_if_all(),
                hits.iqr(),
                short(episodes),
                format!("{:.1}", mean(&hits.finals)),
            ]);
            short_rows.push(vec![
                (*short_label).to_owned(),
                hits.seeds(),
                short(hits.median()),
                short(episodes),
            ]);
        }
        let reach_header = format!("seeds reaching {limit:.2}");
        page.block(
            "pole-methods",
            &table(
                &[
                    "method",
                    &reach_header,
                    "steps: median",
                    "mean",
                    "IQR",
                    "episodes (median)",
                    "final return (mean)",
                ],
                &rows,
            ),
        );
        page.block(
            "pole-comparison",
            &table(
                &[
                    "method",
                    "seeds reaching it",
                    "steps (median)",
                    "episodes (median)",
                ],
                &short_rows,
            ),
        );
        let every: Vec<String> = METHODS
            .iter()
            .zip(&loaded)
            .map(|((label, ..), runs)| {
                let curves: Vec<Vec<f64>> = runs
                    .iter()
                    .map(|r| r.evaluations().map(|(_, _, ret)| ret).collect())
                    .collect();
                let n = curves.iter().map(Vec::len).min().unwrap_or(0);
                let means: Vec<String> = (0..n)
                    .step_by(5)
                    .map(|i| {
                        format!(
                            "{:.0}",
                            mean(&curves.iter().map(|c| c[i]).collect::<Vec<_>>())
                        )
                    })
                    .collect();
                format!("{label}: {}", means.join(" "))
            })
            .collect();
        page.text("Mean greedy return every 5 steps (mean over seeds):");
        page.block("pole-curves", &format!("```\n{}\n```", every.join("\n")));
        runs_note(page, &self.root, &self.methods);
        self.fig4(page, out, &loaded)?;
        self.rates_section(page)?;
        self.ablation_section(page, limit)?;
        Ok(())
    }

    fn fig4(&self, page: &mut Page, out: &Path, loaded: &[Vec<Run>]) -> Result<()> {
        let groups: Vec<(String, Vec<Run>)> = METHODS
            .iter()
            .zip(loaded)
            .map(|((label, ..), runs)| ((*label).to_owned(), runs.clone()))
            .collect();
        let chart = |axis: Axis| {
            let mut chart = curves::chart(
                &format!("pole: greedy return vs {}", axis.label()),
                &groups,
                axis,
                Measure::GreedyReturn,
            );
            chart.y_label = "greedy return (Σ cos θ, ≤ 100 steps)".to_owned();
            chart.y_range = Some((0.0, 105.0));
            chart
        };
        let charts = [chart(Axis::Updates), chart(Axis::Episodes)];
        write_line_charts(&out.join("fig4-pole.png"), &charts, (1600, 640))?;
        page.figure(
            "fig4-pole.png",
            &format!(
                "Fig. 4: the greedy policy's mean return on pole against gradient steps (left) \
                 and against training episodes (right), mean over {} seeds with a 95 % band.",
                self.scale.seeds
            ),
        );
        Ok(())
    }

    fn rates_section(&self, page: &mut Page) -> Result<()> {
        page.heading(3, "One step size for all");
        page.text(
            "Median steps to threshold / seeds reaching it / final return, every method at the \
             same step size α; the threshold is 90 % of the best final return of REINFORCE(E = 20) \
             at that α.",
        );
        let mut rows = Vec::new();
        for (rate, groups) in &self.rates {
            let loaded: Vec<Vec<Run>> = groups.iter().map(Group::load).collect::<Result<_>>()?;
            let (_, limit) = threshold(&loaded[REFERENCE]);
            let hits: Vec<Hits> = loaded.iter().map(|runs| Hits::of(runs, limit)).collect();
            let mut row = vec![short(*rate)];
            row.extend(hits.iter().map(|h| {
                format!(
                    "{}, {}, {:.1}",
                    short(h.median()),
                    h.seeds(),
                    mean(&h.finals)
                )
            }));
            let ratio = hits[3].median() / hits[REFERENCE].median();
            row.push(if ratio.is_finite() {
                format!("{ratio:.2}")
            } else {
                "–".to_owned()
            });
            rows.push(row);
        }
        page.block(
            "pole-rates",
            &table(
                &[
                    "α",
                    "REINFORCE(4)",
                    "REINFORCE(20)",
                    "GP(4) paper form",
                    "GP(4) GP baseline",
                    "GP(4) / R(20)",
                ],
                &rows,
            ),
        );
        let rates: Vec<String> = self.rates.iter().map(|(r, _)| format!("{r:?}")).collect();
        page.text(&format!(
            "Runs: under `{}/pole-reinforce/` and `{}/pole-gp-reinforce/`, named by their \
             `algorithm.policy.learning_rate` (none: the preset's); each method's row is the \
             sweep of its comparison command above with `--grid \
             'algorithm.policy.learning_rate=[{}]'`.",
            self.root.display(),
            self.root.display(),
            rates.join(", ")
        ));
        Ok(())
    }

    fn ablation_section(&self, page: &mut Page, limit: f64) -> Result<()> {
        page.heading(3, "Ablations of GP-REINFORCE(E = 4)");
        page.text(&format!(
            "GP baseline, α = 4, {} seeds, the comparison's threshold {limit:.2}.",
            self.scale.seeds
        ));
        let mut rows = Vec::new();
        for group in &self.ablations {
            let runs = group.load()?;
            let hits = Hits::of(&runs, limit);
            rows.push(vec![
                group.label.clone(),
                hits.seeds(),
                short(hits.median()),
                hits.mean_if_all(),
                hits.iqr(),
                format!("{:.1}", mean(&hits.finals)),
            ]);
        }
        page.block(
            "pole-ablations",
            &table(
                &[
                    "variant",
                    "seeds",
                    "steps: median",
                    "mean",
                    "IQR",
                    "final return",
                ],
                &rows,
            ),
        );
        runs_note(page, &self.root, &self.ablations);
        Ok(())
    }
}
