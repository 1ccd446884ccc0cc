//! One run's shared-memory world: its id, its iceoryx2 configuration, its nodes, and a
//! look at the files it left behind.
//!
//! Every file the run creates in `/dev/shm` and `/tmp/iceoryx2` starts with the run's own
//! prefix `iox2_gprl<run id>_`, so a run's leftovers can be found and checked.

use std::fmt;
use std::path::Path;
use std::str::FromStr;
use std::sync::atomic::{AtomicBool, AtomicI32, AtomicUsize, Ordering};

use iceoryx2::config::Config;
use iceoryx2::prelude::*;

use crate::WireError;

/// The identity of one run: 64 random bits, written as 16 hex digits.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct RunId(pub u64);

impl RunId {
    /// A fresh id: 64 bits from the kernel's random source (the clock and the process id
    /// mixed, should that fail), so two runs on one host never share a domain.
    pub fn fresh() -> Self {
        let mut bytes = [0u8; 8];
        // SAFETY: getrandom writes at most `bytes.len()` bytes into the buffer we own.
        let got = unsafe { libc::getrandom(bytes.as_mut_ptr().cast(), bytes.len(), 0) };
        if got == bytes.len() as isize {
            return Self(u64::from_ne_bytes(bytes));
        }
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64);
        let mixed =
            (nanos ^ (u64::from(std::process::id()) << 40)).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        Self(mixed ^ (mixed >> 29))
    }

    /// The prefix of every file this run creates.
    pub fn file_prefix(&self) -> String {
        format!("iox2_gprl{self}_")
    }
}

impl fmt::Display for RunId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:016x}", self.0)
    }
}

impl FromStr for RunId {
    type Err = WireError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        u64::from_str_radix(s, 16)
            .map(RunId)
            .map_err(|_| WireError::BadRunId(s.to_owned()))
    }
}

/// The iceoryx2 configuration every process of the run uses: the defaults with the run's
/// file prefix.
pub fn config(run: RunId) -> Result<Config, WireError> {
    let mut config = Config::default();
    config.global.prefix = FileName::new(run.file_prefix().as_bytes())
        .map_err(|e| WireError::ipc("build the run's file prefix", e))?;
    Ok(config)
}

/// A node of the run, named after its role (`learner`, `worker-3`, …). It handles SIGINT,
/// SIGTERM and SIGHUP (a closed terminal, a dropped SSH session): waits return, and loops
/// end, when any arrives ([`handle_stop_signals`]).
///
/// The launcher starts its children with these signals blocked (a stop request that came
/// before the node's handler existed would kill the process the hard way, leaving its
/// files); they are unblocked here, once the handler is in place, and one that arrived
/// meanwhile is delivered now.
pub fn node(run: RunId, role: &str) -> Result<Node<ipc::Service>, WireError> {
    let name = NodeName::new(role).map_err(|e| WireError::ipc("name the node", e))?;
    let node = NodeBuilder::new()
        .name(&name)
        .config(&config(run)?)
        .create::<ipc::Service>()
        .map_err(|e| WireError::ipc("create the node", e))?;
    restrict_to_owner(run);
    // iceoryx2 installs its signal handler on the first look for a termination request.
    stop_requested(&node);
    handle_stop_signals();
    set_termination_signals_blocked(false);
    Ok(node)
}

/// iceoryx2 creates the domain's node counter (`…node….global_mgmt` in `/dev/shm`)
/// readable and writable by every user, where the run's other files are the owner's
/// only: take the other users' access away, on every file of the run that has it.
fn restrict_to_owner(run: RunId) {
    use std::os::unix::fs::PermissionsExt;
    for path in leftover_files(run) {
        if let Ok(meta) = std::fs::symlink_metadata(&path) {
            if meta.is_file() && meta.permissions().mode() & 0o077 != 0 {
                // A file another process of the run already restricted, or removed, is fine.
                let _ = std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600));
            }
        }
    }
}

/// The first of SIGINT, SIGTERM and SIGHUP this process received (0: none yet).
static STOP_SIGNAL: AtomicI32 = AtomicI32::new(0);
/// The handlers of SIGINT and SIGTERM that [`handle_stop_signals`] replaced, where they
/// were functions (iceoryx2's, in a process with a node): each stop signal is passed on.
static PASSED_ON: [AtomicUsize; 2] = [AtomicUsize::new(0), AtomicUsize::new(0)];

extern "C" fn on_stop_signal(signal: libc::c_int) {
    let _ = STOP_SIGNAL.compare_exchange(0, signal, Ordering::Relaxed, Ordering::Relaxed);
    // iceoryx2 takes SIGINT and SIGTERM as a termination request (the node's waits
    // return); SIGHUP it does not know, so it is passed on as a SIGTERM.
    let (slot, passed) = if signal == libc::SIGINT {
        (0, libc::SIGINT)
    } else {
        (1, libc::SIGTERM)
    };
    let previous = PASSED_ON[slot].load(Ordering::Relaxed);
    if previous != 0 {
        // SAFETY: only a plain (one-argument) handler function that was installed for
        // this signal is stored (see `handle_stop_signals`); calling it is what the
        // kernel would have done.
        let handler = unsafe {
            std::mem::transmute::<*const (), extern "C" fn(libc::c_int)>(previous as *const ())
        };
        handler(passed);
    }
}

/// Record which stop signal arrives first ([`stop_signal`]): SIGINT, SIGTERM and SIGHUP
/// (a closed terminal, a dropped SSH session) no longer end the process at once, they
/// ask it to stop. In a process with a node the handlers iceoryx2 installed are kept
/// behind ours, so its waits still return on a stop. A process started to ignore SIGHUP
/// (`nohup`) goes on ignoring it. It may be called again (every node of a process does).
pub fn handle_stop_signals() {
    let ours = on_stop_signal as *const () as libc::sighandler_t;
    for signal in [libc::SIGINT, libc::SIGTERM, libc::SIGHUP] {
        // SAFETY: sigaction reads and writes the structs we own; the handler only
        // touches atomics and calls a handler the kernel could have called.
        unsafe {
            let mut action: libc::sigaction = std::mem::zeroed();
            action.sa_sigaction = ours;
            // No SA_RESTART, as iceoryx2 installs its own: a wait is interrupted.
            action.sa_flags = 0;
            libc::sigemptyset(&mut action.sa_mask);
            let mut previous: libc::sigaction = std::mem::zeroed();
            if libc::sigaction(signal, &action, &mut previous) != 0 {
                continue;
            }
            let handler = previous.sa_sigaction;
            if signal == libc::SIGHUP {
                if handler == libc::SIG_IGN {
                    libc::sigaction(signal, &previous, std::ptr::null_mut());
                }
            } else if handler != libc::SIG_DFL
                && handler != libc::SIG_IGN
                && handler != libc::SIG_ERR
                && handler != ours
                && previous.sa_flags & libc::SA_SIGINFO == 0
            {
                let slot = usize::from(signal != libc::SIGINT);
                PASSED_ON[slot].store(handler, Ordering::Relaxed);
            }
        }
    }
}

/// The stop signal that arrived first, by name (`SIGINT`, `SIGTERM`, `SIGHUP`), once
/// [`handle_stop_signals`] is in place; `None` while none has.
pub fn stop_signal() -> Option<&'static str> {
    match STOP_SIGNAL.load(Ordering::Relaxed) {
        0 => None,
        libc::SIGINT => Some("SIGINT"),
        libc::SIGHUP => Some("SIGHUP"),
        _ => Some("SIGTERM"),
    }
}

/// Block (or unblock) SIGINT, SIGTERM and SIGHUP for this thread and the processes it
/// starts.
pub fn set_termination_signals_blocked(blocked: bool) {
    // SAFETY: sigset operations on a local set; pthread_sigmask only changes this
    // thread's mask. Async-signal-safe, so it may also run between fork and exec.
    unsafe {
        let mut set: libc::sigset_t = std::mem::zeroed();
        libc::sigemptyset(&mut set);
        libc::sigaddset(&mut set, libc::SIGINT);
        libc::sigaddset(&mut set, libc::SIGTERM);
        libc::sigaddset(&mut set, libc::SIGHUP);
        let how = if blocked {
            libc::SIG_BLOCK
        } else {
            libc::SIG_UNBLOCK
        };
        libc::pthread_sigmask(how, &set, std::ptr::null_mut());
    }
}

/// The files of the run left in `/dev/shm` and `/tmp/iceoryx2` (recursively): empty after
/// a clean shutdown.
pub fn leftover_files(run: RunId) -> Vec<std::path::PathBuf> {
    let prefix = run.file_prefix();
    let mut found = Vec::new();
    collect_with_prefix(Path::new("/dev/shm"), &prefix, &mut found);
    collect_with_prefix(Path::new("/tmp/iceoryx2"), &prefix, &mut found);
    found
}

fn collect_with_prefix(dir: &Path, prefix: &str, found: &mut Vec<std::path::PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let path = entry.path();
        if entry.file_name().to_string_lossy().starts_with(prefix) {
            found.push(path.clone());
        }
        if entry.file_type().is_ok_and(|t| t.is_dir()) {
            collect_with_prefix(&path, prefix, found);
        }
    }
}

/// Remove what dead processes of the run left behind (a process killed by SIGKILL cannot
/// clean up; whoever notices its death must). Returns the number of dead nodes cleaned.
pub fn clean_dead_nodes(run: RunId) -> Result<usize, WireError> {
    let config = config(run)?;
    let mut cleaned = 0;
    Node::<ipc::Service>::list(&config, |state| {
        if let NodeState::Dead(view) = state {
            if view.try_remove_stale_resources().is_ok() {
                cleaned += 1;
            }
        }
        CallbackProgression::Continue
    })
    .map_err(|e| WireError::ipc("list the run's nodes", e))?;
    Ok(cleaned)
}

/// Files younger than this are never treated as a dead run's: a launcher that has just
/// created its domain may not have registered its node yet.
const STALE_AFTER: std::time::Duration = std::time::Duration::from_secs(2);

/// Remove the files of other runs whose processes are all dead (a launcher killed with
/// SIGKILL cannot clean up; the next launcher on the host does). A run with any node that
/// is not provably dead, or with a file younger than two seconds, is left alone. Returns
/// the runs cleaned.
pub fn clean_stale_runs(except: RunId) -> Result<Vec<RunId>, WireError> {
    let mut files = Vec::new();
    collect_with_prefix(Path::new("/dev/shm"), "iox2_gprl", &mut files);
    collect_with_prefix(Path::new("/tmp/iceoryx2"), "iox2_gprl", &mut files);
    let mut runs: Vec<RunId> = files.iter().filter_map(|path| run_of_file(path)).collect();
    runs.sort_by_key(|run| run.0);
    runs.dedup();
    let mut cleaned = Vec::new();
    for run in runs.into_iter().filter(|&run| run != except) {
        let files = leftover_files(run);
        let young = files.iter().any(|path| {
            std::fs::metadata(path)
                .and_then(|m| m.modified())
                .ok()
                .and_then(|t| t.elapsed().ok())
                .is_none_or(|age| age < STALE_AFTER)
        });
        if !young && clean_dead_run(run)? {
            cleaned.push(run);
        }
    }
    Ok(cleaned)
}

/// Remove every file of `run` if all its processes are dead (the run a resumed launcher
/// continues, for one: it knows that run ended). Returns whether it did.
pub fn clean_dead_run(run: RunId) -> Result<bool, WireError> {
    if !all_nodes_dead(run)? {
        return Ok(false);
    }
    clean_dead_nodes(run)?;
    release_domain(run)?;
    for path in leftover_files(run) {
        // Directories of the run hold only its own files; what is gone already is fine.
        let _ = std::fs::remove_file(&path).or_else(|_| std::fs::remove_dir_all(&path));
    }
    Ok(true)
}

/// The run a file named `iox2_gprl<16 hex digits>_…` belongs to.
fn run_of_file(path: &Path) -> Option<RunId> {
    let name = path.file_name()?.to_str()?;
    let digits = name.strip_prefix("iox2_gprl")?.get(..16)?;
    name.get(9 + 16..)?.starts_with('_').then_some(())?;
    digits.parse().ok()
}

fn all_nodes_dead(run: RunId) -> Result<bool, WireError> {
    let config = config(run)?;
    let mut all_dead = true;
    Node::<ipc::Service>::list(&config, |state| {
        if !matches!(state, NodeState::Dead(_)) {
            all_dead = false;
        }
        CallbackProgression::Continue
    })
    .map_err(|e| WireError::ipc("list a run's nodes", e))?;
    Ok(all_dead)
}

/// Remove the run's node counter (iceoryx2 keeps one persistent segment per domain, and
/// the run's prefix makes a domain of its own). Call only after every process of the run
/// has exited: the launcher does, after it has reaped its children.
pub fn release_domain(run: RunId) -> Result<(), WireError> {
    let config = config(run)?;
    // SAFETY: iceoryx2 requires that no process uses the domain any more; the caller
    // guarantees it, and the run prefix keeps every other run out of this domain.
    unsafe { iceoryx2::testing::remove_global_mgmt_segment::<ipc::Service>(&config) }.map_err(
        |e| WireError::Ipc {
            action: "remove the run's node counter",
            detail: format!("{e:?}"),
        },
    )?;
    Ok(())
}

/// Set once a termination request was seen: iceoryx2 reports each signal only once.
static STOP_SEEN: AtomicBool = AtomicBool::new(false);

/// Whether SIGINT, SIGTERM or SIGHUP has arrived (the node's signal handler records them). Once
/// true, it stays true.
pub fn stop_requested(node: &Node<ipc::Service>) -> bool {
    if STOP_SEEN.load(Ordering::Relaxed) || STOP_SIGNAL.load(Ordering::Relaxed) != 0 {
        return true;
    }
    let requested = node.wait(std::time::Duration::ZERO).is_err();
    if requested {
        STOP_SEEN.store(true, Ordering::Relaxed);
    }
    requested
}

/// [`stop_requested`], looked at only every 64th call of a busy loop (the check is a
/// system call; a busy loop needs it only a few times per second).
pub fn stop_requested_every(node: &Node<ipc::Service>, count: u64) -> bool {
    count % 64 == 0 && stop_requested(node)
}
