//! The run's services, each a publish-subscribe service paired with an event service of
//! the same name, and the two ends every process uses: a [`Sender`] (publisher +
//! notifier) and a [`Receiver`] (subscriber + listener, with a short spin before blocking).
//!
//! The launcher creates every service first ([`Access::Create`]), with limits sized from
//! the worker count; every other process opens them ([`Access::Open`]) and inherits those
//! limits. iceoryx2's defaults (2 publishers, buffer 2, overwrite the oldest sample) would
//! lose episodes, so the episode service turns safe overflow off: a full buffer makes the
//! worker wait, it never drops an episode.

use std::fmt::Debug;
use std::time::{Duration, Instant};

use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeCreateError, PublishSubscribeOpenError,
};
use iceoryx2::service::port_factory::{event, publish_subscribe};

use crate::messages::{
    EnvReport, EpisodeHeader, LearnerReport, SimCommand, SimHeader, SnapshotHeader, Step,
    WorkerReport,
};
use crate::run::ServiceNames;
use crate::WireError;

pub type Ipc = ipc::Service;
/// A node of a run (see [`crate::run::node`]).
pub type RunNode = Node<Ipc>;

/// What the service limits are sized from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Limits {
    pub workers: u32,
    pub envs_per_worker: u32,
    /// The longest episode an environment produces (its step limit).
    pub max_episode_steps: usize,
}

impl Limits {
    /// Nodes that may hold a service: launcher, learner, every worker and simulator, and a
    /// few spare for tools that look in.
    fn nodes(&self) -> usize {
        2 * self.workers as usize + 4
    }

    /// Unread episodes one worker may have queued at the learner before it has to wait:
    /// room for a whole batch of its environments finishing at once.
    fn episode_buffer(&self) -> usize {
        (2 * self.envs_per_worker as usize).clamp(16, 512)
    }
}

/// Whether a process creates a service (the launcher) or opens an existing one.
#[derive(Clone, Copy, Debug)]
pub enum Access {
    Create(Limits),
    Open,
}

/// A publish-subscribe service and the event service that wakes its subscribers.
#[derive(Debug)]
pub struct Channel<P: Debug + IceoryxSend + ?Sized + 'static, H: Debug + ZeroCopySend> {
    pub data: publish_subscribe::PortFactory<Ipc, P, H>,
    pub wake: event::PortFactory<Ipc>,
}

pub type EpisodeChannel = Channel<[Step], EpisodeHeader>;
pub type SnapshotChannel = Channel<[u8], SnapshotHeader>;
pub type SimRequestChannel = Channel<[SimCommand], SimHeader>;
pub type SimResponseChannel = Channel<[EnvReport], SimHeader>;
pub type LearnerReportChannel = Channel<LearnerReport, ()>;
pub type WorkerReportChannel = Channel<WorkerReport, ()>;

fn failed<E: Debug>(action: &'static str) -> impl FnOnce(E) -> WireError {
    move |e| WireError::ipc(action, e)
}

/// How the launcher sizes one data service (every other process inherits it). The limits
/// are fixed at creation: a process that needs more ports than these is refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Sizing {
    pub publishers: usize,
    pub subscribers: usize,
    /// Unread samples a subscriber may have queued.
    pub buffer: usize,
    /// Samples a subscriber may hold at once while it reads them.
    pub borrowed: usize,
    /// Samples a late subscriber gets on connecting.
    pub history: usize,
    /// Whether a full buffer overwrites its oldest sample (instead of the sender waiting).
    pub safe_overflow: bool,
}

impl Limits {
    /// Complete episodes from all workers to the learner: no overflow, a worker waits when
    /// the learner's buffer for it is full.
    pub fn episode_sizing(&self) -> Sizing {
        Sizing {
            publishers: self.workers as usize,
            subscribers: 2,
            buffer: self.episode_buffer(),
            borrowed: 4,
            history: 0,
            safe_overflow: false,
        }
    }

    /// Policy snapshots from the learner: only the latest matters, so a slow reader may
    /// miss versions (safe overflow on), and a late one gets the latest at once (history 1).
    pub fn snapshot_sizing(&self) -> Sizing {
        Sizing {
            publishers: 1,
            subscribers: self.workers as usize + 2,
            buffer: 1,
            borrowed: 1,
            history: 1,
            safe_overflow: true,
        }
    }

    /// A request or response line between one worker and its simulator: one at a time,
    /// never overwritten.
    pub fn sim_line_sizing(&self) -> Sizing {
        Sizing {
            publishers: 1,
            subscribers: 1,
            buffer: 2,
            borrowed: 2,
            history: 0,
            safe_overflow: false,
        }
    }

    /// The learner's progress reports to the launcher: every one kept (they become
    /// metrics.csv).
    pub fn learner_report_sizing(&self) -> Sizing {
        Sizing {
            publishers: 1,
            subscribers: 2,
            buffer: 4096,
            borrowed: 2,
            history: 0,
            safe_overflow: false,
        }
    }

    /// The workers' counts: cumulative, so only the latest of each worker matters.
    pub fn worker_report_sizing(&self) -> Sizing {
        Sizing {
            publishers: self.workers as usize,
            subscribers: 2,
            buffer: 16,
            borrowed: 2,
            history: 0,
            safe_overflow: true,
        }
    }
}

/// Create (with `sizing`) or open the data service `name` and its event service, which
/// has a notifier per publisher and a listener per subscriber. `what` names the service
/// in errors.
fn channel<P: Payload + ?Sized, H: Debug + ZeroCopySend>(
    node: &Node<Ipc>,
    name: &ServiceName,
    access: Access,
    sizing: impl FnOnce(&Limits) -> Sizing,
    what: (&'static str, &'static str),
) -> Result<Channel<P, H>, WireError> {
    let (create_action, open_action) = what;
    let builder = node
        .service_builder(name)
        .publish_subscribe::<P>()
        .user_header::<H>();
    let events = node.service_builder(name).event();
    match access {
        Access::Create(limits) => {
            let sizing = sizing(&limits);
            let builder = builder
                .max_publishers(sizing.publishers)
                .max_subscribers(sizing.subscribers)
                .max_nodes(limits.nodes())
                .subscriber_max_buffer_size(sizing.buffer)
                .subscriber_max_borrowed_samples(sizing.borrowed)
                .history_size(sizing.history)
                .enable_safe_overflow(sizing.safe_overflow);
            let data = P::create(builder).map_err(failed(create_action))?;
            let wake = events
                .max_notifiers(sizing.publishers)
                .max_listeners(sizing.subscribers)
                .max_nodes(limits.nodes())
                .create()
                .map_err(failed("create an event service"))?;
            Ok(Channel { data, wake })
        }
        Access::Open => {
            let data = P::open(builder).map_err(failed(open_action))?;
            let wake = events.open().map_err(failed("open an event service"))?;
            Ok(Channel { data, wake })
        }
    }
}

/// Complete episodes from all workers to the learner ([`Limits::episode_sizing`]).
pub fn episodes(
    node: &Node<Ipc>,
    names: &ServiceNames,
    access: Access,
) -> Result<EpisodeChannel, WireError> {
    let what = ("create the episode service", "open the episode service");
    channel(
        node,
        &names.episodes()?,
        access,
        Limits::episode_sizing,
        what,
    )
}

/// Policy snapshots from the learner ([`Limits::snapshot_sizing`]).
pub fn snapshots(
    node: &Node<Ipc>,
    names: &ServiceNames,
    access: Access,
) -> Result<SnapshotChannel, WireError> {
    let what = ("create the snapshot service", "open the snapshot service");
    channel(
        node,
        &names.snapshots()?,
        access,
        Limits::snapshot_sizing,
        what,
    )
}

/// Requests from worker `worker` to its simulator ([`Limits::sim_line_sizing`]).
pub fn sim_requests(
    node: &Node<Ipc>,
    names: &ServiceNames,
    worker: u32,
    access: Access,
) -> Result<SimRequestChannel, WireError> {
    let what = (
        "create a simulator request service",
        "open a simulator request service",
    );
    let name = names.sim_requests(worker)?;
    channel(node, &name, access, Limits::sim_line_sizing, what)
}

/// Responses from simulator `worker` to its worker ([`Limits::sim_line_sizing`]).
pub fn sim_responses(
    node: &Node<Ipc>,
    names: &ServiceNames,
    worker: u32,
    access: Access,
) -> Result<SimResponseChannel, WireError> {
    let what = (
        "create a simulator response service",
        "open a simulator response service",
    );
    let name = names.sim_responses(worker)?;
    channel(node, &name, access, Limits::sim_line_sizing, what)
}

/// The learner's progress reports to the launcher ([`Limits::learner_report_sizing`]).
pub fn learner_reports(
    node: &Node<Ipc>,
    names: &ServiceNames,
    access: Access,
) -> Result<LearnerReportChannel, WireError> {
    let what = (
        "create the learner report service",
        "open the learner report service",
    );
    let name = names.learner_reports()?;
    channel(node, &name, access, Limits::learner_report_sizing, what)
}

/// The workers' counts to the launcher ([`Limits::worker_report_sizing`]).
pub fn worker_reports(
    node: &Node<Ipc>,
    names: &ServiceNames,
    access: Access,
) -> Result<WorkerReportChannel, WireError> {
    let what = (
        "create the worker report service",
        "open the worker report service",
    );
    let name = names.worker_reports()?;
    channel(node, &name, access, Limits::worker_report_sizing, what)
}

/// Every service of a run, created by the launcher before any child starts and held by it
/// until the run is over (the last holder's drop removes a service's files).
#[derive(Debug)]
pub struct RunServices {
    pub episodes: EpisodeChannel,
    pub snapshots: SnapshotChannel,
    pub sims: Vec<(SimRequestChannel, SimResponseChannel)>,
    pub learner_reports: LearnerReportChannel,
    pub worker_reports: WorkerReportChannel,
}

impl RunServices {
    pub fn create(
        node: &Node<Ipc>,
        names: &ServiceNames,
        limits: Limits,
    ) -> Result<Self, WireError> {
        let access = Access::Create(limits);
        let sims = (0..limits.workers)
            .map(|w| {
                Ok((
                    sim_requests(node, names, w, access)?,
                    sim_responses(node, names, w, access)?,
                ))
            })
            .collect::<Result<_, WireError>>()?;
        Ok(Self {
            episodes: episodes(node, names, access)?,
            snapshots: snapshots(node, names, access)?,
            sims,
            learner_reports: learner_reports(node, names, access)?,
            worker_reports: worker_reports(node, names, access)?,
        })
    }
}

/// The sending end of a channel: publish a sample, then wake the receivers.
#[derive(Debug)]
pub struct Sender<P: Debug + IceoryxSend + ?Sized + 'static, H: Debug + ZeroCopySend> {
    pub publisher: Publisher<Ipc, P, H>,
    notifier: Notifier<Ipc>,
}

impl<P: Debug + IceoryxSend + ?Sized + 'static, H: Debug + ZeroCopySend> Channel<P, H> {
    /// A sender; `max_slice_len` is the initial slice capacity (1 for a sized payload).
    pub fn sender(&self, max_slice_len: usize) -> Result<Sender<P, H>, WireError>
    where
        P: Payload,
    {
        let publisher = P::configure(self.data.publisher_builder(), max_slice_len)
            .map_err(failed("create a publisher"))?;
        let notifier = self
            .wake
            .notifier_builder()
            .create()
            .map_err(failed("create a notifier"))?;
        Ok(Sender {
            publisher,
            notifier,
        })
    }

    pub fn receiver(&self) -> Result<Receiver<P, H>, WireError> {
        let subscriber = self
            .data
            .subscriber_builder()
            .create()
            .map_err(failed("create a subscriber"))?;
        let listener = self
            .wake
            .listener_builder()
            .create()
            .map_err(failed("create a listener"))?;
        Ok(Receiver {
            subscriber,
            listener,
        })
    }

    /// How many subscribers are connected now (a sender waits for its peer with it).
    pub fn subscribers(&self) -> usize {
        self.data.dynamic_config().number_of_subscribers()
    }
}

type ServiceBuilder<P, H> = iceoryx2::service::builder::publish_subscribe::Builder<P, H, Ipc>;
type PublisherBuilder<'a, P, H> =
    iceoryx2::service::port_factory::publisher::PortFactoryPublisher<'a, Ipc, P, H>;
type DataService<P, H> = publish_subscribe::PortFactory<Ipc, P, H>;

/// What a payload type decides about its services and publishers. iceoryx2 creates and
/// opens slice services and fixed-size ones through different impls; this trait lets one
/// [`channel`] serve both. Slices also get an initial capacity and may grow.
pub trait Payload: Debug + IceoryxSend + 'static {
    fn create<H: Debug + ZeroCopySend>(
        builder: ServiceBuilder<Self, H>,
    ) -> Result<DataService<Self, H>, PublishSubscribeCreateError>;

    fn open<H: Debug + ZeroCopySend>(
        builder: ServiceBuilder<Self, H>,
    ) -> Result<DataService<Self, H>, PublishSubscribeOpenError>;

    fn configure<H: Debug + ZeroCopySend>(
        builder: PublisherBuilder<'_, Self, H>,
        max_slice_len: usize,
    ) -> Result<Publisher<Ipc, Self, H>, PublisherCreateError>;
}

/// `create` and `open` of a [`Payload`] impl: the same words, but a different iceoryx2
/// impl for slices and for fixed-size payloads.
macro_rules! create_and_open {
    () => {
        fn create<H: Debug + ZeroCopySend>(
            builder: ServiceBuilder<Self, H>,
        ) -> Result<DataService<Self, H>, PublishSubscribeCreateError> {
            builder.create()
        }

        fn open<H: Debug + ZeroCopySend>(
            builder: ServiceBuilder<Self, H>,
        ) -> Result<DataService<Self, H>, PublishSubscribeOpenError> {
            builder.open()
        }
    };
}

impl<T: Debug + ZeroCopySend + 'static> Payload for [T] {
    create_and_open!();

    fn configure<H: Debug + ZeroCopySend>(
        builder: PublisherBuilder<'_, Self, H>,
        max_slice_len: usize,
    ) -> Result<Publisher<Ipc, Self, H>, PublisherCreateError> {
        builder
            .initial_max_slice_len(max_slice_len.max(1))
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
            .create()
    }
}

macro_rules! sized_payload {
    ($($t:ty),*) => {$(
        impl Payload for $t {
            create_and_open!();

            fn configure<H: Debug + ZeroCopySend>(
                builder: PublisherBuilder<'_, Self, H>,
                _max_slice_len: usize,
            ) -> Result<Publisher<Ipc, Self, H>, PublisherCreateError> {
                builder.backpressure_strategy(BackpressureStrategy::RetryUntilDelivered).create()
            }
        }
    )*};
}
sized_payload!(LearnerReport, WorkerReport);

impl<P: Debug + IceoryxSend + ?Sized + 'static, H: Debug + ZeroCopySend> Sender<P, H> {
    /// Wake every receiver (after a sample was sent).
    pub fn notify(&self) -> Result<(), WireError> {
        self.notifier.notify().map_err(failed("notify"))?;
        Ok(())
    }

    /// Connect to receivers that appeared since the last send, delivering history to them.
    pub fn update_connections(&self) -> Result<(), WireError> {
        self.publisher
            .update_connections()
            .map_err(failed("update connections"))
    }
}

/// The receiving end of a channel.
#[derive(Debug)]
pub struct Receiver<P: Debug + IceoryxSend + ?Sized + 'static, H: Debug + ZeroCopySend> {
    pub subscriber: Subscriber<Ipc, P, H>,
    pub listener: Listener<Ipc>,
}

impl<P: Debug + IceoryxSend + ?Sized + 'static, H: Debug + ZeroCopySend> Receiver<P, H> {
    /// Wait until a sample is probably there or `block` has passed: poll for up to `spin`
    /// (cheap when the answer is microseconds away), then sleep on the event service (no
    /// CPU while nothing happens). Spurious returns are allowed; callers loop.
    pub fn wait(&self, spin: Duration, block: Duration) -> Result<(), WireError> {
        let start = Instant::now();
        loop {
            if self
                .subscriber
                .has_samples()
                .map_err(failed("check for samples"))?
            {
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
            .map_err(failed("drain events"))?;
        Ok(())
    }
}

impl<T: Debug + ZeroCopySend + 'static, H: Debug + ZeroCopySend> Receiver<[T], H> {
    pub fn receive(&self) -> Result<Option<Sample<Ipc, [T], H>>, WireError> {
        self.subscriber.receive().map_err(failed("receive"))
    }
}

/// Fixed-size payloads (the reports).
impl<P: Debug + ZeroCopySend + 'static, H: Debug + ZeroCopySend> Receiver<P, H> {
    pub fn receive(&self) -> Result<Option<Sample<Ipc, P, H>>, WireError> {
        self.subscriber.receive().map_err(failed("receive"))
    }
}
