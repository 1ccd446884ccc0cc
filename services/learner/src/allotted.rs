//! The on-policy batch under an allotment (`docs/design.md` §3.2): each published version
//! names, per worker, the incarnation that may start episodes with it and how many; the
//! batch is exactly those episodes, learned in the order of their (index, worker) — the
//! schedule's order — whatever order they arrive in.
//!
//! A worker's replacement is heard from its reports (every worker reports its incarnation
//! as it starts). Its predecessor's unfinished share is then written off whole — keeping
//! the episodes that had finished before the death would keep the short ones — and the
//! share goes to the replacement, with the same version.

use std::collections::BTreeMap;

use gprl_rl::allotment::{schedule_split, Share, Ticket};
use gprl_rl::schedule::Schedule;
use gprl_rl::Episode;

/// The batch of the version published last, as it fills up.
struct Batch {
    version: u64,
    shares: Vec<Share>,
    /// Per worker, the arrived episodes of its share by slot.
    arrived: Vec<BTreeMap<u32, Episode>>,
    /// Per worker, the slots of its share whose episode was refused (malformed).
    refused: Vec<u32>,
}

impl Batch {
    fn share_complete(&self, worker: usize) -> bool {
        self.arrived[worker].len() + self.refused[worker] as usize
            == self.shares[worker].episodes as usize
    }

    /// Whether `ticket` of worker `worker` names an open slot of the batch.
    fn open_slot(&self, epoch: u64, worker: usize, version: u64, ticket: Ticket) -> bool {
        ticket.epoch == epoch
            && version == self.version
            && self.shares.get(worker).is_some_and(|share| {
                share.incarnation == ticket.incarnation && ticket.slot < share.episodes
            })
            && !self.arrived[worker].contains_key(&ticket.slot)
    }
}

/// What a learner knows of its allotments.
pub struct Allotment {
    /// This learner incarnation's id, in every snapshot and ticket.
    epoch: u64,
    /// How the E episodes of a version are split over the workers.
    schedule: Schedule,
    /// The latest incarnation heard from each worker (`None`: not heard yet).
    incarnations: Vec<Option<u64>>,
    /// `None` before the first allotment and between a batch's use and the next one.
    batch: Option<Batch>,
}

/// What a report of a new worker incarnation did to the open batch.
#[derive(Debug, PartialEq, Eq)]
pub enum Heard {
    /// Nothing to change: the incarnation is known, or its predecessor's share is whole.
    Nothing,
    /// The predecessor's share (this many episodes) was written off and given to the
    /// new incarnation: publish the allotment again.
    Reallotted(u32),
}

impl Allotment {
    pub fn new(epoch: u64, workers: u32, episodes: usize) -> Self {
        Self {
            epoch,
            schedule: Schedule::new(workers, episodes),
            incarnations: vec![None; workers as usize],
            batch: None,
        }
    }

    pub fn epoch(&self) -> u64 {
        self.epoch
    }

    /// Whether every worker has reported: only then is an allotment addressed right.
    pub fn heard_every_worker(&self) -> bool {
        self.incarnations.iter().all(Option::is_some)
    }

    /// Worker `worker` reported as incarnation `incarnation`.
    pub fn heard(&mut self, worker: u32, incarnation: u64) -> Heard {
        let Some(known) = self.incarnations.get_mut(worker as usize) else {
            return Heard::Nothing;
        };
        if known.is_some_and(|k| k >= incarnation) {
            return Heard::Nothing;
        }
        *known = Some(incarnation);
        let w = worker as usize;
        match &mut self.batch {
            Some(batch)
                if batch.shares[w].incarnation < incarnation && !batch.share_complete(w) =>
            {
                // The launcher starts a replacement only once its predecessor is dead, so
                // the predecessor's share can never be completed.
                batch.arrived[w].clear();
                batch.refused[w] = 0;
                batch.shares[w].incarnation = incarnation;
                Heard::Reallotted(batch.shares[w].episodes)
            }
            _ => Heard::Nothing,
        }
    }

    /// Allot version `version`'s batch; the shares to publish with it.
    pub fn open(&mut self, version: u64) -> Vec<Share> {
        let split = schedule_split(&self.schedule, version);
        let shares: Vec<Share> = split
            .into_iter()
            .zip(&self.incarnations)
            .map(|(episodes, incarnation)| Share {
                incarnation: incarnation.unwrap_or(0),
                episodes,
            })
            .collect();
        self.batch = Some(Batch {
            version,
            arrived: vec![BTreeMap::new(); shares.len()],
            refused: vec![0; shares.len()],
            shares: shares.clone(),
        });
        shares
    }

    /// The shares of the open batch (to publish again after a reallotment).
    pub fn shares(&self) -> Option<&[Share]> {
        self.batch.as_ref().map(|b| b.shares.as_slice())
    }

    /// Take `episode` into the open batch if its ticket names a slot of it; otherwise
    /// hand it back (it is stale: another version, learner or incarnation).
    pub fn admit(&mut self, ticket: Ticket, episode: Episode) -> Result<(), Episode> {
        let Some(batch) = self.batch.as_mut() else {
            return Err(episode);
        };
        let w = episode.worker as usize;
        if !batch.open_slot(self.epoch, w, episode.policy_version, ticket) {
            return Err(episode);
        }
        batch.arrived[w].insert(ticket.slot, episode);
        Ok(())
    }

    /// An episode of `worker` with `version` and `ticket` was refused (malformed: a
    /// faulty simulator's NaN). If it held an open slot, its worker's share grows by one,
    /// so the worker collects a replacement (publish the allotment again: `true`); the
    /// batch stays E usable episodes.
    pub fn refused(&mut self, worker: u32, version: u64, ticket: Ticket) -> bool {
        let w = worker as usize;
        match self.batch.as_mut() {
            Some(batch) if batch.open_slot(self.epoch, w, version, ticket) => {
                batch.refused[w] += 1;
                batch.shares[w].episodes += 1;
                true
            }
            _ => false,
        }
    }

    /// The whole batch once every share has arrived, in the order of the episodes'
    /// (index, worker): the schedule's order, so a batch that holds the schedule's
    /// episodes is learned exactly as in one process.
    pub fn take_batch(&mut self) -> Option<Vec<Episode>> {
        let batch = self.batch.as_ref()?;
        if !(0..batch.shares.len()).all(|w| batch.share_complete(w)) {
            return None;
        }
        let batch = self.batch.take()?;
        let mut episodes: Vec<Episode> = batch
            .arrived
            .into_iter()
            .flat_map(BTreeMap::into_values)
            .collect();
        episodes.sort_by_key(|e| (e.index, e.worker));
        Some(episodes)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn episode(worker: u32, index: u64, version: u64) -> Episode {
        let mut episode = Episode::new(worker, index, version, &[0.0], 1);
        episode.push(&[0.0], 1.0, &[0.0]);
        episode
    }

    fn ticket(epoch: u64, incarnation: u64, slot: u32) -> Ticket {
        Ticket {
            epoch,
            incarnation,
            slot,
        }
    }

    /// Three workers heard at incarnation 0, E = 4, version 0 open: shares 2, 1, 1.
    fn opened() -> Allotment {
        let mut allotment = Allotment::new(9, 3, 4);
        assert!(!allotment.heard_every_worker());
        for w in 0..3 {
            assert_eq!(allotment.heard(w, 0), Heard::Nothing);
        }
        assert!(allotment.heard_every_worker());
        let shares = allotment.open(0);
        let counts: Vec<u32> = shares.iter().map(|s| s.episodes).collect();
        assert_eq!(counts, vec![2, 1, 1]);
        allotment
    }

    #[test]
    fn the_batch_is_the_allotted_episodes_in_schedule_order_whatever_the_arrival() {
        let mut allotment = opened();
        // Arrivals out of order: worker 2 first, worker 0's second slot before its first.
        allotment
            .admit(ticket(9, 0, 0), episode(2, 7, 0))
            .expect("fits");
        allotment
            .admit(ticket(9, 0, 1), episode(0, 5, 0))
            .expect("fits");
        assert!(allotment.take_batch().is_none());
        allotment
            .admit(ticket(9, 0, 0), episode(1, 3, 0))
            .expect("fits");
        assert!(allotment.take_batch().is_none());
        allotment
            .admit(ticket(9, 0, 0), episode(0, 4, 0))
            .expect("fits");
        let batch = allotment.take_batch().expect("complete");
        let order: Vec<(u32, u64)> = batch.iter().map(|e| (e.worker, e.index)).collect();
        assert_eq!(order, vec![(1, 3), (0, 4), (0, 5), (2, 7)]);
        // Used: nothing more until the next version is allotted.
        assert!(allotment.take_batch().is_none());
        assert!(allotment.admit(ticket(9, 0, 0), episode(1, 9, 0)).is_err());
    }

    #[test]
    fn an_episode_outside_the_allotment_is_stale() {
        let mut allotment = opened();
        for (t, e) in [
            (ticket(8, 0, 0), episode(0, 1, 0)), // another learner's allotment
            (ticket(9, 0, 0), episode(0, 1, 1)), // another version
            (ticket(9, 1, 0), episode(0, 1, 0)), // another incarnation
            (ticket(9, 0, 2), episode(0, 1, 0)), // beyond the share
            (ticket(9, 0, 0), episode(5, 1, 0)), // no such worker
        ] {
            assert!(allotment.admit(t, e).is_err());
        }
        allotment
            .admit(ticket(9, 0, 0), episode(0, 1, 0))
            .expect("fits");
        assert!(
            allotment.admit(ticket(9, 0, 0), episode(0, 2, 0)).is_err(),
            "slot taken"
        );
    }

    #[test]
    fn a_replaced_workers_unfinished_share_is_written_off_whole_and_given_to_its_successor() {
        let mut allotment = opened();
        allotment
            .admit(ticket(9, 0, 0), episode(0, 1, 0))
            .expect("fits");
        allotment
            .admit(ticket(9, 0, 0), episode(1, 1, 0))
            .expect("fits");
        // Worker 1's share is whole: its replacement changes nothing in this batch.
        assert_eq!(allotment.heard(1, 1), Heard::Nothing);
        // Worker 0 had one of two: both are written off, the share is its successor's.
        assert_eq!(allotment.heard(0, 1), Heard::Reallotted(2));
        assert_eq!(allotment.heard(0, 1), Heard::Nothing, "heard once");
        let shares = allotment.shares().expect("open");
        assert_eq!(
            shares[0],
            Share {
                incarnation: 1,
                episodes: 2
            }
        );
        assert_eq!(shares[1].incarnation, 0);
        assert!(allotment.admit(ticket(9, 0, 1), episode(0, 2, 0)).is_err());
        for slot in 0..2 {
            allotment
                .admit(
                    ticket(9, 1, slot),
                    episode(0, (1 << 32) + u64::from(slot), 0),
                )
                .expect("the successor's");
        }
        allotment
            .admit(ticket(9, 0, 0), episode(2, 1, 0))
            .expect("fits");
        assert_eq!(allotment.take_batch().map(|b| b.len()), Some(4));
        // The next version is allotted to the incarnations heard last.
        let next = allotment.open(1);
        assert_eq!(
            next.iter().map(|s| s.incarnation).collect::<Vec<_>>(),
            vec![1, 1, 0]
        );
    }

    #[test]
    fn a_refused_episodes_slot_is_collected_again_by_its_worker() {
        let mut allotment = opened();
        // Not of an open slot: nothing to redo.
        assert!(!allotment.refused(0, 0, ticket(8, 0, 0)));
        assert!(!allotment.refused(0, 1, ticket(9, 0, 0)));
        assert!(allotment.refused(1, 0, ticket(9, 0, 0)));
        assert_eq!(allotment.shares().expect("open")[1].episodes, 2);
        allotment
            .admit(ticket(9, 0, 0), episode(0, 1, 0))
            .expect("fits");
        allotment
            .admit(ticket(9, 0, 1), episode(0, 2, 0))
            .expect("fits");
        allotment
            .admit(ticket(9, 0, 0), episode(2, 1, 0))
            .expect("fits");
        assert!(allotment.take_batch().is_none(), "worker 1 owes one");
        allotment
            .admit(ticket(9, 0, 1), episode(1, 2, 0))
            .expect("the new slot");
        assert_eq!(allotment.take_batch().map(|b| b.len()), Some(4));
    }
}
