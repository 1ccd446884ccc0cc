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
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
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

/// The event service beside a data service, with as many notifiers as it has publishers.
fn wake_service(
    node: &Node<Ipc>,
    name: &ServiceName,
    access: Access,
    notifiers: usize,
    listeners: usize,
) -> Result<event::PortFactory<Ipc>, WireError> {
    let builder = node.service_builder(name).event();
    match access {
        Access::Create(limits) => builder
            .max_notifiers(notifiers)
            .max_listeners(listeners)
            .max_nodes(limits.nodes())
            .create()
            .map_err(failed("create an event service")),
        Access::Open => builder.open().map_err(failed("open an event service")),
    }
}

/// Complete episodes from all workers to the learner: no overflow, a worker waits when
/// the learner's buffer for it is full.
pub fn episodes(
    node: &Node<Ipc>,
    names: &ServiceNames,
    access: Access,
) -> Result<EpisodeChannel, WireError> {
    let name = names.episodes()?;
    let builder = node
        .service_builder(&name)
        .publish_subscribe::<[Step]>()
        .user_header::<EpisodeHeader>();
    let (data, workers) = match access {
        Access::Create(limits) => {
            let data = builder
                .max_publishers(limits.workers as usize)
                .max_subscribers(2)
                .max_nodes(limits.nodes())
                .subscriber_max_buffer_size(limits.episode_buffer())
                .subscriber_max_borrowed_samples(4)
                .history_size(0)
                .enable_safe_overflow(false)
                .create()
                .map_err(failed("create the episode service"))?;
            (data, limits.workers as usize)
        }
        Access::Open => (
            builder.open().map_err(failed("open the episode service"))?,
            0,
        ),
    };
    let wake = wake_service(node, &name, access, workers, 2)?;
    Ok(Channel { data, wake })
}

/// Policy snapshots from the learner: only the latest matters, so a slow reader may miss
/// versions (safe overflow on), and a late one gets the latest at once (history 1).
pub fn snapshots(
    node: &Node<Ipc>,
    names: &ServiceNames,
    access: Access,
) -> Result<SnapshotChannel, WireError> {
    let name = names.snapshots()?;
    let builder = node
        .service_builder(&name)
        .publish_subscribe::<[u8]>()
        .user_header::<SnapshotHeader>();
    let (data, readers) = match access {
        Access::Create(limits) => {
            let readers = limits.workers as usize + 2;
            let data = builder
                .max_publishers(1)
                .max_subscribers(readers)
                .max_nodes(limits.nodes())
                .subscriber_max_buffer_size(1)
                .subscriber_max_borrowed_samples(1)
                .history_size(1)
                .enable_safe_overflow(true)
                .create()
                .map_err(failed("create the snapshot service"))?;
            (data, readers)
        }
        Access::Open => (
            builder
                .open()
                .map_err(failed("open the snapshot service"))?,
            0,
        ),
    };
    let wake = wake_service(node, &name, access, 1, readers)?;
    Ok(Channel { data, wake })
}

/// Requests from worker `worker` to its simulator: one at a time, never overwritten.
pub fn sim_requests(
    node: &Node<Ipc>,
    names: &ServiceNames,
    worker: u32,
    access: Access,
) -> Result<SimRequestChannel, WireError> {
    let name = names.sim_requests(worker)?;
    let builder = node
        .service_builder(&name)
        .publish_subscribe::<[SimCommand]>()
        .user_header::<SimHeader>();
    let data = match access {
        Access::Create(limits) => one_to_one(builder, limits)
            .create()
            .map_err(failed("create a simulator request service"))?,
        Access::Open => builder
            .open()
            .map_err(failed("open a simulator request service"))?,
    };
    let wake = wake_service(node, &name, access, 1, 1)?;
    Ok(Channel { data, wake })
}

/// Responses from simulator `worker` to its worker.
pub fn sim_responses(
    node: &Node<Ipc>,
    names: &ServiceNames,
    worker: u32,
    access: Access,
) -> Result<SimResponseChannel, WireError> {
    let name = names.sim_responses(worker)?;
    let builder = node
        .service_builder(&name)
        .publish_subscribe::<[EnvReport]>()
        .user_header::<SimHeader>();
    let data = match access {
        Access::Create(limits) => one_to_one(builder, limits)
            .create()
            .map_err(failed("create a simulator response service"))?,
        Access::Open => builder
            .open()
            .map_err(failed("open a simulator response service"))?,
    };
    let wake = wake_service(node, &name, access, 1, 1)?;
    Ok(Channel { data, wake })
}

/// The settings of a request or response line between one worker and its simulator.
fn one_to_one<P: Debug + IceoryxSend + ?Sized + 'static, H: Debug + ZeroCopySend>(
    builder: iceoryx2::service::builder::publish_subscribe::Builder<P, H, Ipc>,
    limits: Limits,
) -> iceoryx2::service::builder::publish_subscribe::Builder<P, H, Ipc> {
    builder
        .max_publishers(1)
        .max_subscribers(1)
        .max_nodes(limits.nodes())
        .subscriber_max_buffer_size(2)
        .subscriber_max_borrowed_samples(2)
        .history_size(0)
        .enable_safe_overflow(false)
}

/// The learner's progress reports to the launcher: every one kept (they become metrics.csv).
pub fn learner_reports(
    node: &Node<Ipc>,
    names: &ServiceNames,
    access: Access,
) -> Result<LearnerReportChannel, WireError> {
    let name = names.learner_reports()?;
    let builder = node
        .service_builder(&name)
        .publish_subscribe::<LearnerReport>();
    let data = match access {
        Access::Create(limits) => builder
            .max_publishers(1)
            .max_subscribers(2)
            .max_nodes(limits.nodes())
            .subscriber_max_buffer_size(4096)
            .history_size(0)
            .enable_safe_overflow(false)
            .create()
            .map_err(failed("create the learner report service"))?,
        Access::Open => builder
            .open()
            .map_err(failed("open the learner report service"))?,
    };
    let wake = wake_service(node, &name, access, 1, 2)?;
    Ok(Channel { data, wake })
}

/// The workers' counts: cumulative, so only the latest of each worker matters.
pub fn worker_reports(
    node: &Node<Ipc>,
    names: &ServiceNames,
    access: Access,
) -> Result<WorkerReportChannel, WireError> {
    let name = names.worker_reports()?;
    let builder = node
        .service_builder(&name)
        .publish_subscribe::<WorkerReport>();
    let (data, workers) = match access {
        Access::Create(limits) => {
            let data = builder
                .max_publishers(limits.workers as usize)
                .max_subscribers(2)
                .max_nodes(limits.nodes())
                .subscriber_max_buffer_size(16)
                .history_size(0)
                .enable_safe_overflow(true)
                .create()
                .map_err(failed("create the worker report service"))?;
            (data, limits.workers as usize)
        }
        Access::Open => (
            builder
                .open()
                .map_err(failed("open the worker report service"))?,
            0,
        ),
    };
    let wake = wake_service(node, &name, access, workers, 2)?;
    Ok(Channel { data, wake })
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
        P: SliceCapacity,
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

/// How a payload type sets up its publisher: slices get an initial capacity and may grow.
pub trait SliceCapacity: Debug + IceoryxSend + 'static {
    fn configure<H: Debug + ZeroCopySend>(
        builder: iceoryx2::service::port_factory::publisher::PortFactoryPublisher<'_, Ipc, Self, H>,
        max_slice_len: usize,
    ) -> Result<Publisher<Ipc, Self, H>, iceoryx2::port::publisher::PublisherCreateError>;
}

impl<T: Debug + ZeroCopySend + 'static> SliceCapacity for [T] {
    fn configure<H: Debug + ZeroCopySend>(
        builder: iceoryx2::service::port_factory::publisher::PortFactoryPublisher<'_, Ipc, Self, H>,
        max_slice_len: usize,
    ) -> Result<Publisher<Ipc, Self, H>, iceoryx2::port::publisher::PublisherCreateError> {
        builder
            .initial_max_slice_len(max_slice_len.max(1))
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
            .create()
    }
}

macro_rules! sized_payload {
    ($($t:ty),*) => {$(
        impl SliceCapacity for $t {
            fn configure<H: Debug + ZeroCopySend>(
                builder: iceoryx2::service::port_factory::publisher::PortFactoryPublisher<'_, Ipc, Self, H>,
                _max_slice_len: usize,
            ) -> Result<Publisher<Ipc, Self, H>, iceoryx2::port::publisher::PublisherCreateError> {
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

impl<H: Debug + ZeroCopySend> Receiver<LearnerReport, H> {
    pub fn receive(&self) -> Result<Option<Sample<Ipc, LearnerReport, H>>, WireError> {
        self.subscriber.receive().map_err(failed("receive"))
    }
}

impl<H: Debug + ZeroCopySend> Receiver<WorkerReport, H> {
    pub fn receive(&self) -> Result<Option<Sample<Ipc, WorkerReport, H>>, WireError> {
        self.subscriber.receive().map_err(failed("receive"))
    }
}
