//! The zenoh session of a bridge or a joining launcher, and the rules every bridged
//! service follows:
//!
//! - the learner host listens only on the endpoint the user gives (no multicast or gossip
//!   scouting, so nobody is found or announced beyond it); a rollout host connects only to
//!   the learner host's endpoint;
//! - every publication uses `CongestionControl::Block` and `Reliability::Reliable`: a full
//!   queue makes the sender wait, it never drops. zenoh closes a link whose queue stays
//!   full for `wait_before_close`; it is raised from 5 s to [`BLOCK_BEFORE_CLOSE`], so a
//!   peer stopped for a few seconds (SIGSTOP) is waited for, not cut off;
//! - every subscriber has a FIFO handler of stated capacity (the constants below), which
//!   makes the network wait when full — zenoh's ring handler would drop;
//! - with credentials, zenoh's user/password authentication: a peer that lacks them is
//!   refused when it opens its session, before it can publish or subscribe.

use std::time::Duration;

use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::{CongestionControl, Reliability};
use zenoh::sample::Sample;
use zenoh::{Config, Session, Wait};

use crate::BridgeError;

/// Messages of episodes a learner host's bridge holds from the network before it makes
/// the senders wait — each a batch of at most [`crate::codec::BATCH_BYTES`], or one
/// larger episode — and episodes it holds checked, to hand to the learner (an episode of
/// 200 mountain-car steps is 6.5 KB; 1 000-step ones 32 KB).
pub const EPISODE_QUEUE: usize = 256;
/// Snapshots a rollout host's bridge holds (it forwards only the newest).
pub const SNAPSHOT_QUEUE: usize = 4;
/// Host reports, join requests and control messages held.
pub const CONTROL_QUEUE: usize = 64;
/// How long a blocked publication waits for room before zenoh gives the link up.
pub const BLOCK_BEFORE_CLOSE: Duration = Duration::from_secs(60);
/// How long a silent peer lasts before zenoh declares it gone (its liveliness token goes).
/// A peer that dies is noticed at once (the kernel closes its TCP connection); the lease
/// is for one that falls silent — a lost network, or a process stopped (SIGSTOP), which
/// must survive a pause of 5 s (`tests/bridge.rs`). zenoh's own default.
pub const LEASE: Duration = Duration::from_secs(10);

/// How soon a rollout host's session tries its learner host again after losing it (and
/// at most how long it waits between tries): the launcher replaces a learner-host bridge
/// that died at once, and the hosts must find the replacement within
/// `joining::LEARNER_RETURN`. zenoh's default starts at 1 s and grows to 4 s.
pub const RECONNECT_EVERY: Duration = Duration::from_millis(100);

/// Bytes of receive buffers a link keeps for reuse: 64 batches of zenoh's largest size
/// (64 KiB). A received message lies in its batch's buffer until the last sample of the
/// batch is dropped; with zenoh's default (one batch) every batch that arrives while a
/// queued sample holds the previous one is a fresh zeroed allocation, which was the
/// learner host's bridge's largest cost while its episode queue was full.
pub const RX_BUFFERS: usize = 64 * 65_535;

/// A TCP endpoint, `tcp/HOST:PORT`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Endpoint(String);

impl std::str::FromStr for Endpoint {
    type Err = BridgeError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad = || BridgeError::BadEndpoint(s.to_owned());
        let address = s.strip_prefix("tcp/").ok_or_else(bad)?;
        let (host, port) = address.rsplit_once(':').ok_or_else(bad)?;
        if host.is_empty() || port.parse::<u16>().is_err() || s.contains(['"', '\\', ' ']) {
            return Err(bad());
        }
        Ok(Self(s.to_owned()))
    }
}

impl std::fmt::Display for Endpoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

/// A user and password both hosts know (zenoh's `usrpwd` authentication).
#[derive(Clone, Debug)]
pub struct Credentials {
    pub user: String,
    pub password: String,
    /// The learner host's `user:password` file (one pair a line), whom it lets in.
    pub dictionary: Option<std::path::PathBuf>,
}

/// Which end of the bridge a session is.
#[derive(Clone, Debug)]
pub enum Side {
    /// The learner host: a zenoh router that listens on this endpoint only.
    Listen(Endpoint),
    /// A rollout host: a zenoh client of the learner host's router.
    Connect(Endpoint),
}

/// Open a session on `side`, authenticated with `credentials` when given.
pub fn open(side: &Side, credentials: Option<&Credentials>) -> Result<Session, BridgeError> {
    let mut config = Config::default();
    let mut set = |key: &str, value: String| {
        config
            .insert_json5(key, &value)
            .map_err(|e| BridgeError::network("configure the zenoh session", e))
    };
    match side {
        Side::Listen(endpoint) => {
            set("mode", "\"router\"".into())?;
            set("listen/endpoints", format!("[\"{endpoint}\"]"))?;
            set("connect/endpoints", "[]".into())?;
        }
        Side::Connect(endpoint) => {
            set("mode", "\"client\"".into())?;
            set("connect/endpoints", format!("[\"{endpoint}\"]"))?;
            set("listen/endpoints", "[]".into())?;
            let every = RECONNECT_EVERY.as_millis();
            set(
                "connect/retry",
                format!(
                    "{{ period_init_ms: {every}, period_max_ms: {every}, period_increase_factor: 1 }}"
                ),
            )?;
        }
    }
    set("scouting/multicast/enabled", "false".into())?;
    set("scouting/gossip/enabled", "false".into())?;
    set(
        "transport/link/tx/queue/congestion_control/block/wait_before_close",
        BLOCK_BEFORE_CLOSE.as_micros().to_string(),
    )?;
    set("transport/link/tx/lease", LEASE.as_millis().to_string())?;
    set("transport/link/rx/buffer_size", RX_BUFFERS.to_string())?;
    if let Some(credentials) = credentials {
        set(
            "transport/auth/usrpwd/user",
            serde_json::Value::from(credentials.user.as_str()).to_string(),
        )?;
        set(
            "transport/auth/usrpwd/password",
            serde_json::Value::from(credentials.password.as_str()).to_string(),
        )?;
        if let Some(dictionary) = &credentials.dictionary {
            set(
                "transport/auth/usrpwd/dictionary_file",
                serde_json::Value::from(dictionary.to_string_lossy()).to_string(),
            )?;
        }
    }
    zenoh::open(config)
        .wait()
        .map_err(|e| BridgeError::network("open the zenoh session", e))
}

/// A publisher that waits when the network is congested and is never dropped.
pub fn publisher(session: &Session, key: String) -> Result<Publisher<'static>, BridgeError> {
    session
        .declare_publisher(key)
        .congestion_control(CongestionControl::Block)
        .reliability(Reliability::Reliable)
        .wait()
        .map_err(|e| BridgeError::network("declare a publisher", e))
}

/// A subscriber with a FIFO queue of stated capacity.
pub type Inbox = Subscriber<FifoChannelHandler<Sample>>;

/// A subscriber whose queue holds `capacity` samples and makes the network wait beyond.
pub fn subscriber(session: &Session, key: String, capacity: usize) -> Result<Inbox, BridgeError> {
    session
        .declare_subscriber(key)
        .with(zenoh::handlers::FifoChannel::new(capacity))
        .wait()
        .map_err(|e| BridgeError::network("declare a subscriber", e))
}

/// Watch the liveliness tokens under `key`: a `Put` sample for each that is there now
/// (history) or appears, a `Delete` for each that goes.
pub fn liveliness(session: &Session, key: String) -> Result<Inbox, BridgeError> {
    session
        .liveliness()
        .declare_subscriber(key)
        .history(true)
        .with(zenoh::handlers::FifoChannel::new(CONTROL_QUEUE))
        .wait()
        .map_err(|e| BridgeError::network("watch liveliness", e))
}

/// Put `bytes` on `publisher` (waits while the network is congested).
pub fn put(publisher: &Publisher<'_>, bytes: Vec<u8>) -> Result<(), BridgeError> {
    publisher
        .put(bytes)
        .wait()
        .map_err(|e| BridgeError::network("publish", e))
}

/// The samples waiting on `subscriber`, at most `limit` of them.
pub fn take(subscriber: &Inbox, limit: usize) -> Result<Vec<Sample>, BridgeError> {
    let mut samples = Vec::new();
    while samples.len() < limit {
        match subscriber.try_recv() {
            Ok(Some(sample)) => samples.push(sample),
            Ok(None) => break,
            Err(e) => return Err(BridgeError::network("receive", e)),
        }
    }
    Ok(samples)
}

/// The next sample on `subscriber`: polled for up to `spin` (yielding the core: the
/// sender may be waiting for it), then waited for until `block` has passed.
pub fn wait(
    subscriber: &Inbox,
    spin: Duration,
    block: Duration,
) -> Result<Option<Sample>, BridgeError> {
    let start = std::time::Instant::now();
    while start.elapsed() < spin {
        match subscriber.try_recv() {
            Ok(Some(sample)) => return Ok(Some(sample)),
            Ok(None) => std::thread::yield_now(),
            Err(e) => return Err(BridgeError::network("receive", e)),
        }
    }
    subscriber
        .recv_timeout(block)
        .map_err(|e| BridgeError::network("receive", e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoints_are_tcp_host_port() {
        assert!("tcp/127.0.0.1:7447".parse::<Endpoint>().is_ok());
        assert!("tcp/[::1]:7447".parse::<Endpoint>().is_ok());
        for bad in [
            "udp/1.2.3.4:1",
            "tcp/host",
            "tcp/:80",
            "tcp/h:99999",
            "tcp/h:1\"]",
        ] {
            assert!(bad.parse::<Endpoint>().is_err(), "{bad}");
        }
    }
}
