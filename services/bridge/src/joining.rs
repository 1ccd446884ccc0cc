//! What a joining host's launcher does on the network: ask the learner host for a place
//! in its run, then watch for the run's end (the learner host's stop order, or the
//! learner host going away).

use std::time::{Duration, Instant};

use gprl_wire::RunId;
use zenoh::sample::SampleKind;
use zenoh::Session;

use crate::codec::{self, Control, JoinReply, JoinRequest, Welcome};
use crate::keys::{self, Keys};
use crate::network::{
    self, Credentials, Endpoint, Inbox, Side, Subscription, Transport, CONTROL_QUEUE,
};
use crate::BridgeError;

/// How long the learner host's bridge may be away before a joined host takes the learner
/// host for gone: its launcher replaces a bridge that died within a tick, the replacement
/// listens again within a second, and zenoh's client reconnects on its own
/// (`network::RECONNECT_EVERY`). A learner host that was killed is taken for gone after
/// this long, and its rollout hosts stop within a few seconds more.
pub const LEARNER_RETURN: Duration = Duration::from_secs(5);

/// A joining launcher's session with the learner host.
pub struct Membership {
    session: Session,
}

/// How the run ended for a joined host.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum RunEnd {
    /// The learner host said stop (the run reached its target).
    Stopped,
    /// The learner host said its run failed (the reason), and stopped.
    Failed(String),
    /// The learner host went away (killed, or its network gone) without saying so.
    LearnerGone,
}

impl Membership {
    /// Connect to the learner host, trying again for up to `patience` (it may be
    /// starting).
    pub fn connect(
        endpoint: &Endpoint,
        credentials: Option<&Credentials>,
        patience: Duration,
    ) -> Result<Self, BridgeError> {
        let deadline = Instant::now() + patience;
        loop {
            match network::open(
                &Side::Connect(endpoint.clone()),
                credentials,
                Transport::Universal,
            ) {
                Ok(session) => return Ok(Self { session }),
                Err(_) if Instant::now() < deadline => {
                    std::thread::sleep(Duration::from_millis(200))
                }
                Err(err) => return Err(err),
            }
        }
    }

    /// Ask to run `workers` workers in the learner host's run, for up to `patience`.
    pub fn join(
        &self,
        endpoint: &Endpoint,
        workers: u32,
        patience: Duration,
    ) -> Result<Welcome, BridgeError> {
        let request = JoinRequest {
            network_format: codec::NETWORK_FORMAT,
            workers,
        };
        let deadline = Instant::now() + patience;
        while Instant::now() < deadline {
            let answers = network::ask(
                &self.session,
                keys::JOIN,
                Some(codec::to_json(&request)),
                Duration::from_secs(2),
            )?;
            if let Some(answer) = answers.into_iter().next() {
                let answer = answer.map_err(|e| BridgeError::network("ask to join", e))?;
                return match codec::from_json("join reply", &answer)? {
                    JoinReply::Welcome(welcome) => Ok(welcome),
                    JoinReply::Refused(reason) => Err(BridgeError::Refused(reason)),
                };
            }
            std::thread::sleep(Duration::from_millis(200));
        }
        Err(BridgeError::NoAnswer(endpoint.to_string()))
    }

    /// Start watching run `run` for its end.
    pub fn watch(&self, run: RunId) -> Result<RunWatch, BridgeError> {
        let keys = Keys::new(run);
        let control = Inbox::declare(&self.session, keys.control(), CONTROL_QUEUE)?;
        let learner = network::liveliness(&self.session, keys.learner_alive())?;
        Ok(RunWatch {
            control,
            learner,
            away_since: None,
        })
    }
}

/// The run's end, as a joined host's launcher sees it.
pub struct RunWatch {
    control: Inbox,
    learner: Subscription,
    /// Since when the learner host's bridge has been away (its liveliness token went and
    /// has not come back).
    away_since: Option<Instant>,
}

impl RunWatch {
    /// Whether the run ended (looks, does not wait).
    pub fn ended(&mut self) -> Result<Option<RunEnd>, BridgeError> {
        for message in self.control.take(CONTROL_QUEUE)? {
            match codec::from_json("control", message.bytes()) {
                Ok(Control::Stop) => return Ok(Some(RunEnd::Stopped)),
                Ok(Control::Failed(reason)) => return Ok(Some(RunEnd::Failed(reason))),
                Err(err) => eprintln!("an unreadable control message: {err}"),
            }
        }
        let gone = self
            .learner_away()?
            .is_some_and(|since| since.elapsed() >= LEARNER_RETURN);
        Ok(gone.then_some(RunEnd::LearnerGone))
    }

    /// Whether the learner host's bridge is away now (it may yet come back).
    pub fn learner_gone(&mut self) -> Result<bool, BridgeError> {
        Ok(self.learner_away()?.is_some())
    }

    /// Since when the learner host's bridge has been away, after what its liveliness
    /// token did since the last look.
    fn learner_away(&mut self) -> Result<Option<Instant>, BridgeError> {
        for sample in network::take_samples(&self.learner, CONTROL_QUEUE)? {
            match sample.kind() {
                SampleKind::Delete => {
                    if self.away_since.is_none() {
                        eprintln!(
                            "the learner host's bridge went away; waiting up to {} s for it",
                            LEARNER_RETURN.as_secs()
                        );
                        self.away_since = Some(Instant::now());
                    }
                }
                SampleKind::Put => {
                    if self.away_since.take().is_some() {
                        eprintln!("the learner host's bridge is back");
                    }
                }
            }
        }
        Ok(self.away_since)
    }
}
