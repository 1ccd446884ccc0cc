//! CPU seconds per child process, read just before the child is reaped.
//!
//! Once a child has exited and before it is waited for, its `/proc/PID/stat` still holds
//! the user and system time of all its threads; waiting for it discards them. So the
//! launcher asks `waitid(…, WNOWAIT)` whether a child has exited, reads the times, and only
//! then reaps it. A replaced child is counted as one more entry of its role.

use std::fs;

use serde::Serialize;

/// The CPU time one process used over its life.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct CpuTimes {
    pub user_s: f64,
    pub system_s: f64,
}

impl CpuTimes {
    pub fn total_s(&self) -> f64 {
        self.user_s + self.system_s
    }
}

/// One child process's CPU time, by the role it had in the run.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ProcessCpu {
    pub role: String,
    pub pid: u32,
    /// User plus system time.
    pub cpu_s: f64,
    pub user_s: f64,
    pub system_s: f64,
}

/// Where the CPU time of a multi-process run went: `summary.json`'s `processes`.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Processes {
    /// Every child the run started, in the order they were reaped.
    pub children: Vec<ProcessCpu>,
    /// The launcher itself (supervising, writing `metrics.csv`).
    pub launcher_cpu_s: f64,
    /// The learners' CPU time over the episodes they learned from: everything a learner
    /// does per episode (decode, learn, publish the snapshot, evaluate, and its idle
    /// wake-ups), in milliseconds.
    pub learner_cpu_ms_per_episode: f64,
}

impl Processes {
    /// The accounting of `children`, with the learner's time spread over the `learned`
    /// episodes.
    pub fn new(children: Vec<ProcessCpu>, learned: u64) -> Self {
        let learner_s: f64 = children
            .iter()
            .filter(|c| c.role == "learner")
            .map(|c| c.cpu_s)
            .sum();
        Self {
            children,
            launcher_cpu_s: own_cpu().total_s(),
            learner_cpu_ms_per_episode: learner_s * 1e3 / learned.max(1) as f64,
        }
    }
}

/// Whether child `pid` has exited, without reaping it.
pub fn has_exited(pid: u32) -> bool {
    exited(pid, libc::WNOHANG)
}

/// Wait until child `pid` has exited, without reaping it; false if it is not our child.
pub fn wait_exited(pid: u32) -> bool {
    exited(pid, 0)
}

fn exited(pid: u32, flags: libc::c_int) -> bool {
    // SAFETY: an all-zero siginfo_t is a valid value; waitid writes into it.
    let mut info: libc::siginfo_t = unsafe { std::mem::zeroed() };
    // SAFETY: `info` is valid and writable; WNOWAIT leaves the child waitable.
    let rc = unsafe {
        libc::waitid(
            libc::P_PID,
            libc::id_t::from(pid),
            &mut info,
            libc::WEXITED | libc::WNOWAIT | flags,
        )
    };
    // SAFETY: waitid filled `info` (si_pid stays 0 when no child has changed state).
    rc == 0 && unsafe { info.si_pid() } != 0
}

/// The CPU time of process `pid` so far (of an exited, unreaped child: its whole life),
/// from `/proc/PID/stat`; `None` if it cannot be read.
pub fn of_process(pid: u32) -> Option<CpuTimes> {
    let stat = fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    parse_stat(&stat)
}

/// utime and stime of a `/proc/PID/stat` line: fields 14 and 15, counted after the
/// command name, which is in parentheses and may itself contain spaces or parentheses.
fn parse_stat(stat: &str) -> Option<CpuTimes> {
    let after_name = &stat[stat.rfind(')')? + 1..];
    let mut fields = after_name.split_whitespace().skip(11);
    let ticks = |field: Option<&str>| field?.parse::<u64>().ok();
    let (utime, stime) = (ticks(fields.next())?, ticks(fields.next())?);
    // SAFETY: sysconf has no preconditions.
    let per_second = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    let per_second = if per_second > 0 {
        per_second as f64
    } else {
        100.0
    };
    Some(CpuTimes {
        user_s: utime as f64 / per_second,
        system_s: stime as f64 / per_second,
    })
}

/// Whether process `pid` is stopped (SIGSTOP, a debugger): state `T` or `t` in
/// `/proc/PID/stat`, the field after the command name.
pub fn is_stopped(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|stat| {
        stat.rfind(')')
            .and_then(|end| stat[end + 1..].split_whitespace().next())
            .is_some_and(|state| state == "T" || state == "t")
    })
}

/// This process's own CPU time (`getrusage(RUSAGE_SELF)`).
pub fn own_cpu() -> CpuTimes {
    // SAFETY: an all-zero rusage is a valid value; getrusage writes into it.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: `usage` is valid and writable.
    if unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut usage) } != 0 {
        return CpuTimes::default();
    }
    let seconds = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    CpuTimes {
        user_s: seconds(usage.ru_utime),
        system_s: seconds(usage.ru_stime),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::process::Command;
    use std::time::{Duration, Instant};

    #[test]
    fn stat_fields_are_read_after_a_name_with_spaces_and_parentheses() {
        let line = "4242 (gprl (a) b) S 1 4242 4242 0 -1 4194560 100 0 0 0 250 30 0 0 20 0 1 0";
        let times = parse_stat(line).expect("a well-formed line");
        // SAFETY: sysconf has no preconditions.
        let tick = unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64;
        assert_eq!(times.user_s, 250.0 / tick);
        assert_eq!(times.system_s, 30.0 / tick);
        assert_eq!(parse_stat("4242 (short) S 1"), None);
    }

    #[test]
    fn an_exited_childs_time_is_read_before_it_is_reaped() {
        // A child that spins for about 0.3 s of CPU, then exits.
        let mut child = Command::new("sh")
            .args(["-c", "i=0; while [ $i -lt 400000 ]; do i=$((i+1)); done"])
            .spawn()
            .expect("start sh");
        let deadline = Instant::now() + Duration::from_secs(60);
        while !has_exited(child.id()) {
            assert!(Instant::now() < deadline, "the child never exited");
            std::thread::sleep(Duration::from_millis(10));
        }
        let times = of_process(child.id()).expect("a zombie's stat is readable");
        assert!(child.wait().expect("reap").success());
        assert!(times.total_s() > 0.05, "{times:?}");
        assert!(!has_exited(child.id()), "reaped: nothing left to see");
        assert!(own_cpu().total_s() > 0.0);
    }

    #[test]
    fn a_child_stopped_by_sigstop_is_seen_stopped_until_continued() {
        let mut child = Command::new("sleep")
            .arg("30")
            .spawn()
            .expect("start sleep");
        let pid = child.id() as libc::pid_t;
        assert!(!is_stopped(child.id()));
        let seen = |stopped: bool| {
            let deadline = Instant::now() + Duration::from_secs(10);
            while is_stopped(child.id()) != stopped {
                assert!(Instant::now() < deadline, "never seen stopped = {stopped}");
                std::thread::sleep(Duration::from_millis(5));
            }
        };
        // SAFETY: kill has no memory-safety preconditions; the pid is our unreaped child.
        unsafe { libc::kill(pid, libc::SIGSTOP) };
        seen(true);
        // SAFETY: as above.
        unsafe { libc::kill(pid, libc::SIGCONT) };
        seen(false);
        child.kill().expect("kill");
        child.wait().expect("reap");
    }
}
