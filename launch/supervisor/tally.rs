//! The run's episode accounting: what the learner and the workers reported, summed over
//! the incarnations a run's restarts make.

use std::collections::BTreeMap;

use anyhow::Result;
use gprl_wire::messages::{LearnerReport, ReportHeader, ReportKind, WorkerReport};
use gprl_wire::{Received, Receiver, Refused};

/// The learner's episode counts, as one incarnation reported them.
#[derive(Clone, Copy, Debug, Default)]
pub struct LearnerCounts {
    pub received: u64,
    pub stale: u64,
    pub refused: u64,
    pub duplicates: u64,
    pub written_off: u64,
    pub moved: u64,
}

impl LearnerCounts {
    pub fn of(report: &LearnerReport) -> Self {
        Self {
            received: report.received,
            stale: report.stale,
            refused: report.refused,
            duplicates: report.duplicates,
            written_off: report.written_off,
            moved: report.moved,
        }
    }

    pub fn plus(&self, other: &Self) -> Self {
        Self {
            received: self.received + other.received,
            stale: self.stale + other.stale,
            refused: self.refused + other.refused,
            duplicates: self.duplicates + other.duplicates,
            written_off: self.written_off + other.written_off,
            moved: self.moved + other.moved,
        }
    }
}

/// What the services reported, across their incarnations.
#[derive(Default)]
pub struct Tally {
    /// Update reports not yet written to the metrics.
    pub updates: Vec<LearnerReport>,
    /// The latest report of the current learner incarnation.
    pub learner: Option<LearnerReport>,
    /// The counts of learner incarnations that are gone.
    pub learner_banked: LearnerCounts,
    pub finished: Option<LearnerReport>,
    /// The latest report of each worker's current incarnation.
    workers: BTreeMap<u32, WorkerReport>,
    /// Published and discarded by worker incarnations that are gone (published also by
    /// worker index).
    banked_published: u64,
    banked_published_by_worker: BTreeMap<u32, u64>,
    banked_discarded: u64,
    /// Episodes in flight in worker pairs that were replaced.
    pub lost_in_flight: u64,
}

impl Tally {
    /// Read every report that arrived on `receiver` into the tally (a report of another
    /// run is said and skipped); the learner's update reports wait in `updates`.
    pub fn take_reports<R: Report>(&mut self, receiver: &Receiver<R, ReportHeader>) -> Result<()> {
        while let Some(arrival) = receiver.receive()? {
            if let Some(report) = the_report(arrival) {
                report.file_into(self);
            }
        }
        Ok(())
    }

    pub fn bank_learner(&mut self) {
        if let Some(report) = self.learner.take() {
            self.learner_banked = self.learner_banked.plus(&LearnerCounts::of(&report));
        }
    }

    pub fn bank_worker(&mut self, worker: u32) {
        if let Some(report) = self.workers.remove(&worker) {
            self.banked_published += report.published;
            *self.banked_published_by_worker.entry(worker).or_default() += report.published;
            self.banked_discarded += report.discarded;
            self.lost_in_flight += report.in_flight;
        }
    }

    /// Workers whose current incarnation has reported at least once (its hello).
    pub fn workers_heard(&self) -> usize {
        self.workers.len()
    }

    pub fn workers_closed(&self) -> usize {
        self.workers.values().filter(|w| w.closing != 0).count()
    }

    /// Episodes published by each of `workers` worker indices, over their incarnations.
    pub fn published_by_worker(&self, workers: u32) -> Vec<u64> {
        (0..workers)
            .map(|w| {
                self.banked_published_by_worker
                    .get(&w)
                    .copied()
                    .unwrap_or(0)
                    + self.workers.get(&w).map_or(0, |r| r.published)
            })
            .collect()
    }

    /// Episodes published and discarded by every worker incarnation.
    pub fn worker_totals(&self) -> (u64, u64) {
        let current = self.workers.values();
        (
            self.banked_published + current.clone().map(|w| w.published).sum::<u64>(),
            self.banked_discarded + current.map(|w| w.discarded).sum::<u64>(),
        )
    }
}

/// A report a service sends the launcher, and where the tally keeps it.
pub trait Report: gprl_wire::ports::Item {
    fn file_into(self, tally: &mut Tally);
}

impl Report for LearnerReport {
    fn file_into(self, tally: &mut Tally) {
        match self.kind {
            ReportKind::Update => tally.updates.push(self),
            ReportKind::Finished => tally.finished = Some(self),
            ReportKind::Closing => {}
        }
        tally.learner = Some(self);
    }
}

impl Report for WorkerReport {
    fn file_into(self, tally: &mut Tally) {
        tally.workers.insert(self.worker, self);
    }
}

/// The one report a sample carries; a report of another run is said and skipped.
fn the_report<R: Report>(
    arrival: Result<Received<R, ReportHeader>, Refused<ReportHeader>>,
) -> Option<R> {
    match arrival {
        Ok(sample) => sample.items().first().copied(),
        Err(refused) => {
            eprintln!("refused a report: {}", refused.reason);
            None
        }
    }
}
