//! `gprl join`: a rollout host's launcher. It asks the learner host for a place in its
//! run (the run's id, its resolved configuration, this host's worker numbers), makes an
//! iceoryx2 domain of its own (a run id of its own: its own file prefix and service names,
//! so two hosts on one machine meet only through the network), starts its bridge and a
//! simulator and worker per worker number, and ends with the run:
//!
//! - the learner host says stop: the workers and simulators stop, then the bridge, which
//!   forwards what they still sent and sends the host's closing report; exit 0;
//! - the learner host says its run failed (a service died too often there, …): the same
//!   stop, then exit 1 with the learner host's reason;
//! - the learner host goes away (its liveliness token lapses: at once when its
//!   connection closes, after the session lease of 10 s when it falls silent):
//!   everything stops, the host's files are removed, exit 1;
//! - a service of this host dies: the host stops the others in order (its bridge's
//!   closing report frees its workers' numbers at the learner host) and joins again, as
//!   a host started anew would: free worker numbers, a domain of its own, the latest
//!   snapshot. Three deaths within ten seconds, as for the learner host's services, stop
//!   it (exit 1), and so does any death in a `--deterministic` run, whose schedule has no
//!   place for a new worker.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use gprl_bridge::codec::Welcome;
use gprl_bridge::joining::{Membership, RunEnd, RunWatch};
use gprl_bridge::network::Endpoint;
use gprl_bridge::BridgeError;
use gprl_wire::messages::incarnation_of;
use gprl_wire::{run as wire_run, RunId, RunServices, ServiceNames};

use super::fleet::{Deaths, Role, FAULT_WINDOW, GRACE, MAX_DEATHS};
use super::run::{limits_of, RUN_ID_FILE};
use super::{Children, ServiceArgs};
use crate::commands::bridge::{credentials, endpoint};
use crate::commands::join::JoinArgs;
use crate::config::{self, Overrides};
use crate::exit::bad_input;

/// How long the bridge may take to forward the last episodes and report.
const BRIDGE_GRACE: Duration = Duration::from_secs(5);
const TICK: Duration = Duration::from_millis(50);
/// How long one request of a host joining again waits for an answer.
const ASK_AGAIN_FOR: Duration = Duration::from_secs(2);
/// The file with the learner host's run id (this host's own is in `run_id`).
const LEARNER_RUN_FILE: &str = "learner_run_id";

pub fn join(args: &JoinArgs) -> Result<()> {
    let learner = endpoint(&args.endpoint)?;
    if args.workers == 0 {
        return Err(bad_input("--workers: at least 1"));
    }
    let auth = credentials(args.auth.as_deref(), false)?;
    let patience = Duration::from_secs(args.patience_s);
    let membership = Membership::connect(&learner, auth.as_ref(), patience)
        .with_context(|| format!("connect to {learner}"))?;
    let mut deaths = Deaths::default();
    // Watched from the first place on: the run may end while this host joins again.
    let mut watch: Option<RunWatch> = None;
    let mut out = args.out.clone();
    loop {
        let welcome = match ask_for_a_place(&membership, &learner, args, patience, watch.as_mut())?
        {
            Answer::Place(welcome) => welcome,
            Answer::RunEnded(end) => return say_end(end, None),
        };
        let run: RunId = welcome
            .run_id
            .parse()
            .context("the learner host's run id")?;
        let watch = match &mut watch {
            Some(watch) => watch,
            None => watch.insert(membership.watch(run)?),
        };
        // One directory for the whole `gprl join`, named after its first place.
        let out = out
            .get_or_insert_with(|| {
                PathBuf::from(format!("runs/join-{}-host{}", welcome.run_id, welcome.host))
            })
            .clone();
        let (config, host) = take_place(&welcome, run, args, &out)?;
        let result = supervise(&config, &host, watch);
        let cleaned = wire_run::clean_dead_nodes(host.local)
            .and_then(|_| wire_run::release_domain(host.local));
        let outcome = result?;
        cleaned.context("clean up this host's shared memory")?;
        match outcome {
            Outcome::Ended(end) => return say_end(end, Some(host.number)),
            Outcome::Died(death) if config.run.deterministic => bail!(
                "{death}: stopped this host (a --deterministic run's schedule cannot take a \
                 new worker)"
            ),
            Outcome::Died(death) if deaths.one_too_many() => bail!(
                "{death}: stopped this host ({MAX_DEATHS} deaths within {} s)",
                FAULT_WINDOW.as_secs()
            ),
            Outcome::Died(death) => {
                eprintln!("{death}: stopped this host's services; joining again");
            }
        }
    }
}

/// `gprl join`'s end, after the run's end (`host`: the number this host had then).
fn say_end(end: RunEnd, host: Option<u32>) -> Result<()> {
    match end {
        RunEnd::Stopped => {
            match host {
                Some(number) => eprintln!("host {number}: the run ended"),
                None => eprintln!("the run ended while this host joined again"),
            }
            Ok(())
        }
        RunEnd::LearnerGone => {
            bail!("the learner host is gone: stopped this host's services and removed their files")
        }
        RunEnd::Failed(reason) => {
            bail!("the run failed on the learner host ({reason}): stopped this host's services")
        }
    }
}

/// What a request for a place in the run brought.
enum Answer {
    Place(Welcome),
    /// The run ended while this host asked again.
    RunEnded(RunEnd),
}

/// Ask the learner host for a place in its run. A host joining again after a death (it
/// watches the run already) asks until its old workers' numbers are free again (the
/// learner host frees them when the old bridge's liveliness token goes, which may reach
/// it after the new request), or until the run ends.
fn ask_for_a_place(
    membership: &Membership,
    learner: &Endpoint,
    args: &JoinArgs,
    patience: Duration,
    watch: Option<&mut RunWatch>,
) -> Result<Answer> {
    let Some(watch) = watch else {
        return match membership.join(learner, args.workers, patience) {
            Err(BridgeError::Refused(reason)) => {
                Err(bad_input(format!("the learner host refused: {reason}")))
            }
            other => Ok(Answer::Place(other?)),
        };
    };
    // Again: in short tries, so that the run's end is seen between them.
    let deadline = Instant::now() + patience;
    loop {
        if let Some(end) = watch.ended()? {
            return Ok(Answer::RunEnded(end));
        }
        match membership.join(learner, args.workers, ASK_AGAIN_FOR) {
            Err(BridgeError::Refused(reason)) if Instant::now() < deadline => {
                eprintln!("the learner host refused ({reason}); asking again");
                std::thread::sleep(Duration::from_millis(200));
            }
            Err(BridgeError::NoAnswer(_)) if Instant::now() < deadline => {}
            Err(BridgeError::Refused(reason)) => {
                return Err(bad_input(format!("the learner host refused: {reason}")))
            }
            other => return Ok(Answer::Place(other?)),
        }
    }
}

/// Write what the learner host gave into `out` (its configuration as received and as
/// run, its run id, this host's own domain's id) and make this host's part of the run.
fn take_place(
    welcome: &Welcome,
    run: RunId,
    args: &JoinArgs,
    out: &Path,
) -> Result<(config::RunConfig, Host)> {
    std::fs::create_dir_all(out).with_context(|| format!("create {}", out.display()))?;
    // The learner host's configuration, with this host's own layout.
    let received = out.join("learner-config.toml");
    std::fs::write(&received, &welcome.config_toml)
        .with_context(|| format!("write {}", received.display()))?;
    let overrides = Overrides {
        envs_per_worker: args.envs_per_worker,
        ..Overrides::default()
    };
    let mut config = config::resolve(&received.to_string_lossy(), &overrides)?;
    config.preset = welcome.preset.clone();
    let config_path = out.join("config.toml");
    std::fs::write(&config_path, config.to_toml()?)
        .with_context(|| format!("write {}", config_path.display()))?;
    eprintln!(
        "joined run {run} of {} as host {} with workers {:?}",
        welcome.preset, welcome.host, welcome.workers
    );

    // A domain of its own for each place: `run_id` names the current one.
    let local = RunId::fresh();
    std::fs::write(out.join(RUN_ID_FILE), format!("{local}\n"))
        .with_context(|| format!("write {}", out.join(RUN_ID_FILE).display()))?;
    std::fs::write(out.join(LEARNER_RUN_FILE), format!("{run}\n"))
        .with_context(|| format!("write {}", out.join(LEARNER_RUN_FILE).display()))?;
    let host = Host {
        learner_run: run,
        local,
        number: welcome.host,
        workers: welcome
            .workers
            .iter()
            .copied()
            .zip(welcome.first_episodes.iter().copied())
            .collect(),
        endpoint: args.endpoint.clone(),
        auth: args.auth.clone(),
        config_path,
    };
    Ok((config, host))
}

/// How this host's part of the run ended.
enum Outcome {
    Ended(RunEnd),
    /// One of its services died (what died, and how): the others were stopped in order.
    Died(String),
}

/// This host's part of the run.
struct Host {
    learner_run: RunId,
    local: RunId,
    number: u32,
    /// Its worker numbers, each with where its episode indices start.
    workers: Vec<(u32, u64)>,
    endpoint: String,
    auth: Option<PathBuf>,
    config_path: PathBuf,
}

fn supervise(config: &config::RunConfig, host: &Host, watch: &mut RunWatch) -> Result<Outcome> {
    let node = wire_run::node(host.local, "launcher")?;
    let services = RunServices::create(&node, &ServiceNames::new(host.local), limits_of(config)?)
        .context("create this host's services")?;
    let service = ServiceArgs {
        run_id: host.local.to_string(),
        config: host.config_path.clone(),
        spin_us: 20,
    };
    let mut children: Children<Role> = Children::new(host.local, GRACE);
    let mut bridge_args = vec![
        "--learner-run".into(),
        host.learner_run.to_string(),
        "--host".into(),
        host.number.to_string(),
        "--connect".into(),
        host.endpoint.clone(),
    ];
    if let Some(auth) = &host.auth {
        bridge_args.extend(["--auth".into(), path_arg(auth)]);
    }
    children.spawn(Role::Bridge, "bridge rollout", &service, &bridge_args)?;
    for &(worker, first_episode) in &host.workers {
        let which = vec!["--worker".into(), worker.to_string()];
        let mut sim_args = which.clone();
        sim_args.extend(["--first-episode".into(), first_episode.to_string()]);
        children.spawn(Role::Simulator(worker), "sim", &service, &sim_args)?;
        // The learner host numbers a slot's joins in the episode range it gives it: a
        // rejoined slot is a new incarnation, whose share replaces its predecessor's
        // (docs/design.md §3.2).
        let mut worker_args = which;
        worker_args.extend([
            "--incarnation".into(),
            incarnation_of(first_episode).to_string(),
        ]);
        children.spawn(Role::Worker(worker), "worker", &service, &worker_args)?;
    }
    let outcome = loop {
        if let Some(end) = watch.ended()? {
            break Outcome::Ended(end);
        }
        if let Some(exit) = children.reap()?.into_iter().next() {
            break Outcome::Died(format!(
                "the {} of host {} died ({})",
                exit.role, host.number, exit.status
            ));
        }
        if wire_run::stop_requested(&node) {
            bail!("interrupted: stopped this host's services");
        }
        std::thread::sleep(TICK);
    };
    // Workers first, so that the bridge forwards everything they sent before it closes
    // (and, after a death, its host's closing report, which frees its workers' numbers).
    let mut unclean = children.stop_where(|role| matches!(role, Role::Worker(_)));
    unclean.extend(children.stop_where(|role| matches!(role, Role::Simulator(_))));
    unclean.extend(children.stop_where_within(|role| *role == Role::Bridge, BRIDGE_GRACE));
    drop(children);
    drop(services);
    let end = match outcome {
        Outcome::Died(death) if unclean.is_empty() => return Ok(Outcome::Died(death)),
        Outcome::Died(death) => {
            let unclean = unclean.join(", ");
            return Ok(Outcome::Died(format!(
                "{death}; {unclean} did not stop cleanly"
            )));
        }
        Outcome::Ended(end) => end,
    };
    if end == RunEnd::Stopped && !unclean.is_empty() {
        // A bridge blocked on a learner host that went away while this host stopped (it
        // said stop and then failed) cannot finish forwarding: the reason is the learner
        // host's going.
        if watch.learner_gone()? {
            return Ok(Outcome::Ended(RunEnd::LearnerGone));
        }
        bail!("services did not stop cleanly: {}", unclean.join(", "));
    }
    Ok(Outcome::Ended(end))
}

fn path_arg(path: &Path) -> String {
    path.to_string_lossy().into_owned()
}
