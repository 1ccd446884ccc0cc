//! On-policy collection across processes without bias: every update's E episodes are
//! allotted to the workers before any of them starts (`docs/design.md` §3.2).
//!
//! The batch of version v is then exactly the episodes started with v — a worker starts
//! no more than its share with v and waits for the next version — so which episodes make
//! the batch never depends on how long they take, and none of them is thrown away. An
//! allotment fixed before the batch starts cannot select on its episodes' outcomes, so
//! the batch is E independent episodes of the policy, as in one process.

use crate::schedule::Schedule;

/// What one worker incarnation may start with one policy version.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Share {
    /// The worker incarnation the share belongs to (the launcher counts a worker's
    /// starts): a replacement never serves its predecessor's share.
    pub incarnation: u64,
    /// Episodes it starts with the version.
    pub episodes: u32,
    /// How often the learner changed this share since it allotted the version (0 at
    /// first): a worker reports the revision it obeys, so the learner knows when a cut
    /// share has reached its worker before it gives the cut slots to another.
    pub revision: u32,
}

/// How many of version `version`'s E episodes each of W workers collects: the counts of
/// the in-process [`Schedule`] (worker w gets the update's global episodes g with
/// g mod W = w), ⌊E/W⌋ or one more each, the extra ones rotating over the workers.
///
/// With one environment per worker a worker's episodes then carry the indices, and so the
/// start states and exploration streams, that the schedule gives them, and a run without
/// faults collects what the in-process loop collects.
pub fn schedule_split(schedule: &Schedule, version: u64) -> Vec<u32> {
    let mut counts = vec![0u32; schedule.workers as usize];
    for slot in schedule.update(version) {
        counts[slot.worker as usize] += 1;
    }
    counts
}

/// The ticket an episode travels with: which allotment it was started under. The
/// learner counts an episode into its batch only if the ticket names the current
/// allotment, the share's incarnation and a slot within the share.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Ticket {
    /// The learner incarnation that made the allotment (random per learner process): a
    /// learner restarted from a checkpoint republishes old version numbers.
    pub epoch: u64,
    /// The version whose batch the episode belongs to: the version it was collected with,
    /// or the next one when it was started ahead of that version (`run.policy_lag = 1`).
    pub batch: u64,
    /// The worker incarnation that started the episode.
    pub incarnation: u64,
    /// The episode's number within its worker's share (0, 1, …), given at its start.
    pub slot: u32,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_split_gives_every_episode_once_and_rotates_the_remainder() {
        for (episodes, workers) in [(4, 3), (20, 3), (4, 1), (2, 5), (12, 4)] {
            let schedule = Schedule::new(workers, episodes);
            let mut totals = vec![0u32; workers as usize];
            for version in 0..u64::from(workers) {
                let split = schedule_split(&schedule, version);
                assert_eq!(split.iter().sum::<u32>() as usize, episodes);
                let (lo, hi) = (split.iter().min(), split.iter().max());
                assert!(hi.zip(lo).is_some_and(|(h, l)| h - l <= 1), "{split:?}");
                for (t, s) in totals.iter_mut().zip(&split) {
                    *t += s;
                }
            }
            // Over W versions every worker collected the same number.
            assert!(totals.iter().all(|&t| t as usize == episodes), "{totals:?}");
            // A worker's episodes 0, 1, 2, … go to the versions the schedule gives them.
            for worker in 0..workers {
                let mut index = 0;
                for version in 0..6 {
                    for _ in 0..schedule_split(&schedule, version)[worker as usize] {
                        let g = schedule.global(worker, index);
                        assert_eq!(schedule.slot(g).policy_version, version);
                        index += 1;
                    }
                }
            }
        }
    }
}
