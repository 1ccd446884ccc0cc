//! The run's services in one process: an episode crosses the episode channel whole, a
//! late reader gets the latest snapshot, a sample of another run is refused, and nothing
//! of the run is left afterwards.

use std::time::Duration;

use gprl_rl::Episode;
use gprl_wire::codec::{episode_header, layout_of, read_episode, write_episode};
use gprl_wire::messages::{
    EpisodeHeader, ReportHeader, SnapshotHeader, WorkerReport, EPISODE_FORMAT,
};
use gprl_wire::ports::Refusal;
use gprl_wire::{run, Channel, Limits, RunId, RunServices, ServiceNames, WireError};

#[test]
fn episodes_and_snapshots_cross_and_the_run_leaves_no_files() {
    let run = RunId::fresh();
    let names = ServiceNames::new(run);
    let limits = Limits {
        workers: 3,
        envs_per_worker: 4,
        max_episode_steps: 50,
        state_dim: 2,
        action_dim: 1,
        snapshot_bytes: 16,
    };
    {
        let launcher = run::node(run, "launcher").expect("node");
        let _services = RunServices::create(&launcher, &names, limits).expect("services");
        assert!(
            !run::leftover_files(run).is_empty(),
            "a live run has files with its prefix"
        );

        let node = run::node(run, "peer").expect("node");
        let episodes = Channel::open(&node, names.episodes().expect("name")).expect("open");
        let receiver = episodes.receiver().expect("receiver");
        let senders: Vec<_> = (0..3)
            .map(|_| episodes.sender(limits.episode_values()).expect("sender"))
            .collect();

        let mut episode = Episode::new(1, 0, 0, &[0.5, 0.25], 1);
        for t in 0..50 {
            episode.push(
                &[f64::from(t % 3)],
                -1.0,
                &[0.5 + f64::from(t) * 1e-3, 0.25],
            );
        }
        let header = episode_header(&episode, run.0, 9);
        let reached = senders[1]
            .send_slice(layout_of(&episode).values(), header, |values| {
                write_episode(&episode, values);
                Ok::<_, WireError>(())
            })
            .expect("send");
        assert_eq!(reached, 1);

        receiver
            .wait(Duration::from_micros(10), Duration::from_secs(1))
            .expect("wait");
        let received = receiver
            .receive()
            .expect("receive")
            .expect("a sample")
            .expect("of this run");
        assert_eq!(
            read_episode(received.header(), received.items()),
            Ok(episode)
        );

        let snapshots = Channel::open(&node, names.snapshots().expect("name")).expect("open");
        let publisher = snapshots.sender(16).expect("sender");
        for version in 0..3u8 {
            let bytes: Vec<u8> = (0..4).map(|i| version * 10 + i).collect();
            let header = SnapshotHeader {
                run_id: run.0,
                version: u64::from(version),
                len: 4,
                ..SnapshotHeader::default()
            };
            publisher.send_copy(header, &bytes).expect("send");
        }
        let late = snapshots.receiver().expect("late reader");
        publisher.update_connections().expect("deliver history");
        let latest = late
            .receive()
            .expect("receive")
            .expect("history holds the latest")
            .expect("of this run");
        assert_eq!(latest.items(), &[20, 21, 22, 23]);
        drop(latest);

        let stray = SnapshotHeader {
            run_id: run.0 ^ 1,
            version: 7,
            len: 0,
            ..SnapshotHeader::default()
        };
        publisher.send_copy(stray, &[]).expect("send");
        let refused = late
            .receive()
            .expect("receive")
            .expect("a sample")
            .map(|_| ())
            .expect_err("of another run");
        assert_eq!(refused.header.version, 7);
        assert_eq!(
            refused.reason,
            Refusal::ForeignRun {
                expected: run.0,
                got: run.0 ^ 1
            }
        );
    }
    run::release_domain(run).expect("release");
    assert_eq!(run::leftover_files(run), Vec::<std::path::PathBuf>::new());
}

/// The iceoryx2 fact behind the workers' hello report (docs/design.md §7.4): a receiver
/// reaches a sender's samples only if it looked while the sender was alive. Samples of a
/// sender that came and went between two looks are unreachable; once the receiver has
/// looked, what the sender sent is kept after it is gone.
#[test]
fn a_sender_gone_before_the_receiver_looked_is_never_heard_from() {
    let run = RunId::fresh();
    let names = ServiceNames::new(run);
    let limits = Limits {
        workers: 2,
        envs_per_worker: 1,
        max_episode_steps: 10,
        state_dim: 2,
        action_dim: 1,
        snapshot_bytes: 16,
    };
    {
        let launcher = run::node(run, "launcher").expect("node");
        let services = RunServices::create(&launcher, &names, limits).expect("services");
        let reports = services.worker_reports.receiver().expect("receiver");
        let worker = run::node(run, "worker").expect("node");
        let channel = Channel::open(&worker, names.worker_reports().expect("name")).expect("open");
        let header = ReportHeader { run_id: run.0 };
        let report = |worker: u32, published: u64| WorkerReport {
            worker,
            published,
            closing: 1,
            ..WorkerReport::default()
        };

        // Appears, reports and goes between two looks of the receiver.
        let unseen = channel.sender(1).expect("sender");
        assert_eq!(unseen.send_copy(header, &[report(0, 5)]).expect("send"), 1);
        drop(unseen);
        assert!(reports.receive().expect("receive").is_none(), "reached");

        // Seen once (a hello), then reports and goes: its last report stays.
        let seen = channel.sender(1).expect("sender");
        seen.send_copy(header, &[report(1, 0)]).expect("send");
        let hello = reports.receive().expect("receive").expect("the hello");
        assert_eq!(hello.expect("of this run").items()[0].published, 0);
        seen.send_copy(header, &[report(1, 7)]).expect("send");
        drop(seen);
        let closing = reports.receive().expect("receive").expect("kept");
        assert_eq!(closing.expect("of this run").items()[0], report(1, 7));
    }
    run::release_domain(run).expect("release");
}

/// The iceoryx2 fact behind the stall of `gprl bench bridge` (docs/bridge.md, "The
/// stall") and the reason a worker sends again an episode that reached nobody: a receiver
/// connects to a new sender only when it next looks. Until then the sender's samples are
/// queued up to the receiver's buffer and the rest are dropped without an error, each
/// such send reaching 0 receivers (a waiting, never-dropping sender drops here); once the
/// receiver has looked, it finds the queued ones.
#[test]
fn a_sender_the_receiver_has_not_looked_at_yet_keeps_one_buffer_and_drops_the_rest() {
    let run = RunId::fresh();
    let names = ServiceNames::new(run);
    let limits = ONE_WORKER;
    let buffer = limits.episode_sizing().buffer;
    {
        let launcher = run::node(run, "launcher").expect("node");
        let services = RunServices::create(&launcher, &names, limits).expect("services");
        let episodes = services.episodes.receiver().expect("receiver");
        let worker = run::node(run, "worker").expect("node");
        let channel = Channel::open(&worker, names.episodes().expect("name")).expect("open");
        let sender = channel.sender(4).expect("sender");
        let header = header_of(run);

        let reached: Vec<usize> = (0..buffer as u64 + 5)
            .map(|i| sender.send_copy(header(i), &[0.0; 4]).expect("send"))
            .collect();
        assert_eq!(reached[..buffer], vec![1; buffer], "queued");
        assert_eq!(reached[buffer..], vec![0; 5], "dropped, reaching nobody");

        let mut indices = Vec::new();
        while let Some(arrival) = episodes.receive().expect("receive") {
            indices.push(arrival.expect("of this run").header().index);
        }
        assert_eq!(indices, (0..buffer as u64).collect::<Vec<_>>());
        // Connected now: a send reaches the receiver.
        assert_eq!(sender.send_copy(header(99), &[0.0; 4]).expect("send"), 1);
    }
    run::release_domain(run).expect("release");
}

/// The bridge hands on an episode's values as the network carries them, 8 little-endian
/// bytes each, written straight into a loaned sample: every value arrives as it was,
/// the odd bit patterns too, and the receiver is woken once for several such sends.
#[test]
fn values_sent_as_little_endian_bytes_arrive_as_they_were() {
    let run = RunId::fresh();
    let names = ServiceNames::new(run);
    {
        let launcher = run::node(run, "launcher").expect("node");
        let services = RunServices::create(&launcher, &names, ONE_WORKER).expect("services");
        let episodes = services.episodes.receiver().expect("receiver");
        let bridge = run::node(run, "bridge").expect("node");
        let channel = Channel::open(&bridge, names.episodes().expect("name")).expect("open");
        let sender = channel.sender(6).expect("sender");
        let header = header_of(run);

        let values = [0.5, -0.0, f64::MIN_POSITIVE / 2.0, f64::NAN, 1e300, -7.25];
        let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        for (index, len) in [(0, 6), (1, 2), (2, 0)] {
            let reached = sender
                .send_le_bytes_unannounced(header(index), &bytes[..8 * len])
                .expect("send");
            assert_eq!(reached, 1);
        }
        sender.wake_receivers().expect("wake");

        episodes
            .wait(Duration::ZERO, Duration::from_secs(1))
            .expect("wait");
        for (index, len) in [(0, 6), (1, 2), (2, 0)] {
            let received = episodes
                .receive()
                .expect("receive")
                .expect("a sample")
                .expect("of this run");
            assert_eq!(received.header().index, index);
            let bits = |v: &[f64]| v.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(received.items()), bits(&values[..len]));
        }
    }
    run::release_domain(run).expect("release");
}

/// A run of one worker with one environment and short episodes.
const ONE_WORKER: Limits = Limits {
    workers: 1,
    envs_per_worker: 1,
    max_episode_steps: 10,
    state_dim: 2,
    action_dim: 1,
    snapshot_bytes: 16,
};

/// The header of run `run`'s episode number `index`.
fn header_of(run: RunId) -> impl Fn(u64) -> EpisodeHeader + Copy + Send {
    move |index| EpisodeHeader {
        format: EPISODE_FORMAT,
        run_id: run.0,
        index,
        ..EpisodeHeader::default()
    }
}

/// The launcher continues every child with SIGCONT before it stops it with SIGTERM; a
/// worker waiting for room at a full learner must go on waiting through the SIGCONT (it
/// once failed in the moment between the two, and its run ended uncleanly).
#[test]
fn a_send_waiting_for_room_goes_on_waiting_through_a_sigcont() {
    use std::os::unix::thread::JoinHandleExt;
    let run = RunId::fresh();
    let names = ServiceNames::new(run);
    let limits = ONE_WORKER;
    let buffer = limits.episode_sizing().buffer;
    {
        let launcher = run::node(run, "launcher").expect("node");
        let services = RunServices::create(&launcher, &names, limits).expect("services");
        let learner = services.episodes.receiver().expect("receiver");
        let header = header_of(run);
        // The worker says when it has its sender and when the buffer is full; the main
        // thread, when the learner has looked (and so connected to that sender).
        let (worker_says, worker_said) = std::sync::mpsc::channel();
        let (learner_looked, looked) = std::sync::mpsc::channel::<()>();
        let worker = std::thread::spawn(move || {
            let node = run::node(run, "worker").expect("node");
            let channel = Channel::open(&node, names.episodes().expect("name")).expect("open");
            let sender = channel.sender(4).expect("sender");
            worker_says.send("made its sender").expect("main thread");
            looked.recv().expect("main thread");
            for i in 0..buffer as u64 {
                assert_eq!(sender.send_copy(header(i), &[0.0; 4]).expect("send"), 1);
            }
            worker_says.send("filled the buffer").expect("main thread");
            // The buffer is full: this one waits until the learner takes one.
            sender.send_copy(header(buffer as u64), &[0.0; 4])
        });
        assert_eq!(worker_said.recv(), Ok("made its sender"));
        assert!(learner.receive().expect("receive").is_none());
        learner_looked.send(()).expect("worker");
        assert_eq!(worker_said.recv(), Ok("filled the buffer"));
        // Past iceoryx2's yielding phase, into its sleeps, which a caught signal ends.
        std::thread::sleep(Duration::from_millis(300));
        for _ in 0..3 {
            // SAFETY: the thread is alive (joined below); SIGCONT has a handler
            // (iceoryx2's, installed with the node) and no other effect on a running thread.
            unsafe { libc::pthread_kill(worker.as_pthread_t(), libc::SIGCONT) };
            std::thread::sleep(Duration::from_millis(50));
        }
        assert!(!worker.is_finished(), "the send stopped waiting on SIGCONT");
        let mut indices = Vec::new();
        while indices.len() <= buffer {
            match learner.receive().expect("receive") {
                Some(arrival) => indices.push(arrival.expect("of this run").header().index),
                None => std::thread::sleep(Duration::from_millis(1)),
            }
        }
        assert_eq!(worker.join().expect("worker thread").expect("send"), 1);
        assert_eq!(indices, (0..=buffer as u64).collect::<Vec<_>>());
    }
    run::release_domain(run).expect("release");
}
