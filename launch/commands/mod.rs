//! One module per subcommand.

pub mod gp;
