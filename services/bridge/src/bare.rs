//! zenoh on its own, for `gprl bench bridge`: two sessions on loopback — a router that
//! listens and a client that connects, with the bridge's settings ([`crate::network`]) —
//! moving messages of the bridge's sizes, so that the bridge's figures stand beside what
//! zenoh alone does with the same bytes in the same run.

use std::time::{Duration, Instant};

use zenoh::Session;

use crate::network::{self, Endpoint, Side, EPISODE_QUEUE};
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
        let router = network::open(&Side::Listen(endpoint.clone()), None)?;
        let client = network::open(&Side::Connect(endpoint.clone()), None)?;
        Ok(Self { router, client })
    }

    /// Move `count` messages of `bytes` bytes from the client to the router as fast as the
    /// blocking publisher allows; the time from the first put to the last arrival.
    pub fn throughput(&self, bytes: usize, count: usize) -> Result<Duration, BridgeError> {
        let key = "gprl-bench/bare/throughput";
        let inbox = network::subscriber(&self.router, key.into(), EPISODE_QUEUE)?;
        let outbox = network::publisher(&self.client, key.into())?;
        warm_up(&outbox, &inbox, bytes)?;
        let start = Instant::now();
        std::thread::scope(|scope| {
            let sender = scope.spawn(|| -> Result<(), BridgeError> {
                for i in 0..count {
                    network::put(&outbox, message(i as u64, bytes))?;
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
        warm_up(&outbox, &inbox, bytes)?;
        (0..count)
            .map(|i| {
                let start = Instant::now();
                network::put(&outbox, message(i as u64, bytes))?;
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
                    network::put(&echoes, payload)?;
                    if last {
                        return Ok(());
                    }
                }
            });
            let measured = (|| {
                warm_up(&outbox, &pongs, bytes)?;
                (0..count)
                    .map(|i| {
                        let start = Instant::now();
                        network::put(&outbox, message(i as u64, bytes))?;
                        receive(&pongs)?;
                        Ok(start.elapsed())
                    })
                    .collect::<Result<Vec<_>, BridgeError>>()
            })();
            // Whatever happened, release the echo thread.
            let mut last = message(0, bytes.max(1));
            last[0] = LAST;
            network::put(&outbox, last)?;
            echo.join()
                .map_err(|_| BridgeError::network("echo", "the echo thread panicked"))??;
            measured
        })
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

/// Put messages until one arrives (the route from publisher to subscriber exists), then
/// take what else arrived.
fn warm_up(
    outbox: &zenoh::pubsub::Publisher<'_>,
    inbox: &network::Inbox,
    bytes: usize,
) -> Result<(), BridgeError> {
    let deadline = Instant::now() + PATIENCE;
    loop {
        network::put(outbox, message(0, bytes))?;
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
    network::take(inbox, usize::MAX)?;
    Ok(())
}

fn receive(inbox: &network::Inbox) -> Result<zenoh::sample::Sample, BridgeError> {
    inbox
        .recv_timeout(PATIENCE)
        .map_err(|e| BridgeError::network("receive", e))?
        .ok_or_else(|| BridgeError::network("receive", "nothing arrived within 30 s"))
}
