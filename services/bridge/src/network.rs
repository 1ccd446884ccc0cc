//! The zenoh session of a bridge or a joining launcher, and the rules every bridged
//! service follows:
//!
//! - the learner host listens only on the endpoint the user gives (no multicast or gossip
//!   scouting, so nobody is found or announced beyond it); a rollout host connects only to
//!   the learner host's endpoint;
//! - a rollout host's episodes, the bulk of the traffic, go on a session of zenoh's
//!   low-latency transport ([`Transport::LowLatency`]): each publication is written to
//!   the TCP socket by the thread that publishes, so a sender waits while the socket is
//!   full and nothing is dropped. That transport does not fragment, so a message larger
//!   than it carries goes in pieces ([`crate::pieces`]), which [`put`] cuts and an
//!   [`Inbox`] joins — for every message, on every session, so that one rule holds;
//! - everything else (snapshots, reports, control, queries, liveliness) goes on a session
//!   of zenoh's queued transport ([`Transport::Universal`]), where every publication uses
//!   `CongestionControl::Block` and `Reliability::Reliable`: a full queue makes the sender
//!   wait, it never drops; zenoh closes a link whose queue stays full for
//!   `wait_before_close`, raised from 5 s to [`BLOCK_BEFORE_CLOSE`], so a peer stopped for
//!   a few seconds (SIGSTOP) is waited for, not cut off, and a frozen one is cut off in
//!   the end. The low-latency transport has no such limit (a blocked write waits for the
//!   socket), which is why the learner host, which sends to every host, never uses it to
//!   send;
//! - every subscriber has a FIFO handler of stated capacity (the constants below), which
//!   makes the network wait when full — zenoh's ring handler would drop;
//! - with credentials, zenoh's user/password authentication: a peer that lacks them is
//!   refused when it opens its session, before it can publish or subscribe.

use std::time::{Duration, Instant};

use zenoh::handlers::{FifoChannel, FifoChannelHandler};
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::{CongestionControl, Reliability};
use zenoh::query::{ConsolidationMode, Query};
use zenoh::sample::Sample;
use zenoh::{Config, Session, Wait};

use crate::pieces::{self, Joiner};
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

impl Endpoint {
    /// A loopback endpoint on a port nobody listens on now (for benches and tests).
    pub fn free_on_loopback() -> Result<Self, BridgeError> {
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .and_then(|listener| listener.local_addr())
            .map_err(|e| BridgeError::network("find a free port", e))?
            .port();
        Ok(Self(format!("tcp/127.0.0.1:{port}")))
    }
}

impl std::fmt::Display for Endpoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

/// Which of zenoh's transports a session asks for. A connection uses the low-latency one
/// only if both ends ask for it: the learner host's listening session does, and takes
/// each connection as its client asks.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Transport {
    /// Each publication is written to the socket by the publishing thread: no queue, no
    /// I/O thread to hand it to and wake (which was half the CPU of a rollout host's
    /// bridge, `docs/bridge.md`, "Numbers"). No fragmenting, no priorities, and a write
    /// to a peer that reads nothing waits as long as the peer does.
    LowLatency,
    /// zenoh's default: publications are batched into a queue that an I/O thread writes,
    /// large ones fragmented by zenoh, a link whose queue stays full closed after
    /// [`BLOCK_BEFORE_CLOSE`]. The bench's bare pair, a user of zenoh, uses it too: with
    /// one message per episode it is the faster of the two.
    Universal,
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

/// Open a session on `side` with `transport`, authenticated with `credentials` when given.
pub fn open(
    side: &Side,
    credentials: Option<&Credentials>,
    transport: Transport,
) -> Result<Session, BridgeError> {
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
    if transport == Transport::LowLatency {
        // zenoh refuses the low-latency transport with priorities on.
        set("transport/unicast/lowlatency", "true".into())?;
        set("transport/unicast/qos/enabled", "false".into())?;
    }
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

/// A subscriber with a FIFO queue of stated capacity, its samples as zenoh gives them.
pub type Subscription = Subscriber<FifoChannelHandler<Sample>>;

/// A subscriber whose queue holds `capacity` samples and makes the network wait beyond.
pub fn subscriber(
    session: &Session,
    key: String,
    capacity: usize,
) -> Result<Subscription, BridgeError> {
    session
        .declare_subscriber(key)
        .with(FifoChannel::new(capacity))
        .wait()
        .map_err(|e| BridgeError::network("declare a subscriber", e))
}

/// Watch the liveliness tokens under `key`: a `Put` sample for each that is there now
/// (history) or appears, a `Delete` for each that goes.
pub fn liveliness(session: &Session, key: String) -> Result<Subscription, BridgeError> {
    session
        .liveliness()
        .declare_subscriber(key)
        .history(true)
        .with(FifoChannel::new(CONTROL_QUEUE))
        .wait()
        .map_err(|e| BridgeError::network("watch liveliness", e))
}

/// The samples waiting on `subscription`, at most `limit` of them.
pub fn take_samples(subscription: &Subscription, limit: usize) -> Result<Vec<Sample>, BridgeError> {
    let mut samples = Vec::new();
    while samples.len() < limit {
        match subscription.try_recv() {
            Ok(Some(sample)) => samples.push(sample),
            Ok(None) => break,
            Err(e) => return Err(BridgeError::network("receive", e)),
        }
    }
    Ok(samples)
}

/// Send `bytes` with `send(payload, mark)`: whole and unmarked if it fits in one message,
/// else as marked pieces, in order.
fn in_pieces(
    bytes: Vec<u8>,
    mut send: impl FnMut(Vec<u8>, Option<Vec<u8>>) -> zenoh::Result<()>,
) -> zenoh::Result<()> {
    if bytes.len() <= pieces::MESSAGE_BYTES {
        return send(bytes, None);
    }
    for (piece, mark) in pieces::cut(&bytes) {
        send(piece.to_vec(), Some(mark.to_vec()))?;
    }
    Ok(())
}

/// Put `bytes` on `publisher` (waits while the network is congested), in pieces if it is
/// larger than one message may be.
pub fn put(publisher: &Publisher<'_>, bytes: Vec<u8>) -> Result<(), BridgeError> {
    in_pieces(bytes, |payload, mark| {
        publisher.put(payload).attachment(mark).wait()
    })
    .map_err(|e| BridgeError::network("publish", e))
}

/// Put `bytes` on `publisher` as one message, whatever its size (zenoh's universal
/// transport fragments it; the low-latency one cannot).
pub fn put_whole(publisher: &Publisher<'_>, bytes: Vec<u8>) -> Result<(), BridgeError> {
    publisher
        .put(bytes)
        .wait()
        .map_err(|e| BridgeError::network("publish", e))
}

/// Answer `query` with `bytes` on `key`, in pieces if it is larger than one message may be.
pub fn reply(query: &Query, key: &str, bytes: Vec<u8>) -> Result<(), BridgeError> {
    in_pieces(bytes, |payload, mark| {
        query.reply(key, payload).attachment(mark).wait()
    })
    .map_err(|e| BridgeError::network("answer a query", e))
}

/// Ask `key` (with `payload`) and wait up to `timeout` for the answers: each a whole
/// message (joined from its pieces), or the text of an error answer.
pub fn ask(
    session: &Session,
    key: &str,
    payload: Option<Vec<u8>>,
    timeout: Duration,
) -> Result<Vec<Result<Vec<u8>, String>>, BridgeError> {
    let mut get = session
        .get(key)
        .consolidation(ConsolidationMode::None)
        .timeout(timeout);
    if let Some(payload) = payload {
        get = get.payload(payload);
    }
    let replies = get
        .with(FifoChannel::new(CONTROL_QUEUE))
        .wait()
        .map_err(|e| BridgeError::network("ask", e))?;
    let mut joiner = Joiner::default();
    let mut answers = Vec::new();
    while let Ok(reply) = replies.recv() {
        match reply.into_result() {
            Ok(sample) => answers.extend(accept(&mut joiner, sample).map(|m| Ok(m.into_bytes()))),
            Err(err) => answers.push(Err(format!("{err:?}"))),
        }
    }
    Ok(answers)
}

/// A message from the network: read where it lies when zenoh holds it in one piece (a
/// batch of episodes fits in one message, so it does), else copied once — joined from
/// its pieces, or gathered from zenoh's.
pub enum Message {
    InPlace(Box<Sample>),
    Copied { key: String, bytes: Vec<u8> },
}

impl Message {
    fn of(sample: Sample) -> Self {
        if sample.payload().slices().count() == 1 {
            Self::InPlace(Box::new(sample))
        } else {
            Self::Copied {
                key: sample.key_expr().as_str().to_owned(),
                bytes: sample.payload().to_bytes().into_owned(),
            }
        }
    }

    /// The key it was published on.
    pub fn key(&self) -> &str {
        match self {
            Self::InPlace(sample) => sample.key_expr().as_str(),
            Self::Copied { key, .. } => key,
        }
    }

    pub fn bytes(&self) -> &[u8] {
        match self {
            Self::InPlace(sample) => sample.payload().slices().next().unwrap_or_default(),
            Self::Copied { bytes, .. } => bytes,
        }
    }

    /// Its bytes to keep: those joined from pieces handed over, zenoh's copied.
    pub fn into_bytes(self) -> Vec<u8> {
        match self {
            Self::InPlace(sample) => sample.payload().to_bytes().into_owned(),
            Self::Copied { bytes, .. } => bytes,
        }
    }
}

/// The message `sample` is, or completes; `None` while pieces are missing, or when it
/// does not continue the message open on its key (logged: what [`Joiner`] dropped).
fn accept(joiner: &mut Joiner, sample: Sample) -> Option<Message> {
    let Some(mark) = sample.attachment() else {
        return Some(Message::of(sample));
    };
    let key = sample.key_expr().as_str();
    match joiner.add(key, &mark.to_bytes(), &sample.payload().to_bytes()) {
        Ok(whole) => whole.map(|bytes| Message::Copied {
            key: key.to_owned(),
            bytes,
        }),
        Err(broken) => {
            eprintln!("bridge: dropped {broken}");
            None
        }
    }
}

/// A subscriber that hands on whole messages: a FIFO queue of stated capacity (of zenoh
/// messages: pieces count one each), and the messages being joined from their pieces.
pub struct Inbox {
    subscription: Subscription,
    joiner: Joiner,
}

impl Inbox {
    /// Subscribe to `key`, with a queue of `capacity` that makes the network wait beyond.
    pub fn declare(session: &Session, key: String, capacity: usize) -> Result<Self, BridgeError> {
        Ok(Self {
            subscription: subscriber(session, key, capacity)?,
            joiner: Joiner::default(),
        })
    }

    /// The messages waiting, at most `limit` of them.
    pub fn take(&mut self, limit: usize) -> Result<Vec<Message>, BridgeError> {
        let mut messages = Vec::new();
        while messages.len() < limit {
            match self.subscription.try_recv() {
                Ok(Some(sample)) => messages.extend(accept(&mut self.joiner, sample)),
                Ok(None) => break,
                Err(e) => return Err(BridgeError::network("receive", e)),
            }
        }
        Ok(messages)
    }

    /// The next message: polled for up to `spin` (yielding the core: the sender may be
    /// waiting for it), then waited for until `block` has passed.
    pub fn wait(
        &mut self,
        spin: Duration,
        block: Duration,
    ) -> Result<Option<Message>, BridgeError> {
        let start = Instant::now();
        loop {
            if let Some(message) = self.take(1)?.pop() {
                return Ok(Some(message));
            }
            if start.elapsed() >= spin {
                break;
            }
            std::thread::yield_now();
        }
        while let Some(left) = block.checked_sub(start.elapsed()) {
            match self.subscription.recv_timeout(left) {
                Ok(Some(sample)) => {
                    if let Some(message) = accept(&mut self.joiner, sample) {
                        return Ok(Some(message));
                    }
                }
                Ok(None) => break,
                Err(e) => return Err(BridgeError::network("receive", e)),
            }
        }
        Ok(None)
    }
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

    /// A router and a client on loopback with the bridge's transport.
    fn pair() -> (Session, Session) {
        let endpoint = Endpoint::free_on_loopback().unwrap();
        let router = open(&Side::Listen(endpoint.clone()), None, Transport::LowLatency).unwrap();
        let client = open(&Side::Connect(endpoint), None, Transport::LowLatency).unwrap();
        (router, client)
    }

    fn bytes(len: usize, seed: u8) -> Vec<u8> {
        (0..len).map(|i| (i % 251) as u8 ^ seed).collect()
    }

    /// Messages far larger than the low-latency transport carries (which closes a link
    /// that gets one) cross in pieces, in order with the small ones around them.
    #[test]
    fn large_messages_cross_the_low_latency_transport_in_pieces() {
        let (router, client) = pair();
        let mut inbox = Inbox::declare(&router, "gprl-test/pieces".into(), 4).unwrap();
        let outbox = publisher(&client, "gprl-test/pieces".into()).unwrap();
        let sent = [
            bytes(10, 1),
            bytes(732_325, 2),
            bytes(pieces::MESSAGE_BYTES, 3),
            bytes(pieces::MESSAGE_BYTES + 1, 4),
            bytes(5, 5),
        ];
        // A queue of 4 zenoh messages: the 23 pieces of the large one make the
        // publisher wait for the reader, so it publishes from a thread of its own.
        std::thread::scope(|scope| {
            scope.spawn(|| {
                for message in &sent {
                    put(&outbox, message.clone()).unwrap();
                }
            });
            for (i, expected) in sent.iter().enumerate() {
                let got = inbox
                    .wait(Duration::ZERO, Duration::from_secs(20))
                    .unwrap()
                    .unwrap_or_else(|| panic!("message {i} did not arrive"));
                assert_eq!(got.key(), "gprl-test/pieces");
                assert!(got.bytes() == &expected[..], "message {i} differs");
            }
        });
        assert!(inbox.take(usize::MAX).unwrap().is_empty());
    }

    /// An answer larger than one message crosses in pieces too.
    #[test]
    fn large_answers_cross_in_pieces() {
        let (router, client) = pair();
        let answer = bytes(100_000, 7);
        let queries = router
            .declare_queryable("gprl-test/ask")
            .with(FifoChannel::new(4))
            .wait()
            .unwrap();
        std::thread::scope(|scope| {
            scope.spawn(|| {
                let query = queries.recv().unwrap();
                reply(&query, "gprl-test/ask", answer.clone()).unwrap();
            });
            let answers = ask(&client, "gprl-test/ask", None, Duration::from_secs(10)).unwrap();
            assert_eq!(answers, vec![Ok(answer.clone())]);
        });
    }
}
