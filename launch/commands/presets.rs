//! `gprl presets`: list the presets with their one-line descriptions.

use anyhow::Result;

use crate::config::{preset_summary, PRESETS};

pub fn run() -> Result<()> {
    let width = PRESETS
        .iter()
        .map(|(name, _)| name.len())
        .max()
        .unwrap_or(0);
    for (name, text) in PRESETS {
        println!("{name:width$}  {}", preset_summary(text));
    }
    Ok(())
}
