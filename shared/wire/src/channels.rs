//! The run's services, each a publish-subscribe service paired with an event service of
//! the same name, and the two ends every process uses: a [`Sender`] (publisher +
//! notifier) and a [`Receiver`] (subscriber + listener, with a short spin before blocking).
//!
//! The launcher creates every service first ([`Access::Create`]), with limits sized from
//! the worker count; every other process opens them ([`Access::Open`]) and inherits those
//! limits. iceoryx2's defaults (2 publishers, buffer 2, overwrite the oldest sample) would
//! lose episodes, so the episode service turns safe overflow off: a full buffer makes the
//! worker wait, it never drops an episode.
//!
//! Each service's limits are one [`Sizing`] (a method of [`Limits`] per service), and the
//! same sizings give the shared memory a run will take ([`Limits::shared_memory_need`]):
//! [`RunServices::create`] refuses a run that `/dev/shm` has no room for, with what to
//! change. iceoryx2 maps its segments sparse, so such a run would otherwise start and die
//! of SIGBUS once it first writes past the free space.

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

/// Every service's ports are sized by the launcher from the worker count.
const PORTS_ADVICE: &str = "the launcher sizes every service for `run.workers`, so more \
    processes of this run hold a place than it has workers: one that should have exited \
    (look for processes with this `--run-id`), or services started by hand with another \
    worker count";

/// The iceoryx2 errors that report a limit reached, by their variant names: the limit in
/// the words of [`Sizing`] and what to change.
const LIMITS: &[(&str, &str, &str)] = &[
    ("ExceedsMaxSupportedPublishers", "publishers", PORTS_ADVICE),
    (
        "ExceedsMaxSupportedSubscribers",
        "subscribers",
        PORTS_ADVICE,
    ),
    ("ExceedsMaxSupportedNotifiers", "notifiers", PORTS_ADVICE),
    ("ExceedsMaxSupportedListeners", "listeners", PORTS_ADVICE),
    (
        "ExceedsMaxNumberOfNodes",
        "nodes (2 per worker + 4)",
        PORTS_ADVICE,
    ),
    (
        "ExceedsMaxLoans",
        "publisher loans",
        "a sender holds more unsent samples than it may (a bug in the sending service)",
    ),
    (
        "ExceedsMaxBorrows",
        "borrowed samples",
        "a receiver holds more samples than the service allows (a bug in the receiving \
         service: it must drop samples before it receives more)",
    ),
    (
        "ExceedsMaxLoanSize",
        "sample size",
        "a message is larger than its publisher was made for (an episode longer than the \
         environment's step limit, or a snapshot that outgrew its segment)",
    ),
    (
        "InsufficientMemory",
        "shared memory",
        "/dev/shm is full: run fewer workers or environments per worker, or give /dev/shm \
         more room (docker: --shm-size)",
    ),
];

/// The limit and the advice for an iceoryx2 error, from its debug form.
pub fn limit_reached(detail: &str) -> Option<(&'static str, &'static str)> {
    LIMITS
        .iter()
        .find(|(variant, _, _)| detail.contains(variant))
        .map(|&(_, limit, advice)| (limit, advice))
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

/// Samples a publisher may hold loaned at once (iceoryx2's default, which every sender
/// keeps).
const PUBLISHER_LOANS: u128 = 2;
/// Bytes beside the data segments: each service's static and dynamic configuration, its
/// event service, and a connection file per publisher-subscriber pair. Measured: a 4-worker
/// run has about 360 kB of them.
const FIXED_OVERHEAD: u128 = 128 * 1024;
const PER_WORKER_OVERHEAD: u128 = 64 * 1024;

/// The size of a policy snapshot assumed when the caller does not know it: the largest of
/// the algorithms', GP Q-learning's with its basis full at the default budget of 300
/// (measured: 732 242 bytes on gym mountain car); the other snapshots are a few kB.
pub const DEFAULT_SNAPSHOT_BYTES: usize = 732_242;

impl Sizing {
    /// Bytes of the data segment of one publisher whose samples take `sample` bytes each:
    /// iceoryx2 preallocates a sample for every place one can be (every subscriber's buffer
    /// and borrowed samples, the history, the publisher's own loans).
    fn segment(&self, sample: u128) -> u128 {
        let samples = self.subscribers as u128 * (self.buffer + self.borrowed) as u128
            + self.history as u128
            + PUBLISHER_LOANS;
        samples * sample
    }
}

/// Bytes of one sample of `elements` payload values of type `T` behind a user header `H`,
/// laid out as iceoryx2 does: its own header, the user header, the payload, each aligned.
fn sample_bytes<T, H>(elements: u128) -> u128 {
    let align = |n: u128, to: usize| n.div_ceil(to as u128) * to as u128;
    let header = std::mem::size_of::<iceoryx2::service::header::publish_subscribe::Header>();
    let max_align = std::mem::align_of::<T>()
        .max(std::mem::align_of::<H>())
        .max(8);
    let headers =
        align(header as u128, std::mem::align_of::<H>()) + std::mem::size_of::<H>() as u128;
    let payload = align(headers, std::mem::align_of::<T>())
        + align(std::mem::size_of::<T>() as u128, std::mem::align_of::<T>()) * elements;
    align(payload, max_align)
}

impl Limits {
    /// Bytes of shared memory (apparent file sizes in `/dev/shm`) the run's services take
    /// once every process holds its ports, with policy snapshots of `snapshot_bytes`.
    /// iceoryx2 maps the files sparse and touches pages as samples are written, so a run
    /// whose need exceeds the free space starts, then dies of SIGBUS when it reaches it.
    pub fn shared_memory_need(&self, snapshot_bytes: usize) -> u64 {
        let workers = u128::from(self.workers);
        let envs = u128::from(self.envs_per_worker);
        let steps = self.max_episode_steps as u128 + 1;
        let snapshot = (snapshot_bytes.max(1) as u128).next_power_of_two();
        // (publishers, their sizing, bytes of one sample)
        let segments = [
            (
                workers,
                self.episode_sizing(),
                sample_bytes::<Step, EpisodeHeader>(steps),
            ),
            (
                1,
                self.snapshot_sizing(),
                sample_bytes::<u8, SnapshotHeader>(snapshot),
            ),
            (
                workers,
                self.sim_line_sizing(),
                sample_bytes::<SimCommand, SimHeader>(envs),
            ),
            (
                workers,
                self.sim_line_sizing(),
                sample_bytes::<EnvReport, SimHeader>(envs),
            ),
            (
                1,
                self.learner_report_sizing(),
                sample_bytes::<LearnerReport, ()>(1),
            ),
            (
                workers,
                self.worker_report_sizing(),
                sample_bytes::<WorkerReport, ()>(1),
            ),
        ];
        let data: u128 = segments
            .iter()
            .map(|(publishers, sizing, sample)| publishers * sizing.segment(*sample))
            .sum();
        // The snapshot publisher's slices grow in powers of two; while a grown segment
        // takes over, its predecessor of half the size may still be held.
        let grown_snapshot = self
            .snapshot_sizing()
            .segment(sample_bytes::<u8, SnapshotHeader>(snapshot / 2));
        let need = data + grown_snapshot + FIXED_OVERHEAD + workers * PER_WORKER_OVERHEAD;
        u64::try_from(need).unwrap_or(u64::MAX)
    }
}

/// Refuse a run that needs `need` bytes of shared memory where only `free` are free, with
/// a message that says what to change.
pub fn check_shared_memory(limits: &Limits, need: u64, free: u64) -> Result<(), WireError> {
    if need <= free {
        return Ok(());
    }
    Err(WireError::SharedMemoryTooSmall {
        need_mib: mib(need),
        free_mib: mib(free),
        workers: limits.workers,
        envs_per_worker: limits.envs_per_worker,
        max_episode_steps: limits.max_episode_steps,
        // Room for the run and as much again for everything else on the host.
        suggested_mib: need.saturating_mul(2).div_ceil(1 << 20).max(64),
    })
}

fn mib(bytes: u64) -> f64 {
    bytes as f64 / f64::from(1 << 20)
}

/// Bytes free for an unprivileged user in the file system at `path` (`/dev/shm`), or
/// `None` where there is none to ask.
pub fn free_bytes(path: &std::path::Path) -> Option<u64> {
    use std::os::unix::ffi::OsStrExt;
    let path = std::ffi::CString::new(path.as_os_str().as_bytes()).ok()?;
    // SAFETY: statvfs writes into the zeroed struct we own; the path is NUL-terminated.
    let mut stats: libc::statvfs = unsafe { std::mem::zeroed() };
    if unsafe { libc::statvfs(path.as_ptr(), &mut stats) } != 0 {
        return None;
    }
    Some(stats.f_bavail.saturating_mul(stats.f_frsize))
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
    /// Create the run's services, assuming snapshots of [`DEFAULT_SNAPSHOT_BYTES`].
    pub fn create(
        node: &Node<Ipc>,
        names: &ServiceNames,
        limits: Limits,
    ) -> Result<Self, WireError> {
        Self::create_for_snapshots(node, names, limits, DEFAULT_SNAPSHOT_BYTES)
    }

    /// Create the run's services, first checking that `/dev/shm` has room for what they
    /// will take with snapshots of `snapshot_bytes` ([`Limits::shared_memory_need`]).
    pub fn create_for_snapshots(
        node: &Node<Ipc>,
        names: &ServiceNames,
        limits: Limits,
        snapshot_bytes: usize,
    ) -> Result<Self, WireError> {
        if let Some(free) = free_bytes(std::path::Path::new("/dev/shm")) {
            check_shared_memory(&limits, limits.shared_memory_need(snapshot_bytes), free)?;
        }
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
/// `channel` serve both. Slices also get an initial capacity and may grow.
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::run::{self, RunId};

    const LIMITS: Limits = Limits {
        workers: 3,
        envs_per_worker: 5,
        max_episode_steps: 200,
    };

    #[test]
    fn a_run_that_fits_passes_and_one_that_does_not_is_told_what_to_change() {
        assert!(check_shared_memory(&LIMITS, 10 << 20, 10 << 20).is_ok());
        let refused = check_shared_memory(&LIMITS, 100 << 20, 30 << 20).expect_err("too big");
        let message = refused.to_string();
        for part in [
            "needs about 100.0 MiB",
            "30.0 MiB are free",
            "run.workers = 3",
            "run.envs_per_worker = 5",
            "200 steps",
            "--shm-size=200m",
        ] {
            assert!(message.contains(part), "`{part}` missing: {message}");
        }
    }

    #[test]
    fn the_need_grows_with_workers_environments_and_episode_length() {
        let need = |limits: Limits| limits.shared_memory_need(1000);
        let base = need(LIMITS);
        for bigger in [
            Limits {
                workers: 6,
                ..LIMITS
            },
            Limits {
                envs_per_worker: 500,
                ..LIMITS
            },
            Limits {
                max_episode_steps: 2000,
                ..LIMITS
            },
        ] {
            assert!(need(bigger) > base, "{bigger:?}");
        }
        assert!(LIMITS.shared_memory_need(2 << 20) > base);
        // Absurd configurations saturate instead of overflowing.
        let absurd = Limits {
            workers: u32::MAX,
            envs_per_worker: u32::MAX,
            max_episode_steps: usize::MAX,
        };
        assert_eq!(absurd.shared_memory_need(usize::MAX), u64::MAX);
    }

    /// Run `test` with a fresh run's node and names, then check that the run left nothing.
    fn in_a_run(test: impl FnOnce(RunId, &RunNode, &ServiceNames)) {
        let run = RunId::fresh();
        let names = ServiceNames::new(run);
        {
            let node = run::node(run, "launcher").expect("node");
            test(run, &node, &names);
        }
        run::release_domain(run).expect("release");
        assert_eq!(run::leftover_files(run), Vec::<std::path::PathBuf>::new());
    }

    /// Apparent bytes of the run's files in /dev/shm.
    fn shm_bytes(run: RunId) -> u64 {
        run::leftover_files(run)
            .iter()
            .filter(|path| path.starts_with("/dev/shm"))
            .filter_map(|path| std::fs::metadata(path).ok())
            .map(|meta| meta.len())
            .sum()
    }

    #[test]
    fn the_estimate_covers_what_the_services_take_without_doubling_it() {
        in_a_run(|run, node, names| {
            let services = RunServices::create(node, names, LIMITS).expect("services");
            // Every port every process of the run opens, at the slice lengths they use.
            let snapshot_bytes = 1 << 16;
            let steps = LIMITS.max_episode_steps + 1;
            let envs = LIMITS.envs_per_worker as usize;
            let mut ports: Vec<Box<dyn std::any::Any>> = Vec::new();
            for (requests, responses) in &services.sims {
                ports.push(Box::new(requests.sender(envs).expect("sender")));
                ports.push(Box::new(requests.receiver().expect("receiver")));
                ports.push(Box::new(responses.sender(envs).expect("sender")));
                ports.push(Box::new(responses.receiver().expect("receiver")));
                ports.push(Box::new(services.episodes.sender(steps).expect("sender")));
                ports.push(Box::new(services.snapshots.receiver().expect("receiver")));
                ports.push(Box::new(services.worker_reports.sender(1).expect("sender")));
            }
            ports.push(Box::new(services.episodes.receiver().expect("receiver")));
            let snapshots = services.snapshots.sender(snapshot_bytes).expect("sender");
            ports.push(Box::new(
                services.learner_reports.sender(1).expect("sender"),
            ));
            ports.push(Box::new(
                services.learner_reports.receiver().expect("receiver"),
            ));
            ports.push(Box::new(
                services.worker_reports.receiver().expect("receiver"),
            ));

            let taken = shm_bytes(run);
            let estimate = LIMITS.shared_memory_need(snapshot_bytes);
            // The snapshot estimate allows for a grown segment beside its predecessor: add
            // what that half-size predecessor would take.
            let predecessor = LIMITS
                .snapshot_sizing()
                .segment(sample_bytes::<u8, SnapshotHeader>(
                    snapshot_bytes as u128 / 2,
                ));
            assert!(estimate >= taken, "estimate {estimate} < taken {taken}");
            assert!(
                (estimate as f64) < 1.3 * (taken as f64 + predecessor as f64),
                "estimate {estimate} is far above taken {taken}"
            );
            drop((ports, snapshots));
        });
    }

    #[test]
    fn an_absurdly_large_run_is_refused_before_any_service_exists() {
        in_a_run(|_, node, names| {
            let limits = Limits {
                workers: 2,
                envs_per_worker: 1_000_000_000,
                max_episode_steps: 200,
            };
            let refused = RunServices::create(node, names, limits).expect_err("refused");
            assert!(
                matches!(refused, WireError::SharedMemoryTooSmall { .. }),
                "{refused}"
            );
            assert!(refused
                .to_string()
                .contains("run.envs_per_worker = 1000000000"));
            assert!(
                episodes(node, names, Access::Open).is_err(),
                "no service was made"
            );
        });
    }

    #[test]
    fn a_port_beyond_a_service_limit_names_the_limit() {
        in_a_run(|_, node, names| {
            let limits = Limits {
                workers: 1,
                ..LIMITS
            };
            let services = RunServices::create(node, names, limits).expect("services");
            let _first = services
                .episodes
                .sender(10)
                .expect("the worker's publisher");
            let refused = services
                .episodes
                .sender(10)
                .expect_err("a second publisher");
            let message = refused.to_string();
            assert!(
                message.contains("the publishers limit is reached")
                    && message.contains("run.workers"),
                "{message}"
            );
        });
    }
}
