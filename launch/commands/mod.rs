//! One module per subcommand.

pub mod gp;
pub mod presets;
pub mod replay;
pub mod run;
