//! `gprl gp`: fit the online GP to a CSV file in file order and print predictions.
//!
//! The training file has a header row and columns x1..xd,y; the test file a header and
//! x1..xd. Every training row is one `update`, in file order; the output is a header row
//! `mean,var`, then per test row the posterior mean and latent variance in the shortest
//! form that parses back to the same f64. A malformed file exits with status 2 naming
//! file, line and reason.
//!
//! With `--fit` the kernel's lengthscales and signal variance and the noise variance are
//! first fitted by maximising the log marginal likelihood of the whole training file (the
//! values on the command line are the starting point); the fitted values go to stderr as
//! one JSON line and the GP predicts with them.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::{Args, ValueEnum};
use gprl_gp::{
    fit_hyperparameters, log_marginal_likelihood, FitOptions, Kernel, Matern52, OnlineGp, Sparsity,
    SquaredExp,
};
use serde::Serialize;

use crate::exit::bad_input;

/// Novelty tolerance used when only `--budget` is given.
const DEFAULT_NOVELTY_TOL: f64 = 1e-4;

#[derive(Args, Debug)]
pub struct GpArgs {
    /// Training CSV: header row, then x1..xd,y per row; fed to the GP in file order.
    #[arg(long)]
    train: PathBuf,
    /// Test CSV: header row, then x1..xd per row.
    #[arg(long)]
    test: PathBuf,
    /// Lengthscales, one per input column (or one for all), comma-separated.
    #[arg(
        long,
        value_delimiter = ',',
        required = true,
        allow_negative_numbers = true
    )]
    lengthscales: Vec<f64>,
    /// Signal variance of the kernel.
    #[arg(long, allow_negative_numbers = true)]
    signal_var: f64,
    /// Observation noise variance.
    #[arg(long, allow_negative_numbers = true)]
    noise_var: f64,
    /// Maximum number of basis vectors (budget mode); without it and without
    /// `--novelty-tol` the GP is exact.
    #[arg(long)]
    budget: Option<usize>,
    /// Novelty tolerance of budget mode (default 1e-4 when `--budget` is given).
    #[arg(long, allow_negative_numbers = true)]
    novelty_tol: Option<f64>,
    /// Covariance function.
    #[arg(long, value_enum, default_value_t = KernelChoice::Se)]
    kernel: KernelChoice,
    /// Fit lengthscales, signal and noise variance by marginal likelihood on the training
    /// file first (the values given are the starting point); print them to stderr as JSON.
    #[arg(long)]
    fit: bool,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum KernelChoice {
    /// Squared exponential with ARD lengthscales.
    Se,
    /// Matérn 5/2 with ARD lengthscales.
    Matern52,
}

pub fn run(args: GpArgs) -> anyhow::Result<()> {
    let train = read_csv(&args.train)?;
    let test = read_csv(&args.test)?;
    let dim = train.columns - 1;
    if dim == 0 {
        return Err(bad_input(format!(
            "{}: line 1: the training file needs at least one input column and a target column",
            args.train.display()
        )));
    }
    if test.columns != dim {
        return Err(bad_input(format!(
            "{}: line 1: the test file has {} columns, the training file has {dim} inputs",
            args.test.display(),
            test.columns
        )));
    }
    let lengthscales = match args.lengthscales.len() {
        1 => vec![args.lengthscales[0]; dim],
        n if n == dim => args.lengthscales.clone(),
        n => {
            return Err(bad_input(format!(
                "--lengthscales has {n} values for {dim} input columns"
            )))
        }
    };
    let sparsity = match (args.budget, args.novelty_tol) {
        (None, None) => Sparsity::Exact,
        (budget, tol) => Sparsity::Budget {
            max_basis: budget.unwrap_or(usize::MAX),
            novelty_tol: tol.unwrap_or(DEFAULT_NOVELTY_TOL),
        },
    };
    match args.kernel {
        KernelChoice::Se => {
            let kernel = SquaredExp::new(lengthscales, args.signal_var).map_err(gp_input)?;
            fit_and_print(kernel, &args, sparsity, &train, &test)
        }
        KernelChoice::Matern52 => {
            let kernel = Matern52::new(lengthscales, args.signal_var).map_err(gp_input)?;
            fit_and_print(kernel, &args, sparsity, &train, &test)
        }
    }
}

fn gp_input(err: gprl_gp::GpError) -> anyhow::Error {
    bad_input(err.to_string())
}

/// The kernels `gprl gp` offers: ARD lengthscales and a signal variance.
trait ArdKernel: Kernel {
    fn lengthscales(&self) -> &[f64];
    fn signal_var(&self) -> f64;
}

impl ArdKernel for SquaredExp {
    fn lengthscales(&self) -> &[f64] {
        SquaredExp::lengthscales(self)
    }
    fn signal_var(&self) -> f64 {
        SquaredExp::signal_var(self)
    }
}

impl ArdKernel for Matern52 {
    fn lengthscales(&self) -> &[f64] {
        Matern52::lengthscales(self)
    }
    fn signal_var(&self) -> f64 {
        Matern52::signal_var(self)
    }
}

/// The line `--fit` prints to stderr.
#[derive(Serialize)]
struct FittedLine<'a> {
    lengthscales: &'a [f64],
    signal_var: f64,
    noise_var: f64,
    log_marginal_likelihood: f64,
}

/// Maximise the log marginal likelihood of the training rows from `kernel` and
/// `noise_var`; print the result to stderr and return it. Never worse than the start:
/// if the optimiser ends below it (it works inside box bounds), the start is kept.
fn fit<K: ArdKernel>(
    kernel: K,
    noise_var: f64,
    train: &Table,
    path: &Path,
) -> anyhow::Result<(K, f64)> {
    let inputs = train.columns - 1;
    let mut xs = Vec::with_capacity(train.lines.len() * inputs);
    let mut ys = Vec::with_capacity(train.lines.len());
    for row in train.rows.chunks_exact(train.columns) {
        xs.extend_from_slice(&row[..inputs]);
        ys.push(row[inputs]);
    }
    let cannot_fit = |err: gprl_gp::GpError| {
        bad_input(format!(
            "{}: cannot fit hyperparameters: {err}",
            path.display()
        ))
    };
    let start = log_marginal_likelihood(&kernel, noise_var, &xs, &ys).map_err(cannot_fit)?;
    let fitted = fit_hyperparameters(&kernel, noise_var, &xs, &ys, &FitOptions::default())
        .map_err(cannot_fit)?;
    let (kernel, noise_var, lml) = if fitted.log_likelihood >= start.value {
        (fitted.kernel, fitted.noise_var, fitted.log_likelihood)
    } else {
        (kernel, noise_var, start.value)
    };
    let line = FittedLine {
        lengthscales: kernel.lengthscales(),
        signal_var: kernel.signal_var(),
        noise_var,
        log_marginal_likelihood: lml,
    };
    eprintln!("{}", serde_json::to_string(&line)?);
    Ok((kernel, noise_var))
}

fn fit_and_print<K: ArdKernel>(
    kernel: K,
    args: &GpArgs,
    sparsity: Sparsity,
    train: &Table,
    test: &Table,
) -> anyhow::Result<()> {
    let (kernel, noise_var) = if args.fit {
        fit(kernel, args.noise_var, train, &args.train)?
    } else {
        (kernel, args.noise_var)
    };
    let mut gp = OnlineGp::try_new(kernel, noise_var, sparsity).map_err(gp_input)?;
    for (row, line) in train.rows.chunks_exact(train.columns).zip(&train.lines) {
        let (x, y) = row.split_at(train.columns - 1);
        gp.update(x, y[0])
            .map_err(|err| bad_input(format!("{}: line {line}: {err}", args.train.display())))?;
    }
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    writeln!(out, "mean,var").context("writing predictions")?;
    for (x, line) in test.rows.chunks_exact(test.columns).zip(&test.lines) {
        let p = gp
            .try_predict(x)
            .map_err(|err| bad_input(format!("{}: line {line}: {err}", args.test.display())))?;
        // `{:?}` prints the shortest decimal that parses back to the same f64.
        writeln!(out, "{:?},{:?}", p.mean, p.var).context("writing predictions")?;
    }
    out.flush().context("writing predictions")?;
    Ok(())
}

/// A parsed CSV: `columns` values per row, row-major, and each row's line number.
struct Table {
    columns: usize,
    rows: Vec<f64>,
    lines: Vec<usize>,
}

/// Read a CSV with a header row and finite numbers in every field. Blank lines are
/// skipped; anything else malformed is bad input naming the file and line.
fn read_csv(path: &Path) -> anyhow::Result<Table> {
    let text = std::fs::read_to_string(path)
        .map_err(|err| bad_input(format!("{}: cannot read: {err}", path.display())))?;
    let fail = |line: usize, reason: String| {
        bad_input(format!("{}: line {line}: {reason}", path.display()))
    };
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty());
    let Some((header_line, header)) = lines.next() else {
        return Err(bad_input(format!("{}: the file is empty", path.display())));
    };
    let columns = header.split(',').count();
    if header.split(',').any(|name| name.trim().is_empty()) {
        return Err(fail(
            header_line,
            "the header has an empty column name".into(),
        ));
    }
    let mut table = Table {
        columns,
        rows: Vec::new(),
        lines: Vec::new(),
    };
    for (line, content) in lines {
        let fields: Vec<&str> = content.split(',').map(str::trim).collect();
        if fields.len() != columns {
            return Err(fail(
                line,
                format!(
                    "expected {columns} fields as in the header, found {}",
                    fields.len()
                ),
            ));
        }
        for (column, field) in fields.iter().enumerate() {
            let value: f64 = field.parse().map_err(|_| {
                fail(
                    line,
                    format!("column {}: {field:?} is not a number", column + 1),
                )
            })?;
            if !value.is_finite() {
                return Err(fail(
                    line,
                    format!("column {}: {field:?} is not finite", column + 1),
                ));
            }
            table.rows.push(value);
        }
        table.lines.push(line);
    }
    if table.lines.is_empty() {
        return Err(fail(header_line, "no data rows after the header".into()));
    }
    Ok(table)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Training files mutated from a real one (`crate::fuzz_text`): fitted, or refused
    /// with one line that blames the file. Never a panic.
    #[test]
    fn mutated_training_files_fit_or_are_refused_in_one_line() {
        use crate::fuzz_text::{assert_refused_in_one_line, mutations};
        let dir = tempfile::tempdir().expect("temp dir");
        let mut seed = String::from("x1,x2,y\n");
        for i in 0..12 {
            let x = [f64::from(i) * 0.3 - 1.5, (f64::from(i) * 0.7).sin()];
            seed.push_str(&format!("{:?},{:?},{:?}\n", x[0], x[1], x[0] * x[1]));
        }
        let test = dir.path().join("test.csv");
        std::fs::write(&test, "x1,x2\n0.1,0.2\n-1.5,0.7\n").expect("write");
        let (mut fitted, mut refused) = (0, 0);
        for (case, bytes) in mutations(&seed, 300, 7).into_iter().enumerate() {
            let train = dir.path().join(format!("train-{case}.csv"));
            std::fs::write(&train, &bytes).expect("write");
            let args = GpArgs {
                train,
                test: test.clone(),
                lengthscales: vec![0.7],
                signal_var: 1.0,
                noise_var: 0.01,
                budget: Some(8),
                novelty_tol: None,
                kernel: KernelChoice::Se,
                fit: case % 10 == 0,
            };
            match run(args) {
                Ok(()) => fitted += 1,
                Err(err) => {
                    refused += 1;
                    assert_refused_in_one_line(&err, &bytes);
                }
            }
        }
        eprintln!("gp: {fitted} fitted, {refused} refused");
        assert!(fitted > 0 && refused > 0);
    }
}
