//! `gprl report`: run (or reuse) every experiment behind the README's result tables and
//! write `OUT/README.md` with its figures; with `--readme FILE` (repeatable: the project
//! README and the docs pages that quote the report), rewrite those files' report blocks
//! with the new numbers.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;

use crate::exit::bad_input;
use crate::report::{self, runs, Places, Scale};

#[derive(Args)]
pub struct ReportArgs {
    /// Seeds per configuration (default 10; 2 with --quick).
    #[arg(long)]
    pub seeds: Option<u64>,
    /// Short runs that make every figure and table quickly (not the paper's settings).
    #[arg(long)]
    pub quick: bool,
    /// Where the page (README.md) and its figures go.
    #[arg(long, default_value = "report")]
    pub out: PathBuf,
    /// Root of the run directories (reused when complete).
    #[arg(long, default_value = "runs/report")]
    pub runs: PathBuf,
    /// Runs at a time (default: the number of cores).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Rewrite the `<!-- report:NAME -->` blocks of this Markdown file with the report's
    /// (repeat for several files).
    #[arg(long)]
    pub readme: Vec<PathBuf>,
}

pub fn run(args: ReportArgs) -> Result<()> {
    let seeds = args.seeds.unwrap_or(if args.quick { 2 } else { 10 });
    if seeds == 0 {
        return Err(bad_input("--seeds: at least 1"));
    }
    if args.jobs == Some(0) {
        return Err(bad_input("--jobs: at least 1"));
    }
    let scale = Scale {
        seeds,
        quick: args.quick,
    };
    let places = Places {
        runs: args.runs.clone(),
        out: args.out.clone(),
    };
    let page = report::build(&places, scale, args.jobs.unwrap_or_else(runs::default_jobs))?;
    for readme in &args.readme {
        let text = std::fs::read_to_string(readme)
            .with_context(|| format!("read {}", readme.display()))?;
        let updated = report::update_blocks(&text, &page)?;
        std::fs::write(readme, updated).with_context(|| format!("write {}", readme.display()))?;
        println!("{}: report blocks rewritten", readme.display());
    }
    println!("report -> {}/README.md", args.out.display());
    Ok(())
}
