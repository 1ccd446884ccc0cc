//! The on-policy batch under an allotment (`docs/design.md` §3.2): each published version
//! names, per worker, the incarnation that may start episodes with it and how many; the
//! batch is exactly those episodes, learned in the order of their (index, worker) — the
//! schedule's order — whatever order they arrive in.
//!
//! A worker's replacement is heard from its reports (every worker reports its incarnation
//! as it starts). Its predecessor's unfinished share is then written off whole — keeping
//! the episodes that had finished before the death would keep the short ones — and the
//! share goes to the replacement, with the same version.
//!
//! A worker that has started its whole share takes over unstarted slots of a slower one,
//! in two steps so that no slot is ever started twice or by nobody: the learner first cuts
//! the slow worker's share (the same version published again), and only once that worker
//! reports the cut share's revision — from then on it starts nothing beyond it — does the
//! learner give the slots it had not started to the other worker. A slot it started
//! before it saw the cut stays its own. Which slots move depends on how far the workers
//! got, never on how an episode turns out: the batch is still E episodes of the policy,
//! every one started with the version kept.
//!
//! With a policy lag of one (`run.policy_lag = 1`) each snapshot also allots the batch of
//! the *next* version, and a worker whose share of the open batch is started goes on with
//! its share of that one, with the policy it holds (one version back): no worker waits
//! for the update and the snapshot's trip. Such an episode's ticket names the batch it
//! belongs to; the learner weights it by its importance ratios (`correct_for_lag`). Which
//! policy an episode is started with depends on when its worker got there, never on how
//! it turns out, so the batch is still E episodes fixed before they start.

use std::collections::BTreeMap;

use gprl_rl::allotment::{schedule_split, Share, Ticket};
use gprl_rl::schedule::Schedule;
use gprl_rl::Episode;

/// What a worker incarnation last reported of the allotment it obeys.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Progress {
    pub incarnation: u64,
    /// The allotment's learner epoch and version.
    pub epoch: u64,
    pub version: u64,
    /// The revision of its share that it obeys, and the episodes it started under the
    /// allotment.
    pub revision: u32,
    pub started: u32,
    /// Its episodes running now.
    pub running: u32,
}

/// Slots on their way from a slow worker to one whose share is done: the slow worker's
/// share was cut to `cap` with revision `revision`.
#[derive(Clone, Copy, Debug)]
struct Move {
    from: usize,
    to: usize,
    cap: u32,
    revision: u32,
}

/// The batch of the version published last, as it fills up.
struct Batch {
    version: u64,
    /// The shares as published: what each worker may start.
    shares: Vec<Share>,
    /// Per worker, the episodes the batch waits for: its share, except while its share is
    /// cut and it has not said so yet — then the share before the cut (it may have started
    /// them).
    owed: Vec<u32>,
    /// Per worker, the arrived episodes of its share by slot.
    arrived: Vec<BTreeMap<u32, Episode>>,
    /// Per worker, the slots of its share whose episode was refused (malformed).
    refused: Vec<u32>,
    moving: Option<Move>,
}

impl Batch {
    fn share_complete(&self, worker: usize) -> bool {
        self.arrived[worker].len() + self.refused[worker] as usize == self.owed[worker] as usize
    }

    /// Whether `ticket` of worker `worker`, on an episode collected with `version`, names
    /// an open slot of the batch (an episode started ahead was collected one version back).
    fn open_slot(&self, epoch: u64, worker: usize, version: u64, ticket: Ticket) -> bool {
        ticket.epoch == epoch
            && ticket.batch == self.version
            && (version == self.version || version + 1 == self.version)
            && self.shares.get(worker).is_some_and(|share| {
                share.incarnation == ticket.incarnation && ticket.slot < self.owed[worker]
            })
            && !self.arrived[worker].contains_key(&ticket.slot)
    }

    /// Set worker `worker`'s share to `episodes` (a new revision).
    fn set_share(&mut self, worker: usize, episodes: u32) {
        let share = &mut self.shares[worker];
        share.episodes = episodes;
        share.revision += 1;
    }

    /// Call off a move under way: the cut share is whole again (the batch still waits for
    /// every slot of it, so nothing was given away).
    fn call_off_move(&mut self) {
        if let Some(moving) = self.moving.take() {
            self.set_share(moving.from, self.owed[moving.from]);
        }
    }

    /// Worker `w`'s share now belongs to its new incarnation `incarnation`: what its
    /// predecessor left unfinished is written off whole (`Some`: the episodes of the
    /// share, to collect again), a finished share stays.
    fn write_off(&mut self, w: usize, incarnation: u64) -> Option<u32> {
        if self.shares[w].incarnation >= incarnation || self.share_complete(w) {
            return None;
        }
        // The launcher starts a replacement only once its predecessor is dead, so the
        // predecessor's share can never be completed.
        if self.moving.is_some_and(|m| m.from == w || m.to == w) {
            self.call_off_move();
        }
        self.arrived[w].clear();
        self.refused[w] = 0;
        self.shares[w].incarnation = incarnation;
        Some(self.owed[w])
    }

    /// Worker `w`'s incarnation `incarnation` left for good: its unfinished share is
    /// written off whole and goes round the workers `here` (`Some`: the episodes moved).
    fn give_away(&mut self, w: usize, incarnation: u64, here: &[usize]) -> Option<u32> {
        if self.shares[w].incarnation != incarnation || self.share_complete(w) || here.is_empty() {
            return None;
        }
        self.call_off_move();
        let owed = self.owed[w];
        self.arrived[w].clear();
        self.refused[w] = 0;
        self.owed[w] = 0;
        self.set_share(w, 0);
        for (k, &v) in here.iter().cycle().take(owed as usize).enumerate() {
            self.owed[v] += 1;
            if k < here.len() {
                self.shares[v].revision += 1;
            }
            self.shares[v].episodes = self.owed[v];
        }
        Some(owed)
    }

    /// `progress` if it is of worker `worker`'s current share in this batch.
    fn progress_here(
        &self,
        epoch: u64,
        worker: usize,
        progress: Option<Progress>,
    ) -> Option<Progress> {
        progress.filter(|p| {
            p.incarnation == self.shares[worker].incarnation
                && p.epoch == epoch
                && p.version == self.version
        })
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
    /// What each worker's latest incarnation last said of its allotment (`None`: nothing
    /// yet, or it does not say: a joined host's workers, whose reports cross the bridge
    /// without it, neither give nor take slots).
    progress: Vec<Option<Progress>>,
    /// Workers that left and have no replacement coming (a joined host went away): they
    /// get no share until a new incarnation of theirs reports.
    departed: Vec<bool>,
    /// Whether a worker whose share is done takes over unstarted slots of another.
    take_over: bool,
    /// Whether every snapshot allots the next version's batch too (`run.policy_lag = 1`).
    lag: bool,
    /// `None` before the first allotment and between a batch's use and the next one.
    batch: Option<Batch>,
    /// With `lag`: the batch of the version after `batch`'s, allotted with it.
    ahead: Option<Batch>,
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

/// What [`Allotment::take_over`] did to the open batch.
#[derive(Debug, PartialEq, Eq)]
pub enum TakenOver {
    /// Nothing to move, or a cut share has not reached its worker yet.
    Nothing,
    /// A slow worker's share was cut: publish the allotment again.
    Cut,
    /// The cut reached its worker: this many slots went to another worker (publish the
    /// allotment again; 0 when the slow worker had started them all by then).
    Moved(u32),
}

impl Allotment {
    pub fn new(epoch: u64, workers: u32, episodes: usize, take_over: bool, lag: bool) -> Self {
        Self {
            epoch,
            schedule: Schedule::new(workers, episodes),
            incarnations: vec![None; workers as usize],
            progress: vec![None; workers as usize],
            departed: vec![false; workers as usize],
            take_over,
            lag,
            batch: None,
            ahead: None,
        }
    }

    /// The open batches: the one learned from next, and the one ahead of it.
    fn batches(&mut self) -> impl Iterator<Item = &mut Batch> {
        self.batch.iter_mut().chain(self.ahead.iter_mut())
    }

    /// The open batch of version `version`.
    fn batch_of(&mut self, version: u64) -> Option<&mut Batch> {
        self.batches().find(|b| b.version == version)
    }

    pub fn epoch(&self) -> u64 {
        self.epoch
    }

    /// Whether every worker has reported or is counted as departed: only then is an
    /// allotment addressed right.
    pub fn heard_every_worker(&self) -> bool {
        self.incarnations
            .iter()
            .zip(&self.departed)
            .all(|(heard, &departed)| heard.is_some() || departed)
    }

    /// Count every worker not heard from yet as departed (it gets no share until it
    /// reports): a restarted learner does not wait forever for a worker that is gone (a
    /// joined host that died while no learner listened). The workers it gave up on.
    pub fn depart_unheard(&mut self) -> Vec<u32> {
        let unheard: Vec<u32> = (0..self.incarnations.len() as u32)
            .filter(|&w| self.incarnations[w as usize].is_none())
            .collect();
        for &w in &unheard {
            self.departed[w as usize] = true;
        }
        unheard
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
        self.progress[w] = None;
        self.departed[w] = false;
        let written_off: Option<u32> = self
            .batches()
            .filter_map(|batch| batch.write_off(w, incarnation))
            .reduce(|a, b| a + b);
        written_off.map_or(Heard::Nothing, Heard::Reallotted)
    }

    /// Worker `worker` said how far it got with the allotment it obeys (a report of an
    /// incarnation other than the latest heard is old news).
    pub fn progressed(&mut self, worker: u32, progress: Progress) {
        let w = worker as usize;
        if self.incarnations.get(w).copied().flatten() == Some(progress.incarnation)
            && progress.epoch != 0
        {
            self.progress[w] = Some(progress);
        }
    }

    /// Worker `worker`'s incarnation `incarnation` stopped, and no replacement is coming
    /// (its host left the run): its unfinished share is written off whole, as a dead
    /// worker's is, and its slots go to the workers still there, so the batch does not
    /// wait for it; until a new incarnation of it reports it gets no share.
    pub fn left(&mut self, worker: u32, incarnation: u64) -> Heard {
        let w = worker as usize;
        if self.incarnations.get(w).copied().flatten() != Some(incarnation) {
            return Heard::Nothing;
        }
        self.departed[w] = true;
        self.progress[w] = None;
        let here: Vec<usize> = (0..self.departed.len())
            .filter(|&v| !self.departed[v])
            .collect();
        let moved: Option<u32> = self
            .batches()
            .filter_map(|batch| batch.give_away(w, incarnation, &here))
            .reduce(|a, b| a + b);
        moved.map_or(Heard::Nothing, Heard::Reallotted)
    }

    /// Allot version `version`'s batch (with a lag, the batch allotted ahead with the
    /// version before, as it stands, and the next version's); the shares to publish with
    /// it.
    pub fn open(&mut self, version: u64) -> Vec<Share> {
        let batch = match self.ahead.take() {
            Some(ahead) if ahead.version == version => ahead,
            _ => self.fresh(version),
        };
        self.batch = Some(batch);
        if self.lag {
            self.ahead = Some(self.fresh(version + 1));
        }
        self.shares()
    }

    /// A batch of version `version` as the schedule splits it over the workers here.
    fn fresh(&self, version: u64) -> Batch {
        let mut split = schedule_split(&self.schedule, version);
        // A departed worker's part goes round the others.
        let here: Vec<usize> = (0..split.len()).filter(|&v| !self.departed[v]).collect();
        if !here.is_empty() {
            let mut next = here.iter().cycle();
            for w in 0..split.len() {
                if self.departed[w] {
                    for _ in 0..std::mem::take(&mut split[w]) {
                        if let Some(&v) = next.next() {
                            split[v] += 1;
                        }
                    }
                }
            }
        }
        let shares: Vec<Share> = split
            .into_iter()
            .zip(&self.incarnations)
            .map(|(episodes, incarnation)| Share {
                incarnation: incarnation.unwrap_or(0),
                episodes,
                revision: 0,
            })
            .collect();
        Batch {
            version,
            arrived: vec![BTreeMap::new(); shares.len()],
            refused: vec![0; shares.len()],
            owed: shares.iter().map(|s| s.episodes).collect(),
            shares,
            moving: None,
        }
    }

    /// The shares of the open batch, then of the batch ahead (to publish again after a
    /// reallotment); empty when no batch is open.
    pub fn shares(&self) -> Vec<Share> {
        let Some(batch) = &self.batch else {
            return Vec::new();
        };
        let ahead = self.ahead.iter().flat_map(|a| &a.shares);
        batch.shares.iter().chain(ahead).copied().collect()
    }

    /// One step of moving unstarted slots from a slow worker to one that has started its
    /// whole share, from what the workers reported: finish the move under way once the
    /// cut share has reached its worker, or else cut the share of the worker with the most
    /// slots it has not started, so that they are shared with the idle one.
    pub fn take_over(&mut self) -> TakenOver {
        let epoch = self.epoch;
        let Some(batch) = self.batch.as_mut().filter(|_| self.take_over) else {
            return TakenOver::Nothing;
        };
        if let Some(moving) = batch.moving {
            let Some(seen) = batch
                .progress_here(epoch, moving.from, self.progress[moving.from])
                .filter(|p| p.revision >= moving.revision)
            else {
                return TakenOver::Nothing;
            };
            // From this report on the worker starts nothing beyond max(cap, started): the
            // rest of what it owed is free.
            let kept = moving.cap.max(seen.started).min(batch.owed[moving.from]);
            let moved = batch.owed[moving.from] - kept;
            batch.moving = None;
            if kept != moving.cap {
                batch.set_share(moving.from, kept);
            }
            batch.owed[moving.from] = kept;
            if moved > 0 {
                let to = batch.shares[moving.to].episodes + moved;
                batch.set_share(moving.to, to);
                batch.owed[moving.to] += moved;
            }
            return TakenOver::Moved(moved);
        }
        let workers = batch.shares.len();
        let here = |w: usize| batch.progress_here(epoch, w, self.progress[w]);
        // A worker that started its whole share (the share it holds is the latest), idle
        // ones first.
        let Some((to, idle)) = (0..workers)
            .filter_map(|w| {
                let p = here(w)?;
                let share = batch.shares[w];
                (p.revision == share.revision && p.started >= share.episodes)
                    .then_some((w, p.running == 0))
            })
            .max_by_key(|&(w, idle)| (idle, std::cmp::Reverse(w)))
        else {
            return TakenOver::Nothing;
        };
        // The worker with the most slots not started, as far as its reports say: one busy
        // with its share as it holds it now (an idle one starts its slots itself, and one
        // that has not seen its latest share yet may be starting the slots just given to
        // it), or one that has not reported on this version at all (it has started none
        // of it, as far as the learner knows; its share is unchanged since the allotment).
        let Some((from, unstarted)) = (0..workers)
            .filter(|&w| w != to && self.progress[w].is_some())
            .filter_map(|w| {
                let share = batch.shares[w];
                let started = match here(w) {
                    Some(p) if p.revision == share.revision && p.running > 0 => p.started,
                    Some(_) => return None,
                    None if share.revision == 0 => 0,
                    None => return None,
                };
                Some((w, share.episodes.saturating_sub(started)))
            })
            .max_by_key(|&(w, unstarted)| (unstarted, std::cmp::Reverse(w)))
        else {
            return TakenOver::Nothing;
        };
        // Half of them, so both end about together; a worker still running its last
        // episode takes one only when the other has two or more to go.
        let share = if idle {
            unstarted.div_ceil(2)
        } else {
            unstarted / 2
        };
        if share == 0 {
            return TakenOver::Nothing;
        }
        let cap = batch.shares[from].episodes - share;
        batch.set_share(from, cap);
        batch.moving = Some(Move {
            from,
            to,
            cap,
            revision: batch.shares[from].revision,
        });
        TakenOver::Cut
    }

    /// Take `episode` into the open batch if its ticket names a slot of it; otherwise
    /// hand it back (it is stale: another version, learner or incarnation).
    pub fn admit(&mut self, ticket: Ticket, episode: Episode) -> Result<(), Episode> {
        let epoch = self.epoch;
        let Some(batch) = self.batch_of(ticket.batch) else {
            return Err(episode);
        };
        let w = episode.worker as usize;
        if !batch.open_slot(epoch, w, episode.policy_version, ticket) {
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
        let epoch = self.epoch;
        match self.batch_of(ticket.batch) {
            Some(batch) if batch.open_slot(epoch, w, version, ticket) => {
                batch.call_off_move();
                batch.refused[w] += 1;
                batch.owed[w] += 1;
                batch.set_share(w, batch.owed[w]);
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

    /// A ticket of version 0's batch.
    fn ticket(epoch: u64, incarnation: u64, slot: u32) -> Ticket {
        Ticket {
            epoch,
            batch: 0,
            incarnation,
            slot,
        }
    }

    /// Three workers heard at incarnation 0, E = 4, version 0 open: shares 2, 1, 1.
    fn opened() -> Allotment {
        let mut allotment = Allotment::new(9, 3, 4, true, false);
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
        let shares = allotment.shares();
        assert_eq!(
            shares[0],
            Share {
                incarnation: 1,
                episodes: 2,
                revision: 0,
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
        assert_eq!(allotment.shares()[1].episodes, 2);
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

    fn progress(revision: u32, started: u32, running: u32) -> Progress {
        Progress {
            incarnation: 0,
            epoch: 9,
            version: 0,
            revision,
            started,
            running,
        }
    }

    /// Three workers at incarnation 0, E = 12, version 0 open: shares of 4.
    fn opened_twelve(take_over: bool) -> Allotment {
        let mut allotment = Allotment::new(9, 3, 12, take_over, false);
        for w in 0..3 {
            allotment.heard(w, 0);
        }
        allotment.open(0);
        allotment
    }

    fn episodes(allotment: &Allotment) -> Vec<u32> {
        let shares = allotment.shares();
        shares.iter().map(|s| s.episodes).collect()
    }

    #[test]
    fn slots_move_to_a_worker_done_with_its_share_only_once_the_cut_reaches_the_slow_one() {
        let mut allotment = opened_twelve(true);
        assert_eq!(allotment.take_over(), TakenOver::Nothing, "nobody reported");
        allotment.progressed(0, progress(0, 4, 0)); // done and idle
        allotment.progressed(1, progress(0, 4, 1)); // done, running its last
        allotment.progressed(2, progress(0, 1, 1)); // three not started
        assert_eq!(allotment.take_over(), TakenOver::Cut);
        // Worker 2 keeps one of its three unstarted slots for now; the idle worker is to
        // take two, but nothing is given before worker 2 has seen the cut.
        assert_eq!(episodes(&allotment), vec![4, 4, 2]);
        assert_eq!(allotment.take_over(), TakenOver::Nothing, "no answer yet");
        allotment.progressed(2, progress(0, 2, 1)); // an old report
        assert_eq!(
            allotment.take_over(),
            TakenOver::Nothing,
            "not the cut's revision"
        );
        // It saw the cut after it had started a third: that one stays its own.
        allotment.progressed(2, progress(1, 3, 1));
        assert_eq!(allotment.take_over(), TakenOver::Moved(1));
        assert_eq!(episodes(&allotment), vec![5, 4, 3]);
        let revisions: Vec<u32> = allotment.shares().iter().map(|s| s.revision).collect();
        assert_eq!(revisions, vec![1, 0, 2]);
        // Worker 0 has not reported its new share yet: no further move.
        assert_eq!(allotment.take_over(), TakenOver::Nothing);

        // The batch is what the shares now say: worker 2's slots 0-2, worker 0's 0-4.
        for slot in 0..4 {
            allotment
                .admit(ticket(9, 0, slot), episode(1, u64::from(slot), 0))
                .expect("worker 1's");
        }
        for slot in 0..3 {
            allotment
                .admit(ticket(9, 0, slot), episode(2, u64::from(slot), 0))
                .expect("worker 2's");
        }
        assert!(allotment.admit(ticket(9, 0, 3), episode(2, 3, 0)).is_err());
        for slot in 0..5 {
            assert!(allotment.take_batch().is_none());
            allotment
                .admit(ticket(9, 0, slot), episode(0, u64::from(slot), 0))
                .expect("worker 0's, the moved one too");
        }
        assert_eq!(allotment.take_batch().map(|b| b.len()), Some(12));
    }

    #[test]
    fn a_slot_started_before_the_cut_arrived_is_never_given_away() {
        let mut allotment = opened_twelve(true);
        allotment.progressed(0, progress(0, 4, 0));
        allotment.progressed(2, progress(0, 1, 1)); // an old report: it is faster
        assert_eq!(allotment.take_over(), TakenOver::Cut);
        assert_eq!(episodes(&allotment), vec![4, 4, 2]);
        // By the time the cut arrived it had started all four.
        allotment.progressed(2, progress(1, 4, 1));
        assert_eq!(allotment.take_over(), TakenOver::Moved(0));
        assert_eq!(episodes(&allotment), vec![4, 4, 4]);
        for slot in 0..4 {
            allotment
                .admit(ticket(9, 0, slot), episode(2, u64::from(slot), 0))
                .expect("all of worker 2's slots are still its own");
        }
    }

    #[test]
    fn nothing_moves_when_switched_off_or_without_word_from_a_worker() {
        let mut off = opened_twelve(false);
        off.progressed(0, progress(0, 4, 0));
        off.progressed(2, progress(0, 0, 1));
        assert_eq!(off.take_over(), TakenOver::Nothing);
        // Worker 2 never says how far it got (a joined host's, over the bridge): nobody
        // takes its slots, since it could never confirm a cut.
        let mut silent = opened_twelve(true);
        silent.progressed(0, progress(0, 4, 0));
        let unknown = Progress {
            epoch: 0,
            ..progress(0, 0, 0)
        };
        silent.progressed(2, unknown);
        silent.progressed(1, progress(0, 4, 1));
        assert_eq!(silent.take_over(), TakenOver::Nothing);
        // An idle worker starts its own unstarted slot at once: two idle workers never
        // pass a slot back and forth.
        let mut idle = opened_twelve(true);
        idle.progressed(0, progress(0, 4, 0));
        idle.progressed(1, progress(0, 3, 0));
        assert_eq!(idle.take_over(), TakenOver::Nothing);
    }

    #[test]
    fn slots_just_given_to_a_worker_are_not_taken_before_it_has_seen_them() {
        let mut allotment = opened_twelve(true);
        allotment.progressed(0, progress(0, 4, 0));
        allotment.progressed(1, progress(0, 4, 1));
        allotment.progressed(2, progress(0, 2, 1));
        assert_eq!(allotment.take_over(), TakenOver::Cut);
        allotment.progressed(2, progress(1, 2, 1));
        assert_eq!(allotment.take_over(), TakenOver::Moved(1));
        assert_eq!(episodes(&allotment), vec![5, 4, 3]);
        // Worker 2 has started all of what it kept (running its last) and worker 0's
        // report still says 4 of 4: worker 0 is not a victim until it reports its share
        // of 5, and then it is busy with the slot it got.
        allotment.progressed(2, progress(1, 3, 1));
        assert_eq!(allotment.take_over(), TakenOver::Nothing);
        allotment.progressed(0, progress(1, 5, 1));
        assert_eq!(allotment.take_over(), TakenOver::Nothing);
    }

    #[test]
    fn a_cut_workers_replacement_calls_the_move_off_and_owes_the_whole_share() {
        let mut allotment = opened_twelve(true);
        allotment.progressed(0, progress(0, 4, 0));
        allotment.progressed(2, progress(0, 1, 1));
        assert_eq!(allotment.take_over(), TakenOver::Cut);
        allotment
            .admit(ticket(9, 0, 0), episode(2, 0, 0))
            .expect("fits");
        assert_eq!(allotment.heard(2, 1), Heard::Reallotted(4));
        assert_eq!(episodes(&allotment), vec![4, 4, 4]);
        assert_eq!(allotment.shares()[2].incarnation, 1);
        // The dead one's answer comes too late to count.
        allotment.progressed(2, progress(1, 1, 1));
        assert_eq!(allotment.take_over(), TakenOver::Nothing);
    }

    #[test]
    fn a_worker_that_left_has_its_share_written_off_and_shared_by_the_others() {
        let mut allotment = opened_twelve(true);
        allotment
            .admit(ticket(9, 0, 0), episode(1, 0, 0))
            .expect("fits");
        assert_eq!(allotment.left(1, 7), Heard::Nothing, "not its incarnation");
        assert_eq!(allotment.left(1, 0), Heard::Reallotted(4));
        assert_eq!(episodes(&allotment), vec![6, 0, 6]);
        assert!(allotment.admit(ticket(9, 0, 1), episode(1, 1, 0)).is_err());
        for w in [0, 2] {
            for slot in 0..6 {
                allotment
                    .admit(ticket(9, 0, slot), episode(w, u64::from(slot), 0))
                    .expect("the others' grown shares");
            }
        }
        assert_eq!(allotment.take_batch().map(|b| b.len()), Some(12));
        // It gets no share until it is back; then the schedule's again.
        assert_eq!(episodes_of(allotment.open(1)), vec![6, 0, 6]);
        assert_eq!(allotment.heard(1, 1), Heard::Nothing);
        assert_eq!(episodes_of(allotment.open(2)), vec![4, 4, 4]);
    }

    fn episodes_of(shares: Vec<Share>) -> Vec<u32> {
        shares.iter().map(|s| s.episodes).collect()
    }

    /// A ticket of the batch of version `batch`.
    fn ticket_of(batch: u64, incarnation: u64, slot: u32) -> Ticket {
        Ticket {
            batch,
            ..ticket(9, incarnation, slot)
        }
    }

    /// Three workers at incarnation 0, E = 4, a policy lag of one, version 0 open.
    fn opened_with_lag() -> Allotment {
        let mut allotment = Allotment::new(9, 3, 4, true, true);
        for w in 0..3 {
            allotment.heard(w, 0);
        }
        // The open batch's shares, then the batch ahead's (version 1: the schedule rotates
        // the extra episode to worker 1).
        assert_eq!(episodes_of(allotment.open(0)), vec![2, 1, 1, 1, 2, 1]);
        allotment
    }

    #[test]
    fn with_a_lag_episodes_started_ahead_wait_for_their_batch_and_fill_it() {
        let mut allotment = opened_with_lag();
        // Worker 2 is done with version 0's share and starts its share of version 1's
        // batch with policy 0; a version-0 episode cannot claim to be of batch 2.
        allotment
            .admit(ticket_of(1, 0, 0), episode(2, 1, 0))
            .expect("ahead, policy one version back");
        assert!(allotment
            .admit(ticket_of(2, 0, 0), episode(2, 2, 0))
            .is_err());
        // Nor can an episode of policy 1 belong to batch 0.
        assert!(allotment
            .admit(ticket_of(0, 0, 0), episode(1, 3, 1))
            .is_err());
        for (w, slot, index) in [(0, 0, 0), (0, 1, 1), (1, 0, 0), (2, 0, 0)] {
            allotment
                .admit(ticket_of(0, 0, slot), episode(w, index, 0))
                .expect("version 0's batch");
        }
        assert_eq!(allotment.take_batch().map(|b| b.len()), Some(4));
        // Version 1's batch is the one allotted ahead, with what arrived for it already.
        assert_eq!(episodes_of(allotment.open(1)), vec![1, 2, 1, 1, 1, 2]);
        assert!(allotment.take_batch().is_none());
        for (w, slot, index) in [(0, 0, 2), (1, 0, 1), (1, 1, 2)] {
            allotment
                .admit(ticket_of(1, 0, slot), episode(w, index, 1))
                .expect("version 1's batch, on-policy");
        }
        let batch = allotment.take_batch().expect("complete");
        let versions: Vec<u64> = batch.iter().map(|e| e.policy_version).collect();
        // In (index, worker) order: (1, 1), (1, 2) — the lagged one —, (2, 0), (2, 1).
        assert_eq!(versions, vec![1, 0, 1, 1]);
    }

    #[test]
    fn with_a_lag_a_replacement_owes_both_of_its_predecessors_shares() {
        let mut allotment = opened_with_lag();
        allotment
            .admit(ticket_of(0, 0, 0), episode(1, 0, 0))
            .expect("version 0's batch");
        allotment
            .admit(ticket_of(1, 0, 0), episode(0, 2, 0))
            .expect("ahead");
        // Worker 1's version-0 share is whole and stays; its share ahead (2) is not and
        // goes to the replacement. Worker 0's share ahead is whole, its version-0 share (2)
        // is not.
        assert_eq!(allotment.heard(1, 1), Heard::Reallotted(2));
        assert_eq!(allotment.heard(0, 1), Heard::Reallotted(2));
        let incarnations: Vec<u64> = allotment.shares().iter().map(|s| s.incarnation).collect();
        assert_eq!(incarnations, vec![1, 0, 0, 0, 1, 0]);
        assert!(allotment
            .admit(ticket_of(1, 1, 0), episode(1, 1 << 32, 0))
            .is_ok());
        // A host that leaves gives both of its shares away.
        let mut left = opened_with_lag();
        assert_eq!(left.left(2, 0), Heard::Reallotted(2));
        assert_eq!(episodes_of(left.shares()), vec![3, 1, 0, 2, 2, 0]);
    }

    #[test]
    fn a_worker_never_heard_is_given_up_on_and_gets_a_share_once_it_reports() {
        let mut allotment = Allotment::new(9, 3, 12, true, false);
        allotment.heard(0, 0);
        allotment.heard(2, 0);
        assert!(!allotment.heard_every_worker());
        assert_eq!(allotment.depart_unheard(), vec![1]);
        assert!(allotment.heard_every_worker());
        assert_eq!(episodes_of(allotment.open(0)), vec![6, 0, 6]);
        assert_eq!(allotment.heard(1, 0), Heard::Nothing);
        allotment.take_batch();
        assert_eq!(episodes_of(allotment.open(1)), vec![4, 4, 4]);
    }
}
