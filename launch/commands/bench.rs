//! `gprl bench ipc`: the user's command for the IPC benchmark. The benchmark is its own
//! program, `gprl-bench` (`launch/bench/`, built beside `gprl`), with its own helper
//! processes and message types; this command starts it against this `gprl`.
//! `gprl bench bridge` (a gprl built with the bridge) is in `bridge_bench`.

use std::process::Command;

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};

#[derive(Args)]
pub struct BenchArgs {
    #[command(subcommand)]
    pub what: BenchWhat,
}

#[derive(Subcommand)]
pub enum BenchWhat {
    /// Measure the IPC system against the physical limits of this machine (`gprl bench
    /// ipc --help` lists the options of `gprl-bench ipc`).
    Ipc {
        /// Passed on to `gprl-bench ipc`.
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<String>,
    },
    /// Episodes across the bridge between hosts against a bare zenoh pair, in one run
    /// (a gprl built with `--features bridge`; docs/bridge.md).
    Bridge(BridgeBenchArgs),
}

#[derive(Args, Debug)]
#[cfg_attr(not(feature = "bridge"), allow(dead_code))] // read by the bridge's bench only
pub struct BridgeBenchArgs {
    /// Episodes per throughput round (at ~100 000 a second, the default's round lasts
    /// ~2 s: long enough for the CPU clock's 10 ms ticks, and past the first moments of
    /// TCP and the schedulers, which a round of 5 000 was mostly made of).
    #[arg(long, default_value_t = 200_000)]
    pub episodes: usize,
    /// Steps of each episode (mountain car: 2 state values, 1 action, 1 reward a step).
    #[arg(long, default_value_t = 200)]
    pub steps: usize,
    /// Episodes (and bare messages, and round trips) timed one at a time per round.
    #[arg(long, default_value_t = 1000)]
    pub samples: usize,
    /// Rounds, each of bridge then bare.
    #[arg(long, default_value_t = 3)]
    pub rounds: usize,
}

pub fn run(args: BenchArgs) -> Result<()> {
    match args.what {
        BenchWhat::Ipc { args } => ipc(&args),
        BenchWhat::Bridge(args) => bridge(args),
    }
}

#[cfg(feature = "bridge")]
fn bridge(args: BridgeBenchArgs) -> Result<()> {
    super::bridge_bench::run(&args)
}

#[cfg(not(feature = "bridge"))]
fn bridge(_args: BridgeBenchArgs) -> Result<()> {
    Err(crate::exit::bad_input(
        "gprl bench bridge needs a gprl built with the bridge: cargo build --release --features bridge",
    ))
}

fn ipc(args: &[String]) -> Result<()> {
    let gprl = std::env::current_exe().context("find the gprl executable")?;
    let bench = gprl.with_file_name("gprl-bench");
    if !bench.exists() {
        bail!(
            "{} is missing: `cargo build --release` builds it beside gprl",
            bench.display()
        );
    }
    let status = Command::new(&bench)
        .arg("ipc")
        .arg("--gprl")
        .arg(&gprl)
        .args(args)
        .status()
        .with_context(|| format!("run {}", bench.display()))?;
    if !status.success() {
        bail!("gprl-bench failed ({status})");
    }
    Ok(())
}
