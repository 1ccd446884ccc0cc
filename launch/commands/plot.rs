//! `gprl plot RUN_DIR…`: learning curves of any runs — grouped by preset and
//! configuration (runs that differ only in their seed form one line, the mean over them
//! with a 95 % band), the greedy evaluation against training episodes and against
//! environment steps. Each group is labelled by the keys in which it differs from the
//! others.

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Args, ValueEnum};
use toml::{Table, Value};

use crate::exit::bad_input;
use crate::report::curves::{self, Axis, Measure};
use crate::report::data::Run;
use crate::report::figures::write_line_charts;

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum Shown {
    /// Steps for mountain cars, return otherwise.
    Auto,
    Steps,
    Return,
}

#[derive(Args)]
pub struct PlotArgs {
    /// Run directories (each with config.toml, metrics.csv and summary.json).
    #[arg(required = true)]
    pub runs: Vec<PathBuf>,
    /// The PNG to write.
    #[arg(long, default_value = "curves.png")]
    pub out: PathBuf,
    /// What the curves show of each greedy evaluation.
    #[arg(long, value_enum, default_value_t = Shown::Auto)]
    pub show: Shown,
}

pub fn run(args: PlotArgs) -> Result<()> {
    let mut runs = Vec::new();
    for dir in &args.runs {
        if !dir.join("summary.json").is_file() {
            return Err(bad_input(format!(
                "{}: not a finished run directory (no summary.json)",
                dir.display()
            )));
        }
        runs.push(Run::load(dir).with_context(|| format!("read the run {}", dir.display()))?);
    }
    let groups = group(runs);
    let measure = match args.show {
        Shown::Steps => Measure::GreedySteps,
        Shown::Return => Measure::GreedyReturn,
        Shown::Auto
            if groups
                .iter()
                .all(|(_, runs)| runs[0].summary.env.starts_with("mountain-car")) =>
        {
            Measure::GreedySteps
        }
        Shown::Auto => Measure::GreedyReturn,
    };
    if groups.iter().all(|(_, runs)| {
        runs.iter()
            .all(|r| r.rows.iter().all(|row| row.eval.is_none()))
    }) {
        return Err(bad_input(
            "the runs have no greedy evaluations to draw (set evaluation.every)",
        ));
    }
    // The environment in the title when all runs share one (the axes carry the units).
    let env = match groups.first() {
        Some((_, runs))
            if groups
                .iter()
                .all(|(_, r)| r[0].summary.env == runs[0].summary.env) =>
        {
            format!("{}: ", runs[0].summary.env)
        }
        _ => String::new(),
    };
    let charts = [Axis::Episodes, Axis::EnvSteps].map(|axis| {
        curves::chart(
            &format!("{env}{} vs {}", measure.short(), axis.short()),
            &groups,
            axis,
            measure,
        )
    });
    write_line_charts(&args.out, &charts, (1600, 640))?;
    for (label, runs) in &groups {
        println!("{label}: {} run(s)", runs.len());
    }
    println!("curves -> {}", args.out.display());
    Ok(())
}

/// Runs grouped by their configuration without the seed, each group labelled by its
/// preset and the keys that tell it from the other groups.
fn group(runs: Vec<Run>) -> Vec<(String, Vec<Run>)> {
    let mut groups: Vec<(Table, Vec<Run>)> = Vec::new();
    for run in runs {
        let configuration = run.configuration();
        match groups.iter_mut().find(|(c, _)| *c == configuration) {
            Some((_, members)) => members.push(run),
            None => groups.push((configuration, vec![run])),
        }
    }
    let flat: Vec<BTreeMap<String, String>> = groups.iter().map(|(c, _)| flatten(c)).collect();
    let differing: Vec<&String> = flat
        .first()
        .map(|first| {
            let keys: std::collections::BTreeSet<&String> =
                flat.iter().flat_map(|f| f.keys()).collect();
            keys.into_iter()
                .filter(|key| flat.iter().any(|f| f.get(*key) != first.get(*key)))
                .filter(|key| key.as_str() != "run.algorithm" && key.as_str() != "run.env")
                .collect()
        })
        .unwrap_or_default();
    groups
        .into_iter()
        .zip(&flat)
        .map(|((_, runs), keys)| {
            let summary = &runs[0].summary;
            let mut label = format!("{} ({}/{})", summary.preset, summary.env, summary.algorithm);
            let parts: Vec<String> = differing
                .iter()
                .filter_map(|key| keys.get(*key).map(|v| format!("{key}={v}")))
                .collect();
            if !parts.is_empty() {
                label += &format!(" {}", parts.join(" "));
            }
            if runs.len() > 1 {
                label += &format!(", {} seeds", runs.len());
            }
            (label, runs)
        })
        .collect()
}

/// `table.key` → value text of every leaf.
fn flatten(table: &Table) -> BTreeMap<String, String> {
    fn walk(prefix: &str, table: &Table, out: &mut BTreeMap<String, String>) {
        for (key, value) in table {
            let name = if prefix.is_empty() {
                key.clone()
            } else {
                format!("{prefix}.{key}")
            };
            match value {
                Value::Table(inner) => walk(&name, inner, out),
                Value::String(text) => {
                    out.insert(name, text.clone());
                }
                other => {
                    out.insert(name, other.to_string());
                }
            }
        }
    }
    let mut out = BTreeMap::new();
    walk("", table, &mut out);
    out
}
