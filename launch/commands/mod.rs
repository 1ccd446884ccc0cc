//! One module per subcommand.

pub mod gp;
pub mod presets;
pub mod run;
