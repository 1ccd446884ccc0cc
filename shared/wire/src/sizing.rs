//! How the launcher sizes each of the run's services. The limits are fixed when the
//! launcher creates a service; every other process opens it and inherits them, and a
//! process that needs more ports than these is refused.
//!
//! iceoryx2's defaults (2 publishers, buffer 2, overwrite the oldest sample) would lose
//! episodes, so the episode service turns safe overflow off: a full buffer makes the
//! worker wait, it never drops an episode.

use crate::layout::{EpisodeLayout, SimLayout};

/// What the service limits are sized from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Limits {
    pub workers: u32,
    pub envs_per_worker: u32,
    /// The longest episode an environment produces (its step limit).
    pub max_episode_steps: usize,
    /// The environment's state and action dimensions.
    pub state_dim: usize,
    pub action_dim: usize,
    /// The largest encoded policy snapshot the learner will publish
    /// ([`crate::codec::snapshot_capacity`]).
    pub snapshot_bytes: usize,
}

/// The limits of one data service.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Sizing {
    pub publishers: usize,
    pub subscribers: usize,
    /// Unread samples a subscriber may have queued.
    pub buffer: usize,
    /// Samples a subscriber may hold at once while it reads them.
    pub borrowed: usize,
    /// Samples a late subscriber gets on connecting.
    pub history: usize,
    /// Whether a full buffer overwrites its oldest sample (instead of the sender waiting).
    pub safe_overflow: bool,
}

impl Limits {
    /// Values of the longest episode ([`EpisodeLayout`]): what a worker's episode sender
    /// is made for.
    pub fn episode_values(&self) -> usize {
        EpisodeLayout::most_values(self.state_dim, self.action_dim, self.max_episode_steps)
    }

    /// Bytes of the largest snapshot sample: the encoding and the allotment behind it.
    pub fn snapshot_sample_bytes(&self) -> usize {
        self.snapshot_bytes
            .saturating_add(crate::codec::allotment_bytes(crate::codec::most_shares(
                self.workers,
            )))
    }

    /// The layout of one worker's simulator line.
    pub fn sim_layout(&self) -> SimLayout {
        SimLayout {
            envs: self.envs_per_worker as usize,
            state_dim: self.state_dim,
            action_dim: self.action_dim,
        }
    }

    /// Nodes that may hold a service: launcher, learner, every worker and simulator, and a
    /// few spare for tools that look in.
    pub fn nodes(&self) -> usize {
        2 * self.workers as usize + 4
    }

    /// Complete episodes from all workers to the learner: no overflow, a worker waits when
    /// the learner's buffer for it is full. The buffer has room for a whole batch of one
    /// worker's environments finishing at once.
    pub fn episode_sizing(&self) -> Sizing {
        Sizing {
            publishers: self.workers as usize,
            subscribers: 2,
            buffer: (2 * self.envs_per_worker as usize).clamp(16, 512),
            borrowed: 4,
            history: 0,
            safe_overflow: false,
        }
    }

    /// Policy snapshots from the learner: only the latest matters, so a slow reader may
    /// miss versions (safe overflow on), and a late one gets the latest at once (history 1).
    pub fn snapshot_sizing(&self) -> Sizing {
        Sizing {
            publishers: 1,
            subscribers: self.workers as usize + 2,
            buffer: 1,
            borrowed: 1,
            history: 1,
            safe_overflow: true,
        }
    }

    /// A request or response line between one worker and its simulator: one at a time,
    /// never overwritten.
    pub fn sim_line_sizing(&self) -> Sizing {
        Sizing {
            publishers: 1,
            subscribers: 1,
            buffer: 2,
            borrowed: 2,
            history: 0,
            safe_overflow: false,
        }
    }

    /// The learner's progress reports to the launcher: every one kept (they become
    /// metrics.csv).
    pub fn learner_report_sizing(&self) -> Sizing {
        Sizing {
            publishers: 1,
            subscribers: 2,
            buffer: 4096,
            borrowed: 2,
            history: 0,
            safe_overflow: false,
        }
    }

    /// The workers' counts: cumulative, so only the latest of each worker matters. Read by
    /// the launcher and by the learner (which hears a replaced worker from them).
    pub fn worker_report_sizing(&self) -> Sizing {
        Sizing {
            publishers: self.workers as usize,
            subscribers: 3,
            buffer: 16,
            borrowed: 2,
            history: 0,
            safe_overflow: true,
        }
    }
}
