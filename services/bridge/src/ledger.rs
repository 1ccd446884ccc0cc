//! What the learner host's bridge knows of the rollout hosts and must not forget when it
//! dies: which host holds which worker slot, how often each slot was given out (a slot's
//! episode indices start at `first_episode_of(joins)`, so neither a slot nor a range of
//! indices is ever given twice), and each host's counts. The launcher replaces a dead
//! bridge; the replacement reads the ledger back (`bridge-ledger.json`, written before a
//! join is answered and whenever a host goes, and with the status every 200 ms) and the
//! per-episode counts from [`crate::receipts`].

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

use gprl_wire::messages::first_episode_of;
use serde::{Deserialize, Serialize};

use crate::codec::WorkerCounts;
use crate::receipts::{Receipts, MAX_HOSTS};
use crate::status::{BridgeStatus, HostStatus};
use crate::BridgeError;

/// The file in the run's directory.
pub const FILE: &str = "bridge-ledger.json";

/// One worker slot for joined hosts.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Slot {
    /// The host running it now.
    pub host: Option<u32>,
    /// How often it was given out.
    pub joins: u64,
    /// What earlier hosts' workers of this slot counted.
    pub banked: WorkerCounts,
}

/// What the bridge knows of one joined host.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Host {
    pub status: HostStatus,
    /// Its workers' latest counts (cumulative for this join).
    pub workers: BTreeMap<u32, WorkerCounts>,
    /// A host a replaced bridge took over: it is given until then to come back to the
    /// replacement (its liveliness token), else it is taken as gone.
    #[serde(skip)]
    pub awaited_until: Option<Instant>,
}

impl Host {
    /// Count `n` more of host `id`'s episodes handed to the learner: in its status and, at
    /// once, in `receipts`, which a replacement of this bridge reads.
    pub fn count_received(&mut self, id: u32, n: u64, receipts: &Receipts) {
        self.status.received += n;
        receipts.record(id, self.status.received, self.status.refused);
    }

    /// Count `n` more of host `id`'s episodes refused, as [`Self::count_received`] does.
    pub fn count_refused(&mut self, id: u32, n: u64, receipts: &Receipts) {
        self.status.refused += n;
        receipts.record(id, self.status.received, self.status.refused);
    }
}

/// Where a joining host's workers go.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Admission {
    pub host: u32,
    pub workers: Vec<u32>,
    /// Per worker, the first of its episode indices.
    pub first_episodes: Vec<u64>,
}

/// Every slot and every host the run has seen.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Ledger {
    pub slots: BTreeMap<u32, Slot>,
    /// Every host admitted, and every number episodes came under that names none (their
    /// episodes are refused and counted there).
    pub hosts: BTreeMap<u32, Host>,
    /// The number the next host to join gets (hosts are numbered from 1).
    next_host: u32,
}

impl Ledger {
    /// A run's ledger before any host joined: every slot free.
    pub fn new(remote_workers: &[u32]) -> Self {
        Self {
            slots: remote_workers
                .iter()
                .map(|&w| (w, Slot::default()))
                .collect(),
            hosts: BTreeMap::new(),
            next_host: 1,
        }
    }

    /// Give a host that asks for `workers` workers the lowest free slots, or say why not.
    /// `deterministic`: a slot is never given a second time (the schedule binds its
    /// episodes).
    pub fn admit(&mut self, workers: u32, deterministic: bool) -> Result<Admission, String> {
        let free: Vec<u32> = self
            .slots
            .iter()
            .filter(|(_, s)| s.host.is_none())
            .map(|(&w, _)| w)
            .collect();
        if workers == 0 || workers as usize > free.len() {
            return Err(format!(
                "{workers} worker(s) asked, {} of the run's {} joined-host workers free \
                 (the learner host's --remote-workers)",
                free.len(),
                self.slots.len()
            ));
        }
        let chosen = free[..workers as usize].to_vec();
        if deterministic && chosen.iter().any(|w| self.slots[w].joins > 0) {
            return Err("a deterministic run cannot give a worker to a second host".into());
        }
        let host = self.next_host;
        if host >= MAX_HOSTS {
            return Err(format!("the run has had {MAX_HOSTS} joins, its most"));
        }
        self.next_host += 1;
        let mut first_episodes = Vec::new();
        for worker in &chosen {
            let slot = self.slots.entry(*worker).or_default();
            slot.host = Some(host);
            first_episodes.push(first_episode_of(slot.joins));
            slot.joins += 1;
        }
        // Episodes that came under this number before it was given stay refused.
        let refused = self.hosts.get(&host).map_or(0, |h| h.status.refused);
        self.hosts.insert(
            host,
            Host {
                status: HostStatus {
                    host,
                    workers: chosen.clone(),
                    refused,
                    alive: true,
                    ..Default::default()
                },
                ..Default::default()
            },
        );
        Ok(Admission {
            host,
            workers: chosen,
            first_episodes,
        })
    }

    /// Host `host` went away: its slots are free for a host that (re)joins, and what its
    /// workers counted is banked in them. Returns, for a host that did not stop in order,
    /// its slots' counts marked closing (an on-policy learner must not wait for a worker
    /// that may never come back).
    pub fn depart(&mut self, host_id: u32) -> Vec<WorkerCounts> {
        let Some(host) = self.hosts.get_mut(&host_id) else {
            return Vec::new();
        };
        host.status.alive = false;
        host.awaited_until = None;
        let mut gone = Vec::new();
        for (worker, counts) in &host.workers {
            if let Some(slot) = self.slots.get_mut(worker) {
                slot.banked = plus(&slot.banked, counts);
                slot.banked.closing = false;
                slot.banked.in_flight = 0;
                if !host.status.closed {
                    gone.push(WorkerCounts {
                        closing: true,
                        ..slot.banked
                    });
                }
            }
        }
        for slot in self.slots.values_mut() {
            if slot.host == Some(host_id) {
                slot.host = None;
            }
        }
        gone
    }

    /// The cumulative counts of worker `counts.worker` over every host its slot had.
    pub fn cumulative(&self, counts: &WorkerCounts) -> WorkerCounts {
        let banked = self
            .slots
            .get(&counts.worker)
            .map(|s| s.banked)
            .unwrap_or_default();
        plus(&banked, counts)
    }

    /// The per-host counts the launcher reads: what a host forwarded and that neither
    /// arrived nor was refused is lost (a replaced bridge held it, or the host went away
    /// with it on the way), and so is what was in flight in its workers unless the host
    /// stopped in order.
    pub fn status(&self) -> BridgeStatus {
        BridgeStatus {
            hosts: self
                .hosts
                .values()
                .filter(|h| !h.status.workers.is_empty() || h.status.refused > 0)
                .map(|h| {
                    let mut status = h.status.clone();
                    status.lost = status
                        .forwarded
                        .saturating_sub(status.received + status.refused);
                    if !status.closed {
                        status.lost += h.workers.values().map(|w| w.in_flight).sum::<u64>();
                    }
                    status
                })
                .collect(),
        }
    }

    /// Write the ledger to `dir/bridge-ledger.json` through a temporary file; `sync`:
    /// on disk before returning (before a join is answered or a slot freed).
    pub fn save(&self, dir: &Path, sync: bool) -> Result<(), BridgeError> {
        let text = serde_json::to_vec(self).unwrap_or_default();
        crate::status::write_atomically(dir, FILE, &text, sync)
    }

    /// The ledger a dead bridge left, with the counts of its receipts.
    pub fn load(dir: &Path, receipts: &Receipts) -> Result<Self, BridgeError> {
        let path = dir.join(FILE);
        let text = std::fs::read(&path).map_err(|source| BridgeError::Io {
            action: format!("read {}", path.display()),
            source,
        })?;
        let mut ledger: Self = crate::codec::from_json("bridge ledger", &text)?;
        for (id, host) in &mut ledger.hosts {
            (host.status.received, host.status.refused) = receipts.of(*id);
        }
        Ok(ledger)
    }
}

/// The counts of two incarnations of a worker slot, one after the other.
fn plus(banked: &WorkerCounts, current: &WorkerCounts) -> WorkerCounts {
    WorkerCounts {
        worker: current.worker,
        closing: current.closing,
        published: banked.published + current.published,
        env_steps: banked.env_steps + current.env_steps,
        discarded: banked.discarded + current.discarded,
        in_flight: current.in_flight,
        incarnation: current.incarnation,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn counts(worker: u32, published: u64, in_flight: u64) -> WorkerCounts {
        WorkerCounts {
            worker,
            published,
            in_flight,
            ..Default::default()
        }
    }

    #[test]
    fn slots_and_episode_ranges_are_never_given_twice() {
        let mut ledger = Ledger::new(&[1, 2, 3]);
        let first = ledger.admit(2, false).unwrap();
        assert_eq!(first.host, 1);
        assert_eq!(first.workers, vec![1, 2]);
        assert_eq!(first.first_episodes, vec![first_episode_of(0); 2]);
        assert!(ledger
            .admit(2, false)
            .unwrap_err()
            .contains("1 of the run's 3"));
        ledger
            .hosts
            .get_mut(&1)
            .unwrap()
            .workers
            .insert(2, counts(2, 7, 1));
        let gone = ledger.depart(1);
        assert_eq!(gone.len(), 1);
        assert!(gone[0].closing);
        assert_eq!(gone[0].published, 7);
        let second = ledger.admit(3, false).unwrap();
        assert_eq!(second.host, 2);
        assert_eq!(second.workers, vec![1, 2, 3]);
        assert_eq!(
            second.first_episodes,
            vec![
                first_episode_of(1),
                first_episode_of(1),
                first_episode_of(0)
            ]
        );
        // The slot's new holder counts from zero; the run sees both holders' episodes.
        assert_eq!(ledger.cumulative(&counts(2, 3, 0)).published, 10);
    }

    #[test]
    fn a_host_number_off_the_network_does_not_move_the_next_host() {
        let mut ledger = Ledger::new(&[1]);
        // Episodes under keys no host was given: refused and counted there.
        for id in [u32::MAX, 1] {
            ledger.hosts.insert(id, Host::default());
            ledger.hosts.get_mut(&id).unwrap().status.refused = 2;
        }
        let admitted = ledger.admit(1, false).unwrap();
        assert_eq!(admitted.host, 1);
        assert_eq!(ledger.hosts[&1].status.refused, 2);
        assert_eq!(ledger.hosts[&1].status.workers, vec![1]);
        assert!(ledger
            .admit(1, false)
            .unwrap_err()
            .contains("0 of the run's 1"));
    }

    #[test]
    fn a_deterministic_run_refuses_a_slot_its_second_time() {
        let mut ledger = Ledger::new(&[1]);
        ledger.admit(1, true).unwrap();
        ledger.depart(1);
        assert!(ledger.admit(1, true).unwrap_err().contains("deterministic"));
    }

    #[test]
    fn what_a_host_forwarded_and_that_never_arrived_is_lost() {
        let mut ledger = Ledger::new(&[1]);
        ledger.admit(1, false).unwrap();
        let host = ledger.hosts.get_mut(&1).unwrap();
        host.status.forwarded = 10;
        host.status.received = 6;
        host.status.refused = 1;
        host.workers.insert(1, counts(1, 10, 2));
        assert_eq!(ledger.status().hosts[0].lost, 3 + 2);
        // Stopped in order: nothing was in flight, but what never arrived stays lost.
        ledger.hosts.get_mut(&1).unwrap().status.closed = true;
        assert_eq!(ledger.status().hosts[0].lost, 3);
    }

    #[test]
    fn a_replacement_reads_the_ledger_and_the_receipts_back() {
        let dir = tempfile::tempdir().unwrap();
        let receipts = Receipts::open(dir.path(), true).unwrap();
        let mut ledger = Ledger::new(&[1, 2]);
        ledger.admit(1, false).unwrap();
        ledger.hosts.get_mut(&1).unwrap().status.forwarded = 9;
        ledger.save(dir.path(), true).unwrap();
        // Handed over after the ledger was last written: only the receipts know.
        let host = ledger.hosts.get_mut(&1).unwrap();
        host.count_received(1, 7, &receipts);
        host.count_refused(1, 1, &receipts);
        host.count_received(1, 1, &receipts);
        let back = Ledger::load(dir.path(), &receipts).unwrap();
        assert_eq!(back.slots, ledger.slots);
        let status = &back.hosts[&1].status;
        assert_eq!(
            (status.forwarded, status.received, status.refused),
            (9, 8, 1)
        );
        assert!(!dir.path().join(format!("{FILE}.tmp")).exists());
    }
}
