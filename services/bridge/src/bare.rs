//! zenoh on its own, for `gprl bench bridge`: two sessions on loopback — a router that
//! listens and a client that connects, with the bridge's settings ([`crate::network`])
//! but zenoh's default, queued transport ([`Transport::Universal`], the faster of the two
//! for one message per episode) — moving messages of the bridge's sizes, each one zenoh
//! message, so that the bridge's figures stand beside what zenoh alone does with the same
//! bytes in the same run.
//!
//! Two pairs: [`BarePair`] has both sessions in one process; [`AcrossProcesses`] has the
//! router in this process and the client in another ([`serve_orders`], the far end),
//! which is what the bridge's zenoh part is — the learner host's bridge a router that
//! receives, a rollout host's a client that publishes, each a process of its own.

use std::time::{Duration, Instant};

use gprl_wire::RunId;
use zenoh::{Session, Wait};

use crate::network::{self, put_whole, Endpoint, Side, Subscription, Transport};
use crate::network::{CONTROL_QUEUE, EPISODE_QUEUE};
use crate::BridgeError;

/// How long a measurement waits for one message before it calls zenoh stuck.
const PATIENCE: Duration = Duration::from_secs(30);

/// A router and a client session on one endpoint.
pub struct BarePair {
    router: Session,
    client: Session,
}

impl BarePair {
    /// Open the pair: the router listens on `endpoint` (loopback), the client connects.
    pub fn open(endpoint: &Endpoint) -> Result<Self, BridgeError> {
        let router = network::open(&Side::Listen(endpoint.clone()), None, Transport::Universal)?;
        let client = network::open(&Side::Connect(endpoint.clone()), None, Transport::Universal)?;
        Ok(Self { router, client })
    }

    /// Move `count` messages of `bytes` bytes from the client to the router as fast as the
    /// blocking publisher allows; the time from the first put to the last arrival.
    pub fn throughput(&self, bytes: usize, count: usize) -> Result<Duration, BridgeError> {
        let key = "gprl-bench/bare/throughput";
        let inbox = network::subscriber(&self.router, key.into(), EPISODE_QUEUE)?;
        let outbox = network::publisher(&self.client, key.into())?;
        warm_up(|| put_whole(&outbox, message(0, bytes)), &inbox)?;
        let start = Instant::now();
        std::thread::scope(|scope| {
            let sender = scope.spawn(|| -> Result<(), BridgeError> {
                for i in 0..count {
                    put_whole(&outbox, message(i as u64, bytes))?;
                }
                Ok(())
            });
            for _ in 0..count {
                receive(&inbox)?;
            }
            sender
                .join()
                .map_err(|_| BridgeError::network("publish", "the sender thread panicked"))?
        })?;
        Ok(start.elapsed())
    }

    /// `count` messages of `bytes` bytes one at a time, each timed from its put by the
    /// client to its arrival at the router.
    pub fn one_way(&self, bytes: usize, count: usize) -> Result<Vec<Duration>, BridgeError> {
        let key = "gprl-bench/bare/one-way";
        let inbox = network::subscriber(&self.router, key.into(), EPISODE_QUEUE)?;
        let outbox = network::publisher(&self.client, key.into())?;
        warm_up(|| put_whole(&outbox, message(0, bytes)), &inbox)?;
        (0..count)
            .map(|i| {
                let start = Instant::now();
                put_whole(&outbox, message(i as u64, bytes))?;
                receive(&inbox)?;
                Ok(start.elapsed())
            })
            .collect()
    }

    /// `count` round trips: a message of `bytes` bytes from the client, echoed by the
    /// router, timed until the echo is back.
    pub fn round_trips(&self, bytes: usize, count: usize) -> Result<Vec<Duration>, BridgeError> {
        let (ping, pong) = ("gprl-bench/bare/ping", "gprl-bench/bare/pong");
        let pings = network::subscriber(&self.router, ping.into(), EPISODE_QUEUE)?;
        let echoes = network::publisher(&self.router, pong.into())?;
        let pongs = network::subscriber(&self.client, pong.into(), EPISODE_QUEUE)?;
        let outbox = network::publisher(&self.client, ping.into())?;
        std::thread::scope(|scope| {
            let echo = scope.spawn(|| -> Result<(), BridgeError> {
                // The warm-up's messages, then the measured ones: every one goes back.
                loop {
                    let sample = receive(&pings)?;
                    let payload = sample.payload().to_bytes().into_owned();
                    let last = payload.first() == Some(&LAST);
                    put_whole(&echoes, payload)?;
                    if last {
                        return Ok(());
                    }
                }
            });
            let measured = (|| {
                warm_up(|| put_whole(&outbox, message(0, bytes)), &pongs)?;
                (0..count)
                    .map(|i| {
                        let start = Instant::now();
                        put_whole(&outbox, message(i as u64, bytes))?;
                        receive(&pongs)?;
                        Ok(start.elapsed())
                    })
                    .collect::<Result<Vec<_>, BridgeError>>()
            })();
            // Whatever happened, release the echo thread.
            let mut last = message(0, bytes.max(1));
            last[0] = LAST;
            put_whole(&outbox, last)?;
            echo.join()
                .map_err(|_| BridgeError::network("echo", "the echo thread panicked"))??;
            measured
        })
    }
}

/// The router of a pair whose client is another process, the far end ([`serve_orders`]):
/// this end orders bursts of messages and receives them.
pub struct AcrossProcesses {
    _router: Session,
    inbox: Subscription,
    orders: zenoh::pubsub::Publisher<'static>,
}

/// The key the far end of bench `run` takes its orders on.
fn orders_key(run: RunId) -> String {
    format!("gprl-bench/{run}/orders")
}

/// The key the far end of bench `run` publishes its bursts on.
fn burst_key(run: RunId) -> String {
    format!("gprl-bench/{run}/burst")
}

/// An order to the far end: `count` messages of `bytes` bytes; a count of 0 ends it.
fn order(count: u64, bytes: u64) -> Vec<u8> {
    [count.to_le_bytes(), bytes.to_le_bytes()].concat()
}

impl AcrossProcesses {
    /// Listen on `endpoint` (loopback) for a far end that serves bench `run`'s orders
    /// (start it with the same two, after this).
    pub fn listen(endpoint: &Endpoint, run: RunId) -> Result<Self, BridgeError> {
        let router = network::open(&Side::Listen(endpoint.clone()), None, Transport::Universal)?;
        let inbox = network::subscriber(&router, burst_key(run), EPISODE_QUEUE)?;
        let orders = network::publisher(&router, orders_key(run))?;
        Ok(Self {
            _router: router,
            inbox,
            orders,
        })
    }

    /// Have the far end publish `count` messages of `bytes` bytes as fast as its blocking
    /// publisher allows; the time from the order to the last arrival (the order's own
    /// trip, one small message, is in it, as the bridge's figure holds the hand-off to
    /// the bench's worker thread).
    pub fn throughput(&self, bytes: usize, count: usize) -> Result<Duration, BridgeError> {
        warm_up(
            || put_whole(&self.orders, order(1, bytes as u64)),
            &self.inbox,
        )?;
        let start = Instant::now();
        put_whole(&self.orders, order(count as u64, bytes as u64))?;
        for _ in 0..count {
            receive(&self.inbox)?;
        }
        Ok(start.elapsed())
    }

    /// Tell the far end to exit (it also does once this router is gone).
    pub fn close(&self) -> Result<(), BridgeError> {
        put_whole(&self.orders, order(0, 0))
    }
}

/// The far end of [`AcrossProcesses`], in a process of its own: connect to `endpoint` as
/// a client, then publish the bursts bench `run` orders with the bridge's settings, until
/// the order of 0 messages or until the router is gone.
pub fn serve_orders(endpoint: &Endpoint, run: RunId) -> Result<(), BridgeError> {
    let client = network::open(&Side::Connect(endpoint.clone()), None, Transport::Universal)?;
    let orders = network::subscriber(&client, orders_key(run), CONTROL_QUEUE)?;
    let outbox = network::publisher(&client, burst_key(run))?;
    let router_gone = || client.info().routers_zid().wait().next().is_none();
    loop {
        let Some(sample) = orders
            .recv_timeout(Duration::from_secs(1))
            .map_err(|e| BridgeError::network("receive an order", e))?
        else {
            if router_gone() {
                return Ok(());
            }
            continue;
        };
        let bytes = sample.payload().to_bytes();
        let field = |at: usize| {
            bytes
                .get(at..at + 8)
                .and_then(|b| b.try_into().ok())
                .map(u64::from_le_bytes)
                .ok_or_else(|| BridgeError::network("read an order", "not 16 bytes"))
        };
        let (count, size) = (field(0)?, field(8)?);
        if count == 0 {
            return Ok(());
        }
        for i in 0..count {
            put_whole(&outbox, message(i, size as usize))?;
        }
    }
}

/// The first byte of the message that ends an echo.
const LAST: u8 = 0xff;

/// A message of `bytes` bytes that starts with its number (the first byte is never
/// [`LAST`] for the numbers used here).
fn message(number: u64, bytes: usize) -> Vec<u8> {
    let mut out = vec![0u8; bytes.max(8)];
    out[..8].copy_from_slice(&(number % (1 << 56)).to_be_bytes());
    out.truncate(bytes.max(1));
    out
}

/// Send one message (`send_one`) until one arrives (the route from publisher to subscriber
/// exists), then take what else arrived.
fn warm_up(
    send_one: impl Fn() -> Result<(), BridgeError>,
    inbox: &Subscription,
) -> Result<(), BridgeError> {
    let deadline = Instant::now() + PATIENCE;
    loop {
        send_one()?;
        if inbox
            .recv_timeout(Duration::from_millis(50))
            .map_err(|e| BridgeError::network("receive", e))?
            .is_some()
        {
            break;
        }
        if Instant::now() > deadline {
            return Err(BridgeError::network("warm up", "no message arrived"));
        }
    }
    std::thread::sleep(Duration::from_millis(100));
    network::take_samples(inbox, usize::MAX)?;
    Ok(())
}

fn receive(inbox: &Subscription) -> Result<zenoh::sample::Sample, BridgeError> {
    inbox
        .recv_timeout(PATIENCE)
        .map_err(|e| BridgeError::network("receive", e))?
        .ok_or_else(|| BridgeError::network("receive", "nothing arrived within 30 s"))
}
