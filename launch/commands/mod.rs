//! One module per subcommand.

pub mod gp;
pub mod replay;
