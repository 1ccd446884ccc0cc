//! The run's channels and the two ends every process uses.
//!
//! A channel is a publish-subscribe service whose samples are a slice of `T` behind a
//! header `H`, paired with an event service of the same name that wakes its receivers. A
//! [`Sender`] (publisher + notifier) loans a sample, lets the caller fill it, sends it and
//! wakes the receivers; a [`Receiver`] (subscriber + listener) waits with a short spin
//! before it blocks, and hands out only samples whose header names this run.
//!
//! Every channel carries a slice, even the one-report ones: iceoryx2 builds slice and
//! fixed-size services through different impls, and one shape for all keeps one builder.

use std::fmt::Debug;
use std::marker::PhantomData;
use std::time::{Duration, Instant};

use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::port::{BackpressureAction, BackpressureInfo, SendError};
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::service::port_factory::{event, publish_subscribe};

use crate::sizing::{Limits, Sizing};
use crate::WireError;

pub type Ipc = ipc::Service;
/// A node of a run (see [`crate::run::node`]).
pub type RunNode = Node<Ipc>;

/// What a channel's items must be: plain data in shared memory.
pub trait Item: Debug + Default + Copy + ZeroCopySend + 'static {}
impl<T: Debug + Default + Copy + ZeroCopySend + 'static> Item for T {}

/// What travels in front of every sample: it names the run the sample belongs to, and
/// says whether its layout is the one this build reads.
pub trait Header: Item {
    fn run_id(&self) -> u64;

    /// The layout check of a versioned header ([`crate::messages::EPISODE_FORMAT`]).
    fn format(&self) -> Result<(), Refusal> {
        Ok(())
    }
}

/// Why a receiver did not hand out a sample.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum Refusal {
    #[error("it belongs to run {got:016x}, this is run {expected:016x}")]
    ForeignRun { expected: u64, got: u64 },
    #[error("its format is {got}, this gprl reads format {expected}")]
    Format { expected: u32, got: u32 },
}

/// A sample that was refused, with its header (for the log line).
#[derive(Clone, Copy, Debug)]
pub struct Refused<H> {
    pub header: H,
    pub reason: Refusal,
}

/// One service of a run: its name, the run, and how the launcher sizes it. The types it
/// carries are part of it, so a process cannot open a service with the wrong ones.
pub struct Line<T, H> {
    name: ServiceName,
    run: u64,
    sizing: fn(&Limits) -> Sizing,
    carries: PhantomData<fn() -> (T, H)>,
}

impl<T, H> Line<T, H> {
    pub fn new(name: ServiceName, run: u64, sizing: fn(&Limits) -> Sizing) -> Self {
        Self {
            name,
            run,
            sizing,
            carries: PhantomData,
        }
    }

    pub fn sizing(&self, limits: &Limits) -> Sizing {
        (self.sizing)(limits)
    }
}

/// A run's data service and the event service that wakes its receivers.
#[derive(Debug)]
pub struct Channel<T: Item, H: Header> {
    data: publish_subscribe::PortFactory<Ipc, [T], H>,
    wake: event::PortFactory<Ipc>,
    run: u64,
}

impl<T: Item, H: Header> Channel<T, H> {
    /// Create the service (the launcher does, before any other process starts), with an
    /// event service that has a notifier per publisher and a listener per subscriber.
    pub fn create(node: &RunNode, line: Line<T, H>, limits: &Limits) -> Result<Self, WireError> {
        let sizing = line.sizing(limits);
        let data = node
            .service_builder(&line.name)
            .publish_subscribe::<[T]>()
            .user_header::<H>()
            .max_publishers(sizing.publishers)
            .max_subscribers(sizing.subscribers)
            .max_nodes(limits.nodes())
            .subscriber_max_buffer_size(sizing.buffer)
            .subscriber_max_borrowed_samples(sizing.borrowed)
            .history_size(sizing.history)
            .enable_safe_overflow(sizing.safe_overflow)
            .create()
            .map_err(|e| WireError::ipc("create a service", e))?;
        let wake = node
            .service_builder(&line.name)
            .event()
            .max_notifiers(sizing.publishers)
            .max_listeners(sizing.subscribers)
            .max_nodes(limits.nodes())
            .create()
            .map_err(|e| WireError::ipc("create an event service", e))?;
        Ok(Self {
            data,
            wake,
            run: line.run,
        })
    }

    /// Open the service the launcher created (and inherit its limits).
    pub fn open(node: &RunNode, line: Line<T, H>) -> Result<Self, WireError> {
        let data = node
            .service_builder(&line.name)
            .publish_subscribe::<[T]>()
            .user_header::<H>()
            .open()
            .map_err(|e| WireError::ipc("open a service", e))?;
        let wake = node
            .service_builder(&line.name)
            .event()
            .open()
            .map_err(|e| WireError::ipc("open an event service", e))?;
        Ok(Self {
            data,
            wake,
            run: line.run,
        })
    }

    /// A sender for samples of up to `max_len` items; a longer one is refused (the
    /// [`crate::Limit::SampleSize`] limit), so the segment never outgrows what
    /// [`crate::shm::need`] counted. When the receivers' buffers are full it waits, never
    /// overwrites, unless the service has safe overflow.
    pub fn sender(&self, max_len: usize) -> Result<Sender<T, H>, WireError> {
        let publisher = self
            .data
            .publisher_builder()
            .initial_max_slice_len(max_len.max(1))
            .allocation_strategy(AllocationStrategy::Static)
            .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
            .set_backpressure_handler(wait_for_room)
            .create()
            .map_err(|e| WireError::ipc("create a publisher", e))?;
        let notifier = self
            .wake
            .notifier_builder()
            .create()
            .map_err(|e| WireError::ipc("create a notifier", e))?;
        Ok(Sender {
            publisher,
            notifier,
        })
    }

    pub fn receiver(&self) -> Result<Receiver<T, H>, WireError> {
        let subscriber = self
            .data
            .subscriber_builder()
            .create()
            .map_err(|e| WireError::ipc("create a subscriber", e))?;
        let listener = self
            .wake
            .listener_builder()
            .create()
            .map_err(|e| WireError::ipc("create a listener", e))?;
        Ok(Receiver {
            subscriber,
            listener,
            run: self.run,
        })
    }

    /// How many receivers are connected now (a sender waits for its peer with it).
    pub fn receivers(&self) -> usize {
        self.data.dynamic_config().number_of_subscribers()
    }
}

/// The sending end of a channel.
#[derive(Debug)]
pub struct Sender<T: Item, H: Header> {
    publisher: Publisher<Ipc, [T], H>,
    notifier: Notifier<Ipc>,
}

impl<T: Item, H: Header> Sender<T, H> {
    /// Loan a sample of `len` items (each its default), let `fill` write them, send it
    /// behind `header` and wake the receivers. Returns how many receivers it reached. When
    /// `fill` fails, nothing is sent.
    pub fn send_slice<E: From<WireError>>(
        &self,
        len: usize,
        header: H,
        fill: impl FnMut(&mut [T]) -> Result<(), E>,
    ) -> Result<usize, E> {
        let reached = self.send_slice_unannounced(len, header, fill)?;
        Ok(self.wake(reached)?)
    }

    /// [`Self::send_slice`] without waking the receivers: a sender that sends several
    /// samples in a row wakes them once, after the last ([`Self::wake_receivers`]), and
    /// saves a system call on each side for every other sample. Receivers block for a
    /// bounded time only, so a sample nobody was woken for is still found.
    pub fn send_slice_unannounced<E: From<WireError>>(
        &self,
        len: usize,
        header: H,
        mut fill: impl FnMut(&mut [T]) -> Result<(), E>,
    ) -> Result<usize, E> {
        resumed(|| {
            let mut sample = self
                .publisher
                .loan_slice(len)
                .map_err(|e| WireError::ipc("loan a sample", e))?;
            *sample.user_header_mut() = header;
            fill(sample.payload_mut())?;
            Ok(sample.send())
        })
    }

    /// Wake the receivers of samples sent with [`Self::send_slice_unannounced`] or
    /// [`Sender::send_le_bytes_unannounced`].
    pub fn wake_receivers(&self) -> Result<(), WireError> {
        self.notify()
    }

    /// Send a copy of `items` behind `header` and wake the receivers.
    pub fn send_copy(&self, header: H, items: &[T]) -> Result<usize, WireError> {
        let reached = resumed(|| {
            let mut sample = self
                .publisher
                .loan_slice_uninit(items.len())
                .map_err(|e| WireError::ipc("loan a sample", e))?;
            *sample.user_header_mut() = header;
            Ok(sample.write_from_slice(items).send())
        })?;
        self.wake(reached)
    }

    /// Wake the receivers of a sample that reached `reached` of them. Once a sample is
    /// sent it is delivered: a failed wake-up (the node is stopping) must not make the
    /// sender count it as lost, or the sender's count falls one short of the receiver's.
    /// Receivers block for a bounded time only, so they find it without the wake-up.
    fn wake(&self, reached: usize) -> Result<usize, WireError> {
        match self.notify() {
            Err(err) if reached == 0 => Err(err),
            _ => Ok(reached),
        }
    }

    fn notify(&self) -> Result<(), WireError> {
        self.notifier
            .notify()
            .map_err(|e| WireError::ipc("notify", e))?;
        Ok(())
    }

    /// Connect to receivers that appeared since the last send, delivering history to them.
    pub fn update_connections(&self) -> Result<(), WireError> {
        self.publisher
            .update_connections()
            .map_err(|e| WireError::ipc("update connections", e))
    }
}

impl<H: Header> Sender<f64, H> {
    /// Send, unannounced ([`Sender::send_slice_unannounced`]), a sample of the values in
    /// `bytes`, 8 little-endian bytes each (as the bridge's network format carries them),
    /// written straight into the loaned sample: the generic send first sets every item to
    /// its default, a memset of the whole episode that the bridge paid on each one.
    /// `bytes` must make whole values (the caller has checked the message it came in).
    pub fn send_le_bytes_unannounced(&self, header: H, bytes: &[u8]) -> Result<usize, WireError> {
        assert_eq!(bytes.len() % 8, 0, "values of 8 bytes each");
        let len = bytes.len() / 8;
        resumed(|| {
            let mut sample = self
                .publisher
                .loan_slice_uninit(len)
                .map_err(|e| WireError::ipc("loan a sample", e))?;
            *sample.user_header_mut() = header;
            #[cfg(target_endian = "little")]
            let sample = {
                let values = sample.payload_mut();
                // SAFETY: `values` has room for `len` f64s, 8 * len = bytes.len() bytes,
                // and does not overlap `bytes` (it is a fresh loan). Every bit pattern is
                // an f64, and on a little-endian target these bytes are the values'
                // own representation, so after the copy every item is initialised.
                unsafe {
                    std::ptr::copy_nonoverlapping(
                        bytes.as_ptr(),
                        values.as_mut_ptr().cast::<u8>(),
                        bytes.len(),
                    );
                    sample.assume_init()
                }
            };
            #[cfg(not(target_endian = "little"))]
            let sample = sample.write_from_fn(|i| {
                let mut value = [0; 8];
                value.copy_from_slice(&bytes[8 * i..8 * i + 8]);
                f64::from_le_bytes(value)
            });
            Ok(sample.send())
        })
    }
}

/// How many times a sender looks for room at a full receiver before it naps between looks.
const LOOKS_BEFORE_NAPPING: u64 = 16;
/// The nap between two looks for room.
const NAP: Duration = Duration::from_micros(20);

/// How a sender waits for room at a full receiver: a few quick looks, then a nap between
/// looks, until there is room; given up on once a stop signal came (the sample then
/// reaches one receiver fewer, and the caller sees it undelivered).
///
/// iceoryx2's own wait yields the core 10 000 times before it sleeps, and a yield is no
/// rest when the receiver waits for that very core: on a host with fewer cores than busy
/// threads a waiting worker takes turns from the processes it waits for (during `gprl
/// bench bridge` on two cores, counted from /proc, the bench's worker thread took 29 % of
/// a core so; napping, 21 % while more episodes crossed).
fn wait_for_room(info: &BackpressureInfo) -> BackpressureAction {
    if crate::run::stop_signal().is_some() {
        return BackpressureAction::DiscardData;
    }
    if info.retries >= LOOKS_BEFORE_NAPPING {
        std::thread::sleep(NAP);
    }
    BackpressureAction::Retry
}

/// How many times in a row a send cut short by a signal is made again.
const RESUMES: u32 = 16;

/// Make `attempt` (loan, write and send one sample) again while its send was cut short by
/// a signal that is not a stop request; returns the receivers the sample reached.
///
/// A sender whose receiver's buffer is full waits for room (`RetryUntilDelivered`, then
/// [`wait_for_room`]), and after iceoryx2's first 10 000 looks it sleeps; any signal the
/// process catches ends such a sleep, and iceoryx2 catches SIGCONT, which the launcher
/// sends every child it stops before its SIGTERM (a child stopped by SIGSTOP would never
/// see the SIGTERM). The send then fails (`InternalError`) without reaching the receiver
/// it waited for or any after it (a line that waits has one receiver in a run: the
/// learner, or a bridge). Without the resume a worker waiting for room at the end of a
/// run failed in the moment between the two signals, and stopped uncleanly. A wait ended
/// by SIGINT, SIGTERM or SIGHUP still fails at once, so that the caller stops.
fn resumed<E: From<WireError>>(
    mut attempt: impl FnMut() -> Result<Result<usize, SendError>, E>,
) -> Result<usize, E> {
    let mut tries = 0;
    loop {
        tries += 1;
        match attempt()? {
            Ok(reached) => return Ok(reached),
            Err(SendError::InternalError)
                if tries < RESUMES && crate::run::stop_signal().is_none() => {}
            Err(err) => return Err(WireError::ipc("send a sample", err).into()),
        }
    }
}

/// The receiving end of a channel.
#[derive(Debug)]
pub struct Receiver<T: Item, H: Header> {
    subscriber: Subscriber<Ipc, [T], H>,
    listener: Listener<Ipc>,
    run: u64,
}

/// A received sample, read in place in shared memory until it is dropped.
pub struct Received<T: Item, H: Header>(Sample<Ipc, [T], H>);

impl<T: Item, H: Header> Received<T, H> {
    pub fn header(&self) -> &H {
        self.0.user_header()
    }

    pub fn items(&self) -> &[T] {
        self.0.payload()
    }
}

impl<T: Item, H: Header> Receiver<T, H> {
    /// The next sample, if one is there; a sample of another run or of another layout is
    /// refused (the caller says so and goes on).
    #[allow(clippy::type_complexity)] // the outer error is the wire's, the inner the sample's
    pub fn receive(&self) -> Result<Option<Result<Received<T, H>, Refused<H>>>, WireError> {
        let Some(sample) = self
            .subscriber
            .receive()
            .map_err(|e| WireError::ipc("receive", e))?
        else {
            return Ok(None);
        };
        let header = *sample.user_header();
        let checked = if header.run_id() == self.run {
            header.format()
        } else {
            Err(Refusal::ForeignRun {
                expected: self.run,
                got: header.run_id(),
            })
        };
        Ok(Some(match checked {
            Ok(()) => Ok(Received(sample)),
            Err(reason) => Err(Refused { header, reason }),
        }))
    }

    /// Whether a sample waits.
    pub fn has_samples(&self) -> Result<bool, WireError> {
        self.subscriber
            .has_samples()
            .map_err(|e| WireError::ipc("check for samples", e))
    }

    /// Wait until a sample is probably there or `block` has passed: poll for up to `spin`
    /// (cheap when the answer is microseconds away), then sleep on the event service (no
    /// CPU while nothing happens). Spurious returns are allowed; callers loop.
    pub fn wait(&self, spin: Duration, block: Duration) -> Result<(), WireError> {
        let start = Instant::now();
        loop {
            if self.has_samples()? {
                self.drain_wakeups()?;
                return Ok(());
            }
            if start.elapsed() >= spin {
                break;
            }
            // Yield, not spin: on a machine with more runnable processes than cores, the
            // process that will answer may be waiting for this very core.
            std::thread::yield_now();
        }
        match self.listener.timed_wait(|_| {}, block) {
            // A signal cut the sleep short: the caller's loop sees the termination request.
            Ok(_) | Err(ListenerWaitError::InterruptSignal) => Ok(()),
            Err(e) => Err(WireError::ipc("wait for an event", e)),
        }
    }

    /// Consume pending wake-ups, so that the next blocking wait really blocks.
    pub fn drain_wakeups(&self) -> Result<(), WireError> {
        self.listener
            .try_wait(|_| {})
            .map_err(|e| WireError::ipc("drain events", e))?;
        Ok(())
    }

    /// Wake `waitset` when a sample arrives (the learner waits on episodes and a timer).
    pub fn attach_to<'w>(
        &'w self,
        waitset: &'w WaitSet<Ipc>,
    ) -> Result<WaitSetGuard<'w, 'w, Ipc>, WireError> {
        waitset
            .attach_notification(&self.listener)
            .map_err(|e| WireError::ipc("attach a listener", e))
    }
}
