//! Environments, policies, returns and the learning algorithms of gprl, all in one process.
