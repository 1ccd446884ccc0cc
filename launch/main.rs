//! The `gprl` binary: command line, launcher and supervisor of the services.
fn main() {}
