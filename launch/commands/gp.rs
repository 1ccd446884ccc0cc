//! `gprl gp`: fit the online GP to a CSV file in file order and print predictions.

use clap::Args;

#[derive(Args)]
pub struct GpArgs {}

pub fn run(_args: GpArgs) -> anyhow::Result<()> {
    anyhow::bail!("not implemented yet")
}
