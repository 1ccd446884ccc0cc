//! Learning curves of groups of runs: per evaluation, the mean over the group's seeds
//! with a 95 % confidence band.

use plotters::chart::SeriesLabelPosition;

use super::data::{Row, Run};
use super::figures::{LineChart, Series};
use super::stats::{ci95, mean};

/// What a curve shows of each evaluated row.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Measure {
    /// The greedy evaluation's mean episode length.
    GreedySteps,
    /// The greedy evaluation's mean return.
    GreedyReturn,
}

impl Measure {
    fn of(self, row: &Row) -> Option<f64> {
        match self {
            Self::GreedySteps => row.eval_steps(),
            Self::GreedyReturn => row.eval_return(),
        }
    }

    pub fn label(self) -> &'static str {
        match self {
            Self::GreedySteps => "greedy episode length (steps)",
            Self::GreedyReturn => "greedy return",
        }
    }

    /// The label for a title.
    pub fn short(self) -> &'static str {
        match self {
            Self::GreedySteps => "greedy steps",
            Self::GreedyReturn => "greedy return",
        }
    }
}

/// Along which axis.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Axis {
    Updates,
    Episodes,
    EnvSteps,
}

impl Axis {
    fn of(self, row: &Row) -> f64 {
        match self {
            Self::Updates => row.step as f64,
            Self::Episodes => row.episodes as f64,
            Self::EnvSteps => row.env_steps as f64,
        }
    }

    pub fn label(self) -> &'static str {
        match self {
            Self::Updates => "updates (gradient steps)",
            Self::Episodes => "training episodes",
            Self::EnvSteps => "environment steps in training (mean over seeds)",
        }
    }

    /// The label for a title.
    pub fn short(self) -> &'static str {
        match self {
            Self::Updates => "updates",
            Self::Episodes => "training episodes",
            Self::EnvSteps => "env steps",
        }
    }
}

/// One line per group: the i-th evaluation of every seed averaged (the seeds of a group
/// evaluate after the same updates), at the mean over seeds of `axis`.
pub fn chart(
    title: &str,
    groups: &[(String, Vec<Run>)],
    axis: Axis,
    measure: Measure,
) -> LineChart {
    let series = groups
        .iter()
        .map(|(label, runs)| {
            let evaluated: Vec<Vec<&Row>> = runs
                .iter()
                .map(|run| {
                    run.rows
                        .iter()
                        .filter(|r| measure.of(r).is_some())
                        .collect()
                })
                .collect();
            let n = evaluated.iter().map(Vec::len).min().unwrap_or(0);
            let points = (0..n)
                .map(|i| {
                    let xs: Vec<f64> = evaluated.iter().map(|rows| axis.of(rows[i])).collect();
                    let ys: Vec<f64> = evaluated
                        .iter()
                        .filter_map(|rows| measure.of(rows[i]))
                        .collect();
                    (mean(&xs), mean(&ys), ci95(&ys))
                })
                .collect();
            Series {
                label: label.clone(),
                points,
            }
        })
        .collect();
    LineChart {
        title: title.to_owned(),
        x_label: axis.label().to_owned(),
        y_label: measure.label().to_owned(),
        series,
        y_range: None,
        legend: match measure {
            Measure::GreedySteps => SeriesLabelPosition::UpperRight,
            Measure::GreedyReturn => SeriesLabelPosition::LowerRight,
        },
    }
}
