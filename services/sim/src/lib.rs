//! The simulator service: hosts a batch of K environments for one worker and steps them
//! on request. It knows nothing of policies.
//!
//! A request whose header names another run (a stray process of an earlier run) is
//! refused with a logged reason and not answered; the simulator goes on serving its own.
//!
//! Each request carries one command per environment (step with this action, or hold);
//! the response carries each environment's state, reward and ending flags. When a step
//! ends an episode the simulator resets that environment at once and reports the new
//! start state with the new episode's index among the worker's episodes: the simulator
//! numbers its worker's episodes 0, 1, 2, … in the order they start, and draws every start
//! state from `seeding::rng(seed, Stream::Reset, worker, index)`, exactly as the in-process
//! loop does, so the start states do not depend on which process runs the episode. A
//! simulator that replaces a dead one starts numbering where the launcher tells it
//! (`first_episode`), so no index is used twice.

use std::time::Duration;

use gprl_rl::seeding::{self, Stream};
use gprl_rl::{EnvError, Environment};
use gprl_wire::layout::{Command, ReportMut, SimLayout};
use gprl_wire::messages::SimHeader;
use gprl_wire::{run, Channel, RunId, ServiceNames, WireError};

/// How a simulator is set up.
#[derive(Clone, Copy, Debug)]
pub struct SimOptions {
    pub run: RunId,
    /// The worker this simulator serves.
    pub worker: u32,
    /// The run seed (start states derive from it).
    pub seed: u64,
    /// The index of the first episode this simulator starts.
    pub first_episode: u64,
    /// How long to poll for the next request before sleeping on the event service.
    pub spin: Duration,
    /// Test-only fault: report a NaN reward for every `n`-th environment step (counted
    /// over the whole batch), as a diverging simulator would. `None` in real runs.
    pub nan_reward_every: Option<u64>,
}

/// What a simulator did, when it stops.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SimStats {
    pub requests: u64,
    pub env_steps: u64,
    pub episodes_started: u64,
    /// Requests refused because their header named another run.
    pub refused_requests: u64,
}

#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error(transparent)]
    Wire(#[from] WireError),
    #[error("a request for {got:?} reached a simulator of {expected:?}")]
    WrongBatch {
        expected: SimLayout,
        got: Option<SimLayout>,
    },
    #[error("the batch mixes environments of different dimensions")]
    MixedBatch,
    #[error("action {action:?} for environment {env} is not finite")]
    BadAction { env: usize, action: Vec<f64> },
    /// An environment failed (a Python environment raised): the simulator stops, the
    /// episode in flight is lost, and the launcher replaces the simulator.
    #[error("environment {env}")]
    Environment {
        env: usize,
        #[source]
        source: EnvError,
    },
}

/// How long to sleep on the event service at most before looking for a stop request.
const BLOCK: Duration = Duration::from_millis(100);

/// Serve requests for `envs` until a stop signal (SIGINT, SIGTERM, SIGHUP).
pub fn serve(envs: Vec<Box<dyn Environment>>, options: SimOptions) -> Result<SimStats, SimError> {
    let mut sim = Simulator::new(envs, options)?;
    let node = run::node(options.run, &format!("sim-{}", options.worker))?;
    let names = ServiceNames::new(options.run);
    let requests = Channel::open(&node, names.sim_requests(options.worker)?)?.receiver()?;
    let responses = Channel::open(&node, names.sim_responses(options.worker)?)?
        .sender(sim.layout.response_values())?;

    loop {
        requests.wait(options.spin, BLOCK)?;
        let mut served = false;
        while let Some(arrival) = requests.receive()? {
            served = true;
            let request = match arrival {
                Ok(request) => request,
                Err(refused) => {
                    sim.stats.refused_requests += 1;
                    eprintln!(
                        "sim {}: refused request {}: {}",
                        options.worker, refused.header.sequence, refused.reason
                    );
                    continue;
                }
            };
            sim.check(request.header(), request.items())?;
            let header = sim.layout.header(options.run.0, request.header().sequence);
            responses.send_slice(sim.layout.response_values(), header, |reports| {
                sim.serve(request.items(), reports)
            })?;
        }
        if !served && run::stop_requested(&node) {
            return Ok(sim.stats);
        }
    }
}

/// One environment of the batch and the episode it is in.
struct Slot {
    env: Box<dyn Environment>,
    started: bool,
}

/// The batch of environments and what the simulator did with them.
struct Simulator {
    slots: Vec<Slot>,
    layout: SimLayout,
    options: SimOptions,
    stats: SimStats,
}

impl Simulator {
    fn new(envs: Vec<Box<dyn Environment>>, options: SimOptions) -> Result<Self, SimError> {
        let dims = |env: &dyn Environment| (env.state_dim(), env.action_space().dim());
        let (state_dim, action_dim) = envs.first().map_or((0, 0), |env| dims(env.as_ref()));
        if envs
            .iter()
            .any(|env| dims(env.as_ref()) != (state_dim, action_dim))
        {
            return Err(SimError::MixedBatch);
        }
        let layout = SimLayout {
            envs: envs.len(),
            state_dim,
            action_dim,
        };
        let slots = envs
            .into_iter()
            .map(|env| Slot {
                env,
                started: false,
            })
            .collect();
        Ok(Self {
            slots,
            layout,
            options,
            stats: SimStats::default(),
        })
    }

    /// Refuse a request that does not fit the batch or carries an action that is not a
    /// number (a worker's fault, not the environment's).
    fn check(&self, header: &SimHeader, values: &[f64]) -> Result<(), SimError> {
        let got = SimLayout::of_request(header, values.len());
        if got != Some(self.layout) {
            return Err(SimError::WrongBatch {
                expected: self.layout,
                got,
            });
        }
        let actions = self.layout.commands(values).map(|c| c.step());
        match actions
            .enumerate()
            .find(|(_, action)| action.is_some_and(|a| a.iter().any(|v| !v.is_finite())))
        {
            Some((env, action)) => Err(SimError::BadAction {
                env,
                action: action.unwrap_or_default().to_vec(),
            }),
            None => Ok(()),
        }
    }

    /// Apply one checked request, writing one report per environment.
    fn serve(&mut self, commands: &[f64], reports: &mut [f64]) -> Result<(), SimError> {
        let commands = self.layout.commands(commands);
        let reports = self.layout.reports_mut(reports);
        for (env, ((slot, command), report)) in
            self.slots.iter_mut().zip(commands).zip(reports).enumerate()
        {
            serve_one(slot, command, report, &self.options, &mut self.stats)
                .map_err(|source| SimError::Environment { env, source })?;
        }
        self.stats.requests += 1;
        Ok(())
    }
}

/// Apply one command to one environment; start its next episode when this one ended.
fn serve_one(
    slot: &mut Slot,
    command: Command<'_>,
    mut report: ReportMut<'_>,
    options: &SimOptions,
    stats: &mut SimStats,
) -> Result<(), EnvError> {
    if let (true, Some(action)) = (slot.started, command.step()) {
        let outcome = slot.env.step(action)?;
        stats.env_steps += 1;
        let reward = match options.nan_reward_every {
            Some(n) if stats.env_steps % n == 0 => f64::NAN,
            _ => outcome.reward,
        };
        report.stepped(reward, outcome.terminated, outcome.truncated);
        slot.started = !outcome.done();
    }
    report.state(slot.env.state());
    if !slot.started {
        let index = options.first_episode + stats.episodes_started;
        let mut reset_rng = seeding::rng(options.seed, Stream::Reset, options.worker, index);
        slot.env.reset(&mut reset_rng)?;
        slot.started = true;
        stats.episodes_started += 1;
        report.started(index, slot.env.state());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use gprl_rl::envs::mountain_car::{self, MountainCar};
    use gprl_wire::layout::Report;

    const SEED: u64 = 11;
    const WORKER: u32 = 2;

    fn options(first_episode: u64) -> SimOptions {
        SimOptions {
            run: RunId(7),
            worker: WORKER,
            seed: SEED,
            first_episode,
            spin: Duration::ZERO,
            nan_reward_every: None,
        }
    }

    fn car(max_steps: usize) -> MountainCar {
        MountainCar::new(&mountain_car::Config { max_steps })
    }

    fn simulator(envs: usize, max_steps: usize, first_episode: u64) -> Simulator {
        let envs = (0..envs)
            .map(|_| Box::new(car(max_steps)) as Box<dyn Environment>)
            .collect();
        Simulator::new(envs, options(first_episode)).expect("one kind of environment")
    }

    /// The start state of the worker's episode `index`, as the in-process loop draws it.
    fn start_of(index: u64) -> Vec<f64> {
        let mut env = car(200);
        env.reset(&mut seeding::rng(SEED, Stream::Reset, WORKER, index))
            .expect("resets");
        env.state().to_vec()
    }

    /// A request of `actions` (`None`: hold) as the worker writes it.
    fn request(sim: &Simulator, actions: &[Option<f64>]) -> (SimHeader, Vec<f64>) {
        let mut values = vec![0.0; sim.layout.request_values()];
        for (command, action) in sim.layout.commands_mut(&mut values).zip(actions) {
            if let Some(action) = action {
                let mut command = command;
                command.step()[0] = *action;
            }
        }
        (sim.layout.header(7, 0), values)
    }

    /// Serve `actions`, returning the response's values.
    fn serve(sim: &mut Simulator, actions: &[Option<f64>]) -> Vec<f64> {
        let (header, values) = request(sim, actions);
        sim.check(&header, &values).expect("a valid request");
        let mut reports = vec![0.0; sim.layout.response_values()];
        sim.serve(&values, &mut reports)
            .expect("the environments step");
        reports
    }

    fn reports<'a>(sim: &Simulator, values: &'a [f64]) -> Vec<Report<'a>> {
        sim.layout.reports(values).collect()
    }

    #[test]
    fn the_first_request_starts_every_environment_numbered_from_the_first_episode() {
        let mut sim = simulator(3, 200, 40);
        let values = serve(&mut sim, &[None; 3]);
        for (env, report) in reports(&sim, &values).iter().enumerate() {
            let index = 40 + env as u64;
            assert_eq!(report.started(), Some((index, start_of(index).as_slice())));
            assert!(!report.stepped());
        }
        assert_eq!(sim.stats.episodes_started, 3);
        assert_eq!(sim.stats.requests, 1);
    }

    #[test]
    fn a_held_environment_stays_and_a_stepped_one_moves_as_the_environment_does() {
        let mut sim = simulator(2, 200, 0);
        serve(&mut sim, &[None; 2]);
        let values = serve(&mut sim, &[None, Some(2.0)]);
        let [held, stepped] = reports(&sim, &values)[..] else {
            panic!("two reports")
        };

        assert!(!held.stepped() && held.started().is_none());
        assert_eq!(held.reward(), 0.0);
        assert_eq!(held.state(), start_of(0).as_slice());

        let mut expected = car(200);
        expected
            .reset(&mut seeding::rng(SEED, Stream::Reset, WORKER, 1))
            .expect("resets");
        let outcome = expected.step(&[2.0]).expect("steps");
        assert!(stepped.stepped());
        assert_eq!(stepped.reward(), outcome.reward);
        assert_eq!(stepped.state(), expected.state());
        assert_eq!(sim.stats.env_steps, 1);
    }

    #[test]
    fn an_ended_episode_restarts_with_the_next_index_and_reports_its_final_state() {
        let mut sim = simulator(2, 3, 0);
        serve(&mut sim, &[None; 2]);
        let mut last = Vec::new();
        for _ in 0..3 {
            last = serve(&mut sim, &[Some(0.0), None]);
        }
        let [ended, held] = reports(&sim, &last)[..] else {
            panic!("two reports")
        };
        assert!(ended.stepped() && ended.truncated() && !ended.terminated());
        let start = start_of(2);
        assert_eq!(
            ended.started(),
            Some((2, start.as_slice())),
            "after 0 and 1"
        );
        assert_ne!(
            ended.state(),
            start.as_slice(),
            "the final state, not the new start"
        );
        assert!(held.started().is_none(), "the held environment goes on");
    }

    #[test]
    fn a_request_that_does_not_fit_the_batch_or_carries_no_number_is_refused() {
        let sim = simulator(2, 200, 0);
        let (header, values) = request(&sim, &[None, Some(f64::NAN)]);
        assert!(matches!(
            sim.check(&header, &values),
            Err(SimError::BadAction { env: 1, .. })
        ));
        assert!(matches!(
            sim.check(&header, &values[..2]),
            Err(SimError::WrongBatch { got: Some(_), .. })
        ));
        let wider = SimHeader {
            action_dim: 2,
            ..header
        };
        assert!(matches!(
            sim.check(&wider, &values),
            Err(SimError::WrongBatch { .. })
        ));
        // A held environment's action is not looked at.
        let (header, mut values) = request(&sim, &[None, Some(1.0)]);
        values[1] = f64::NAN;
        assert!(sim.check(&header, &values).is_ok());
    }
}
