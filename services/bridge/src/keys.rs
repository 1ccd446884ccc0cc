//! The zenoh keys of a run. Every key but the joining one names the run (`gprl/<run id>/…`),
//! so two runs whose bridges share hosts never see each other's messages; the joining key
//! lives only on the address one learner host listens on.

use gprl_wire::RunId;

/// Where a rollout host asks to join (it does not know the run's id yet).
pub const JOIN: &str = "gprl/join";

/// A run's keys.
#[derive(Clone, Copy, Debug)]
pub struct Keys {
    run: RunId,
}

impl Keys {
    pub fn new(run: RunId) -> Self {
        Self { run }
    }

    /// Episodes from rollout host `host` to the learner host.
    pub fn episodes(&self, host: u32) -> String {
        format!("gprl/{}/episodes/{host}", self.run)
    }

    /// Episodes from any rollout host.
    pub fn all_episodes(&self) -> String {
        format!("gprl/{}/episodes/*", self.run)
    }

    /// Rollout host `host`'s reports (its workers' counts and its own).
    pub fn reports(&self, host: u32) -> String {
        format!("gprl/{}/reports/{host}", self.run)
    }

    pub fn all_reports(&self) -> String {
        format!("gprl/{}/reports/*", self.run)
    }

    /// Policy snapshots, from the learner host to every rollout host.
    pub fn snapshots(&self) -> String {
        format!("gprl/{}/snapshots", self.run)
    }

    /// The latest snapshot, for a host that (re)joins (a queryable on the learner host).
    pub fn latest_snapshot(&self) -> String {
        format!("gprl/{}/latest-snapshot", self.run)
    }

    /// The learner host's orders to every rollout host ([`crate::codec::Control`]).
    pub fn control(&self) -> String {
        format!("gprl/{}/control", self.run)
    }

    /// The learner host's liveliness token: a rollout host stops when it goes.
    pub fn learner_alive(&self) -> String {
        format!("gprl/{}/alive/learner", self.run)
    }

    /// Rollout host `host`'s liveliness token: the learner host frees its workers when
    /// it goes.
    pub fn host_alive(&self, host: u32) -> String {
        format!("gprl/{}/alive/hosts/{host}", self.run)
    }

    pub fn all_hosts_alive(&self) -> String {
        format!("gprl/{}/alive/hosts/*", self.run)
    }
}

/// The host number at the end of a key (`…/episodes/3` → 3).
pub fn host_of(key: &str) -> Option<u32> {
    key.rsplit('/').next()?.parse().ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_run_key_names_the_run_and_hosts_parse_back() {
        let keys = Keys::new(RunId(0xab));
        let all = [
            keys.episodes(3),
            keys.reports(3),
            keys.snapshots(),
            keys.latest_snapshot(),
            keys.control(),
            keys.learner_alive(),
            keys.host_alive(3),
        ];
        for key in &all {
            assert!(key.starts_with("gprl/00000000000000ab/"), "{key}");
        }
        assert_eq!(host_of(&keys.episodes(3)), Some(3));
        assert_eq!(host_of(&keys.host_alive(12)), Some(12));
        assert_eq!(host_of(&keys.snapshots()), None);
        let other = Keys::new(RunId(0xac));
        assert_ne!(other.episodes(3), keys.episodes(3));
    }
}
