//! One module per subcommand.

pub mod bench;
#[cfg(feature = "bridge")]
pub mod bridge;
#[cfg(feature = "bridge")]
pub mod bridge_bench;
pub mod evaluate_pd;
pub mod gp;
pub mod join;
pub mod learner;
pub mod plot;
pub mod presets;
pub mod replay;
pub mod report;
pub mod run;
pub mod scaling;
pub mod sim;
pub mod sweep;
pub mod value_map;
pub mod worker;
