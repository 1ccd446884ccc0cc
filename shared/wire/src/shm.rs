//! The shared memory a run will take, worked out before any service exists.
//!
//! iceoryx2 maps its segments sparse and touches pages as samples are written, so a run
//! whose need exceeds the free space in `/dev/shm` would start and then die of SIGBUS
//! once it first writes past it. [`crate::services::RunServices::create`] refuses such a
//! run with what to change ([`check`]).

use crate::messages::{
    EpisodeHeader, LearnerReport, ReportHeader, SimHeader, SnapshotHeader, WorkerReport,
};
use crate::sizing::{Limits, Sizing};
use crate::WireError;

/// Samples a publisher may hold loaned at once (iceoryx2's default, which every sender
/// keeps).
const PUBLISHER_LOANS: u128 = 2;
/// Bytes beside the data segments: each service's static and dynamic configuration, its
/// event service, and a connection file per publisher-subscriber pair. Measured: a 4-worker
/// run has about 360 kB of them.
const FIXED_OVERHEAD: u128 = 128 * 1024;
const PER_WORKER_OVERHEAD: u128 = 64 * 1024;

/// Bytes of the data segment of one publisher whose samples take `sample` bytes each:
/// iceoryx2 preallocates a sample for every place one can be (every subscriber's buffer
/// and borrowed samples, the history, the publisher's own loans).
pub fn segment(sizing: &Sizing, sample: u128) -> u128 {
    let samples = sizing.subscribers as u128 * (sizing.buffer + sizing.borrowed) as u128
        + sizing.history as u128
        + PUBLISHER_LOANS;
    samples * sample
}

/// Bytes of one sample of `items` values of type `T` behind a user header `H`, laid out
/// as iceoryx2 does: its own header, the user header, the payload, each aligned.
pub fn sample_bytes<T, H>(items: u128) -> u128 {
    let align = |n: u128, to: usize| n.div_ceil(to as u128) * to as u128;
    let header = std::mem::size_of::<iceoryx2::service::header::publish_subscribe::Header>();
    let max_align = std::mem::align_of::<T>()
        .max(std::mem::align_of::<H>())
        .max(8);
    let headers =
        align(header as u128, std::mem::align_of::<H>()) + std::mem::size_of::<H>() as u128;
    let payload = align(headers, std::mem::align_of::<T>())
        + align(std::mem::size_of::<T>() as u128, std::mem::align_of::<T>()) * items;
    align(payload, max_align)
}

/// Bytes of shared memory (apparent file sizes in `/dev/shm`) the run's services take
/// once every process holds its ports, each sender made for its largest sample.
pub fn need(limits: &Limits) -> u64 {
    let workers = u128::from(limits.workers);
    let episode = limits.episode_values() as u128;
    let sim = limits.sim_layout();
    let (requests, responses) = (sim.request_values() as u128, sim.response_values() as u128);
    // (publishers, their sizing, bytes of one sample)
    let segments = [
        (
            workers,
            limits.episode_sizing(),
            sample_bytes::<f64, EpisodeHeader>(episode),
        ),
        (
            1,
            limits.snapshot_sizing(),
            sample_bytes::<u8, SnapshotHeader>(limits.snapshot_sample_bytes().max(1) as u128),
        ),
        (
            workers,
            limits.sim_line_sizing(),
            sample_bytes::<f64, SimHeader>(requests),
        ),
        (
            workers,
            limits.sim_line_sizing(),
            sample_bytes::<f64, SimHeader>(responses),
        ),
        (
            1,
            limits.learner_report_sizing(),
            sample_bytes::<LearnerReport, ReportHeader>(1),
        ),
        (
            workers,
            limits.worker_report_sizing(),
            sample_bytes::<WorkerReport, ReportHeader>(1),
        ),
    ];
    let data: u128 = segments
        .iter()
        .map(|(publishers, sizing, sample)| publishers * segment(sizing, *sample))
        .sum();
    let need = data + FIXED_OVERHEAD + workers * PER_WORKER_OVERHEAD;
    u64::try_from(need).unwrap_or(u64::MAX)
}

/// Refuse a run that needs `need` bytes of shared memory where only `free` are free, with
/// a message that says what to change.
pub fn check(limits: &Limits, need: u64, free: u64) -> Result<(), WireError> {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ports::{Channel, RunNode};
    use crate::run::{self, RunId};
    use crate::services::{RunServices, ServiceNames};

    const LIMITS: Limits = Limits {
        workers: 3,
        envs_per_worker: 5,
        max_episode_steps: 200,
        state_dim: 2,
        action_dim: 1,
        snapshot_bytes: 1 << 16,
    };

    #[test]
    fn a_run_that_fits_passes_and_one_that_does_not_is_told_what_to_change() {
        assert!(check(&LIMITS, 10 << 20, 10 << 20).is_ok());
        let refused = check(&LIMITS, 100 << 20, 30 << 20).expect_err("too big");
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
    fn the_need_grows_with_workers_environments_episode_length_and_snapshots() {
        let base = need(&LIMITS);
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
            Limits {
                snapshot_bytes: 2 << 20,
                ..LIMITS
            },
            Limits {
                state_dim: 17,
                ..LIMITS
            },
            Limits {
                action_dim: 6,
                ..LIMITS
            },
        ] {
            assert!(need(&bigger) > base, "{bigger:?}");
        }
        // Absurd configurations saturate instead of overflowing.
        let absurd = Limits {
            workers: u32::MAX,
            envs_per_worker: u32::MAX,
            max_episode_steps: usize::MAX,
            state_dim: usize::MAX,
            action_dim: usize::MAX,
            snapshot_bytes: usize::MAX,
        };
        assert_eq!(need(&absurd), u64::MAX);
    }

    /// Run `test` with a fresh run's node and names, then check that the run left nothing.
    pub(crate) fn in_a_run(test: impl FnOnce(RunId, &RunNode, &ServiceNames)) {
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

    /// Open every port every process of a run with `limits` opens, each sender made for
    /// its largest sample, and compare the files with the estimate.
    fn estimate_covers_the_run(limits: Limits) {
        in_a_run(|run, node, names| {
            let services = RunServices::create(node, names, limits).expect("services");
            let episode = limits.episode_values();
            let sim = limits.sim_layout();
            let mut ports: Vec<Box<dyn std::any::Any>> = Vec::new();
            for (requests, responses) in &services.sims {
                let (request, response) = (sim.request_values(), sim.response_values());
                ports.push(Box::new(requests.sender(request).expect("sender")));
                ports.push(Box::new(requests.receiver().expect("receiver")));
                ports.push(Box::new(responses.sender(response).expect("sender")));
                ports.push(Box::new(responses.receiver().expect("receiver")));
                ports.push(Box::new(services.episodes.sender(episode).expect("sender")));
                ports.push(Box::new(services.snapshots.receiver().expect("receiver")));
                ports.push(Box::new(services.worker_reports.sender(1).expect("sender")));
            }
            ports.push(Box::new(services.episodes.receiver().expect("receiver")));
            ports.push(Box::new(
                services
                    .snapshots
                    .sender(limits.snapshot_sample_bytes())
                    .expect("sender"),
            ));
            ports.push(Box::new(
                services.worker_reports.receiver().expect("receiver"),
            ));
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
            let estimate = need(&limits);
            assert!(estimate >= taken, "estimate {estimate} < taken {taken}");
            assert!(
                (estimate as f64) < 1.3 * taken as f64,
                "estimate {estimate} is far above taken {taken}"
            );
            drop(ports);
        });
    }

    #[test]
    fn the_estimate_covers_what_the_services_take_without_doubling_it() {
        estimate_covers_the_run(LIMITS);
        // HalfCheetah's dimensions.
        estimate_covers_the_run(Limits {
            state_dim: 17,
            action_dim: 6,
            ..LIMITS
        });
    }

    #[test]
    fn the_estimate_holds_for_gp_q_at_budget_2000_and_for_reinforce() {
        use crate::codec::snapshot_capacity;
        use gprl_rl::algorithms::{gp_q, reinforce};
        use gprl_rl::envs::{mountain_car, pole};

        let car = mountain_car::MountainCar::new(&mountain_car::Config::default());
        let config = gp_q::Config {
            budget: 2000,
            ..gp_q::Config::default()
        };
        let gp_q = gp_q::GpQ::new(&config, &car).expect("valid");
        let largest = snapshot_capacity(&gp_q).expect("encodes");
        // 2000 basis vectors: C and Q packed, 2 × 2000·2001/2 values of 8 bytes.
        assert!(largest > 32_000_000, "{largest}");
        estimate_covers_the_run(Limits {
            snapshot_bytes: largest,
            ..LIMITS
        });

        let pole = pole::Pole::new(pole::Config::default());
        let reinforce =
            reinforce::Reinforce::new(&reinforce::Config::default(), &pole).expect("valid");
        let smallest = snapshot_capacity(&reinforce).expect("encodes");
        assert!(smallest < 1024, "{smallest}");
        estimate_covers_the_run(Limits {
            snapshot_bytes: smallest,
            ..LIMITS
        });
    }

    #[test]
    fn an_absurdly_large_run_is_refused_before_any_service_exists() {
        in_a_run(|_, node, names| {
            let limits = Limits {
                workers: 2,
                envs_per_worker: 1_000_000_000,
                ..LIMITS
            };
            let refused = RunServices::create(node, names, limits).expect_err("refused");
            assert!(
                matches!(refused, WireError::SharedMemoryTooSmall { .. }),
                "{refused}"
            );
            assert!(refused
                .to_string()
                .contains("run.envs_per_worker = 1000000000"));
            let episodes = names.episodes().expect("name");
            assert!(
                Channel::open(node, episodes).is_err(),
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
