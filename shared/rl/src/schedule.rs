//! Which worker collects which episode with which policy version, in a deterministic run.
//!
//! Global episode `g` belongs to worker `g mod W` as its episode `g div W`, and is consumed
//! by update `g div E` (E episodes per update), so it must be collected with policy
//! version `g div E` (version v is the snapshot after v updates). The in-process loop and
//! the deterministic multi-process mode both follow this, which is why they learn the same.

/// The assignment of episodes to workers and updates.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Schedule {
    pub workers: u32,
    pub episodes_per_update: usize,
}

/// One scheduled episode.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Slot {
    pub worker: u32,
    /// Index among the worker's episodes.
    pub index: u64,
    /// The policy version the episode must be collected with.
    pub policy_version: u64,
}

impl Schedule {
    pub fn new(workers: u32, episodes_per_update: usize) -> Self {
        assert!(
            workers > 0 && episodes_per_update > 0,
            "schedule needs workers and episodes"
        );
        Self {
            workers,
            episodes_per_update,
        }
    }

    /// The slot of global episode `g`.
    pub fn slot(&self, g: u64) -> Slot {
        let w = u64::from(self.workers);
        Slot {
            worker: (g % w) as u32,
            index: g / w,
            policy_version: g / self.episodes_per_update as u64,
        }
    }

    /// The global index of a worker's episode.
    pub fn global(&self, worker: u32, index: u64) -> u64 {
        index * u64::from(self.workers) + u64::from(worker)
    }

    /// The first episode of `worker` that update `u` or a later one consumes: where a
    /// worker's episode numbering restarts when a run continues after update `u - 1`.
    pub fn first_index(&self, worker: u32, u: u64) -> u64 {
        let first_global = u * self.episodes_per_update as u64;
        let w = u64::from(self.workers);
        first_global.saturating_sub(u64::from(worker)).div_ceil(w)
    }

    /// The slots consumed by update `u`, in the order the learner consumes them.
    pub fn update(&self, u: u64) -> impl Iterator<Item = Slot> + '_ {
        let e = self.episodes_per_update as u64;
        (u * e..(u + 1) * e).map(|g| self.slot(g))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_index_is_each_workers_first_episode_of_an_update_or_later() {
        for (workers, per_update) in [(1, 1), (2, 4), (3, 4), (4, 3), (5, 2)] {
            let schedule = Schedule::new(workers, per_update);
            for u in 0..12 {
                for w in 0..workers {
                    let first = schedule.first_index(w, u);
                    let version = |i: u64| schedule.slot(schedule.global(w, i)).policy_version;
                    assert!(
                        version(first) >= u,
                        "W={workers} E={per_update} u={u} w={w}"
                    );
                    assert!(first == 0 || version(first - 1) < u);
                }
            }
        }
    }

    #[test]
    fn every_episode_is_scheduled_once_in_version_order() {
        let schedule = Schedule::new(3, 4);
        let mut seen = std::collections::HashSet::new();
        for u in 0..10 {
            for slot in schedule.update(u) {
                assert_eq!(slot.policy_version, u);
                assert_eq!(schedule.global(slot.worker, slot.index) / 4, u);
                assert!(seen.insert((slot.worker, slot.index)));
            }
        }
        // Each worker's episodes are consecutive indices 0, 1, 2, …
        for w in 0..3 {
            let mut indices: Vec<_> = seen.iter().filter(|s| s.0 == w).map(|s| s.1).collect();
            indices.sort_unstable();
            assert!(indices.iter().enumerate().all(|(i, &k)| i as u64 == k));
        }
    }
}
