//! Exit codes: 0 on success, 2 on bad input (one line on stderr), 1 on any other failure.

use std::fmt;

use gprl_wire::checkpoint::CheckpointError;
use gprl_wire::WireError;

/// An error caused by the user's input (arguments, files, configuration): exit status 2.
#[derive(Debug)]
pub struct BadInput(pub String);

impl fmt::Display for BadInput {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for BadInput {}

/// Shorthand for returning a [`BadInput`] error from a command.
pub fn bad_input(reason: impl Into<String>) -> anyhow::Error {
    anyhow::Error::new(BadInput(reason.into()))
}

/// Whether `cause` blames the user's input: a [`BadInput`], a checkpoint file that was
/// read and refused (truncated, corrupted, not a checkpoint, another format version), or a
/// configuration too big for this host's `/dev/shm`. A checkpoint that could not be
/// written or read (I/O) is a failure of the run, not input.
fn is_bad_input(cause: &(dyn std::error::Error + 'static)) -> bool {
    cause.is::<BadInput>()
        || cause
            .downcast_ref::<WireError>()
            .is_some_and(|err| matches!(err, WireError::SharedMemoryTooSmall { .. }))
        || cause.downcast_ref::<CheckpointError>().is_some_and(|err| {
            !matches!(
                err,
                CheckpointError::Io { .. } | CheckpointError::Encode { .. }
            )
        })
}

/// Print the error and exit with the status its kind calls for.
pub fn exit_with(result: anyhow::Result<()>) -> ! {
    match result {
        Ok(()) => std::process::exit(0),
        Err(err) => {
            let status = if err.chain().any(is_bad_input) { 2 } else { 1 };
            // One line: the whole cause chain joined, as `anyhow`'s alternate form prints it.
            eprintln!("error: {err:#}");
            std::process::exit(status)
        }
    }
}
