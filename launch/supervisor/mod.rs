//! The service processes of a run: how the launcher starts them (as children of its own
//! executable, with the arguments in [`ServiceArgs`]), watches them, and stops them.
//!
//! Every child is reaped: a child that is not waited for stays a zombie, and iceoryx2
//! never sees a zombie's node as dead. Children run in their own process group, so a
//! Ctrl-C reaches only the launcher, which then stops them in order (workers first, so
//! the learner can count everything they sent). Each child also asks the kernel for
//! SIGTERM when the launcher dies (`PR_SET_PDEATHSIG`), so none outlives a killed launcher.

pub mod cpu;
mod fleet;
#[cfg(feature = "bridge")]
pub mod join;
pub mod remote;
pub mod run;
mod tally;

use std::fmt::Display;
use std::os::unix::process::CommandExt;
use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::Args;
use gprl_wire::RunId;

use crate::config::{self, Overrides, RunConfig};

/// The arguments every service subcommand takes (`gprl sim|worker|learner`).
#[derive(Args, Clone, Debug)]
pub struct ServiceArgs {
    /// The run's id (16 hex digits): it names the run's services and files.
    #[arg(long)]
    pub run_id: String,
    /// The run's resolved configuration (the `config.toml` in its output directory).
    #[arg(long)]
    pub config: PathBuf,
    /// Microseconds to poll for the next message before sleeping on an event.
    #[arg(long, default_value_t = 20)]
    pub spin_us: u64,
}

impl ServiceArgs {
    pub fn run(&self) -> Result<RunId> {
        self.run_id.parse().context("--run-id")
    }

    pub fn resolved_config(&self) -> Result<RunConfig> {
        config::resolve(&self.config.to_string_lossy(), &Overrides::default())
    }

    pub fn spin(&self) -> Duration {
        Duration::from_micros(self.spin_us)
    }

    fn to_args(&self) -> Vec<String> {
        vec![
            "--run-id".into(),
            self.run_id.clone(),
            "--config".into(),
            self.config.to_string_lossy().into_owned(),
            "--spin-us".into(),
            self.spin_us.to_string(),
        ]
    }
}

/// One running service process.
struct Service<R> {
    role: R,
    child: Child,
}

impl<R: Display> Service<R> {
    /// Record the child's CPU time in `ledger` if it has exited (it is about to be reaped);
    /// with `block`, wait for it to exit first.
    fn account_exit(&self, ledger: &mut Vec<cpu::ProcessCpu>, block: bool) {
        let pid = self.child.id();
        let exited = if block {
            cpu::wait_exited(pid)
        } else {
            cpu::has_exited(pid)
        };
        if let Some(times) = exited.then(|| cpu::of_process(pid)).flatten() {
            ledger.push(cpu::ProcessCpu {
                role: self.role.to_string(),
                pid,
                // The clock ticks are 10 ms: three decimals say all there is.
                cpu_s: (times.total_s() * 1e3).round() / 1e3,
                user_s: times.user_s,
                system_s: times.system_s,
            });
        }
    }
}

/// A child that exited.
#[derive(Debug)]
pub struct Exit<R> {
    pub role: R,
    pub status: ExitStatus,
}

/// The children of one run, each known by its role `R` (what it is to the caller).
pub struct Children<R: Display = String> {
    run: RunId,
    services: Vec<Service<R>>,
    /// How long a child gets to stop after SIGTERM before it is killed.
    grace: Duration,
    /// The CPU time of every child reaped so far.
    reaped_cpu: Vec<cpu::ProcessCpu>,
}

impl<R: Display> Children<R> {
    pub fn new(run: RunId, grace: Duration) -> Self {
        Self {
            run,
            services: Vec::new(),
            grace,
            reaped_cpu: Vec::new(),
        }
    }

    /// The CPU time of every child reaped so far, in the order they were reaped.
    pub fn reaped_cpu(&self) -> &[cpu::ProcessCpu] {
        &self.reaped_cpu
    }

    /// Start `gprl <subcommand> <service args> <extra>` as a child named `role`
    /// (`subcommand` may be several words, e.g. `bench helper`).
    pub fn spawn(
        &mut self,
        role: R,
        subcommand: &str,
        service: &ServiceArgs,
        extra: &[String],
    ) -> Result<()> {
        let exe = std::env::current_exe().context("find the gprl executable")?;
        let launcher = std::process::id() as libc::pid_t;
        let mut command = Command::new(exe);
        command
            .args(subcommand.split_whitespace())
            .args(service.to_args())
            .args(extra)
            .process_group(0);
        // SAFETY: the closure runs in the child between fork and exec and calls only
        // async-signal-safe functions (sigprocmask, prctl, getppid, _exit).
        unsafe {
            command.pre_exec(move || {
                // Until the child's node installs its handler (see `wire::run::node`).
                gprl_wire::run::set_termination_signals_blocked(true);
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
                // The launcher may have died before prctl took effect.
                if libc::getppid() != launcher {
                    libc::_exit(1);
                }
                Ok(())
            });
        }
        let child = command
            .spawn()
            .with_context(|| format!("start the {role}"))?;
        self.services.push(Service { role, child });
        Ok(())
    }

    /// The process ids of the running children (`gprl bench bridge` reads their CPU time).
    #[cfg(feature = "bridge")]
    pub fn pids(&self) -> Vec<u32> {
        self.services.iter().map(|s| s.child.id()).collect()
    }

    /// Reap the children that exited since the last look; they are no longer children.
    pub fn reap(&mut self) -> Result<Vec<Exit<R>>> {
        let mut exits = Vec::new();
        let mut index = 0;
        while index < self.services.len() {
            let service = &mut self.services[index];
            service.account_exit(&mut self.reaped_cpu, false);
            let waited = service.child.try_wait();
            match waited.with_context(|| format!("wait for the {}", service.role))? {
                Some(status) => exits.push(Exit {
                    role: self.services.remove(index).role,
                    status,
                }),
                None => index += 1,
            }
        }
        Ok(exits)
    }

    /// Stop every child.
    pub fn stop_all(&mut self) -> Vec<String> {
        self.stop_where(|_| true)
    }

    /// Stop the children whose role `chosen` picks: SIGTERM (after SIGCONT to a stopped
    /// one), wait up to the grace period, then SIGKILL; every one is reaped. Returns the ones that did not exit cleanly.
    pub fn stop_where(&mut self, chosen: impl Fn(&R) -> bool) -> Vec<String> {
        self.stop_where_within(chosen, self.grace)
    }

    /// [`Self::stop_where`] with a grace period of its own (a bridge that waits for its
    /// rollout hosts to close needs longer than a worker).
    pub fn stop_where_within(
        &mut self,
        chosen: impl Fn(&R) -> bool,
        grace: Duration,
    ) -> Vec<String> {
        let (stopping, staying): (Vec<_>, Vec<_>) =
            self.services.drain(..).partition(|s| chosen(&s.role));
        self.services = staying;
        // A child stopped by SIGSTOP (a debugger, a chaos test) would sit on its SIGTERM
        // until killed: every child is continued first. Not only those whose state reads
        // stopped: a SIGSTOP sent a moment ago to a child that has not run since is still
        // pending, its state reads running, and it would stop after the SIGTERM; a SIGCONT
        // discards a pending stop. One that was stopped is given a moment, because
        // iceoryx2 keeps only the last signal a process caught, and a SIGCONT handled
        // after the SIGTERM would hide the stop request from iceoryx2's own waits.
        let mut continued = false;
        for service in &stopping {
            continued |= cpu::is_stopped(service.child.id());
            signal(&service.child, libc::SIGCONT);
        }
        if continued {
            std::thread::sleep(Duration::from_millis(100));
        }
        for service in &stopping {
            signal(&service.child, libc::SIGTERM);
        }
        let deadline = Instant::now() + grace;
        let mut unclean = Vec::new();
        for mut service in stopping {
            let status = loop {
                service.account_exit(&mut self.reaped_cpu, false);
                match service.child.try_wait() {
                    Ok(Some(status)) => break Some(status),
                    Ok(None) if Instant::now() < deadline => {
                        std::thread::sleep(Duration::from_millis(5))
                    }
                    Ok(None) | Err(_) => {
                        let _ = service.child.kill();
                        service.account_exit(&mut self.reaped_cpu, true);
                        break service.child.wait().ok();
                    }
                }
            };
            if !status.is_some_and(|s| s.success()) {
                unclean.push(format!(
                    "{} ({})",
                    service.role,
                    status.map_or("lost".into(), |s| s.to_string())
                ));
            }
        }
        unclean
    }
}

impl<R: Display> Drop for Children<R> {
    /// Nothing outlives the launcher, whatever path it leaves by; and what a killed child
    /// could not remove is removed here, while the launcher still holds the services
    /// (declare `Children` after the services, so it is dropped first).
    fn drop(&mut self) {
        self.stop_all();
        if let Err(err) = gprl_wire::run::clean_dead_nodes(self.run) {
            eprintln!("warning: could not clean up after dead services: {err}");
        }
    }
}

fn signal(child: &Child, signal: libc::c_int) {
    if let Ok(pid) = libc::pid_t::try_from(child.id()) {
        // SAFETY: kill has no memory-safety preconditions; the pid is our unreaped child.
        unsafe { libc::kill(pid, signal) };
    }
}
