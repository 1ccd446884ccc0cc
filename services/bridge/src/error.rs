use gprl_wire::WireError;

/// What goes wrong in a bridge.
#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    #[error("{action}: {detail}")]
    Network {
        action: &'static str,
        detail: String,
    },
    #[error("a malformed {what}: {detail}")]
    Malformed { what: &'static str, detail: String },
    #[error("bad endpoint {0:?}: expected tcp/HOST:PORT")]
    BadEndpoint(String),
    #[error("the learner host refused this host: {0}")]
    Refused(String),
    #[error("no learner host answered at {0} (is `gprl run … --listen` running there?)")]
    NoAnswer(String),
    #[error(
        "host {host} left before the run's end with workers {workers:?}: a --deterministic \
         run's schedule binds episodes to them that no other worker may make, so the run \
         cannot go on"
    )]
    ScheduleBroken { host: u32, workers: Vec<u32> },
    #[error(transparent)]
    Wire(#[from] WireError),
    #[error("{action}: {source}")]
    Io {
        action: String,
        source: std::io::Error,
    },
}

impl BridgeError {
    /// A zenoh error, with what was being done.
    pub fn network(action: &'static str, error: impl std::fmt::Display) -> Self {
        Self::Network {
            action,
            detail: error.to_string(),
        }
    }
}
